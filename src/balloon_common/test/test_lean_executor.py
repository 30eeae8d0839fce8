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
    assert ex.delivery_report() == f"intra-process: 9 messages delivered in the process on {TOPIC}"
    assert ex_other.delivery_report() is None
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


def test_batched_publications_leave_in_one_burst_in_order_after_the_local_work(graph):
    """batch_publications (the composed chain in lock-step): readers in the process get each
    message at once; readers elsewhere get nothing until the spin's work is done, then every
    publication of it, in the order made, including those the callbacks made."""
    ctx, other = graph
    topic_a, topic_b = "/lean_executor_test_c", "/lean_executor_test_d"
    pub_node = rclpy.create_node("ipc_pub", context=ctx)
    sub_node = rclpy.create_node("ipc_sub", context=ctx)
    remote = rclpy.create_node("ipc_remote", context=other)
    pub_a = pub_node.create_publisher(Int32, topic_a, QOS)
    pub_b = sub_node.create_publisher(Int32, topic_b, QOS)  # read in another process only
    local, seen = [], []

    def on_a(m):
        local.append(m.data)
        pub_b.publish(Int32(data=10 * m.data))  # made during the local delivery

    sub_node.create_subscription(Int32, topic_a, on_a, QOS)
    remote.create_subscription(Int32, topic_a, lambda m: seen.append(("a", m.data)), QOS)
    remote.create_subscription(Int32, topic_b, lambda m: seen.append(("b", m.data)), QOS)
    ex = LeanExecutor(context=ctx, intra_process=True, batch_publications=True)
    ex_other = LeanExecutor(context=other)
    ex.add_node(pub_node)
    ex.add_node(sub_node)
    ex_other.add_node(remote)
    assert _spin_until(
        [ex, ex_other],
        lambda: pub_a.get_subscription_count() == 2 and pub_b.get_subscription_count() == 1,
    )
    ex.spin_once(timeout_sec=0)  # the publishers are hooked at the first spin after they exist
    for v in (1, 2, 3):
        pub_a.publish(Int32(data=v))
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        ex_other.spin_once(timeout_sec=0.02)
    assert seen == [] and local == [] and ex.bursts == 0  # held, not sent
    ex.spin_once(timeout_sec=0)
    assert local == [1, 2, 3]
    assert ex.bursts == 1 and ex.batched == 6
    assert _spin_until([ex_other], lambda: len(seen) == 6)
    assert [v for k, v in seen if k == "a"] == [1, 2, 3]
    assert [v for k, v in seen if k == "b"] == [10, 20, 30]
    pub_a.publish(Int32(data=4))
    ex.flush()  # by hand (the plant's run loop does at its end)
    assert ex.bursts == 2
    assert _spin_until([ex_other], lambda: ("a", 4) in seen)
    assert local == [1, 2, 3]  # flush sends; the local delivery waits for the next spin
    ex.spin_once(timeout_sec=0)
    assert local == [1, 2, 3, 4]


def test_dds_is_polled_every_poll_period_while_local_work_keeps_coming(graph):
    """dds_poll_period: spins with intra-process work skip the DDS wait set for that long,
    never longer; a message from another process is taken at the next poll."""
    ctx, other = graph
    topic_l, topic_r = "/lean_executor_test_e", "/lean_executor_test_f"
    node = rclpy.create_node("ipc_node", context=ctx)
    got_l, got_r = [], []
    pub_l = node.create_publisher(Int32, topic_l, QOS)
    node.create_subscription(Int32, topic_l, lambda m: got_l.append(m.data), QOS)
    node.create_subscription(Int32, topic_r, lambda m: got_r.append(m.data), QOS)
    ext_node = rclpy.create_node("ipc_ext", context=other)
    ext = ext_node.create_publisher(Int32, topic_r, QOS)
    period = 0.3  # long beside a spin (~50 us): >10 spins fit in it even when the machine stalls
    ex = LeanExecutor(context=ctx, intra_process=True, dds_poll_period=period)
    ex.add_node(node)
    assert _spin_until([ex], lambda: ext.get_subscription_count() == 1)
    t_before = time.monotonic()
    ex.spin_once(timeout_sec=0)  # DDS polled now, at some instant in [t_before, t_after]
    t_after = time.monotonic()
    ext.publish(Int32(data=7))
    spins = []  # (start, end) of every spin
    while not got_r:
        pub_l.publish(Int32(data=len(spins)))
        start = time.monotonic()
        ex.spin_once(timeout_sec=1.0)  # local work: returns at once, DDS only every period
        spins.append((start, time.monotonic()))
        assert start - t_after < 10.0, "the DDS message never came"
    assert got_r == [7]
    assert got_l == list(range(len(spins)))  # every local message, once, in order
    # taken only once the period had passed since the poll (the spins in between skipped the
    # DDS wait set), and at the first spin after it; bounds on the spins' own instants, so a
    # stall of the machine cannot break them
    assert spins[-1][1] - t_before >= period, spins[-1]
    assert len(spins) == 1 or spins[-2][0] < t_after + period, spins[-2:]
    assert len(spins) > 10
