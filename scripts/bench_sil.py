#!/usr/bin/env python3
"""Lock-stepped SIL speed with attribution: real-time factor and CPU seconds per sim second of
every node process.

Runs ``scripts/sil.sh --no-analysis`` (nominal scenario by default) and samples, with psutil, the
CPU time (user + system) of each node process between the plant's READY line (first step) and
its DONE line. CPU-seconds per sim second is much less sensitive to the load of the machine than
the wall-clock real-time factor; the load average is printed with both. With ``--counts`` it also
prints, from the bag's ``recorder_stats.json``, the messages per 50 ms control tick per topic
(every message is delivered once to each of its subscribers).

    . scripts/env.sh && python scripts/bench_sil.py [--duration 60] [--json FILE] [--out DIR]
        [-- EXTRA sil.sh ARGS]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
_NODE = re.compile(r"__node:=(\w+)")
_PLANT_READY = re.compile(r"READY: (lock-step|real-time) run")


def _node_procs(root: psutil.Process) -> dict[str, psutil.Process]:
    out = {}
    for p in root.children(recursive=True):
        try:
            cmd = " ".join(p.cmdline())
        except psutil.Error:
            continue
        m = _NODE.search(cmd)
        if m is None and "chain_node" in cmd and "--plant-params" in cmd:
            out["chain"] = p  # scripts/sil.sh --composed: plant, sensors, controller
        if m:
            out[m.group(1)] = p
    return out


def _cpu(p: psutil.Process) -> tuple[float, float, int, int] | None:
    """(CPU seconds of the whole process, of its main (Python) thread, the main thread's
    voluntary and involuntary context switches: a voluntary one is a wait)."""
    try:
        t = p.cpu_times()
        main = next((th for th in p.threads() if th.id == p.pid), None)
        status = Path(f"/proc/{p.pid}/task/{p.pid}/status").read_text()
    except (psutil.Error, OSError):
        return None
    sw = dict(line.split(":\t") for line in status.splitlines() if "ctxt_switches" in line)
    return (
        t.user + t.system,
        (main.user_time + main.system_time) if main else 0.0,
        int(sw.get("voluntary_ctxt_switches", 0)),
        int(sw.get("nonvoluntary_ctxt_switches", 0)),
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="sim seconds")
    ap.add_argument("--scenario", default="nominal")
    ap.add_argument("--json", help="also write the result to this JSON file")
    ap.add_argument("--keep", action="store_true", help="keep the run directory")
    ap.add_argument("--out", help="run directory (default: a new temporary one); implies --keep")
    ap.add_argument("extra", nargs="*", help="more sil.sh arguments (after --)")
    a = ap.parse_args()
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="bench_sil_")) / "run"
    a.keep = a.keep or bool(a.out)
    load0 = os.getloadavg()
    cmd = [
        str(ROOT / "scripts" / "sil.sh"),
        "--scenario",
        a.scenario,
        "--duration",
        str(a.duration),
        "--out",
        str(out),
        "--no-analysis",
        *a.extra,
    ]
    sil = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    root = psutil.Process(sil.pid)
    plant_log = out / "logs" / "plant.log"
    start: dict[str, tuple[float, float]] = {}
    last: dict[str, tuple[float, float]] = {}
    procs: dict[str, psutil.Process] = {}
    flying = False
    t_fly = 0.0
    while sil.poll() is None:
        procs.update(_node_procs(root))
        text = plant_log.read_text() if plant_log.exists() else ""
        # the plant's own READY (a composed chain's log has the other nodes' too)
        if not flying and _PLANT_READY.search(text):
            flying = True
            t_fly = time.monotonic()
            start = {n: c for n, p in procs.items() if (c := _cpu(p)) is not None}
        if flying:
            if "DONE" in text:
                break
            for n, p in procs.items():
                c = _cpu(p)
                if c is not None:
                    last[n] = c
        time.sleep(0.1)
    t_done = time.monotonic()
    for n, p in procs.items():  # the DONE sample (plant still alive for its 0.3 s drain)
        c = _cpu(p)
        if c is not None:
            last[n] = c
    text_out, _ = sil.communicate()
    if sil.returncode != 0:
        print(text_out, file=sys.stderr)
        print(f"bench_sil: sil.sh failed ({sil.returncode})", file=sys.stderr)
        return 1
    m = re.search(r"DONE: ([\d.]+) s of sim time in ([\d.]+) s wall \(([\d.]+)x\)", text_out)
    sim, wall, rtf = (float(m.group(i)) for i in (1, 2, 3)) if m else (a.duration, 0.0, 0.0)
    cpu = {n: (last[n][0] - start[n][0]) / sim for n in sorted(last) if n in start}
    cpu_main = {n: (last[n][1] - start[n][1]) / sim for n in sorted(last) if n in start}
    ticks = sim / 0.05
    switches = {
        n: ((last[n][2] - start[n][2]) / ticks, (last[n][3] - start[n][3]) / ticks)
        for n in sorted(last)
        if n in start
    }
    res = {
        "scenario": a.scenario,
        "sim_s": sim,
        "wall_s": wall,
        "rtf": rtf,
        "sampled_flight_wall_s": t_done - t_fly,
        "cpu_s_per_sim_s": cpu,
        "cpu_s_per_sim_s_total": sum(cpu.values()),
        "cpu_s_per_sim_s_main_thread": cpu_main,
        "main_thread_switches_per_tick": switches,
        "load_before": load0,
        "load_after": os.getloadavg(),
    }
    # the plant's waits for the nodes outside the loop (lock-step pacing)
    m = re.search(r"lock-step pacing: waited for (.*)", plant_log.read_text())
    res["pacing"] = m.group(1).strip() if m else None
    stats = out / "bag" / "recorder_stats.json"
    if stats.exists():
        counts = json.loads(stats.read_text())["counts"]
        res["messages_per_tick"] = {k: v / ticks for k, v in counts.items()}
    print(f"SIL {a.scenario} {sim:.0f} s sim in {wall:.1f} s wall: {rtf:.1f}x real time")
    print(f"load average before {load0[0]:.2f}, after {res['load_after'][0]:.2f}")
    print(
        "CPU seconds per sim second (process / its main Python thread);"
        " main thread's context switches per tick (voluntary = waits / involuntary = preempted):"
    )
    for n, v in cpu.items():
        vol, invol = switches[n]
        print(f"  {n:14s} {v:6.3f} / {cpu_main[n]:6.3f}    {vol:6.2f} / {invol:5.2f}")
    print(f"  {'total':14s} {res['cpu_s_per_sim_s_total']:6.3f}  (2 cores: RTF <= 2 / total)")
    if res["pacing"]:
        print(f"the plant waited (lock-step pacing) for {res['pacing']}")
    if "messages_per_tick" in res:
        print("messages recorded per 50 ms tick:")
        for k, v in res["messages_per_tick"].items():
            print(f"  {k:24s} {v:6.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    if a.keep:
        print(f"run directory: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
