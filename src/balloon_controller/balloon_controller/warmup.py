"""Warm-up of the flight software's compiled code paths before a node declares itself READY.

The estimator calls numba-compiled kernels (``kf_kernels``). Their first call in a process
loads the machine code from numba's on-disk cache (or compiles it), which takes tens of
milliseconds per kernel: measured on this machine, the first
control tick took 8 ms and the first tick with a star-tracker frame 55-78 ms, against 0.3 and
0.5 ms afterwards. In a real-time run that is a late command, and the plant's command watchdog
(0.5 s) sees the controller stall at start-up and after a restart.

:func:`warm_up` flies throwaway copies of the cores (built by the caller's factories, so the
node's own estimator and controller are never touched) through a few seconds of synthetic,
noise-free inputs of a payload hanging at rest: IMU at the plant rate, encoder at the control
rate, delayed star-tracker frames, every path a nominal tick takes. No random generator is used;
the only lasting effect is the process-wide cache of compiled code. ROS-free.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from .estimator import feed_canonical

__all__ = ["warm_up"]


def warm_up(
    make_estimator: Callable[[], Any],
    make_controller: Callable[[], Any],
    dt_plant: float,
    dt_control: float,
    seconds: float = 3.0,
    star_period: float = 0.25,
    star_latency: float = 0.1,
) -> dict[str, float]:
    """Run fresh cores for ``seconds`` of synthetic sim time; returns wall times [s].

    ``{"total_s": ..., "first_tick_s": ..., "max_tick_s": ..., "last_tick_s": ...}``: the
    first and the largest tick show what the warm-up absorbed, the last one the steady cost.
    """
    if not (dt_plant > 0 and dt_control >= dt_plant and seconds >= dt_control):
        raise ValueError(
            f"warm_up: need 0 < dt_plant <= dt_control <= seconds, got dt_plant={dt_plant!r}, "
            f"dt_control={dt_control!r}, seconds={seconds!r}"
        )
    t_start = time.perf_counter()
    est = make_estimator()
    ctl = make_controller()
    n_ticks = round(seconds / dt_control)
    zero2 = np.zeros(2)
    gyro_var = np.full(3, 1e-10)
    star_cov = (np.eye(3) * 1e-10).ravel()
    level = np.array([0.0, 0.0, 0.0, 1.0])
    next_star = 0.0
    pending: list[tuple] = []  # (exposure, available, seq, q, cov, valid)
    durations = []
    step = 0
    for k in range(n_ticks + 1):
        t = k * dt_control
        imus = []
        while step * dt_plant <= t + 1e-9:
            ts = step * dt_plant
            imus.append((ts, step, np.zeros(3), gyro_var))
            if ts >= next_star - 1e-9:
                pending.append((ts, ts + star_latency, len(pending), level, star_cov, True))
                next_star += star_period
            step += 1
        stars = [m for m in pending if m[1] <= t + 1e-9]
        pending = [m for m in pending if m[1] > t + 1e-9]
        t0 = time.perf_counter()
        feed_canonical(est, imus, [(t, zero2, True, 1e-12)], stars, t, zero2, zero2)
        cmd = ctl.tick(t, est.estimate(t), zero2, zero2)
        est.set_command(t, cmd.u)
        durations.append(time.perf_counter() - t0)
        if not all(math.isfinite(float(v)) for v in cmd.u):
            raise RuntimeError(f"warm_up: the throwaway controller gave u = {cmd.u} at t = {t}")
    return {
        "total_s": time.perf_counter() - t_start,
        "first_tick_s": durations[0],
        "max_tick_s": max(durations),
        "last_tick_s": durations[-1],
    }
