#!/usr/bin/env python3
"""Per-tick cost of the flight software (estimator feed + estimate + controller + arbiter).

Records the sensor messages of an in-process nominal run (plant and sensors are NOT timed), then
replays them tick by tick into fresh cores and times each tick with perf_counter (wall) and
thread_time (CPU of this thread: robust to preemption on a shared machine). Prints p50,
p90, p99, max overall and for the ticks that carry a delayed star-tracker frame (buffer-and-replay).
Two feeds of the same inputs (same estimates, bit for bit): ``node`` = what the controller node
runs (``feed_canonical``, one ``add_gyro`` per IMU sample; the figure that flies) and ``runner``
= the in-process runner's ``Estimator.feed_block`` (one compiled program per tick).

    python scripts/bench_controller.py [--duration 120] [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for pkg in (
    "balloon_plant",
    "balloon_sensors",
    "balloon_controller",
    "balloon_tools",
    "balloon_common",
):
    sys.path.insert(0, str(ROOT / "src" / pkg))

import numpy as np  # noqa: E402


def record(duration: float, seed: int):
    """Messages delivered per control tick, with the actuator state, from a closed-loop run."""
    from balloon_tools import runner

    ticks = []
    orig = runner._feed_block

    def spy(est, gyro, encs, stars, t, act, gyro_var):
        rec = ((np.array(gyro[0]), np.array(gyro[1])), list(encs), list(stars), t, act, gyro_var)
        ticks.append(rec)
        orig(est, gyro, encs, stars, t, act, gyro_var)

    runner._feed_block = spy
    try:
        runner.run("nominal", duration=duration, seed=seed)
    finally:
        runner._feed_block = orig
    return ticks


def _node_feed(feed_canonical, feed_tuples, est, gyro, encs, stars, t, act, gyro_var) -> None:
    """The controller node's feed: the same tuples its message callbacks build."""
    var = None if gyro_var is None else np.asarray(gyro_var, float)
    imus = [(float(ts), i, w, var) for i, (ts, w) in enumerate(zip(gyro[0], gyro[1], strict=True))]
    encl, starl = feed_tuples(encs, stars)
    feed_canonical(est, imus, encl, starl, t, act.delta, act.delta_dot)


def bench(ticks, repeat: int, path: str = "node"):
    import dataclasses

    from balloon_controller.arbiter import Arbiter, WindowPredictor
    from balloon_controller.controller import Controller
    from balloon_controller.estimator import Estimator, feed_canonical
    from balloon_controller.lqr import design_lqr, reduce_model
    from balloon_controller.params import load_config
    from balloon_plant.model import linear_model
    from balloon_plant.params import load_plant_params
    from balloon_tools.runner import _feed_block, feed_tuples, load_scenario

    scn = load_scenario("nominal")
    params = dataclasses.replace(load_plant_params(), **scn.plant)
    lm = linear_model(params, True)
    A, B, E = lm.state_space(params.K_delta)
    models = {ax: reduce_model(A, B, E, lm.coords, ax) for ax in ("pitch", "roll")}
    gains = design_lqr(params, damper=True, model=lm)
    cfg = load_config()
    Acl = {ax: models[ax].A - models[ax].B @ gains.axes[ax].G for ax in models}
    ia = {ax: models[ax].index(models[ax].coords[2]) for ax in models}
    ir = {ax: models[ax].index(models[ax].coords[2] + "_dot") for ax in models}
    all_c, star_c, cpu_c, cpu_star = [], [], [], []
    for _ in range(repeat):
        est = Estimator(models, cfg.estimator)
        ctl = Controller(gains, cfg.controller, plant_params=params, damper=True)
        arb = Arbiter(cfg.arbiter, WindowPredictor(Acl, ia, ir, 0.05, 60.0))
        for gyro, encs, stars, t, act, gyro_var in ticks:
            c0 = time.perf_counter()
            p0 = time.thread_time()
            if path == "runner":
                _feed_block(est, gyro, encs, stars, t, act, gyro_var)
            else:
                _node_feed(feed_canonical, feed_tuples, est, gyro, encs, stars, t, act, gyro_var)
            e = est.estimate(t)
            cmd = ctl.tick(t, e, act.delta, act.delta_dot)
            est.set_command(t, cmd.u)
            arb.update(t, e, cmd.mode, cmd.reason)
            dt = (time.perf_counter() - c0) * 1e3
            dp = (time.thread_time() - p0) * 1e3
            all_c.append(dt)
            cpu_c.append(dp)
            if stars:
                star_c.append(dt)
                cpu_star.append(dp)

    def stats(a):
        a = np.array(a)
        return {
            "n": int(a.size),
            "p50_ms": float(np.percentile(a, 50)),
            "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()),
        }

    return {
        "all_ticks_wall": stats(all_c),
        "star_tracker_ticks_wall": stats(star_c),
        "all_ticks_cpu": stats(cpu_c),
        "star_tracker_ticks_cpu": stats(cpu_star),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    ticks = record(a.duration, a.seed)
    for path in ("node", "runner"):  # warm-up (numba cache load, imports)
        bench(ticks[:200], 1, path)
    res = bench(ticks, a.repeat, "node")
    res["runner_feed"] = bench(ticks, a.repeat, "runner")
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        for name, r in (("node feed", res), ("runner feed", res["runner_feed"])):
            print(f"== {name}")
            for k, st in r.items():
                if k == "runner_feed":
                    continue
                print(
                    f"{k:24s} n={st['n']:6d} p50 {st['p50_ms']:.3f} ms  p90 {st['p90_ms']:.3f} "
                    f"ms  p99 {st['p99_ms']:.3f} ms  max {st['max_ms']:.3f} ms"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
