# Flight-software parameters (controller, estimator, arbiter). ROS 2 parameter-file layout.
# Loaded and validated by balloon_controller.params.load_config (ranges in params.SPEC).
# Note: write floats in exponent form WITH a dot (1.0e-5): YAML reads 1e-5 as a string.
/**:
  ros__parameters:
    controller:
      rate_hz:                20.0       # control tick rate [Hz]
      gains_file:             ""         # LQR gains YAML; empty = design at start-up
      weights_file:           ""         # LQR weights YAML (a packaged one by bare name); empty = the packaged default, lqr_weights_lean_fast.yaml (the paper's literal weights: lqr_weights.yaml)
      delta_max:              0.2        # hard stop of the stroke [m]
      delta_dot_max:          0.1        # actuator rate limit [m/s]
      delta_margin:           0.01       # stroke kept free before the stop [m]
      delta_dot_margin:       0.002      # rate kept free [m/s]
      accel_max:              1.0        # largest commanded |delta_ddot| [m/s^2]
      brake_accel:            0.5        # deceleration assumed by the braking-distance law [m/s^2]
      safe_speed:             0.02       # return-to-centre speed [m/s]
      safe_accel:             0.05       # return-to-centre accel [m/s^2]
      safe_exit_healthy_s:    2.0        # inputs healthy this long before leaving safe mode [s]
    estimator:
      perfect_measurement:    false      # feed truth instead of sensors
      imu_rate_hz:            100.0      # IMU (predict) rate [Hz]
      gyro_noise:             2.0e-05    # gyro white noise per sample 1-sigma [rad/s] (used when the sample carries no covariance)
      gyro_bias_rw:           1.0e-06    # gyro bias random walk [rad/s/sqrt(s)]
      gyro_bias_sigma0:       5.0e-05    # initial gyro bias 1-sigma [rad/s]
      gyro_range:             0.5        # gyro measurement range [rad/s]
      star_sigma:             2.5e-05    # star tracker 1-sigma when the frame carries none [rad]
      star_period_s:          0.25       # nominal star tracker period [s]
      star_timeout_periods:   8          # no valid star frame for this many periods = stale
      star_max_latency_s:     0.5        # older frames are refused (replay buffer length) [s]
      encoder_sigma:          3.0e-06    # encoder 1-sigma [rad]
      encoder_timeout_s:      0.25       # encoder stale after [s]
      imu_timeout_s:          0.1        # IMU stale after [s]
      actuator_timeout_s:     0.25       # actuator state stale after [s]
      actuator_sigma_pos:     1.0e-05    # actuator position 1-sigma [m]
      actuator_sigma_vel:     1.0e-05    # actuator rate 1-sigma [m/s]
      angle_range:            0.35       # plausible |payload angle| [rad]
      force_sigma:            200.0      # white horizontal force on the balloon (process noise) [N]
      accel_sigma:            0.0001     # extra white angular-acceleration process noise [rad/s^2]
      payload_accel_sigma:    0.01       # payload angular-acceleration process noise: model error under lean [rad/s^2]
      tilt_sigma_rel:         0.005      # error floor of the tilt 1-sigma, fraction of the estimated tilt (linearisation error; docs/faults.md, "Sigma calibration") [-]
      rate_sigma_rel:         0.02       # error floor of the tilt-rate 1-sigma, fraction of the estimated rate [-]
      actuator_accel_sigma:   0.001      # actuator acceleration process noise [m/s^2]
      sigma0_angle:           0.05       # initial angle 1-sigma [rad]
      sigma0_rate:            0.02       # initial rate 1-sigma [rad/s]
      sigma0_xi:              0.05       # initial damper ball position 1-sigma [m]
      sigma0_xi_rate:         0.05       # initial damper rate 1-sigma [m/s]
      gyro_euler_kinematics:  true       # gyro body rates -> rates of the 3-2-1 angles the filters estimate, at the last tick's angles (false: gyro x/y taken as phi_dot/theta_dot; docs/control.md, "Gyro kinematics") [-]
      yaw_frame_rotation:     false      # turn the tether and balloon angle and rate states with the payload's yaw (gyro z) at every gyro sample: the filters' frame yaws with the payload (docs/control.md, "Yaw-frame rotation") [-]
      # fault detection (docs/control.md, "Fault detection")
      nis_window:             4          # innovation monitor: NIS summed over this many star frames / encoder readings per axis [-]
      nis_star_threshold:     60.0       # star tracker innovation alarm: windowed NIS sum above (chi-square, nis_window dof) [-]
      nis_encoder_threshold:  60.0       # encoder innovation alarm: windowed NIS sum above [-]
      nis_gyro_window:        100        # gyro innovation monitor: over the last this many gyro samples per axis ... [-]
      nis_gyro_sample_threshold: 10.83   # ... the samples with NIS above this (chi-square 1 dof, 99.9 %) are counted ... [-]
      nis_gyro_max_fraction:  0.1        # ... and more than this fraction of them = rate inconsistent with the gyro, estimate invalid [-]
      nis_bias_reset_sigma:   5.0e-03    # on a star innovation alarm the gyro bias variance of that axis is raised by this 1-sigma squared (0 = off) [rad/s]
      gyro_bias_max:          5.0e-04    # gyro bias estimate beyond this = gyro out of family, estimate invalid [rad/s]
      encoder_stuck_samples:  16         # encoder stuck: identical reading on both axes for this many samples ...
      encoder_stuck_motion_lsb: 3.0      # ... while the payload angle (gyro + star) moved more than this many encoder quantization steps [-]
      nis_encoder_model_rel:  0.4        # encoder innovation test: relative uncertainty of the model's predicted relative acceleration covered by the test (0.2: the stated plant tolerances, the paper-law scenario's value; 0.4 removes the false alarms of strong weather; 0 = plain NIS) [-]
      nis_model_hold_s:       1.0        # peak-hold time of the predicted acceleration in that term (>= half the slowest libration period) [s]
      encoder_period_s:       0.05       # nominal encoder sample interval (largest interval used in that term) [s]
      max_future_stamp_s:     0.05       # measurements stamped later than the tick that delivers them by more than this are refused (one control period: real-time delivery jitter) [s]
    arbiter:
      tilt_max_deg:           0.5        # drop condition: tilt below [deg]
      tilt_rate_max_deg_s:    0.1        # drop condition: rate below [deg/s]
      k_sigma:                3.0        # uncertainty multiple for the margins [-]
      tilt_rate_allowance_deg_s: 0.0     # extra rate margin on top of k_sigma sigma (0: the calibrated sigma covers the rate error; docs/faults.md, "Sigma calibration") [deg/s]
      consistency_holdoff_s:  5.0        # no release within this long after an inhibited tick that followed good ones [s]
      dwell_s:                2.0        # conditions must hold this long [s]
      status_rate_hz:         20.0       # drop status rate [Hz]
      armed:                  true       # release permitted by the operator
      earliest_release_s:     0.0        # no release before this sim time [s]
      max_estimate_age_s:     0.2        # estimate older than this is stale [s]
      prediction_horizon_s:   60.0       # how far the next-window prediction looks [s]
      max_star_age_s:         0.5        # release only if the newest VALID star frame was exposed at most this long before the tick [s]
