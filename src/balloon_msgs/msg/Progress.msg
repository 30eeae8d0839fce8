# Progress of a node outside the lock-step loop: the recorder (/recorder/progress) and the arbiter
# (/arbiter/progress). A lock-stepped plant paces itself with them: it does not step more than its
# recorder_max_lag / arbiter_max_lag of sim time past their stamps, so that neither their
# shared-memory port queues nor their reader histories overflow, however the machine schedules
# the processes (docs/architecture.md, "Lock-step protocol"). Not recorded.
std_msgs/Header header                # stamp = the newest sim time the node is done with (recorder: newest /clock taken; arbiter: newest tick judged) [s]; frame_id ""
uint32 seq                            # [-] publisher counter
uint64 received                       # [count] messages taken from DDS so far, every topic
uint64 done                           # [count] of them dealt with (recorder: written to the bag; arbiter: judged)
uint64 backlog                        # [count] taken, still waiting (recorder: for the bag writer thread; arbiter: for their pair)
