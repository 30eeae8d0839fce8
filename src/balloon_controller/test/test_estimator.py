"""Estimator: consistency (NEES/NIS) on a simulated run of the linear model, delayed star
tracker = undelayed replay, input validation and staleness."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import reduced_models

from balloon_controller.estimator import Estimator, euler321_from_quaternion
from balloon_controller.params import load_config

# The simulated truth of these tests is the filter's own LINEAR model, in which the gyro measures
# the rates of the filter's angles; the flight setting converts body rates to those rates
# (gyro_euler_kinematics, tested below against the nonlinear plant), which this truth has not.
# Nor has it model error: the payload-rate process noise that covers it (payload_accel_sigma)
# would make the filter follow the gyro and hide the mismatch these checks must see.
P = dataclasses.replace(
    load_config().estimator, gyro_euler_kinematics=False, payload_accel_sigma=0.0
)
AXES = ("pitch", "roll")
ACT = {"pitch": 0, "roll": 1}
GYR = {"pitch": 1, "roll": 0}


def _sqrtm_psd(Q):
    w, V = np.linalg.eigh(0.5 * (Q + Q.T))
    return V * np.sqrt(np.clip(w, 0, None))


def _simulate(est, T, rng, noise_scale=1.0, star_latency=0.1, seed_u=1):
    """Truth from the filter's own discrete model (consistent by construction), measurements
    with the filter's noise levels times noise_scale. Returns a list of events in time order:
    (t_avail, kind, t_stamp, payload) and the truth x per IMU step."""
    dt = est.dt
    f = est.f
    L = {ax: _sqrtm_psd(f[ax].Qd) for ax in AXES}
    x = {}
    for ax in AXES:
        x[ax] = _sqrtm_psd(f[ax].P0) @ rng.standard_normal(f[ax].n)
    n_steps = round(T / dt)
    urng = np.random.default_rng(seed_u)
    u = np.zeros(2)
    events, truth = [], {}
    sg, ss, se = (
        P.gyro_noise * noise_scale,
        P.star_sigma * noise_scale,
        P.encoder_sigma * noise_scale,
    )
    for k in range(n_steps + 1):
        t = round(k * dt, 10)
        if k > 0:
            for ax in AXES:
                x[ax] = (
                    f[ax].F @ x[ax]
                    + f[ax].Gam[:, 0] * u[ACT[ax]]
                    + L[ax] @ rng.standard_normal(f[ax].n)
                )
        truth[k] = {ax: x[ax].copy() for ax in AXES}
        w = np.zeros(3)
        for ax in AXES:
            w[GYR[ax]] = f[ax].h["gyro"] @ x[ax] + sg * rng.standard_normal()
        events.append((t, "gyro", t, w))
        if k % 5 == 0:
            enc = np.zeros(2)
            d, v = np.zeros(2), np.zeros(2)
            for ax in AXES:
                j = ACT[ax]
                enc[GYR[ax]] = f[ax].h["encoder"] @ x[ax] + se * rng.standard_normal()
                d[j] = f[ax].h["act_pos"] @ x[ax] + P.actuator_sigma_pos * rng.standard_normal()
                v[j] = f[ax].h["act_vel"] @ x[ax] + P.actuator_sigma_vel * rng.standard_normal()
            events.append((t, "encoder", t, enc))
            events.append((t, "actuator", t, (d, v)))
            if k % 25 == 0:
                ang = np.array(
                    [f["roll"].h["star"] @ x["roll"], f["pitch"].h["star"] @ x["pitch"]]
                ) + ss * rng.standard_normal(2)
                events.append((round(t + star_latency, 10), "star", t, ang))
            u = 0.02 * urng.standard_normal(2)
            events.append((t, "command", t, u.copy()))
    order = {"gyro": 0, "encoder": 1, "actuator": 2, "star": 3, "command": 4}
    events.sort(key=lambda e: (round(e[0] / dt), order[e[1]]))
    return events, truth


def _feed(est, events, truth=None, sample_every=None, nees=None):
    dt = est.dt
    for _t_av, kind, t_st, z in events:
        if kind == "gyro":
            est.add_gyro(t_st, z)
        elif kind == "encoder":
            est.add_encoder(t_st, z)
        elif kind == "actuator":
            est.add_actuator(t_st, *z)
        elif kind == "star":
            est.add_star(t_st, angles=(float(z[0]), float(z[1])))
        elif kind == "command":
            est.set_command(t_st, z)
            k = round(t_st / dt)
            if nees is not None and k % sample_every == 0 and t_st > 20.0:
                # NEES at the step whose star frames have all arrived (k - 25 steps back)
                kk = k - 25
                step = next(s for s in est.hist if abs(s.t - kk * dt) < dt / 2)
                for ax in AXES:
                    e = truth[kk][ax] - step.x[ax]
                    nees.append(float(e @ np.linalg.solve(step.P[ax], e)))


@pytest.fixture(scope="module")
def models():
    return reduced_models(False)


def _chi2_bounds(dof_total, n_samples, z=3.29):
    # Wilson-Hilferty approx of chi-square quantiles, returned as bounds on the mean
    k = dof_total
    lo = k * (1 - 2 / (9 * k) - z * math.sqrt(2 / (9 * k))) ** 3
    hi = k * (1 - 2 / (9 * k) + z * math.sqrt(2 / (9 * k))) ** 3
    return lo / n_samples, hi / n_samples


def _run_nees(models, noise_scale, seed=3, T=80.0):
    est = Estimator(models, P)
    est.record_nis = True
    events, truth = _simulate(est, T, np.random.default_rng(seed), noise_scale=noise_scale)
    nees = []
    _feed(est, events, truth, sample_every=100, nees=nees)
    nis = {}
    for _, _, kind, v in est.nis:
        nis.setdefault(kind, []).append(v)
    return est, np.array(nees), {k: np.array(v) for k, v in nis.items()}


def test_nees_nis_within_chi_square_bounds(models):
    est, nees, nis = _run_nees(models, 1.0)
    n = est.f["pitch"].n
    lo, hi = _chi2_bounds(n * len(nees), len(nees))
    assert lo < nees.mean() < hi, (nees.mean(), lo, hi)
    for kind in ("gyro", "star", "encoder"):
        v = nis[kind][200:]
        lo, hi = _chi2_bounds(len(v), len(v))
        assert lo < v.mean() < hi, (kind, v.mean(), lo, hi)


def test_nees_check_fails_for_a_mismatched_filter(models):
    # measurements 5x noisier than the filter believes: the same check must fail
    _est, _nees, nis = _run_nees(models, 5.0, T=40.0)
    v = nis["gyro"][200:]
    lo, hi = _chi2_bounds(len(v), len(v))
    assert not (lo < v.mean() < hi)


def test_delayed_star_tracker_equals_undelayed_replay(models):
    rng = np.random.default_rng(11)
    delayed = Estimator(models, P)
    events, _ = _simulate(delayed, 10.0, rng, star_latency=0.13)
    _feed(delayed, events)
    ref = Estimator(models, P)
    dt = ref.dt
    order = {"gyro": 0, "encoder": 1, "actuator": 2, "star": 3, "command": 4}
    undelayed = sorted(events, key=lambda e: (round(e[2] / dt), order[e[1]]))
    _feed(ref, undelayed)
    assert delayed.n_replays > 30
    for ax in AXES:
        np.testing.assert_allclose(delayed.f[ax].x, ref.f[ax].x, rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(delayed.f[ax].P, ref.f[ax].P, rtol=1e-7, atol=1e-15)
    # and ignoring the latency (fusing at arrival) would be measurably worse/different
    late = Estimator(models, P)
    _feed(late, [(e[0], e[1], e[0] if e[1] == "star" else e[2], e[3]) for e in events])
    assert np.max(np.abs(late.f["pitch"].x - ref.f["pitch"].x)) > 1e3 * np.max(
        np.abs(delayed.f["pitch"].x - ref.f["pitch"].x)
    )


def test_invalid_inputs_are_rejected_and_staleness_reported(models):
    est = Estimator(models, P)
    assert not est.add_gyro(0.01, np.array([np.nan, 0, 0]))
    assert not est.add_gyro(0.01, np.array([10.0, 0, 0]))  # out of range
    assert est.add_gyro(0.01, np.zeros(3))
    assert not est.add_gyro(0.01, np.zeros(3))  # stamp not increasing
    assert not est.add_star(0.0, angles=(np.inf, 0.0))
    assert not est.add_star(0.0, angles=(0.0, 0.0), valid=False)
    assert not est.add_encoder(0.0, np.array([0.0, np.nan]))
    assert not est.add_actuator(0.0, np.array([np.nan, 0]), np.zeros(2))
    e = est.estimate(0.01)
    assert not e.valid and "star stale (never received" in e.reason
    assert "flagged invalid" in e.reason  # last reject reason is reported
    # feed everything for 1 s, then only gyros: the star tracker goes stale after 8 periods
    t = 0.01
    for k in range(2, 400):
        t = round(k * 0.01, 10)
        est.add_gyro(t, np.zeros(3))
        if k % 5 == 0:
            est.add_encoder(t, np.zeros(2))
            est.add_actuator(t, np.zeros(2), np.zeros(2))
        if k % 25 == 0 and t < 1.0:
            est.add_star(t, angles=(0.0, 0.0))
    e = est.estimate(t)
    assert not e.valid and "star stale" in e.reason
    est2 = Estimator(models, P)
    assert est2.add_star(0.0, angles=(0.0, 0.0))
    assert not est2.estimate(0.0).perfect_measurement


def test_quaternion_to_paper_euler_321():
    # C_PI = R1(phi) R2(theta) R3(psi) (passive); q_IP is the rotation of C_IP = C_PI^T
    from scipy.spatial.transform import Rotation

    phi, theta, psi = 0.01, -0.02, 0.3
    r = Rotation.from_euler("ZYX", [psi, theta, phi])  # intrinsic z-y'-x'': C_IP
    got = euler321_from_quaternion(r.as_quat())
    np.testing.assert_allclose(got, (phi, theta, psi), atol=1e-12)


def test_gyro_body_rates_become_the_rates_of_the_3_2_1_angles_of_the_plant(models):
    """The plant's payload attitude is 3-2-1 (phi_P, theta_P, psi_P) and its gyro measures
    body rates: at a lean with yaw rate, _euler_rates recovers the coordinate rates the
    filters estimate; taking gyro x/y as phi_dot/theta_dot is off by the yaw rate x the lean."""
    from balloon_plant.params import load_plant_params
    from balloon_plant.sim import Plant

    plant = Plant(load_plant_params(), damper=True)
    coords = list(plant.linear_model.coords)
    nq = len(coords)
    est = Estimator(models, load_config().estimator)
    assert est.p.gyro_euler_kinematics
    ip, ir = est.f["pitch"].i_pay, est.f["roll"].i_pay
    for phi, theta, psi, rates in (
        (0.05, -0.06, 0.7, (0.01, -0.02, 0.008)),
        (-0.066, 0.02, -2.0, (-0.004, 0.003, 0.005)),
    ):
        x = plant.x.copy()
        for c, v in zip(("phi_P", "theta_P", "psi_P"), (phi, theta, psi), strict=True):
            x[coords.index(c)] = v
        for c, v in zip(("phi_P", "theta_P", "psi_P"), rates, strict=True):
            x[nq + coords.index(c)] = v
        plant.reset(x)
        w = plant.truth().omega_P
        est.f["roll"].x[ir], est.f["pitch"].x[ip] = phi, theta
        est.set_command(0.0, (0.0, 0.0))  # latches the angles of this tick
        phi_dot, theta_dot = est._euler_rates(*(float(v) for v in w))
        assert phi_dot == pytest.approx(rates[0], abs=1e-15)
        assert theta_dot == pytest.approx(rates[1], abs=1e-15)
        # the body rates themselves are off by ~ yaw rate x lean (what the star tracker saw)
        assert abs(w[0] - rates[0]) > 1e-4 or abs(w[1] - rates[1]) > 1e-4


def test_gyro_kinematics_is_the_identity_before_the_first_tick_and_when_off(models):
    est = Estimator(models, load_config().estimator)
    assert est._euler_rates(0.1, -0.2, 0.3) == (0.1, -0.2)
    off = Estimator(models, P)
    off.f["roll"].x[off.f["roll"].i_pay] = 0.05
    off.set_command(0.0, (0.0, 0.0))
    assert off._euler_rates(0.1, -0.2, 0.3) == (0.1, -0.2)


def test_truth_estimator_gives_balloon_and_tether_angles_in_the_payload_yaw_frame():
    """Perfect measurement: the controller's axes are the payload's, so a tether lean of 0.1 rad
    about inertial y (theta_T) is a lean about the payload's x axis (roll, phi) once the payload
    has yawed 90 deg; the balloon's angles are turned by the yaw difference psi_P - psi_B; the
    rates get the yaw-rate term (a fixed inertial lean seen from a yawing payload turns); the
    payload's own angles and the stroke are unchanged. Without the plant's coordinates nothing
    is turned (the truth as given)."""
    from conftest import _model

    from balloon_controller.estimator import TruthEstimator

    _, lm = _model(False)
    coords = list(lm.coords)
    models = reduced_models(False)
    n = len(coords)
    q, qd = np.zeros(n), np.zeros(n)
    ix = {c: i for i, c in enumerate(coords)}
    q[ix["theta_T"]] = 0.1
    q[ix["psi_P"]] = math.pi / 2
    q[ix["phi_B"]], q[ix["psi_B"]] = 0.02, math.pi / 2  # balloon yawed with the payload
    q[ix["theta_P"]], q[ix["delta_1"]] = 0.01, 0.05
    qd[ix["psi_P"]] = 0.01  # [rad/s] payload yaw rate
    est = TruthEstimator(models, coords=coords)
    est.add_truth(0.0, q, qd)
    e = est.estimate(0.0)

    def val(ax, name):
        return e.x[ax][list(e.names[ax]).index(name)]

    assert val("roll", "phi_T") == pytest.approx(0.1, abs=1e-15)
    assert val("pitch", "theta_T") == pytest.approx(0.0, abs=1e-15)
    assert val("roll", "phi_B") == pytest.approx(0.02, abs=1e-15)  # same yaw: not turned
    assert val("pitch", "theta_P") == 0.01 and val("pitch", "delta_1") == 0.05
    # d/dt of the lean in the turning frame: d_dot * (-c phi - s theta) = 0.01 * -0.1
    assert val("pitch", "theta_T_dot") == pytest.approx(-1e-3, rel=1e-12)
    plain = TruthEstimator(models)
    plain.add_truth(0.0, q, qd)
    e0 = plain.estimate(0.0)
    assert e0.x["pitch"][list(e0.names["pitch"]).index("theta_T")] == 0.1
