"""Monte Carlo campaigns and the drop-feasibility envelope (`balloon campaign`, `envelope`).

Both are batches of independent in-process runs (:func:`balloon_tools.runner.run`), each fully
described by a JSON-able *run spec*::

    {"k": 7, "seed": 123456, "base": "nominal", "duration": 300.0, "time_limit": 300.0,
     "damper": true, "plant": {...}, "truth": {...}, "initial": {...}, "sensors": {...},
     "draws": {...}}

``plant`` / ``truth`` / ``initial`` / ``sensors`` are merged over the base scenario's sections
(drawn values replace the scenario's; ``plant`` is known to the flight software, ``truth`` only
to the simulated plant: model error, see ``runner.Scenario``), ``seed`` is the runner's master
seed (sensor noise streams via ``runner.derive_seeds``), ``draws`` the dispersed values by
``"<section>.<name>"``. A run is a pure
function of its spec, so a spec run serially, in a local process pool or on a Dask cluster gives
the same metrics, and ``balloon campaign --rerun K`` reproduces run K from ``runs.jsonl``.

Random numbers (all explicit): the value of dispersion ``"<section>.<name>"`` in run k of a
campaign with seed S comes from ``default_rng([S, k, crc32("<section>.<name>")])`` (one stream per
parameter: adding a dispersion never changes the others); the run seed is
``SeedSequence([S, k]).generate_state(1)[0] >> 5`` (27 bits). The envelope uses the replicate
index r instead of k for both, identical at every grid point and damper setting (common random
numbers: grid points differ only by the disturbance levels).

Outcome of a run: *success* = released at t <= time_limit with the capsule's TRUE tilt and tilt
rate at the release stamp within the requirement (0.5 deg, 0.1 deg/s); *bad_release* = released
but the truth was outside it; *late* = released after time_limit; *no_release*.
"""

from __future__ import annotations

import dataclasses
import html
import itertools
import json
import math
import os
import shlex
import sys
import time
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = [
    "DEFAULT_DISPERSIONS",
    "ENVELOPE_AXES",
    "Dispersion",
    "draw",
    "envelope",
    "execute",
    "load_dispersions",
    "make_specs",
    "outcome",
    "register",
    "rerun",
    "run_campaign",
    "run_specs",
    "scale_model_error",
    "weather_overrides",
]

DEFAULT_DISPERSIONS = Path(__file__).resolve().parent / "config" / "dispersions.yaml"
SECTIONS = ("plant", "truth", "initial", "sensors")
TWO_PI = 2.0 * math.pi
_MASSES = ("m_B", "m_G", "m_C")
#: metrics that depend on the machine, not on the simulation (excluded from identity checks)
VOLATILE = ("wall_time_s", "design_time_s", "tick_cost_ms_p50", "tick_cost_ms_p99", "scenario_file")
#: envelope axes: name -> (plant parameter, factor applied to the grid value, paper value text)
ENVELOPE_AXES: dict[str, tuple[str, float, str]] = {
    "wind": ("wind_scale", 1.0, "horizontal wind ellipse 60/20 kt"),
    "period": ("wind_period", 120.0, "wind rotation period 2 min"),
    "vwind": ("vwind_scale", 1.0, "vertical wind 2 kt (30, 60, 120 s)"),
    "gw": ("gw_scale", 1.0, "gravity wave 1 m/s, 10 km, 10 min"),
}
DEFAULT_GRID = {"wind": [0.0, 0.1, 0.3, 1.0], "gw": [0.0, 0.25, 1.0]}


# ---------------------------------------------------------------------------------------------
# dispersions
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Dispersion:
    """One dispersed quantity: ``key`` = ``"<section>.<name>"``, declared bounds [lo, hi]."""

    section: str
    name: str
    dist: str  # uniform | normal | choice
    lo: float
    hi: float
    nominal: float
    mean: float = math.nan
    sigma: float = math.nan
    values: tuple[float, ...] = ()

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}"

    def sample(self, rng: np.random.Generator) -> float:
        if self.dist == "uniform":
            return float(rng.uniform(self.lo, self.hi))
        if self.dist == "choice":
            return float(self.values[int(rng.integers(len(self.values)))])
        # truncated normal by rejection (bounds at mean +- clip sigma, clip >= 0.5: cheap)
        if self.sigma == 0.0:
            return float(self.mean)
        for _ in range(10000):
            x = float(rng.normal(self.mean, self.sigma))
            if self.lo <= x <= self.hi:
                return x
        raise RuntimeError(f"dispersion {self.key}: truncated normal rejection failed")


def _nominals(base) -> tuple[Any, Any]:
    from balloon_plant.params import PlantParams
    from balloon_sensors.config import load_sensors_config

    plant = dataclasses.replace(PlantParams(), **dict(base.plant)) if base.plant else PlantParams()
    return plant, load_sensors_config()


def _nominal(section: str, name: str, base, plant, sensors) -> float:
    if section in ("plant", "truth"):
        if not hasattr(plant, name):
            from balloon_plant.params import PARAM_SPECS

            raise ValueError(
                f"dispersion {section}.{name}: unknown plant parameter "
                f"(valid: {sorted(PARAM_SPECS)})"
            )
        if section == "truth":
            from balloon_tools.runner import TRUTH_REFUSED

            if name in TRUTH_REFUSED:
                raise ValueError(
                    f"dispersion truth.{name}: the plant step is shared with the flight "
                    "software (disperse it under plant:)"
                )
            # nominal of a true-plant value: the base scenario's truth, else its plant
            return float(dict(getattr(base, "truth", None) or {}).get(name, getattr(plant, name)))
        return float(getattr(plant, name))
    if section == "initial":
        if not (name.endswith("_deg") or name.endswith("_dot_deg_s") or name.endswith("_m")):
            raise ValueError(
                f"dispersion initial.{name}: use <coord>_deg, <coord>_dot_deg_s or <coord>_m"
            )
        return float(dict(base.initial).get(name, 0.0))
    group, _, field = name.partition(".")
    over = dict(base.sensors)
    if name in over:
        return float(over[name])
    cfg = getattr(sensors, group, None)
    if cfg is None or not field or not hasattr(cfg, field):
        raise ValueError(
            f"dispersion sensors.{name}: use star_tracker.<field>, encoder.<field> "
            "or imu.<field> with a scalar field of balloon_sensors' config"
        )
    val = getattr(cfg, field)
    if isinstance(val, bool) or not isinstance(val, int | float):
        raise ValueError(f"dispersion sensors.{name}: {val!r} is not a scalar")
    return float(val)


def _parse(section: str, name: str, spec: Any, nominal: float) -> Dispersion:
    where = f"dispersion {section}.{name}"
    if not isinstance(spec, Mapping) or "dist" not in spec:
        raise ValueError(f"{where}: expected a mapping with 'dist' (uniform, normal, choice)")
    spec = dict(spec)
    dist = spec.pop("dist")

    def num(key: str, default: float | None = None) -> float:
        v = spec.pop(key, default)
        if (
            v is None
            or isinstance(v, bool)
            or not isinstance(v, int | float)
            or not math.isfinite(v)
        ):
            raise ValueError(f"{where}: '{key}' must be a finite number, got {v!r}")
        return float(v)

    if dist == "uniform":
        if "rel" in spec:
            r = num("rel")
            if not 0 <= r < 1:
                raise ValueError(f"{where}: rel = {r} must be in [0, 1)")
            lo, hi = sorted((nominal * (1 - r), nominal * (1 + r)))
        else:
            lo, hi = num("lo"), num("hi")
        out = Dispersion(section, name, "uniform", lo, hi, nominal)
    elif dist == "normal":
        clip = num("clip", 3.0)
        if "rel_sigma" in spec:
            sigma = num("rel_sigma") * abs(nominal)
            mean = nominal
        else:
            sigma = num("sigma")
            mean = num("mean", nominal)
        if sigma < 0 or clip < 0.5:
            raise ValueError(f"{where}: sigma must be >= 0 and clip >= 0.5")
        out = Dispersion(
            section,
            name,
            "normal",
            mean - clip * sigma,
            mean + clip * sigma,
            nominal,
            mean=mean,
            sigma=sigma,
        )
    elif dist == "choice":
        vals = spec.pop("values", None)
        if (
            not isinstance(vals, list)
            or not vals
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)
        ):
            raise ValueError(f"{where}: 'values' must be a non-empty list of numbers")
        out = Dispersion(
            section,
            name,
            "choice",
            float(min(vals)),
            float(max(vals)),
            nominal,
            values=tuple(float(v) for v in vals),
        )
    else:
        raise ValueError(f"{where}: unknown dist {dist!r} (uniform, normal, choice)")
    if spec:
        raise ValueError(f"{where}: unknown key(s) {sorted(spec)} for dist {dist}")
    if not out.lo <= out.hi:
        raise ValueError(f"{where}: lo = {out.lo} > hi = {out.hi}")
    return out


def load_dispersions(
    path: str | Path | None = None, profile: str = "campaign", base: Any = None
) -> list[Dispersion]:
    """Read a dispersion file (docs/campaigns.md). ``profile`` picks ``campaign:`` or
    ``envelope:`` when the file has profiles; a file with top-level sections is one profile.
    Relative entries are resolved against ``base`` (a runner Scenario; default nominal)."""
    from balloon_tools.runner import load_scenario

    p = Path(path) if path else DEFAULT_DISPERSIONS
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"dispersion file {p}: {exc}") from exc
    if not isinstance(doc, dict):
        raise ValueError(f"dispersion file {p}: expected a mapping")
    if set(doc) & {"campaign", "envelope"}:
        doc = doc.get(profile) or {}
    unknown = set(doc) - set(SECTIONS)
    if unknown:
        raise ValueError(
            f"dispersion file {p}: unknown section(s) {sorted(unknown)}; valid: "
            f"{list(SECTIONS)} (optionally under 'campaign:' / 'envelope:')"
        )
    base = base if base is not None else load_scenario("nominal")
    plant, sensors = _nominals(base)
    out = []
    for section in SECTIONS:
        entries = doc.get(section) or {}
        if not isinstance(entries, dict):
            raise ValueError(f"dispersion file {p}: '{section}' must be a mapping")
        for name, spec in entries.items():
            out.append(
                _parse(section, str(name), spec, _nominal(section, str(name), base, plant, sensors))
            )
    return out


def scale_model_error(dispersions: Sequence[Dispersion], scale: float) -> list[Dispersion]:
    """The dispersions with the spread of every ``truth`` entry (the model error: the true
    plant's values, unknown to the flight software) scaled by ``scale`` about its nominal:
    bounds ``nominal + scale * (bound - nominal)``, normal sigma and mean offset likewise,
    choice values likewise. The draw streams are unchanged, so run k of a campaign at scale 2
    flies each true parameter twice as far off its nominal as run k at scale 1."""
    if not (math.isfinite(scale) and scale >= 0):
        raise ValueError(f"model error scale {scale!r}: must be a finite number >= 0")
    out = []
    for d in dispersions:
        if d.section != "truth" or scale == 1.0:
            out.append(d)
            continue
        n = d.nominal

        def sc(v: float, n: float = n) -> float:
            return n + scale * (v - n)

        lo, hi = sorted((sc(d.lo), sc(d.hi)))
        out.append(
            dataclasses.replace(
                d,
                lo=lo,
                hi=hi,
                mean=sc(d.mean) if math.isfinite(d.mean) else d.mean,
                sigma=d.sigma * scale if math.isfinite(d.sigma) else d.sigma,
                values=tuple(sc(v) for v in d.values),
            )
        )
    return out


#: the plant parameters ``--weather-scale`` multiplies (the weather's levels)
WEATHER_SCALES = ("wind_scale", "vwind_scale", "gw_scale")


def weather_overrides(base, scale: float) -> dict[str, float]:
    """``plant`` overrides that scale the base scenario's weather (horizontal wind, vertical
    wind, gravity wave) by ``scale``; rotation period and phases unchanged. Empty at 1."""
    if not (math.isfinite(scale) and scale >= 0):
        raise ValueError(f"weather scale {scale!r}: must be a finite number >= 0")
    if scale == 1.0:
        return {}
    from balloon_plant.params import PlantParams

    full = {**dataclasses.asdict(PlantParams()), **dict(base.plant)}
    return {k: float(full[k]) * scale for k in WEATHER_SCALES}


def _stream(seed: int, index: int, key: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(index), zlib.crc32(key.encode())])


def run_seed(seed: int, index: int) -> int:
    """Runner master seed of run ``index`` of a batch with seed ``seed`` (27 bits)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0] >> 5)


def draw(dispersions: Sequence[Dispersion], seed: int, index: int) -> dict[str, float]:
    """Drawn value of every dispersion for run ``index`` (independent stream per key)."""
    return {d.key: d.sample(_stream(seed, index, d.key)) for d in dispersions}


def _apply(base, draws: Mapping[str, float]) -> dict[str, dict[str, Any]]:
    """Section overrides of a run: drawn values over the base scenario, masses made neutral
    (in ``plant`` for the flight software's model and the plant, in ``truth`` for the true plant
    alone: m_air = m_B + m_G + m_C, m_a = m_air / 2 of that parameter set)."""
    sec: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    for key, val in draws.items():
        s, _, name = key.partition(".")
        sec[s][name] = val
    plant, truth = sec["plant"], sec["truth"]
    from balloon_plant.params import PlantParams

    full = {**dataclasses.asdict(PlantParams()), **dict(base.plant), **plant}
    if any(m in plant for m in _MASSES):
        plant["m_air"] = full["m_B"] + full["m_G"] + full["m_C"]
        plant["m_a"] = plant["m_air"] / 2.0
        full.update(m_air=plant["m_air"], m_a=plant["m_a"])
    if any(m in truth for m in _MASSES):
        full_true = {**full, **dict(getattr(base, "truth", None) or {}), **truth}
        truth["m_air"] = full_true["m_B"] + full_true["m_G"] + full_true["m_C"]
        truth["m_a"] = truth["m_air"] / 2.0
    if any(k.endswith("_phase") or k.startswith("vwind_phase") for k in [*plant, *truth]):
        plant["random_phases"] = 0  # the phases are explicit: drawn here, saved in the spec
    return sec


# ---------------------------------------------------------------------------------------------
# run specs and executors
# ---------------------------------------------------------------------------------------------
def _base_scenario(name: str, damper: bool | None = None):
    from balloon_tools.runner import load_scenario

    scn = load_scenario(name)
    return scn if damper is None else dataclasses.replace(scn, damper=bool(damper))


def make_specs(
    runs: int,
    *,
    seed: int = 0,
    scenario: str = "nominal",
    duration: float = 300.0,
    time_limit: float | None = None,
    dispersions: Sequence[Dispersion] = (),
    damper: bool | None = None,
    start: int = 0,
    stop_on_release: bool = True,
    weather_scale: float = 1.0,
) -> list[dict[str, Any]]:
    """Run specs 0..runs-1 of a campaign (see the module docstring); ``stop_on_release``: each
    run ends at its release (``runner.run(stop_on_release=...)``; docs/campaigns.md);
    ``weather_scale``: the base scenario's weather levels times this (:func:`weather_overrides`,
    in each spec's ``plant``)."""
    base = _base_scenario(scenario, damper)
    weather = weather_overrides(base, weather_scale)
    specs = []
    for k in range(start, start + runs):
        d = draw(dispersions, seed, k)
        sec = _apply(base, d)
        sec["plant"] = {**weather, **sec["plant"]}
        specs.append(
            {
                "k": k,
                "seed": run_seed(seed, k),
                "base": scenario,
                "duration": duration,
                "time_limit": duration if time_limit is None else time_limit,
                "damper": base.damper,
                "stop_on_release": bool(stop_on_release),
                "draws": d,
                **sec,
            }
        )
    return specs


def spec_scenario(spec: Mapping[str, Any]):
    """The runner Scenario of a spec (base scenario with the spec's sections merged over it)."""
    scn = _base_scenario(spec["base"], spec.get("damper"))
    changes: dict[str, Any] = {}
    for s in SECTIONS:
        if spec.get(s):
            changes[s] = {**dict(getattr(scn, s)), **spec[s]}
    if spec.get("plant", {}).get("random_phases") == 0 and getattr(scn, "random_phases", False):
        changes["random_phases"] = False
    if spec.get("flight_software"):
        changes["flight_software"] = {**dict(scn.flight_software), **spec["flight_software"]}
    return dataclasses.replace(scn, **changes)


def preflight(spec: Mapping[str, Any]) -> None:
    """Start ``spec`` for one control tick (the whole set-up path of a run: scenario, plant,
    sensor and flight-software parameters, gains); ValueError naming what is wrong. A campaign
    whose runs cannot start is refused before it starts, instead of a table of crashed runs
    that reads like weather in which nothing drops."""
    from balloon_tools.runner import run

    try:
        run(spec_scenario(spec), duration=0.05, seed=int(spec["seed"]), damper=spec.get("damper"))
    except (ValueError, KeyError, TypeError, FileNotFoundError) as exc:
        raise ValueError(f"run {spec.get('k', 0)} cannot start: {exc}") from exc


def crashed(recs: Sequence[Mapping[str, Any]]) -> str | None:
    """One line about the runs that crashed (outcome ``error``), or None."""
    bad = [r for r in recs if r.get("outcome") == "error"]
    if not bad:
        return None
    return (
        f"{len(bad)} of {len(recs)} runs CRASHED (outcome 'error', counted as not dropping); "
        f"first, run {bad[0].get('k')}: {bad[0].get('error')}"
    )


def outcome(metrics: Mapping[str, Any], time_limit: float) -> str:
    """success | bad_release | late | no_release (module docstring)."""
    t = metrics.get("release_time_s")
    if t is None:
        return "no_release"
    if not metrics.get("release_true_meets_requirement"):
        return "bad_release"
    return "success" if t <= time_limit + 1e-9 else "late"


def _scalars(m: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in m.items() if v is None or isinstance(v, bool | int | float | str)}


def execute(spec: Mapping[str, Any], out: str | None = None) -> dict[str, Any]:
    """Run one spec in this process; returns the run record (spec, outcome, scalar metrics)."""
    from balloon_tools.runner import run

    t0, c0 = time.perf_counter(), time.process_time()
    try:
        m = run(
            spec_scenario(spec),
            duration=float(spec["duration"]),
            seed=int(spec["seed"]),
            damper=spec.get("damper"),
            out=out,
            stop_on_release=bool(spec.get("stop_on_release", False)),
        )
    except Exception as exc:  # a crashed run is a result, not the end of the campaign
        import traceback

        return {
            **dict(spec),
            "outcome": "error",
            "success": False,
            "time_to_drop_s": None,
            "metrics": {},
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(limit=8),
            "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0,
            "worker_pid": os.getpid(),
        }
    oc = outcome(m, float(spec["time_limit"]))
    return {
        **dict(spec),
        "outcome": oc,
        "success": oc == "success",
        "time_to_drop_s": m.get("release_time_s"),
        "metrics": _scalars(m),
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "worker_pid": os.getpid(),
    }


def _m(r: Mapping[str, Any], key: str) -> float:
    """A numeric metric of a run record, NaN when absent (crashed run) or None."""
    v = r.get("metrics", {}).get(key)
    return math.nan if v is None else float(v)


def deterministic(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The metrics that must be bit-identical between executors and reruns."""
    return {k: v for k, v in metrics.items() if k not in VOLATILE}


def run_specs(
    specs: Sequence[Mapping[str, Any]],
    *,
    workers: int = 0,
    dask: Any = None,
    progress: bool = False,
    on_result: Callable[[dict], None] | None = None,
    desc: str = "runs",
) -> list[dict[str, Any]]:
    """Execute specs serially (workers <= 1), in a local process pool, or on a Dask cluster
    (``dask`` = scheduler address or a ``distributed.Client``); results in spec order."""
    from tqdm import tqdm

    results: dict[int, dict] = {}
    bar = tqdm(
        total=len(specs),
        desc=desc,
        unit="run",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
        smoothing=0.1,
    )
    order = {id(s): i for i, s in enumerate(specs)}

    def done(i: int, rec: dict) -> None:
        results[i] = rec
        if on_result:
            on_result(rec)
        bar.update(1)
        n_ok = sum(r["success"] for r in results.values())
        bar.set_postfix(success=f"{n_ok}/{len(results)}")

    try:
        if dask is not None:
            from distributed import Client, as_completed

            client = dask if isinstance(dask, Client) else Client(dask)
            try:
                futs = client.map(execute, list(specs), pure=False)
                index = {f.key: i for i, f in enumerate(futs)}
                for f in as_completed(futs):
                    done(index[f.key], f.result())
            finally:
                if client is not dask:
                    client.close()
        elif workers and workers > 1 and len(specs) > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor
            from concurrent.futures import as_completed as cf_done

            with ProcessPoolExecutor(
                max_workers=workers, mp_context=mp.get_context("spawn")
            ) as pool:
                futs = {pool.submit(execute, dict(s)): order[id(s)] for s in specs}
                for f in cf_done(futs):
                    done(futs[f], f.result())
        else:
            for s in specs:
                done(order[id(s)], execute(s))
    finally:
        bar.close()
    return [results[i] for i in range(len(specs))]


# ---------------------------------------------------------------------------------------------
# campaign
# ---------------------------------------------------------------------------------------------
def _write_jsonl(path: Path, records: Iterable[dict]) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        for r in records:
            fh.write(json.dumps(r, default=_json_default, sort_keys=True) + "\n")


def _read_jsonl(path: Path) -> list[dict]:
    with open(path, encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]


def _json_default(o: Any) -> Any:
    if isinstance(o, np.floating | np.integer):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def run_campaign(
    runs: int,
    out: str | Path,
    *,
    seed: int = 0,
    scenario: str = "nominal",
    duration: float = 300.0,
    time_limit: float | None = None,
    dispersions: str | Path | None = None,
    workers: int = 0,
    dask: Any = None,
    damper: bool | None = None,
    progress: bool = False,
    stop_on_release: bool = True,
    weather_scale: float = 1.0,
    model_error_scale: float = 1.0,
) -> dict[str, Any]:
    """Run a campaign; writes campaign.json, runs.jsonl, report.json, report.html, *.png.
    ``stop_on_release`` (default): every run ends at its release (docs/campaigns.md,
    "Throughput": what a stopped run does not report); False: every run flies ``duration``.
    ``weather_scale``: the base scenario's weather levels times this; ``model_error_scale``:
    the spread of the truth dispersions times this (:func:`scale_model_error`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = _base_scenario(scenario, damper)
    disp_path = Path(dispersions) if dispersions else DEFAULT_DISPERSIONS
    disp = scale_model_error(load_dispersions(disp_path, "campaign", base), model_error_scale)
    specs = make_specs(
        runs,
        seed=seed,
        scenario=scenario,
        duration=duration,
        time_limit=time_limit,
        dispersions=disp,
        damper=damper,
        stop_on_release=stop_on_release,
        weather_scale=weather_scale,
    )
    preflight(specs[0])
    config = {
        "kind": "campaign",
        "weather_scale": weather_scale,
        "model_error_scale": model_error_scale,
        "stop_on_release": bool(stop_on_release),
        "runs": runs,
        "seed": seed,
        "scenario": scenario,
        "scenario_file": getattr(base, "source", getattr(base, "path", "")),
        "damper": base.damper,
        "duration_s": duration,
        "time_limit_s": duration if time_limit is None else time_limit,
        "dispersions_file": str(disp_path.resolve()),
        "dispersions_text": disp_path.read_text(encoding="utf-8"),
        "dispersions": [dataclasses.asdict(d) for d in disp],
        "executor": f"dask {dask}"
        if dask is not None and not hasattr(dask, "scheduler_info")
        else (
            "dask client"
            if dask is not None
            else (f"process pool x{workers}" if workers > 1 else "serial")
        ),
        "command": " ".join(shlex.quote(a) for a in sys.argv) if sys.argv else "",
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "code": code_version(),
    }
    (out / "campaign.json").write_text(json.dumps(config, indent=1, default=_json_default))
    partial = open(out / "runs.partial.jsonl", "w", encoding="utf-8")
    t0 = time.perf_counter()
    try:
        recs = run_specs(
            specs,
            workers=workers,
            dask=dask,
            progress=progress,
            on_result=lambda r: (
                partial.write(json.dumps(r, default=_json_default, sort_keys=True) + "\n"),
                partial.flush(),
            ),
            desc="campaign",
        )
    finally:
        partial.close()
    wall = time.perf_counter() - t0
    _write_jsonl(out / "runs.jsonl", recs)
    (out / "runs.partial.jsonl").unlink(missing_ok=True)
    summary = summarize(recs, config, wall=wall, workers=workers)
    summary["crashed"] = crashed(recs)
    write_report(out, recs, config, summary)
    return summary


def code_version() -> dict[str, Any]:
    """Which code ran: git HEAD, uncommitted files, and where the packages were imported from
    (results of a campaign are only reproducible with the same code)."""
    import importlib
    import subprocess

    info: dict[str, Any] = {}
    for mod in ("balloon_tools.runner", "balloon_plant", "balloon_controller", "balloon_sensors"):
        try:
            info[mod] = str(Path(importlib.import_module(mod).__file__).parent)
        except ImportError as exc:  # pragma: no cover
            info[mod] = f"not importable: {exc}"
    root = Path(__file__).resolve().parents[3]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", "src"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        ).stdout.splitlines()
        info.update(git_head=head, uncommitted_src_files=[x[3:] for x in dirty])
    except (OSError, subprocess.SubprocessError) as exc:  # pragma: no cover
        info["git"] = f"unavailable: {exc}"
    return info


def _pct(a: np.ndarray, q: float) -> float | None:
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else None


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    from scipy.stats import spearmanr

    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(spearmanr(x, y).statistic)


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, c - h), min(1.0, c + h))


def _censored_time(recs: Sequence[dict]) -> np.ndarray:
    """Time to a successful drop, +inf when there was none within the time limit."""
    return np.array([r["time_to_drop_s"] if r["success"] else math.inf for r in recs], float)


def _censored_median(t: np.ndarray) -> float | None:
    """Median time to drop counting failures as 'never' (None when half or more failed)."""
    if t.size == 0:
        return None
    m = float(np.median(t))  # inf when more than half are inf
    return m if math.isfinite(m) else None


def _reason_head(reason: Any) -> str:
    """'safe mode: encoder stale (0.30 s): ...' -> 'encoder stale'."""
    text = str(reason).removeprefix("safe mode: ")
    return text.split(" (")[0].split(":")[0].strip()


def summarize(
    recs: Sequence[dict], config: Mapping[str, Any], *, wall: float | None = None, workers: int = 0
) -> dict[str, Any]:
    """The numbers of report.json (see docs/campaigns.md, 'What the numbers mean')."""
    n = len(recs)
    counts = {
        o: sum(r["outcome"] == o for r in recs)
        for o in ("success", "bad_release", "late", "no_release", "error")
    }
    succ = np.array([r["time_to_drop_s"] for r in recs if r["success"]], float)
    dmax = np.array([_m(r, "max_abs_delta_m") for r in recs], float)
    vmax = np.array([_m(r, "max_abs_delta_dot_m_s") for r in recs], float)
    atstop = np.array([r["metrics"].get("fraction_at_stop") or 0.0 for r in recs], float)
    rlim = np.array([r["metrics"].get("fraction_rate_limited") or 0.0 for r in recs], float)
    keys = sorted({k for r in recs for k in r["draws"]})
    tcens = _censored_time(recs)
    tlim = float(config.get("time_limit_s", 0) or 0)
    rank_t = np.where(np.isfinite(tcens), tcens, 10 * max(tlim, 1.0))
    ok = np.array([r["success"] for r in recs], float)
    tilt_rms = np.array(
        [r["metrics"].get("tilt_true_rms_last60s_deg") or math.nan for r in recs], float
    )
    infl = []
    for key in keys:
        x = np.array([r["draws"][key] for r in recs], float)
        infl.append(
            {
                "dispersion": key,
                "rho_time_to_drop": _spearman(x, rank_t),
                "rho_success": _spearman(x, ok),
                "rho_tilt_rms_last60s": _spearman(x, np.nan_to_num(tilt_rms)),
            }
        )
    infl.sort(key=lambda d: -np.nanmax([abs(d["rho_time_to_drop"]), abs(d["rho_success"]), 0.0]))
    walls = np.array([r["wall_s"] for r in recs], float)
    cpus = np.array([r.get("cpu_s", math.nan) for r in recs], float)
    lo, hi = _wilson(counts["success"], n)
    safe = [int(r["metrics"].get("safe_entries") or 0) for r in recs]
    summ = {
        "runs": n,
        "counts": counts,
        # a campaign injects no fault: every SAFE entry is a false alarm of the fault detection
        "safe_mode": {
            "runs_with_safe_entry": sum(1 for x in safe if x),
            "safe_entries": sum(safe),
            "first_reasons": sorted(
                {
                    _reason_head(r["metrics"].get("first_safe_reason"))
                    for r in recs
                    if r["metrics"].get("safe_entries")
                }
            ),
        },
        "success_rate": counts["success"] / n if n else None,
        "success_rate_ci95": [lo, hi],
        "time_limit_s": tlim,
        "time_to_drop_s": {
            "min": _pct(succ, 0),
            "p10": _pct(succ, 10),
            "p50": _pct(succ, 50),
            "p90": _pct(succ, 90),
            "max": _pct(succ, 100),
            "median_censored": _censored_median(tcens),
        },
        "actuator": {
            "max_abs_delta_m": {
                "p50": _pct(dmax, 50),
                "p99": _pct(dmax, 99),
                "max": _pct(dmax, 100),
            },
            "max_abs_delta_dot_m_s": {
                "p50": _pct(vmax, 50),
                "p99": _pct(vmax, 99),
                "max": _pct(vmax, 100),
            },
            "runs_reaching_stop": int(np.sum(atstop > 0)),
            "mean_fraction_rate_limited": float(rlim.mean()) if n else None,
        },
        "release_true_at_release": {
            "tilt_deg_max": max(
                (
                    r["metrics"]["release_true_tilt_deg"]
                    for r in recs
                    if r["metrics"].get("release_true_tilt_deg") is not None
                ),
                default=None,
            ),
            "rate_deg_s_max": max(
                (
                    r["metrics"]["release_true_tilt_rate_deg_s"]
                    for r in recs
                    if r["metrics"].get("release_true_tilt_rate_deg_s") is not None
                ),
                default=None,
            ),
        },
        "influence": infl,
        "worst": [_brief(r) for r in worst_cases(recs, 10)],
        "throughput": {
            "wall_s": wall,
            "workers": workers,
            "runs_per_min": 60.0 * n / wall if wall else None,
            "run_wall_s_mean": float(walls.mean()) if n else None,
            "run_wall_s_p50": _pct(walls, 50),
            "run_cpu_s_mean": float(np.mean(cpus)) if n else None,
            "load_average_1min": os.getloadavg()[0],
            "sim_s_per_wall_s": float(config.get("duration_s", 0)) / walls.mean()
            if n and walls.mean() > 0
            else None,
        },
    }
    return summ


_SEVERITY = {"error": 0, "bad_release": 1, "no_release": 2, "late": 3, "success": 4}


def worst_cases(recs: Sequence[dict], n: int = 10) -> list[dict]:
    """Bad releases first (truth outside the requirement), then no release, late, slowest."""

    def key(r: dict) -> tuple:
        m = r["metrics"]
        return (
            _SEVERITY[r["outcome"]],
            -(m.get("release_true_tilt_deg") or 0.0),
            -(r["time_to_drop_s"] or math.inf),
            -(m.get("tilt_true_rms_last60s_deg") or 0),
        )

    return sorted(recs, key=key)[:n]


def _brief(r: dict) -> dict:
    m = r["metrics"]
    return {
        "k": r["k"],
        "seed": r["seed"],
        "outcome": r["outcome"],
        "time_to_drop_s": r["time_to_drop_s"],
        "release_true_tilt_deg": m.get("release_true_tilt_deg"),
        "release_true_tilt_rate_deg_s": m.get("release_true_tilt_rate_deg_s"),
        "drop_conditions_first_held_s": m.get("drop_conditions_first_held_s"),
        "max_abs_delta_m": m.get("max_abs_delta_m"),
        "max_abs_delta_dot_m_s": m.get("max_abs_delta_dot_m_s"),
        "tilt_true_rms_last60s_deg": m.get("tilt_true_rms_last60s_deg"),
        "draws": r["draws"],
    }


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3})
    return plt


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name


def _img(path: Path, title: str) -> str:
    import base64

    b64 = base64.b64encode(path.read_bytes()).decode()
    return (
        f"<figure><img alt='{html.escape(title)}' src='data:image/png;base64,{b64}'/>"
        f"<figcaption>{html.escape(title)}</figcaption></figure>"
    )


def _hist(ax, x: Sequence[float], bins: int, **kw: Any) -> None:
    x = np.asarray([v for v in x if v is not None and math.isfinite(v)], float)
    if x.size == 0:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        return
    ax.hist(x, bins=bins if np.ptp(x) > 1e-12 * max(1.0, abs(x).max()) else 1, **kw)


def _figures(out: Path, recs: Sequence[dict], summ: Mapping[str, Any]) -> list[tuple[str, str]]:
    plt = _plt()
    figs = []
    tlim = summ["time_limit_s"]
    succ = [r["time_to_drop_s"] for r in recs if r["success"]]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    _hist(ax[0], succ, bins=min(30, max(5, len(succ) // 3 or 1)), color="tab:green")
    ax[0].set(
        xlabel="time to drop [s] (successful runs)",
        ylabel="runs",
        title=f"time to drop, {len(succ)}/{len(recs)} successful",
    )
    _hist(ax[1], [_m(r, "max_abs_delta_m") for r in recs], bins=20, color="tab:blue")
    ax[1].axvline(0.2, color="r", ls="--", label="stop 0.2 m")
    ax[1].set(xlabel="max |delta| [m]", title="max actuator stroke")
    ax[1].legend()
    _hist(ax[2], [_m(r, "max_abs_delta_dot_m_s") for r in recs], bins=20, color="tab:blue")
    ax[2].axvline(0.1, color="r", ls="--", label="limit 0.1 m/s")
    ax[2].set(xlabel="max |delta_dot| [m/s]", title="max actuator rate")
    ax[2].legend()
    figs.append((_save(fig, out / "histograms.png"), "Time to drop and actuator use"))
    fig, ax = plt.subplots(figsize=(5, 4))
    rel = [r for r in recs if r["metrics"].get("release_true_tilt_deg") is not None]
    ax.scatter(
        [r["metrics"]["release_true_tilt_deg"] for r in rel],
        [r["metrics"]["release_true_tilt_rate_deg_s"] for r in rel],
        s=10,
        c=["tab:green" if r["success"] else "tab:red" for r in rel],
    )
    ax.axvline(0.5, color="r", ls="--")
    ax.axhline(0.1, color="r", ls="--")
    ax.set(
        xlabel="TRUE tilt at release [deg]",
        ylabel="TRUE tilt rate at release [deg/s]",
        title="capsule truth at release (requirement box dashed)",
    )
    figs.append((_save(fig, out / "release_truth.png"), "Truth at release"))
    top = [
        d
        for d in summ["influence"]
        if math.isfinite(d["rho_time_to_drop"]) or math.isfinite(d["rho_success"])
    ][:6]
    if top:
        cols = 3
        rows = math.ceil(len(top) / cols)
        fig, axs = plt.subplots(rows, cols, figsize=(12, 3.2 * rows), squeeze=False)
        for a in axs.ravel()[len(top) :]:
            a.set_visible(False)
        for a, d in zip(axs.ravel(), top, strict=False):
            key = d["dispersion"]
            x = np.array([r["draws"][key] for r in recs], float)
            y = np.array(
                [r["time_to_drop_s"] if r["success"] else 1.05 * tlim for r in recs], float
            )
            a.scatter(x, y, s=8, c=["tab:green" if r["success"] else "tab:red" for r in recs])
            a.axhline(tlim, color="k", lw=0.8, ls=":")
            a.set(
                xlabel=key,
                ylabel="time to drop [s] (red: none)",
                title=f"rho_t = {d['rho_time_to_drop']:+.2f}, rho_ok = {d['rho_success']:+.2f}",
            )
        figs.append(
            (
                _save(fig, out / "influence.png"),
                "Most influential dispersions (Spearman rank correlation) vs outcome",
            )
        )
    return figs


def _table(rows: Sequence[Sequence[Any]], head: Sequence[str]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}" if math.isfinite(v) else "-"
        return html.escape("-" if v is None else str(v))

    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    b = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{b}</table>"


_CSS = (
    "body{font-family:sans-serif;max-width:1200px;margin:1em auto}table{border-collapse:"
    "collapse;font-size:0.85em}td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}"
    "img{max-width:100%}code{background:#eee}"
)


def write_report(
    out: Path, recs: Sequence[dict], config: Mapping[str, Any], summ: Mapping[str, Any]
) -> None:
    """report.json (the summary) and the self-contained report.html (PNGs embedded)."""
    (out / "report.json").write_text(
        json.dumps(
            {
                "config": {k: v for k, v in config.items() if k != "dispersions_text"},
                "summary": summ,
            },
            indent=1,
            default=_json_default,
        )
    )
    figs = _figures(out, recs, summ)
    c = summ["counts"]
    tt = summ["time_to_drop_s"]
    act = summ["actuator"]
    th = summ["throughput"]
    lo, hi = summ["success_rate_ci95"]
    parts = [
        f"<h1>Monte Carlo campaign: {summ['runs']} runs of {html.escape(config['scenario'])}"
        f" ({config['duration_s']:g} s)</h1>",
        f"<p>Command: <code>{html.escape(config.get('command', ''))}</code><br>Seed "
        f"{config['seed']}, damper {config['damper']}, dispersions "
        f"<code>{html.escape(config['dispersions_file'])}</code>, executor "
        f"{html.escape(config['executor'])}.</p>",
        "<h2>Outcome</h2>",
        _table(
            [
                [
                    "success (truth at release within 0.5 deg / 0.1 deg/s, released by "
                    f"{summ['time_limit_s']:g} s)",
                    c["success"],
                    f"{100 * summ['success_rate']:.1f} % (95 % CI {100 * lo:.1f}-{100 * hi:.1f} %)",
                ],
                ["released with truth OUTSIDE the requirement", c["bad_release"], ""],
                ["released after the time limit", c["late"], ""],
                ["no release", c["no_release"], ""],
                ["run crashed (see runs.jsonl 'error')", c["error"], ""],
                [
                    "runs with a SAFE entry (no fault injected: false alarms of the fault "
                    "detection; first reasons: "
                    + (", ".join(summ["safe_mode"]["first_reasons"]) or "none")
                    + ")",
                    summ["safe_mode"]["runs_with_safe_entry"],
                    f"{summ['safe_mode']['safe_entries']} SAFE entries in all",
                ],
            ],
            ["outcome", "runs", "rate"],
        ),
        "<h2>Time to drop and actuator use</h2>",
        _table(
            [
                [
                    "time to drop [s] (successful)",
                    tt["min"],
                    tt["p10"],
                    tt["p50"],
                    tt["p90"],
                    tt["max"],
                ]
            ],
            ["", "min", "p10", "p50", "p90", "max"],
        ),
        f"<p>Median time to drop counting failures as never: {tt['median_censored']}</p>",
        _table(
            [
                [
                    "max |delta| [m]",
                    act["max_abs_delta_m"]["p50"],
                    act["max_abs_delta_m"]["p99"],
                    act["max_abs_delta_m"]["max"],
                ],
                [
                    "max |delta_dot| [m/s]",
                    act["max_abs_delta_dot_m_s"]["p50"],
                    act["max_abs_delta_dot_m_s"]["p99"],
                    act["max_abs_delta_dot_m_s"]["max"],
                ],
            ],
            ["per-run maximum", "p50", "p99", "max"],
        ),
        f"<p>Runs that touched the stroke stop: {act['runs_reaching_stop']}; mean fraction "
        f"of time rate-limited: {act['mean_fraction_rate_limited']:.4f}.</p>",
        "".join(_img(out / f, t) for f, t in figs),
        "<h2>Most influential dispersions</h2><p>Spearman rank correlation of each drawn "
        "value with the time to drop (runs without a successful drop ranked last) and with "
        "success; |rho| above about 2/sqrt(N) is unlikely to be noise.</p>",
        _table(
            [
                [
                    d["dispersion"],
                    d["rho_time_to_drop"],
                    d["rho_success"],
                    d["rho_tilt_rms_last60s"],
                ]
                for d in summ["influence"]
            ],
            ["dispersion", "rho(time to drop)", "rho(success)", "rho(tilt rms last 60 s)"],
        ),
        "<h2>Worst cases</h2><p>Rerun one with <code>balloon campaign --rerun K --out DIR"
        "</code> (add <code>--sil</code> for a SIL run with a bag).</p>",
        _table(
            [
                [
                    w["k"],
                    w["seed"],
                    w["outcome"],
                    w["time_to_drop_s"],
                    w["release_true_tilt_deg"],
                    w["release_true_tilt_rate_deg_s"],
                    w["max_abs_delta_m"],
                    w["tilt_true_rms_last60s_deg"],
                    "; ".join(f"{k}={v:.4g}" for k, v in w["draws"].items()),
                ]
                for w in summ["worst"]
            ],
            [
                "K",
                "seed",
                "outcome",
                "t drop [s]",
                "tilt@rel [deg]",
                "rate@rel [deg/s]",
                "max|delta| [m]",
                "tilt rms 60 s [deg]",
                "draws",
            ],
        ),
        "<h2>Throughput</h2>",
        f"<p>{summ['runs']} runs in {th['wall_s'] or 0:.1f} s wall "
        f"({th['runs_per_min'] or 0:.2f} runs/min), mean {th['run_wall_s_mean']:.2f} s wall "
        f"and {th['run_cpu_s_mean']:.2f} s CPU per run in its worker, load average "
        f"{th['load_average_1min']:.1f} at the end, executor "
        f"{html.escape(config['executor'])}.</p>",
    ]
    (out / "report.html").write_text(
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>"
        f"campaign</title><style>{_CSS}</style></head><body>" + "\n".join(parts) + "</body></html>",
        encoding="utf-8",
    )


# ---------------------------------------------------------------------------------------------
# rerun
# ---------------------------------------------------------------------------------------------
def sil_scenario(spec: Mapping[str, Any]) -> dict[str, Any]:
    """The run as a scenario file (the runner's format, which ``balloon sil-config`` and so
    ``scripts/sil.sh`` read): the base scenario with the run's sections merged, phases explicit."""
    scn = spec_scenario(spec)
    return {
        "name": f"{scn.name}-run{spec['k']}",
        "description": f"campaign run {spec['k']} (seed {spec['seed']}) of base {spec['base']}; "
        "generated by balloon campaign --rerun --sil",
        "damper": bool(scn.damper),
        "perfect_sensors": bool(scn.perfect_sensors),
        "random_phases": bool(getattr(scn, "random_phases", False)),
        "plant": {k: v for k, v in dict(scn.plant).items() if k not in ("random_phases", "seed")},
        "truth": dict(getattr(scn, "truth", None) or {}),
        "initial": dict(scn.initial),
        "sensors": dict(scn.sensors),
        "flight_software": dict(scn.flight_software),
    }


def _load_runs(out: Path) -> tuple[dict, list[dict]]:
    cfg_file = out / ("campaign.json" if (out / "campaign.json").exists() else "envelope.json")
    if not cfg_file.exists() or not (out / "runs.jsonl").exists():
        raise ValueError(f"{out}: no campaign here (campaign.json/envelope.json and runs.jsonl)")
    cfg = json.loads(cfg_file.read_text())
    return cfg.get("config", cfg), _read_jsonl(out / "runs.jsonl")


def rerun(
    out: str | Path,
    k: int,
    *,
    sil: bool = False,
    execute_sil: bool = True,
    sil_out: str | Path | None = None,
    sil_duration: float | None = None,
) -> dict[str, Any]:
    """Reproduce run ``k`` of the campaign (or envelope) in ``out``.

    In process: runs the saved spec, writes ``out/rerun-K/`` (timeseries.npz, metrics.json) and
    compares the deterministic metrics with runs.jsonl (``identical``; ``differences`` lists the
    keys that differ). Also redraws the dispersions from the saved campaign config and checks
    them against the saved draws. With ``sil``: writes ``out/rerun-K/scenario.yaml`` and runs
    (or only returns, ``execute_sil=False``) the ``scripts/sil.sh`` command line.
    """
    out = Path(out)
    cfg, recs = _load_runs(out)
    match = [r for r in recs if r["k"] == k]
    if not match:
        raise ValueError(f"run {k} not in {out}/runs.jsonl (K from 0 to {len(recs) - 1})")
    rec = match[0]
    spec = {
        key: rec[key]
        for key in (
            "k",
            "seed",
            "base",
            "duration",
            "time_limit",
            "damper",
            "stop_on_release",
            "draws",
            *SECTIONS,
        )
        if key in rec
    }
    rdir = out / f"rerun-{k}"
    rdir.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"k": k, "seed": rec["seed"], "dir": str(rdir)}
    if cfg.get("kind") == "campaign" and cfg.get("dispersions"):
        disp = [
            Dispersion(**{**d, "values": tuple(d.get("values", ()))}) for d in cfg["dispersions"]
        ]
        redraw = draw(disp, int(cfg["seed"]), k)
        result["draws_reproduced"] = redraw == rec["draws"]
    if sil:
        root = Path(__file__).resolve().parents[3]
        scen_file = rdir / "scenario.yaml"
        doc = sil_scenario(spec)
        scen_file.write_text(
            "# generated by balloon campaign --rerun --sil\n" + yaml.safe_dump(doc, sort_keys=False)
        )
        result["scenario_file"] = str(scen_file)
        result["warnings"] = _sil_warnings(scen_file, spec)
        sil_dir = Path(sil_out) if sil_out else rdir / "sil"
        cmd = [
            str(root / "scripts" / "sil.sh"),
            "--scenario",
            str(scen_file),
            "--seed",
            str(rec["seed"]),
            "--duration",
            f"{float(sil_duration or rec['duration']):g}",
            "--out",
            str(sil_dir),
            # a run stopped at its release (the campaign default) is reproduced stopped there
            *(["--stop-on-release"] if spec.get("stop_on_release") else []),
        ]
        result["command"] = cmd
        if execute_sil:
            import subprocess

            result["returncode"] = subprocess.call(cmd)
        return result
    rec2 = execute(spec, out=rdir)
    a, b = deterministic(rec["metrics"]), deterministic(rec2["metrics"])
    diffs = sorted(key for key in set(a) | set(b) if _differs(a.get(key), b.get(key)))
    result.update(
        identical=not diffs and rec2["outcome"] == rec["outcome"],
        differences={key: [a.get(key), b.get(key)] for key in diffs},
        outcome=rec2["outcome"],
        metrics=rec2["metrics"],
    )
    (rdir / "rerun.json").write_text(json.dumps(result, indent=1, default=_json_default))
    return result


def _differs(x: Any, y: Any) -> bool:
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return False
    return x != y


def _sil_warnings(scen_file: Path, spec: Mapping[str, Any]) -> list[str]:
    """Check that the written scenario file loads back to exactly the run's scenario."""
    from balloon_tools.runner import load_scenario

    try:
        back = load_scenario(str(scen_file))
    except ValueError as exc:
        return [f"the scenario loader refuses the generated file: {exc}"]
    want = spec_scenario(spec)
    diffs = [
        f.name
        for f in dataclasses.fields(want)
        if f.name not in ("name", "description", "source", "path")
        and _norm(getattr(want, f.name)) != _norm(getattr(back, f.name))
    ]
    return [f"the scenario file does not round-trip: {diffs}"] if diffs else []


def _norm(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: _norm(x) for k, x in v.items() if not (k == "random_phases" and not x)}
    return v


# ---------------------------------------------------------------------------------------------
# envelope
# ---------------------------------------------------------------------------------------------
def parse_grid(items: Sequence[str] | None) -> dict[str, list[float]]:
    """``["wind=0,0.1,1", "gw=0:1:5"]`` -> {axis: values}; ``a:b:n`` = n values a..b."""
    if not items:
        return {k: list(v) for k, v in DEFAULT_GRID.items()}
    grid: dict[str, list[float]] = {}
    for item in items:
        for part in item.split(";"):
            if not part.strip():
                continue
            name, sep, vals = part.partition("=")
            name = name.strip()
            if not sep or name not in ENVELOPE_AXES:
                raise ValueError(
                    f"--grid {part!r}: use AXIS=v1,v2,... or AXIS=a:b:n with AXIS "
                    f"in {list(ENVELOPE_AXES)}"
                )
            try:
                if ":" in vals:
                    a, b, n = vals.split(":")
                    v = [float(x) for x in np.linspace(float(a), float(b), int(n))]
                else:
                    v = [float(x) for x in vals.split(",") if x.strip()]
            except ValueError as exc:
                raise ValueError(f"--grid {part!r}: {exc}") from exc
            if not v or any(x < 0 or not math.isfinite(x) for x in v):
                raise ValueError(f"--grid {part!r}: values must be finite and >= 0")
            if name == "period" and any(x <= 0 for x in v):
                raise ValueError(f"--grid {part!r}: a rotation period scale must be > 0")
            grid[name] = v
    return grid


def envelope(
    out: str | Path,
    *,
    grid: Mapping[str, Sequence[float]] | None = None,
    runs_per_point: int = 8,
    time_limit: float = 600.0,
    duration: float | None = None,
    dampers: Sequence[bool] = (True, False),
    scenario: str = "nominal",
    seed: int = 0,
    dispersions: str | Path | None = None,
    workers: int = 0,
    dask: Any = None,
    progress: bool = False,
    stop_on_release: bool = True,
) -> dict[str, Any]:
    """Drop-feasibility envelope: P(successful drop by ``time_limit``) and median time to drop
    over a grid of disturbance scales (:data:`ENVELOPE_AXES`), per damper setting."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    grid = {k: list(v) for k, v in (grid or DEFAULT_GRID).items()}
    duration = float(duration if duration is not None else time_limit)
    if duration < time_limit:
        raise ValueError(f"--duration {duration} s is shorter than --time-limit {time_limit} s")
    base = _base_scenario(scenario)
    disp_path = Path(dispersions) if dispersions else DEFAULT_DISPERSIONS
    disp = load_dispersions(disp_path, "envelope", base)
    axes = list(grid)
    points = [dict(zip(axes, vals, strict=True)) for vals in itertools.product(*grid.values())]
    draws = [draw(disp, seed, r) for r in range(runs_per_point)]
    specs = []
    for dmp in dampers:
        b = dataclasses.replace(base, damper=bool(dmp))
        for pi, pt in enumerate(points):
            levels = {ENVELOPE_AXES[a][0]: v * ENVELOPE_AXES[a][1] for a, v in pt.items()}
            for r in range(runs_per_point):
                sec = _apply(b, draws[r])
                sec["plant"].update(levels)
                specs.append(
                    {
                        "k": len(specs),
                        "seed": run_seed(seed, r),
                        "base": scenario,
                        "duration": duration,
                        "time_limit": time_limit,
                        "damper": bool(dmp),
                        "stop_on_release": bool(stop_on_release),
                        "draws": draws[r],
                        "point": pi,
                        "levels": pt,
                        "replicate": r,
                        **sec,
                    }
                )
    for dmp in dampers:  # each damper setting is its own plant
        preflight(next(sp for sp in specs if sp["damper"] == bool(dmp)))
    fixed = {a: _axis_value(base, a) for a in ENVELOPE_AXES if a not in grid}
    config = {
        "kind": "envelope",
        "stop_on_release": bool(stop_on_release),
        "grid": grid,
        "axes": axes,
        "fixed": fixed,
        "runs_per_point": runs_per_point,
        "time_limit_s": time_limit,
        "duration_s": duration,
        "dampers": list(dampers),
        "scenario": scenario,
        "seed": seed,
        "dispersions_file": str(disp_path.resolve()),
        "dispersions": [dataclasses.asdict(d) for d in disp],
        "command": " ".join(shlex.quote(a) for a in sys.argv) if sys.argv else "",
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "code": code_version(),
    }
    (out / "envelope.json").write_text(
        json.dumps({"config": config}, indent=1, default=_json_default)
    )
    t0 = time.perf_counter()
    with open(out / "runs.partial.jsonl", "w", encoding="utf-8") as partial:
        recs = run_specs(
            specs,
            workers=workers,
            dask=dask,
            progress=progress,
            desc="envelope",
            on_result=lambda r: (
                partial.write(json.dumps(r, default=_json_default, sort_keys=True) + "\n"),
                partial.flush(),
            ),
        )
    wall = time.perf_counter() - t0
    _write_jsonl(out / "runs.jsonl", recs)
    (out / "runs.partial.jsonl").unlink(missing_ok=True)
    table = envelope_table(recs, points, dampers)
    result = {
        "config": config,
        "table": table,
        "wall_s": wall,
        "runs": len(recs),
        "crashed": crashed(recs),
    }
    (out / "envelope.json").write_text(json.dumps(result, indent=1, default=_json_default))
    _envelope_report(out, result, points)
    return result


def _axis_value(base, axis: str) -> float:
    from balloon_plant.params import PlantParams

    pname, factor, _ = ENVELOPE_AXES[axis]
    full = {**dataclasses.asdict(PlantParams()), **dict(base.plant)}
    return float(full[pname]) / factor


def envelope_table(
    recs: Sequence[dict], points: Sequence[dict], dampers: Sequence[bool]
) -> list[dict[str, Any]]:
    rows = []
    for dmp in dampers:
        for pi, pt in enumerate(points):
            rr = [r for r in recs if r["point"] == pi and r["damper"] == bool(dmp)]
            n = len(rr)
            k = sum(r["success"] for r in rr)
            t = _censored_time(rr)
            ok_t = t[np.isfinite(t)]
            lo, hi = _wilson(k, n)
            rows.append(
                {
                    "damper": bool(dmp),
                    **pt,
                    "runs": n,
                    "successes": k,
                    "p_success": k / n if n else None,
                    "p_ci95": [lo, hi],
                    "bad_releases": sum(r["outcome"] == "bad_release" for r in rr),
                    "errors": sum(r["outcome"] == "error" for r in rr),
                    "median_time_to_drop_s": _censored_median(t),
                    "median_time_to_drop_successful_s": float(np.median(ok_t))
                    if ok_t.size
                    else None,
                    "max_abs_delta_m": max(_m(r, "max_abs_delta_m") for r in rr) if rr else None,
                    "fraction_at_stop_mean": float(
                        np.mean([r["metrics"].get("fraction_at_stop") or 0.0 for r in rr])
                    )
                    if rr
                    else None,
                }
            )
    return rows


def _envelope_report(out: Path, result: Mapping[str, Any], points: Sequence[dict]) -> None:
    plt = _plt()
    cfg = result["config"]
    grid, table = cfg["grid"], result["table"]
    multi = [a for a in cfg["axes"] if len(grid[a]) > 1]
    figs = []
    dampers = cfg["dampers"]
    if len(multi) >= 2:
        ax_x, ax_y = multi[0], multi[1]
        others = [a for a in cfg["axes"] if a not in (ax_x, ax_y)]
        combos = list(itertools.product(*[grid[a] for a in others])) or [()]
        fig, axs = plt.subplots(
            len(combos),
            len(dampers),
            figsize=(5.2 * len(dampers), 4.2 * len(combos)),
            squeeze=False,
        )
        for ci, combo in enumerate(combos):
            for di, dmp in enumerate(dampers):
                a = axs[ci, di]
                z = np.full((len(grid[ax_y]), len(grid[ax_x])), np.nan)
                med = np.full_like(z, np.nan)
                for row in table:
                    if row["damper"] != dmp or any(
                        row[o] != v for o, v in zip(others, combo, strict=True)
                    ):
                        continue
                    i, j = grid[ax_y].index(row[ax_y]), grid[ax_x].index(row[ax_x])
                    z[i, j] = row["p_success"]
                    med[i, j] = row["median_time_to_drop_s"] or np.nan
                im = a.imshow(z, origin="lower", vmin=0, vmax=1, cmap="RdYlGn", aspect="auto")
                for i in range(z.shape[0]):
                    for j in range(z.shape[1]):
                        txt = f"{z[i, j]:.2f}" + (
                            f"\n{med[i, j]:.0f} s" if np.isfinite(med[i, j]) else ""
                        )
                        a.text(j, i, txt, ha="center", va="center", fontsize=8)
                a.set_xticks(range(len(grid[ax_x])), [f"{v:g}" for v in grid[ax_x]])
                a.set_yticks(range(len(grid[ax_y])), [f"{v:g}" for v in grid[ax_y]])
                a.grid(False)
                extra = ", ".join(f"{o}={v:g}" for o, v in zip(others, combo, strict=True))
                a.set(
                    xlabel=f"{ax_x} scale",
                    ylabel=f"{ax_y} scale",
                    title=f"P(drop by {cfg['time_limit_s']:g} s), damper "
                    f"{'on' if dmp else 'off'}" + (f"\n{extra}" if extra else ""),
                )
                fig.colorbar(im, ax=a, shrink=0.8)
        figs.append(
            (
                _save(fig, out / "envelope_heatmap.png"),
                "P(successful drop) (cell: probability, censored median time to drop)",
            )
        )
    fig, axs = plt.subplots(
        1, max(1, len(multi)), figsize=(5 * max(1, len(multi)), 3.6), squeeze=False
    )
    for a, ax_name in zip(axs.ravel(), multi or cfg["axes"][:1], strict=False):
        for dmp in dampers:
            others = [o for o in cfg["axes"] if o != ax_name]
            for combo in itertools.product(*[grid[o] for o in others]):
                rows = [
                    r
                    for r in table
                    if r["damper"] == dmp
                    and all(r[o] == v for o, v in zip(others, combo, strict=True))
                ]
                rows.sort(key=lambda r: r[ax_name])
                lbl = f"damper {'on' if dmp else 'off'}" + "".join(
                    f", {o}={v:g}" for o, v in zip(others, combo, strict=True)
                )
                a.plot(
                    [r[ax_name] for r in rows],
                    [r["p_success"] for r in rows],
                    "o-" if dmp else "s--",
                    label=lbl,
                    ms=4,
                )
        a.set(xlabel=f"{ax_name} scale (x paper)", ylabel="P(successful drop)", ylim=(-0.05, 1.05))
        a.legend(fontsize=6)
    figs.append((_save(fig, out / "envelope_curves.png"), "P(successful drop) along each axis"))
    head = [
        "damper",
        *cfg["axes"],
        "runs",
        "successes",
        "P",
        "95 % CI",
        "bad releases",
        "median t drop [s] (failures = never)",
        "median t drop, successful [s]",
        "max |delta| [m]",
    ]
    rows = [
        [
            "on" if r["damper"] else "off",
            *[r[a] for a in cfg["axes"]],
            r["runs"],
            r["successes"],
            r["p_success"],
            f"{r['p_ci95'][0]:.2f}-{r['p_ci95'][1]:.2f}",
            r["bad_releases"],
            r["median_time_to_drop_s"] if r["median_time_to_drop_s"] is not None else "never",
            r["median_time_to_drop_successful_s"],
            r["max_abs_delta_m"],
        ]
        for r in table
    ]
    axes_txt = "".join(
        f"<li><b>{a}</b> = scale on the paper's {ENVELOPE_AXES[a][2]} "
        f"(plant {ENVELOPE_AXES[a][0]} = {ENVELOPE_AXES[a][1]:g} x value)"
        + (f"; fixed at {cfg['fixed'][a]:g}" if a in cfg["fixed"] else "")
        + "</li>"
        for a in ENVELOPE_AXES
    )
    body = (
        f"<h1>Drop-feasibility envelope</h1><p>Command: <code>{html.escape(cfg['command'])}"
        f"</code><br>Base scenario {html.escape(cfg['scenario'])}, seed {cfg['seed']}, "
        f"{cfg['runs_per_point']} runs per point (phases, initial conditions, sensor noise "
        f"seeds; the same draws at every point), {cfg['duration_s']:g} s each, success = "
        f"released by {cfg['time_limit_s']:g} s with the TRUE tilt &lt; 0.5 deg and rate "
        f"&lt; 0.1 deg/s at the release stamp. {result['runs']} runs in "
        f"{result['wall_s']:.0f} s.</p><ul>{axes_txt}</ul>"
        + _table(rows, head)
        + "".join(_img(out / f, t) for f, t in figs)
    )
    (out / "envelope.html").write_text(
        f"<!DOCTYPE html><html><head><meta charset='utf-8'>"
        f"<title>envelope</title><style>{_CSS}</style></head>"
        f"<body>{body}</body></html>",
        encoding="utf-8",
    )


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------
_FULL_RUNS_HELP = (
    "fly every run for the whole --duration (default: a run ends at its release; the "
    "last-60-s, residual and max-actuator metrics then cover the run up to the release)"
)


def register(subparsers) -> None:
    import argparse

    p = subparsers.add_parser(
        "campaign",
        help="Monte Carlo campaign of in-process runs (dispersions, report)",
        description="Runs N dispersed in-process simulations (local process pool, or a Dask "
        "cluster with --dask) and writes campaign.json, runs.jsonl (every run's "
        "seed and drawn values), report.json and a self-contained report.html. "
        "--rerun K reproduces run K of --out (in process, or --sil).",
    )
    p.add_argument("--runs", type=int, metavar="N", help="number of runs")
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        metavar="W",
        help="local worker processes (default: CPU count; 1 = serial)",
    )
    p.add_argument("--dask", metavar="ADDRESS", help="Dask scheduler address (tcp://host:8786)")
    p.add_argument("--scenario", default="nominal", metavar="NAME|FILE", help="base scenario")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="sim seconds (default 300; with --rerun --sil: shorten the SIL run)",
    )
    p.add_argument(
        "--time-limit",
        type=float,
        metavar="S",
        help="a drop counts as success only by this time (default: --duration)",
    )
    p.add_argument(
        "--dispersions",
        metavar="FILE",
        help=f"dispersion YAML (default {DEFAULT_DISPERSIONS.name}, profile campaign)",
    )
    p.add_argument(
        "--damper",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fit the damper (default: the scenario's)",
    )
    p.add_argument(
        "--weather-scale",
        type=float,
        default=1.0,
        metavar="F",
        help="multiply the base scenario's horizontal wind, vertical wind and gravity wave "
        "levels by F (default 1; rotation period unchanged)",
    )
    p.add_argument(
        "--model-error-scale",
        type=float,
        default=1.0,
        metavar="S",
        help="scale the spread of the dispersions' truth section (the model error, unknown "
        "to the flight software) by S about its nominal (default 1; 2 = doubled)",
    )
    p.add_argument("--seed", type=int, default=0, metavar="S", help="campaign seed")
    p.add_argument("--rerun", type=int, metavar="K", help="reproduce run K of --out")
    p.add_argument(
        "--sil",
        action="store_true",
        help="with --rerun: write the run's scenario file and run scripts/sil.sh",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="with --rerun --sil: only print the sil.sh command line",
    )
    p.add_argument("--out", metavar="DIR", required=True, help="campaign directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--full-runs", action="store_true", help=_FULL_RUNS_HELP)
    p.set_defaults(func=_cli_campaign)

    e = subparsers.add_parser(
        "envelope",
        help="drop-feasibility envelope over disturbance levels",
        description="Sweeps the disturbance levels (scales on the paper's values) and at each "
        "grid point runs a Monte Carlo batch over phases, initial conditions and "
        "sensor seeds; reports P(successful drop within --time-limit) and the "
        "median time to drop (envelope.html, envelope.json, PNG heat map/curves).",
    )
    e.add_argument("--out", metavar="DIR", required=True)
    e.add_argument(
        "--grid",
        action="append",
        metavar="AXIS=V1,V2,..",
        help=f"axis values (repeatable; AXIS in {list(ENVELOPE_AXES)}, or a:b:n); "
        "default wind=0,0.1,0.3,1 gw=0,0.25,1; axes not given keep the base "
        "scenario's level",
    )
    e.add_argument("--runs-per-point", type=int, default=8, metavar="N")
    e.add_argument(
        "--time-limit",
        type=float,
        default=600.0,
        metavar="S",
        help="the drop must happen by this time (default 600 s)",
    )
    e.add_argument("--duration", type=float, metavar="S", help="sim seconds (default: limit)")
    g = e.add_mutually_exclusive_group()
    g.add_argument("--damper", dest="dampers", action="store_const", const=[True])
    g.add_argument("--no-damper", dest="dampers", action="store_const", const=[False])
    g.add_argument(
        "--both",
        dest="dampers",
        action="store_const",
        const=[True, False],
        help="with and without the damper (default)",
    )
    e.add_argument(
        "--scenario",
        default="nominal",
        metavar="NAME|FILE",
        help="base scenario (sensors, initial state, levels of the unswept axes)",
    )
    e.add_argument("--dispersions", metavar="FILE", help="dispersion YAML (profile envelope)")
    e.add_argument("--seed", type=int, default=0, metavar="S")
    e.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="W")
    e.add_argument("--dask", metavar="ADDRESS")
    e.add_argument("--quiet", action="store_true")
    e.add_argument("--full-runs", action="store_true", help=_FULL_RUNS_HELP)
    e.set_defaults(func=_cli_envelope, dampers=None)


def _cli_campaign(args) -> int:
    try:
        if args.rerun is not None:
            res = rerun(
                args.out,
                args.rerun,
                sil=args.sil,
                execute_sil=not args.dry_run,
                sil_duration=args.duration,
            )
            if args.sil:
                for w in res.get("warnings", []):
                    print(f"campaign: warning: {w}", file=sys.stderr)
                print(" ".join(shlex.quote(c) for c in res["command"]))
                return int(res.get("returncode", 0))
            if "draws_reproduced" in res and not res["draws_reproduced"]:
                print(
                    "campaign: the dispersion draws of this run are NOT reproduced from the "
                    "saved campaign config",
                    file=sys.stderr,
                )
            if res["identical"]:
                print(
                    f"run {args.rerun} (seed {res['seed']}) reproduced: identical metrics, "
                    f"outcome {res['outcome']}; wrote {res['dir']}"
                )
                return 0 if res.get("draws_reproduced", True) else 1
            print(
                f"run {args.rerun}: metrics DIFFER from runs.jsonl: "
                f"{json.dumps(res['differences'], default=_json_default)}",
                file=sys.stderr,
            )
            return 1
        if not args.runs or args.runs < 1:
            print("campaign: --runs N (N >= 1) or --rerun K is required", file=sys.stderr)
            return 2
        args.duration = 300.0 if args.duration is None else args.duration
        if not args.duration > 0:
            print("campaign: --duration must be > 0", file=sys.stderr)
            return 2
        s = run_campaign(
            args.runs,
            args.out,
            seed=args.seed,
            scenario=args.scenario,
            duration=args.duration,
            time_limit=args.time_limit,
            dispersions=args.dispersions,
            workers=args.workers,
            dask=args.dask,
            damper=args.damper,
            progress=not args.quiet,
            stop_on_release=not args.full_runs,
            weather_scale=args.weather_scale,
            model_error_scale=args.model_error_scale,
        )
    except ValueError as exc:
        print(f"campaign: {exc}", file=sys.stderr)
        return 1
    c, th = s["counts"], s["throughput"]
    print(
        f"{s['runs']} runs: success {c['success']} ({100 * s['success_rate']:.1f} %), bad "
        f"release {c['bad_release']}, late {c['late']}, no release {c['no_release']}; median "
        f"time to drop {s['time_to_drop_s']['p50']} s; {th['runs_per_min']:.2f} runs/min "
        f"({th['run_wall_s_mean']:.2f} s wall, {th['run_cpu_s_mean']:.2f} s CPU per run)"
    )
    sm = s["safe_mode"]
    print(
        f"fault detection: {sm['runs_with_safe_entry']} runs entered SAFE ({sm['safe_entries']} "
        "entries; no fault is injected in a campaign, so these are false alarms)"
    )
    print(f"wrote {args.out}/report.html, report.json, runs.jsonl")
    if s["crashed"]:
        print(f"campaign: {s['crashed']}", file=sys.stderr)
        return 1
    return 0


def _cli_envelope(args) -> int:
    try:
        res = envelope(
            args.out,
            grid=parse_grid(args.grid),
            runs_per_point=args.runs_per_point,
            time_limit=args.time_limit,
            duration=args.duration,
            dampers=args.dampers or [True, False],
            scenario=args.scenario,
            seed=args.seed,
            dispersions=args.dispersions,
            workers=args.workers,
            dask=args.dask,
            progress=not args.quiet,
            stop_on_release=not args.full_runs,
        )
    except ValueError as exc:
        print(f"envelope: {exc}", file=sys.stderr)
        return 1
    axes = res["config"]["axes"]
    errors = any(r.get("errors") for r in res["table"])
    heads = ["damper", *axes, "P", "med_t"] + (["errors"] if errors else [])
    print(" ".join(f"{h:>8s}" for h in heads))
    for r in res["table"]:
        med = r["median_time_to_drop_s"]
        print(
            " ".join(
                [
                    f"{'on' if r['damper'] else 'off':>8s}",
                    *[f"{r[a]:8.3g}" for a in axes],
                    f"{r['p_success']:8.2f}",
                    f"{med:8.1f}" if med is not None else f"{'never':>8s}",
                ]
                + ([f"{r['errors']:8d}"] if errors else [])
            )
        )
    print(f"wrote {args.out}/envelope.html, envelope.json, envelope_*.png")
    if res["crashed"]:
        print(f"envelope: {res['crashed']}", file=sys.stderr)
        return 1
    return 0
