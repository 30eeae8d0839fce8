"""In-process closed-loop runner: plant, sensors, estimator, controller, arbiter in one process.

``balloon simulate`` composes the same ROS-free cores as the nodes on the SIL schedule of
docs/architecture.md and writes ``timeseries.npz`` and ``metrics.json`` to ``--out``.

Random generators (all explicit, from ``--seed N`` via :func:`derive_seeds`): the weather phases
(only when the scenario sets ``random_phases``: ``PlantParams.seed = seeds["weather"]``), and the
star tracker, encoder and IMU configs' ``seed`` (each model builds ``default_rng(seed)``). The SIL
nodes get exactly these parameters from :func:`sil_parameters` (the single definition).

Two plant parameter sets (:func:`plant_param_sets`): the flight software's MODEL (package defaults
or ``params_file``, then the scenario's ``plant:``) is what the LQR is designed on, what the
estimator's reduced models and the controller's gains check use; the TRUE plant is the model with
the scenario's ``truth:`` overrides on top (neutral buoyancy re-derived when a mass changes, see
:func:`truth_overrides`). Without ``truth:`` both are the same object.

Order of operations at plant step j (t_j = j * dt_plant, canonical float ``j * dt_plant``):
  1. ``truth_j = plant.truth()`` (state at t_j).
  2. Sensors sample truth_j in the fixed order IMU, encoder (if due), star tracker (if due);
     each measurement goes into the sensor's delay line (stamp = sample time, available at
     ``t_available``, already rounded up to the plant-step grid by the sensor model).
  3. Messages with ``t_available <= t_j`` are popped (per sensor, availability order) and buffered
     for the controller.
  4. If t_j is a control tick t_k (j % (dt_control/dt_plant) == 0): the estimator is fed in the
     canonical order IMU (by stamp), encoder, star tracker (by publish stamp), actuator state at
     t_k; ``est = estimator.estimate(t_k)``; ``cmd = controller.tick(t_k, est, delta, delta_dot)``;
     ``estimator.set_command(t_k, cmd.u)``; ``arbiter.update(t_k, est, cmd.mode)``; a release
     stamped t_k records ``truth_j`` (the capsule stays attached: release is recorded, not
     executed, as in SIL). Perfect-measurement mode replaces the estimator by the truth at t_k.
  5. ``plant.advance(cmd.u, dt_plant)`` (command held on [t_k, t_k + dt_control)).
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import json
import math
import sys
import time
from importlib import resources
from pathlib import Path
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

from balloon_common.paramfile import flatten, load_yaml_file

__all__ = [
    "Scenario",
    "derive_seeds",
    "initial_offsets",
    "load_scenario",
    "plant_param_sets",
    "register",
    "run",
    "sil_parameters",
    "truth_overrides",
]

DT_CONTROL = 0.05
SEED_STREAMS = ("weather", "star_tracker", "encoder", "imu")
_MASSES = ("m_B", "m_G", "m_C")
#: PlantParams names a ``truth:`` section may not change: the schedule shared by the plant, the
#: sensors and the flight software (docs/architecture.md, "Timing")
TRUTH_REFUSED = ("dt_plant",)


def derive_seeds(seed: int) -> dict[str, int]:
    """Integer seed of every random stream for run seed N: ``16 * N + index`` (mod 2^31 - 1)."""
    return {name: (16 * int(seed) + i) % (2**31 - 1) for i, name in enumerate(SEED_STREAMS)}


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A named scenario: plant/weather overrides, damper, initial state, sensor and FSW overrides.

    File format (plain YAML mapping)::

        name: nominal
        description: ...
        damper: true
        perfect_sensors: false
        random_phases: false        # weather phases drawn from the run seed
        plant: {wind_scale: 0.2, ...}           # PlantParams field overrides: the plant AND the
                                                # flight software's model (LQR, estimator)
        truth: {m_G: 880.0, K_delta: 0.9}       # PlantParams overrides of the simulated plant
                                                # ONLY (model error: the flight software never
                                                # sees them); a changed m_B/m_G/m_C re-derives
                                                # m_air = m_B + m_G + m_C and m_a = m_air / 2
                                                # unless given; dt_plant is refused
        initial: {theta_P_deg: 3.0, theta_T_deg: 0.1, ...}   # <coord>_deg / <coord>_dot_deg_s
        sensors: {star_tracker.latency_s: 0.1}  # balloon_sensors config overrides
        flight_software: {arbiter.dwell_s: 2.0} # balloon_controller parameter overrides

    True plant = package defaults (or ``--params``) + ``plant`` + ``truth``; the flight
    software's model = defaults + ``plant`` (:func:`plant_param_sets`).
    """

    name: str
    description: str
    damper: bool
    perfect_sensors: bool
    random_phases: bool
    plant: dict[str, Any]
    initial: dict[str, float]
    sensors: dict[str, Any]
    flight_software: dict[str, Any]
    source: str
    truth: dict[str, Any] = dataclasses.field(default_factory=dict)


def scenario_dir() -> Path:
    return Path(str(resources.files("balloon_tools") / "scenarios"))


def load_scenario(name_or_path: str | None) -> Scenario:
    """``nominal`` / ``paper-literal`` (packaged) or a path to a scenario YAML."""
    name_or_path = name_or_path or "nominal"
    p = Path(name_or_path)
    if not p.suffix:
        p = scenario_dir() / f"{name_or_path}.yaml"
    if not p.is_file():
        known = sorted(x.stem for x in scenario_dir().glob("*.yaml"))
        raise ValueError(f"scenario {name_or_path!r} not found (known: {known}, or a file path)")
    doc = load_yaml_file(p, "scenario")
    if doc is None:  # an empty file is a mistake, not "the defaults" (that is `nominal`)
        raise ValueError(f"scenario {p}: the file is empty")
    if not isinstance(doc, dict):
        raise ValueError(
            f"scenario {p}: expected a mapping of scenario keys (plant:, initial:, ...), "
            f"got {type(doc).__name__} {str(doc)[:40]!r}"
        )
    for key in ("plant", "initial", "sensors", "flight_software", "truth"):
        if not isinstance(doc.get(key) or {}, dict):
            raise ValueError(f"scenario {p}: {key}: expected a mapping, got {doc[key]!r}")
    allowed = {
        "name",
        "description",
        "damper",
        "perfect_sensors",
        "random_phases",
        "plant",
        "initial",
        "sensors",
        "flight_software",
        "truth",
    }
    unknown = set(doc) - allowed
    if unknown:
        raise ValueError(f"{p}: unknown scenario keys {sorted(unknown)}; valid: {sorted(allowed)}")
    try:  # every key by the same typed checks as the nodes' parameters
        _check_scenario_sections(doc)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"scenario {p}: {exc}") from exc
    truth = dict(doc.get("truth") or {})
    if truth:
        from balloon_plant.params import PlantParams

        try:  # names, types and ranges by the plant's own validation (package defaults)
            nominal = {**PlantParams().to_dict(), **dict(doc.get("plant") or {})}
            PlantParams.from_dict(nominal | truth_overrides(nominal, truth))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{p}: truth: {exc}") from exc
    return Scenario(
        name=str(doc.get("name", p.stem)),
        description=str(doc.get("description", "")),
        damper=bool(doc.get("damper", True)),
        perfect_sensors=bool(doc.get("perfect_sensors", False)),
        random_phases=bool(doc.get("random_phases", False)),
        plant=dict(doc.get("plant") or {}),
        initial=dict(doc.get("initial") or {}),
        sensors=dict(doc.get("sensors") or {}),
        # nested mappings (estimator: {nis_window: 6}) or dotted names, as in a parameter file
        flight_software=flatten(doc.get("flight_software") or {}),
        source=str(p),
        truth=truth,
    )


def _check_scenario_sections(doc: dict[str, Any]) -> None:
    """``plant:`` by the plant's validation, ``sensors:`` by the sensor configs' and
    ``initial:`` by :func:`initial_offsets` (ValueError naming the key, value and range)."""
    from balloon_plant.params import PlantParams

    plant = dict(doc.get("plant") or {})
    if plant:
        try:
            PlantParams.from_dict({**PlantParams().to_dict(), **plant})
        except (ValueError, TypeError) as exc:
            raise ValueError(f"plant: {exc}") from None
    for key, val in (doc.get("sensors") or {}).items():
        _sensor_group(str(key))
        if val is None:
            raise ValueError(f"sensors: {key} has no value")
    if doc.get("sensors"):
        from balloon_sensors.config import load_sensors_config

        base = load_sensors_config()
        groups: dict[str, dict[str, Any]] = {}
        for key, val in doc["sensors"].items():
            g, _, f = str(key).partition(".")
            groups.setdefault(g, {})[f] = val
        for g, fields in groups.items():
            try:
                dataclasses.replace(getattr(base, g), **fields)
            except TypeError as exc:
                known = sorted(f.name for f in dataclasses.fields(getattr(base, g)))
                bad = sorted(set(fields) - set(known))
                raise ValueError(f"sensors: unknown {g} field(s) {bad}; known: {known}") from exc
            except ValueError as exc:
                raise ValueError(f"sensors: {g}: {exc}") from None
    initial_offsets(dict(doc.get("initial") or {}))


def _sensor_group(key: str) -> str:
    g, _, f = key.partition(".")
    if g not in ("star_tracker", "encoder", "imu") or not f:
        raise ValueError(f"sensor override {key!r}: use star_tracker.*, encoder.*, imu.*")
    return g


def truth_overrides(nominal: Any, truth: dict[str, Any]) -> dict[str, Any]:
    """The ``truth:`` overrides as applied to the simulated plant: ``truth`` plus, when it changes
    m_B, m_G or m_C, the neutral-buoyancy masses ``m_air = m_B + m_G + m_C`` and
    ``m_a = m_air / 2`` of the true plant (each unless ``truth`` gives it). ``nominal``: the flight
    software's parameters (a PlantParams or a full mapping). Refuses :data:`TRUTH_REFUSED`."""
    out = dict(truth)
    bad = sorted(set(out) & set(TRUTH_REFUSED))
    if bad:
        raise ValueError(
            f"truth overrides {bad}: the plant step is the schedule shared with the sensors "
            "and the flight software; set it in plant:"
        )
    if any(m in out for m in _MASSES):
        nom = nominal.to_dict() if hasattr(nominal, "to_dict") else dict(nominal)
        full = nom | out
        if "m_air" not in out:
            out["m_air"] = float(full["m_B"]) + float(full["m_G"]) + float(full["m_C"])
        if "m_a" not in out:
            out["m_a"] = out["m_air"] / 2.0
    return out


def plant_param_sets(
    scn: Scenario, seeds: dict[str, int], params_file: str | None = None
) -> tuple[Any, Any, dict[str, Any]]:
    """``(model, true, truth)``: the flight software's PlantParams (defaults or ``params_file``
    + the scenario's ``plant``, with the seeded weather phases when ``random_phases``), the
    simulated plant's (``model`` + ``truth``; the same object without a ``truth:`` section) and
    the truth overrides as applied (:func:`truth_overrides`)."""
    from balloon_plant.params import load_plant_params

    base = load_plant_params(params_file)
    plant_over = dict(scn.plant)
    if scn.random_phases:
        plant_over.update(random_phases=1, seed=seeds["weather"])
    model = dataclasses.replace(base, **plant_over)
    truth = truth_overrides(model, dict(scn.truth)) if scn.truth else {}
    true = model.replace(**truth) if truth else model
    return model, true, truth


def initial_offsets(initial: dict[str, float]) -> dict[str, float]:
    """Scenario ``initial`` (``<coord>_deg``, ``<coord>_dot_deg_s``, ``<coord>_m``) -> the plant's
    offsets in SI (``<coord>`` / ``<coord>_dot``, rad or m), as the plant node's ``ic.*``."""
    out: dict[str, float] = {}
    for key, val in initial.items():
        if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
            raise ValueError(f"initial.{key} = {val!r}: must be a finite number")
        if key.endswith("_deg") and not key.endswith("_dot_deg") and not -180 <= val <= 180:
            raise ValueError(f"initial.{key} = {val!r} out of range: valid [-180, 180] deg")
        if key.endswith("_dot_deg_s"):
            out[key[: -len("_dot_deg_s")] + "_dot"] = math.radians(float(val))
        elif key.endswith("_deg"):
            out[key[: -len("_deg")]] = math.radians(float(val))
        elif key.endswith("_m"):
            out[key[: -len("_m")]] = float(val)
        else:
            raise ValueError(
                f"initial condition {key!r}: use <coord>_deg, <coord>_dot_deg_s, <coord>_m"
            )
    return out


def sil_parameters(
    scenario: str | Scenario | None,
    seed: int,
    *,
    damper: bool | None = None,
    perfect_sensors: bool | None = None,
) -> dict[str, dict[str, Any]]:
    """Node parameters that make a SIL run equal to ``run(scenario, seed=seed, ...)``.

    ``{"plant_node": {...PlantParams overrides (plant + truth), damper, ic.<coord>...},
    "star_tracker_node": {"star_tracker.seed": ...}, "encoder_node": ..., "imu_node": ...,
    "controller_node": {...flight-software overrides}, "arbiter_node": ..., "plant_physics":
    {...}}``; ``plant_physics`` is not a node: the PlantParams overrides of the flight software's
    model (the file the controller's and arbiter's ``plant_params_file`` must hold; without
    the scenario's ``truth:`` overrides, which only the plant node gets).
    """
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    seeds = derive_seeds(seed)
    plant = dict(scn.plant)
    if scn.random_phases:
        plant.update(random_phases=1, seed=seeds["weather"])
    physics = dict(plant)
    if scn.truth:
        from balloon_plant.params import PlantParams

        plant.update(truth_overrides(PlantParams().to_dict() | physics, dict(scn.truth)))
    plant["damper"] = scn.damper if damper is None else bool(damper)
    for k, v in initial_offsets(scn.initial).items():
        plant[f"ic.{k}"] = v
    sens = {"star_tracker_node": {}, "encoder_node": {}, "imu_node": {}}
    for k, v in scn.sensors.items():
        sens[k.split(".", 1)[0] + "_node"][k] = v
    for g in ("star_tracker", "encoder", "imu"):
        sens[f"{g}_node"][f"{g}.seed"] = seeds[g]
    perfect = scn.perfect_sensors if perfect_sensors is None else bool(perfect_sensors)
    ctl = {
        **scn.flight_software,
        "estimator.perfect_measurement": perfect,
        "damper": plant["damper"],
    }
    return {
        "plant_node": plant,
        **sens,
        "controller_node": ctl,
        "arbiter_node": dict(ctl),
        "plant_physics": physics,
    }


def _sensor_models(scn: Scenario, seeds: dict[str, int]):
    from balloon_sensors.config import (
        EncoderConfig,
        ImuConfig,
        StarTrackerConfig,
        load_sensors_config,
    )
    from balloon_sensors.encoder import RotaryEncoder
    from balloon_sensors.imu import Imu
    from balloon_sensors.star_tracker import StarTracker

    base = load_sensors_config()
    groups = {"star_tracker": {}, "encoder": {}, "imu": {}}
    for k, v in scn.sensors.items():
        g, _, f = k.partition(".")
        if g not in groups or not f:
            raise ValueError(f"sensor override {k!r}: use star_tracker.*, encoder.*, imu.*")
        groups[g][f] = v
    # the seeds go into the configs (as the SIL nodes get them), the models seed themselves
    st_cfg = dataclasses.replace(
        base.star_tracker, **groups["star_tracker"], seed=seeds["star_tracker"]
    )
    en_cfg = dataclasses.replace(base.encoder, **groups["encoder"], seed=seeds["encoder"])
    im_cfg = dataclasses.replace(base.imu, **groups["imu"], seed=seeds["imu"])
    assert (
        isinstance(st_cfg, StarTrackerConfig)
        and isinstance(en_cfg, EncoderConfig)
        and isinstance(im_cfg, ImuConfig)
    )
    return StarTracker(st_cfg), RotaryEncoder(en_cfg), Imu(im_cfg)


def run(
    scenario: str | Scenario | None = None,
    *,
    duration: float = 300.0,
    seed: int = 0,
    params_file: str | None = None,
    perfect_sensors: bool | None = None,
    damper: bool | None = None,
    out: str | Path | None = None,
    progress: bool = False,
    gains_file: str | None = None,
    fsw_overrides: dict[str, Any] | None = None,
    linear: bool = False,
    stop_on_release: bool = False,
) -> dict[str, Any]:
    """Run one closed-loop simulation; return the metrics (and write them if ``out``).

    ``stop_on_release``: end the run at the release tick (as the plant node's parameter of the
    same name), for campaigns: the time series and the metrics then cover [0, release] only
    (see ``docs/campaigns.md``, "Throughput"); a run without release still runs ``duration``.
    """
    from balloon_controller.arbiter import Arbiter, WindowPredictor
    from balloon_controller.controller import Controller
    from balloon_controller.estimator import Estimator, TruthEstimator, gyro_variance
    from balloon_controller.lqr import design_lqr, load_gains, load_weights, reduce_model
    from balloon_controller.params import load_config
    from balloon_plant.initial import initial_state, rotation_to_quaternion
    from balloon_plant.model import linear_model
    from balloon_plant.sim import Plant
    from balloon_sensors.rotations import c_pi_from_quat
    from balloon_sensors.timing import TIME_TOL_S, DelayLine

    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    damper = scn.damper if damper is None else bool(damper)
    perfect = scn.perfect_sensors if perfect_sensors is None else bool(perfect_sensors)
    seeds = derive_seeds(seed)
    # params: the flight software's model (LQR, estimator, gains check); true_params: the
    # simulated plant (= params unless the scenario has a truth: section)
    params, true_params, truth_over = plant_param_sets(scn, seeds, params_file)
    fsw = load_config(
        overrides={
            **scn.flight_software,
            **(fsw_overrides or {}),
            "estimator.perfect_measurement": perfect,
        }
    )
    # Weather(true_params): as the plant node
    plant = Plant(true_params, damper=damper, linear=linear)
    initial_state(plant, initial_offsets(scn.initial))
    # the flight software's linear model: the nominal one (as controller_node builds it)
    lm = plant.linear_model if true_params is params else linear_model(params, damper)
    A, B, E = lm.state_space(params.K_delta)
    models = {ax: reduce_model(A, B, E, lm.coords, ax) for ax in ("pitch", "roll")}
    t_design = time.perf_counter()
    if gains_file:
        gains = load_gains(gains_file)
    else:
        w = load_weights(fsw.controller.weights_file or None)
        gains = design_lqr(params, w, damper=damper, model=lm)
    t_design = time.perf_counter() - t_design
    controller = Controller(gains, fsw.controller, plant_params=params, damper=damper)
    est_core = (
        TruthEstimator(models, coords=plant.coords) if perfect else Estimator(models, fsw.estimator)
    )
    Acl = {ax: models[ax].A - models[ax].B @ gains.axes[ax].G for ax in models}
    ia = {ax: models[ax].index(models[ax].coords[2]) for ax in models}
    ir = {ax: models[ax].index(models[ax].coords[2] + "_dot") for ax in models}
    predictor = WindowPredictor(Acl, ia, ir, DT_CONTROL, fsw.arbiter.prediction_horizon_s)
    arbiter = Arbiter(fsw.arbiter, predictor)
    st, enc, imu = _sensor_models(scn, seeds)
    lines = {"encoder": DelayLine(), "star": DelayLine()}

    dtp = true_params.dt_plant
    n_ctrl = round(DT_CONTROL / dtp)
    n_steps = round(duration / dtp)
    n_ticks = n_steps // n_ctrl + 1
    rec = {
        k: np.full(n_ticks, np.nan)
        for k in (
            "t",  # the order of the row tuples recorded at each tick below
            "tilt_true",
            "rate_true",
            "tilt_est",
            "tilt_sigma",
            "rate_est",
            "rate_sigma",
            "theta_P",
            "phi_P",
            "theta_T",
            "phi_T",
            "theta_B",
            "phi_B",
            "theta_P_est",
            "phi_P_est",
            "delta_1",
            "delta_2",
            "delta_dot_1",
            "delta_dot_2",
            "u_1",
            "u_2",
            "u_lqr_1",
            "u_lqr_2",
            "mode",
            "arb_state",
            "tilt_margin",
            "rate_margin",
            "eta",
            "limited_1",
            "limited_2",
            "rate_limited",
            "at_stop",
            "est_valid",
        )
    }
    coords = list(plant.coords)
    ix = {c: coords.index(c) for c in ("theta_P", "phi_P", "theta_T", "phi_T", "theta_B", "phi_B")}
    ixq = [ix[c] for c in ("theta_P", "phi_P", "theta_T", "phi_T", "theta_B", "phi_B")]
    i_theta = models["pitch"].index("theta_P")
    i_phi = models["roll"].index("phi_P")
    rows: list[tuple] = []  # one tuple per tick, in the key order of rec
    gyro_var = gyro_variance(imu.gyro.covariance)  # what the sensor_msgs/Imu covariance carries
    imu_line: list = []  # heap of (t_available, seq, push count, stamp, omega row)
    n_imu_push = 0
    u = np.zeros(2)
    release = None
    release_truth = None
    tick_cost = []
    k = 0
    wall0 = time.perf_counter()
    last_print = 0.0
    show = progress and sys.stderr.isatty()
    # truth rows of the steps not yet sampled: step j0 .. j0 + len - 1 (row = state at t_j)
    tb = _truth_row(plant.truth())
    j0 = 0
    enc_clock, st_clock = enc.clock, st.clock
    while True:
        nrow = tb.tilt.shape[0]
        # 2. sensors at each plant step of the interval, each sensor in time order; the
        #    attitude goes through the same quaternion round trip as /plant/state in SIL
        #    (bit-identical sensor outputs; only the star tracker reads it, the runner does not
        #    sample the magnetometer: the flight software does not use it)
        ts = [(j0 + i) * dtp for i in range(nrow)]
        due = [i for i in range(nrow) if imu.due(ts[i])]
        gyro_now = None  # (stamps, omega rows) of this tick's gyro samples, when direct
        if due:
            # the flight software reads the gyros only: no accelerometer (nor magnetometer);
            # without IMU faults the gyro rows alone (Imu.sample_gyro_block)
            all_due = len(due) == nrow
            ts_due = ts if all_due else [ts[i] for i in due]
            w_due = tb.omega_P if all_due else tb.omega_P[due]
            gb = imu.sample_gyro_block(ts_due, w_due)
            if gb is not None:
                b_st, b_ta, b_seq, b_gyro = gb
                b_all_ok = True
            else:
                f_due = tb.specific_force_P if all_due else tb.specific_force_P[due]
                blk = imu.sample_block(ts_due, w_due, f_due, accel=False)
                b_ta, b_seq, b_st = blk.t_available.tolist(), blk.seq.tolist(), blk.stamp.tolist()
                b_gyro, b_all_ok = blk.angular_velocity, bool(blk.valid.all())
            if (
                (j0 + nrow - 1) % n_ctrl == 0
                and not imu_line
                and b_all_ok
                and max(b_ta) <= ts[-1] + TIME_TOL_S
                and all(b_st[i] < b_st[i + 1] for i in range(len(b_st) - 1))
            ):
                # all of them delivered at this interval's tick, nothing else queued, stamps in
                # order: what the delay line would give, without it
                gyro_now = (b_st, b_gyro)
            else:
                b_w = b_gyro.tolist()
                b_ok = [True] * len(due) if gb is not None else blk.valid.tolist()
                for i in range(len(due)):
                    if b_ok[i]:
                        n_imu_push += 1
                        heapq.heappush(imu_line, (b_ta[i], b_seq[i], n_imu_push, b_st[i], b_w[i]))
        for i in range(nrow):
            # SampleClock.due is False before its next slot (within TIME_TOL_S): not called then
            ti = ts[i]
            if ti >= enc_clock.next_due - TIME_TOL_S and enc.due(ti):
                lines["encoder"].push(enc.sample(ti, tb.encoder[i]))
            if ti >= st_clock.next_due - TIME_TOL_S and st.due(ti):
                C_PI = c_pi_from_quat(np.array(rotation_to_quaternion(tb.C_PI[i]), float))
                lines["star"].push(st.sample(ti, C_PI))
        j = j0 + nrow - 1
        t = ts[-1]
        if j % n_ctrl == 0:
            # 3. deliveries up to t (one pop per tick gives the per-step pops' order: an item is
            #    never available before it was pushed) and 4. the control tick
            c0 = time.perf_counter()
            act = plant.actuator_state()
            if gyro_now is None:
                imus = []
                while imu_line and imu_line[0][0] <= t + TIME_TOL_S:
                    imus.append(heapq.heappop(imu_line))
                imus.sort(key=lambda m: (m[3], m[1]))  # canonical: by stamp, seq
                gyro_now = ([m[3] for m in imus], [m[4] for m in imus])
            encs, stars = lines["encoder"].pop_ready(t), lines["star"].pop_ready(t)
            if perfect:
                est_core.add_truth(t, tb.q[-1], tb.qd[-1])
            else:
                _feed_block(est_core, gyro_now, encs, stars, t, act, gyro_var)
            gyro_now = None
            est = est_core.estimate(t)
            cmd = controller.tick(t, est, act.delta, act.delta_dot)
            est_core.set_command(t, cmd.u)
            u = cmd.u
            status, rel = arbiter.update(t, est, cmd.mode, cmd.reason)
            tick_cost.append(time.perf_counter() - c0)
            tilt_true, rate_true = tb.tilt[-1], tb.tilt_rate[-1]
            if rel is not None and release is None:
                release, release_truth = rel, _TruthAt(float(tilt_true), float(rate_true))
            q = tb.q[-1].tolist()
            rows.append(
                (
                    t,
                    tilt_true,
                    rate_true,
                    est.tilt,
                    est.tilt_sigma,
                    est.tilt_rate,
                    est.tilt_rate_sigma,
                    *[q[i] for i in ixq],
                    est.x["pitch"][i_theta],
                    est.x["roll"][i_phi],
                    *act.delta.tolist(),
                    *act.delta_dot.tolist(),
                    *cmd.u,
                    *cmd.u_lqr,
                    cmd.mode,
                    status.state,
                    status.tilt_margin,
                    status.tilt_rate_margin,
                    status.next_window_eta,
                    *cmd.limited,
                    1.0 if any(act.rate_limited.tolist()) else 0.0,  # = float(.any())
                    1.0 if any(act.at_stop.tolist()) else 0.0,
                    float(est.valid),
                )
            )
            k += 1
            if show and time.perf_counter() - last_print > 0.5:
                last_print = time.perf_counter()
                frac = j / max(n_steps, 1)
                el = last_print - wall0
                sys.stderr.write(
                    f"\rsimulate {scn.name}: {t:7.1f}/{duration:.0f} s sim "
                    f"({100 * frac:5.1f} %, {el:5.1f} s wall, ETA "
                    f"{el / max(frac, 1e-9) - el:5.1f} s)   "
                )
                sys.stderr.flush()
            if release is not None and stop_on_release:
                break
        if j >= n_steps:
            break
        # 5. the plant steps to the next control tick (or the end), command held, in one call;
        #    actuator_state() flags the last step of the interval only (as step-by-step
        #    advance() does)
        m = min(n_ctrl - j % n_ctrl, n_steps - j)
        tb = plant.advance_record(u, m * dtp, flags_last_step=True)
        j0 = j + 1
    if show:
        sys.stderr.write("\n")
    if rows:
        cols = np.array(rows, dtype=float)
        for i, key in enumerate(rec):
            rec[key][:k] = cols[:, i]
    wall = time.perf_counter() - wall0
    metrics = _metrics(
        rec,
        k,
        fsw,
        gains,
        release,
        release_truth,
        tick_cost,
        scn,
        seed,
        seeds,
        damper,
        perfect,
        duration,
        wall,
        t_design,
        controller,
        arbiter,
        linear,
    )
    metrics["truth_overrides"] = truth_over
    metrics["stop_on_release"] = bool(stop_on_release)
    metrics["sim_end_s"] = float(rec["t"][k - 1])
    metrics["model_error"] = {
        k: [v, getattr(true_params, k)]
        for k, v in params.to_dict().items()
        if getattr(true_params, k) != v
    }
    if out is not None:
        from balloon_common.atomic import atomic_path, write_text_atomic

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "timeseries.npz") as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(
                fh, **{kk: v[:k] for kk, v in rec.items()}, perfect_measurement=np.array(perfect)
            )
        write_text_atomic(
            out / "metrics.json", json.dumps(metrics, indent=1, default=_json_default)
        )
    return metrics


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class _TruthAt(NamedTuple):
    """The capsule's true tilt and tilt rate at the release stamp."""

    tilt: float
    tilt_rate: float


def _truth_row(tr) -> SimpleNamespace:
    """One PlantTruth as a one-row TruthBatch."""
    return SimpleNamespace(
        q=tr.q[None],
        qd=tr.qd[None],
        C_PI=np.asarray(tr.C_PI)[None],
        omega_P=np.asarray(tr.omega_P)[None],
        specific_force_P=np.asarray(tr.specific_force_P)[None],
        encoder=np.asarray(tr.encoder)[None],
        tilt=np.array([tr.tilt]),
        tilt_rate=np.array([tr.tilt_rate]),
    )


def _feed_block(est, gyro, encs, stars, t, act, gyro_var) -> None:
    """Feed one tick's deliveries in the canonical order of
    :func:`balloon_controller.estimator.feed_canonical` (shared with the controller node): the
    gyro samples ``(stamps, omega rows)``, already sorted by (stamp, seq), as one
    :meth:`Estimator.add_gyro_block` (bit-identical to one ``add_gyro`` per sample),
    then encoder, star tracker and actuator state (:meth:`Estimator.feed_block`: one compiled
    program for a tick without star frames). Only what the ROS messages carry is used
    (e.g. no gyro saturation flag: sensor_msgs/Imu has none)."""
    encl, starl = feed_tuples(encs, stars)
    est.feed_block(t, gyro[0], gyro[1], gyro_var, encl, starl, act.delta, act.delta_dot)


def feed_tuples(encs, stars) -> tuple[list, list]:
    """Encoder and star-tracker measurements as the tuples of
    :func:`balloon_controller.estimator.feed_canonical` (what the controller node builds from
    the messages)."""
    encl = [
        (m.stamp, np.asarray(m.angle, float), bool(m.valid), float(m.variance[0])) for m in encs
    ]
    starl = [
        (
            m.stamp,
            m.t_available,
            m.seq,
            np.asarray(m.quaternion, float) if m.valid else np.full(4, np.nan),
            np.asarray(m.covariance, float),
            bool(m.valid),
        )
        for m in stars
    ]
    return encl, starl


def _first_cycle_end(t: np.ndarray, d: np.ndarray) -> float:
    """End of the first actuator cycle: the second zero crossing of delta_1 (or 10 s)."""
    s = np.sign(d)
    idx = np.nonzero(np.diff(s) != 0)[0]
    return float(t[idx[1]]) if idx.size >= 2 else 10.0


def _metrics(
    r,
    k,
    fsw,
    gains,
    release,
    rtruth,
    tick_cost,
    scn,
    seed,
    seeds,
    damper,
    perfect,
    duration,
    wall,
    t_design,
    controller,
    arbiter,
    linear,
) -> dict[str, Any]:
    from balloon_common.requirement import TILT_MAX_DEG, TILT_RATE_MAX_DEG_S
    from balloon_controller.controller import MODE_SAFE

    t = r["t"][:k]
    # the TRUTH is judged against the requirement itself, never against the arbiter's
    # settings: an arbiter configured looser must show up as releases out of requirement
    tilt_lim = math.radians(TILT_MAX_DEG)
    rate_lim = math.radians(TILT_RATE_MAX_DEG_S)
    held = (r["tilt_true"][:k] < tilt_lim) & (r["rate_true"][:k] < rate_lim)
    first = float(t[np.argmax(held)]) if held.any() else None
    frac = float(held[np.argmax(held) :].mean()) if held.any() else 0.0
    d = np.vstack([r["delta_1"][:k], r["delta_2"][:k]])
    v = np.vstack([r["delta_dot_1"][:k], r["delta_dot_2"][:k]])
    t_fc = _first_cycle_end(t, r["delta_1"][:k])
    after = t > t_fc
    tail = t > max(t[-1] - 60.0, 0.0)
    # residual actuator motion: amplitude and dominant frequency over the last 60 s
    res_amp = float(np.max(np.abs(d[:, tail] - d[:, tail].mean(axis=1, keepdims=True))))
    dd = r["delta_1"][:k][tail] - r["delta_1"][:k][tail].mean()
    if dd.size > 16:
        spec = np.abs(np.fft.rfft(dd * np.hanning(dd.size)))
        f = np.fft.rfftfreq(dd.size, DT_CONTROL)
        res_f = float(f[1:][np.argmax(spec[1:])])
    else:
        res_f = math.nan
    ok = np.isfinite(r["tilt_est"][:k])
    err = (r["tilt_est"][:k] - r["tilt_true"][:k])[ok]
    ep = (r["theta_P_est"][:k] - r["theta_P"][:k])[ok]
    cost = np.array(tick_cost) * 1e3
    cal = _sigma_calibration(r, k, fsw.arbiter.k_sigma, perfect)
    ar = gains.report.get("axes", {}) if gains.report else {}
    m: dict[str, Any] = {
        "scenario": scn.name,
        "scenario_file": scn.source,
        "seed": seed,
        "seeds": seeds,
        "duration_s": duration,
        "damper": damper,
        "linear_plant": linear,
        "perfect_measurement": perfect,
        "gains_id": gains.gains_id,
        "weights": gains.weights,
        "drop_conditions_first_held_s": first,
        "fraction_held_after_first": frac,
        "max_abs_delta_m": float(np.max(np.abs(d))),
        "max_abs_delta_dot_m_s": float(np.max(np.abs(v))),
        "first_cycle_end_s": t_fc,
        "max_abs_delta_after_first_cycle_m": float(np.max(np.abs(d[:, after])))
        if after.any()
        else None,
        "max_abs_delta_dot_after_first_cycle_m_s": float(np.max(np.abs(v[:, after])))
        if after.any()
        else None,
        "fraction_rate_limited": float(np.nanmean(r["rate_limited"][:k])),
        "last_time_near_rate_limit_s": float(
            t[
                np.nonzero(
                    np.max(np.abs(v), axis=0)
                    >= 0.95 * (fsw.controller.delta_dot_max - fsw.controller.delta_dot_margin)
                )[0][-1]
            ]
        )
        if np.any(
            np.max(np.abs(v), axis=0)
            >= 0.95 * (fsw.controller.delta_dot_max - fsw.controller.delta_dot_margin)
        )
        else None,
        "fraction_at_stop": float(np.nanmean(r["at_stop"][:k])),
        "fraction_shaping_active": float(
            np.mean((r["limited_1"][:k] > 0) | (r["limited_2"][:k] > 0))
        ),
        "residual_delta_amplitude_last60s_m": res_amp,
        "residual_delta_frequency_last60s_hz": res_f,
        "tilt_true_rms_last60s_deg": float(
            np.degrees(np.sqrt(np.mean(r["tilt_true"][:k][tail] ** 2)))
        ),
        "tilt_rate_true_rms_last60s_deg_s": float(
            np.degrees(np.sqrt(np.mean(r["rate_true"][:k][tail] ** 2)))
        ),
        "estimator_tilt_error_rms_deg": float(np.degrees(np.sqrt(np.mean(err**2))))
        if err.size
        else None,
        "estimator_tilt_error_rms_last60s_deg": float(
            np.degrees(
                np.sqrt(np.nanmean((r["tilt_est"][:k][tail] - r["tilt_true"][:k][tail]) ** 2))
            )
        ),
        "estimator_rate_error_rms_last60s_deg_s": float(
            np.degrees(
                np.sqrt(np.nanmean((r["rate_est"][:k][tail] - r["rate_true"][:k][tail]) ** 2))
            )
        ),
        "estimator_tilt_sigma_median_deg": float(np.degrees(np.nanmedian(r["tilt_sigma"][:k]))),
        "estimator_theta_P_error_rms_deg": float(np.degrees(np.sqrt(np.mean(ep**2))))
        if ep.size
        else None,
        **cal,
        "arbiter_first_window_s": arbiter.first_window,
        "release_time_s": release.t if release else None,
        "release_reason": release.reason if release else "no release",
        "release_true_tilt_deg": math.degrees(rtruth.tilt) if rtruth else None,
        "release_true_tilt_rate_deg_s": math.degrees(rtruth.tilt_rate) if rtruth else None,
        "release_true_meets_requirement": (
            bool(rtruth.tilt < tilt_lim and rtruth.tilt_rate < rate_lim) if rtruth else None
        ),
        "release_est_tilt_deg": math.degrees(release.tilt) if release else None,
        "release_est_tilt_rate_deg_s": math.degrees(release.tilt_rate) if release else None,
        "controller_transitions": [(tt, mm, rr) for tt, mm, rr in controller.transitions],
        # fault detection at a glance (a campaign injects no fault: every SAFE entry is false)
        "safe_entries": sum(1 for _, mm, _ in controller.transitions if mm == MODE_SAFE),
        "first_safe_s": next((tt for tt, mm, _ in controller.transitions if mm == MODE_SAFE), None),
        "first_safe_reason": next(
            (rr for _, mm, rr in controller.transitions if mm == MODE_SAFE), None
        ),
        "tick_cost_ms_p50": float(np.percentile(cost, 50)),
        "tick_cost_ms_p99": float(np.percentile(cost, 99)),
        "wall_time_s": wall,
        "design_time_s": t_design,
        "closed_loop": {
            ax: {
                "modes": [
                    (round(mm["freq_hz"], 5), round(mm["damping"], 6)) for mm in a["closed_loop"]
                ],
                "uncontrollable_modes_hz": a.get("uncontrollable_modes_hz", []),
            }
            for ax, a in ar.items()
        },
    }
    return m


def _sigma_calibration(r, k: int, k_sigma: float, perfect: bool) -> dict[str, Any]:
    """The estimator's claimed sigma against its true error on the ticks the arbiter may act on
    (estimate valid, controller in CONTROL): how many samples, how many with |error| above
    ``k_sigma`` sigma (tilt, tilt rate), the largest |error| / sigma, the RMS error and the
    median sigma. ``None`` values with perfect measurement (sigma 0 by construction)."""
    from balloon_controller.controller import MODE_CONTROL

    use = (r["est_valid"][:k] == 1.0) & (r["mode"][:k] == MODE_CONTROL)
    out: dict[str, Any] = {"sigma_cal_samples": int(use.sum()) if not perfect else 0}
    for name, est, true, sig, unit in (
        ("tilt", "tilt_est", "tilt_true", "tilt_sigma", "deg"),
        ("rate", "rate_est", "rate_true", "rate_sigma", "deg_s"),
    ):
        e = np.abs(r[est][:k][use] - r[true][:k][use])
        sg = r[sig][:k][use]
        if perfect or not e.size:
            out.update(
                {
                    f"sigma_cal_{name}_over_k": 0 if not perfect else None,
                    f"sigma_cal_{name}_ratio_max": None,
                    f"sigma_cal_{name}_err_rms_{unit}": None,
                    f"sigma_cal_{name}_sigma_median_{unit}": None,
                }
            )
            continue
        ratio = e / np.maximum(sg, 1e-300)
        out.update(
            {
                f"sigma_cal_{name}_over_k": int(np.count_nonzero(ratio > k_sigma)),
                f"sigma_cal_{name}_ratio_max": float(ratio.max()),
                f"sigma_cal_{name}_err_rms_{unit}": float(np.degrees(np.sqrt(np.mean(e**2)))),
                f"sigma_cal_{name}_sigma_median_{unit}": float(np.degrees(np.median(sg))),
            }
        )
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="closed-loop in-process simulation (plant, sensors, FSW)",
        description="Runs plant, sensors, estimator, controller and arbiter in one process on "
        "the SIL schedule; writes timeseries.npz and metrics.json to --out.",
    )
    p.add_argument("--params", metavar="FILE", help="plant parameter YAML")
    p.add_argument(
        "--scenario",
        default="nominal",
        metavar="NAME|FILE",
        help="nominal (default), paper-literal, or a scenario YAML",
    )
    p.add_argument("--duration", type=float, required=True, metavar="S", help="sim seconds")
    p.add_argument("--seed", type=int, required=True, metavar="N", help="run seed")
    p.add_argument(
        "--perfect-sensors",
        action="store_true",
        default=None,
        help="feed truth to the controller (paper reproduction; marked in outputs)",
    )
    p.add_argument(
        "--damper",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fit the damper (default: as the scenario says)",
    )
    p.add_argument("--gains", metavar="FILE", help="LQR gains file (default: design now)")
    p.add_argument("--linear", action="store_true", help="integrate the linear plant")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    from balloon_common.atomic import atomic_path

    if not (args.duration > 0 and math.isfinite(args.duration)):
        print(f"simulate: --duration must be a positive number of seconds, got {args.duration}",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.seed < 0:
        print(f"simulate: --seed must be a non-negative integer, got {args.seed}", file=sys.stderr)
        return 2
    try:
        load_scenario(args.scenario)  # bad input refused before anything is written
    except ValueError as exc:
        print(f"simulate: {exc}", file=sys.stderr)
        return 2
    try:  # an unwritable --out stops the run before it flies, not after
        Path(args.out).mkdir(parents=True, exist_ok=True)
        with atomic_path(Path(args.out) / ".write-test"):
            pass
        (Path(args.out) / ".write-test").unlink()
    except OSError as exc:
        print(f"simulate: --out {args.out}: cannot write there ({exc.strerror})", file=sys.stderr)
        return 2
    try:
        m = run(
            args.scenario,
            duration=args.duration,
            seed=args.seed,
            params_file=args.params,
            perfect_sensors=args.perfect_sensors,
            damper=args.damper,
            out=args.out,
            progress=True,
            gains_file=args.gains,
            linear=args.linear,
        )
    except ValueError as exc:  # bad input: the same exit code as every tool
        print(f"simulate: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk while writing the outputs
        print(f"simulate: cannot write the outputs: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(m, indent=1, default=_json_default))
    else:
        keys = (
            "drop_conditions_first_held_s",
            "fraction_held_after_first",
            "max_abs_delta_m",
            "max_abs_delta_dot_m_s",
            "release_time_s",
            "release_true_tilt_deg",
            "release_true_tilt_rate_deg_s",
            "tick_cost_ms_p99",
        )
        for kk in keys:
            print(f"{kk:34s} {m[kk]}")
        print(f"wrote {args.out}/timeseries.npz, metrics.json")
    return 0
