#!/usr/bin/env python3
"""End-to-end control latency of the graph in REAL-TIME mode (wall clock), p50 / p99.

Runs ``scripts/sil.sh --realtime`` on a private ROS domain and, in this process, a probe that
takes ``/plant/sensor_truth`` and ``/actuator/command`` with their DDS message info. For every
control tick t_k the latency is ``source_timestamp(command stamped t_k) - source_timestamp(sensor
truth stamped t_k)``: from the instant the plant published the truth of t_k (the sensors' input;
it is published just before the /plant/state of t_k), through the sensor nodes
and the controller (estimator, LQR, shaping), to the instant the command for t_k was written.
Both timestamps come from the same machine clock (CLOCK_REALTIME of the writers).

    . scripts/env.sh && python scripts/bench_latency.py [--duration 30] [--domain-id 97]
        [--rt-priority N] [--json FILE]

It also prints where the time goes: truth -> the sync of t_k of each sensor node, and the last
sync -> the command (the controller's barrier wait and tick).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="sim (= wall) seconds")
    ap.add_argument("--domain-id", type=int, default=97)
    ap.add_argument("--json", help="also write the result to this JSON file")
    ap.add_argument(
        "--lockstep",
        action="store_true",
        help="measure the same chain in a lock-stepped run (where a tick's wall time goes)",
    )
    ap.add_argument(
        "--rt-priority",
        type=int,
        help="run the control chain SCHED_FIFO at this priority (sil.sh --rt-priority)",
    )
    ap.add_argument(
        "--composed",
        action="store_true",
        help="plant, sensors and controller in one process (sil.sh --composed)",
    )
    a = ap.parse_args()

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from balloon_common import topics
    from balloon_common.qos import DATA_QOS
    from balloon_msgs.msg import ActuatorCommand, SensorSync, SensorTruth

    os.environ["ROS_DOMAIN_ID"] = str(a.domain_id)
    out = Path(tempfile.mkdtemp(prefix="bench_latency_")) / "run"
    truth_ns: dict[int, int] = {}
    cmd_ns: dict[int, int] = {}
    sync_ns: dict[str, dict[int, int]] = {}  # sensor node -> tick -> source time of its sync

    def key(stamp) -> int:
        return round((stamp.sec * 1_000_000_000 + stamp.nanosec) / 1e7)

    rclpy.init()
    node = rclpy.create_node("latency_probe")
    node.create_subscription(
        SensorTruth,
        topics.SENSOR_TRUTH,
        lambda m, info: truth_ns.__setitem__(key(m.header.stamp), info["source_timestamp"]),
        DATA_QOS,
    )
    node.create_subscription(
        ActuatorCommand,
        topics.ACTUATOR_COMMAND,
        lambda m, info: cmd_ns.__setitem__(key(m.header.stamp), info["source_timestamp"]),
        DATA_QOS,
    )
    node.create_subscription(
        SensorSync,
        topics.SENSOR_SYNC,
        lambda m, info: sync_ns.setdefault(m.node, {}).__setitem__(
            key(m.header.stamp), info["source_timestamp"]
        ),
        DATA_QOS,
    )
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    sil = subprocess.Popen(
        [
            str(ROOT / "scripts" / "sil.sh"),
            *([] if a.lockstep else ["--realtime"]),
            "--duration",
            str(a.duration),
            "--domain-id",
            str(a.domain_id),
            "--out",
            str(out),
            "--no-analysis",
            *(["--rt-priority", str(a.rt_priority)] if a.rt_priority else []),
            *(["--composed"] if a.composed else []),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        while sil.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.05)
    finally:
        if sil.poll() is None:
            os.killpg(sil.pid, signal.SIGINT)
            sil.wait(timeout=60)
        node.destroy_node()
        rclpy.try_shutdown()
    text = sil.stdout.read() if sil.stdout else ""
    if sil.returncode != 0:
        print(text, file=sys.stderr)
        print(f"bench_latency: the real-time SIL run failed ({sil.returncode})", file=sys.stderr)
        return 1
    common = sorted(set(truth_ns) & set(cmd_ns))
    lat_all = np.array([(cmd_ns[k] - truth_ns[k]) * 1e-6 for k in common])  # [ms]
    keep = lat_all > 0  # a command can only follow its truth; guards a clock step
    lat = lat_all[keep]
    res = {
        "end_to_end_latency_ms_p50": float(np.percentile(lat, 50)),
        "end_to_end_latency_ms_p99": float(np.percentile(lat, 99)),
        "end_to_end_latency_ms_max": float(lat.max()),
        "ticks": int(lat.size),
        "duration_s": a.duration,
        "load_average": os.getloadavg()[0],
        "rt_priority": a.rt_priority,
        "mode": "lock-step" if a.lockstep else "real time",
    }
    # where it goes: truth -> each sensor node's sync of t_k, last sync -> command
    stages = {}
    for name, d in sorted(sync_ns.items()):
        v = [(d[k] - truth_ns[k]) * 1e-6 for k in common if k in d]
        stages[f"truth -> {name} sync"] = v
    last = [
        max(d[k] for d in sync_ns.values() if k in d)
        for k in common
        if sync_ns and all(k in d for d in sync_ns.values())
    ]
    ks = [k for k in common if sync_ns and all(k in d for d in sync_ns.values())]
    stages["last sync -> command"] = [
        (cmd_ns[k] - s_) * 1e-6 for k, s_ in zip(ks, last, strict=True)
    ]
    if a.lockstep:  # the plant's part: command of t_k -> truth of t_k+1 (5 plant steps later)
        n = round(0.05 / 0.01)
        stages["command -> next tick's truth"] = [
            (truth_ns[k + n] - cmd_ns[k]) * 1e-6 for k in common if k + n in truth_ns
        ]
    # per tick (sim time of the tick, latency, each stage), to find what the tail belongs to
    res["per_tick"] = {
        "t_s": [k * 0.01 for k, ok in zip(common, keep, strict=True) if ok],
        "latency_ms": lat.tolist(),
        "stages_ms": {
            n: [((sync_ns[n][k] - truth_ns[k]) * 1e-6 if k in sync_ns[n] else None) for k in common]
            for n in sorted(sync_ns)
        },
    }
    res["stages_ms"] = {
        n: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))}
        for n, v in stages.items()
        if v
    }
    print(
        f"end-to-end control latency (real time, truth -> sensors -> controller -> command): "
        f"p50 {res['end_to_end_latency_ms_p50']:.2f} ms, p99 "
        f"{res['end_to_end_latency_ms_p99']:.2f} ms, max {res['end_to_end_latency_ms_max']:.2f}"
        f" ms over {lat.size} ticks"
    )
    for n, v in res["stages_ms"].items():
        print(f"  {n:28s} p50 {v['p50']:6.2f} ms, p99 {v['p99']:6.2f} ms")
    print(f"  load average {res['load_average']:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    time.sleep(0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
