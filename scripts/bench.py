#!/usr/bin/env python3
"""The benchmark suite: one table of the figures that matter, each with the command behind it.

Runs, one after the other (never in parallel: they would measure each other):

| figure | command |
|---|---|
| in-process plant speed, nonlinear / linear | scripts/bench_plant.py (300 s paper scenario) |
| in-process closed loop (runner) | balloon simulate --scenario nominal --duration 300 |
| SIL lock-step speed, CPU s / sim s | scripts/bench_sil.py [-- --composed or --rt-priority 0] |
| control tick p50 / p99 | scripts/bench_controller.py |
| machine's floor: thread stalls, 100 Hz loop wake-up lateness | scripts/bench_platform.py |
| latency p50 / p99, real time | scripts/bench_latency.py [--rt-priority 20] [--composed] |
| recorder throughput without loss | scripts/bench_recorder.py |
| analysis time of a 300 s bag | scripts/bench_analysis.py |
| campaign throughput | balloon campaign --runs N --duration 300 |
| memory peak | max resident set size of every command above (getrusage of children) |

Prints the table and writes it as JSON (default ``bench/<UTC time>.json``) so that runs on the
same machine can be compared. Usage: ``scripts/bench.sh [--quick] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd: list[str], timeout: float = 1800) -> tuple[str, float, float]:
    """Run a command; return (stdout, wall seconds, peak RSS of that child in MB)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    # ru_maxrss of children is the max over all children so far: report it when it grew
    return proc.stdout, wall, (peak if peak > before else 0) / 1024.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (for a smoke check)")
    ap.add_argument("--out", help="JSON file (default bench/<UTC time>.json)")
    a = ap.parse_args()
    py = sys.executable
    tmp = Path(tempfile.mkdtemp(prefix="balloon_bench_"))
    sil_dur = 30 if a.quick else 120
    camp_runs = 4 if a.quick else 40
    rows: list[dict] = []
    peak = 0.0

    def row(name, value, unit, cmd, aim=""):
        rows.append({"figure": name, "value": value, "unit": unit, "aim": aim, "command": cmd})

    # 1. plant speed
    cmd = [py, "scripts/bench_plant.py", "--duration", "300", "--repeat", "1" if a.quick else "3"]
    out, _, mb = _run(cmd)
    peak = max(peak, mb)
    for label, key in (
        ("nonlinear", "nonlinear damper=False"),
        ("linear", "linear    damper=False"),
    ):
        m = re.search(re.escape(key) + r":\s+([\d.]+) x real time", out)
        aim = ">= 500x" if label == "nonlinear" else ">= 5000x"
        row(
            f"plant speed, {label} (no damper)",
            float(m.group(1)) if m else None,
            "x real time",
            " ".join(cmd[1:]),
            aim,
        )

    # 2. closed loop in process
    cmd = [
        "balloon",
        "simulate",
        "--scenario",
        "nominal",
        "--duration",
        "300",
        "--seed",
        "1",
        "--out",
        str(tmp / "sim"),
        "--json",
    ]
    out, wall, mb = _run(cmd)
    peak = max(peak, mb)
    met = json.loads(out[out.index("{") :])
    row(
        "in-process closed loop (plant+sensors+FSW), nominal",
        300.0 / met["wall_time_s"],
        "x real time",
        " ".join(cmd),
    )

    # 3. SIL real-time factor, and its CPU cost (much less sensitive to the machine's load):
    #    every node its own process, then plant, sensors and controller composed (chain_node)
    sil_layouts = (
        ("sil", [], f" (5 node processes incl. recorder, {sil_dur} s)", ", all processes"),
        (
            "silc",
            ["--", "--composed"],
            f", --composed (chain + arbiter + recorder, {sil_dur} s)",
            ", --composed, all processes",
        ),
        (
            "siln",
            ["--", "--rt-priority", "0"],
            f" (5 node processes, normal scheduler: --rt-priority 0, {sil_dur} s)",
            ", normal scheduler, all processes",
        ),
    )
    for name, extra, rtf_label, cpu_label in sil_layouts:
        js = tmp / f"{name}.json"
        cmd = [
            py,
            "scripts/bench_sil.py",
            "--scenario",
            "nominal",
            "--duration",
            str(sil_dur),
            "--out",
            str(tmp / name),
            "--json",
            str(js),
            *extra,
        ]
        _, _, mb = _run(cmd)
        peak = max(peak, mb)
        res = json.loads(js.read_text())
        row(
            f"SIL lock-step real-time factor{rtf_label}",
            res["rtf"],
            "x real time",
            " ".join(cmd[1:]),
            ">= 20x",
        )
        row(
            f"SIL lock-step CPU{cpu_label}",
            res["cpu_s_per_sim_s_total"],
            "CPU s / sim s",
            " ".join(cmd[1:]),
            "<= 0.1 (20x on 2 cores)",
        )
    bag = tmp / "sil" / "bag"

    # 4. control tick cost
    cmd = [
        py,
        "scripts/bench_controller.py",
        "--duration",
        "60" if a.quick else "120",
        "--repeat",
        "1" if a.quick else "3",
        "--json",
    ]
    out, _, mb = _run(cmd)
    peak = max(peak, mb)
    res = json.loads(out[out.index("{") :])
    row("control tick p50 (wall)", res["all_ticks_wall"]["p50_ms"], "ms", " ".join(cmd[1:]))
    row(
        "control tick p99 (wall)",
        res["all_ticks_wall"]["p99_ms"],
        "ms",
        " ".join(cmd[1:]),
        "< 1 ms",
    )
    row(
        "control tick p99 (CPU time)",
        res["all_ticks_cpu"]["p99_ms"],
        "ms",
        " ".join(cmd[1:]),
        "< 1 ms",
    )

    # 5a. what the machine allows any real-time loop (no ROS): the floor under the latency rows
    js = tmp / "platform.json"
    secs = "10" if a.quick else "20"
    cmd = [py, "scripts/bench_platform.py", "--duration", secs, "--json", str(js)]
    _run(cmd)
    res = json.loads(js.read_text())
    row(
        "machine: share of time a busy thread is stalled (no ROS)",
        100.0 * res["stalls"]["stalled_share"],
        "%",
        " ".join(cmd[1:]),
    )
    row(
        "machine: stalls > 2 ms of a busy thread",
        res["stalls"]["gaps_over_2ms"] / res["stalls"]["duration_s"],
        "per s",
        " ".join(cmd[1:]),
    )
    for key, label in (("lateness", ""), ("lateness_fifo", ", SCHED_FIFO")):
        if key in res:
            row(
                f"machine: wake-up lateness p99 of a bare 100 Hz loop{label}",
                res[key]["p99_ms"],
                "ms",
                " ".join(cmd[1:]),
                "< 2 ms, or the latency aim is out of reach here",
            )

    # 5. end-to-end latency, real time
    js = tmp / "latency.json"
    cmd = [
        py,
        "scripts/bench_latency.py",
        "--duration",
        "15" if a.quick else "60",
        "--json",
        str(js),
    ]
    # (extra arguments, label of the rows or "" for the plain run; only the plain run must
    # succeed: SCHED_FIFO needs CAP_SYS_NICE)
    latency_runs = (
        ([], ""),
        (["--rt-priority", "20"], ", control chain SCHED_FIFO"),
        (["--composed"], ", --composed"),
        (["--composed", "--rt-priority", "20"], ", --composed, SCHED_FIFO"),
    )
    for extra, label in latency_runs:
        cmdl = [*cmd, *extra]
        try:
            _, _, mb = _run(cmdl)
        except RuntimeError as exc:
            if not extra:
                raise
            print(f"bench: latency{label} skipped: {str(exc).splitlines()[0]}")
            continue
        peak = max(peak, mb)
        res = json.loads(js.read_text())
        for q in ("p50", "p99"):
            row(
                f"end-to-end control latency {q} (real time{label})",
                res[f"end_to_end_latency_ms_{q}"],
                "ms",
                " ".join(cmdl[1:]),
                "< 2 ms" if q == "p99" else "",
            )

    # 6. recorder throughput
    js = tmp / "recorder.json"
    cmd = [py, "scripts/bench_recorder.py", "--json", str(js)]
    _, _, mb = _run(cmd)
    peak = max(peak, mb)
    res = json.loads(js.read_text())
    value = res["recorder_msg_s_without_loss"]
    row(
        "recorder throughput without loss",
        value,
        "msg/s",
        " ".join(cmd[1:]),
        "> graph rate (~530 msg/s)",
    )

    # 7. analysis time of a 300 s bag
    js = tmp / "analysis.json"
    cmd = [py, "scripts/bench_analysis.py", "--duration", "300", "--json", str(js)]
    _, _, mb = _run(cmd)
    peak = max(peak, mb)
    res = json.loads(js.read_text())
    row(
        "analysis time, 300 s bag",
        res.get("analysis_s") or res.get("seconds"),
        "s",
        " ".join(cmd[1:]),
    )

    # 8. campaign throughput (runs end at their release, the campaign default; docs/campaigns.md)
    cmd = [
        "balloon",
        "campaign",
        "--runs",
        str(camp_runs),
        "--workers",
        "2",
        "--duration",
        "300",
        "--seed",
        "1",
        "--quiet",
        "--out",
        str(tmp / "campaign"),
    ]
    load0 = os.getloadavg()[0]
    _, wall, mb = _run(cmd)
    peak = max(peak, mb)
    rep = json.loads((tmp / "campaign" / "report.json").read_text())
    thr = rep.get("summary", {}).get("throughput", {})
    row(
        f"campaign throughput ({camp_runs} x 300 s, 2 workers; load {load0:.1f} at start, "
        f"{os.getloadavg()[0]:.1f} at end)",
        camp_runs / wall * 60.0,
        "runs/min",
        " ".join(cmd),
        ">= 100 runs/min",
    )
    cpu = thr.get("run_cpu_s_mean")
    row(
        "campaign CPU per run (mean, in the worker)",
        cpu,
        "s",
        "report.json throughput.run_cpu_s_mean of the run above",
        "<= 1.2 s (2 cores, 100 runs/min)",
    )
    row(
        "campaign throughput from CPU per run, 2 idle cores",
        120.0 / cpu if cpu else None,
        "runs/min",
        "2 x 60 / CPU per run (what the batch gives on 2 unloaded cores)",
        ">= 100 runs/min",
    )

    row("memory peak (largest single command)", peak, "MB RSS", "getrusage of the children")
    del bag

    width = max(len(r["figure"]) for r in rows)
    print(f"{'figure':{width}s}  {'value':>10s}  unit          aim")
    for r in rows:
        v = r["value"]
        vs = "n/a" if v is None else (f"{v:10.3f}" if abs(v) < 100 else f"{v:10.0f}")
        print(f"{r['figure']:{width}s}  {vs:>10s}  {r['unit']:12s}  {r['aim']}")
        print(f"{'':{width}s}    $ {r['command']}")
    doc = {
        "when": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {
            "nproc": os.cpu_count(),
            "platform": platform.platform(),
            "load_avg_at_end": os.getloadavg(),
        },
        "git": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT
        ).stdout.strip(),
        "quick": a.quick,
        "rows": rows,
    }
    out_path = (
        Path(a.out)
        if a.out
        else ROOT
        / "bench"
        / (datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ") + ".json")
    )
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"written to {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
