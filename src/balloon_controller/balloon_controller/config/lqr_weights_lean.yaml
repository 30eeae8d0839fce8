# LEAN alternative to lqr_weights.yaml (docs/control.md, "Weights in accelerating air"): the
# paper's weights with the tether angle and rate weights set to 0. In accelerating air (a rotating
# wind) balloon and tether lean into the apparent gravity, a forced equilibrium the capsule has no
# authority over; a weight on the tether angle makes the LQR trade payload tilt against that lean.
# Steady state under a uniform lean lambda (linear model, damper on): the payload keeps
# 0.42 lambda with lqr_weights.yaml and 0.27 lambda with these weights (balloon_controller.lqr.
# lean_response), margins unchanged (balloon margins --weights). Measured: envelope at 2 min
# rotation, 0.65 / 0.73 m/s^2 of air acceleration: 10/10 and 9/10 drops instead of 6/10 and 3/10.
# Use it by name: flight_software: {controller.weights_file: lqr_weights_lean.yaml}.
# Q = q_scale * diag(q_<role> ..., q_<role>_rate ...) in SI units (rad, rad/s, m, m/s), R = r_u.
/**:
  ros__parameters:
    lqr:
      q_balloon: 0.0
      q_tether: 0.0
      q_payload: 10.0
      q_delta: 0.0
      q_xi: 0.0
      q_balloon_rate: 0.0
      q_tether_rate: 0.0
      q_payload_rate: 4.0
      q_delta_rate: 0.0
      q_xi_rate: 0.0
      q_scale: 1.0
      r_u: 1.0
