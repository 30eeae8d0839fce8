"""A lock-stepped plant (a real plant_node process) paces itself with the nodes outside the loop.

This test node plays the controller (it answers every /plant/actuator_state t_k with the
/actuator/command t_k the plant waits for) and a slow arbiter: its /arbiter/progress advances by
one control tick every 40 ms of wall time, while the plant alone could fly a tick in ~1 ms. The
plant must then never be more than ``arbiter_max_lag`` of sim time ahead of the newest
/arbiter/progress it could have received (else, in a SIL run, the arbiter's and recorder's queues
would overflow and lose messages: docs/architecture.md, "Lock-step protocol"), and must use the
lag it is given (not wait for each status), and it must not end the run before the follower
has reached its last tick. A follower that stops advancing is named, and the plant exits 3, as it
does for a silent controller.
"""

import re
import time

import pytest
import rclpy
from conftest import ROOT
from rclpy.executors import SingleThreadedExecutor

from balloon_common import topics
from balloon_common.qos import DATA_QOS, FOLLOWER_QOS, OUTPUT_QOS
from balloon_msgs.msg import ActuatorCommand, ActuatorState, Progress

PLANT = ROOT / "install/balloon_plant/lib/balloon_plant/plant_node"
DT = 0.05  # control period [s]
LAG = 0.5  # arbiter_max_lag given to the plant [s sim]
STEP_WALL = 0.04  # the slow follower advances a tick per this [s wall] (10 ticks of lag: 0.4 s,
# more than the plant's 0.3 s drain at the end of a run)


def _sec(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class _LoopAndFollower:
    """Controller stand-in and a slow /arbiter/progress publisher, in this test process."""

    def __init__(self, ctx, stop_at: float | None) -> None:
        self.node = rclpy.create_node("pacing_test", context=ctx)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.cmd = self.node.create_publisher(ActuatorCommand, topics.ACTUATOR_COMMAND, OUTPUT_QOS)
        self.status = self.node.create_publisher(Progress, topics.ARBITER_PROGRESS, FOLLOWER_QOS)
        self.node.create_subscription(ActuatorState, topics.ACTUATOR_STATE, self._on_act, DATA_QOS)
        self.ticks: list[tuple[float, float]] = []  # (wall, stamp) of each actuator state
        # (monotonic wall, stamp, system time: the clock of the plant's log lines) of each
        self.published: list[tuple[float, float, float]] = []
        self.next_status = 0.0
        self.stop_at = stop_at
        self.node.create_timer(STEP_WALL, self._on_timer)

    def _on_act(self, msg: ActuatorState) -> None:
        self.ticks.append((time.monotonic(), _sec(msg.header.stamp)))
        out = ActuatorCommand()
        out.header.stamp = msg.header.stamp
        out.seq = len(self.ticks) - 1
        self.cmd.publish(out)

    def _on_timer(self) -> None:
        # one tick further per STEP_WALL, never past the newest tick seen, never past stop_at
        if not self.ticks or self.next_status > self.ticks[-1][1] + 1e-9:
            return
        if self.stop_at is not None and self.next_status > self.stop_at + 1e-9:
            return
        m = Progress()
        sec = round(self.next_status / DT) * DT
        m.header.stamp.sec = int(sec)
        m.header.stamp.nanosec = round((sec - int(sec)) * 1e9)
        self.status.publish(m)
        # the plant may read it from now on (stamp the record after the publish returns)
        self.published.append((time.monotonic(), sec, time.time()))
        self.next_status += DT

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()


@pytest.fixture
def loop(ros_env, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", ros_env["ROS_DOMAIN_ID"])
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    made = []

    def make(stop_at=None):
        made.append(_LoopAndFollower(ctx, stop_at))
        return made[-1]

    try:
        yield make
    finally:
        for x in made:
            x.close()
        rclpy.shutdown(context=ctx)


def _plant(procs, ros_env, log, duration, command_timeout):
    return procs.start(
        [
            str(PLANT),
            "--ros-args",
            *("-p", f"duration:={duration}"),
            *("-p", "damper:=false"),
            *("-p", "expected_subscribers:=0"),
            *("-p", "expected_truth_subscribers:=0"),
            *("-p", "expected_sensor_nodes:=0"),
            *("-p", "settle_time:=0.5"),
            *("-p", f"command_timeout:={command_timeout}"),
            *("-p", f"arbiter_max_lag:={LAG}"),
        ],
        ros_env,
        log,
    )


def _fly(sim: _LoopAndFollower, plant, timeout: float = 90.0) -> int | None:
    """Serve the plant (commands, follower progress) until it exits; its exit code."""
    deadline = time.monotonic() + timeout
    while plant.poll() is None and time.monotonic() < deadline:
        sim.ex.spin_once(timeout_sec=0.005)
    return plant.poll()


def test_plant_runs_at_most_the_allowed_lag_ahead_of_a_slow_follower(
    procs, ros_env, tmp_path, loop
):
    sim = loop()
    log = tmp_path / "plant.log"
    plant = _plant(procs, ros_env, log, duration=2.5, command_timeout=10.0)
    assert _fly(sim, plant) == 0, log.read_text()
    # at the end the plant waits until the follower has reached the last tick, 2.5 s, before
    # it says DONE (its log lines carry the system time)
    done = re.search(r"\[(\d+\.\d+)\] \[plant\]: DONE", log.read_text())
    last = [w for _, s, w in sim.published if s >= 2.5 - 1e-9]
    assert done and last and last[0] < float(done.group(1)), (done, sim.published[-3:])
    text = log.read_text()
    n_ticks = round(2.5 / DT)
    assert len(sim.ticks) == n_ticks + 1, (len(sim.ticks), text)
    # every actuator state t_{k+1} comes after the plant stepped past t_k, which it may do
    # only once a status >= t_k - LAG existed
    ahead = []
    for wall, stamp in sim.ticks:
        seen = [s for w, s, _ in sim.published if w <= wall]
        newest = seen[-1] if seen else float("-inf")
        if stamp - DT - LAG > 1e-9:
            assert newest >= stamp - DT - LAG - 1e-9, (stamp, newest)
        if seen:
            ahead.append(stamp - newest)
    # and it used its lag: ahead by up to LAG + one tick, not waiting for every status
    assert max(ahead) >= LAG - 1e-9, max(ahead)
    m = re.search(r"waited for .*?/arbiter/progress (\d+) times", text)
    assert m and int(m.group(1)) > 10, text
    # slow follower: 1 tick per STEP_WALL -> the 50 ticks took at least ~40 of them
    flight = sim.ticks[-1][0] - sim.ticks[0][0]
    assert flight > (n_ticks - LAG / DT) * STEP_WALL * 0.8, flight


def test_a_follower_that_stops_is_named_and_the_plant_exits_3(procs, ros_env, tmp_path, loop):
    sim = loop(stop_at=1.0)
    log = tmp_path / "plant.log"
    plant = _plant(procs, ros_env, log, duration=10.0, command_timeout=1.5)
    assert _fly(sim, plant) == 3, log.read_text()
    text = log.read_text()
    assert "/arbiter/progress has not reached t = 1.050 s within 1.5 s (it is at 1.000 s)" in text
    # it stopped at the first tick past the allowed lag: t = 1.0 + LAG + one tick at most
    assert sim.ticks[-1][1] <= 1.0 + LAG + DT + 1e-9, sim.ticks[-1]
