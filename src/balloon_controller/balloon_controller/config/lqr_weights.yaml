# LQR weights as the paper states them (docs/control.md, "Weights"): used by the
# scenario nominal-paper-law (controller.weights_file: lqr_weights.yaml). ROS 2 parameter-file layout.
# The paper's garbled "1:10:0:1:1:4:0:1 for theta_T:theta_P:delta_1:I_delta1:theta_T_dot:
# theta_P_dot:delta_1_dot:I_delta1" is read as two groups of four (angles, then rates), each closed
# by the control weight:  theta_T 1, theta_P 10, delta 0, [I_delta 1] | theta_T_dot 1,
# theta_P_dot 4, delta_dot 0, [I_delta 1].  Roles not listed by the paper (balloon, damper ball)
# get 0. The same weights serve pitch (theta, delta_1) and roll (phi, delta_2).
# Q = q_scale * diag(q_<role> ..., q_<role>_rate ...) in SI units (rad, rad/s, m, m/s), R = r_u.
/**:
  ros__parameters:
    lqr:
      q_balloon: 0.0
      q_tether: 1.0
      q_payload: 10.0
      q_delta: 0.0
      q_xi: 0.0
      q_balloon_rate: 0.0
      q_tether_rate: 1.0
      q_payload_rate: 4.0
      q_delta_rate: 0.0
      q_xi_rate: 0.0
      q_scale: 1.0
      r_u: 1.0
