"""LeanExecutor's intra-process delivery (nodes composed in one process, chain_node).

Two rclpy contexts stand for two processes: each has its own DDS participant, so the second
context's nodes are "another process" to the first's executor (matched over DDS, never served
intra-process).
"""

import os
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Int32  # noqa: E402

from balloon_common.node_util import LeanExecutor  # noqa: E402

QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=50,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def _spin_until(executors, cond, timeout=10.0):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        for ex in executors:
            ex.spin_once(timeout_sec=0.02)
    return True


@pytest.fixture
def graph(request):
    """(ctx_local, ctx_other): two initialised contexts on a private ROS domain per test (a
    participant of an earlier test lingers in the domain until its lease expires)."""
    domain = 150 + (os.getpid() + len(request.node.name)) % 60
    ctxs = [rclpy.Context(), rclpy.Context()]
    for ctx in ctxs:
        rclpy.init(context=ctx, domain_id=domain)
    yield ctxs
    for ctx in ctxs:
        ctx.try_shutdown()


def test_intra_process_delivery_once_in_order_and_dds_for_other_processes(graph):
    ctx, other = graph
    TOPIC = "/lean_executor_test_a"
    pub_node = rclpy.create_node("ipc_pub", context=ctx)
    sub_node = rclpy.create_node("ipc_sub", context=ctx)
    remote = rclpy.create_node("ipc_remote", context=other)
    got_msg, got_raw, got_info, got_remote = [], [], [], []
    sub_node.create_subscription(Int32, TOPIC, lambda m: got_msg.append(m.data), QOS)
    sub_node.create_subscription(Int32, TOPIC, got_raw.append, QOS, raw=True)
    sub_node.create_subscription(Int32, TOPIC, lambda m, info: got_info.append(info), QOS)
    remote.create_subscription(Int32, TOPIC, lambda m: got_remote.append(m.data), QOS)
    pub = pub_node.create_publisher(Int32, TOPIC, QOS)
    ex = LeanExecutor(context=ctx, intra_process=True)
    ex_other = LeanExecutor(context=other)
    ex.add_node(pub_node)
    ex.add_node(sub_node)
    ex_other.add_node(remote)
    # 3 local + 1 remote reader matched before anything is published (volatile QoS)
    assert _spin_until([ex, ex_other], lambda: pub.get_subscription_count() == 4)
    sent = [Int32(data=1), serialize_message(Int32(data=2)), Int32(data=3)]
    for m in sent:
        pub.publish(m)
    ex.spin_once(timeout_sec=0)  # delivered without waiting for DDS
    assert got_msg == [1, 2, 3]
    assert got_raw == [serialize_message(Int32(data=v)) for v in (1, 2, 3)]
    assert len(got_info) == 3 and all(i["received_timestamp"] > 0 for i in got_info)
    assert ex.local_deliveries == 9
    # the DDS copies of the local publications are never delivered a second time ...
    end = time.monotonic() + 0.6  # past event_period: the served topics are checked again
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.02)
        ex_other.spin_once(timeout_sec=0.02)
    assert got_msg == [1, 2, 3]
    assert TOPIC not in ex._to_dds
    # ... and the other process got every message over DDS
    assert _spin_until([ex_other], lambda: len(got_remote) == 3)
    assert got_remote == [1, 2, 3]
    with pytest.raises(TypeError):
        pub.publish("not an Int32")


def test_topic_goes_back_to_dds_when_another_process_publishes_on_it(graph):
    ctx, other = graph
    TOPIC = "/lean_executor_test_b"
    pub_node = rclpy.create_node("ipc_pub", context=ctx)
    sub_node = rclpy.create_node("ipc_sub", context=ctx)
    got = []
    sub_node.create_subscription(Int32, TOPIC, lambda m: got.append(m.data), QOS)
    pub = pub_node.create_publisher(Int32, TOPIC, QOS)
    ex = LeanExecutor(context=ctx, intra_process=True)
    ex.add_node(pub_node)
    ex.add_node(sub_node)
    assert _spin_until([ex], lambda: pub.get_subscription_count() == 1)
    pub.publish(Int32(data=1))
    ex.spin_once(timeout_sec=0)
    assert got == [1] and ex.local_deliveries == 1
    # a publisher in another process appears on the topic
    ext_node = rclpy.create_node("ipc_ext", context=other)
    ext = ext_node.create_publisher(Int32, TOPIC, QOS)
    assert _spin_until([ex], lambda: TOPIC in ex._to_dds)  # noticed within event_period
    assert _spin_until([ex], lambda: ext.get_subscription_count() == 1)
    pub.publish(Int32(data=2))
    ext.publish(Int32(data=3))
    assert _spin_until([ex], lambda: len(got) >= 3)
    ex.spin_once(timeout_sec=0.1)
    # both publishers heard, over DDS now; the sample already delivered locally not again
    assert got[0] == 1 and sorted(got[1:]) == [2, 3], got
    assert ex.local_deliveries == 1
