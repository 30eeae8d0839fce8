"""LQR: closed forms, verification that catches bad solves, reduction, gains files."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import _model, gains, reduced_models

from balloon_controller.lqr import (
    LqrError,
    closed_loop_full,
    load_gains,
    lqr_stabilizable,
    lqr_verified,
    reduce_model,
    save_gains,
)


@pytest.mark.parametrize(
    "a,b,q,r",
    [(0.0, 1.0, 4.0, 1.0), (1.0, 2.0, 3.0, 0.5), (-2.0, 0.5, 10.0, 2.0), (3.0, 1.0, 1.0, 1.0)],
)
def test_scalar_lqr_closed_form(a, b, q, r):
    # a S + S a - S b^2 S / r + q = 0  ->  S = r (a + sqrt(a^2 + b^2 q / r)) / b^2
    S = r * (a + math.sqrt(a * a + b * b * q / r)) / (b * b)
    res = lqr_verified([[a]], [[b]], [[q]], [[r]])
    np.testing.assert_allclose(res.S, [[S]], rtol=1e-12)
    np.testing.assert_allclose(res.G, [[b * S / r]], rtol=1e-12)
    if a == 0.0:
        np.testing.assert_allclose(res.S, [[math.sqrt(q * r)]], rtol=1e-12)  # S = sqrt(QR)
    assert res.eig_cl[0].real == pytest.approx(-math.sqrt(a * a + b * b * q / r))


def test_double_integrator_closed_form():
    res = lqr_verified([[0, 1], [0, 0]], [[0], [1]], np.eye(2), [[1]])
    np.testing.assert_allclose(res.G, [[1.0, math.sqrt(3.0)]], rtol=1e-12)
    np.testing.assert_allclose(res.S, [[math.sqrt(3), 1], [1, math.sqrt(3)]], rtol=1e-12)


def test_bad_solve_is_caught_uncontrollable_undamped_mode():
    # undamped oscillator not reached by the input, weighted in Q: no stabilizing solution
    A = np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0.0]])
    B = np.array([[0], [0], [0], [1.0]])
    with pytest.raises(LqrError):
        lqr_verified(A, B, np.eye(4), [[1.0]])
    # the split design leaves the oscillator alone and controls the rest
    res = lqr_stabilizable(A, B, np.eye(4), [[1.0]])
    assert res.n_controllable == 2
    np.testing.assert_allclose(sorted(abs(res.eig_uncontrollable.imag)), [1, 1], rtol=1e-9)


def test_lhp_check_catches_uncontrollable_unstable_mode():
    A = np.diag([0.5, -1.0])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(LqrError):
        lqr_verified(A, B, np.eye(2), [[1.0]])
    with pytest.raises(LqrError, match="not stabilizable"):
        lqr_stabilizable(A, B, np.eye(2), [[1.0]])


def test_plant_reduction_keeps_axis_and_balloon_angle(damper):
    p, lm = _model(damper)
    A, B, E = lm.state_space(p.K_delta)
    for ax, first in (("pitch", "theta"), ("roll", "phi")):
        rm = reduce_model(A, B, E, lm.coords, ax)
        assert rm.notes == ()
        assert rm.state_names[:3] == (f"{first}_B", f"{first}_T", f"{first}_P")
        assert rm.n == (10 if damper else 8)
        # exactness: every reduced mode is a mode of the full model
        full = np.linalg.eigvals(A)
        for z in np.linalg.eigvals(rm.A):
            assert np.min(np.abs(full - z)) < 1e-7 * max(1.0, abs(z))
    # a linear drag on X_I_dot would make X_I_dot feed the angles: it is kept, with a note
    A2 = A.copy()
    n = lm.n
    A2[n + lm.coords.index("theta_P"), n + 0] = 0.3
    rm2 = reduce_model(A2, B, E, lm.coords, "pitch")
    assert "X_I_dot" in rm2.state_names and any("X_I_dot" in s for s in rm2.notes)


def test_design_verified_on_reduced_and_full_model(damper):
    p, lm = _model(damper)
    g = gains(damper)
    A, B, _E = lm.state_space(p.K_delta)
    for _ax, ag in g.axes.items():
        assert ag.residual < 1e-8
        assert np.max(ag.eig_cl.real) < 0
    Acl = closed_loop_full(A, B, g.axes)
    eig = np.linalg.eigvals(Acl)
    # only the rigid (X, Y, yaw) and the uncontrolled bob (Z) modes may lie on the axis
    assert np.max(eig.real) < 1e-9
    on_axis = np.sum(np.abs(eig.real) < 1e-12)
    assert on_axis <= 10


def test_gains_roundtrip_and_mismatch_refused(tmp_path, plant_params):
    g = gains(False)
    path = save_gains(g, tmp_path / "gains.yaml")
    g2 = load_gains(path)
    assert g2.gains_id == g.gains_id
    np.testing.assert_array_equal(g2.axes["pitch"].G, g.axes["pitch"].G)
    g2.check_params(plant_params, damper=False)  # matches: no error
    other = dataclasses.replace(plant_params, I_B=plant_params.I_B * 1.1)
    with pytest.raises(ValueError, match="I_B"):
        g2.check_params(other)
    with pytest.raises(ValueError, match="damper"):
        g2.check_params(plant_params, damper=True)
    # tampering with a gain is detected
    text = path.read_text().replace(str(g.axes["pitch"].G.ravel()[2]), "0.123", 1)
    bad = tmp_path / "tampered.yaml"
    bad.write_text(text)
    with pytest.raises(ValueError, match="gains_id"):
        load_gains(bad)


def test_controller_refuses_mismatched_gains(plant_params):
    from balloon_controller.controller import Controller
    from balloon_controller.params import load_config

    cfg = load_config()
    other = dataclasses.replace(plant_params, L=plant_params.L + 1.0)
    with pytest.raises(ValueError, match="does not match the plant parameters"):
        Controller(gains(False), cfg.controller, plant_params=other, damper=False)


def test_reduced_models_are_decoupled():
    rms = reduced_models(False)
    assert rms["pitch"].B.shape == (8, 1)
    np.testing.assert_allclose(
        np.abs(np.linalg.eigvals(rms["pitch"].A)),
        np.abs(np.linalg.eigvals(rms["roll"].A)),
        rtol=1e-9,
        atol=1e-12,
    )


def test_weather_does_not_invalidate_gains(plant_params):
    g = gains(False)
    calm = dataclasses.replace(plant_params, wind_scale=0.1, gw_scale=0.2, seed=7)
    g.check_params(calm, damper=False)


def test_packaged_weights_by_bare_name_and_refusal(tmp_path, monkeypatch):
    """``controller.weights_file: lqr_weights_lean.yaml`` names the packaged file; a bare name
    that is neither a file here nor packaged is refused with its name; a local file of the same
    name wins over the packaged one."""
    from balloon_controller.lqr import default_weights_path, load_weights, weights_path

    monkeypatch.chdir(tmp_path)
    lean = load_weights("lqr_weights_lean.yaml")
    assert lean.q_angle["tether"] == 0.0 and lean.q_rate["tether"] == 0.0
    assert lean.q_angle["payload"] == load_weights().q_angle["payload"] == 10.0
    assert weights_path("lqr_weights_lean.yaml").parent == default_weights_path().parent
    assert weights_path(None) == weights_path("") == default_weights_path()
    with pytest.raises((OSError, ValueError), match=r"no_such_weights\.yaml"):
        load_weights("no_such_weights.yaml")
    local = tmp_path / "lqr_weights_lean.yaml"
    local.write_text("/**:\n  ros__parameters:\n    lqr: {q_payload: 3.0}\n")
    assert load_weights("lqr_weights_lean.yaml").q_angle["payload"] == 3.0


@pytest.mark.parametrize("damper", [False, True], ids=["no_damper", "damper"])
def test_lean_response_proportional_lqr_keeps_part_of_the_lean(damper):
    """In accelerating air the system hangs along the apparent gravity, a uniform lean lambda.
    The proportional LQR cannot hold the payload vertical there: at steady state it keeps a
    fixed fraction of the lean, because its gains on the balloon and tether angles push back
    against a lean the capsule has no authority over. Weighting the tether angle (the paper's
    weights) makes that fraction larger; without that weight (``lqr_weights_lean.yaml``) it
    is smaller, and the stroke used is closer to the one that holds the payload vertical;
    with Q x10 as well (``lqr_weights_lean_fast.yaml``) it is below 7 %.
    The static sensitivity of the payload angle to the stroke is the README's figure: 4.5 deg
    per 0.2 m without the damper."""
    from balloon_controller.lqr import design_lqr, lean_response, load_weights

    p, lm = _model(damper)
    rm = reduced_models(damper)
    paper_g = design_lqr(p, load_weights("lqr_weights.yaml"), damper=damper, model=lm)
    paper = {ax: lean_response(rm[ax], g.G) for ax, g in paper_g.axes.items()}
    lean_g = design_lqr(p, load_weights("lqr_weights_lean.yaml"), damper=damper, model=lm)
    lean = {ax: lean_response(rm[ax], g.G) for ax, g in lean_g.axes.items()}
    for ax in ("pitch", "roll"):
        a, b = paper[ax], lean[ax]
        # nearly the same physics on both axes (roll: mirrored signs, other inertias)
        assert a["payload_tilt"] == pytest.approx(paper["pitch"]["payload_tilt"], rel=1e-3)
        assert 0.35 < a["payload_tilt"] < 0.45  # 38-42 % of the lean stays on the payload
        assert 0.2 < b["payload_tilt"] < 0.3 < a["payload_tilt"]
        # stroke used: towards the one that holds the payload vertical, short of it
        assert 0 < a["delta"] / a["delta_vertical"] < b["delta"] / b["delta_vertical"] < 1
        # payload_tilt = 1 + payload_per_delta * delta (the static line through the lean)
        assert b["payload_tilt"] == pytest.approx(1 + b["payload_per_delta"] * b["delta"], abs=1e-6)
    # Q x10 on top (lqr_weights_lean_fast.yaml): almost the whole stroke that holds it vertical
    lf = design_lqr(p, load_weights("lqr_weights_lean_fast.yaml"), damper=damper, model=lm)
    r = lean_response(rm["pitch"], lf.axes["pitch"].G)
    assert 0 < r["payload_tilt"] < 0.07 and 0.9 < r["delta"] / r["delta_vertical"] < 1
    if not damper:
        s = abs(paper["pitch"]["payload_per_delta"])
        assert math.degrees(0.2 * s) == pytest.approx(4.5, abs=0.05)
