"""IMU: Allan-deviation recovery of ARW and bias instability, magnetometer bandwidth, triads."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from balloon_sensors.allan import (
    adev_white_gm,
    fit_white_gm,
    gm_allan_variance,
    log_spaced_clusters,
    overlapping_adev,
)
from balloon_sensors.config import ImuConfig
from balloon_sensors.imu import DEG, G0, GM_ADEV_PEAK, GM_ADEV_PEAK_TAU, Imu
from balloon_sensors.rotations import dcm_from_rotvec

STATIC = {"gyro_scale_factor_ppm": (0.0, 0.0, 0.0)}


def test_gm_closed_form_peak_constants():
    tau = np.logspace(-1, 1, 20001)
    adev = np.sqrt(gm_allan_variance(tau, 1.0, 1.0))
    assert adev.max() == pytest.approx(GM_ADEV_PEAK, rel=1e-6)
    assert tau[np.argmax(adev)] == pytest.approx(GM_ADEV_PEAK_TAU, rel=1e-3)


def test_gyro_arw_from_allan_deviation_at_100hz():
    """ARW read at tau = 1 s of the -1/2 slope, 1 h static record at the 100 Hz rate."""
    cfg = ImuConfig(**STATIC)
    n_true = cfg.gyro_arw_deg_rt_h * DEG / 60.0  # [rad/sqrt(s)]
    y, _, _ = Imu(cfg).gyro.measure_block(np.zeros((360_000, 3)))
    tau, adev = overlapping_adev(y, 0.01, np.array([10, 100, 1000]))
    arw = adev[1] * math.sqrt(tau[1])  # tau = 1 s
    print("ARW recovered / configured per axis:", arw / n_true)
    np.testing.assert_allclose(arw, n_true, rtol=0.10)
    np.testing.assert_allclose(adev[:, 0] * np.sqrt(tau), n_true, rtol=0.10)  # slope -1/2


def test_gyro_bias_instability_from_allan_deviation():
    """White + Gauss-Markov fit to the ADEV of a 23-day static record at 1 Hz, 3 axes pooled.

    The triad model is the one of the 100 Hz IMU with dt = 1 s (the ARW test above covers the
    100 Hz discretisation). Over 12 seeds the estimate of B scatters by 0.9 % (1 sigma) and T_c
    by 4 %, so the 10 % tolerance is an 11 sigma margin: a Gauss-Markov sigma mis-scaled by the
    0.664 / 0.6174 factor (7.5 %) would already be 8 sigma off.
    """
    rate = 1.0
    cfg = ImuConfig(rate_hz=rate, **STATIC)
    n_true = cfg.gyro_arw_deg_rt_h * DEG / 60.0
    b_true = cfg.gyro_bias_instability_deg_h * DEG / 3600.0
    duration = 2.0e6
    y, _, _ = Imu(cfg, np.random.default_rng(2024)).gyro.measure_block(
        np.zeros((int(duration * rate), 3))
    )
    m = log_spaced_clusters(y.shape[0], per_decade=6, max_fraction=0.1)
    tau, adev = overlapping_adev(y, 1.0 / rate, m)
    pooled = np.sqrt(np.mean(adev**2, axis=1))
    fit = fit_white_gm(tau, pooled, 3 * duration)
    print(
        f"ARW {fit.n / n_true:.4f}, bias instability {fit.bias_instability / b_true:.4f}, "
        f"T_c {fit.corr_time:.1f} s (configured {cfg.gyro_bias_corr_time_s})"
    )
    assert fit.n == pytest.approx(n_true, rel=0.10)
    assert fit.bias_instability == pytest.approx(b_true, rel=0.10)
    assert fit.corr_time == pytest.approx(cfg.gyro_bias_corr_time_s, rel=0.25)
    model = adev_white_gm(tau, fit.n, fit.sigma, fit.corr_time)
    assert np.max(np.abs(np.log(model / pooled))[tau < 20_000]) < 0.1


def test_block_and_per_sample_paths_are_identical():
    cfg = ImuConfig()
    a, b = Imu(cfg), Imu(cfg)
    omega = np.array([0.01, -0.02, 0.03])
    f = np.array([0.0, 0.0, G0])
    per_sample = np.array(
        [a.sample(0.01 * k, omega, f, np.eye(3))[0].angular_velocity for k in range(3000)]
    )
    block, _, _ = b.gyro.measure_block(np.tile(omega, (3000, 1)))
    np.testing.assert_array_equal(per_sample, block)


def test_triad_deterministic_errors_scale_factor_misalignment_bias():
    cfg = ImuConfig(
        gyro_arw_deg_rt_h=0.0,
        gyro_bias_instability_deg_h=0.0,
        gyro_bias_turn_on_deg_h=(36.0, 0.0, -72.0),
        gyro_scale_factor_ppm=(100.0, -200.0, 300.0),
        gyro_misalignment_urad=(10.0, 0.0, 0.0, 0.0, 0.0, -20.0),
    )
    imu = Imu(cfg)
    omega = np.array([0.5, -0.25, 0.125])
    m, _ = imu.sample(0.0, omega, [0.0, 0.0, G0], np.eye(3))
    gain = np.array([[1 + 1e-4, 1e-5, 0.0], [0.0, 1 - 2e-4, 0.0], [0.0, -2e-5, 1 + 3e-4]])
    bias = np.array([36.0, 0.0, -72.0]) * DEG / 3600.0
    np.testing.assert_allclose(m.angular_velocity, gain @ omega + bias, rtol=0, atol=1e-15)


def test_gyro_saturates_at_full_scale():
    imu = Imu()
    m, _ = imu.sample(0.0, [10.0, 0.0, 0.0], [0.0, 0.0, G0], np.eye(3))
    assert m.gyro_saturated and not m.accel_saturated
    assert m.angular_velocity[0] == pytest.approx(490.0 * DEG)


def test_accelerometer_reads_specific_force_with_noise_density():
    cfg = ImuConfig(accel_scale_factor_ppm=(0.0, 0.0, 0.0))
    imu = Imu(cfg)
    n = 20_000
    f = np.array([0.0, 0.0, G0])  # at rest, level: +1 g up
    acc = np.array(
        [imu.sample(0.01 * k, np.zeros(3), f, np.eye(3))[0].linear_acceleration for k in range(n)]
    )
    expected_std = cfg.accel_vrw_mg_rt_hz * 1e-3 * G0 / math.sqrt(0.01)
    np.testing.assert_allclose(acc.std(axis=0), expected_std, rtol=0.05)
    bias_sigma = 1.0755 * cfg.accel_bias_instability_mg * 1e-3 * G0
    np.testing.assert_allclose(acc.mean(axis=0), f, rtol=0, atol=5 * bias_sigma)


def test_magnetometer_bandwidth_from_step_response():
    """A 90 deg yaw step: the filtered field reaches 63.2 % one time constant later."""
    cfg = ImuConfig(mag_noise_deg=0.0, mag_bandwidth_hz=3.0)
    imu = Imu(cfg)
    t_step = 1.0
    rot = dcm_from_rotvec([0.0, 0.0, math.pi / 2]).T
    t = np.arange(0, 200) * 0.01
    out = np.array(
        [
            imu.sample(tk, np.zeros(3), [0.0, 0.0, G0], np.eye(3) if tk < t_step - 1e-9 else rot)[
                1
            ].magnetic_field
            for tk in t
        ]
    )
    b_before, b_after = np.eye(3) @ imu.mag_field_I, rot @ imu.mag_field_I
    axis = int(np.argmax(np.abs(b_after - b_before)))
    r = (out[:, axis] - b_before[axis]) / (b_after[axis] - b_before[axis])
    k = int(np.argmax(r >= 1.0 - math.exp(-1.0)))
    # Interpolate ln(1 - r) (linear in t for a first-order response) between samples k-1, k.
    y0, y1 = math.log(1.0 - r[k - 1]), math.log(1.0 - r[k])
    t63 = t[k - 1] + (t[k] - t[k - 1]) * (-1.0 - y0) / (y1 - y0) - t_step
    bandwidth = 1.0 / (2.0 * math.pi * t63)
    print(f"mag time constant {t63 * 1e3:.2f} ms, bandwidth {bandwidth:.4f} Hz")
    assert t63 == pytest.approx(1.0 / (2.0 * math.pi * 3.0), rel=0.01)
    assert np.all(r[t < t_step - 1e-9] == 0.0) and r[-1] == pytest.approx(1.0, abs=1e-6)


def test_magnetometer_direction_accuracy():
    imu = Imu(ImuConfig(mag_noise_deg=0.1))
    c_pi = dcm_from_rotvec([0.02, -0.03, 1.0]).T
    field = np.array(
        [
            imu.sample(0.01 * k, np.zeros(3), [0.0, 0.0, G0], c_pi)[1].magnetic_field
            for k in range(5000)
        ]
    )
    true = c_pi @ imu.mag_field_I
    err_deg = (field - true).std(axis=0) / np.linalg.norm(true) / DEG
    np.testing.assert_allclose(err_deg, 0.1, rtol=0.05)
    np.testing.assert_allclose(np.linalg.norm(true) * 1e9, 48_900.0, rtol=1e-3)  # [nT]


_BLOCK_FAULTS = (
    "kind=dropout t_start=1 t_end=2; kind=bias_jump channel=gyro axis=0 value=1e-5 t_start=3; "
    "kind=stuck channel=accel t_start=5 t_end=6; kind=nan channel=gyro axis=1 t_start=7 "
    "t_end=7.5; kind=out_of_order channel=imu t_start=8 t_end=9; kind=delay channel=imu "
    "value=0.05 t_start=10 t_end=11; kind=stamp_offset channel=imu value=-0.003 t_start=11 "
    "t_end=12; kind=dropout channel=mag t_start=12 t_end=13; kind=stuck channel=gyro axis=2 "
    "t_start=14 t_end=15"
)


@pytest.mark.parametrize("faults", ["", _BLOCK_FAULTS], ids=["no_faults", "faults"])
def test_sample_block_equals_per_sample(faults):
    """Imu.sample_block (the runner's path) = Imu.sample per sample (the node's path), bit for
    bit: gyro, accel, biases, saturation, stamps, availability, dropouts, magnetometer."""
    from balloon_sensors.rotations import dcm_from_rotvec

    rng = np.random.default_rng(0)
    n = 3000
    omega = rng.normal(0.0, 0.01, (n, 3))
    omega[::97] *= 5000.0  # some saturated samples
    f = np.array([0.0, 0.0, G0]) + rng.normal(0.0, 0.1, (n, 3))
    c_pi = np.array([dcm_from_rotvec(rng.normal(0.0, 0.05, 3)) for _ in range(n)])
    cfg = ImuConfig(faults=faults) if faults else ImuConfig()
    a, b = Imu(cfg), Imu(cfg)
    ts = 0.01 * np.arange(n)
    per = [a.sample(ts[i], omega[i], f[i], c_pi[i]) for i in range(n)]
    blocks, i, sizes = [], 0, [1, 5, 3, 7, 1024, 5, 2000]
    while i < n:
        m = min(sizes[len(blocks) % len(sizes)], n - i)
        blocks.append(
            b.sample_block(ts[i : i + m], omega[i : i + m], f[i : i + m], c_pi[i : i + m])
        )
        i += m

    def cat(name):
        return np.concatenate([getattr(x, name) for x in blocks])

    nan3 = np.full(3, np.nan)
    valid = np.array([m is not None for m, _ in per])
    assert np.array_equal(cat("valid"), valid)
    assert (not faults) == bool(valid.all())
    for field in ("angular_velocity", "linear_acceleration"):
        ref = np.array([nan3 if m is None else getattr(m, field) for m, _ in per])
        assert np.array_equal(cat(field), ref, equal_nan=True), field
    for field in ("gyro_bias", "accel_bias"):
        ref = np.array([nan3 if m is None else m.diag.truth[field] for m, _ in per])
        assert np.array_equal(cat(field), ref, equal_nan=True), field
    for field in ("stamp", "t_available"):
        ref = np.array([np.nan if m is None else getattr(m, field) for m, _ in per])
        assert np.array_equal(cat(field), ref, equal_nan=True), field
    for field in ("gyro_saturated", "accel_saturated"):
        ref = np.array([m is not None and getattr(m, field) for m, _ in per])
        assert np.array_equal(cat(field), ref), field
    assert cat("gyro_saturated").any()
    assert np.array_equal(cat("seq"), np.arange(n))
    mag = np.array([nan3 if mm is None else mm.magnetic_field for _, mm in per])
    assert np.array_equal(cat("magnetic_field"), mag, equal_nan=True)
    assert np.array_equal(cat("mag_valid"), np.array([mm is not None for _, mm in per]))


def test_sample_block_without_attitude_leaves_the_gyro_stream_unchanged():
    """C_PI=None skips the magnetometer only: gyro/accel equal the full per-sample path."""
    rng = np.random.default_rng(1)
    omega = rng.normal(0.0, 0.01, (500, 3))
    f = np.tile([0.0, 0.0, G0], (500, 1))
    a, b = Imu(), Imu()
    ref = np.array(
        [a.sample(0.01 * k, omega[k], f[k], np.eye(3))[0].angular_velocity for k in range(500)]
    )
    got = np.concatenate(
        [
            b.sample_block(
                0.01 * np.arange(k, k + 5), omega[k : k + 5], f[k : k + 5]
            ).angular_velocity
            for k in range(0, 500, 5)
        ]
    )
    assert np.array_equal(got, ref)


def test_sample_block_without_accel_leaves_the_gyro_stream_unchanged():
    """accel=False (the runner: the flight software reads no accelerometer) skips the
    accelerometers only: gyro values, biases, saturation, stamps = the full per-sample path."""
    rng = np.random.default_rng(2)
    omega = rng.normal(0.0, 0.01, (500, 3))
    omega[::37] *= 5000.0  # some saturated samples
    f = np.tile([0.0, 0.0, G0], (500, 1))
    a, b = Imu(), Imu()
    ref = [a.sample(0.01 * k, omega[k], f[k], np.eye(3))[0] for k in range(500)]
    blks = [
        b.sample_block(0.01 * np.arange(k, k + 5), omega[k : k + 5], f[k : k + 5], accel=False)
        for k in range(0, 500, 5)
    ]
    for name, field in (("angular_velocity", None), ("gyro_saturated", None)):
        got = np.concatenate([getattr(x, name) for x in blks])
        assert np.array_equal(got, np.array([getattr(m, field or name) for m in ref]))
    got = np.concatenate([x.gyro_bias for x in blks])
    assert np.array_equal(got, np.array([m.diag.truth["gyro_bias"] for m in ref]))
    for name in ("stamp", "t_available", "seq"):
        got = np.concatenate([getattr(x, name) for x in blks])
        assert np.array_equal(got, np.array([getattr(m, name) for m in ref]))
    assert np.concatenate([x.gyro_saturated for x in blks]).any()
    assert np.isnan(np.concatenate([x.linear_acceleration for x in blks])).all()


def test_sample_gyro_block_equals_sample_block():
    """sample_gyro_block (the runner, no IMU fault) = sample_block(accel=False) without
    attitude, bit for bit (gyro values, stamps, availability, seq); None with a fault schedule."""
    rng = np.random.default_rng(4)
    omega = rng.normal(0.0, 0.01, (600, 3))
    omega[::41] *= 5000.0  # some saturated samples
    f = np.tile([0.0, 0.0, G0], (600, 1))
    cfg = dataclasses.replace(ImuConfig(), latency_s=0.0123)
    a, b = Imu(cfg), Imu(cfg)
    for k, m in ((0, 5), (5, 1), (6, 7), (13, 587)):
        ts = 0.01 * np.arange(k, k + m)
        ref = a.sample_block(ts, omega[k : k + m], f[k : k + m], accel=False)
        st, ta, seq, gyro = b.sample_gyro_block(ts, omega[k : k + m])
        assert np.array_equal(gyro, ref.angular_velocity)
        assert st == ref.stamp.tolist() and ta == ref.t_available.tolist()
        assert seq == ref.seq.tolist() and ref.valid.all()
    assert ta[0] > st[0]  # the latency was applied
    assert Imu(ImuConfig(faults=_BLOCK_FAULTS)).sample_gyro_block([0.0], omega[:1]) is None
