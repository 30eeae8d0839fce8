"""IMU model: three FOG rate gyros, three MEMS accelerometers and a three-axis magnetometer.

Defaults: KVH 1775 class tactical FOG IMU (figures in ``docs/sensors.md``). Axes are the payload
body axes P (FLU); the IMU is sampled at ``rate_hz`` (100 Hz, every plant step).

Gyro / accelerometer triad, sample k (``x`` the true rate [rad/s] or specific force [m/s^2])::

    y_k = clip((I + S + M) x_k + b0 + b_k + w_k + b_fault,  +-range)
    b_k = a b_{k-1} + sigma_b sqrt(1 - a^2) u_k,   a = exp(-dt / T_c)   (first-order Gauss-Markov)
    w_k ~ N(0, N^2 / dt)                            (angle / velocity random walk N)

``S = diag(scale factor)``, ``M`` off-diagonal misalignment, ``b0`` turn-on bias. The
Gauss-Markov std is set from the data-sheet bias instability B (IEEE Std 952: the flicker floor
of the Allan deviation is 0.664 B) by matching the peak of the GM Allan deviation,
``0.6174 sigma_b`` at ``tau = 1.89 T_c``, to ``0.664 B``: ``sigma_b = 1.0755 B``. The initial
bias is drawn from the stationary distribution. The accelerometer input is the specific force at
the IMU point INCLUDING the gravity reaction (at rest, level: ``[0, 0, +g]``).

Magnetometer: ``B_P = C_PI @ B_I`` through a first-order low pass of bandwidth ``f_c`` (time
constant ``tau = 1 / (2 pi f_c)``), exact zero-order-hold discretisation
``m_k = e^{-dt/tau} m_{k-1} + (1 - e^{-dt/tau}) B_P,k-1`` (so a step reaches 63.2 % exactly one
tau later), plus bias and white noise of per-axis std ``|B| * mag_noise`` (the direction
accuracy). The filter starts settled on the first sample.

Noise is drawn in blocks from separate child generators (gyro white, gyro bias, accel white,
accel bias, mag), so :meth:`Imu.sample` and the vectorised :meth:`Triad.measure_block` use the
same code and produce the same numbers; dropouts do not shift later noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.signal import lfilter

from .config import ImuConfig
from .faults import FaultSchedule, MessageFaults, ValueFaults
from .measurements import (
    COVARIANCE_UNKNOWN,
    Diagnostics,
    ImuMeasurement,
    MagMeasurement,
    frozen_array,
)
from .timing import SampleClock, round_up_to_grid

__all__ = [
    "DEG",
    "G0",
    "GM_ADEV_PEAK",
    "GM_ADEV_PEAK_TAU",
    "Imu",
    "ImuBlock",
    "Triad",
    "gm_sigma_from_bias_instability",
    "misalignment_matrix",
]

DEG = math.pi / 180.0  # [rad]
G0 = 9.80665  # [m/s^2] standard gravity (unit "g" and "mg" of the data sheets)
GM_ADEV_PEAK = 0.6173642831  # [-] max over tau of ADEV(tau) / sigma_b of a first-order GM
GM_ADEV_PEAK_TAU = 1.8926177  # [-] tau / T_c at that maximum
BIAS_INSTABILITY_FLOOR = 0.664  # [-] ADEV floor / B for flicker noise (IEEE Std 952)
_BLOCK = 1024  # samples drawn per refill of the noise buffers


def gm_sigma_from_bias_instability(b: float) -> float:
    """Stationary std of the Gauss-Markov bias whose ADEV peak equals ``0.664 * b``."""
    return BIAS_INSTABILITY_FLOOR * b / GM_ADEV_PEAK


def misalignment_matrix(m: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """Off-diagonal matrix from ``[xy, xz, yx, yz, zx, zy]`` (rad)."""
    xy, xz, yx, yz, zx, zy = m
    return np.array([[0.0, xy, xz], [yx, 0.0, yz], [zx, zy, 0.0]])


@njit(cache=True)
def _triad_block(x, white, gm, turn_on, gain, fs):  # pragma: no cover - compiled
    """The arithmetic of :meth:`Triad.measure_block` without extra bias, element by element in
    the same order (no fastmath: bit-identical to numpy): y = x0 g0 + x1 g1 + x2 g2 + bias + w,
    bias = turn_on + gm + 0.0, clipped to +-fs."""
    n = x.shape[0]
    y = np.empty((n, 3))
    bias = np.empty((n, 3))
    sat = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        for j in range(3):
            b = turn_on[j] + gm[i, j] + 0.0
            v = x[i, 0] * gain[j, 0] + x[i, 1] * gain[j, 1] + x[i, 2] * gain[j, 2] + b
            v = v + white[i, j]
            if abs(v) > fs:
                sat[i] = True
            bias[i, j] = b
            y[i, j] = min(max(v, -fs), fs) if v == v else v  # NaN stays NaN (np.clip)
    return y, bias, sat


class Triad:
    """Error model of one three-axis inertial sensor (gyro or accelerometer), SI units.

    Parameters
    ----------
    dt:
        Sample period [s] (the discretisation of the white noise and of the GM bias).
    white_density:
        N [unit * sqrt(s)]: ADEV of the white noise is N / sqrt(tau); per-sample std N / sqrt(dt).
    bias_sigma, bias_tau:
        Stationary std [unit] and correlation time [s] of the Gauss-Markov bias.
    turn_on_bias, scale_factor, misalignment:
        Constant bias [unit] (3), scale-factor errors [-] (3), off-diagonal matrix [-] (3x3).
    full_scale:
        Output clip [unit].
    rng:
        Parent generator; two children are spawned (white noise, bias).
    """

    def __init__(
        self,
        *,
        dt: float,
        white_density: float,
        bias_sigma: float,
        bias_tau: float,
        turn_on_bias: np.ndarray,
        scale_factor: np.ndarray,
        misalignment: np.ndarray,
        full_scale: float,
        rng: np.random.Generator,
    ) -> None:
        self.dt = dt
        self.white_std = white_density / math.sqrt(dt)
        self.bias_sigma = bias_sigma
        self.bias_tau = bias_tau
        self._a = math.exp(-dt / bias_tau)
        self._drive = bias_sigma * math.sqrt(1.0 - self._a**2)
        self.turn_on_bias = np.asarray(turn_on_bias, dtype=float)
        self.gain = np.eye(3) + np.diag(scale_factor) + np.asarray(misalignment, dtype=float)
        self._columns = [self.gain[:, k].copy() for k in range(3)]  # y = sum_k x_k * gain[:, k]
        self._column_lists = [c.tolist() for c in self._columns]
        self._turn_on = self.turn_on_bias.tolist()
        self.full_scale = full_scale
        self._rng_white, self._rng_bias = rng.spawn(2)
        self._bias = bias_sigma * self._rng_bias.standard_normal(3)  # GM state, last sample
        self._buf_white = np.empty((0, 3))
        self._buf_bias = np.empty((0, 3))
        self._i = 0  # next unused row of the array buffers
        self._lists: tuple[list[list[float]], list[list[float]]] | None = None  # measure_one
        self._li = 0  # next unused row of the lists

    def _draw(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        white = self.white_std * self._rng_white.standard_normal((n, 3))
        u = self._rng_bias.standard_normal((n, 3))
        bias, _ = lfilter(
            [self._drive], [1.0, -self._a], u, axis=0, zi=(self._a * self._bias)[None, :]
        )
        self._bias = bias[-1].copy()
        return white, bias

    def _take(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Next ``n`` rows of (white noise, GM bias), from the buffer then fresh blocks."""
        if self._lists is not None:  # rows converted for measure_one but not used yet
            lw, lb = self._lists
            self._buf_white = np.array(lw[self._li :], dtype=float).reshape(-1, 3)
            self._buf_bias = np.array(lb[self._li :], dtype=float).reshape(-1, 3)
            self._i = 0
            self._lists = None
        avail = self._buf_white.shape[0] - self._i
        if avail < n:
            w_new, b_new = self._draw(max(n - avail, _BLOCK))
            self._buf_white = np.concatenate([self._buf_white[self._i :], w_new])
            self._buf_bias = np.concatenate([self._buf_bias[self._i :], b_new])
            self._i = 0
        sl = slice(self._i, self._i + n)
        self._i += n
        return self._buf_white[sl], self._buf_bias[sl]

    def measure_block(
        self, x: np.ndarray, extra_bias: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised measurement of ``x`` (n, 3) at consecutive samples.

        Returns (y (n, 3), total bias (n, 3), saturated (n,) bool). Same arithmetic, in the same
        order, as :meth:`measure_one`, so both give identical numbers.
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        white, gm = self._take(x.shape[0])
        if isinstance(extra_bias, float) and extra_bias == 0.0 and x.shape[1] == 3:
            # the same arithmetic compiled (small blocks: numpy's per-call cost dominates)
            return _triad_block(
                np.ascontiguousarray(x),
                np.ascontiguousarray(white),
                np.ascontiguousarray(gm),
                self.turn_on_bias,
                self.gain,
                self.full_scale,
            )
        bias = self.turn_on_bias + gm + extra_bias
        g = self._columns
        y = x[:, 0:1] * g[0] + x[:, 1:2] * g[1] + x[:, 2:3] * g[2] + bias + white
        sat = np.any(np.abs(y) > self.full_scale, axis=1)
        return np.clip(y, -self.full_scale, self.full_scale), bias, sat

    def measure_one(
        self, x: np.ndarray, extra_bias: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """One sample of :meth:`measure_block`: (y (3,), total bias (3,), saturated).

        The per-sample path of the IMU: the same operations in the same order on Python floats
        (about 5x faster than numpy on 3-vectors), hence bit-identical to :meth:`measure_block`.
        """
        if self._lists is None or self._li >= len(self._lists[0]):
            if self._i >= self._buf_white.shape[0]:
                self._buf_white, self._buf_bias = self._draw(_BLOCK)
                self._i = 0
            rest = slice(self._i, None)
            self._lists = (self._buf_white[rest].tolist(), self._buf_bias[rest].tolist())
            self._li = 0
            self._i = self._buf_white.shape[0]
        w = self._lists[0][self._li]
        gm = self._lists[1][self._li]
        self._li += 1
        x0, x1, x2 = x.tolist() if isinstance(x, np.ndarray) else (float(v) for v in x)
        e = (0.0, 0.0, 0.0) if isinstance(extra_bias, float) else tuple(extra_bias.tolist())
        t = self._turn_on
        g0, g1, g2 = self._column_lists
        bias = [t[j] + gm[j] + e[j] for j in range(3)]
        y = [x0 * g0[j] + x1 * g1[j] + x2 * g2[j] + bias[j] + w[j] for j in range(3)]
        fs = self.full_scale
        sat = abs(y[0]) > fs or abs(y[1]) > fs or abs(y[2]) > fs
        if sat:
            y = [min(max(v, -fs), fs) for v in y]
        return np.array(y), np.array(bias), sat

    @property
    def covariance(self) -> np.ndarray:
        """Per-sample white-noise covariance, row-major 9 floats."""
        return np.diag(np.full(3, self.white_std**2)).ravel()


class Imu:
    """Seeded IMU (gyros, accelerometers, magnetometer) sampled at ``config.rate_hz``.

    Parameters
    ----------
    config:
        :class:`~balloon_sensors.config.ImuConfig` (defaults when None).
    rng:
        Parent generator (default ``default_rng(config.seed)``); five children are spawned.
    faults:
        :class:`FaultSchedule` with the IMU channels; default parsed from ``config.faults``.
    """

    def __init__(
        self,
        config: ImuConfig | None = None,
        rng: np.random.Generator | None = None,
        faults: FaultSchedule | None = None,
    ) -> None:
        self.config = cfg = config if config is not None else ImuConfig()
        rng = rng if rng is not None else np.random.default_rng(cfg.seed)
        self.faults = (
            faults
            if faults is not None
            else FaultSchedule(cfg.faults, channels="imu", n_axes=3, sensor="imu.faults")
        )
        self.period = dt = 1.0 / cfg.rate_hz
        self.clock = SampleClock(self.period)
        rng_gyro, rng_accel, self._rng_mag = rng.spawn(3)
        deg_h = DEG / 3600.0
        self.gyro = Triad(
            dt=dt,
            white_density=cfg.gyro_arw_deg_rt_h * DEG / 60.0,
            bias_sigma=gm_sigma_from_bias_instability(cfg.gyro_bias_instability_deg_h * deg_h),
            bias_tau=cfg.gyro_bias_corr_time_s,
            turn_on_bias=np.asarray(cfg.gyro_bias_turn_on_deg_h) * deg_h,
            scale_factor=np.asarray(cfg.gyro_scale_factor_ppm) * 1e-6,
            misalignment=misalignment_matrix(np.asarray(cfg.gyro_misalignment_urad) * 1e-6),
            full_scale=cfg.gyro_range_deg_s * DEG,
            rng=rng_gyro,
        )
        mg = 1e-3 * G0
        self.accel = Triad(
            dt=dt,
            white_density=cfg.accel_vrw_mg_rt_hz * mg,
            bias_sigma=gm_sigma_from_bias_instability(cfg.accel_bias_instability_mg * mg),
            bias_tau=cfg.accel_bias_corr_time_s,
            turn_on_bias=np.asarray(cfg.accel_bias_turn_on_mg) * mg,
            scale_factor=np.asarray(cfg.accel_scale_factor_ppm) * 1e-6,
            misalignment=misalignment_matrix(np.asarray(cfg.accel_misalignment_urad) * 1e-6),
            full_scale=cfg.accel_range_g * G0,
            rng=rng_accel,
        )
        az = cfg.mag_x_I_azimuth_deg * DEG
        c_i_enu = np.array(
            [[math.cos(az), math.sin(az), 0.0], [-math.sin(az), math.cos(az), 0.0], [0, 0, 1.0]]
        )
        self.mag_field_I = c_i_enu @ (np.asarray(cfg.mag_field_enu_nT) * 1e-9)  # [T]
        self.mag_tau = 1.0 / (2.0 * math.pi * cfg.mag_bandwidth_hz)  # [s]
        self._mag_a = math.exp(-dt / self.mag_tau)
        self.mag_sigma = float(np.linalg.norm(self.mag_field_I)) * cfg.mag_noise_deg * DEG  # [T]
        self._mag_bias = np.asarray(cfg.mag_bias_nT) * 1e-9
        self._mag_state: np.ndarray | None = None
        self._mag_buf = np.empty((0, 3))
        self._mag_i = 0
        self._mag_input: np.ndarray | None = None
        self._mag_cov = frozen_array(np.diag(np.full(3, self.mag_sigma**2)).ravel())
        self._gyro_cov = frozen_array(self.gyro.covariance)
        self._accel_cov = frozen_array(self.accel.covariance)
        self._f_gyro = ValueFaults(self.faults, "gyro")
        self._f_accel = ValueFaults(self.faults, "accel")
        self._f_mag = ValueFaults(self.faults, "mag")
        self._m_imu = MessageFaults(self.faults, "imu", self.period)
        self._m_mag = MessageFaults(self.faults, "mag", self.period)
        self._seq = 0

    def due(self, t: float) -> bool:
        """True when a sample is due at ``t`` (consumes the slot; call once per plant step)."""
        return self.clock.due(t)

    def _times(self, t: float, m: MessageFaults) -> tuple[float, float]:
        stamp, t_avail = m.timing(t, t, t + self.config.latency_s)
        return stamp, round_up_to_grid(t_avail, self.config.availability_grid_s)

    def _mag_step(self, b_p: np.ndarray) -> np.ndarray:
        """Advance the first-order filter by one sample (ZOH on the previous input)."""
        if self._mag_state is None or self._mag_input is None:
            self._mag_state = b_p.copy()
        else:
            a = self._mag_a
            self._mag_state = a * self._mag_state + (1.0 - a) * self._mag_input
        self._mag_input = b_p.copy()
        return self._mag_state

    def _mag_noise(self) -> np.ndarray:
        if self._mag_i >= self._mag_buf.shape[0]:
            self._mag_buf = self.mag_sigma * self._rng_mag.standard_normal((_BLOCK, 3))
            self._mag_i = 0
        self._mag_i += 1
        return self._mag_buf[self._mag_i - 1]

    def sample(
        self,
        t: float,
        omega_P: np.ndarray,
        f_P: np.ndarray,
        C_PI: np.ndarray,
    ) -> tuple[ImuMeasurement | None, MagMeasurement | None]:
        """Sample at ``t`` [s]: true body rate ``omega_P`` [rad/s], specific force ``f_P``
        [m/s^2] (incl. gravity reaction) and attitude ``C_PI``.

        Returns (imu, mag); each is None while a dropout fault acts on its message.
        """
        seq = self._seq
        self._seq += 1
        return self._sample_imu(t, seq, omega_P, f_P), self._sample_mag(t, seq, C_PI)

    def _sample_imu(
        self, t: float, seq: int, omega_P: np.ndarray, f_P: np.ndarray
    ) -> ImuMeasurement | None:
        """The gyro + accelerometer part of :meth:`sample` (own generators and faults)."""
        omega = np.array(omega_P, dtype=float)
        f = np.array(f_P, dtype=float)
        gyro, gyro_bias, gyro_sat = self.gyro.measure_one(omega, self._f_gyro.bias(t, 3))
        accel, accel_bias, accel_sat = self.accel.measure_one(f, self._f_accel.bias(t, 3))
        if self._m_imu.dropped(t):
            return None
        g = self._f_gyro.corrupt(t, self._f_gyro.stuck(t, gyro))
        a = self._f_accel.corrupt(t, self._f_accel.stuck(t, accel))
        stamp, t_avail = self._times(t, self._m_imu)
        names = self._f_gyro.names(t) + self._f_accel.names(t) + self._m_imu.names(t)
        return ImuMeasurement(
            stamp=stamp,
            t_available=t_avail,
            seq=seq,
            angular_velocity=_ro(g),
            angular_velocity_covariance=self._gyro_cov,
            linear_acceleration=_ro(a),
            linear_acceleration_covariance=self._accel_cov,
            gyro_saturated=gyro_sat,
            accel_saturated=accel_sat,
            diag=Diagnostics(
                tuple(dict.fromkeys(names)) if names else (),
                {
                    "angular_velocity": _ro(omega),
                    "specific_force": _ro(f),
                    "gyro_bias": _ro(gyro_bias),
                    "accel_bias": _ro(accel_bias),
                },
            ),
        )

    def _sample_mag(self, t: float, seq: int, C_PI: np.ndarray) -> MagMeasurement | None:
        """The magnetometer part of :meth:`sample` (own generator, filter state and faults)."""
        b_true = np.asarray(C_PI, dtype=float) @ self.mag_field_I
        filtered = self._mag_step(b_true)
        mag = filtered + self._mag_bias + self._f_mag.bias(t, 3) + self._mag_noise()
        if self._m_mag.dropped(t):
            return None
        m = self._f_mag.corrupt(t, self._f_mag.stuck(t, mag))
        stamp, t_avail = self._times(t, self._m_mag)
        names = self._f_mag.names(t) + self._m_mag.names(t)
        return MagMeasurement(
            stamp=stamp,
            t_available=t_avail,
            seq=seq,
            magnetic_field=_ro(m),
            covariance=self._mag_cov,
            diag=Diagnostics(
                tuple(dict.fromkeys(names)) if names else (),
                {"magnetic_field": _ro(b_true), "filtered": _ro(filtered.copy())},
            ),
        )

    def sample_gyro_block(self, t, omega_P: np.ndarray):
        """Gyro samples at the times ``t`` (n,) (each due, in order) without a fault schedule:
        (stamps, t_available, seq (lists), angular_velocity (n, 3)), the same numbers as
        :meth:`sample_block` with ``C_PI`` None and ``accel`` False (bit for bit: the same
        gyro call, stamps and sequence numbers; tested), without building the block. None
        (nothing sampled) when a fault schedule is set: use :meth:`sample_block` then."""
        if self.faults.faults:
            return None
        ts = [float(v) for v in np.asarray(t, dtype=float).ravel()]
        n = len(ts)
        omega = np.array(omega_P, dtype=float).reshape(n, 3)
        seq = list(range(self._seq, self._seq + n))
        self._seq += n
        lat, grid = self.config.latency_s, self.config.availability_grid_s
        gyro = self.gyro.measure_block(omega)[0]
        return ts, [round_up_to_grid(x + lat, grid) for x in ts], seq, gyro

    def sample_block(
        self,
        t: np.ndarray,
        omega_P: np.ndarray,
        f_P: np.ndarray,
        C_PI: np.ndarray | None = None,
        accel: bool = True,
    ) -> ImuBlock:
        """Samples at the times ``t`` (n,) (each due, in order), ``omega_P`` and ``f_P`` (n, 3),
        ``C_PI`` (n, 3, 3): the same numbers as :meth:`sample` called at each time in turn
        (bit-identical, faults included; noise drawn from the same blocks), as arrays instead
        of one message object per sample. ``C_PI`` None: the magnetometer is not sampled (its
        filter, noise and fault state stay where they are; do not mix with :meth:`sample`
        calls that expect its stream then), which is what a gyro-only consumer (the in-process
        runner: the flight software reads no magnetometer) needs. ``accel`` False (honoured
        without a fault schedule only): the accelerometers are not sampled either (their own
        generators and state stay where they are; the block's accelerometer fields are NaN /
        False); the gyro stream is unchanged (its generators are its own).
        """
        ts = [float(v) for v in np.asarray(t, dtype=float).ravel()]
        n = len(ts)
        omega = np.array(omega_P, dtype=float).reshape(n, 3)
        f = np.array(f_P, dtype=float).reshape(n, 3)
        seq = np.arange(self._seq, self._seq + n, dtype=np.int64)
        self._seq += n
        lat, grid = self.config.latency_s, self.config.availability_grid_s
        if not self.faults.faults:
            # no fault: measure_block is the vectorised measure_one (same arithmetic)
            gyro, gyro_bias, gyro_sat = self.gyro.measure_block(omega)
            if accel:
                acc, accel_bias, accel_sat = self.accel.measure_block(f)
            else:  # read-only NaN rows, one per block size
                acc = _NAN_ROWS.get(n)
                if acc is None:
                    acc = _NAN_ROWS.setdefault(n, _ro(np.full((n, 3), np.nan)))
                accel_bias = acc
                accel_sat = np.zeros(n, dtype=bool)
            blk = ImuBlock(
                t=np.array(ts),
                stamp=np.array(ts),
                t_available=np.array([round_up_to_grid(x + lat, grid) for x in ts]),
                seq=seq,
                valid=np.ones(n, dtype=bool),
                angular_velocity=gyro,
                linear_acceleration=acc,
                gyro_bias=gyro_bias,
                accel_bias=accel_bias,
                gyro_saturated=gyro_sat,
                accel_saturated=accel_sat,
                angular_velocity_covariance=self._gyro_cov,
                linear_acceleration_covariance=self._accel_cov,
            )
        else:
            rows = [self._sample_imu(ts[i], int(seq[i]), omega[i], f[i]) for i in range(n)]
            nan3 = np.full(3, np.nan)

            def col(name: str, default: np.ndarray) -> np.ndarray:
                return np.array([default if m is None else getattr(m, name) for m in rows])

            def dcol(name: str) -> np.ndarray:
                return np.array([nan3 if m is None else m.diag.truth[name] for m in rows])

            blk = ImuBlock(
                t=np.array(ts),
                stamp=np.array([math.nan if m is None else m.stamp for m in rows]),
                t_available=np.array([math.nan if m is None else m.t_available for m in rows]),
                seq=seq,
                valid=np.array([m is not None for m in rows], dtype=bool),
                angular_velocity=col("angular_velocity", nan3).reshape(n, 3),
                linear_acceleration=col("linear_acceleration", nan3).reshape(n, 3),
                gyro_bias=dcol("gyro_bias").reshape(n, 3),
                accel_bias=dcol("accel_bias").reshape(n, 3),
                gyro_saturated=np.array([m is not None and m.gyro_saturated for m in rows]),
                accel_saturated=np.array([m is not None and m.accel_saturated for m in rows]),
                angular_velocity_covariance=self._gyro_cov,
                linear_acceleration_covariance=self._accel_cov,
            )
        if C_PI is not None:
            c = np.asarray(C_PI, dtype=float).reshape(n, 3, 3)
            mags = [self._sample_mag(ts[i], int(seq[i]), c[i]) for i in range(n)]
            blk.mag_valid = np.array([m is not None for m in mags], dtype=bool)
            blk.magnetic_field = np.array(
                [np.full(3, np.nan) if m is None else m.magnetic_field for m in mags]
            ).reshape(n, 3)
        return blk


@dataclass
class ImuBlock:
    """Rows of :meth:`Imu.sample_block` (row i = the i-th sample). ``valid`` false: the imu
    message of that sample was dropped (its values are NaN, like the None of :meth:`sample`).
    Stamps / availability / seq / values / saturation flags as the fields of
    :class:`~.measurements.ImuMeasurement`; ``gyro_bias``, ``accel_bias``: ground truth (total
    bias incl. bias-jump faults; never for the flight software). ``magnetic_field``,
    ``mag_valid``: only when ``C_PI`` was given."""

    t: np.ndarray
    stamp: np.ndarray
    t_available: np.ndarray
    seq: np.ndarray
    valid: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    gyro_saturated: np.ndarray
    accel_saturated: np.ndarray
    angular_velocity_covariance: np.ndarray
    linear_acceleration_covariance: np.ndarray
    magnetic_field: np.ndarray | None = None
    mag_valid: np.ndarray | None = None


_NAN_ROWS: dict[int, np.ndarray] = {}  # sample_block(accel=False): the accelerometer fields


def _ro(a: np.ndarray) -> np.ndarray:
    """Mark a freshly computed array read-only (no copy)."""
    a.flags.writeable = False
    return a


# sensor_msgs/Imu has an orientation field the IMU does not fill: covariance[0] = -1.
ORIENTATION_COVARIANCE_UNKNOWN = np.array([COVARIANCE_UNKNOWN] + [0.0] * 8)
ORIENTATION_COVARIANCE_UNKNOWN.flags.writeable = False
