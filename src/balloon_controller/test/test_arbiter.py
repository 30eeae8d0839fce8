"""Arbiter: releases exactly once, only after the dwell, never on stale/safe/NaN data."""

import math

import numpy as np
import pytest

from balloon_controller.arbiter import (
    STATE_IN_WINDOW,
    STATE_INHIBITED,
    STATE_RELEASED,
    STATE_WAITING,
    Arbiter,
)
from balloon_controller.controller import MODE_CONTROL, MODE_SAFE
from balloon_controller.estimator import Estimate
from balloon_controller.params import load_config

AP = load_config().arbiter
DT = 0.05


def _est(t, tilt_deg=0.1, rate_deg=0.01, sigma_deg=0.01, valid=True, reason=""):
    return Estimate(
        t=t,
        names={},
        x={},
        P={},
        bias={},
        tilt=math.radians(tilt_deg),
        tilt_sigma=math.radians(sigma_deg),
        tilt_rate=math.radians(rate_deg),
        tilt_rate_sigma=math.radians(sigma_deg / 10),
        valid=valid,
        reason=reason,
        perfect_measurement=False,
        ages={"star": 0.2},
    )


def test_release_once_after_dwell():
    arb = Arbiter(AP)
    releases = []
    t = 0.0
    for _ in range(int(10 / DT)):
        st, rel = arb.update(t, _est(t), MODE_CONTROL)
        if rel:
            releases.append(rel)
        t += DT
    assert len(releases) == 1
    assert releases[0].t >= AP.dwell_s - 1e-9
    assert releases[0].t == pytest.approx(np.round(AP.dwell_s / DT) * DT)
    assert st.state == STATE_RELEASED and st.released and "latched" in st.reason
    assert any("release:" in r for _, r in arb.decisions)


def test_margin_for_uncertainty_blocks_release():
    arb = Arbiter(AP)
    for k in range(200):
        # 0.4 deg + 3 * 0.05 deg = 0.55 deg > 0.5 deg: not met with margin
        st, rel = arb.update(k * DT, _est(k * DT, tilt_deg=0.4, sigma_deg=0.05), MODE_CONTROL)
        assert rel is None and st.state == STATE_WAITING and not st.tilt_ok
        assert st.tilt_margin < 0 and "tilt margin" in st.reason


def test_never_on_stale_safe_or_nan_and_dwell_restarts():
    import dataclasses

    # the dwell alone (the consistency hold-off after a bad tick: the next test)
    arb = Arbiter(dataclasses.replace(AP, consistency_holdoff_s=0.0))
    t = 0.0
    bad_inputs = [
        (lambda t: _est(t, valid=False, reason="star tracker stale"), MODE_CONTROL, "stale"),
        (lambda t: _est(t), MODE_SAFE, "SAFE"),
        (lambda t: _est(t, tilt_deg=float("nan")), MODE_CONTROL, "NaN"),
        (lambda t: _est(t - 1.0), MODE_CONTROL, "stale"),
        (lambda t: None, MODE_CONTROL, "no estimate"),
    ]
    for make, mode, word in bad_inputs:
        # almost the full dwell of good data, then one bad tick: the dwell must restart
        for _ in range(int(AP.dwell_s / DT) - 1):
            st, rel = arb.update(t, _est(t), MODE_CONTROL)
            assert rel is None
            t += DT
        assert st.state == STATE_IN_WINDOW
        for _ in range(int(5 / DT)):
            st, rel = arb.update(t, make(t), mode, "star stale")
            assert rel is None and st.state == STATE_INHIBITED and word in st.reason
            assert not st.inputs_ok
            t += DT
    assert arb.released is None


def test_consistency_holdoff_after_an_inhibited_tick():
    """One bad tick (an innovation alarm: estimate invalid) after good data: no release for
    consistency_holdoff_s after it even though the window holds, with the dwell running
    alongside; the start-up before the first valid estimate starts no hold-off."""
    arb = Arbiter(AP)
    t = 0.0
    for _ in range(3):  # start-up: no estimate yet
        st, rel = arb.update(t, None, MODE_CONTROL)
        t += DT
    t_first = t
    for _ in range(int(AP.dwell_s / DT) - 5):
        st, rel = arb.update(t, _est(t), MODE_CONTROL)
        assert rel is None
        t += DT
    t_bad = t
    st, rel = arb.update(t, _est(t, valid=False, reason="encoder innovation"), MODE_CONTROL)
    assert st.state == STATE_INHIBITED and rel is None
    t += DT
    released = None
    while t < t_bad + AP.consistency_holdoff_s + 1.0:
        st, rel = arb.update(t, _est(t), MODE_CONTROL)
        if rel is not None:
            released = rel
            break
        assert st.state == STATE_IN_WINDOW and "hold-off" in st.reason
        t += DT
    assert released is not None
    assert released.t == pytest.approx(t_bad + AP.consistency_holdoff_s)
    assert released.t > t_bad + DT + AP.dwell_s  # later than the dwell alone would allow
    # without the bad tick the dwell alone sets the release
    arb = Arbiter(AP)
    for k in range(int(10 / DT)):
        st, rel = arb.update(t_first + k * DT, _est(t_first + k * DT), MODE_CONTROL)
        if rel:
            assert rel.t == pytest.approx(t_first + round(AP.dwell_s / DT) * DT)
            break
    assert rel is not None


def test_status_rate_is_steady():
    arb = Arbiter(AP)
    due = [k * DT for k in range(200) if arb.status_due(k * DT)]
    assert np.allclose(np.diff(due), 1.0 / AP.status_rate_hz)


def test_rate_allowance_holds_the_estimate_further_below_the_limit():
    """``arbiter.tilt_rate_allowance_deg_s``: an estimated rate of 0.08 deg/s with a sigma of
    0.001 deg/s is released on without allowance (0.08 + 0.003 < 0.1) and never with a 0.02 deg/s
    allowance (0.083 > 0.08); the margin reports the allowance, the limit stays the
    requirement, the release reason names it."""
    import dataclasses

    def fly(p):
        arb = Arbiter(p)
        for k in range(int(10 / DT)):
            st, rel = arb.update(k * DT, _est(k * DT, rate_deg=0.08), MODE_CONTROL)
            if rel:
                return st, rel
        return st, None

    st, rel = fly(dataclasses.replace(AP, tilt_rate_allowance_deg_s=0.0))
    assert rel is not None and "allowance" not in rel.reason
    st, rel = fly(dataclasses.replace(AP, tilt_rate_allowance_deg_s=0.02))
    assert rel is None and st.state == STATE_WAITING
    assert math.degrees(st.tilt_rate_limit) == pytest.approx(0.1)
    assert math.degrees(st.tilt_rate_margin) == pytest.approx(0.1 - 0.02 - 0.083, abs=1e-12)
    st, rel = fly(dataclasses.replace(AP, tilt_rate_allowance_deg_s=0.01))
    assert rel is not None and "0.01 deg/s rate allowance" in rel.reason
