"""Absolute rotary encoders on the tether-to-payload joint (relative angles about payload x, y).

Model, per axis ``i`` with resolution ``r = 2 pi / counts_per_rev`` [rad/count]::

    counts_i = (round((theta_i + b_fault_i) / r + n_i) + zero_offset_i)  mod  counts_per_rev
    angle_i  = wrap_[-pi, pi)((counts_i - zero_offset_i) * r)

``theta`` [rad] is the true relative angle, ``n ~ N(0, noise_std_counts^2)`` an optional read noise
(default 0: pure quantization, error uniform in +-r/2). The raw ``counts`` wrap modulo the count
range (a small negative angle reads ``counts_per_rev - k``); ``angle`` is the decoded value the
flight software uses. Default 2^20 counts/rev = 1.236 arcsec/count ("a couple of arc seconds",
the paper). Output at the control rate (20 Hz), no latency by default.
A stuck fault freezes the raw counts (and so the angle); nan/inf faults act on ``angle`` only.
"""

from __future__ import annotations

import math

import numpy as np

from .config import EncoderConfig
from .faults import FaultSchedule, MessageFaults, ValueFaults
from .measurements import Diagnostics, EncoderMeasurement, frozen_array
from .timing import SampleClock, round_up_to_grid

__all__ = ["RotaryEncoder"]


class RotaryEncoder:
    """Seeded two-axis absolute encoder model (axis 0: payload x, axis 1: payload y).

    Parameters
    ----------
    config:
        :class:`~balloon_sensors.config.EncoderConfig` (defaults when None).
    rng:
        Noise generator; default ``numpy.random.default_rng(config.seed)``.
    faults:
        :class:`FaultSchedule` (channel ``all``, axes 0-1); default parsed from ``config.faults``.
    """

    def __init__(
        self,
        config: EncoderConfig | None = None,
        rng: np.random.Generator | None = None,
        faults: FaultSchedule | None = None,
    ) -> None:
        self.config = cfg = config if config is not None else EncoderConfig()
        self._rng = rng if rng is not None else np.random.default_rng(cfg.seed)
        self.faults = (
            faults
            if faults is not None
            else FaultSchedule(cfg.faults, n_axes=2, sensor="encoder.faults")
        )
        self.counts_per_rev = cfg.counts_per_rev
        self.resolution = 2.0 * math.pi / cfg.counts_per_rev  # [rad/count]
        self.period = 1.0 / cfg.rate_hz
        self.clock = SampleClock(self.period)
        self._zero = np.array(cfg.zero_offset_counts, dtype=np.int64)
        self._zero_list = [int(v) for v in self._zero]
        var = self.resolution**2 * (1.0 / 12.0 + cfg.noise_std_counts**2)
        self._variance = frozen_array([var, var])
        self._value_faults = ValueFaults(self.faults)
        self._message_faults = MessageFaults(self.faults, "all", self.period)
        self._plain = not self.faults.faults  # no fault scheduled: the scalar path of sample()
        self._seq = 0

    def due(self, t: float) -> bool:
        """True when a reading is due at ``t`` (consumes the slot; call once per plant step)."""
        return self.clock.due(t)

    def _sample_plain(self, t: float, seq: int, theta: np.ndarray, th: list) -> EncoderMeasurement:
        """:meth:`sample` without faults and read noise, finite angles: the scalar path below
        with the no-fault steps (no names, no dropout, stamp t) and the zero noise folded in
        (``x + 0.0`` is ``x`` for finite x; tested bit for bit against the general path)."""
        n, res, z0 = self.counts_per_rev, self.resolution, self._zero_list
        c = [(round((th[i] + 0.0) / res + 0.0) + z0[i]) % n for i in range(2)]
        counts = np.array(c, dtype=np.int64)
        angle = np.array([((c[i] - z0[i] + n // 2) % n - n // 2) * res for i in range(2)])
        counts.flags.writeable = False
        angle.flags.writeable = False
        return EncoderMeasurement(
            stamp=t,
            t_available=round_up_to_grid(
                t + self.config.latency_s, self.config.availability_grid_s
            ),
            seq=seq,
            angle=angle,
            counts=counts,
            counts_per_rev=n,
            resolution=res,
            variance=self._variance,
            valid=True,
            diag=Diagnostics((), {"angle": frozen_array(theta)}),
        )

    def counts_to_angle(self, counts: np.ndarray) -> np.ndarray:
        """Decode raw counts to angles [rad] in ``[-pi, pi)``."""
        n = self.counts_per_rev
        rel = np.mod(np.asarray(counts, dtype=np.int64) - self._zero + n // 2, n) - n // 2
        return rel * self.resolution

    def sample(self, t: float, angles: np.ndarray) -> EncoderMeasurement | None:
        """Read the true relative angles ``angles`` = (about x, about y) [rad] at ``t`` [s].

        Returns None while a dropout fault is active.
        """
        theta = np.asarray(angles, dtype=float)
        seq = self._seq
        self._seq += 1
        if self._plain and self.config.noise_std_counts <= 0.0 and theta.shape == (2,):
            th = theta.tolist()
            if math.isfinite(th[0]) and math.isfinite(th[1]):
                return self._sample_plain(t, seq, theta, th)
        noise = (
            self.config.noise_std_counts * self._rng.standard_normal(2)
            if self.config.noise_std_counts > 0.0
            else np.zeros(2)
        )
        names = self._value_faults.names(t) + self._message_faults.names(t)
        if self._message_faults.dropped(t):
            return None
        if self._plain and theta.shape == (2,) and np.isfinite(theta).all():
            # no fault: the same integer and float operations on the two axes as Python
            # scalars (round() rounds half to even like np.rint; % on ints is np.mod's sign)
            n, res = self.counts_per_rev, self.resolution
            th, nz, z0 = theta.tolist(), noise.tolist(), self._zero_list
            c = [(round((th[i] + 0.0) / res + nz[i]) + z0[i]) % n for i in range(2)]
            counts = np.array(c, dtype=np.int64)
            angle = np.array([((c[i] - z0[i] + n // 2) % n - n // 2) * res for i in range(2)])
            # new arrays of their final dtype: frozen in place (frozen_array would copy them)
            counts.flags.writeable = False
            angle.flags.writeable = False
            fresh = True
        else:
            fresh = False
            x = (theta + self._value_faults.bias(t, 2)) / self.resolution + noise
            counts = np.mod(np.rint(x).astype(np.int64) + self._zero, self.counts_per_rev)
            counts = self._value_faults.stuck(t, counts)
            angle = self._value_faults.corrupt(t, self.counts_to_angle(counts))
        stamp, t_avail = self._message_faults.timing(t, t, t + self.config.latency_s)
        t_avail = round_up_to_grid(t_avail, self.config.availability_grid_s)
        return EncoderMeasurement(
            stamp=stamp,
            t_available=t_avail,
            seq=seq,
            angle=angle if fresh else frozen_array(angle),
            counts=counts if fresh else frozen_array(counts, np.int64),
            counts_per_rev=self.counts_per_rev,
            resolution=self.resolution,
            variance=self._variance,
            valid=True,
            diag=Diagnostics(names, {"angle": frozen_array(theta)}),
        )
