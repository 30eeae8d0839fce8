# nominal weather flown with the paper's literal control law, the packaged default until
# 2026-12-13 (docs/control.md §2, "Weights in accelerating air"): the paper's LQR weights
# (lqr_weights.yaml: tether angle weighted, Q x1), no rate allowance in the arbiter, the encoder
# innovation test at the stated 20 % model uncertainty. Every table of docs/faults.md and the
# envelopes E/F of docs/campaigns.md were measured with this law.
name: nominal-paper-law
description: calm drop weather (as nominal), flown with the paper's literal law (lqr_weights.yaml, no rate allowance, encoder test at 20 %)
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
  controller.weights_file: lqr_weights.yaml
  arbiter.tilt_rate_allowance_deg_s: 0.0
  estimator.nis_encoder_model_rel: 0.2
