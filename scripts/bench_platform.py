#!/usr/bin/env python3
"""What the machine itself allows a real-time loop: the floor under every latency figure.

No ROS, no DDS, no project code: two plain loops in this process.

* **Stalls of a running thread**: a busy loop reads the monotonic clock back to back for
  ``--duration`` seconds; every gap longer than 0.5 ms is time the thread did not run
  although it never blocked (the host took the vCPU away, or the kernel ran something
  else). Printed: the number of gaps over 1 ms and over 2 ms, the stalled share of the
  wall time and the longest gap; plus the ``steal`` time the kernel accounted for its vCPUs
  meanwhile (``/proc/stat``; a hypervisor that does not report steal shows 0).
* **Wake-up lateness of a 100 Hz loop**: sleep until each 10 ms grid point, record how late
  the loop woke (p50 / p90 / p99 / max and the share later than 2 ms), under the normal
  scheduler and, if the process may (CAP_SYS_NICE), under SCHED_FIFO priority 20 as
  ``scripts/sil.sh --rt-priority 20`` runs the control chain.

A control chain that has to answer within 2 ms at the 99th percentile (issue 6) cannot do
better than the machine's own 99th percentile of wake-up lateness: when more than 1 % of the
wake-ups of an empty loop are over 2 ms late, the aim is out of reach of any software on that
machine. Run it on an otherwise idle machine, and quote the load average with it.

    python scripts/bench_platform.py [--duration 20] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _steal_s() -> float | None:
    """Steal time of all CPUs so far [s], or None where /proc/stat has no such column."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def stalls(duration: float) -> dict:
    """Gaps > 0.5 ms between back-to-back clock reads of a busy loop."""
    steal0 = _steal_s()
    gaps = []
    t_end = time.monotonic() + duration
    last = time.monotonic()
    while last < t_end:
        now = time.monotonic()
        if now - last > 5e-4:
            gaps.append(now - last)
        last = now
    steal1 = _steal_s()
    g = np.asarray(gaps) * 1e3
    return {
        "duration_s": duration,
        "gaps_over_1ms": int(np.sum(g > 1.0)),
        "gaps_over_2ms": int(np.sum(g > 2.0)),
        "stalled_share": float(g.sum() / 1e3 / duration),
        "max_gap_ms": float(g.max()) if g.size else 0.0,
        "steal_s_all_cpus": None if steal0 is None else round(steal1 - steal0, 3),
    }


def lateness(duration: float, period: float = 0.01) -> dict:
    """Wake-up lateness of a loop that sleeps until each grid point."""
    late = []
    t0 = time.monotonic() + 0.05
    for k in range(1, round(duration / period) + 1):
        target = t0 + k * period
        while (now := time.monotonic()) < target:
            time.sleep(target - now)
        late.append(time.monotonic() - target)
    a = np.asarray(late) * 1e3
    return {
        "period_s": period,
        "wakeups": int(a.size),
        "p50_ms": float(np.percentile(a, 50)),
        "p90_ms": float(np.percentile(a, 90)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "share_over_2ms": float(np.mean(a > 2.0)),
    }


def _fifo(priority: int) -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, OSError, AttributeError):
        return False


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per measurement")
    ap.add_argument("--json", help="also write the result to this JSON file")
    a = ap.parse_args()
    res: dict = {"load_before": os.getloadavg()[0]}
    res["stalls"] = stalls(a.duration)
    res["lateness"] = lateness(a.duration)
    if _fifo(20):
        res["lateness_fifo"] = lateness(a.duration)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    res["load_after"] = os.getloadavg()[0]
    s = res["stalls"]
    print(
        f"load average before {res['load_before']:.2f}, after {res['load_after']:.2f}\n"
        f"busy thread, {s['duration_s']:g} s: {s['gaps_over_1ms']} stalls > 1 ms, "
        f"{s['gaps_over_2ms']} > 2 ms, stalled {100 * s['stalled_share']:.2f} % of the time, "
        f"longest {s['max_gap_ms']:.1f} ms; steal accounted: {s['steal_s_all_cpus']} s"
    )
    for key, label in (("lateness", "normal"), ("lateness_fifo", "SCHED_FIFO 20")):
        if key in res:
            w = res[key]
            print(
                f"100 Hz loop wake-up lateness ({label}): p50 {w['p50_ms']:.3f} ms, p90 "
                f"{w['p90_ms']:.3f} ms, p99 {w['p99_ms']:.2f} ms, max {w['max_ms']:.1f} ms; "
                f"{100 * w['share_over_2ms']:.2f} % over 2 ms"
            )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
