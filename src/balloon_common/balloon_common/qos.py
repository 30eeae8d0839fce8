"""QoS profiles by intent, defined once for every node of the graph.

The SIL graph is lock-stepped: a lost sample would change the result, so data streams are
RELIABLE with a deep history (KEEP_LAST 200 covers 2 s of the 100 Hz streams while a
subscriber is busy). Decisions (release) are RELIABLE + TRANSIENT_LOCAL so that a late joiner
(the recorder, the plant after a restart) still gets them. The flight software's outputs
(commands, estimates, statuses) are RELIABLE + TRANSIENT_LOCAL with the data depth: a reader
that matches a running writer late (the recorder or the arbiter on a loaded machine, the
recorder after a controller restart) still gets what was published before, instead of silently
missing the first ticks (OUTPUT_QOS; a VOLATILE reader of them, such as the plant, is
compatible and gets only new samples).
"""

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

__all__ = ["CLOCK_QOS", "DATA_QOS", "DECISION_QOS", "FOLLOWER_QOS", "OUTPUT_QOS"]

DATA_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=200,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
OUTPUT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=200,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
DECISION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# /clock: RELIABLE so lock-stepped timers never miss a tick (rclpy's clock subscriber is
# best effort and matches a reliable publisher).
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# progress of the nodes outside the lock-step loop (/recorder/progress, /arbiter/progress):
# only the newest sample matters; VOLATILE, so compatible with any writer
FOLLOWER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
