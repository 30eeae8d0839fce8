"""Shared pieces of the controller and arbiter node shells (rclpy; not used by the cores).

Parameters: every flight-software parameter of :data:`balloon_controller.params.SPEC` is declared
with a ParameterDescriptor (description, range) under its dotted name; validation is the cores'
single place (:func:`balloon_controller.params.load_config`). Node-level parameters: ``damper``,
``plant_params_file`` (the plant YAML; empty = packaged default), ``dt_plant``.
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from balloon_common.node_util import drop_sim_clock

from .params import SPEC, ControllerConfig, load_config

__all__ = ["declare_fsw_parameters", "design_or_load_gains", "ns_to_t", "stamp_ns_to_t"]

NODE_PARAMS: dict[str, tuple[Any, str]] = {
    "damper": (True, "plant has the ball damper fitted (gains must match)"),
    "plant_params_file": ("", "plant parameter YAML (empty: packaged default)"),
    "dt_plant": (0.01, "[s] plant step: canonical times are k * dt_plant"),
    "lockstep": (True, "wait for actuator state and sensor syncs of every tick (SIL)"),
    "sensor_nodes": (
        ["star_tracker_node", "encoder_node", "imu_node"],
        "sensor node names whose /sensors/sync close a tick",
    ),
    "input_timeout": (
        5.0,
        "[s] wall time a lock-step tick waits for its barrier before it runs "
        "with what has arrived (missing sensors are then stale -> safe mode)",
    ),
    "realtime_deadline": (
        0.02,
        "[s] real-time mode: wall time a tick waits, after its first input arrived, for the "
        "rest of its barrier before it runs with what has arrived (inputs_late in status)",
    ),
}


def _descriptor(name: str) -> ParameterDescriptor:
    _default, typ, rng, text = SPEC[name]
    d = ParameterDescriptor(description=text + (f"; valid [{rng[0]}, {rng[1]}]" if rng else ""))
    if typ is float:
        d.floating_point_range = [
            FloatingPointRange(from_value=float(rng[0]), to_value=float(rng[1]))
        ]
    elif typ is int:
        d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]), step=1)]
    return d


def declare_fsw_parameters(
    node: Node, extra: tuple[str, ...]
) -> tuple[ControllerConfig, dict[str, Any]]:
    """Declare SPEC + the node parameters named in ``extra``; return (config, node values).

    The flight-software nodes time everything by message stamps (and the steady clock for
    liveness): they never read the ROS clock and do not subscribe to ``/clock``
    (:func:`~balloon_common.node_util.drop_sim_clock`)."""
    values = {}
    for name in SPEC:
        given = node._parameter_overrides.get(name)
        # declare without range enforcement by rclpy: load_config gives the one clear message
        desc = _descriptor(name)
        desc.floating_point_range = []
        desc.integer_range = []
        desc.dynamic_typing = True
        values[name] = node.declare_parameter(name, SPEC[name][0], desc).value
        if given is not None:
            values[name] = given.value
    own = {}
    for name in extra:
        default, text = NODE_PARAMS[name]
        own[name] = node.declare_parameter(
            name, default, ParameterDescriptor(description=text)
        ).value
    unknown = sorted(
        n for n in node._parameter_overrides if n not in node._parameters and n != "use_sim_time"
    )
    if unknown:
        raise ValueError(f"{node.get_name()}: unknown parameter(s) {unknown}")
    cfg = load_config(overrides=values)
    drop_sim_clock(node)
    return cfg, own


def design_or_load_gains(cfg: ControllerConfig, own: dict[str, Any]):
    """Plant params, gains (file or designed now; checked against the plant), reduced models."""
    from balloon_plant.model import linear_model
    from balloon_plant.params import PlantParams, load_plant_params

    from .lqr import design_lqr, load_gains, load_weights, reduce_model
    from .params import read_ros_params

    if own["plant_params_file"]:
        # the plant node's file also holds node-level keys (duration, ic.*, ...): keep the
        # PlantParams fields, validated by the plant's own loader
        flat = read_ros_params(own["plant_params_file"])
        names = set(PlantParams().to_dict())
        params = PlantParams.from_dict({k: v for k, v in flat.items() if k in names})
    else:
        params = load_plant_params(None)
    damper = bool(own["damper"])
    lm = linear_model(params, damper)
    if cfg.controller.gains_file:
        gains = load_gains(cfg.controller.gains_file)
        gains.check_params(params, damper)
    else:
        gains = design_lqr(
            params, load_weights(cfg.controller.weights_file or None), damper=damper, model=lm
        )
    A, B, E = lm.state_space(params.K_delta)
    models = {ax: reduce_model(A, B, E, lm.coords, ax) for ax in ("pitch", "roll")}
    return params, gains, models, lm


def ns_to_t(ns: int, dt_ns: int, dt: float) -> float:
    """Canonical time ``k * dt`` with ``k = round(ns / dt_ns)`` (bit-identical to in-process)."""
    return round(ns / dt_ns) * dt


def stamp_ns_to_t(stamp, dt_ns: int, dt: float) -> float:
    """:func:`ns_to_t` of a ``builtin_interfaces/Time`` stamp."""
    return ns_to_t(stamp.sec * 1_000_000_000 + stamp.nanosec, dt_ns, dt)
