#!/usr/bin/env python3
"""The safety campaign of docs/faults.md ("Safety campaign"): `balloon campaign` over the
envelope grid, then one JSON summary (docs/results/safety-campaign.json) that
scripts/safety_tables.py turns into the tables of docs/faults.md.

Grid: weather (the `nominal` scenario, and `paper-literal` at 0.5, 1 and 1.5 times the paper's
wind, vertical wind and gravity wave) x damper (on, off) x model error (the shipped
dispersions, and their truth section doubled), every configuration the same seed (common random
numbers) and the shipped dispersions otherwise; ``--extra-seed S --extra-runs N`` flies a
second campaign of N runs per configuration with seed S (``<out>/<config>-s<S>``), merged into
the same row. A campaign whose runs.jsonl exists is not flown again (resume after an
interruption)::

    python scripts/safety_campaign.py --out runs/safety --runs 80 --duration 120 \\
        --extra-seed 2021 --extra-runs 45 --json docs/results/safety-campaign.json
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

#: (label, base scenario, --weather-scale)
WEATHER = (
    ("nominal", "nominal", 1.0),
    ("paper x1.5", "paper-literal", 1.5),
    ("paper x1", "paper-literal", 1.0),
    ("paper x0.5", "paper-literal", 0.5),
)
DAMPER = (True, False)
MODEL_ERROR = (1.0, 2.0)


def configs():
    for label, scenario, ws in WEATHER:
        for damper in DAMPER:
            for me in MODEL_ERROR:
                name = f"{scenario}-w{ws:g}-{'damper' if damper else 'nodamper'}-me{me:g}"
                yield {
                    "name": name,
                    "weather": label,
                    "scenario": scenario,
                    "weather_scale": ws,
                    "damper": damper,
                    "model_error_scale": me,
                }


def command(c: dict, out: Path, runs: int, duration: float, seed: int, workers: int) -> list:
    return [
        "balloon",
        "campaign",
        "--runs",
        str(runs),
        "--workers",
        str(workers),
        "--scenario",
        c["scenario"],
        "--damper" if c["damper"] else "--no-damper",
        "--weather-scale",
        f"{c['weather_scale']:g}",
        "--model-error-scale",
        f"{c['model_error_scale']:g}",
        "--duration",
        f"{duration:g}",
        "--seed",
        str(seed),
        "--quiet",
        "--out",
        str(out / c["name"]),
    ]


def summarize(c: dict, runs_files: list[Path]) -> dict:
    """Outcomes, release figures and the sigma calibration of one configuration (the records
    of all its campaigns)."""
    recs = [
        json.loads(line) for f in runs_files for line in f.read_text().splitlines() if line.strip()
    ]
    oc = [r["outcome"] for r in recs]
    t_rel = sorted(r["time_to_drop_s"] for r in recs if r["outcome"] == "success")
    m = [r["metrics"] for r in recs if r["outcome"] != "error"]
    worst_rate = [x["release_true_tilt_rate_deg_s"] for x in m if x.get("release_time_s")]
    worst_tilt = [x["release_true_tilt_deg"] for x in m if x.get("release_time_s")]
    cal = {}
    for q in ("tilt", "rate"):
        n = sum(x["sigma_cal_samples"] for x in m)
        over = sum(x[f"sigma_cal_{q}_over_k"] for x in m)
        unit = "deg" if q == "tilt" else "deg_s"
        key = f"sigma_cal_{q}_err_rms_{unit}"
        errs = [x[key] for x in m if x.get(key)]
        sigs = [
            x[f"sigma_cal_{q}_sigma_median_{unit}"]
            for x in m
            if x.get(f"sigma_cal_{q}_sigma_median_{unit}")
        ]
        cal[q] = {
            "samples": n,
            "over_3_sigma": over,
            "fraction_over_3_sigma": over / n if n else None,
            "ratio_max": max((x[f"sigma_cal_{q}_ratio_max"] or 0.0) for x in m) if m else None,
            "err_rms_median": statistics.median(errs) if errs else None,
            "sigma_median": statistics.median(sigs) if sigs else None,
        }
    return {
        **c,
        "runs": len(recs),
        "success": oc.count("success"),
        "bad_release": oc.count("bad_release"),
        "late": oc.count("late"),
        "no_release": oc.count("no_release"),
        "error": oc.count("error"),
        "release_time_median_s": statistics.median(t_rel) if t_rel else None,
        "release_true_rate_max_deg_s": max(worst_rate) if worst_rate else None,
        "release_true_tilt_max_deg": max(worst_tilt) if worst_tilt else None,
        "safe_entries": sum(x.get("safe_entries", 0) for x in m),
        "runs_with_safe": sum(1 for x in m if x.get("safe_entries")),
        "sigma_calibration": cal,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/safety", help="campaign directories")
    ap.add_argument("--runs", type=int, default=80, help="runs per configuration")
    ap.add_argument("--duration", type=float, default=120.0, help="sim seconds per run")
    ap.add_argument("--seed", type=int, default=2020)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write the summary here")
    ap.add_argument("--only", help="fly only the configurations whose name contains this")
    ap.add_argument("--extra-seed", type=int, help="a second campaign per configuration")
    ap.add_argument("--extra-runs", type=int, default=0, help="its runs per configuration")
    ap.add_argument(
        "--summarize-only",
        action="store_true",
        help="fly nothing: summarize what is there (a campaign still flying by the runs it has "
        "finished, runs.partial.jsonl; marked partial)",
    )
    args = ap.parse_args()
    out = Path(args.out)
    rows = []
    partial: list[str] = []
    t0 = time.time()
    for c in configs():
        if args.only and args.only not in c["name"]:
            continue
        batches = [(c["name"], args.runs, args.seed)]
        if args.extra_seed is not None and args.extra_runs > 0:
            batches.append((f"{c['name']}-s{args.extra_seed}", args.extra_runs, args.extra_seed))
        files, commands = [], []
        for name, runs, seed in batches:
            cmd = command({**c, "name": name}, out, runs, args.duration, seed, args.workers)
            runs_file = out / name / "runs.jsonl"
            if args.summarize_only and not runs_file.exists():
                part = out / name / "runs.partial.jsonl"
                if part.exists() and part.stat().st_size:
                    files.append(part)
                    commands.append(" ".join(shlex.quote(a) for a in cmd if a != "--quiet"))
                    partial.append(name)
                continue
            if not runs_file.exists():
                print(" ".join(shlex.quote(a) for a in cmd), flush=True)
                rc = subprocess.call(cmd)
                if rc != 0 or not runs_file.exists():
                    print(f"safety_campaign: {name} failed (rc {rc})", file=sys.stderr)
                    return 1
            # the command of the campaign as flown (its own run count, duration and seed)
            flown = json.loads((out / name / "campaign.json").read_text())
            cmd = command(
                {**c, "name": name},
                out,
                flown["runs"],
                flown["duration_s"],
                flown["seed"],
                args.workers,
            )
            files.append(runs_file)
            commands.append(" ".join(shlex.quote(a) for a in cmd if a != "--quiet"))
        if not files:
            continue
        row = summarize(c, files)
        row["commands"] = commands
        rows.append(row)
        print(
            f"{c['name']}: {row['success']}/{row['runs']} released in spec, "
            f"{row['bad_release']} bad, median {row['release_time_median_s']} s, "
            f"rate over 3 sigma {row['sigma_calibration']['rate']['fraction_over_3_sigma']}",
            flush=True,
        )
    doc = {
        "what": "safety campaign of issue 20 (docs/faults.md, 'Safety campaign')",
        "runs": sum(r["runs"] for r in rows),
        "bad_release": sum(r["bad_release"] for r in rows),
        "duration_s": args.duration,
        "seed": args.seed,
        "extra_seed": args.extra_seed,
        "workers": args.workers,
        "wall_s": round(time.time() - t0, 1),
        "command": "python scripts/safety_campaign.py "
        + " ".join(
            shlex.quote(a)
            for a in (
                "--out",
                args.out,
                "--runs",
                str(args.runs),
                "--duration",
                f"{args.duration:g}",
                "--seed",
                str(args.seed),
                *(
                    ["--extra-seed", str(args.extra_seed), "--extra-runs", str(args.extra_runs)]
                    if args.extra_seed is not None
                    else []
                ),
            )
        ),
        "configs": rows,
        "partial": partial,
    }
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
