"""Truth outputs against finite differences of the simulated motion (paper weather on)."""

import numpy as np

from balloon_plant.params import PlantParams
from balloon_plant.sim import Plant


def _batch():
    pl = Plant(PlantParams(), damper=True)
    x = pl.reset()
    x[9], x[8], x[13 + 9] = 0.02, -0.01, 0.03  # libration running
    pl.reset(x)
    pl.advance([0.0, 0.0], 20.0)
    return pl, pl.advance_record([0.05, -0.02], 1.0)  # 100 rows, capsule accelerating


def test_specific_force_is_second_derivative_of_imu_position_minus_gravity():
    pl, b = _batch()
    h = pl.params.dt_plant
    r = b.r_imu_I
    acc = (r[2:] - 2 * r[1:-1] + r[:-2]) / h**2
    g = np.array([0.0, 0.0, pl.atm.g0])
    sf_fd = np.einsum("kij,kj->ki", b.C_PI[1:-1], acc + g)
    np.testing.assert_allclose(b.specific_force_P[1:-1], sf_fd, atol=2e-4)
    assert np.abs(b.specific_force_P[:, 0]).max() > 0.01  # there is something to check


def test_angular_velocity_from_rotation_rate():
    pl, b = _batch()
    h = pl.params.dt_plant
    C = b.C_PI
    Cdot = (C[2:] - C[:-2]) / (2 * h)
    W = -np.einsum("kij,klj->kil", Cdot, C[1:-1])  # omega^x = -C_dot C^T
    w_fd = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    np.testing.assert_allclose(b.omega_P[1:-1], w_fd, atol=5e-5)  # O(h^2 w^3) of the FD
    assert np.abs(b.omega_P[:, 1]).max() > 1e-3
    # tilt is arccos(C_PI[2, 2]) and the batch rows equal single truth() calls
    np.testing.assert_allclose(b.tilt, np.arccos(np.clip(C[:, 2, 2], -1, 1)))
    tr = pl.truth()
    np.testing.assert_allclose(tr.q, b.q[-1])
    np.testing.assert_allclose(tr.specific_force_P, b.specific_force_P[-1], rtol=1e-12)


def _limit_hitting_plant():
    pl = Plant(PlantParams(), damper=True)
    pl.reset()
    pl.advance([0.0, 0.0], 1.0)
    return pl


def test_advance_record_flags_last_step_is_split_calls_bit_for_bit():
    """One call with flags_last_step = the (n-1)-step call then the 1-step call (the runner's
    former pair): same rows, state, time and actuator state (limit flags of the last step)."""
    a, b = _limit_hitting_plant(), _limit_hitting_plant()
    seen = set()
    for u in ([4.0, -4.0], [4.0, -4.0], [-4.0, 4.0], [0.3, 0.1], [0.0, 0.0]):
        ra = a.advance_record(u, 0.05, flags_last_step=True)
        rb = [b.advance_record(u, 0.04), b.advance_record(u, 0.01)]
        for f in ("t", "q", "qd", "qdd", "C_PI", "omega_P", "specific_force_P", "encoder"):
            assert np.array_equal(getattr(ra, f), np.concatenate([getattr(r, f) for r in rb]))
        assert np.array_equal(a.x, b.x) and a.t == b.t
        sa, sb = a.actuator_state(), b.actuator_state()
        for f in ("delta", "delta_dot", "accel", "rate_limited", "at_stop"):
            assert np.array_equal(getattr(sa, f), getattr(sb, f))
        seen.add(bool(sa.rate_limited.any()))
    assert seen == {True, False}  # both kinds of flag state were compared


def test_advance_record_default_flags_cover_the_whole_call():
    """Default: the flags of advance_record(u, dt) are those of one advance(u, dt)."""
    a, b = _limit_hitting_plant(), _limit_hitting_plant()
    a.advance_record([4.0, -4.0], 0.05)
    b.advance([4.0, -4.0], 0.05)
    assert np.array_equal(a.x, b.x)
    assert np.array_equal(a.actuator_state().rate_limited, b.actuator_state().rate_limited)
    assert a.actuator_state().rate_limited.any()
