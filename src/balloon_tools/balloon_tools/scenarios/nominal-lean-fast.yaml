# nominal weather flown with the law recommended for strong weather (docs/control.md §2, "Weights
# in accelerating air"): the paper's LQR weights without the tether weight, Q x10
# (lqr_weights_lean_fast.yaml), a 0.02 deg/s rate allowance in the arbiter (the estimator's rate
# error in strong weather exceeds its sigma) and the encoder innovation test covering 40 % of
# model uncertainty instead of 20 % (its false alarms in strong weather). Use it as the base of
# an envelope:
#   balloon envelope --scenario nominal-lean-fast --grid wind=1,1.25,1.5 --grid period=2.5 ...
name: nominal-lean-fast
description: calm drop weather (as nominal), flown with lqr_weights_lean_fast.yaml, a 0.02 deg/s rate allowance and the encoder test at 40 % model uncertainty
damper: true
perfect_sensors: false
random_phases: false
plant:
  wind_scale: 0.1
  wind_period: 600.0
  vwind_scale: 0.25
  gw_scale: 0.25
initial:
  theta_P_deg: 3.0
  theta_T_deg: 0.1
sensors: {}
flight_software:
  controller.weights_file: lqr_weights_lean_fast.yaml
  arbiter.tilt_rate_allowance_deg_s: 0.02
  estimator.nis_encoder_model_rel: 0.4
