"""`balloon sil-config`: one complete ROS 2 parameter file per node of a SIL run (ROS-free).

From a scenario, a master seed and the command-line choices it resolves every parameter of
every node, validates them with each package's own validation (so a bad value stops here, with
the package's message, before any process starts) and writes::

    OUT/plant.yaml OUT/sensors.yaml OUT/controller.yaml OUT/arbiter.yaml OUT/recorder.yaml
                     (each '/**: ros__parameters: ...'; ``--separate-sensors``:
                     OUT/star_tracker.yaml OUT/encoder.yaml OUT/imu.yaml instead of sensors.yaml)
    OUT/plant_physics.yaml  the flight software's plant model alone (what the controller and the
                     arbiter design their LQR and estimator on: defaults + the scenario's
                     ``plant:``; plant.yaml adds the scenario's ``truth:`` overrides, which only
                     the simulated plant flies)
    OUT/nodes.txt    start order for scripts/sil.sh (the plant last: it owns the clock)
    OUT/run.json     the resolved run: scenario, seeds, choices, every parameter

The in-process runner resolves the same way (:func:`resolve`), which is what makes a SIL run
and an in-process run of the same seed comparable.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
from pathlib import Path
from typing import Any

import yaml

from balloon_common.paramfile import flatten, nest

from .runner import Scenario, derive_seeds, load_scenario, truth_overrides

__all__ = [
    "NODES",
    "SENSOR_LAYOUTS",
    "ResolvedRun",
    "node_order",
    "register",
    "resolve",
    "write_node_params",
]

#: The sensor models (parameter groups of config/sensors.yaml, one node each when separate).
SENSOR_NODES = ("star_tracker", "encoder", "imu")
#: Sensor node layouts: ``suite`` = the three models in one ``sensors_node`` process (default:
#: one truth delivery and one sync per step instead of three, docs/architecture.md "Speed");
#: ``separate`` = one process per sensor.
SENSOR_LAYOUTS = {"suite": ("sensors",), "separate": SENSOR_NODES}


def node_order(sensor_layout: str = "suite") -> tuple[str, ...]:
    """Start order of the SIL nodes (the recorder first so it sees everything, the plant last)."""
    if sensor_layout not in SENSOR_LAYOUTS:
        raise ValueError(f"sensor_layout: {sensor_layout!r} is not one of {sorted(SENSOR_LAYOUTS)}")
    return ("recorder", "arbiter", "controller", *SENSOR_LAYOUTS[sensor_layout], "plant")


#: Start order of the default layout.
NODES = node_order()


@dataclasses.dataclass(frozen=True)
class ResolvedRun:
    """Every parameter of a run, resolved and validated."""

    scenario: Scenario
    seed: int
    seeds: dict[str, int]
    duration: float
    damper: bool
    perfect_sensors: bool
    realtime: bool
    plant: dict[str, Any]  # PARAM_SPECS values the plant node flies (model + truth; validated)
    initial: dict[str, float]  # offsets of q / q_dot in SI, by coordinate name (+ "_dot")
    sensors: dict[str, dict[str, Any]]  # section -> field -> value (validated)
    flight_software: dict[str, Any]  # dotted names controller.* estimator.* arbiter.*
    #: PARAM_SPECS values of the flight software's model (defaults + plant:, no truth:; validated)
    fsw_model: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: the scenario's truth: overrides as applied to the plant (derived m_air / m_a included)
    truth: dict[str, Any] = dataclasses.field(default_factory=dict)


def resolve(
    scenario: str | Scenario,
    seed: int,
    *,
    duration: float | None = None,
    params_file: str | None = None,
    damper: bool | None = None,
    perfect_sensors: bool | None = None,
    realtime: bool = False,
) -> ResolvedRun:
    """Resolve a run; raises ValueError (naming the parameter) on any invalid value."""
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        # the plant node's duration 0 means "until stopped": never a SIL run's by accident
        raise ValueError(f"--duration must be a positive number of seconds, got {duration}")
    if int(seed) < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed}")
    from balloon_controller.params import load_config
    from balloon_plant.initial import offsets_from_scenario
    from balloon_plant.params import PlantParams, load_plant_params
    from balloon_sensors.config import config_from_flat, load_sensors_config

    scen = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    seeds = derive_seeds(seed)
    base = load_plant_params(params_file)  # None: the package defaults
    over = dict(scen.plant)
    if scen.random_phases:  # exactly as balloon_tools.runner.run does
        over.update(random_phases=1, seed=seeds["weather"])
    model = PlantParams.from_dict(base.to_dict() | over).to_dict()
    truth = truth_overrides(model, dict(scen.truth)) if scen.truth else {}
    plant = PlantParams.from_dict(model | truth).to_dict() if truth else model

    defaults = load_sensors_config()
    groups: dict[str, dict[str, Any]] = {name: {} for name in SENSOR_NODES}
    for key, value in flatten(dict(scen.sensors)).items():
        group, _, field = key.partition(".")
        if group not in groups or not field:
            raise ValueError(
                f"scenario {scen.name}: sensor override {key!r}: use "
                "star_tracker.*, encoder.*, imu.*"
            )
        groups[group][field] = value
    sensors: dict[str, dict[str, Any]] = {}
    for name in SENSOR_NODES:
        cfg = getattr(defaults, name)
        values = dataclasses.asdict(cfg) | groups[name] | {"seed": seeds[name]}
        sensors[name] = dataclasses.asdict(config_from_flat(type(cfg), values))

    perfect = scen.perfect_sensors if perfect_sensors is None else perfect_sensors
    fsw_over = flatten(dict(scen.flight_software))
    fsw_over["estimator.perfect_measurement"] = bool(perfect)
    fsw = load_config(None, fsw_over).as_flat()
    return ResolvedRun(
        scenario=scen,
        seed=int(seed),
        seeds=seeds,
        duration=float(300.0 if duration is None else duration),
        damper=bool(scen.damper if damper is None else damper),
        perfect_sensors=bool(perfect),
        realtime=bool(realtime),
        plant=plant,
        initial=offsets_from_scenario(scen.initial),
        sensors=sensors,
        flight_software=fsw,
        fsw_model=model,
        truth=truth,
    )


def _git_revision() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_node_params(
    run: ResolvedRun,
    out_dir: str | Path,
    bag_path: str | Path,
    sensor_layout: str = "suite",
    stop_on_release: bool = False,
) -> Path:
    """Write the per-node parameter files of ``run`` into ``out_dir``; returns ``out_dir``.

    ``sensor_layout``: ``suite`` (one ``sensors`` node hosting the three models) or
    ``separate`` (``star_tracker``, ``encoder``, ``imu``); the measurements are the same.
    ``stop_on_release``: the plant ends the run at the arbiter's release.
    """
    nodes = node_order(sensor_layout)
    sensor_nodes = SENSOR_LAYOUTS[sensor_layout]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # Subscribers the plant waits for: of /plant/state the recorder, plus the controller when
    # it reads truth (perfect-measurement mode); of /plant/sensor_truth the sensor node(s) and
    # the recorder.
    expected = 1 + (1 if run.perfect_sensors else 0)
    plant = dict(run.plant) | {
        "duration": run.duration,
        "damper": run.damper,
        "realtime": run.realtime,
        "stop_on_release": bool(stop_on_release),
        "expected_subscribers": expected,
        "expected_truth_subscribers": len(sensor_nodes) + 1,
        "expected_sensor_nodes": len(sensor_nodes),
        "expected_actuator_subscribers": 2,  # controller and recorder
        "dt_control": 1.0 / float(run.flight_software["controller.rate_hz"]),
    }
    plant.update({f"ic.{k}": float(v) for k, v in run.initial.items()})
    files: dict[str, dict[str, Any]] = {"plant": plant}
    schedule = {"dt_plant": float(run.plant["dt_plant"]), "dt_control": plant["dt_control"]}
    if sensor_layout == "suite":
        files["sensors"] = {g: run.sensors[g] for g in SENSOR_NODES}
        files["sensors"] |= {"use_sim_time": True} | schedule
    else:
        for name in SENSOR_NODES:
            files[name] = {name: run.sensors[name], "use_sim_time": True} | schedule
    fsw = nest(run.flight_software)
    shell = {
        "use_sim_time": True,
        "plant_params_file": str((out / "plant_physics.yaml").resolve()),
        "lockstep": not run.realtime,
        "damper": run.damper,
        "dt_plant": float(run.plant["dt_plant"]),
        "sensor_nodes": list(sensor_nodes),  # node names as scripts/sil.sh starts them
    }
    files["controller"] = fsw | shell
    files["arbiter"] = fsw | shell
    files["recorder"] = {"output": str(Path(bag_path).resolve()), "use_sim_time": True}
    for name, params in files.items():
        doc = {"/**": {"ros__parameters": nest(params) if name == "plant" else params}}
        text = f"# {name} parameters of a SIL run, written by `balloon sil-config`.\n"
        text += yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)
        (out / f"{name}.yaml").write_text(text, encoding="utf-8")
    model = dict(run.fsw_model or run.plant)
    physics = {"/**": {"ros__parameters": model}}
    (out / "plant_physics.yaml").write_text(
        "# The flight software's plant model (what the controller and arbiter design on; the\n"
        "# scenario's truth: overrides are in plant.yaml only).\n"
        + yaml.safe_dump(physics, sort_keys=False),
        encoding="utf-8",
    )
    (out / "nodes.txt").write_text(" ".join(nodes) + "\n", encoding="utf-8")
    summary = {
        "scenario": dataclasses.asdict(run.scenario),
        "seed": run.seed,
        "component_seeds": run.seeds,
        "duration": run.duration,
        "damper": run.damper,
        "perfect_sensors": run.perfect_sensors,
        "realtime": run.realtime,
        "sensor_layout": sensor_layout,
        "stop_on_release": bool(stop_on_release),
        "git_revision": _git_revision(),
        "parameters": {k: v for k, v in files.items()},
        "plant_physics": model,
        "truth_overrides": run.truth,
    }
    (out / "run.json").write_text(json.dumps(summary, indent=2, default=list), encoding="utf-8")
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sil-config",
        help="write the parameter file of every SIL node from a scenario",
        description=(
            "Resolve a scenario, a master seed and the options into one validated ROS 2 "
            "parameter file per node (used by scripts/sil.sh)."
        ),
    )
    p.add_argument("--scenario", default="nominal", help="scenario name or file (nominal)")
    p.add_argument("--seed", type=int, default=1, help="master seed (1)")
    p.add_argument("--duration", type=float, help="sim seconds (default: the scenario's)")
    p.add_argument("--params", help="plant parameter file overriding the package defaults")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--damper", dest="damper", action="store_true", default=None)
    g.add_argument("--no-damper", dest="damper", action="store_false")
    p.add_argument("--perfect-sensors", action="store_true", default=None)
    p.add_argument("--realtime", action="store_true", help="real-time paced run")
    p.add_argument(
        "--separate-sensors",
        action="store_true",
        help="one process per sensor (star_tracker, encoder, imu) instead of one sensors node",
    )
    p.add_argument(
        "--stop-on-release",
        action="store_true",
        help="the plant ends the run at the arbiter's release",
    )
    p.add_argument("--bag", help="bag path for the recorder (default: OUT/../bag)")
    p.add_argument("--out", required=True, help="directory for the parameter files")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import sys

    try:
        run = resolve(
            args.scenario,
            args.seed,
            duration=args.duration,
            params_file=args.params,
            damper=args.damper,
            perfect_sensors=args.perfect_sensors,
            realtime=args.realtime,
        )
    except ValueError as exc:
        print(f"balloon sil-config: error: {exc}", file=sys.stderr)
        return 2
    bag = args.bag or str(Path(args.out).resolve().parent / "bag")
    layout = "separate" if args.separate_sensors else "suite"
    out = write_node_params(run, args.out, bag, layout, stop_on_release=args.stop_on_release)
    print(f"wrote the parameter files of {len(node_order(layout))} nodes to {out}")
    return 0
