"""controller_node: estimator + LQR controller (shaping, safe mode) as one rclpy node.

Subscribes ``/sensors/imu``, ``/sensors/encoder``, ``/sensors/star_tracker``, ``/sensors/sync``,
``/plant/actuator_state`` (and ``/plant/state`` in perfect-measurement mode); publishes
``/actuator/command``, ``/estimator/state`` and ``/controller/status`` stamped t_k.

Lock-step (default, docs/architecture.md): tick t_k is processed once the actuator state stamped
t_k and a ``/sensors/sync`` t_k from every node in ``sensor_nodes`` have arrived and as many
messages per topic as those syncs announce have been received; the buffered inputs are fed in the
canonical order (:func:`~balloon_controller.estimator.feed_canonical`), exactly as the in-process
runner does. Liveness: a lock-step tick whose barrier is still incomplete after
``input_timeout`` wall seconds runs with what has arrived (a dead sensor node then shows up as a
stale sensor and the controller enters safe mode, saying why).

Real time (``lockstep: false``): event-driven with a deadline. Tick t_k runs as soon as its
barrier is complete (the same barrier as in lock-step), or ``realtime_deadline`` wall seconds
after the first input of t_k (actuator state or a sync) arrived, with what has arrived then (the
newest actuator state if that of t_k is missing); ``/controller/status`` then has ``inputs_late``
and names the missing inputs in ``late_inputs``, and data arriving later is used at the next
tick. Inputs of a tick that already ran are used at the next tick too. The node never reads the
ROS clock (no ``/clock`` subscription); the tick time is the stamp t_k of its inputs.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu

from balloon_common import topics
from balloon_common.cdr import WriterCache
from balloon_common.ledger import CountingNode
from balloon_common.node_util import (
    RESTART_GRACE,
    PublisherGuard,
    run_node,
    sec_nsec,
    sec_to_stamp,
)
from balloon_common.qos import DATA_QOS, OUTPUT_QOS
from balloon_msgs.msg import (
    ActuatorCommand,
    ActuatorState,
    ControllerStatus,
    Encoder,
    EstimatorState,
    PlantState,
    SensorSync,
    StarTracker,
)

from .controller import Controller
from .estimator import Estimator, TruthEstimator, feed_canonical, gyro_variance
from .node_common import declare_fsw_parameters, design_or_load_gains, ns_to_t, stamp_ns_to_t
from .warmup import warm_up

__all__ = ["ControllerNode", "estimate_to_msg", "main", "plant_state_to_q"]

_Q_FIELDS = (
    "x_i",
    "y_i",
    "z_i",
    "phi_b",
    "theta_b",
    "psi_b",
    "phi_t",
    "theta_t",
    "phi_p",
    "theta_p",
    "psi_p",
    "delta_1",
    "delta_2",
)


def plant_state_to_q(msg: PlantState, damper: bool) -> tuple[np.ndarray, np.ndarray]:
    q = [getattr(msg, f) for f in _Q_FIELDS]
    qd = [getattr(msg, f + "_dot") for f in _Q_FIELDS]
    if damper:
        q += list(msg.xi)
        qd += list(msg.xi_dot)
    return np.array(q, float), np.array(qd, float)


def _estimate_parts(est) -> tuple[list[str], list[float], list[float]]:
    """Names, state and row-major block-diagonal covariance (pitch then roll) of an estimate."""
    names, x, blocks = [], [], []
    for ax in ("pitch", "roll"):
        names += list(est.names[ax])
        x += [float(v) for v in est.x[ax]]
        blocks.append(est.P[ax])
    n = len(x)
    P = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        P[i : i + k, i : i + k] = b
        i += k
    return names, x, P.ravel().tolist()


def estimate_to_msg(est, seq: int) -> EstimatorState:
    m = EstimatorState()
    m.header.stamp = sec_to_stamp(est.t)
    m.header.frame_id = "payload"
    m.seq = seq
    m.names, m.x, m.covariance = _estimate_parts(est)
    m.capsule_tilt = float(est.tilt)
    m.capsule_tilt_sigma = float(est.tilt_sigma)
    m.capsule_tilt_rate = float(est.tilt_rate)
    m.capsule_tilt_rate_sigma = float(est.tilt_rate_sigma)
    m.perfect_measurement = bool(est.perfect_measurement)
    m.valid = bool(est.valid)
    m.reason = est.reason
    return m


def _est_template(names: tuple, reason: str) -> EstimatorState:
    m = EstimatorState()
    m.header.frame_id = "payload"
    m.names = list(names)
    m.x = [0.0] * len(names)
    m.covariance = [0.0] * len(names) ** 2
    m.reason = reason
    return m


def _status_template(reason: str, gains_id: str, late: tuple) -> ControllerStatus:
    s = ControllerStatus()
    s.reason, s.gains_id, s.late_inputs = reason, gains_id, list(late)
    return s


def _command_template() -> ActuatorCommand:
    c = ActuatorCommand()
    c.header.frame_id = "payload"
    return c


_IMU_GYRO = {"<": struct.Struct("<12d"), ">": struct.Struct(">12d")}


def imu_gyro_from_cdr(data: bytes) -> tuple[int, int, tuple, tuple] | None:
    """Stamp (sec, nanosec), angular velocity (3) and its covariance (9) of a serialised
    ``sensor_msgs/Imu`` (plain CDR, either byte order), or None for another encapsulation.

    Layout after the 4-byte encapsulation header (alignment relative to its end): header stamp
    (int32, uint32), frame_id (uint32 length incl. NUL, bytes), then float64 fields aligned to
    8: orientation (4), orientation_covariance (9), angular_velocity (3),
    angular_velocity_covariance (9), ... Tested against rclpy's serialisation.
    """
    if data[0] != 0 or data[1] not in (0, 1):
        return None
    e = "<" if data[1] == 1 else ">"
    sec, nanosec, n = struct.unpack_from(e + "iII", data, 4)
    p = 12 + n  # offset (from the CDR origin) after frame_id
    p = (p + 7) // 8 * 8
    vals = _IMU_GYRO[e].unpack_from(data, 4 + p + 13 * 8)
    return sec, nanosec, vals[:3], vals[3:]


def imu_gyro_fields(m: Imu) -> tuple[int, int, tuple, tuple]:
    """What :func:`imu_gyro_from_cdr` reads, from a deserialised message."""
    w = m.angular_velocity
    cov = tuple(float(v) for v in m.angular_velocity_covariance)
    return m.header.stamp.sec, m.header.stamp.nanosec, (w.x, w.y, w.z), cov


class ControllerNode(CountingNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("controller_node", **kwargs)
        cfg, own = declare_fsw_parameters(
            self,
            (
                "damper",
                "plant_params_file",
                "dt_plant",
                "lockstep",
                "sensor_nodes",
                "input_timeout",
                "realtime_deadline",
            ),
        )
        self.input_timeout = float(own["input_timeout"])
        if not 0.01 <= self.input_timeout <= 3600.0:
            raise ValueError(
                f"parameter input_timeout = {self.input_timeout!r} out of range: "
                "valid [0.01, 3600] s"
            )
        self.deadline = float(own["realtime_deadline"])
        if not 0.0005 <= self.deadline <= 10.0:
            raise ValueError(
                f"parameter realtime_deadline = {self.deadline!r} out of range: "
                "valid [0.0005, 10] s"
            )
        self.cfg = cfg
        self.damper = bool(own["damper"])
        self.params, self.gains, self.models, lm = design_or_load_gains(cfg, own)
        self.ctl = Controller(
            self.gains, cfg.controller, plant_params=self.params, damper=self.damper
        )
        self.perfect = cfg.estimator.perfect_measurement
        self.est = (
            TruthEstimator(self.models, coords=lm.coords)
            if self.perfect
            else Estimator(self.models, cfg.estimator)
        )
        self.dt = float(own["dt_plant"])
        self.dt_ns = round(self.dt * 1e9)
        self.dt_ctl = cfg.controller.dt
        if not self.perfect:
            # compiled kernels loaded now, not on the first ticks (balloon_controller.warmup)
            w = warm_up(
                lambda: Estimator(self.models, cfg.estimator),
                lambda: Controller(
                    self.gains, cfg.controller, plant_params=self.params, damper=self.damper
                ),
                self.dt,
                self.dt_ctl,
            )
            self.get_logger().info(
                f"warm-up: 3 s of synthetic ticks in {w['total_s']:.2f} s (first tick "
                f"{w['first_tick_s'] * 1e3:.1f} ms, largest {w['max_tick_s'] * 1e3:.1f} ms, "
                f"last {w['last_tick_s'] * 1e3:.2f} ms)"
            )
        self.n_ctl = round(self.dt_ctl / self.dt)
        self.lockstep = bool(own["lockstep"])
        self.sensor_nodes = list(own["sensor_nodes"])
        self.buf: dict[str, list] = {"imu": [], "encoder": [], "star": []}
        self.received = {topics.IMU: 0, topics.ENCODER: 0, topics.STAR_TRACKER: 0}
        self.syncs: dict[int, dict[str, dict[str, int]]] = {}
        self.acts: dict[int, ActuatorState] = {}
        self.truths: dict[int, PlantState] = {}
        self.newest_stamp = -math.inf
        self.seq = {"cmd": 0, "est": 0, "status": 0}
        self._imu_fast: bool | None = None  # raw IMU reader checked (first message)
        self.last_tick_k: int | None = None
        self.last_act: ActuatorState | None = None
        self.first_seen: dict[int, float] = {}  # real time: tick -> wall time of its 1st input
        self.n_late = 0
        warn = self.get_logger().warn
        self._w_cmd = WriterCache(_command_template, warn)
        self._w_est = WriterCache(_est_template, warn)
        self._w_status = WriterCache(_status_template, warn)
        self.pub_cmd = self.create_publisher(ActuatorCommand, topics.ACTUATOR_COMMAND, OUTPUT_QOS)
        self.pub_est = self.create_publisher(EstimatorState, topics.ESTIMATOR_STATE, OUTPUT_QOS)
        self.pub_status = self.create_publisher(
            ControllerStatus, topics.CONTROLLER_STATUS, OUTPUT_QOS
        )
        # lock-step inputs: READY is logged only once each is matched to its publisher(s)
        self._inputs = {
            # raw CDR: the gyro fields are read with one struct call (imu_gyro_from_cdr), the
            # first message checked against the full deserialisation
            topics.IMU: (
                self.create_subscription(Imu, topics.IMU, self._on_imu_raw, DATA_QOS, raw=True),
                1,
            ),
            topics.ENCODER: (
                self.create_subscription(Encoder, topics.ENCODER, self._on_encoder, DATA_QOS),
                1,
            ),
            topics.STAR_TRACKER: (
                self.create_subscription(StarTracker, topics.STAR_TRACKER, self._on_star, DATA_QOS),
                1,
            ),
            topics.SENSOR_SYNC: (
                self.create_subscription(SensorSync, topics.SENSOR_SYNC, self._on_sync, DATA_QOS),
                1,  # one per sensor node in SIL, the player alone in a replay
            ),
        }
        self.create_subscription(ActuatorState, topics.ACTUATOR_STATE, self._on_act, DATA_QOS)
        if self.perfect:
            self.create_subscription(PlantState, topics.PLANT_STATE, self._on_truth, DATA_QOS)
        limits = {topic: 1 for topic in self._inputs} | {topics.ACTUATOR_STATE: 1}
        limits[topics.SENSOR_SYNC] = max(1, len(self.sensor_nodes))
        if self.perfect:
            limits[topics.PLANT_STATE] = 1
        self.guard = PublisherGuard(self, limits, grace=0.0 if self.lockstep else RESTART_GRACE)
        self.wait_since: float | None = None  # wall time the oldest pending tick started waiting
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if not self.lockstep:
            # armed (reset) when a tick's first input arrives, cancelled when nothing is pending
            self._deadline_timer = self.create_timer(self.deadline, self._on_deadline, clock=steady)
            self._deadline_timer.cancel()
        else:
            self.create_timer(0.1, self._check_timeout, clock=steady)
        self._ready_logged = False
        self._ready_timer = self.create_timer(
            0.05, self._log_ready, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def _log_ready(self) -> None:
        """READY (what scripts/sil.sh waits for) once every lock-step input subscription is
        matched at the DDS level to its publishers: a sensor sample published before that
        would be lost, and the tick barrier would wait for it forever. Real time: at once."""
        if self.lockstep and not self.perfect:
            for sub, need in self._inputs.values():
                if sub.get_publisher_count() < need:
                    return
        self._ready_timer.cancel()
        self.get_logger().info(
            f"READY: controller_node: gains {self.gains.gains_id}, damper={self.damper}, "
            f"perfect_measurement={self.perfect}, lockstep={self.lockstep}"
        )

    # ------------------------------------------------------------------ inputs
    def _t(self, stamp) -> float:
        return stamp_ns_to_t(stamp, self.dt_ns, self.dt)

    def _k(self, stamp) -> int:
        return round((stamp.sec * 1_000_000_000 + stamp.nanosec) / self.dt_ns)

    def _on_imu_raw(self, data: bytes) -> None:
        fields = imu_gyro_from_cdr(data) if self._imu_fast is not False else None
        if fields is None or self._imu_fast is None:
            # another encapsulation, a reader found wrong, or the first message (the fast
            # reader must agree with rclpy): the full deserialisation
            full = imu_gyro_fields(deserialize_message(data, Imu))
            if self._imu_fast is None:
                self._imu_fast = fields == full
                if not self._imu_fast:
                    self.get_logger().error(
                        f"{topics.IMU}: the fixed-layout CDR reader disagrees with rclpy "
                        f"({fields} != {full}): deserialising every message instead"
                    )
            fields = full
        sec, nanosec, w, cov = fields
        t = ns_to_t(sec * 1_000_000_000 + nanosec, self.dt_ns, self.dt)
        self.buf["imu"].append((t, self.received[topics.IMU], np.array(w), gyro_variance(cov)))
        self.received[topics.IMU] += 1
        self._try()

    def _on_encoder(self, m: Encoder) -> None:
        var = float(m.variance[0]) if len(m.variance) else None
        self.buf["encoder"].append(
            (self._t(m.header.stamp), np.array(m.angle, float), bool(m.valid), var)
        )
        self.received[topics.ENCODER] += 1
        self._try()

    def _on_star(self, m: StarTracker) -> None:
        q = np.array([m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w])
        self.buf["star"].append(
            (
                self._t(m.header.stamp),
                self._t(m.publish_stamp),
                m.seq,
                q,
                np.array(m.orientation_covariance, float),
                bool(m.valid),
            )
        )
        self.received[topics.STAR_TRACKER] += 1
        self._try()

    def _on_sync(self, m: SensorSync) -> None:
        k = self._k(m.header.stamp)
        self.syncs.setdefault(k, {})[m.node] = dict(zip(m.topics, m.published, strict=False))
        self._arrived(k)
        self._try()

    def _on_act(self, m: ActuatorState) -> None:
        k = self._k(m.header.stamp)
        self.acts[k] = m
        self._arrived(k)
        self._try()

    def _arrived(self, k: int) -> None:
        """Real time: note when the first input of tick k came, arm the deadline timer."""
        if self.lockstep or k in self.first_seen:
            return
        if self.last_tick_k is not None and k <= self.last_tick_k:
            return  # late input of a tick that already ran: used at the next tick
        if not self.first_seen:
            self._deadline_timer.reset()
        self.first_seen[k] = time.monotonic()

    def _on_truth(self, m: PlantState) -> None:
        k = self._k(m.header.stamp)
        if k % self.n_ctl == 0:
            self.truths[k] = m
        self._try()

    # ------------------------------------------------------------------ ticks
    def _ready(self, k: int) -> bool:
        if k not in self.acts:
            return False
        if self.perfect and k not in self.truths:
            return False
        s = self.syncs.get(k, {})
        if any(n not in s for n in self.sensor_nodes):
            return False
        for counts in s.values():
            for topic, n in counts.items():
                if topic in self.received and self.received[topic] < n:
                    return False
        return True

    def _missing(self, k: int) -> list[str]:
        """What tick k's barrier still lacks (names for ``late_inputs``)."""
        out = [] if k in self.acts else ["actuator_state"]
        s = self.syncs.get(k, {})
        out += [n for n in self.sensor_nodes if n not in s]
        for counts in s.values():
            for topic, n in counts.items():
                if topic in self.received and self.received[topic] < n:
                    out.append(f"{topic} data")
        return out

    def _try(self, force: bool = False) -> None:
        if not self.lockstep:
            self._try_realtime()
            return
        while True:
            ks = sorted(self.acts)
            if not ks:
                self.wait_since = None
                return
            if not self._ready(ks[0]) and not force:
                if self.wait_since is None:
                    self.wait_since = time.monotonic()
                return
            late = self._missing(ks[0]) if force else []
            force = False
            k = ks[0]
            self.wait_since = None
            self._tick(k, self.acts.pop(k), late)
            self.syncs.pop(k, None)
            self.truths.pop(k, None)

    def _check_timeout(self) -> None:
        """Lock-step liveness: a tick whose barrier is incomplete after ``input_timeout`` wall
        seconds runs with what has arrived; the estimator then reports the silent sensor stale
        and the controller goes to safe mode with that reason."""
        if self.wait_since is not None and time.monotonic() - self.wait_since > self.input_timeout:
            k = min(self.acts)
            missing = [n for n in self.sensor_nodes if n not in self.syncs.get(k, {})]
            self.get_logger().warning(
                f"tick {k * self.dt:.2f} s: barrier incomplete after {self.input_timeout} s "
                f"(no sync from {missing}): running with the inputs that arrived"
            )
            self._try(force=True)

    def _try_realtime(self, now: float | None = None) -> None:
        """Run every pending tick, oldest first, whose barrier is complete or whose deadline
        has passed (``now``: wall time of the deadline check; None: barrier only)."""
        while self.first_seen:
            k = min(self.first_seen)
            late = [] if self._ready(k) else None
            if late is None:
                if now is None or now - self.first_seen[k] < self.deadline:
                    return
                late = self._missing(k)
            del self.first_seen[k]
            act = self.acts.get(k, self.last_act)
            # inputs of this tick and older ones are consumed (buffered data stays for the next)
            for d in (self.acts, self.syncs, self.truths):
                for old in [j for j in d if j <= k]:
                    del d[old]
            if act is None:
                continue  # no actuator state ever received: nothing to command yet
            self._tick(k, act, late)
        self._deadline_timer.cancel()

    def _on_deadline(self) -> None:
        self._try_realtime(time.monotonic())

    def _tick(self, k: int, act: ActuatorState, late: list[str] | None = None) -> None:
        t = k * self.dt
        self.last_tick_k = k
        self.last_act = act
        if late:
            self.n_late += 1
            if self.n_late == 1 or self.n_late % 100 == 0:
                self.get_logger().warning(
                    f"tick {t:.2f} s ran without {late} ({self.n_late} late tick(s) so far)"
                )
        delta = np.array(act.delta, float)
        delta_dot = np.array(act.delta_dot, float)
        buf, self.buf = self.buf, {"imu": [], "encoder": [], "star": []}
        if not self.lockstep:
            # real time: samples of later ticks can be in already; they wait for their tick
            # (available at or before t: IMU/encoder by stamp, star tracker by publish stamp)
            lim = t + 0.5 * self.dt
            for key, items in buf.items():
                i = 1 if key == "star" else 0
                self.buf[key] = [m for m in items if m[i] > lim]
                buf[key] = [m for m in items if m[i] <= lim]
        if self.perfect:
            tr = self.truths.get(k)
            if tr is not None:
                q, qd = plant_state_to_q(tr, self.damper)
                self.est.add_truth(t, q, qd)
        else:
            stamps = (
                [m[0] for m in buf["imu"]]
                + [m[0] for m in buf["encoder"]]
                + [m[0] for m in buf["star"]]
            )
            if stamps:
                self.newest_stamp = max(self.newest_stamp, max(stamps))
            self._feed(buf, t, delta, delta_dot)
        est = self.est.estimate(t)
        cmd = self.ctl.tick(t, est, delta, delta_dot)
        self.est.set_command(t, cmd.u)
        self._publish(t, est, cmd, late)

    def _feed(self, buf: dict[str, list], t: float, delta, delta_dot) -> None:
        """A tick's inputs into the estimator in the canonical order: as the in-process runner,
        :meth:`Estimator.feed_block` (one compiled program per axis; bit for bit
        :func:`feed_canonical`, ``test_estimator_batch.py``) when every gyro sample carries the
        same variance; else :func:`feed_canonical`, sample by sample."""
        imus = sorted(buf["imu"], key=lambda m: (m[0], m[1]))
        var0 = imus[0][3] if imus else None
        if var0 is not None and all(
            m[3] is not None and m[3].tolist() == var0.tolist() for m in imus
        ):
            self.est.feed_block(
                t,
                [m[0] for m in imus],
                np.array([m[2] for m in imus], dtype=float),
                var0,
                buf["encoder"],
                buf["star"],
                delta,
                delta_dot,
            )
            return
        feed_canonical(self.est, imus, buf["encoder"], buf["star"], t, delta, delta_dot)

    def _publish(self, t: float, est, cmd, late: list[str] | None) -> None:
        """/actuator/command, /estimator/state and /controller/status of tick t (CDR bytes
        through the writers, message objects when a writer is unavailable)."""
        sec, nanosec = sec_nsec(t)
        src = self.newest_stamp if math.isfinite(self.newest_stamp) else t
        src_sec, src_ns = sec_nsec(src)
        u = [float(v) for v in cmd.u]
        target = [float(v) for v in cmd.delta_target]
        w = self._w_cmd.get(())
        if w is not None:
            self.pub_cmd.publish(
                w.pack((sec, nanosec, self.seq["cmd"], *u, *target, int(cmd.mode), src_sec, src_ns))
            )
        else:
            c = ActuatorCommand()
            c.header.stamp = sec_to_stamp(t)
            c.header.frame_id = "payload"
            c.seq = self.seq["cmd"]
            c.u = u
            c.delta_target = target
            c.mode = int(cmd.mode)
            c.source_stamp = sec_to_stamp(src)
            self.pub_cmd.publish(c)
        self.seq["cmd"] += 1
        names, x, cov = _estimate_parts(est)
        w = self._w_est.get((tuple(names), est.reason))
        if w is not None:
            self.pub_est.publish(
                w.pack(
                    (
                        sec,
                        nanosec,
                        self.seq["est"],
                        *x,
                        *cov,
                        float(est.tilt),
                        float(est.tilt_sigma),
                        float(est.tilt_rate),
                        float(est.tilt_rate_sigma),
                        bool(est.perfect_measurement),
                        bool(est.valid),
                    )
                )
            )
        else:
            self.pub_est.publish(estimate_to_msg(est, self.seq["est"]))
        self.seq["est"] += 1
        ages = est.ages or {}
        age = (
            float(ages.get("star", math.inf)),
            float(ages.get("imu", math.inf)),
            float(ages.get("encoder", math.inf)),
        )
        late_l = list(late or [])
        w = self._w_status.get((cmd.reason, self.gains.gains_id, tuple(late_l)))
        if w is not None:
            self.pub_status.publish(
                w.pack(
                    (
                        sec,
                        nanosec,
                        self.seq["status"],
                        int(cmd.mode),
                        *age,
                        bool(self.perfect),
                        bool(late),
                    )
                )
            )
        else:
            s = ControllerStatus()
            s.header.stamp = sec_to_stamp(t)
            s.seq = self.seq["status"]
            s.mode = int(cmd.mode)
            s.reason = cmd.reason
            s.star_tracker_age, s.imu_age, s.encoder_age = age
            s.perfect_measurement = bool(self.perfect)
            s.gains_id = self.gains.gains_id
            s.inputs_late = bool(late)
            s.late_inputs = late_l
            self.pub_status.publish(s)
        self.seq["status"] += 1


def main(args: list[str] | None = None) -> int:
    """Console script ``controller_node``."""
    return run_node(ControllerNode, args)
