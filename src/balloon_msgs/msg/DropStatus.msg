# Drop-epoch arbiter status, published at a steady rate.
std_msgs/Header header                # stamp = sim time of the evaluation [s]
uint32 seq                            # [-] publisher counter
float64 tilt                          # [rad] estimated capsule tilt
float64 tilt_limit                    # [rad] requirement (0.5 deg)
float64 tilt_margin                   # [rad] tilt_limit - (tilt + k_sigma*sigma); > 0 means met with margin
float64 tilt_rate                     # [rad/s] estimated tilt rate
float64 tilt_rate_limit               # [rad/s] requirement (0.1 deg/s)
float64 tilt_rate_margin              # [rad/s] tilt_rate_limit - allowance - (rate + k_sigma*sigma); allowance: arbiter.tilt_rate_allowance_deg_s (default 0)
float64 k_sigma                       # [-] uncertainty multiple applied to the margins
bool tilt_ok                          # [-] tilt condition met with margin
bool tilt_rate_ok                     # [-] tilt rate condition met with margin
bool inputs_ok                        # [-] estimate valid, fresh and controller not in safe mode
float64 time_in_window                # [s] how long all conditions have held continuously
float64 dwell_required                # [s] dwell time before release
float64 next_window_eta               # [s] predicted time until the conditions next hold; 0 inside; NaN unknown
uint8 state                           # [-] one of STATE_*
uint8 STATE_WAITING = 0               # conditions not met
uint8 STATE_IN_WINDOW = 1             # conditions met, dwelling
uint8 STATE_RELEASED = 2              # release issued (latched)
uint8 STATE_INHIBITED = 3             # bad inputs: no release possible
bool armed                            # [-] release permitted by the operator
bool released                         # [-] release command has been issued
string reason                         # [-] reason of the current state/decision
