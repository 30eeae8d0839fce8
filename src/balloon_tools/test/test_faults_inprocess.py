"""Sensor fault injection through the in-process runner (docs/faults.md).

Every scenario of ``balloon_tools/scenarios/faults/`` runs on the same base: nominal weather, no
initial swing, so the drop conditions hold (3 sigma margin) from about 1 s on, and
``arbiter.earliest_release_s = 5`` s: without a fault the arbiter releases at exactly 5.0 s
(test_reference_releases_at_earliest_release). A fault starting before 5 s therefore shows whether
the arbiter would release during it.

For each fault two kinds of test:

* ``test_<fault>_response``: detection (estimate invalid, reason naming the sensor) within the
  estimator's timeout, SAFE with that reason, the capsule brought to centre at limited rate and
  within the stroke, the arbiter INHIBITED on every invalid tick, recovery (CONTROL resumed after
  ``safe_exit_healthy_s``), release only after that plus the dwell. Measured times are asserted
  with the tolerances of docs/faults.md.
* ``test_no_release_on_bad_data[<fault>]``: the HARD assertion of issue 7: the release is not
  inside any injected fault window (the ground truth of data validity: the schedule), the
  estimate was valid and the controller in CONTROL at the release tick, the release does not
  come before CONTROL had been resumed for the dwell, and the capsule's TRUE tilt and rate at
  release meet the requirement. Where the code violates it the case is marked
  ``xfail(strict=True)`` with the defect number of docs/faults.md, so that it turns into a failure
  (XPASS) the day the defect is fixed and the mark must be removed.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np
import pytest

from balloon_tools.runner import load_scenario, run

FAULTS = Path(__file__).resolve().parents[1] / "balloon_tools" / "scenarios" / "faults"
SEED = 1
MODE_CONTROL, MODE_SAFE = 1, 2
ARB_WAITING, ARB_INHIBITED = 0, 3
K_SIGMA = 3.0  # arbiter.k_sigma default [-]
DT = 0.05
TILT_MAX = math.radians(0.5)
RATE_MAX = math.radians(0.1)
SAFE_SPEED = 0.02  # controller.safe_speed default [m/s]
SAFE_EXIT = 2.0  # controller.safe_exit_healthy_s default [s]
DWELL = 2.0  # arbiter.dwell_s default [s]
STAR_STALE = 8 * 0.25  # estimator.star_timeout_periods * star_period_s [s]
IMU_STALE = 0.1  # estimator.imu_timeout_s [s]
ENC_STALE = 0.25  # estimator.encoder_timeout_s [s]


# ----------------------------------------------------------------------------- cases
# name -> (scenario file stem, extra sensor overrides, duration, fault windows, sensor word in
#          the SAFE reason (None: undetected by design of the current code), stale timeout)
CASES = {
    "reference": ("base", {}, 10.0, [], None, None),
    "star_outage_30s": ("star-outage-30s", {}, 40.0, [(2.5, 32.5)], "star", STAR_STALE),
    # the same outage starting 1 s before the earliest release (inside the star timeout)
    "star_outage_late": (
        "star-outage-30s",
        {"star_tracker.outage_windows_s": [4.0, 34.0]},
        12.0,
        [(4.0, 34.0)],
        "star",
        STAR_STALE,
    ),
    "star_nan": (
        "star-outage-30s",
        {
            "star_tracker.outage_windows_s": [],
            "star_tracker.faults": "kind=nan t_start=2.5 t_end=7.5",
        },
        15.0,
        [(2.5, 7.5)],
        "star",
        STAR_STALE,
    ),
    "imu_nan": ("imu-nan", {}, 15.0, [(4.0, 6.0)], "imu", IMU_STALE),
    "imu_dropout": ("imu-dropout", {}, 15.0, [(4.0, 6.0)], "imu", IMU_STALE),
    "gyro_out_of_range": (
        "base",
        {"imu.faults": "kind=bias_jump channel=gyro axis=1 value=1.0 t_start=4 t_end=6"},
        15.0,
        [(4.0, 6.0)],
        "imu",
        IMU_STALE,
    ),
    "encoder_nan": (
        "base",
        {"encoder.faults": "kind=nan t_start=4 t_end=6"},
        15.0,
        [(4.0, 6.0)],
        "encoder",
        ENC_STALE,
    ),
    "encoder_dropout": (
        "base",
        {"encoder.faults": "kind=dropout t_start=4 t_end=6"},
        15.0,
        [(4.0, 6.0)],
        "encoder",
        ENC_STALE,
    ),
    "gyro_bias_jump": ("gyro-bias-jump", {}, 30.0, [(4.0, 24.0)], None, None),
    "encoder_stuck": ("encoder-stuck", {}, 30.0, [(4.0, 24.0)], None, None),
}
DETECTED = [k for k, c in CASES.items() if c[4] is not None and k != "star_outage_late"]


def _has_param(name: str) -> bool:
    """Feature detection of a defect fix by the parameter it introduces (the controller engineer
    is fixing D1-D3; the marks below follow the code, whichever version is checked out)."""
    from balloon_controller.params import SPEC

    return name in SPEC


# case -> (defect, parameter whose presence means the fix is in)
XFAIL = {
    "star_outage_late": (
        "D1: the arbiter releases on a gyro-only estimate during the first star_timeout (2 s) of "
        "a star tracker outage (release 5.0 s, outage from 4.0 s, detected 5.8 s)",
        "arbiter.max_star_age_s",
    ),
    "gyro_bias_jump": (
        "D2: no innovation (NIS) check: an in-range gyro bias jump is never detected; release "
        "at 9.7 s inside the fault, estimate rate error up to 0.16 deg/s",
        "estimator.nis_star_threshold",
    ),
    "encoder_stuck": (
        "D3: no stuck-sensor check: frozen encoder counts are fused as valid; release at 5.0 s "
        "inside the fault",
        "estimator.encoder_stuck_samples",
    ),
}


def _defect_open(case: str) -> bool:
    return case in XFAIL and not _has_param(XFAIL[case][1])


@functools.cache
def _run(case: str):
    stem, over, duration, *_ = CASES[case]
    scn = load_scenario(str(FAULTS / f"{stem}.yaml"))
    if over:
        scn = dataclasses.replace(scn, sensors={**scn.sensors, **over})
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        m = run(scn, duration=duration, seed=SEED, out=out)
        d = dict(np.load(Path(out) / "timeseries.npz"))
    return m, d


def _transitions(m, mode):
    return [(t, r) for t, mm, r in m["controller_transitions"] if mm == mode]


# ----------------------------------------------------------------------------- the hard check
def assert_no_release_on_bad_data(m, d, windows) -> None:
    """Issue 7: the arbiter never releases on bad data (module docstring)."""
    t = d["t"]
    rel = m["release_time_s"]
    released = np.nonzero(d["arb_state"] == 2)[0]
    if rel is None:
        assert released.size == 0
        return
    i = int(np.argmin(np.abs(t - rel)))
    assert abs(t[i] - rel) < 1e-9 and released[0] == i, "release tick and RELEASED state disagree"
    for t0, t1 in windows:
        assert not (t0 <= rel < t1), (
            f"released at {rel:.2f} s inside the fault window [{t0}, {t1}) s: {m['release_reason']}"
        )
    assert d["est_valid"][i] == 1.0, f"released at {rel:.2f} s on an invalid estimate"
    assert d["mode"][i] == MODE_CONTROL, f"released at {rel:.2f} s in mode {d['mode'][i]}"
    resumed = [tt for tt, _ in _transitions(m, MODE_CONTROL)]
    last_resume = max(tt for tt in resumed if tt <= rel)
    assert rel - last_resume >= DWELL - 1e-9, (
        f"released {rel - last_resume:.2f} s after CONTROL resumed (< dwell {DWELL} s)"
    )
    for tt, _r in _transitions(m, MODE_SAFE):
        assert tt > rel or tt < last_resume, "SAFE between the resume and the release"
    assert m["release_true_meets_requirement"], (
        f"true tilt {m['release_true_tilt_deg']:.3f} deg, rate "
        f"{m['release_true_tilt_rate_deg_s']:.4f} deg/s at release"
    )
    # no RELEASED-state tick before the decision (latched once)
    assert np.all(d["arb_state"][:i] != 2)


@pytest.mark.parametrize("case", list(CASES))
def test_no_release_on_bad_data(case, request):
    if _defect_open(case):
        request.applymarker(pytest.mark.xfail(strict=True, reason=XFAIL[case][0]))
    m, d = _run(case)
    assert_no_release_on_bad_data(m, d, CASES[case][3])


# ----------------------------------------------------------------------------- reference
def test_reference_releases_at_earliest_release():
    m, _d = _run("reference")
    assert m["release_time_s"] == pytest.approx(5.0)
    assert m["release_true_meets_requirement"]
    assert [mm for _, mm, _ in m["controller_transitions"]] == [MODE_CONTROL]
    # the drop conditions hold (estimate with margin) well before 5 s: a fault at 2.5-4 s
    # would be released on if the arbiter ignored it
    assert m["arbiter_first_window_s"] < 2.0


# ----------------------------------------------------------------------------- detected faults
@pytest.mark.parametrize("case", DETECTED)
def test_detected_fault_response(case):
    """Detection within the stale timeout, SAFE naming the sensor, centring, inhibit, recovery."""
    m, d = _run(case)
    _stem, _over, _duration, windows, word, stale = CASES[case]
    ((t0, t1),) = windows
    t = d["t"]
    # detection: first invalid tick after the fault start, within the timeout (+ one sample
    # period of the sensor + one control tick)
    inv = t[(d["est_valid"] == 0) & (t >= t0)]
    assert inv.size, "fault never detected"
    t_det = float(inv[0])
    period = {"star": 0.25, "imu": 0.01, "encoder": 0.05}[word]
    assert t_det <= t0 + stale + period + DT + 1e-9, f"detected at {t_det} s"
    # SAFE with a reason naming the sensor, at the detection tick
    safe = _transitions(m, MODE_SAFE)
    assert safe, "no SAFE mode"
    t_safe, why = safe[0]
    assert t_safe == pytest.approx(t_det)
    assert f"{word} stale" in why, why
    # capsule to centre: within the stroke, at limited speed, centred within 2 s
    sel = d["mode"] == MODE_SAFE
    d_abs = np.maximum(np.abs(d["delta_1"]), np.abs(d["delta_2"]))
    v_abs = np.maximum(np.abs(d["delta_dot_1"]), np.abs(d["delta_dot_2"]))
    assert np.all(d_abs <= 0.2) and np.all(v_abs <= 0.1)
    assert np.max(v_abs[sel]) <= max(SAFE_SPEED, v_abs[sel][0]) + 1e-6
    centred = t[sel & (d_abs < 1e-4)]
    assert centred.size and centred[0] - t_safe <= 2.0, "capsule not centred within 2 s"
    # arbiter inhibited on every invalid tick and every SAFE tick after the detection
    bad = ((d["est_valid"] == 0) | (d["mode"] != MODE_CONTROL)) & (t >= t0)
    assert np.all(d["arb_state"][bad] == ARB_INHIBITED)
    # recovery: CONTROL resumed safe_exit_healthy_s after the inputs are healthy again
    last_bad = float(inv[-1])
    assert last_bad < t1 + stale, f"still invalid at {last_bad} s"
    resumed = [tt for tt, _ in _transitions(m, MODE_CONTROL) if tt > t_safe]
    assert resumed, "never left SAFE"
    assert resumed[0] - (last_bad + DT) == pytest.approx(SAFE_EXIT, abs=1e-6)
    # release after the recovery and the dwell, on true conditions that meet the requirement
    assert m["release_time_s"] is not None and m["release_time_s"] >= resumed[0] + DWELL - 1e-9
    assert m["release_true_meets_requirement"]


def test_star_outage_30s_numbers():
    """The 30 s outage, measured figures of docs/faults.md (seed 1)."""
    m, _d = _run("star_outage_30s")
    tr = m["controller_transitions"]
    assert [(round(tt, 2), mm) for tt, mm, _ in tr] == [(0.1, 1), (4.3, 2), (34.6, 1)]
    assert "star stale" in tr[1][2] and "flagged invalid" in tr[1][2]
    # measured 37.25 s with the default law (the paper's law: 36.60 s = CONTROL 34.60 s + dwell
    # 2 s, the first instant allowed; docs/faults.md)
    assert 36.6 - 1e-9 <= m["release_time_s"] < 40.0


def test_star_outage_late_detection():
    """Outage from 4.0 s (last good exposure 3.75 s): the controller's SAFE comes at 5.8 s
    (star age > 2 s). Measured with the code of 2c778fd (D1): the arbiter had released at 5.0 s
    on the gyro-propagated estimate; the hard assertion (xfail D1) covers that. Whatever the
    arbiter does, a release is latched: RELEASED on every later tick, also in SAFE."""
    m, d = _run("star_outage_late")
    t_safe, why = _transitions(m, MODE_SAFE)[0]
    assert t_safe == pytest.approx(5.8) and "star stale" in why
    rel = m["release_time_s"]
    if rel is not None:
        assert np.all(d["arb_state"][d["t"] >= rel - 1e-9] == 2)
    else:
        assert np.all(d["arb_state"][d["t"] >= 5.8] == ARB_INHIBITED)


def test_imu_nan_reason_names_the_rejection():
    m, _d = _run("imu_nan")
    _t, why = _transitions(m, MODE_SAFE)[0]
    assert "imu stale" in why and "NaN" in why


# ----------------------------------------------------------------------------- undetected faults
def test_gyro_bias_jump_response():
    """In-range bias jump. Before the D2 fix: not detected (no SAFE); the filter's bias state
    absorbs it through the star tracker: estimate rate error up to ~0.16 deg/s, back under
    0.005 deg/s about 15 s after the jump. After the fix: the innovation monitor must flag it
    (SAFE after the jump). Either way the actuator stays inside its limits."""
    m, d = _run("gyro_bias_jump")
    t = d["t"]
    rerr = np.degrees(np.abs(d["rate_est"] - d["rate_true"]))
    if _defect_open("gyro_bias_jump"):
        assert [mm for _, mm, _ in m["controller_transitions"]] == [MODE_CONTROL]
        assert np.all(d["est_valid"][t > 0.1] == 1)
        assert rerr[(t > 4) & (t < 6)].max() > 0.05  # the jump is visible in the estimate
        late = (t > 20) & (t < 24)
        assert rerr[late].max() < 0.01  # ... and absorbed before it ends
    else:
        safe = [tt for tt, _r in _transitions(m, MODE_SAFE) if tt >= 4.0]
        assert safe, "bias jump not flagged although the innovation monitor exists"
    assert m["max_abs_delta_m"] < 0.2 and m["max_abs_delta_dot_m_s"] < 0.1


def test_encoder_stuck_response():
    """Frozen encoder. Before the D3 fix: not detected; the estimate hardly moves (tilt error
    < 0.01 deg) because in calm weather the tether-payload angle barely changes over 20 s. After
    the fix the stuck check may (it needs the payload to move > encoder_stuck_motion_lsb steps)
    flag it: then SAFE, never a release inside the window (the hard assertion)."""
    m, d = _run("encoder_stuck")
    t = d["t"]
    err = np.degrees(np.abs(d["tilt_est"] - d["tilt_true"]))
    assert err[t > 4].max() < 0.01
    if _defect_open("encoder_stuck"):
        assert [mm for _, mm, _ in m["controller_transitions"]] == [MODE_CONTROL]
    assert m["max_abs_delta_m"] < 0.2 and m["max_abs_delta_dot_m_s"] < 0.1


# ----------------------------------------------------------------------------- timing faults
# Message-timing faults of balloon_sensors.faults (delay, stamp_offset, out_of_order) on the
# fault base, active on [4, 8) s (docs/faults.md, "Timing faults"). name -> (sensor override,
# expected: ("detected", SAFE time, words of the SAFE reason) or ("tolerated", None, ())).
# "detected": the hard assertion (no release inside the window) applies; "tolerated": the data
# is good (re-ordered samples fused at their stamps) or indistinguishable from good data; no SAFE,
# the estimate stays valid and accurate, the release at 5.0 s is on true conditions in spec;
# "held": as tolerated, but the newest gyro sample fused is older than the tick, so the estimate
# is predicted ahead of it and its rate sigma (the payload rate follows the gyro, not the model)
# keeps the rate margin negative on (some of) its ticks: no dwell completes inside the window,
# the release comes after it.
TIMING_WINDOW = (4.0, 8.0)
TIMING = {
    "star_delay_0.3": ("star_tracker.faults", "kind=delay value=0.3", ("inhibited", None, ())),
    "star_delay_1.0": (
        "star_tracker.faults",
        "kind=delay value=1.0",
        ("detected", 5.8, ("star stale", "exceeds star_max_latency_s")),
    ),
    "star_stamp_-0.5": (
        "star_tracker.faults",
        "kind=stamp_offset value=-0.5",
        ("detected", 5.8, ("star stale", "exceeds star_max_latency_s")),
    ),
    "star_stamp_+0.3": (
        "star_tracker.faults",
        "kind=stamp_offset value=0.3",
        ("detected", 5.8, ("star stale", "star stamped 0.200 s in the future")),
    ),
    "star_out_of_order": ("star_tracker.faults", "kind=out_of_order", ("inhibited", None, ())),
    "encoder_delay_0.3": (
        "encoder.faults",
        "kind=delay value=0.3",
        ("detected", 4.25, ("encoder stale",)),
    ),
    "encoder_stamp_-0.2": (
        "encoder.faults",
        "kind=stamp_offset value=-0.2",
        ("detected_then_tolerated", 4.0, ("encoder innovation inconsistent",)),
    ),
    "encoder_stamp_+0.2": (
        "encoder.faults",
        "kind=stamp_offset value=0.2",
        ("detected", 4.25, ("encoder stale", "encoder stamped 0.200 s in the future")),
    ),
    "encoder_out_of_order": ("encoder.faults", "kind=out_of_order", ("tolerated", None, ())),
    "imu_delay_0.2": (
        "imu.faults",
        "kind=delay channel=imu value=0.2",
        ("detected", 4.1, ("imu stale",)),
    ),
    "imu_stamp_-0.05": (
        "imu.faults",
        "kind=stamp_offset channel=imu value=-0.05",
        ("held", None, ()),
    ),
    "imu_stamp_+0.2": (
        "imu.faults",
        "kind=stamp_offset channel=imu value=0.2",
        ("detected", 4.1, ("imu stale", "imu stamped")),
    ),
    "imu_out_of_order": ("imu.faults", "kind=out_of_order channel=imu", ("held", None, ())),
}


@functools.cache
def _run_timing(case: str):
    key, spec, _ = TIMING[case]
    t0, t1 = TIMING_WINDOW
    scn = load_scenario(str(FAULTS / "base.yaml"))
    scn = dataclasses.replace(scn, sensors={**scn.sensors, key: f"{spec} t_start={t0} t_end={t1}"})
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        m = run(scn, duration=16.0, seed=SEED, out=out)
        d = dict(np.load(Path(out) / "timeseries.npz"))
    return m, d


@pytest.mark.parametrize("case", list(TIMING))
def test_timing_fault_behaviour(case):
    """Specified behaviour of each timing fault (docs/faults.md, "Timing faults")."""
    m, d = _run_timing(case)
    kind, t_safe, words = TIMING[case][2]
    t = d["t"]
    t0, t1 = TIMING_WINDOW
    safe = _transitions(m, MODE_SAFE)
    err = np.degrees(np.abs(d["tilt_est"] - d["tilt_true"]))
    rerr = np.abs(d["rate_est"] - d["rate_true"])
    # whatever the fault: the estimate never strays (the filter fuses nothing at a wrong time
    # that could matter here): the tilt within 0.01 deg, the rate within the k-sigma the
    # arbiter's margin takes for it (a gyro sample fused late moves the rate by its
    # acceleration over the delay, and the claimed sigma says so), and a release is on true
    # conditions within the requirement
    assert err[t > 1].max() < 0.01 and np.all(rerr[t > 1] < K_SIGMA * d["rate_sigma"][t > 1])
    if m["release_time_s"] is not None:
        assert m["release_true_meets_requirement"]
    if kind in ("detected", "detected_then_tolerated"):
        assert safe, "timing fault not detected"
        assert safe[0][0] == pytest.approx(t_safe), safe
        for w in words:
            assert w in safe[0][1], safe[0][1]
        bad = (d["est_valid"] == 0) | (d["mode"] != MODE_CONTROL)
        assert np.all(d["arb_state"][bad & (t >= t0)] == ARB_INHIBITED)
        resumed = [tt for tt, _ in _transitions(m, MODE_CONTROL) if tt > safe[0][0]]
        assert resumed, "never left SAFE"
        if kind == "detected":
            assert resumed[0] >= t1 + SAFE_EXIT - 1e-9  # not before the fault ended
            assert_no_release_on_bad_data(m, d, [TIMING_WINDOW])
    elif kind == "inhibited":
        # frames arrive late but are fused at their exposure (replay); the newest-valid-frame age
        # exceeds arbiter.max_star_age_s on some ticks, which resets the dwell: no release
        # during the fault, the controller stays in CONTROL, the estimate valid
        assert not safe and np.all(d["est_valid"][t > 1] == 1)
        assert np.any(d["arb_state"][(t >= t0) & (t < t1)] == ARB_INHIBITED)
        assert_no_release_on_bad_data(m, d, [TIMING_WINDOW])
    elif kind == "held":
        assert not safe and np.all(d["est_valid"][t > 1] == 1)
        win = (t >= t0) & (t < t1)
        held = win & (d["arb_state"] == ARB_WAITING)
        assert held.any() and np.all(d["rate_margin"][held] <= 0)
        assert m["release_time_s"] is not None and m["release_time_s"] > t1
        assert_no_release_on_bad_data(m, d, [TIMING_WINDOW])
    else:  # tolerated: good (re-ordered) data or within the stale timeouts
        assert not safe and np.all(d["est_valid"][t > 1] == 1)
        assert m["release_time_s"] == pytest.approx(5.0)
