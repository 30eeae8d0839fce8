"""Controller, estimator and arbiter parameters: one place that loads and validates them.

Parameter files use the ROS 2 parameter-file layout so that the node shells can pass the very
same file to ``--ros-args --params-file``::

    /**:
      ros__parameters:
        controller:
          rate_hz: 20.0
        estimator:
          ...

Nested mappings are flattened to dotted names (``controller.rate_hz``), exactly as ROS 2 does.
Every value is checked against :data:`SPEC` (type and closed range); a bad value raises
``ValueError`` naming the parameter, the value and the valid range. Unknown names are refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

from balloon_common.paramfile import read_param_file

__all__ = [
    "SPEC",
    "ArbiterParams",
    "ControllerConfig",
    "ControllerParams",
    "EstimatorParams",
    "default_config_path",
    "load_config",
    "read_ros_params",
]

INF = math.inf

#: name -> (default, type, (lo, hi), description). Ranges are closed.
SPEC: dict[str, tuple[Any, type, tuple[float, float] | None, str]] = {
    # ---------------------------------------------------------------- controller
    "controller.rate_hz": (20.0, float, (1.0, 200.0), "control tick rate [Hz]"),
    "controller.gains_file": ("", str, None, "LQR gains YAML; empty = design at start-up"),
    "controller.weights_file": (
        "",
        str,
        None,
        "LQR weights YAML (a packaged one by bare name); empty = the packaged default, "
        "lqr_weights_lean_fast.yaml (the paper's literal weights: lqr_weights.yaml)",
    ),
    "controller.delta_max": (0.2, float, (0.01, 1.0), "hard stop of the stroke [m]"),
    "controller.delta_dot_max": (0.1, float, (0.001, 1.0), "actuator rate limit [m/s]"),
    "controller.delta_margin": (0.01, float, (0.0, 0.1), "stroke kept free before the stop [m]"),
    "controller.delta_dot_margin": (0.002, float, (0.0, 0.05), "rate kept free [m/s]"),
    "controller.accel_max": (1.0, float, (0.01, 100.0), "largest commanded |delta_ddot| [m/s^2]"),
    "controller.brake_accel": (
        0.5,
        float,
        (0.01, 100.0),
        "deceleration assumed by the braking-distance law [m/s^2]",
    ),
    "controller.safe_speed": (0.02, float, (0.001, 0.1), "return-to-centre speed [m/s]"),
    "controller.safe_accel": (0.05, float, (0.001, 10.0), "return-to-centre accel [m/s^2]"),
    "controller.safe_exit_healthy_s": (
        2.0,
        float,
        (0.0, 600.0),
        "inputs healthy this long before leaving safe mode [s]",
    ),
    # ---------------------------------------------------------------- estimator
    "estimator.perfect_measurement": (False, bool, None, "feed truth instead of sensors"),
    "estimator.imu_rate_hz": (100.0, float, (1.0, 1000.0), "IMU (predict) rate [Hz]"),
    "estimator.gyro_noise": (
        2.0e-5,
        float,
        (1e-9, 1.0),
        "gyro white noise per sample 1-sigma [rad/s] (used when the sample carries no covariance)",
    ),
    "estimator.gyro_bias_rw": (1.0e-6, float, (0.0, 1.0), "gyro bias random walk [rad/s/sqrt(s)]"),
    "estimator.gyro_bias_sigma0": (5.0e-5, float, (0.0, 1.0), "initial gyro bias 1-sigma [rad/s]"),
    "estimator.gyro_range": (0.5, float, (0.01, 100.0), "gyro measurement range [rad/s]"),
    "estimator.star_sigma": (
        2.5e-5,
        float,
        (1e-8, 0.1),
        "star tracker 1-sigma when the frame carries none [rad]",
    ),
    "estimator.star_period_s": (0.25, float, (0.01, 10.0), "nominal star tracker period [s]"),
    "estimator.star_timeout_periods": (
        8,
        int,
        (1, 1000),
        "no valid star frame for this many periods = stale",
    ),
    "estimator.star_max_latency_s": (
        0.5,
        float,
        (0.0, 5.0),
        "older frames are refused (replay buffer length) [s]",
    ),
    "estimator.encoder_sigma": (3.0e-6, float, (1e-9, 0.1), "encoder 1-sigma [rad]"),
    "estimator.encoder_timeout_s": (0.25, float, (0.01, 60.0), "encoder stale after [s]"),
    "estimator.imu_timeout_s": (0.1, float, (0.005, 60.0), "IMU stale after [s]"),
    "estimator.actuator_timeout_s": (0.25, float, (0.01, 60.0), "actuator state stale after [s]"),
    "estimator.actuator_sigma_pos": (1.0e-5, float, (1e-9, 0.1), "actuator position 1-sigma [m]"),
    "estimator.actuator_sigma_vel": (1.0e-5, float, (1e-9, 0.1), "actuator rate 1-sigma [m/s]"),
    "estimator.angle_range": (0.35, float, (0.001, 3.2), "plausible |payload angle| [rad]"),
    "estimator.force_sigma": (
        200.0,
        float,
        (0.0, 1e6),
        "white horizontal force on the balloon (process noise) [N]",
    ),
    "estimator.accel_sigma": (
        1.0e-4,
        float,
        (0.0, 10.0),
        "extra white angular-acceleration process noise [rad/s^2]",
    ),
    "estimator.payload_accel_sigma": (
        1.0e-2,
        float,
        (0.0, 10.0),
        "white angular-acceleration process noise on the payload rate, on top of accel_sigma: "
        "the model error of the payload's dynamics under the lean into the apparent gravity "
        "(docs/control.md, 'Rate error under model error') [rad/s^2]",
    ),
    "estimator.tilt_sigma_rel": (
        0.005,
        float,
        (0.0, 1.0),
        "error floor of the tilt's 1-sigma as a fraction of the estimated tilt (the linear "
        "filter's error grows with the motion it linearises; validated against truth, "
        "docs/faults.md 'Sigma calibration') [-]",
    ),
    "estimator.rate_sigma_rel": (
        0.02,
        float,
        (0.0, 1.0),
        "error floor of the tilt rate's 1-sigma as a fraction of the estimated tilt rate "
        "(as tilt_sigma_rel) [-]",
    ),
    "estimator.actuator_accel_sigma": (
        1.0e-3,
        float,
        (0.0, 10.0),
        "actuator acceleration process noise [m/s^2]",
    ),
    "estimator.sigma0_angle": (0.05, float, (1e-9, 1.0), "initial angle 1-sigma [rad]"),
    "estimator.sigma0_rate": (0.02, float, (1e-9, 1.0), "initial rate 1-sigma [rad/s]"),
    "estimator.sigma0_xi": (0.05, float, (1e-9, 10.0), "initial damper ball position 1-sigma [m]"),
    "estimator.sigma0_xi_rate": (0.05, float, (1e-9, 10.0), "initial damper rate 1-sigma [m/s]"),
    "estimator.gyro_euler_kinematics": (
        True,
        bool,
        None,
        "convert the body rates to the rates of the 3-2-1 angles the filters estimate, at the "
        "angles of the last control tick (false: gyro x/y taken as phi_dot/theta_dot) [-]",
    ),
    "estimator.yaw_frame_rotation": (
        False,
        bool,
        None,
        "turn the tether and balloon angle and rate states with the payload's yaw (gyro z) at "
        "every gyro sample: the filters' frame yaws with the payload (docs/control.md, "
        "'Yaw-frame rotation')",
    ),
    # fault detection (docs/control.md, "Fault detection")
    "estimator.nis_window": (
        4,
        int,
        (1, 100),
        "innovation monitor: NIS summed over this many star frames / encoder readings per axis [-]",
    ),
    "estimator.nis_star_threshold": (
        60.0,
        float,
        (1.0, 1e9),
        "star tracker innovation alarm: windowed NIS sum above (chi-square, nis_window dof) [-]",
    ),
    "estimator.nis_encoder_threshold": (
        60.0,
        float,
        (1.0, 1e9),
        "encoder innovation alarm: windowed NIS sum above [-]",
    ),
    "estimator.nis_gyro_window": (
        100,
        int,
        (1, 100000),
        "gyro innovation monitor: over the last this many gyro samples per axis ... [-]",
    ),
    "estimator.nis_gyro_sample_threshold": (
        10.83,
        float,
        (1.0, 1e9),
        "... the samples with NIS above this (chi-square 1 dof, 99.9 %) are counted ... [-]",
    ),
    "estimator.nis_gyro_max_fraction": (
        0.1,
        float,
        (0.0, 1.0),
        "... and more than this fraction of them = the filter's rate inconsistent with the "
        "gyro, estimate invalid (a count, so one jolt of the stepper does not raise it) [-]",
    ),
    "estimator.nis_bias_reset_sigma": (
        5.0e-3,
        float,
        (0.0, 1.0),
        "on a star innovation alarm the gyro bias variance of "
        "that axis is raised by this 1-sigma squared (0 = off) "
        "[rad/s]",
    ),
    "estimator.gyro_bias_max": (
        5.0e-4,
        float,
        (1e-7, 1.0),
        "gyro bias estimate beyond this = gyro out of family, estimate invalid [rad/s]",
    ),
    "estimator.encoder_stuck_samples": (
        16,
        int,
        (2, 100000),
        "encoder stuck: identical reading on both axes for this many samples ... [-]",
    ),
    "estimator.encoder_stuck_motion_lsb": (
        3.0,
        float,
        (0.5, 1e6),
        "... while the payload angle (gyro + star) moved more "
        "than this many encoder quantization steps [-]",
    ),
    "estimator.nis_encoder_model_rel": (
        0.4,
        float,
        (0.0, 10.0),
        "encoder innovation test: relative uncertainty of the model's predicted relative "
        "acceleration covered by the test (0.2: the stated plant tolerances, the value until "
        "2026-12-13; 0.4 removes the false alarms of strong weather; 0 = plain NIS) [-]",
    ),
    "estimator.nis_model_hold_s": (
        1.0,
        float,
        (0.0, 60.0),
        "peak-hold time of the predicted acceleration in that term (>= half the slowest "
        "libration period) [s]",
    ),
    "estimator.encoder_period_s": (
        0.05,
        float,
        (0.001, 10.0),
        "nominal encoder sample interval (largest interval used in that term) [s]",
    ),
    "estimator.max_future_stamp_s": (
        0.05,
        float,
        (0.0, 1.0),
        "measurements stamped later than the tick that delivers them by more than this are "
        "refused (no causal sensor produces them; one control period of real-time delivery "
        "jitter is tolerated) [s]",
    ),
    # ---------------------------------------------------------------- arbiter
    "arbiter.tilt_max_deg": (0.5, float, (0.0, 10.0), "drop condition: tilt below [deg]"),
    "arbiter.tilt_rate_max_deg_s": (0.1, float, (0.0, 10.0), "drop condition: rate below [deg/s]"),
    "arbiter.k_sigma": (3.0, float, (0.0, 10.0), "uncertainty multiple for the margins [-]"),
    "arbiter.tilt_rate_allowance_deg_s": (
        0.0,
        float,
        (0.0, 1.0),
        "extra rate margin: the rate must stay this far below tilt_rate_max_deg_s on top of "
        "k_sigma sigma (0: the calibrated sigma covers the rate error, docs/faults.md, "
        "'Sigma calibration') [deg/s]",
    ),
    "arbiter.consistency_holdoff_s": (
        5.0,
        float,
        (0.0, 600.0),
        "after an inhibited tick (estimate invalid: a sensor stale or an innovation test "
        "failed; controller not in CONTROL) that followed good ones, no release for this long: "
        "five windows of the slowest innovation monitor (star 4 frames, gyro 100 samples: "
        "1 s each) [s]",
    ),
    "arbiter.dwell_s": (2.0, float, (0.0, 600.0), "conditions must hold this long [s]"),
    "arbiter.status_rate_hz": (20.0, float, (0.1, 200.0), "drop status rate [Hz]"),
    "arbiter.armed": (True, bool, None, "release permitted by the operator"),
    "arbiter.earliest_release_s": (0.0, float, (0.0, 1e6), "no release before this sim time [s]"),
    "arbiter.max_estimate_age_s": (
        0.2,
        float,
        (0.0, 60.0),
        "estimate older than this is stale [s]",
    ),
    "arbiter.prediction_horizon_s": (
        60.0,
        float,
        (0.0, 3600.0),
        "how far the next-window prediction looks [s]",
    ),
    "arbiter.max_star_age_s": (
        0.5,
        float,
        (0.0, 60.0),
        "release only if the newest VALID star frame was exposed at most "
        "this long before the tick [s]",
    ),
}


def default_config_path() -> Path:
    """Path of the packaged ``config/controller.yaml``."""
    return Path(str(resources.files("balloon_controller") / "config" / "controller.yaml"))


def read_ros_params(path: str | Path) -> dict[str, Any]:
    """Read a ROS 2 parameter file and return its parameters flattened to dotted names.

    Accepts any node key (``/**``, ``/controller``...) and merges them in file order.
    """
    return read_param_file(path, "parameter file")


def _check(name: str, value: Any) -> Any:
    if name not in SPEC:
        raise ValueError(f"unknown parameter {name!r}; known: {', '.join(sorted(SPEC))}")
    _default, typ, rng, _ = SPEC[name]
    if typ is bool:
        if not isinstance(value, bool):
            raise ValueError(f"parameter {name} = {value!r}: must be true or false")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ValueError(f"parameter {name} = {value!r}: must be a string")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        hint = (
            " (YAML 1.1 reads 1e-5 and 1.0e6 as strings: write 1.0e-5 and 1.0e+6)"
            if isinstance(value, str)
            else ""
        )
        raise ValueError(f"parameter {name} = {value!r}: must be a number in {list(rng)}{hint}")
    if typ is int and float(value) != int(value):
        raise ValueError(f"parameter {name} = {value!r}: must be an integer in {list(rng)}")
    v = typ(value)
    if not math.isfinite(float(v)) or not (rng[0] <= v <= rng[1]):
        raise ValueError(
            f"parameter {name} = {value!r} is out of range; valid range [{rng[0]}, {rng[1]}]"
        )
    return v


@dataclass(frozen=True)
class ControllerParams:
    """Controller tick, actuator limits and command shaping (see docs/control.md)."""

    rate_hz: float
    gains_file: str
    weights_file: str
    delta_max: float
    delta_dot_max: float
    delta_margin: float
    delta_dot_margin: float
    accel_max: float
    brake_accel: float
    safe_speed: float
    safe_accel: float
    safe_exit_healthy_s: float

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class EstimatorParams:
    """Kalman filter noise model, input checks and timeouts."""

    perfect_measurement: bool
    imu_rate_hz: float
    gyro_noise: float
    gyro_bias_rw: float
    gyro_bias_sigma0: float
    gyro_range: float
    star_sigma: float
    star_period_s: float
    star_timeout_periods: int
    star_max_latency_s: float
    encoder_sigma: float
    encoder_timeout_s: float
    imu_timeout_s: float
    actuator_timeout_s: float
    actuator_sigma_pos: float
    actuator_sigma_vel: float
    angle_range: float
    force_sigma: float
    accel_sigma: float
    payload_accel_sigma: float
    tilt_sigma_rel: float
    rate_sigma_rel: float
    actuator_accel_sigma: float
    sigma0_angle: float
    sigma0_rate: float
    sigma0_xi: float
    sigma0_xi_rate: float
    gyro_euler_kinematics: bool
    yaw_frame_rotation: bool
    nis_window: int
    nis_star_threshold: float
    nis_encoder_threshold: float
    nis_gyro_window: int
    nis_gyro_sample_threshold: float
    nis_gyro_max_fraction: float
    nis_bias_reset_sigma: float
    gyro_bias_max: float
    encoder_stuck_samples: int
    encoder_stuck_motion_lsb: float
    nis_encoder_model_rel: float
    nis_model_hold_s: float
    encoder_period_s: float
    max_future_stamp_s: float


@dataclass(frozen=True)
class ArbiterParams:
    """Drop-epoch thresholds, margins and dwell."""

    tilt_max_deg: float
    tilt_rate_max_deg_s: float
    k_sigma: float
    tilt_rate_allowance_deg_s: float
    consistency_holdoff_s: float
    dwell_s: float
    status_rate_hz: float
    armed: bool
    earliest_release_s: float
    max_estimate_age_s: float
    prediction_horizon_s: float
    max_star_age_s: float


@dataclass(frozen=True)
class ControllerConfig:
    controller: ControllerParams
    estimator: EstimatorParams
    arbiter: ArbiterParams

    def as_flat(self) -> dict[str, Any]:
        out = {}
        for sec in ("controller", "estimator", "arbiter"):
            obj = getattr(self, sec)
            for f in fields(obj):
                out[f"{sec}.{f.name}"] = getattr(obj, f.name)
        return out


def load_config(
    path: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> ControllerConfig:
    """Load and validate the flight-software parameters.

    ``path`` None uses the packaged default file; ``overrides`` (dotted names) win over the file.
    Cross-parameter constraints are checked too (e.g. braking within the acceleration limit).
    """
    values = {k: v[0] for k, v in SPEC.items()}
    src = read_ros_params(path if path is not None else default_config_path())
    for k, v in {**src, **(overrides or {})}.items():
        values[k] = _check(k, v)
    _cross_check(values)
    sec = {}
    for name, cls in (
        ("controller", ControllerParams),
        ("estimator", EstimatorParams),
        ("arbiter", ArbiterParams),
    ):
        sec[name] = cls(**{f.name: values[f"{name}.{f.name}"] for f in fields(cls)})
    return ControllerConfig(**sec)


def _cross_check(v: dict[str, Any]) -> None:
    if v["controller.brake_accel"] > v["controller.accel_max"]:
        raise ValueError(
            f"parameter controller.brake_accel = {v['controller.brake_accel']} "
            f"must not exceed controller.accel_max = {v['controller.accel_max']}"
        )
    if v["controller.delta_margin"] >= v["controller.delta_max"]:
        raise ValueError(
            f"parameter controller.delta_margin = {v['controller.delta_margin']} "
            f"must be below controller.delta_max = {v['controller.delta_max']}"
        )
    if v["controller.delta_dot_margin"] >= v["controller.delta_dot_max"]:
        raise ValueError(
            "parameter controller.delta_dot_margin = "
            f"{v['controller.delta_dot_margin']} must be below "
            f"controller.delta_dot_max = {v['controller.delta_dot_max']}"
        )
    if v["controller.safe_speed"] > v["controller.delta_dot_max"]:
        raise ValueError(
            f"parameter controller.safe_speed = {v['controller.safe_speed']} "
            f"must not exceed controller.delta_dot_max"
        )
    if v["estimator.star_max_latency_s"] < 0:
        raise ValueError("estimator.star_max_latency_s must be >= 0")
