"""Fault detection (docs/control.md, "Fault detection"): D1-D3 of docs/faults.md.

Closed-loop runs through the in-process runner on the fault engineer's scenario files
(``balloon_tools/scenarios/faults/``: nominal weather, no initial swing, earliest release 5 s, so
without a defence the arbiter would release inside every fault) plus a nominal run for false
alarms. Each case checks: detection with a reason naming the sensor, the arbiter INHIBITED with a
reason, no release inside the injected fault window (the schedule is the ground truth), and a
release after the fault only on a valid estimate, in CONTROL, one dwell after CONTROL resumed and
with the TRUE tilt/rate within the requirement. Plus unit tests of the arbiter's star freshness
and of the new parameters. Runtime ~40 s.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from balloon_controller import arbiter as arbiter_mod
from balloon_controller import estimator as estimator_mod
from balloon_controller.arbiter import STATE_INHIBITED, STATE_RELEASED, Arbiter
from balloon_controller.controller import MODE_CONTROL, MODE_SAFE
from balloon_controller.estimator import Estimate
from balloon_controller.params import SPEC, default_config_path, load_config, read_ros_params

balloon_tools = pytest.importorskip("balloon_tools")
from balloon_tools.runner import load_scenario, run  # noqa: E402

FAULTS = Path(balloon_tools.__file__).resolve().parent / "scenarios" / "faults"
CFG = load_config()
DWELL = CFG.arbiter.dwell_s
TILT_MAX = math.radians(CFG.arbiter.tilt_max_deg)
RATE_MAX = math.radians(CFG.arbiter.tilt_rate_max_deg_s)

# campaign run 6 of `balloon campaign --runs 16 --duration 300 --seed 1` (model error + swing)
SWING_SEED = 48844420
GLITCH = "kind=bias_jump axis=1 value=2e-3 t_start=10 t_end=10.2"

# case -> (scenario, sensor overrides, duration [s], fault windows [(t0, t1)])
CASES = {
    "reference": ("base", {}, 8.0, []),
    "d1_star_outage_late": (
        "star-outage-30s",
        {"star_tracker.outage_windows_s": [4.0, 34.0]},
        8.0,
        [(4.0, 34.0)],
    ),
    "d2_gyro_bias_jump": ("gyro-bias-jump", {}, 30.0, [(4.0, 24.0)]),
    "d3_encoder_stuck": ("encoder-stuck", {}, 40.0, [(4.0, 24.0)]),
    "nominal": ("nominal", {}, 90.0, []),
    "swing": ("model-error-swing", {}, 30.0, []),
    "swing_plain_nis": ("model-error-swing", {}, 5.0, []),
    "swing_glitch": ("model-error-swing", {"encoder.faults": GLITCH}, 30.0, [(10.0, 10.2)]),
    "encoder_bias_step": (
        "base",
        {"encoder.faults": "kind=bias_jump axis=1 value=1e-3 t_start=4 t_end=24"},
        30.0,
        [(4.0, 24.0)],
    ),
}
SEEDS = {"swing": SWING_SEED, "swing_plain_nis": SWING_SEED, "swing_glitch": SWING_SEED}
FSW = {
    "swing_plain_nis": {
        "estimator.nis_encoder_model_rel": 0.0,
        "estimator.payload_accel_sigma": 0.0,
    }
}


@dataclasses.dataclass
class Run:
    m: dict
    d: dict
    ticks: list  # (t, est_valid, est_reason, arbiter state, arbiter reason)
    fault_log: list  # estimator (t, "set"/"clear", reason)


@functools.cache
def _run(case: str) -> Run:
    stem, over, duration, _ = CASES[case]
    scn = load_scenario(stem if stem == "nominal" else str(FAULTS / f"{stem}.yaml"))
    if over:
        scn = dataclasses.replace(scn, sensors={**scn.sensors, **over})
    if case in FSW:
        scn = dataclasses.replace(scn, flight_software={**scn.flight_software, **FSW[case]})
    ticks, ests = [], []
    orig_update, orig_init = Arbiter.update, estimator_mod.Estimator.__init__

    def update(self, t, est, mode, reason="", predict=True):
        st, rel = orig_update(self, t, est, mode, reason, predict)
        ticks.append((t, est.valid, est.reason, st.state, st.reason))
        return st, rel

    def init(self, *a, **k):
        orig_init(self, *a, **k)
        ests.append(self)

    arbiter_mod.Arbiter.update = update
    estimator_mod.Estimator.__init__ = init
    try:
        with tempfile.TemporaryDirectory() as out:
            m = run(scn, duration=duration, seed=SEEDS.get(case, 1), out=out)
            d = dict(np.load(Path(out) / "timeseries.npz"))
    finally:
        arbiter_mod.Arbiter.update = orig_update
        estimator_mod.Estimator.__init__ = orig_init
    return Run(m, d, ticks, ests[0].fault_log)


def _safe(r: Run):
    return [(t, why) for t, mm, why in r.m["controller_transitions"] if mm == MODE_SAFE]


def _assert_release_only_on_good_data(r: Run, windows) -> None:
    """No release inside a fault window; a release is on a valid estimate, in CONTROL, one dwell
    after CONTROL (re)started, the true tilt/rate within the requirement, issued once."""
    rel = r.m["release_time_s"]
    states = r.d["arb_state"]
    if rel is None:
        assert not np.any(states == STATE_RELEASED)
        return
    for t0, t1 in windows:
        assert not t0 <= rel < t1, f"released at {rel} s inside the fault [{t0}, {t1})"
    i = int(np.argmin(np.abs(r.d["t"] - rel)))
    assert r.d["est_valid"][i] == 1 and r.d["mode"][i] == MODE_CONTROL
    last_control = max(
        t for t, mm, _ in r.m["controller_transitions"] if mm == MODE_CONTROL and t <= rel
    )
    assert rel - last_control >= DWELL - 1e-9
    assert r.m["release_true_meets_requirement"]
    assert np.count_nonzero(np.diff((states == STATE_RELEASED).astype(int)) == 1) <= 1


# ----------------------------------------------------------------------------- no false alarm
def test_reference_unchanged_no_fault_flags():
    """Fault base without a fault: release at exactly 5.0 s as before, no monitor fired."""
    r = _run("reference")
    assert r.m["release_time_s"] == pytest.approx(5.0)
    assert [mm for _, mm, _ in r.m["controller_transitions"]] == [MODE_CONTROL]
    assert r.fault_log == []


def test_nominal_no_false_alarm():
    """Nominal (3 deg initial pitch, seed 1, 90 s): the monitors never fire, the estimate stays
    valid after start-up, the star-freshness check never inhibits (max star age 0.30 s)."""
    r = _run("nominal")
    assert [mm for _, mm, _ in r.m["controller_transitions"]] == [MODE_CONTROL]
    assert r.fault_log == []
    t = r.d["t"]
    assert np.all(r.d["est_valid"][t >= 0.1] == 1)
    assert not any("star tracker not fresh" in why for tt, _v, _r, _s, why in r.ticks if tt >= 0.5)


# ----------------------------------------------------------------------------- D1
def test_d1_star_outage_inhibits_release_before_the_star_timeout():
    """Outage (invalid frames) from 4.0 s: the last valid exposure is 3.75 s; the arbiter is
    INHIBITED from the tick the newest valid frame is older than max_star_age_s (0.5 s), i.e.
    4.30 s, naming the star tracker, although the controller keeps CONTROL on the gyros until
    the estimator's 2 s star timeout (SAFE at 5.8 s, unchanged). No release."""
    r = _run("d1_star_outage_late")
    assert r.m["release_time_s"] is None
    inh = [(t, why) for t, _v, _r, st, why in r.ticks if st == STATE_INHIBITED and t >= 4.0]
    assert inh and inh[0][0] == pytest.approx(4.30)
    assert "star tracker not fresh for release" in inh[0][1]
    t = r.d["t"]
    assert np.all(r.d["arb_state"][t >= 4.3] == STATE_INHIBITED)
    # the controller is unchanged: CONTROL on gyros until the 2 s star timeout
    assert np.all(r.d["mode"][(t >= 4.0) & (t < 5.8)] == MODE_CONTROL)
    t_safe, why = _safe(r)[0]
    assert t_safe == pytest.approx(5.8) and "star stale" in why
    _assert_release_only_on_good_data(r, CASES["d1_star_outage_late"][3])


def test_d1_star_freshness_unit():
    arb = Arbiter(CFG.arbiter)

    def est(t, age, perfect=False):
        return Estimate(
            t=t,
            names={},
            x={},
            P={},
            bias={},
            tilt=1e-4,
            tilt_sigma=1e-5,
            tilt_rate=1e-5,
            tilt_rate_sigma=1e-6,
            valid=True,
            reason="",
            perfect_measurement=perfect,
            ages={"star": age} if age is not None else {},
        )

    st, _ = arb.update(0.0, est(0.0, 0.3), MODE_CONTROL)
    assert st.inputs_ok
    for age in (0.55, math.inf, None):
        st, _ = arb.update(0.05, est(0.05, age), MODE_CONTROL)
        assert st.state == STATE_INHIBITED and "star tracker not fresh" in st.reason
        assert arb.window_start is None  # dwell reset
    # perfect measurement has no sensors: no star age needed
    st, _ = arb.update(0.1, est(0.1, None, perfect=True), MODE_CONTROL)
    assert st.inputs_ok


def test_d1_arbiter_node_carries_the_star_age():
    """SIL: the arbiter node rebuilds est.ages from /controller/status (star_tracker_age)."""
    pytest.importorskip("rclpy")
    from balloon_controller.arbiter_node import estimate_from_msg
    from balloon_msgs.msg import ControllerStatus, EstimatorState

    s = ControllerStatus()
    s.star_tracker_age, s.imu_age, s.encoder_age = 0.35, 0.01, 0.0
    e = estimate_from_msg(EstimatorState(), 1.0, {}, s)
    assert e.ages == {"star": 0.35, "imu": 0.01, "encoder": 0.0}


# ----------------------------------------------------------------------------- D2
def test_d2_gyro_bias_jump_detected_and_held_invalid():
    """+3e-3 rad/s on the pitch gyro on [4, 24) s: the payload rate follows the gyro, so the
    payload angle drifts against the tether and the encoder innovation monitor fires first
    (4.05 s, SAFE); the star innovation monitor fires on the first frame after the jump
    (exposure 4.25 s, naming the gyro), the bias reset re-estimates the bias within ~1 s, and
    the out-of-family check
    (|b| > gyro_bias_max) keeps the estimate invalid, naming the gyro, until the bias is back.
    No release inside the fault; the release after it meets the requirement."""
    r = _run("d2_gyro_bias_jump")
    t, valid = r.d["t"], r.d["est_valid"]
    t_safe, why = _safe(r)[0]
    assert 4.0 < t_safe <= 4.5
    assert "innovation inconsistent on pitch" in why
    star = [tt for tt, what, w in r.fault_log if what == "set" and "star tracker innovation" in w]
    assert star and 4.25 - 1e-9 <= star[0] <= 4.35 + 1e-9
    assert any("gyro bias jump" in w for _tt, _what, w in r.fault_log)
    # invalid from the detection on, but for the ticks between the encoder window's clearing
    # and the delivery of that star frame (its latency: before 4.35 s); the controller stays in
    # SAFE through them, so the arbiter is inhibited (below)
    gap = (t >= t_safe) & (t < 24.0) & (valid == 1)
    assert np.all((t[gap] >= star[0] - 1e-9) & (t[gap] < 4.35 + 1e-9))
    assert np.all(r.d["mode"][(t >= t_safe) & (t < 24.0)] != MODE_CONTROL)
    reasons = [rr for tt, _v, rr, _s, _w in r.ticks if 6.0 <= tt < 24.0]
    assert all("pitch gyro bias estimate" in rr and "out of family" in rr for rr in reasons)
    assert np.all(r.d["arb_state"][(t >= t_safe) & (t < 24.0)] == STATE_INHIBITED)
    # the reset made the filter re-converge: rate error small within ~1.5 s of the detection
    rerr = np.degrees(np.abs(r.d["rate_est"] - r.d["rate_true"]))
    assert rerr[(t > 6.0) & (t < 24.0)].max() < 0.01
    # the step back at 24 s is detected as well; validity returns afterwards
    assert any(
        tt >= 24.0 and what == "set" and "star tracker innovation" in why
        for tt, what, why in r.fault_log
    )
    assert np.any(valid[t > 25.0] == 1)
    _assert_release_only_on_good_data(r, CASES["d2_gyro_bias_jump"][3])


# ----------------------------------------------------------------------------- D3
def test_d3_encoder_stuck_detected_and_rejected():
    """Counts frozen on [4, 24) s: detected after encoder_stuck_samples (16 = 0.8 s) identical
    readings while the payload moved > 3 LSB; the readings are rejected, the estimate invalid
    ("encoder stuck ..."), SAFE, arbiter INHIBITED until the counts move again at 24 s."""
    r = _run("d3_encoder_stuck")
    t, valid = r.d["t"], r.d["est_valid"]
    t_safe, why = _safe(r)[0]
    assert 4.0 < t_safe <= 4.85 and "encoder stuck" in why
    assert np.all(valid[(t >= t_safe) & (t < 24.0)] == 0)
    assert np.all(r.d["arb_state"][(t >= t_safe) & (t < 24.0)] == STATE_INHIBITED)
    assert [w for _t, w, why in r.fault_log if "encoder stuck" in why] == ["set", "clear"]
    clear = next(tt for tt, w, why in r.fault_log if w == "clear")
    assert clear == pytest.approx(24.0, abs=0.06)
    _assert_release_only_on_good_data(r, CASES["d3_encoder_stuck"][3])
    assert r.m["release_time_s"] is not None and r.m["release_time_s"] >= 24.0 + 2 * DWELL


# ----------------------------------------------------------------------------- parameters
@pytest.mark.parametrize(
    "name,bad",
    [
        ("arbiter.max_star_age_s", -0.1),
        ("estimator.nis_window", 0),
        ("estimator.nis_star_threshold", 0.5),
        ("estimator.nis_encoder_threshold", 0.0),
        ("estimator.nis_bias_reset_sigma", 2.0),
        ("estimator.gyro_bias_max", 0.0),
        ("estimator.encoder_stuck_samples", 1),
        ("estimator.encoder_stuck_motion_lsb", 0.1),
        ("estimator.nis_encoder_model_rel", -0.1),
        ("estimator.nis_encoder_model_rel", 11.0),
        ("estimator.nis_model_hold_s", -1.0),
        ("estimator.encoder_period_s", 0.0),
        ("estimator.max_future_stamp_s", 2.0),
    ],
)
def test_fdir_parameters_validated(name, bad):
    """Refused with the name, the value and the valid range in the message."""
    lo, hi = SPEC[name][2]
    with pytest.raises(ValueError, match=name.replace(".", r"\.")) as exc:
        load_config(overrides={name: bad})
    assert repr(bad) in str(exc.value) and f"valid range [{lo}, {hi}]" in str(exc.value)


def test_new_fdir_parameters_in_the_config_file():
    """The controller's YAML file carries every new parameter with its default."""
    flat = read_ros_params(default_config_path())
    for name in (
        "estimator.nis_encoder_model_rel",
        "estimator.nis_model_hold_s",
        "estimator.encoder_period_s",
        "estimator.max_future_stamp_s",
    ):
        assert flat[name] == SPEC[name][0], name


# ----------------------------------------------------------------------------- model error
def test_model_error_swing_no_false_alarm():
    """Campaign run 6 (plant +-10 % off the model, -2.8 deg initial pitch swing): the robust
    encoder test never fires and the controller stays in CONTROL (before: false alarm at 1.15 s,
    SAFE for the rest of the flight)."""
    r = _run("swing")
    assert [mm for _, mm, _ in r.m["controller_transitions"]] == [MODE_CONTROL]
    assert r.fault_log == []
    assert np.all(r.d["est_valid"][r.d["t"] >= 0.2] == 1)


def test_model_error_swing_plain_nis_false_alarm():
    """The same flight with the model-error term switched off (nis_encoder_model_rel 0, the plain
    test) on a filter that follows its model for the payload rate (payload_accel_sigma 0): the
    innovation monitors fire during the initial swing although no sensor is faulty (the gyro
    one first: that filter's rate is off the gyro in most samples)."""
    r = _run("swing_plain_nis")
    safe = _safe(r)
    assert safe and safe[0][0] < 2.0 and "innovation inconsistent" in safe[0][1]


def test_transient_alarm_recovers_while_still_swinging():
    """Recovery path: a 0.2 s encoder glitch (2e-3 rad on pitch) during the model-error swing
    is detected at once (SAFE naming the encoder innovation); the glitch also pulls the payload
    angle estimate (its rate follows the gyro, not the model), so the star monitor fires too and
    clears 1.3 s after the glitch ends; CONTROL resumes safe_exit_healthy_s (2 s) after the last
    invalid tick,
    while the payload still swings by more than the drop limit (re-entry does not wait for the
    swing to decay); the arbiter is INHIBITED from the detection to the resume and needs its
    full dwell after it."""
    r = _run("swing_glitch")
    t, d = r.d["t"], r.d
    t_safe, why = _safe(r)[0]
    assert 10.0 <= t_safe <= 10.1 and "encoder innovation inconsistent on pitch" in why
    resumed = [tt for tt, mm, _ in r.m["controller_transitions"] if mm == MODE_CONTROL]
    assert len(resumed) == 2
    t_res = resumed[1]
    last_bad = float(t[(d["est_valid"] == 0) & (t > 1.0)].max())
    assert t_res - (last_bad + 0.05) == pytest.approx(CFG.controller.safe_exit_healthy_s)
    assert t_res < 10.2 + 1.5 + CFG.controller.safe_exit_healthy_s + 0.05
    i_res = int(np.argmin(np.abs(t - t_res)))
    assert np.degrees(d["tilt_true"][i_res]) > CFG.arbiter.tilt_max_deg
    assert np.all(d["arb_state"][(t >= t_safe) & (t < t_res)] == STATE_INHIBITED)
    assert not np.any(d["arb_state"][t < t_res + DWELL] == STATE_RELEASED)
    _assert_release_only_on_good_data(r, CASES["swing_glitch"][3])


def test_encoder_bias_step_is_detected():
    """A 1e-3 rad encoder step (fault base, calm): the innovation monitor fires on the first
    reading (SAFE at 4.0 s naming the encoder innovation) and again when it ends at 24 s."""
    r = _run("encoder_bias_step")
    safe = _safe(r)
    assert safe[0][0] == pytest.approx(4.0) and "encoder innovation inconsistent" in safe[0][1]
    assert any(abs(tt - 24.0) < 0.06 for tt, _ in safe)


@pytest.mark.xfail(
    strict=True,
    reason="D8 (docs/faults.md): a persistent encoder step is absorbed by the filter in 0.25 s "
    "(the tether angle estimate takes it), the alarm clears, CONTROL resumes at 6.25 s and the "
    "arbiter releases at 9.60 s inside the fault (true state within spec; the paper's law: 8.25 s)",
)
def test_encoder_bias_step_no_release_inside_fault():
    r = _run("encoder_bias_step")
    _assert_release_only_on_good_data(r, CASES["encoder_bias_step"][3])


def test_encoder_model_error_term_unit():
    """v_model = (eps a_peak T^2 / 2)^2: zero at rest, the peak of |A x| held for hold_s, the
    sample interval capped at the nominal period, off with eps = 0."""
    from balloon_controller.fdir import EncoderModelError
    from balloon_controller.lqr import reduce_model
    from balloon_plant.model import linear_model
    from balloon_plant.params import load_plant_params

    pp = load_plant_params()
    lm = linear_model(pp, True)
    A, B, E = lm.state_space(pp.K_delta)
    rm = reduce_model(A, B, E, lm.coords, "pitch")
    me = EncoderModelError(rm, 0.2, 1.0, 0.05)
    x0 = np.zeros(rm.n + 1)
    assert me.variance(0.0, x0) == 0.0
    x = x0.copy()
    x[rm.index("theta_P")] = math.radians(3.0)
    a = abs(float(me.row @ x[: rm.n]))
    assert a > 0.1  # a 3 deg libration: ~0.4 rad/s^2 relative acceleration
    v = me.variance(0.05, x)
    assert v == pytest.approx((0.2 * a * 0.05**2 / 2) ** 2)
    assert me.variance(0.5, x0) == pytest.approx(v)  # held
    assert me.variance(1.2, x0) == 0.0  # released after hold_s
    assert me.variance(3.2, x) == pytest.approx(v)  # long gap: interval capped at the period
    assert EncoderModelError(rm, 0.0, 1.0, 0.05).variance(0.0, x) == 0.0


def test_chi2_threshold_and_false_alarm_rate():
    """The default window threshold 60 over 4 readings: < 1e-6 false alarms per flight hour for a
    consistent filter (20 Hz, 2 axes); a per-test probability of 1e-9 needs 47.9."""
    from balloon_controller.fdir import chi2_threshold, false_alarms_per_hour

    assert false_alarms_per_hour(CFG.estimator.nis_encoder_threshold, 4, 20.0) < 1e-6
    assert 47.0 < chi2_threshold(1e-9, 4) < 49.0
