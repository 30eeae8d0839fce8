"""Recorder graph discovery backs off while the graph is unchanged (in process, no bag data)."""

from __future__ import annotations

import itertools
import os

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("balloon_msgs.msg")

from rclpy.parameter import Parameter  # noqa: E402

pytestmark = pytest.mark.ros


def _recorder(tmp_path, overrides=()):
    from balloon_tools.recorder_node import Recorder

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=150 + os.getpid() % 50)
    node = rclpy.create_node(
        "recorder_discovery_test", context=context, parameter_overrides=list(overrides)
    )
    return context, node, lambda: Recorder(node, str(tmp_path / "bag"), "mcap")


def test_discovery_interval_doubles_while_unchanged_and_resets_on_change(tmp_path):
    context, node, make = _recorder(tmp_path)
    try:
        rec = make()
        script = iter([False] * 6 + [True] + [False] * 40)
        runs = []
        calls = {"n": 0}

        def fake_discover() -> bool:
            runs.append(calls["n"])
            return next(script)

        rec._discover = fake_discover
        for i in range(80):
            calls["n"] = i
            rec._on_discovery_timer()
        # period 0.5 s, max 8 s: waits of 2, 4, 8, 16, 16, 16 periods while nothing changes;
        # the change found at the 7th discovery brings the next one a period later
        gaps = [b - a for a, b in itertools.pairwise(runs)]
        assert gaps[:8] == [2, 4, 8, 16, 16, 16, 1, 2], (runs, gaps)
        rec.close()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_discovery_period_out_of_order_is_refused(tmp_path):
    over = [
        Parameter("discovery_period", Parameter.Type.DOUBLE, 2.0),
        Parameter("discovery_period_max", Parameter.Type.DOUBLE, 1.0),
    ]
    context, node, make = _recorder(tmp_path, over)
    try:
        with pytest.raises(ValueError, match=r"discovery_period = 2\.0, discovery_period_max"):
            make()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
