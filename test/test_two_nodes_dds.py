"""Two nodes as separate OS processes exchange balloon_msgs over DDS, and stop cleanly.

The plant node (real-time mode) publishes /plant/state and /plant/sensor_truth; the IMU node,
another process, turns the latter into sensor_msgs/Imu. The test listens to both and checks
their content against physics (truth stamps on the 10 ms grid with a counter without gaps, each
written at its own wall time, the
IMU reading the truth it was given within its error budget, gravity along payload z), then
stops both with SIGINT and checks their exit codes and that no process is left behind.
"""

import math
import signal
import time

import numpy as np
import pytest
import rclpy
from conftest import ROOT
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Imu

from balloon_common import topics
from balloon_common.qos import DATA_QOS
from balloon_msgs.msg import PlantState

PLANT = ROOT / "install/balloon_plant/lib/balloon_plant/plant_node"
IMU = ROOT / "install/balloon_sensors/lib/balloon_sensors/imu_node"


@pytest.fixture
def listener(ros_env, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", ros_env["ROS_DOMAIN_ID"])
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("system_test_listener", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        yield node, ex
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_plant_and_imu_processes_exchange_messages(procs, ros_env, tmp_path, listener):
    node, ex = listener
    states, imus, written = [], [], []

    def on_state(m, info):
        states.append(m)
        written.append(info["source_timestamp"])  # [ns] wall clock when the plant wrote it

    node.create_subscription(PlantState, topics.PLANT_STATE, on_state, DATA_QOS)
    node.create_subscription(Imu, topics.IMU, imus.append, DATA_QOS)

    imu = procs.start(
        [str(IMU), "--ros-args", "-p", "use_sim_time:=true"], ros_env, tmp_path / "imu.log"
    )
    # real time, no lock-step: the plant waits for its subscribers (us on /plant/state, the
    # IMU node on /plant/sensor_truth)
    plant = procs.start(
        [
            str(PLANT),
            "--ros-args",
            "-p",
            "realtime:=true",
            "-p",
            "expected_subscribers:=1",
            "-p",
            "expected_truth_subscribers:=1",
            "-p",
            "duration:=60.0",
            "-p",
            "damper:=false",
        ],
        ros_env,
        tmp_path / "plant.log",
    )
    deadline = time.monotonic() + 60.0
    while (len(states) < 150 or len(imus) < 100) and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.1)
        assert plant.poll() is None, (tmp_path / "plant.log").read_text()
        assert imu.poll() is None, (tmp_path / "imu.log").read_text()
    assert len(states) >= 150 and len(imus) >= 100, (len(states), len(imus))

    # plant truth: consecutive counter, stamps on the 10 ms grid, at rest (no actuator command)
    seqs = np.array([m.seq for m in states])
    assert np.all(np.diff(seqs) == 1)
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in states])
    np.testing.assert_allclose(np.diff(stamps), 0.01, atol=1e-9)
    assert all(m.damper_fitted is False for m in states)
    # real time paces every plant step: state k is written when the wall clock reaches its
    # sim time (it was: the five steps of a control period at once, 4 of 5 gaps below 1 ms,
    # the truth up to 40 ms ahead of the wall clock). A step held up on a shared machine is
    # caught up by short gaps (CI once stalled 0.2 s at start, so 23 % of the gaps were short),
    # so the check is on lateness, not on gaps: wall minus sim time of each state, less its
    # minimum over the run (the pacing anchor) is 0 for a paced state and a few ms after a
    # stall; with bursts of five its median would be 20 ms, the truth running ahead.
    offset = np.array(written) * 1e-9 - stamps
    lateness = offset - offset.min()
    assert np.median(lateness) < 0.01, np.percentile(lateness, [10, 50, 90])
    gaps = np.diff(np.array(written)) * 1e-9
    assert np.median(gaps) > 0.005, np.sort(gaps)[:20]  # bursts: median gap below 1 ms
    assert max(abs(m.delta_1) for m in states) == 0.0
    # IMU vs truth of the same stamp (the IMU samples the truth it received): the accelerometer
    # reads the plant's specific force within bias + noise (KVH-1775 class: a few mg), the gyro
    # its angular velocity within a few deg/h; gravity dominates: ~ +g (9.68 at 40 km) along z.
    truth = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in states}
    pairs = [
        (truth[k], m) for m in imus if (k := (m.header.stamp.sec, m.header.stamp.nanosec)) in truth
    ]
    assert len(pairs) >= 50
    f_true = np.array(
        [[t.specific_force_imu.x, t.specific_force_imu.y, t.specific_force_imu.z] for t, _ in pairs]
    )
    f_meas = np.array(
        [
            [m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
            for _, m in pairs
        ]
    )
    assert 9.0 < np.median(f_true[:, 2]) < 10.4  # gravity plus the vertical-wind accelerations
    np.testing.assert_allclose(f_meas, f_true, atol=0.05)
    w_true = np.array([[t.omega_p.x, t.omega_p.y, t.omega_p.z] for t, _ in pairs])
    w_meas = np.array(
        [[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for _, m in pairs]
    )
    np.testing.assert_allclose(w_meas, w_true, atol=1e-3)
    assert all(m.header.frame_id == "payload" for m in imus)
    assert all(math.isfinite(m.angular_velocity.x) for m in imus)

    # clean stop of both processes, in order, with their exit codes
    assert procs.stop(plant, signal.SIGINT) == 0, (tmp_path / "plant.log").read_text()
    assert procs.stop(imu, signal.SIGINT) == 0, (tmp_path / "imu.log").read_text()
    assert plant.poll() is not None and imu.poll() is not None
