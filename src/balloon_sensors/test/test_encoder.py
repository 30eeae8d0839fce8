"""Rotary encoder: exact quantization step, wrap of the raw counts, decode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from balloon_sensors.config import EncoderConfig
from balloon_sensors.encoder import RotaryEncoder
from balloon_sensors.star_tracker import ARCSEC


@pytest.mark.parametrize("counts_per_rev", [2**20, 2**16, 1_000_000])
def test_quantization_step_is_exact(counts_per_rev):
    enc = RotaryEncoder(EncoderConfig(counts_per_rev=counts_per_rev))
    r = 2.0 * math.pi / counts_per_rev
    assert enc.resolution == r
    # A fine ramp over 200 counts, 37 points per count, about a non-zero angle.
    theta = 0.01 + np.arange(200 * 37) * (r / 37.0)
    counts = np.array([enc.sample(0.0, [th, -th]).counts for th in theta])
    angle = np.array([enc.sample(0.0, [th, -th]).angle for th in theta])
    # Every step of the staircase is exactly one count, and one resolution in angle.
    steps = np.diff(counts[:, 0])
    assert set(np.unique(steps)) == {0, 1}
    assert np.sum(steps) == round(theta[-1] / r) - round(theta[0] / r)
    levels = np.unique(angle[:, 0])
    np.testing.assert_allclose(np.diff(levels), r, rtol=1e-9, atol=0)
    np.testing.assert_allclose(levels / r, np.round(levels / r), rtol=0, atol=1e-6)  # k * r
    # Rounding quantizer: error within half a count, both axes.
    assert np.max(np.abs(angle[:, 0] - theta)) <= 0.5 * r * (1 + 1e-9)
    assert np.max(np.abs(angle[:, 1] + theta)) <= 0.5 * r * (1 + 1e-9)


def test_default_resolution_about_a_couple_of_arcsec():
    enc = RotaryEncoder()
    assert enc.resolution / ARCSEC == pytest.approx(1.2359, abs=1e-4)
    m = enc.sample(0.0, [0.0, 0.0])
    np.testing.assert_allclose(m.variance, enc.resolution**2 / 12.0)


def test_raw_counts_wrap_modulo_range_and_decode():
    n = 2**20
    enc = RotaryEncoder(EncoderConfig(counts_per_rev=n, zero_offset_counts=(0, n - 10)))
    r = enc.resolution
    m = enc.sample(0.0, [-3 * r, 15 * r])
    assert m.counts[0] == n - 3  # negative angle: counts wrap below zero
    assert m.counts[1] == 5  # zero offset near the top: wraps above the range
    np.testing.assert_allclose(m.angle, [-3 * r, 15 * r], rtol=1e-12)
    assert m.counts.dtype == np.int64 and np.all((m.counts >= 0) & (m.counts < n))
    # Angles beyond +-pi decode into [-pi, pi).
    m = enc.sample(0.0, [math.pi + 2 * r, -math.pi - 2 * r])
    np.testing.assert_allclose(m.angle, [-math.pi + 2 * r, math.pi - 2 * r], rtol=1e-12)


def test_read_noise_adds_to_quantization():
    enc = RotaryEncoder(EncoderConfig(noise_std_counts=3.0, seed=5))
    err = np.array([enc.sample(0.0, [0.0, 0.0]).angle for _ in range(4000)]) / enc.resolution
    expected = math.sqrt(9.0 + 1.0 / 12.0)
    np.testing.assert_allclose(err.std(axis=0), expected, rtol=0.05)


@pytest.mark.parametrize("noise", [0.0, 0.7])
def test_scalar_path_equals_numpy_path(noise):
    """The no-fault scalar path of sample() = the general numpy path, bit for bit (counts and
    angles; wrapped angles, half-count ties, read noise, zero offsets near the wrap)."""
    import dataclasses

    cfg = dataclasses.replace(
        EncoderConfig(), noise_std_counts=noise, zero_offset_counts=(12345, 1048000)
    )
    fast, ref = RotaryEncoder(cfg), RotaryEncoder(cfg)
    assert fast._plain
    ref._plain = False
    rng = np.random.default_rng(3)
    half = (np.arange(-200, 200)[:, None] + 0.5) * fast.resolution * np.ones((1, 2))
    theta = np.concatenate(
        [rng.normal(0, 0.02, (2000, 2)), rng.uniform(-3.2, 3.2, (2000, 2)), half]
    )
    for i, th in enumerate(theta):
        a, b = fast.sample(0.05 * i, th), ref.sample(0.05 * i, th)
        assert np.array_equal(a.counts, b.counts) and np.array_equal(a.angle, b.angle), i
        assert a.counts.dtype == b.counts.dtype and a.angle.dtype == b.angle.dtype
        # every other field too (noise 0: the scalar path without the fault steps)
        for f in ("stamp", "t_available", "seq", "counts_per_rev", "resolution", "valid"):
            assert getattr(a, f) == getattr(b, f), f
        assert np.array_equal(a.variance, b.variance) and a.diag.faults == b.diag.faults
        assert np.array_equal(a.diag.truth["angle"], b.diag.truth["angle"])
        assert not (a.angle.flags.writeable or a.counts.flags.writeable)
