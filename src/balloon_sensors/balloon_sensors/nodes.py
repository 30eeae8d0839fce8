"""Thin rclpy shells of the sensor models: truth in, measurements out, on sim time.

Each node subscribes to ``/plant/sensor_truth`` (balloon_msgs/SensorTruth: the truth of the
plant steps of one control period, published by the plant at each tick) and, step by step in
order, calls its ROS-free model when a sample is due, queues the result in a
:class:`~balloon_sensors.timing.DelayLine` and publishes what has become available at the step's
time. After the step of a control tick t_k it publishes ``/sensors/sync`` stamped t_k with its
message counts (lock-step barrier, docs/architecture.md). Time is canonical:
``t = k * dt_plant`` with k the step index of the row; the ROS clock is never read, so the
output depends only on the truth stream and the seeds. Hence the nodes do not subscribe to
``/clock`` (``use_sim_time`` is accepted and has no effect: :func:`drop_sim_clock`).

Nodes and topics (names in :mod:`balloon_common.topics`, QoS :data:`balloon_common.qos.DATA_QOS`)

* ``sensors_node``      -> all four topics below: the three models in one process (the SIL
  default; one truth delivery and one sync per period instead of three)
* ``star_tracker_node`` -> ``/sensors/star_tracker`` (balloon_msgs/StarTracker)
* ``encoder_node``      -> ``/sensors/encoder`` (balloon_msgs/Encoder)
* ``imu_node``          -> ``/sensors/imu`` (sensor_msgs/Imu), ``/sensors/mag``
  (sensor_msgs/MagneticField)

Parameters: the node's group(s) of ``config/sensors.yaml`` (``star_tracker.*``, ``encoder.*``,
``imu.*``; the other groups of the shared file are ignored) plus ``dt_plant`` and
``dt_control``. All are declared with a ParameterDescriptor (description, range); an invalid
value stops the node at start with one line naming parameter, value and valid range (exit 2).
Injected faults change what is published; which fault is active is never published.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu as ImuMsg
from sensor_msgs.msg import MagneticField

from balloon_common import topics
from balloon_common.cdr import checked_writer
from balloon_common.ledger import CountingNode
from balloon_common.node_util import (
    PublisherGuard,
    drop_sim_clock,
    run_node,
    sec_nsec,
    sec_to_stamp,
)
from balloon_common.qos import DATA_QOS
from balloon_msgs.msg import Encoder, SensorSync, SensorTruth, StarTracker

from .config import (
    EncoderConfig,
    ImuConfig,
    ParamSpec,
    StarTrackerConfig,
    config_from_flat,
    param_specs,
)
from .encoder import RotaryEncoder
from .imu import ORIENTATION_COVARIANCE_UNKNOWN
from .imu import Imu as ImuModel
from .measurements import (
    EncoderMeasurement,
    ImuMeasurement,
    MagMeasurement,
    StarTrackerMeasurement,
)
from .rotations import c_pi_from_quat
from .star_tracker import StarTracker as StarTrackerModel
from .timing import DelayLine

__all__ = [
    "EncoderNode",
    "ImuNode",
    "SensorSuiteNode",
    "StarTrackerNode",
    "main_encoder",
    "main_imu",
    "main_sensors",
    "main_star_tracker",
]

_GROUPS = ("star_tracker", "encoder", "imu")
# name: (default, low, high, description) of the schedule parameters shared with the plant
_SCHEDULE = {
    "dt_plant": (0.01, 1e-4, 1.0, "[s] plant step: truth arrives at k * dt_plant"),
    "dt_control": (0.05, 1e-4, 10.0, "[s] control period: a /sensors/sync at every tick"),
}


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    unit = "" if spec.unit == "-" else f"[{spec.unit}] "
    rng = "" if spec.lo is None else f"; valid [{spec.lo}, {spec.hi}]"
    d = ParameterDescriptor(description=f"{unit}{spec.description}{rng}", dynamic_typing=True)
    if spec.kind == "float":
        d.floating_point_range = [
            FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi))
        ]
    elif spec.kind == "int" and spec.hi is not None and spec.hi < 2**63:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
    return d


class _Channel:
    """One sensor model inside a node shell: its configuration, model, delay line, publishers
    and message conversion (ROS types only; the model is the ROS-free core)."""

    GROUP = ""
    CONFIG: type = object
    TOPICS: tuple[str, ...] = ()

    def __init__(self, node: _SensorShell, config: Any) -> None:
        self.node = node
        self.config = config
        self.model: Any = None
        self.line = DelayLine()

    def sample(self, t: float, tr: _Rows, i: int) -> list[Any]:
        """Measurements of row ``i`` of the truth ``tr`` at t (only when the model is due)."""
        raise NotImplementedError

    def publish(self, m: Any, t: float) -> None:
        raise NotImplementedError


class _SensorShell(CountingNode):
    """Common shell: parameters, truth subscription, delayed publishing, sync barrier.

    A shell hosts one or more :class:`_Channel` (``CHANNELS``); each samples its model on the
    same truth stream with its own seeded generator and delay line, so a model's output does
    not depend on which node hosts it. One ``/sensors/sync`` per control tick lists the
    counts of every topic of the node.
    """

    CHANNELS: tuple[type[_Channel], ...] = ()

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.n_states = 0  # truth messages processed (observability for tests)
        drop_sim_clock(self)
        values: dict[str, dict[str, Any]] = {c.GROUP: {} for c in self.CHANNELS}
        for cls in self.CHANNELS:
            for spec in param_specs(cls.CONFIG):
                values[cls.GROUP][spec.name] = self._declare(spec)
        schedule = {}
        for name, (default, lo, hi, text) in _SCHEDULE.items():
            spec = ParamSpec(name, "float", default, lo, hi, "s", text, None)
            val = self._declare(spec)
            if isinstance(val, bool) or not isinstance(val, int | float) or not lo <= val <= hi:
                raise ValueError(f"{name}: {val!r} is not in the valid range [{lo}, {hi}] s")
            schedule[name] = float(val)
        self._refuse_unknown()
        # config_from_flat: a ValueError names parameter, value and valid range
        configs = [config_from_flat(c.CONFIG, values[c.GROUP]) for c in self.CHANNELS]
        ratio = schedule["dt_control"] / schedule["dt_plant"]
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"dt_control: {schedule['dt_control']!r} must be a whole multiple of dt_plant "
                f"= {schedule['dt_plant']!r}"
            )
        self.dt_plant = schedule["dt_plant"]
        self._steps_per_tick = round(ratio)
        self.topics = tuple(name for c in self.CHANNELS for name in c.TOPICS)
        self._published = dict.fromkeys(self.topics, 0)
        self._sync_seq = 0
        self._pubs: dict[str, Any] = {}
        self._sync_pub = self.create_publisher(SensorSync, topics.SENSOR_SYNC, DATA_QOS)
        self.channels = [cls(self, cfg) for cls, cfg in zip(self.CHANNELS, configs, strict=True)]
        self._due = [c.model.due for c in self.channels]
        tmpl = SensorSync()
        tmpl.node = self.get_name()
        tmpl.topics = list(self.topics)
        tmpl.published = [0] * len(self.topics)
        self._w_sync = checked_writer(tmpl, self.get_logger().warn)
        self.create_subscription(SensorTruth, topics.SENSOR_TRUTH, self._on_truth, DATA_QOS)
        self.guard = PublisherGuard(self, {topics.SENSOR_TRUTH: 1})  # one plant
        self._ready()

    @property
    def model(self) -> Any:
        """The model of a single-sensor node (the first channel's of a suite)."""
        return self.channels[0].model

    @property
    def config(self) -> Any:
        """The configuration of a single-sensor node (the first channel's of a suite)."""
        return self.channels[0].config

    def _ready(self) -> None:
        """Log the READY line scripts/sil.sh waits for (after the publishers exist)."""
        parts = [
            f"{', '.join(c.TOPICS)} at {1.0 / c.model.period:g} Hz, seed {c.config.seed}, "
            f"{len(c.model.faults)} fault(s) scheduled"
            for c in self.channels
        ]
        self.get_logger().info(
            f"READY: {self.get_name()}: {'; '.join(parts)}; dt_plant {self.dt_plant:g} s"
        )

    # -- parameters ----------------------------------------------------------------------
    def _declare(self, spec: ParamSpec) -> Any:
        try:
            if isinstance(spec.default, tuple) and not spec.default:
                # an empty default has no type: declare it statically; YAML [] reads as None
                desc = _descriptor(spec)
                desc.dynamic_typing = False
                value = self.declare_parameter(spec.name, Parameter.Type.DOUBLE_ARRAY, desc).value
            else:
                value = self.declare_parameter(spec.name, spec.default, _descriptor(spec)).value
        except (InvalidParameterValueException, InvalidParameterTypeException):
            given = self._parameter_overrides.get(spec.name)
            shown = given.value if given is not None else "?"
            raise ValueError(
                f"{spec.name}: {shown!r} is not in the valid range [{spec.lo}, {spec.hi}]"
                f"{'' if spec.unit == '-' else ' ' + spec.unit}"
            ) from None
        return list(value) if isinstance(value, Sequence) and not isinstance(value, str) else value

    def _refuse_unknown(self) -> None:
        """Unknown names of this node's groups (or bare names) are errors; other groups not."""
        mine = {c.GROUP for c in self.CHANNELS}
        others = tuple(f"{g}." for g in _GROUPS if g not in mine)
        unknown = sorted(
            n
            for n in self._parameter_overrides
            if n not in self._parameters and n != "use_sim_time" and not n.startswith(others)
        )
        if unknown:
            raise ValueError(
                f"{self.get_name()}: unknown parameter(s) {unknown}; declared parameters: "
                f"{sorted(self._parameters)}"
            )

    # -- schedule ------------------------------------------------------------------------
    def _on_truth(self, msg: SensorTruth) -> None:
        """The steps of a /plant/sensor_truth message, in order."""
        if abs(msg.dt_plant - self.dt_plant) > 1e-12:
            self.get_logger().error(
                f"{topics.SENSOR_TRUTH} seq {msg.seq}: dt_plant {msg.dt_plant!r} s differs from "
                f"this node's dt_plant {self.dt_plant!r} s: ignored"
            )
            return
        try:
            tr = _Rows(msg)
        except ValueError as exc:
            self.get_logger().error(f"{topics.SENSOR_TRUTH} seq {msg.seq}: {exc}: ignored")
            return
        for i in range(tr.n):
            k = msg.first_step + i
            t = k * self.dt_plant
            self._step(k, t, tr, i)

    def _step(self, k: int, t: float, tr: _Rows, i: int) -> None:
        """One plant step k at t (row ``i`` of ``tr``): every channel whose model is due
        samples it, each publishes what became available, and the sync at a control tick."""
        self.n_states += 1
        for ch, due in zip(self.channels, self._due, strict=True):
            if due(t):
                for m in ch.sample(t, tr, i):
                    ch.line.push(m)
            for m in ch.line.pop_ready(t):
                ch.publish(m, t)
        if k % self._steps_per_tick == 0:
            counts = [self._published[name] for name in self.topics]
            if self._w_sync is not None:
                sec, nanosec = sec_nsec(t)
                self._sync_pub.publish(self._w_sync.pack((sec, nanosec, self._sync_seq, *counts)))
                self._sync_seq += 1
                return
            sync = SensorSync()
            sync.header.stamp = sec_to_stamp(t)
            sync.seq = self._sync_seq
            self._sync_seq += 1
            sync.node = self.get_name()
            sync.topics = list(self.topics)
            sync.published = counts
            self._sync_pub.publish(sync)

    def _send(self, topic: str, msg: Any) -> None:
        self._pubs[topic].publish(msg)
        self._published[topic] += 1


class _Rows:
    """A SensorTruth message as numpy views (n x 4, n x 3, n x 3, n x 2), no copies."""

    __slots__ = ("angles", "f", "n", "omega", "quat")

    def __init__(self, msg: SensorTruth) -> None:
        n = int(msg.n)
        self.n = n
        self.quat = _rows(msg.orientation_p, n, 4, "orientation_p")
        self.omega = _rows(msg.omega_p, n, 3, "omega_p")
        self.f = _rows(msg.specific_force_imu, n, 3, "specific_force_imu")
        self.angles = _rows(msg.tether_to_payload, n, 2, "tether_to_payload")

    def c_pi(self, i: int) -> np.ndarray:
        """C_PI of row i from the truth quaternion (orientation of P in I, C_IP = C_PI.T)."""
        return c_pi_from_quat(self.quat[i].copy())


def _rows(values: Any, n: int, width: int, name: str) -> np.ndarray:
    a = np.frombuffer(values, dtype=np.float64) if len(values) else np.zeros(0)
    if a.size != n * width:
        raise ValueError(f"{name} has {a.size} values, not n x {width} = {n * width}")
    return a.reshape(n, width)


class _StarTrackerChannel(_Channel):
    """``/plant/sensor_truth`` -> :class:`~balloon_sensors.star_tracker.StarTracker` ->
    StarTracker."""

    GROUP = "star_tracker"
    CONFIG = StarTrackerConfig
    TOPICS = (topics.STAR_TRACKER,)

    def __init__(self, node: _SensorShell, config: StarTrackerConfig) -> None:
        super().__init__(node, config)
        self.model = StarTrackerModel(config)
        node._pubs[topics.STAR_TRACKER] = node.create_publisher(
            StarTracker, topics.STAR_TRACKER, DATA_QOS
        )

    def sample(self, t: float, tr: _Rows, i: int) -> list[Any]:
        return [self.model.sample(t, tr.c_pi(i))]

    def publish(self, m: StarTrackerMeasurement, t: float) -> None:
        out = StarTracker()
        out.header.stamp = sec_to_stamp(m.stamp)
        out.header.frame_id = self.config.frame_id
        out.seq = self.node._published[topics.STAR_TRACKER]
        out.publish_stamp = sec_to_stamp(t)
        q = m.quaternion if m.valid else np.full(4, math.nan)
        out.orientation.x, out.orientation.y, out.orientation.z, out.orientation.w = (
            float(v) for v in q
        )
        out.orientation_covariance = [float(v) for v in m.covariance]
        out.valid = m.valid
        out.status = StarTracker.STATUS_OK if m.valid else StarTracker.STATUS_OUTAGE
        self.node._send(topics.STAR_TRACKER, out)


class _EncoderChannel(_Channel):
    """``/plant/sensor_truth`` -> :class:`~balloon_sensors.encoder.RotaryEncoder` -> Encoder."""

    GROUP = "encoder"
    CONFIG = EncoderConfig
    TOPICS = (topics.ENCODER,)

    def __init__(self, node: _SensorShell, config: EncoderConfig) -> None:
        super().__init__(node, config)
        self.model = RotaryEncoder(config)
        node._pubs[topics.ENCODER] = node.create_publisher(Encoder, topics.ENCODER, DATA_QOS)

    def sample(self, t: float, tr: _Rows, i: int) -> list[Any]:
        return [self.model.sample(t, tr.angles[i].copy())]

    def publish(self, m: EncoderMeasurement, t: float) -> None:
        out = Encoder()
        out.header.stamp = sec_to_stamp(m.stamp)
        out.header.frame_id = self.config.frame_id
        out.seq = self.node._published[topics.ENCODER]
        out.counts = [int(v) for v in m.counts]
        out.angle = [float(v) for v in m.angle]
        out.resolution = m.resolution
        out.variance = [float(v) for v in m.variance]
        out.counts_per_rev = m.counts_per_rev
        out.valid = m.valid
        self.node._send(topics.ENCODER, out)


class _ImuChannel(_Channel):
    """``/plant/sensor_truth`` -> :class:`~balloon_sensors.imu.Imu` -> Imu + MagneticField."""

    GROUP = "imu"
    CONFIG = ImuConfig
    TOPICS = (topics.IMU, topics.MAG)

    def __init__(self, node: _SensorShell, config: ImuConfig) -> None:
        super().__init__(node, config)
        self.model = ImuModel(config)
        node._pubs[topics.IMU] = node.create_publisher(ImuMsg, topics.IMU, DATA_QOS)
        node._pubs[topics.MAG] = node.create_publisher(MagneticField, topics.MAG, DATA_QOS)
        # one message object per topic, re-filled for every sample (publish serialises at
        # once); covariances are re-set only when the model hands a different array
        self._imu_out = ImuMsg()
        self._imu_out.header.frame_id = config.frame_id
        self._imu_out.orientation_covariance = [float(v) for v in ORIENTATION_COVARIANCE_UNKNOWN]
        self._mag_out = MagneticField()
        self._mag_out.header.frame_id = config.frame_id
        self._cov_src: dict[str, Any] = {}
        # CDR writers (balloon_common.cdr): the samples go out as bytes, no message object
        warn = node.get_logger().warn
        self._w_imu = checked_writer(self._imu_out, warn)
        self._w_mag = checked_writer(self._mag_out, warn)
        o = self._imu_out.orientation
        self._orient = (o.x, o.y, o.z, o.w, *self._imu_out.orientation_covariance)
        self._covs: dict[str, tuple] = {}

    def _set_cov(self, out: Any, field: str, cov: Any) -> None:
        if self._cov_src.get(field) is not cov:
            setattr(out, field, [float(v) for v in cov])
            self._covs[field] = tuple(getattr(out, field).tolist())
            self._cov_src[field] = cov

    def sample(self, t: float, tr: _Rows, i: int) -> list[Any]:
        imu, mag = self.model.sample(t, tr.omega[i].copy(), tr.f[i].copy(), tr.c_pi(i))
        return [m for m in (imu, mag) if m is not None]

    def publish(self, m: ImuMeasurement | MagMeasurement, t: float) -> None:
        if isinstance(m, ImuMeasurement):
            out = self._imu_out
            self._set_cov(out, "angular_velocity_covariance", m.angular_velocity_covariance)
            self._set_cov(out, "linear_acceleration_covariance", m.linear_acceleration_covariance)
            w = np.asarray(m.angular_velocity, float).tolist()
            a = np.asarray(m.linear_acceleration, float).tolist()
            if self._w_imu is not None:
                sec, nanosec = sec_nsec(m.stamp)
                covs = self._covs
                self.node._send(
                    topics.IMU,
                    self._w_imu.pack(
                        (
                            sec,
                            nanosec,
                            *self._orient,
                            *w,
                            *covs["angular_velocity_covariance"],
                            *a,
                            *covs["linear_acceleration_covariance"],
                        )
                    ),
                )
                return
            out.header.stamp = sec_to_stamp(m.stamp)
            v = out.angular_velocity
            v.x, v.y, v.z = w
            v = out.linear_acceleration
            v.x, v.y, v.z = a
            self.node._send(topics.IMU, out)
        else:
            out = self._mag_out
            self._set_cov(out, "magnetic_field_covariance", m.covariance)
            b = np.asarray(m.magnetic_field, float).tolist()
            if self._w_mag is not None:
                sec, nanosec = sec_nsec(m.stamp)
                self.node._send(
                    topics.MAG,
                    self._w_mag.pack((sec, nanosec, *b, *self._covs["magnetic_field_covariance"])),
                )
                return
            out.header.stamp = sec_to_stamp(m.stamp)
            v = out.magnetic_field
            v.x, v.y, v.z = b
            self.node._send(topics.MAG, out)


class StarTrackerNode(_SensorShell):
    """``star_tracker_node``: the star tracker alone."""

    CHANNELS = (_StarTrackerChannel,)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("star_tracker_node", **kwargs)


class EncoderNode(_SensorShell):
    """``encoder_node``: the rotary encoders alone."""

    CHANNELS = (_EncoderChannel,)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("encoder_node", **kwargs)


class ImuNode(_SensorShell):
    """``imu_node``: the IMU (gyros, accelerometers, magnetometer) alone."""

    CHANNELS = (_ImuChannel,)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("imu_node", **kwargs)


class SensorSuiteNode(_SensorShell):
    """``sensors_node``: the three sensors in one process, as one avionics box's driver.

    One ``/plant/sensor_truth`` subscription and one ``/sensors/sync`` per tick instead of
    three: the truth is delivered once instead of three times, and one process wakes per
    period instead of three (docs/architecture.md, "Speed"). Every model keeps its own
    generator, delay line and publishers, so each topic is the same message for message as
    the single-sensor node's; the sync lists all four topics.
    """

    CHANNELS = (_StarTrackerChannel, _EncoderChannel, _ImuChannel)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sensors_node", **kwargs)


def _main(factory: Any, args: list[str] | None) -> int:
    """Start a sensor node (argument and parameter-file checks: ``run_node``)."""
    return run_node(factory, args)


def main_star_tracker(args: list[str] | None = None) -> int:
    """Console script ``star_tracker_node``."""
    return _main(StarTrackerNode, args)


def main_encoder(args: list[str] | None = None) -> int:
    """Console script ``encoder_node``."""
    return _main(EncoderNode, args)


def main_imu(args: list[str] | None = None) -> int:
    """Console script ``imu_node``."""
    return _main(ImuNode, args)


def main_sensors(args: list[str] | None = None) -> int:
    """Console script ``sensors_node`` (the three sensors in one process)."""
    return _main(SensorSuiteNode, args)
