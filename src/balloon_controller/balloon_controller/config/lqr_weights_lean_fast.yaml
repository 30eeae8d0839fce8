# LQR weights, the PACKAGED DEFAULT since 2026-12-13 (lqr.DEFAULT_WEIGHTS; docs/control.md, "Weights in accelerating air"):
# lqr_weights_lean.yaml (no weight on the tether angle and rate) with Q scaled x10, as
# lqr_weights_fast.yaml scales the paper's. Steady state under a uniform lean lambda of the
# apparent gravity (balloon_controller.lqr.lean_response, damper on): the payload keeps
# 0.056 lambda (paper's weights 0.42, fast 0.18, lean 0.27); margins: actuator gain 0.46-10.5,
# phase 60.6 deg, delay 257 ms (balloon margins --weights lqr_weights_lean_fast.yaml).
# Use it by name: flight_software: {controller.weights_file: lqr_weights_lean_fast.yaml}.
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
      q_scale: 10.0
      r_u: 1.0
