"""ROS 2 shell of the plant simulator: owns sim time, publishes truth, applies commands.

The node converts messages, holds parameters and runs the schedule of docs/architecture.md;
the physics is :class:`balloon_plant.sim.Plant`. Parameters: every entry of
:data:`balloon_plant.params.PARAM_SPECS` (validated there, in one place) plus the node's own
(:data:`NODE_PARAMS`) and initial offsets ``ic.<coordinate>`` / ``ic.<coordinate>_dot``.

Modes
- lock-step (default): advance one control period only once the command stamped at the
  current control tick has arrived; if it does not come within ``command_timeout`` wall
  seconds, name the silent topic and exit with code 3. Nor run more than ``recorder_max_lag``
  / ``arbiter_max_lag`` of sim time ahead of the nodes outside the loop that are in the graph
  (their /recorder/progress and /arbiter/progress): if the loop outran them,
  their transport queues and reader histories would overflow and lose messages; a follower
  that stays behind for ``command_timeout`` is named and the run exits with code 3 too.
- real time (``realtime: true``): pace plant steps with the wall clock and hold the latest
  command (zero-order hold), never wait; with no command newer than ``command_watchdog`` the
  stepper driver's watchdog brakes the carriage to rest (:mod:`balloon_plant.watchdog`).
"""

from __future__ import annotations

import math
import sys
import time
from array import array
from collections import OrderedDict

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion, Vector3
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from balloon_common import topics
from balloon_common.cdr import WriterCache, checked_writer
from balloon_common.ledger import CountingNode
from balloon_common.node_util import (
    RESTART_GRACE,
    IdleGc,
    LeanExecutor,
    PublisherGuard,
    intra_process_enabled,
    refuse_unknown_parameters,
    run_node,
    sec_nsec,
    sec_to_stamp,
)
from balloon_common.pacing import FollowerPacer
from balloon_common.qos import CLOCK_QOS, DATA_QOS, DECISION_QOS
from balloon_common.requirement import TILT_MAX_DEG, TILT_RATE_MAX_DEG_S
from balloon_msgs.msg import (
    ActuatorCommand,
    ActuatorState,
    DisturbanceTruth,
    PlantState,
    ReleaseCommand,
    ReleaseTruth,
    SensorTruth,
)

from .initial import initial_state, rotation_to_quaternion
from .params import PARAM_SPECS, PlantParams
from .sim import Plant
from .watchdog import CommandWatchdog

__all__ = ["NODE_PARAMS", "PlantNode", "main", "run_with"]

# name: (default, low, high, description); validated in PlantNode._node_params
NODE_PARAMS: dict[str, tuple[float, float, float, str]] = {
    "dt_control": (0.05, 1e-3, 10.0, "[s] control period; commands are expected at its ticks"),
    "duration": (300.0, 0.0, 1e7, "[s] sim time to run; 0 = until stopped"),
    "command_timeout": (10.0, 0.01, 3600.0, "[s wall] lock-step: wait for a command at most"),
    "startup_timeout": (60.0, 0.1, 3600.0, "[s wall] wait for subscribers/command publisher"),
    "expected_subscribers": (1, 0, 100, "[-] subscribers of /plant/state to wait for"),
    "expected_truth_subscribers": (
        2,
        0,
        100,
        "[-] subscribers of /plant/sensor_truth to wait for (sensor nodes + recorder)",
    ),
    "expected_sensor_nodes": (1, 0, 100, "[-] lock-step: /sensors/sync publishers to wait for"),
    "expected_actuator_subscribers": (1, 0, 100, "[-] lock-step: matched /plant/actuator_state"),
    "settle_time": (1.0, 0.0, 60.0, "[s wall] after discovery, before the first step"),
    "realtime_factor": (1.0, 0.01, 1000.0, "[-] real-time mode: sim seconds per wall second"),
    "command_watchdog": (
        0.5,
        0.0,
        60.0,
        "[s sim] real time: brake the carriage to rest when no command is newer (0 = off)",
    ),
    "watchdog_brake_accel": (0.5, 0.01, 10.0, "[m/s^2] real time: watchdog deceleration"),
    # lock-step pacing with the nodes outside the loop (module docstring): the recorder's
    # Fast DDS shared-memory port holds 512 messages of every topic (~24 per tick); the
    # arbiter's reader histories hold 200 ticks (10 s)
    "recorder_max_lag": (
        0.25,
        0.0,
        1e4,
        "[s sim] lock-step: run at most this far ahead of the recorder's /recorder/progress when"
        " it is in the graph (0 = do not pace)",
    ),
    "arbiter_max_lag": (
        2.0,
        0.0,
        1e4,
        "[s sim] lock-step: run at most this far ahead of the arbiter's /arbiter/progress when it"
        " is in the graph (0 = do not pace)",
    ),
}
NODE_FLAGS: dict[str, tuple[bool, str]] = {
    "realtime": (False, "pace with the wall clock instead of lock-step"),
    "damper": (True, "fit the ball-in-bowl damper on the payload platform"),
    "linear": (False, "integrate the linear model instead of the nonlinear one"),
    "stop_on_release": (False, "end the run at the release instant"),
}
_TRUTH_HISTORY = 400  # control ticks kept to judge a late release command (20 s at 20 Hz)
#: the nodes outside the lock-step loop whose balloon_msgs/Progress the plant paces with, and
#: the parameter of how far the plant may run ahead of each
FOLLOWERS = {
    topics.RECORDER_PROGRESS: "recorder_max_lag",
    topics.ARBITER_PROGRESS: "arbiter_max_lag",
}


def _vec(v) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


class _TruthRow:
    """Row i of a TruthBatch with the attribute names of PlantTruth (what publish_step reads)."""

    __slots__ = ("C_PI", "encoder", "energy", "omega_P", "q", "qd", "specific_force_P", "tilt",
                 "tilt_rate")  # fmt: skip

    def __init__(self, b, i: int) -> None:
        self.q, self.qd, self.C_PI = b.q[i], b.qd[i], b.C_PI[i]
        self.omega_P, self.specific_force_P = b.omega_P[i], b.specific_force_P[i]
        self.encoder, self.tilt, self.tilt_rate = b.encoder[i], b.tilt[i], b.tilt_rate[i]
        self.energy = b.energy[i]


def _sensor_truth_template(n: int) -> SensorTruth:
    """A /plant/sensor_truth of n rows (the shape of its CDR writer)."""
    st = SensorTruth()
    st.header.frame_id = "world"
    st.orientation_p = array("d", [0.0] * (4 * n))
    st.omega_p = array("d", [0.0] * (3 * n))
    st.specific_force_imu = array("d", [0.0] * (3 * n))
    st.tether_to_payload = array("d", [0.0] * (2 * n))
    return st


class PlantNode(CountingNode):
    """Plant simulator node (see module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("plant", **kwargs)
        physics = {}
        for name, spec in PARAM_SPECS.items():
            desc = ParameterDescriptor(
                description=f"[{spec.unit}] {spec.description}; valid [{spec.lo}, {spec.hi}]",
                dynamic_typing=True,
            )
            default = int(spec.default) if spec.integer else float(spec.default)
            physics[name] = self.declare_parameter(name, default, desc).value
        self.params = PlantParams.from_dict(physics)  # ValueError names param, value, range
        node = {}
        for name, (default, lo, hi, text) in NODE_PARAMS.items():
            val = self.declare_parameter(
                name, default, ParameterDescriptor(description=text, dynamic_typing=True)
            ).value
            if isinstance(val, bool) or not isinstance(val, int | float) or not lo <= val <= hi:
                raise ValueError(
                    f"plant parameter {name} = {val!r} out of range: valid [{lo}, {hi}]"
                )
            node[name] = val
        for name, (default, text) in NODE_FLAGS.items():
            val = self.declare_parameter(name, default, ParameterDescriptor(description=text)).value
            if not isinstance(val, bool):
                raise ValueError(f"plant parameter {name} = {val!r} must be true or false")
            node[name] = val
        self.cfg = node
        self.plant = Plant(self.params, damper=node["damper"], linear=node["linear"])
        ic = {}
        for coord in self.plant.coords:
            for key in (f"ic.{coord}", f"ic.{coord}_dot"):
                ic[key[3:]] = float(
                    self.declare_parameter(
                        key, 0.0, ParameterDescriptor(description=f"initial offset of {key[3:]}")
                    ).value
                )
        refuse_unknown_parameters(self)
        self.plant.reset(initial_state(self.plant, ic))

        dt_plant = self.params.dt_plant
        ratio = node["dt_control"] / dt_plant
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"plant parameter dt_control = {node['dt_control']!r} must be a whole multiple "
                f"of dt_plant = {dt_plant!r}"
            )
        self.steps_per_tick = round(ratio)
        self.dt_ns = round(dt_plant * 1e9)
        self.watchdog = CommandWatchdog(
            node["command_watchdog"], node["watchdog_brake_accel"], self.params.K_delta
        )
        self.step = 0
        self.seq = {k: 0 for k in ("state", "truth", "act", "dist", "rel")}
        # rows of the pending /plant/sensor_truth (the steps since the last control tick)
        self._st_first: int | None = None
        self._st: tuple[list[float], ...] = ([], [], [], [])
        self._staged: list[PlantState] = []  # lock-step: states of the period, not yet sent
        self._tick_truth: _TruthRow | None = None  # lock-step: the tick's row of the batch
        self.u = np.zeros(2)
        self.commands: dict[int, np.ndarray] = {}
        self.history: OrderedDict[int, tuple] = OrderedDict()
        self.release_done = False
        self.stop_requested = False

        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
        self.pub_state = self.create_publisher(PlantState, topics.PLANT_STATE, DATA_QOS)
        self.pub_truth = self.create_publisher(SensorTruth, topics.SENSOR_TRUTH, DATA_QOS)
        self.pub_act = self.create_publisher(ActuatorState, topics.ACTUATOR_STATE, DATA_QOS)
        self.pub_dist = self.create_publisher(DisturbanceTruth, topics.DISTURBANCE_TRUTH, DATA_QOS)
        self.pub_rel = self.create_publisher(ReleaseTruth, topics.RELEASE_TRUTH, DECISION_QOS)
        self._writers()
        self.sub_cmd = self.create_subscription(
            ActuatorCommand, topics.ACTUATOR_COMMAND, self._on_cmd, DATA_QOS
        )
        self.create_subscription(
            ReleaseCommand, topics.DROP_RELEASE, self._on_release, DECISION_QOS
        )
        # one controller and one arbiter: a second one is another flight in this domain
        self.guard = PublisherGuard(
            self,
            {topics.ACTUATOR_COMMAND: 1, topics.DROP_RELEASE: 1},
            grace=RESTART_GRACE if node["realtime"] else 0.0,  # real time resumes a restart
        )
        # lock-step pacing with the nodes outside the loop (see the module docstring)
        lags: dict[str, int] = {}
        for topic, lag_param in FOLLOWERS.items():
            lag_ns = 0 if node["realtime"] else round(node[lag_param] * 1e9)
            if topic == topics.ARBITER_PROGRESS and node["stop_on_release"]:
                # the run ends at the release: keep the arbiter within a tick, so that it ends
                # a tick or two after it, not up to arbiter_max_lag later
                lag_ns = min(lag_ns, round(node["dt_control"] * 1e9))
            lags[topic] = lag_ns
        self.pacer = FollowerPacer(self, lags)

    # -- callbacks ---------------------------------------------------------------------------
    def _stamp_step(self, stamp) -> int:
        return round((stamp.sec * 1_000_000_000 + stamp.nanosec) / self.dt_ns)

    def _on_cmd(self, msg: ActuatorCommand) -> None:
        u = np.array(msg.u, dtype=float)
        if not np.all(np.isfinite(u)):
            self.get_logger().error(f"command seq {msg.seq} has non-finite u {u}: holding u = 0")
            u = np.zeros(2)
        k = self._stamp_step(msg.header.stamp)
        self.commands[k] = u
        if self.cfg["realtime"]:
            self.u = u
            self.watchdog.command(k * self.params.dt_plant)

    def pace(self, executor, final: bool = False) -> str | None:
        """Lock-step: wait for the followers before stepping past the current tick
        (:meth:`FollowerPacer.wait`; ``final``: the run's last tick)."""
        return self.pacer.wait(
            executor, self.step * self.dt_ns, self.cfg["command_timeout"], final=final
        )

    def _on_release(self, msg: ReleaseCommand) -> None:
        self.guard.check(strict=(topics.DROP_RELEASE,))  # a foreign arbiter's: the run stops
        if self.release_done:
            self.get_logger().warn("second release command ignored (the capsule is gone)")
            return
        k = self._stamp_step(msg.header.stamp)
        if k not in self.history:
            self.get_logger().error(f"release stamped step {k} is outside the truth history")
            return
        tilt, rate, quat, omega, delta = self.history[k]
        quat = Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3])
        omega = _vec(omega)
        lim_t, lim_r = math.radians(TILT_MAX_DEG), math.radians(TILT_RATE_MAX_DEG_S)
        out = ReleaseTruth()
        out.header.stamp = sec_to_stamp(k * self.params.dt_plant)
        out.header.frame_id = "world"
        out.seq = self.seq["rel"]
        self.seq["rel"] += 1
        out.capsule_tilt, out.capsule_tilt_rate = tilt, rate
        out.tilt_limit, out.tilt_rate_limit = lim_t, lim_r
        out.requirement_met = bool(tilt < lim_t and rate < lim_r)
        out.orientation_p = quat
        out.omega_p = omega
        out.delta = [float(delta[0]), float(delta[1])]
        self.pub_rel.publish(out)
        self.release_done = True
        self.get_logger().info(
            f"RELEASE at t={k * self.params.dt_plant:.2f} s: true tilt "
            f"{math.degrees(tilt):.3f} deg, rate {math.degrees(rate):.4f} deg/s, "
            f"requirement {'MET' if out.requirement_met else 'NOT met'} ({msg.reason})"
        )
        if self.cfg["stop_on_release"]:
            self.stop_requested = True

    # -- publishing --------------------------------------------------------------------------
    def _writers(self) -> None:
        """CDR writers of the per-step and per-tick topics (balloon_common.cdr; None: publish
        message objects). /plant/sensor_truth has one per row count (1 at t = 0 and in real
        time, the steps of a control period after)."""
        warn = self.get_logger().warn
        tmpl = PlantState()
        tmpl.header.frame_id = "world"
        self._w_state = checked_writer(tmpl, warn)
        a = ActuatorState()
        a.header.frame_id = "payload"
        self._w_act = checked_writer(a, warn)
        d = DisturbanceTruth()
        d.header.frame_id = "world"
        self._w_dist = checked_writer(d, warn)
        self._w_clock = checked_writer(Clock(), warn)
        self._w_truth = WriterCache(_sensor_truth_template, warn)

    def _state(self, tr) -> tuple:
        """The /plant/state of the current step from its truth ``tr`` (CDR bytes, or a message
        when no writer) and its history entry; its sensor-truth row is appended to the
        pending /plant/sensor_truth."""
        sec, nanosec = sec_nsec(self.step * self.params.dt_plant)
        seq = self.seq["state"]
        self.seq["state"] += 1
        n = self.plant.nq
        q, qd = tr.q.tolist(), tr.qd.tolist()
        quat = rotation_to_quaternion(tr.C_PI)
        omega = tr.omega_P.tolist()
        sf = tr.specific_force_P.tolist()
        enc = tr.encoder.tolist()
        xi = (q[13], q[14]) if n == 15 else (0.0, 0.0)
        xid = (qd[13], qd[14]) if n == 15 else (0.0, 0.0)
        tilt, rate = float(tr.tilt), float(tr.tilt_rate)
        if self._st_first is None:
            self._st_first = self.step
        sq, so, sf_rows, se = self._st
        sq.extend(quat)
        so.extend(omega)
        sf_rows.extend(sf)
        se.extend(enc)
        values = (sec, nanosec, seq, *q[:13], *qd[:13], n == 15, *xi, *xid, *quat, *omega,
                  *sf, *enc, tilt, rate, float(tr.energy))  # fmt: skip
        hist = (tilt, rate, quat, omega, (q[11], q[12]))
        if self._w_state is not None:
            return self._w_state.pack(values), hist
        m = PlantState()
        m.header.stamp = sec_to_stamp(self.step * self.params.dt_plant)
        m.header.frame_id = "world"
        m.seq = seq
        (m.x_i, m.y_i, m.z_i, m.phi_b, m.theta_b, m.psi_b, m.phi_t, m.theta_t, m.phi_p,
         m.theta_p, m.psi_p, m.delta_1, m.delta_2) = q[:13]  # fmt: skip
        (m.x_i_dot, m.y_i_dot, m.z_i_dot, m.phi_b_dot, m.theta_b_dot, m.psi_b_dot, m.phi_t_dot,
         m.theta_t_dot, m.phi_p_dot, m.theta_p_dot, m.psi_p_dot, m.delta_1_dot,
         m.delta_2_dot) = qd[:13]  # fmt: skip
        m.damper_fitted = n == 15
        m.xi, m.xi_dot = list(xi), list(xid)
        m.orientation_p = Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3])
        m.omega_p = _vec(omega)
        m.specific_force_imu = _vec(sf)
        m.tether_to_payload = enc
        m.capsule_tilt, m.capsule_tilt_rate, m.energy = tilt, rate, float(tr.energy)
        return m, hist

    def stage_step(self, tr) -> None:
        """Lock-step: build the state of the current (not a tick) step from its truth ``tr``
        now; it is published by the next :meth:`publish_step`, after the sensor truth."""
        self._staged.append(self._state(tr)[0])

    def publish_step(self, tr=None, between=None) -> None:
        """Publish /plant/state for the current step (``tr``: its truth, a
        :class:`~balloon_plant.sim.PlantTruth` or a row of a ``TruthBatch``; None: ask the
        plant) and /plant/sensor_truth (lock-step: on control ticks, the steps since the last
        tick; real time: every step); on control ticks also /clock, /plant/actuator_state and
        /plant/disturbance.

        Lock-step order: the sensor truth first (it starts the control chain: the sensors work
        while the plant publishes the rest), then the staged states of the period, /clock, this
        step's state and the tick's other topics (the recorder stamps each message with the
        last /clock it had: a step's state is stamped by the clock of its own period).
        Real time: the chain's inputs first (sensor truth, /clock, actuator state), then
        ``between()`` (the plant's run loop lets a composed chain's sensors and controller
        work on them at once, scripts/sil.sh --composed), then the records (state,
        disturbance)."""
        sec, nanosec = sec_nsec(self.step * self.params.dt_plant)
        tick = self.step % self.steps_per_tick == 0
        if tr is None:
            tr, self._tick_truth = self._tick_truth, None
        m, hist = self._state(self.plant.truth() if tr is None else tr)
        if self.cfg["realtime"]:
            self._publish_sensor_truth(sec, nanosec)
            if tick:
                self._publish_clock(sec, nanosec)
                self._publish_act(sec, nanosec, hist)
            if between is not None:
                between()
            self.pub_state.publish(m)
            if tick:
                self._publish_dist(sec, nanosec)
            return
        if tick:
            self._publish_sensor_truth(sec, nanosec)
        for staged in self._staged:
            self.pub_state.publish(staged)
        self._staged.clear()
        if tick:
            self._publish_clock(sec, nanosec)
        self.pub_state.publish(m)
        if tick:
            self._publish_act(sec, nanosec, hist)
            self._publish_dist(sec, nanosec)

    def _publish_clock(self, sec: int, nanosec: int) -> None:
        """/clock at the control rate, for sim-time consumers outside the loop (the recorder
        stamps the bag with it); the graph's nodes time their work by message stamps."""
        w = self._w_clock
        self.pub_clock.publish(
            w.pack((sec, nanosec)) if w else Clock(clock=Time(sec=sec, nanosec=nanosec))
        )

    def _publish_act(self, sec: int, nanosec: int, hist: tuple) -> None:
        """/plant/actuator_state of the tick; the tick's truth joins the release history."""
        self.history[self.step] = hist
        while len(self.history) > _TRUTH_HISTORY:
            self.history.popitem(last=False)
        act = self.plant.actuator_state()
        seq = self.seq["act"]
        self.seq["act"] += 1
        kd = self.params.K_delta
        delta, delta_dot = act.delta.tolist(), act.delta_dot.tolist()
        u_applied = [v / kd for v in act.accel.tolist()]
        at_stop = [bool(v) for v in act.at_stop.tolist()]
        rate_lim = [bool(v) for v in act.rate_limited.tolist()]
        if self._w_act is not None:
            self.pub_act.publish(
                self._w_act.pack(
                    (sec, nanosec, seq, *delta, *delta_dot, *u_applied, *at_stop, *rate_lim)
                )
            )
        else:
            a = ActuatorState()
            a.header.stamp = Time(sec=sec, nanosec=nanosec)
            a.header.frame_id = "payload"
            a.seq = seq
            a.delta, a.delta_dot, a.u_applied = delta, delta_dot, u_applied
            a.at_position_limit, a.at_rate_limit = at_stop, rate_lim
            self.pub_act.publish(a)

    def _publish_dist(self, sec: int, nanosec: int) -> None:
        """/plant/disturbance of the tick (simulator truth, for the analysis)."""
        dist = self.plant.disturbance_truth()
        seq = self.seq["dist"]
        self.seq["dist"] += 1
        rho = float(dist.density)
        vals = (
            sec,
            nanosec,
            seq,
            *dist.wind_I.tolist(),
            *dist.wind_accel_I.tolist(),
            0.0,
            0.0,
            float(dist.gw_vel),
            *dist.drag_I.tolist(),
            rho,
            -rho / self.plant.atm.H_rho,
        )
        if self._w_dist is not None:
            self.pub_dist.publish(self._w_dist.pack(vals))
            return
        d = DisturbanceTruth()
        d.header.stamp = Time(sec=sec, nanosec=nanosec)
        d.header.frame_id = "world"
        d.seq = seq
        d.wind = _vec(vals[3:6])
        d.wind_accel = _vec(vals[6:9])
        d.gravity_wave = _vec(vals[9:12])
        d.drag_force = _vec(vals[12:15])
        d.air_density, d.air_density_gradient = vals[15], vals[16]
        self.pub_dist.publish(d)

    def _publish_sensor_truth(self, sec: int, nanosec: int) -> None:
        """/plant/sensor_truth: the rows collected since the last tick, in one message."""
        sq, so, sf, se = self._st
        n = len(so) // 3
        seq = self.seq["truth"]
        self.seq["truth"] += 1
        w = self._w_truth.get((n,))
        if w is not None:
            self.pub_truth.publish(
                w.pack(
                    (
                        sec,
                        nanosec,
                        seq,
                        int(self._st_first),
                        float(self.params.dt_plant),
                        n,
                        *sq,
                        *so,
                        *sf,
                        *se,
                    )
                )
            )
        else:
            st = SensorTruth()
            st.header.stamp = Time(sec=sec, nanosec=nanosec)
            st.header.frame_id = "world"
            st.seq = seq
            st.first_step = int(self._st_first)
            st.dt_plant = float(self.params.dt_plant)
            st.n = n
            st.orientation_p = array("d", sq)
            st.omega_p = array("d", so)
            st.specific_force_imu = array("d", sf)
            st.tether_to_payload = array("d", se)
            self.pub_truth.publish(st)
        self._st_first = None
        for rows in self._st:
            rows.clear()

    def advance_tick(self) -> None:
        """Lock-step: advance one control period with the held command; every plant step but
        the last is staged (published by the next :meth:`publish_step`, after the sensor
        truth); the caller publishes the tick's state with the tick's other topics.

        The whole period in one compiled call (``actuator_state()`` flags the last step, as
        step-by-step ``advance`` does), exactly as the in-process runner does; the tick's truth
        is its last row (``_tick_truth``, what the next :meth:`publish_step` publishes);
        bit-identical to stepping with ``advance``. (Real time steps one plant step at a time
        at its wall time: :meth:`advance_step`.)"""
        n, dt = self.steps_per_tick, self.params.dt_plant
        if n == 1:
            self.plant.advance(self.u, dt)
            self.step += 1
            return
        batch = self.plant.advance_record(self.u, n * dt, flags_last_step=True)
        for i in range(n - 1):
            self.step += 1
            self.stage_step(_TruthRow(batch, i))
        self.step += 1
        self._tick_truth = _TruthRow(batch, n - 1)

    def advance_step(self) -> None:
        """Real time: one plant step with the held command through the stepper driver's
        command watchdog (D10); the caller publishes it (:meth:`publish_step`)."""
        dt = self.params.dt_plant
        u, msg = self.watchdog.u(self.step * dt, self.u, self.plant.actuator_state().delta_dot, dt)
        if msg:
            self.get_logger().warn(msg)
        self.plant.advance(u, dt)
        self.step += 1

    def wait_for_graph(self, executor) -> None:
        """Wait until every endpoint the first lock-step tick depends on is discovered.

        The tick at t = 0 is published once: if a subscriber of it (a sensor node, the
        controller) or a publisher feeding the controller (a sensor's sync) is not matched yet,
        that tick is lost and the lock-step stalls. So wait for all of them in the ROS graph,
        then ``settle_time`` for DDS to finish matching the endpoints it discovered.
        """
        deadline = time.monotonic() + self.cfg["startup_timeout"]
        lockstep = not self.cfg["realtime"]
        need = {
            ("subscribers", topics.PLANT_STATE): int(self.cfg["expected_subscribers"]),
            ("subscribers", topics.SENSOR_TRUTH): int(self.cfg["expected_truth_subscribers"]),
        }
        if lockstep:
            n_sensors = int(self.cfg["expected_sensor_nodes"])
            need[("publishers", topics.ACTUATOR_COMMAND)] = 1
            need[("subscribers", topics.ACTUATOR_STATE)] = 1
            need[("publishers", topics.SENSOR_SYNC)] = n_sensors
            need[("subscribers", topics.SENSOR_SYNC)] = 1 if n_sensors else 0
        count = {"subscribers": self.count_subscribers, "publishers": self.count_publishers}
        # and DDS-level matching of the plant's own endpoints (not just the graph cache)
        matched = {
            ("matched subscribers", topics.PLANT_STATE): (
                self.pub_state.get_subscription_count,
                int(self.cfg["expected_subscribers"]),
            ),
            ("matched subscribers", topics.SENSOR_TRUTH): (
                self.pub_truth.get_subscription_count,
                int(self.cfg["expected_truth_subscribers"]),
            ),
        }
        if lockstep:
            matched[("matched subscribers", topics.ACTUATOR_STATE)] = (
                self.pub_act.get_subscription_count,
                int(self.cfg["expected_actuator_subscribers"]),
            )
            matched[("matched publishers", topics.ACTUATOR_COMMAND)] = (
                self.sub_cmd.get_publisher_count,
                1,
            )
        need.update({key: n for key, (_, n) in matched.items()})
        while True:
            have = {key: fn() for key, (fn, _) in matched.items()}
            have.update({key: count[key[0]](key[1]) for key in need if key not in matched})
            missing = [f"{have[k]}/{n} {k[0]} of {k[1]}" for k, n in need.items() if have[k] < n]
            if not missing:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"startup: after {self.cfg['startup_timeout']} s still only "
                    + ", ".join(missing)
                )
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + self.cfg["settle_time"]
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)


def _run(node: PlantNode, executor) -> int:
    node.wait_for_graph(executor)
    end_step = round(node.cfg["duration"] / node.params.dt_plant) if node.cfg["duration"] else None
    log = node.get_logger()
    log.info(
        f"READY: {'real-time' if node.cfg['realtime'] else 'lock-step'} run, "
        f"duration {node.cfg['duration']} s, damper {node.cfg['damper']}"
    )

    def between() -> None:
        # real time, composed chain (chain_node): the sensors, then the controller, run on the
        # step's inputs before the plant publishes its records
        executor.spin_once(timeout_sec=0)
        executor.spin_once(timeout_sec=0)

    if len(executor.get_nodes()) == 1:
        between = None  # the plant alone in its process: nothing to run in between

    # real time: the cyclic GC in the idle time after each step, not inside the chain's work
    idle_gc = IdleGc() if node.cfg["realtime"] else None
    wall0 = time.monotonic()
    node.publish_step(between=between)
    while end_step is None or node.step < end_step:
        if node.stop_requested:
            break
        if idle_gc is not None:  # real time
            idle_gc.idle()
            # every plant step at its own wall time: step k+1 (state at t_k+1) is computed and
            # published when the wall clock reaches t_k+1; commands that arrived meanwhile hold
            # from that step on (zero-order hold at the plant rate)
            target = wall0 + (node.step + 1) * node.params.dt_plant / node.cfg["realtime_factor"]
            while (now := time.monotonic()) < target:
                executor.spin_once(timeout_sec=target - now)
            executor.spin_once(timeout_sec=0)
            node.advance_step()
            node.publish_step(between=between)
            continue
        deadline = time.monotonic() + node.cfg["command_timeout"]
        while node.step not in node.commands:
            executor.spin_once(timeout_sec=0.5)
            if time.monotonic() > deadline:
                log.error(
                    f"lock-step: no {topics.ACTUATOR_COMMAND} for t = "
                    f"{node.step * node.params.dt_plant:.3f} s within "
                    f"{node.cfg['command_timeout']} s: the controller is silent; stopping"
                )
                return 3
        error = node.pace(executor)
        if error:
            log.error(error)
            return 3
        node.u = node.commands.pop(node.step)
        node.advance_tick()
        node.publish_step()
    if idle_gc is not None:
        idle_gc.close()
    if not node.cfg["realtime"] and node.step % node.steps_per_tick == 0:
        # the followers judge / take the run's last tick before the plant ends it
        error = node.pace(executor, final=True)
        if error:
            log.error(error)
            return 3
    # drain: let a release decided on the last ticks reach us
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    wall = time.monotonic() - wall0
    sim = node.step * node.params.dt_plant
    log.info(f"DONE: {sim:.2f} s of sim time in {wall:.2f} s wall ({sim / max(wall, 1e-9):.1f}x)")
    pacing = node.pacer.report()
    if pacing:
        log.info(pacing)
    executor.flush()  # the last tick's publications (counted in the report)
    report = executor.delivery_report()
    if report:
        log.info(report)
    return 0


def run_with(plant: PlantNode, *others: Node) -> int:
    """The plant's run loop, in one LeanExecutor with ``others`` (the nodes composed with it
    in one process, ``chain_node``: intra-process delivery between them and, in lock-step, a
    tick's publications to the other processes in one burst; see LeanExecutor); its exit
    code."""
    ipc = bool(others) and intra_process_enabled()
    lockstep = not plant.cfg["realtime"]
    executor = LeanExecutor(
        intra_process=ipc,
        batch_publications=ipc and lockstep,
        dds_poll_period=0.005 if ipc and lockstep else 0.0,
    )
    for node in (plant, *others):
        executor.add_node(node)
    try:
        return _run(plant, executor)
    finally:
        if executor.context.ok():  # what the last tick published (a SIGINT shut rclpy down)
            executor.flush()


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, args, spin=run_with)


if __name__ == "__main__":
    sys.exit(main())
