"""Node shells in process: truth in, the same measurements as the ROS-free models out.

A private rclpy Context on a private domain; a driver node publishes ``/plant/state`` step by
step (lock-step style) and collects the sensor topics and ``/sensors/sync``.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("balloon_msgs.msg")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from balloon_sensors.config import default_config_path  # noqa: E402
from balloon_sensors.encoder import RotaryEncoder  # noqa: E402
from balloon_sensors.imu import Imu  # noqa: E402
from balloon_sensors.rotations import c_pi_from_quat, quat_from_dcm  # noqa: E402
from balloon_sensors.star_tracker import StarTracker  # noqa: E402

pytestmark = pytest.mark.ros

DOMAIN = 150 + os.getpid() % 50
DT_PLANT = 0.01  # [s]


def _truth_msg(ks: list[int], truth_at, seq: int = 0):
    """/plant/sensor_truth for the consecutive plant steps ``ks`` (as the plant builds it)."""
    from balloon_common.node_util import sec_to_stamp
    from balloon_msgs.msg import SensorTruth

    m = SensorTruth()
    m.header.stamp = sec_to_stamp(ks[-1] * DT_PLANT)
    m.header.frame_id = "world"
    m.seq = seq
    m.first_step = ks[0]
    m.dt_plant = DT_PLANT
    m.n = len(ks)
    quat, omega, f, ang = [], [], [], []
    for k in ks:
        tr = truth_at(k * DT_PLANT)
        quat += [float(v) for v in quat_from_dcm(tr["C_PI"].T)]
        omega += [float(v) for v in tr["omega_P"]]
        f += [float(v) for v in tr["f_P"]]
        ang += [float(v) for v in tr["angles"]]
    m.orientation_p, m.omega_p, m.specific_force_imu, m.tether_to_payload = quat, omega, f, ang
    return m


def _batches(steps: int, per_message: int) -> list[list[int]]:
    """Step groups as the plant publishes them: step 0 alone, then ``per_message`` at a time
    (5: lock-step, one control period; 1: real time, every step)."""
    out = [[0]]
    for k in range(1, steps, per_message):
        out.append(list(range(k, min(k + per_message, steps))))
    return out


def _run(node_cls, steps: int, truth_at, overrides=(), per_message: int = 5):
    """Drive ``node_cls`` with the truth of ``steps`` plant steps, ``per_message`` steps per
    /plant/sensor_truth message; returns {topic: [msgs]} and the node."""
    from sensor_msgs.msg import Imu as ImuMsg
    from sensor_msgs.msg import MagneticField

    from balloon_common import topics
    from balloon_common.qos import DATA_QOS
    from balloon_msgs.msg import Encoder, SensorSync, SensorTruth
    from balloon_msgs.msg import StarTracker as StarTrackerMsg

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    executor = SingleThreadedExecutor(context=context)
    try:
        node = node_cls(context=context, parameter_overrides=list(overrides))
        driver = rclpy.create_node("driver", context=context)
        pub = driver.create_publisher(SensorTruth, topics.SENSOR_TRUTH, DATA_QOS)
        got: dict[str, list] = {}
        types = {
            topics.STAR_TRACKER: StarTrackerMsg,
            topics.ENCODER: Encoder,
            topics.IMU: ImuMsg,
            topics.MAG: MagneticField,
            topics.SENSOR_SYNC: SensorSync,
        }
        for name, typ in types.items():
            got[name] = []
            driver.create_subscription(typ, name, got[name].append, DATA_QOS)
        executor.add_node(node)
        executor.add_node(driver)
        for _ in range(50):  # discovery
            executor.spin_once(timeout_sec=0.02)
            if pub.get_subscription_count() and node.count_publishers(topics.SENSOR_TRUTH):
                break
        for seq, ks in enumerate(_batches(steps, per_message)):
            pub.publish(_truth_msg(ks, truth_at, seq))
            for _ in range(200):
                executor.spin_once(timeout_sec=0.05)
                if node.n_states == ks[-1] + 1:
                    break
        expected_syncs = (steps - 1) // 5 + 1
        for _ in range(200):
            if len(got[topics.SENSOR_SYNC]) >= expected_syncs:
                break
            executor.spin_once(timeout_sec=0.05)

        def drained() -> bool:  # every message the last sync announces has arrived
            last = got[topics.SENSOR_SYNC][-1]
            return all(len(got[t]) >= n for t, n in zip(last.topics, last.published, strict=True))

        for _ in range(2000):
            if got[topics.SENSOR_SYNC] and drained():
                break
            executor.spin_once(timeout_sec=0.01)
        for _ in range(10):
            executor.spin_once(timeout_sec=0.01)
        return got, node
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def _roundtrip(c_pi: np.ndarray) -> np.ndarray:
    """C_PI as the node sees it: through the truth message's quaternion."""
    return c_pi_from_quat(quat_from_dcm(c_pi.T))


def _sec(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_star_tracker_node_matches_model_and_schedule(truth):
    truth_at = truth
    from balloon_common import topics
    from balloon_sensors.nodes import StarTrackerNode

    steps = 151  # 1.5 s
    got, node = _run(StarTrackerNode, steps, truth_at)
    msgs = got[topics.STAR_TRACKER]
    model = StarTracker(node.config)
    expected = [
        model.sample(k * DT_PLANT, _roundtrip(truth_at(k * DT_PLANT)["C_PI"]))
        for k in range(0, steps, 25)
    ]
    expected = [m for m in expected if m.t_available <= (steps - 1) * DT_PLANT + 1e-9]
    assert len(msgs) == len(expected) == 6
    for msg, m in zip(msgs, expected, strict=True):
        assert _sec(msg.header.stamp) == pytest.approx(m.stamp, abs=1e-9)
        assert _sec(msg.publish_stamp) == pytest.approx(m.stamp + 0.1, abs=1e-9)
        q = [msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w]
        np.testing.assert_array_equal(q, m.quaternion)
        np.testing.assert_array_equal(msg.orientation_covariance, m.covariance)
        assert msg.valid and msg.status == msg.STATUS_OK
        assert msg.header.frame_id == "star_tracker"
    assert [m.seq for m in msgs] == list(range(6))
    syncs = got[topics.SENSOR_SYNC]
    assert [round(_sec(s.header.stamp) / 0.05) for s in syncs] == list(range(31))
    for s in syncs:  # frames published by t_k: exposure + 0.1 s <= t_k
        t_k = _sec(s.header.stamp)
        assert s.topics == [topics.STAR_TRACKER] and s.node == "star_tracker_node"
        assert list(s.published) == [sum(m.stamp + 0.1 <= t_k + 1e-9 for m in expected)]


def test_encoder_and_imu_nodes_match_models(truth):
    truth_at = truth
    from balloon_common import topics
    from balloon_sensors.nodes import EncoderNode, ImuNode

    steps = 41
    got, node = _run(EncoderNode, steps, truth_at)
    model = RotaryEncoder(node.config)
    msgs = got[topics.ENCODER]
    assert len(msgs) == 9
    for i, msg in enumerate(msgs):
        t = 0.05 * i
        m = model.sample(t, truth_at(t)["angles"])
        assert _sec(msg.header.stamp) == pytest.approx(t, abs=1e-9)
        np.testing.assert_array_equal(msg.counts, m.counts)
        np.testing.assert_array_equal(msg.angle, m.angle)
        assert msg.counts_per_rev == 2**20 and msg.resolution == m.resolution
        np.testing.assert_array_equal(msg.variance, m.variance)

    got, node = _run(ImuNode, steps, truth_at)
    model = Imu(node.config)
    imu, mag = got[topics.IMU], got[topics.MAG]
    assert len(imu) == len(mag) == steps
    for k in range(steps):
        tr = truth_at(k * DT_PLANT)
        m, b = model.sample(k * DT_PLANT, tr["omega_P"], tr["f_P"], _roundtrip(tr["C_PI"]))
        w = imu[k].angular_velocity
        w, a, f = imu[k].angular_velocity, imu[k].linear_acceleration, mag[k].magnetic_field
        np.testing.assert_array_equal([w.x, w.y, w.z], m.angular_velocity)
        np.testing.assert_array_equal([a.x, a.y, a.z], m.linear_acceleration)
        np.testing.assert_array_equal([f.x, f.y, f.z], b.magnetic_field)
        assert imu[k].orientation_covariance[0] == -1.0
    syncs = got[topics.SENSOR_SYNC]
    assert syncs[-1].topics == [topics.IMU, topics.MAG] and list(syncs[-1].published) == [41, 41]


def test_invalid_parameter_refused_naming_parameter_value_range():
    from balloon_sensors.nodes import StarTrackerNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    try:
        bad = [Parameter("star_tracker.rate_hz", Parameter.Type.DOUBLE, 10.0)]
        with pytest.raises(ValueError, match=r"star_tracker\.rate_hz: 10\.0 .*\[2\.0, 6\.0\]"):
            StarTrackerNode(context=context, parameter_overrides=bad)
        bad = [Parameter("star_tracker.outage_windows_s", Parameter.Type.DOUBLE_ARRAY, [1.0])]
        with pytest.raises(ValueError, match="even number"):
            StarTrackerNode(context=context, parameter_overrides=bad)
        bad = [Parameter("star_tracker.rate_hzz", Parameter.Type.DOUBLE, 4.0)]
        with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['star_tracker.rate_hzz'\]"):
            StarTrackerNode(context=context, parameter_overrides=bad)
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("main", ["main_star_tracker", "main_encoder", "main_imu", "main_sensors"])
def test_console_main_with_params_file(main, capsys, monkeypatch):
    """The shipped YAML loads in every node's main(); a bad value returns 2 with one line."""
    import threading

    import balloon_sensors.nodes as nodes

    monkeypatch.setenv("ROS_DOMAIN_ID", str(DOMAIN))  # never talk to a run on the default domain
    group = {
        "main_star_tracker": "star_tracker",
        "main_encoder": "encoder",
        "main_imu": "imu",
        "main_sensors": "imu",
    }
    args = ["node", "--ros-args", "--params-file", str(default_config_path())]
    timer = threading.Timer(1.0, rclpy.shutdown)  # the default context main() initialised
    timer.start()
    try:
        assert getattr(nodes, main)(args) == 0
    finally:
        timer.cancel()
    assert getattr(nodes, main)([*args, "-p", f"{group[main]}.rate_hz:=5000.0"]) == 2
    err = capsys.readouterr().err
    assert f"error: {group[main]}.rate_hz: 5000.0 is not in the valid range" in err


def test_star_tracker_node_outage_and_dropout(truth):
    """Outage frames are published invalid (NaN, STATUS_OUTAGE); dropped frames are absent."""
    from balloon_common import topics
    from balloon_sensors.nodes import StarTrackerNode

    overrides = [
        Parameter("star_tracker.outage_windows_s", Parameter.Type.DOUBLE_ARRAY, [0.5, 1.0]),
        Parameter(
            "star_tracker.faults", Parameter.Type.STRING, "kind=dropout t_start=1.0 t_end=1.25"
        ),
    ]
    got, _ = _run(StarTrackerNode, 151, truth, overrides)
    msgs = got[topics.STAR_TRACKER]
    stamps = [round(_sec(m.header.stamp), 6) for m in msgs]
    assert stamps == [0.0, 0.25, 0.5, 0.75, 1.25]  # 1.0 dropped; 1.5 due at 1.6 s
    for m, t in zip(msgs, stamps, strict=True):
        outage = 0.5 <= t < 1.0
        assert m.valid is not outage
        assert m.status == (m.STATUS_OUTAGE if outage else m.STATUS_OK)
        assert np.all(np.isnan([m.orientation.x, m.orientation.w])) == outage
        assert (m.orientation_covariance[0] == -1.0) == outage
    assert [m.seq for m in msgs] == list(range(5))  # publisher counter: no gap visible


@pytest.mark.parametrize("per_message", [1, 5])
def test_sensor_suite_equals_the_three_nodes(truth, per_message):
    """``sensors_node`` (the three models in one process, one truth subscription and one sync)
    publishes on every topic exactly what the single-sensor nodes publish, message for message,
    whether the truth comes a step or a control period per message; its sync lists all four
    topics with their counts."""
    from balloon_common import topics
    from balloon_sensors.nodes import EncoderNode, ImuNode, SensorSuiteNode, StarTrackerNode

    steps = 131
    suite, node = _run(SensorSuiteNode, steps, truth, per_message=per_message)
    assert node.get_name() == "sensors_node"
    singles = {}
    for cls in (StarTrackerNode, EncoderNode, ImuNode):
        got, _ = _run(cls, steps, truth, per_message=5)
        singles.update({k: v for k, v in got.items() if k != topics.SENSOR_SYNC and v})
    assert set(singles) == {topics.STAR_TRACKER, topics.ENCODER, topics.IMU, topics.MAG}
    for topic, msgs in singles.items():
        assert len(suite[topic]) == len(msgs) > 0, topic
        assert suite[topic] == msgs, topic  # rosidl messages compare field by field
    syncs = suite[topics.SENSOR_SYNC]
    assert len(syncs) == (steps - 1) // 5 + 1
    last = syncs[-1]
    assert last.node == "sensors_node"
    assert last.topics == [topics.STAR_TRACKER, topics.ENCODER, topics.IMU, topics.MAG]
    assert list(last.published) == [len(singles[t]) for t in last.topics]


def test_truth_with_another_dt_plant_or_malformed_is_refused(truth):
    """A truth message whose dt_plant differs from the node's, or whose arrays do not hold n
    rows, is logged and not sampled."""
    from balloon_common import topics
    from balloon_sensors.nodes import ImuNode

    over = [Parameter("dt_plant", Parameter.Type.DOUBLE, 0.02),
            Parameter("dt_control", Parameter.Type.DOUBLE, 0.1)]  # fmt: skip
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    try:
        node = ImuNode(context=context, parameter_overrides=over)
        node._on_truth(_truth_msg([0, 1, 2], truth))
        assert node.n_states == 0 and node._published[topics.IMU] == 0
        node.dt_plant = DT_PLANT
        bad = _truth_msg([0, 1, 2], truth)
        bad.omega_p = list(bad.omega_p)[:-1]  # a malformed message is logged and not sampled
        node._on_truth(bad)
        assert node.n_states == 0
        node._on_truth(_truth_msg([0, 1, 2], truth))
        assert node.n_states == 3 and node._published[topics.IMU] == 3
    finally:
        rclpy.try_shutdown(context=context)
