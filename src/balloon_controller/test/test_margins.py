"""Stability margins of the sampled LQR loop (balloon_controller.margins): theory, cross-checks."""

import math

import numpy as np
import pytest

from balloon_controller.lqr import design_lqr, load_weights, reduce_model
from balloon_controller.margins import (
    axis_margins,
    delayed_loop,
    gain_margins,
    loop_frequency_response,
    phase_margins,
    zoh,
)


def _axis(damper: bool, axis: str = "pitch", weights: str | None = None):
    from balloon_plant.model import linear_model
    from balloon_plant.params import load_plant_params

    p = load_plant_params()
    lm = linear_model(p, damper)
    A, B, E = lm.state_space(p.K_delta)
    g = design_lqr(p, load_weights(weights), damper=damper, model=lm, verbose_report=False)
    rm = reduce_model(A, B, E, lm.coords, axis)
    return rm.A, rm.B, g.axes[axis].G


def test_integrator_loop_matches_the_analytic_margins():
    # x' = u, u = -g x sampled at T: L(z) = g T / (z - 1); z = 1 - k g T is stable for
    # 0 < k < 2 / (g T); |L| = 1 at w_c = (2 / T) asin(g T / 2), where arg L = -(90 deg + w_c T / 2)
    g, T = 2.0, 0.05
    A, B, G = np.zeros((1, 1)), np.ones((1, 1)), np.array([[g]])
    Ad, Bd = zoh(A, B, T)
    k_low, k_high = gain_margins(Ad, Bd, G)
    assert k_low == 0.0
    assert k_high == pytest.approx(2.0 / (g * T), rel=1e-5)
    m = axis_margins(A, B, G, T)
    wc = 2.0 / T * math.asin(g * T / 2)
    pm = 90.0 - math.degrees(wc * T / 2)
    assert m.crossover_rad_s == pytest.approx(wc, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(pm, abs=1e-4)
    # the exact delay margin (modified z-transform) and PM / w_c agree
    assert m.delay_margin_s == pytest.approx(math.radians(pm) / wc, rel=1e-2)
    # and a whole number of periods: stable with floor(DM / T) periods, unstable with one more
    N = math.floor(m.delay_margin_s / T)
    rho = lambda tau: max(abs(np.linalg.eigvals(delayed_loop(A, B, G, T, tau))))  # noqa: E731
    assert rho(N * T) < 1.0 < rho((N + 1) * T)


def test_delayed_loop_with_whole_periods_equals_an_explicit_buffer():
    A, B, G = _axis(damper=True)
    dt = 0.05
    Ad, Bd = zoh(A, B, dt)
    n = A.shape[0]
    np.testing.assert_allclose(delayed_loop(A, B, G, dt, 0.0)[:n, :n], Ad - Bd @ G, atol=1e-12)
    for N in (1, 3, 6):
        # independent construction: x_{k+1} = Ad x_k + Bd u_{k-N}, u_k = -G x_k
        F = np.zeros((n + N, n + N))
        F[:n, :n] = Ad
        F[:n, n + N - 1 :] = Bd
        F[n, :n] = -G
        for j in range(1, N):
            F[n + j, n + j - 1] = 1.0
        ref = np.sort_complex(np.linalg.eigvals(F))
        got = np.linalg.eigvals(delayed_loop(A, B, G, dt, N * dt))
        got = np.sort_complex(got[np.abs(got) > 1e-9])  # the extra slot adds a zero eigenvalue
        np.testing.assert_allclose(np.abs(got), np.abs(ref[np.abs(ref) > 1e-9]), atol=1e-9)


def test_frequency_response_matches_the_transfer_function_directly():
    A, B, G = _axis(damper=False)
    dt = 0.05
    Ad, Bd = zoh(A, B, dt)
    w = np.array([0.05, 0.7, 2.0, 10.0, 50.0])
    got = loop_frequency_response(Ad, Bd, G, dt, w)
    for wi, li in zip(w, got, strict=True):
        z = np.exp(1j * wi * dt)
        ref = (G @ np.linalg.solve(z * np.eye(A.shape[0]) - Ad, Bd))[0, 0]
        assert li == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize("damper", [False, True])
@pytest.mark.parametrize(
    "weights,k_low,k_high,pm,dm",
    [
        (None, (0.45, 0.48), (10.0, 11.0), (60.0, 62.0), (0.25, 0.27)),  # the default law
        ("lqr_weights.yaml", (0.44, 0.46), (20.0, 22.5), (57.0, 59.0), (0.27, 0.29)),  # paper's
    ],
    ids=["default", "paper"],
)
def test_flight_loop_margins(damper, weights, k_low, k_high, pm, dm):
    A, B, G = _axis(damper, weights=weights)
    m = axis_margins(A, B, G, 0.05, "pitch")
    # the two independent delay-margin methods agree
    assert m.delay_margin_from_pm_s == pytest.approx(m.delay_margin_s, rel=5e-3)
    # the values docs/control.md reports (sections "Stability margins" and "Weights in
    # accelerating air")
    assert k_low[0] < m.k_low < k_low[1]
    assert k_high[0] < m.k_high < k_high[1]
    assert pm[0] < m.phase_margin_deg < pm[1]
    assert dm[0] < m.delay_margin_s < dm[1]
    # 16 ms of IMU output filter (docs/sensors.md) is far inside the delay margin
    assert m.delay_margin_s > 10 * 0.0163
    # the loop is stable just inside each margin and unstable just outside
    Ad, Bd = zoh(A, B, 0.05)
    rho = lambda k: max(abs(np.linalg.eigvals(Ad - k * Bd @ G)))  # noqa: E731
    assert rho(m.k_low * 1.01) < 1 < rho(m.k_low * 0.99)
    assert rho(m.k_high * 0.99) < 1 < rho(m.k_high * 1.01)


def test_pitch_and_roll_margins_are_identical():
    a = axis_margins(*_axis(True, "pitch"), 0.05)
    b = axis_margins(*_axis(True, "roll"), 0.05)
    assert a.k_low == pytest.approx(b.k_low, rel=1e-6)
    assert a.phase_margin_deg == pytest.approx(b.phase_margin_deg, abs=1e-3)
    assert a.delay_margin_s == pytest.approx(b.delay_margin_s, abs=2e-4)


def test_fast_sampling_recovers_the_continuous_lqr_guarantees():
    # continuous LQR: phase margin >= 60 deg, gain margin (1/2, inf) at the plant input
    A, B, G = _axis(damper=True)
    dt = 0.001
    Ad, Bd = zoh(A, B, dt)
    k_low, k_high = gain_margins(Ad, Bd, G)
    assert k_low <= 0.5
    assert k_high > 500.0
    assert min(pm for _, pm in phase_margins(Ad, Bd, G, dt)) >= 60.0


def test_an_unstable_nominal_loop_is_refused():
    A, B = np.zeros((1, 1)), np.ones((1, 1))
    Ad, Bd = zoh(A, B, 0.1)
    with pytest.raises(ValueError, match=r"nominal closed loop .* unstable"):
        gain_margins(Ad, Bd, np.array([[-1.0]]))
