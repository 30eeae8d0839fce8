"""Node shells in process (private Context): lock-step barrier, outputs, arbiter release once."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("balloon_msgs.msg")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

pytestmark = pytest.mark.ros
DOMAIN = 100 + os.getpid() % 50


def _spin(ex, n=20):
    for _ in range(n):
        ex.spin_once(timeout_sec=0.01)


def test_controller_node_waits_for_barrier_then_commands():
    from sensor_msgs.msg import Imu

    from balloon_common import topics
    from balloon_common.node_util import sec_to_stamp
    from balloon_common.qos import DATA_QOS
    from balloon_controller.controller_node import ControllerNode
    from balloon_msgs.msg import (
        ActuatorCommand,
        ActuatorState,
        ControllerStatus,
        EstimatorState,
        SensorSync,
    )

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    ex = SingleThreadedExecutor(context=ctx)
    try:
        node = ControllerNode(
            context=ctx,
            parameter_overrides=[
                Parameter("sensor_nodes", Parameter.Type.STRING_ARRAY, ["fake_imu"]),
                Parameter("damper", Parameter.Type.BOOL, False),
            ],
        )
        drv = rclpy.create_node("driver", context=ctx)
        p_imu = drv.create_publisher(Imu, topics.IMU, DATA_QOS)
        p_act = drv.create_publisher(ActuatorState, topics.ACTUATOR_STATE, DATA_QOS)
        p_sync = drv.create_publisher(SensorSync, topics.SENSOR_SYNC, DATA_QOS)
        got = {"cmd": [], "est": [], "st": []}
        drv.create_subscription(
            ActuatorCommand, topics.ACTUATOR_COMMAND, got["cmd"].append, DATA_QOS
        )
        drv.create_subscription(EstimatorState, topics.ESTIMATOR_STATE, got["est"].append, DATA_QOS)
        drv.create_subscription(
            ControllerStatus, topics.CONTROLLER_STATUS, got["st"].append, DATA_QOS
        )
        ex.add_node(node)
        ex.add_node(drv)
        _spin(ex, 50)
        a = ActuatorState()
        a.header.stamp = sec_to_stamp(0.0)
        p_act.publish(a)
        s = SensorSync()
        s.header.stamp = sec_to_stamp(0.0)
        s.node, s.topics, s.published = "fake_imu", [topics.IMU], [1]
        p_sync.publish(s)
        _spin(ex)
        assert got["cmd"] == []  # the sync announced one IMU message not yet received
        m = Imu()
        m.header.stamp = sec_to_stamp(0.0)
        m.angular_velocity_covariance = [1e-10, 0, 0, 0, 1e-10, 0, 0, 0, 1e-10]
        p_imu.publish(m)
        _spin(ex)
        assert len(got["cmd"]) == 1 and len(got["est"]) == 1 and len(got["st"]) == 1
        c = got["cmd"][0]
        assert c.header.stamp.sec == 0 and c.header.stamp.nanosec == 0
        assert c.mode == ActuatorCommand.MODE_IDLE  # no star tracker yet
        assert "star stale" in got["st"][0].reason and not got["est"][0].valid
        assert got["st"][0].perfect_measurement is False
        assert len(got["est"][0].x) == 16
    finally:
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)


def test_arbiter_node_releases_once():
    from balloon_common import topics
    from balloon_common.node_util import sec_to_stamp
    from balloon_common.qos import DATA_QOS, DECISION_QOS, OUTPUT_QOS
    from balloon_controller.arbiter_node import ArbiterNode
    from balloon_controller.lqr import reduce_model
    from balloon_msgs.msg import ControllerStatus, DropStatus, EstimatorState, ReleaseCommand
    from balloon_plant.model import linear_model

    lm = linear_model(None, True)
    A, B, E = lm.state_space(1.0)
    names = []
    for ax in ("pitch", "roll"):
        names += list(reduce_model(A, B, E, lm.coords, ax).state_names)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN + 1)
    ex = SingleThreadedExecutor(context=ctx)
    try:
        node = ArbiterNode(context=ctx)
        drv = rclpy.create_node("driver", context=ctx)
        # the controller's QoS (the arbiter's readers are TRANSIENT_LOCAL: a VOLATILE writer
        # would not match them)
        p_est = drv.create_publisher(EstimatorState, topics.ESTIMATOR_STATE, OUTPUT_QOS)
        p_st = drv.create_publisher(ControllerStatus, topics.CONTROLLER_STATUS, OUTPUT_QOS)
        status, rel = [], []
        drv.create_subscription(DropStatus, topics.DROP_STATUS, status.append, DATA_QOS)
        drv.create_subscription(ReleaseCommand, topics.DROP_RELEASE, rel.append, DECISION_QOS)
        ex.add_node(node)
        ex.add_node(drv)
        _spin(ex, 50)
        for k in range(80):
            t = k * 0.05
            e = EstimatorState()
            e.header.stamp = sec_to_stamp(t)
            e.names = names
            e.x = [0.0] * len(names)
            e.covariance = list(np.eye(len(names)).ravel() * 1e-12)
            e.capsule_tilt, e.capsule_tilt_sigma = math.radians(0.1), math.radians(0.01)
            e.capsule_tilt_rate, e.capsule_tilt_rate_sigma = math.radians(0.01), 1e-6
            e.valid = True
            s = ControllerStatus()
            s.header.stamp = sec_to_stamp(t)
            s.mode = 1
            p_est.publish(e)
            p_st.publish(s)
            _spin(ex, 3)
        _spin(ex, 30)
        assert len(rel) == 1
        assert abs(rel[0].header.stamp.sec + rel[0].header.stamp.nanosec * 1e-9 - 2.0) < 1e-6
        assert status and status[-1].released and status[-1].state == DropStatus.STATE_RELEASED
    finally:
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)


def test_arbiter_node_says_which_ticks_it_never_judged():
    """A late joiner (first pair at t > 0) and inputs without a partner are logged as
    warnings and forgotten, not kept and silently skipped (the replay race of 2026-12-13)."""
    from balloon_common.node_util import sec_to_stamp
    from balloon_controller.arbiter_node import ArbiterNode
    from balloon_msgs.msg import ControllerStatus, EstimatorState

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN + 5)
    try:
        node = ArbiterNode(context=ctx)
        warnings = []

        class _Log:
            def warning(self, text):
                warnings.append(text)

            def info(self, text):
                pass

        node.get_logger = lambda: _Log()
        published = []
        node._publish_status = published.append

        def est(t):
            m = EstimatorState()
            m.header.stamp = sec_to_stamp(t)
            return m

        def stat(t):
            m = ControllerStatus()
            m.header.stamp = sec_to_stamp(t)
            return m

        # estimator states of 0.00..0.10 s reach the arbiter, its /controller/status reader
        # only matches at 0.15 s
        for t in (0.0, 0.05, 0.10):
            node._on_est(est(t))
        assert not warnings and not published
        node._on_status(stat(0.15))
        node._on_est(est(0.15))
        assert len(published) == 1 and abs(published[0].t - 0.15) < 1e-12
        assert any("3 tick(s) of /estimator/state at t = 0.000..0.100 s" in w for w in warnings)
        assert any("first input pair at t = 0.150 s" in w for w in warnings)
        assert not node.ests and not node.stats
        # a nominal next tick: nothing more to say
        n = len(warnings)
        node._on_est(est(0.20))
        node._on_status(stat(0.20))
        assert len(published) == 2 and len(warnings) == n
    finally:
        rclpy.try_shutdown(context=ctx)


def test_controller_node_input_timeout_runs_tick_and_reports_stale():
    import time

    from balloon_common import topics
    from balloon_common.node_util import sec_to_stamp
    from balloon_common.qos import DATA_QOS
    from balloon_controller.controller_node import ControllerNode
    from balloon_msgs.msg import ActuatorCommand, ActuatorState, ControllerStatus

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN + 2)
    ex = SingleThreadedExecutor(context=ctx)
    try:
        node = ControllerNode(
            context=ctx,
            parameter_overrides=[
                Parameter("input_timeout", Parameter.Type.DOUBLE, 0.3),
                Parameter("damper", Parameter.Type.BOOL, False),
            ],
        )
        drv = rclpy.create_node("driver", context=ctx)
        p_act = drv.create_publisher(ActuatorState, topics.ACTUATOR_STATE, DATA_QOS)
        cmds, st = [], []
        drv.create_subscription(ActuatorCommand, topics.ACTUATOR_COMMAND, cmds.append, DATA_QOS)
        drv.create_subscription(ControllerStatus, topics.CONTROLLER_STATUS, st.append, DATA_QOS)
        ex.add_node(node)
        ex.add_node(drv)
        _spin(ex, 50)
        a = ActuatorState()
        a.header.stamp = sec_to_stamp(0.0)
        p_act.publish(a)  # no sensor node ever syncs
        t0 = time.monotonic()
        while not cmds and time.monotonic() - t0 < 5.0:
            ex.spin_once(timeout_sec=0.05)
        assert len(cmds) == 1 and time.monotonic() - t0 >= 0.3
        _spin(ex, 20)
        assert st and "imu stale" in st[0].reason
    finally:
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)
