"""The senders' ledger: every publication counted, on the DDS path and the intra-process one."""

import json
import os
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.qos import QoSProfile  # noqa: E402
from std_msgs.msg import Int32  # noqa: E402

from balloon_common.ledger import LEDGER_ENV, CountingNode, sent_counts, write_ledger  # noqa: E402
from balloon_common.node_util import LeanExecutor  # noqa: E402


@pytest.fixture
def ctx():
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=150 + os.getpid() % 60)
    yield c
    c.try_shutdown()


def test_every_publication_is_counted_on_both_paths(ctx, tmp_path, monkeypatch):
    pub_node = CountingNode("ledger_pub", context=ctx)
    sub_node = CountingNode("ledger_sub", context=ctx)
    got = []
    sub_node.create_subscription(Int32, "/ledger_test", lambda m: got.append(m.data), 10)
    pub = pub_node.create_publisher(Int32, "/ledger_test", QoSProfile(depth=10))
    other = pub_node.create_publisher(Int32, "/ledger_other", 10)
    for k in range(3):
        pub.publish(Int32(data=k))  # plain DDS path, before any executor hooked it
    executor = LeanExecutor(context=ctx, intra_process=True)
    executor.add_node(pub_node)
    executor.add_node(sub_node)
    end = time.monotonic() + 10
    while len(got) < 3 and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    for k in range(3, 7):
        pub.publish(Int32(data=k))  # served intra-process once the executor has routed
        executor.spin_once(timeout_sec=0.05)
    other.publish(Int32(data=0))
    end = time.monotonic() + 10
    while len(got) < 7 and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    assert got == list(range(7))
    assert executor.local_deliveries > 0  # the hooked publish() was used too
    counts = sent_counts([pub_node, sub_node])
    assert counts["/ledger_test"] == 7 and counts["/ledger_other"] == 1
    monkeypatch.delenv(LEDGER_ENV, raising=False)
    assert write_ledger([pub_node], "p") is None
    monkeypatch.setenv(LEDGER_ENV, str(tmp_path / "ledger"))
    path = write_ledger([pub_node], "p")
    doc = json.loads(path.read_text())
    assert doc["process"] == "p" and doc["sent"]["/ledger_test"] == 7
    assert [f.name for f in path.parent.iterdir()] == ["p.json"]  # no temporary left behind
    executor.shutdown()
    pub_node.destroy_node()
    sub_node.destroy_node()
