# Progress of the bag recorder (recorder_node, topic /recorder/status; not recorded itself).
# A lock-stepped plant paces itself with it: it does not run more than its `recorder_max_lag`
# of sim time ahead of what the recorder has taken from DDS, so that neither the recorder's
# shared-memory port queue nor a reader history overflows, however the machine schedules the
# processes (docs/architecture.md, "Lock-step protocol"). Published when /clock has advanced by
# the recorder's `status_period` [s, sim] since the last one.
std_msgs/Header header                # stamp = the newest /clock the recorder has taken [s, sim time]; frame_id ""
uint32 seq                            # [-] publisher counter
uint64 received                       # [count] messages taken from DDS so far, every topic
uint64 written                        # [count] of them written to the bag
uint64 backlog                        # [count] taken, waiting for the bag writer thread
