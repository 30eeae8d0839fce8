"""balloon_controller.warmup: throwaway cores through synthetic ticks, the node's own untouched."""

from __future__ import annotations

import numpy as np
import pytest

from balloon_controller.controller import Controller
from balloon_controller.estimator import Estimator
from balloon_controller.node_common import design_or_load_gains
from balloon_controller.params import load_config
from balloon_controller.warmup import warm_up


@pytest.fixture(scope="module")
def design():
    cfg = load_config(None, {})
    params, gains, models, _ = design_or_load_gains(cfg, {"plant_params_file": "", "damper": True})
    return cfg, params, gains, models


def test_warm_up_runs_fresh_cores_and_reports_tick_times(design):
    cfg, params, gains, models = design
    made = []

    def make_est():
        made.append(Estimator(models, cfg.estimator))
        return made[-1]

    w = warm_up(
        make_est,
        lambda: Controller(gains, cfg.controller, plant_params=params, damper=True),
        0.01,
        0.05,
        seconds=2.0,
    )
    assert len(made) == 1
    est = made[0]
    # it flew 2 s: the throwaway estimator took 201 gyro samples and star frames (4 Hz, 0.1 s
    # latency: exposures 0 .. 1.75 s are in by 2 s), and at rest it estimates a level payload
    e = est.estimate(2.0)
    assert e.valid and all(np.all(np.isfinite(x)) for x in e.x.values())
    assert abs(e.tilt) < 1e-3 and abs(e.tilt_rate) < 1e-4
    assert w["total_s"] >= w["max_tick_s"] >= w["last_tick_s"] > 0.0
    assert w["first_tick_s"] <= w["max_tick_s"]


def test_warm_up_leaves_an_estimator_it_did_not_build_bit_identical(design):
    """The node's own estimator is not touched: two estimators fed the same inputs, one of them
    with a warm-up of other instances in between, stay bit-identical."""
    cfg, params, gains, models = design
    from balloon_controller.estimator import feed_canonical

    a, b = Estimator(models, cfg.estimator), Estimator(models, cfg.estimator)
    var = np.full(3, 1e-10)
    for k in range(10):
        t = 0.05 * k
        imus = [(t, k, np.array([1e-4, -2e-4, 0.0]), var)]
        for est in (a, b):
            feed_canonical(est, imus, [(t, np.array([1e-3, 0.0]), True, 1e-12)], [], t,
                           np.zeros(2), np.zeros(2))  # fmt: skip
        if k == 4:
            warm_up(
                lambda: Estimator(models, cfg.estimator),
                lambda: Controller(gains, cfg.controller, plant_params=params, damper=True),
                0.01,
                0.05,
                seconds=1.0,
            )
    ea, eb = a.estimate(0.45), b.estimate(0.45)
    for axis in ea.x:
        np.testing.assert_array_equal(ea.x[axis], eb.x[axis])
        np.testing.assert_array_equal(ea.P[axis], eb.P[axis])
    assert ea.tilt == eb.tilt and ea.bias == eb.bias


def test_warm_up_refuses_a_bad_schedule():
    with pytest.raises(ValueError, match="dt_plant <= dt_control"):
        warm_up(lambda: None, lambda: None, 0.05, 0.01)
