# What the sensor emulators sample: the truth of n consecutive plant steps in one message
# (simulator only; flight software never reads it). Lock-step: the plant publishes it once per
# control period, at the tick t_k, for the steps after the previous tick up to t_k (n =
# dt_control / dt_plant; n = 1 for the first, t = 0), so a sensor node wakes once per period
# instead of once per plant step. Real time: every plant step (n = 1), so that the sample of
# t_k is taken as soon as its truth exists. Every value is the one of /plant/state at the same
# step, bit for bit; it is published just before that /plant/state.
# Arrays are row-major per step: element j of step i is at index i * width + j.
std_msgs/Header header                # stamp = sim time of the LAST step (the tick t_k) [s]; frame_id = "world"
uint32 seq                            # [-] publisher counter, +1 per message (loss detection)
int64 first_step                      # [-] plant step index of the first row: t_i = (first_step + i) * dt_plant
float64 dt_plant                      # [s] plant step
uint32 n                              # [-] number of steps (rows)
float64[] orientation_p               # [-] n x 4: quaternion x, y, z, w of the rotation I -> P (as PlantState.orientation_p)
float64[] omega_p                     # [rad/s] n x 3: payload angular velocity w.r.t. I, in P
float64[] specific_force_imu          # [m/s^2] n x 3: specific force at the IMU point, in P
float64[] tether_to_payload           # [rad] n x 2: relative angles tether -> payload about payload x, y (encoder truth)
