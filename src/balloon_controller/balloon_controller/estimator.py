"""Kalman state estimator on the reduced model (one filter per axis), with delayed star tracker.

State of one axis (pitch shown; roll uses phi and delta_2)::

    x = [theta_B, theta_T, theta_P, delta_1, (xi_1), <rates of the same>, b_gyro]

``b_gyro`` is the bias of the gyro about that payload axis (random walk). The model is the
reduced model of :mod:`balloon_controller.lqr`, sampled with zero-order hold on the IMU period
(``x_{k+1} = F x_k + Gam u_k + w_k``); process noise is a white horizontal force on the balloon
(entering through E), a small white angular acceleration and an actuator acceleration noise.

Measurements (linearized about the hanging equilibrium, small angles)
--------------------------------------------------------------------
* gyro (inner loop, every IMU sample): ``omega_P = theta_P_dot + b`` (pitch: payload y axis,
  roll: payload x axis);
* star tracker (outer loop, 4 Hz, delayed): payload Euler angles (paper 3-2-1) from the
  quaternion ``q_IP``; the frame is fused AT ITS EXPOSURE TIME by buffer-and-replay: the filter
  keeps a snapshot of (x, P) and the measurements of each IMU step for ``star_max_latency_s``,
  rewinds to the exposure step, applies the frame and re-runs the later steps with their stored
  inputs and measurements. The result equals an undelayed filter fed the same data in stamp order;
* encoder: tether angle relative to the payload, ``theta_T - theta_P``;
* actuator: ``delta``, ``delta_dot`` (known without estimation, fused with a tiny variance).

Order of operations at one IMU step t (also on replay): predict from the previous step with the
command in force, then the updates stamped t in arrival order (sequential scalar updates, Joseph
form; order-independent for a linear filter).

Input checks: NaN/inf, ``valid`` false, gyro beyond ``gyro_range``, angles beyond
``angle_range``, IMU stamps not increasing, frames older than the replay buffer, readings stamped
more than ``max_future_stamp_s`` after the tick that delivers them (:func:`feed_canonical` sets
``now``), and ages
(IMU, encoder, actuator, star tracker: ``star_timeout_periods`` periods) make the estimate
invalid with a reason. Rejected inputs are never fused.

Fault detection (docs/control.md, "Fault detection"): faults that pass the input checks are
caught by consistency monitors, each of which makes the estimate invalid with a reason naming the
sensor while it is active:

* innovation monitor: the normalised innovation squared (NIS) of every star tracker frame and
  encoder reading, summed per axis over the last ``nis_window`` of them (chi-square with
  ``nis_window`` dof), above ``nis_star_threshold`` / ``nis_encoder_threshold``; the encoder
  innovation is evaluated against ``S + v_model``, the variance of its prediction error under the
  stated model uncertainty (:class:`~balloon_controller.fdir.EncoderModelError`). On the rising
  edge of a star alarm the gyro bias variance of that axis is raised by
  ``nis_bias_reset_sigma^2`` (an event stored with the measurements, so a replay re-applies it):
  the filter re-estimates a jumped bias in a few frames instead of ~15 s;
* gyro bias out of family: ``|b_hat| > gyro_bias_max`` on an axis;
* stuck encoder: the same reading on both axes for ``encoder_stuck_samples`` samples while the
  payload angle (gyro + star) moved by more than ``encoder_stuck_motion_lsb`` quantization
  steps; the frozen readings are then rejected ("encoder stuck") until the value changes.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from .fdir import EncoderModelError
from .kf_kernels import PREDICT, all_finite, kf_predict, kf_program, kf_program_pair, kf_update
from .lqr import ReducedModel
from .params import EstimatorParams

__all__ = [
    "AxisFilter",
    "Estimate",
    "Estimator",
    "TruthEstimator",
    "euler321_from_quaternion",
    "feed_canonical",
    "gyro_variance",
    "tilt_from_axes",
]

_EPS_T = 1e-6


def _abs_max(a: np.ndarray) -> float:
    """``np.max(np.abs(a))`` (finite values: Python's max of the same floats for a 1-D array)."""
    return max(map(abs, a.tolist())) if a.ndim == 1 and a.size else np.abs(a).max()


def euler321_from_quaternion(q_xyzw: np.ndarray) -> tuple[float, float, float]:
    """(phi, theta, psi) of the paper's 3-2-1 sequence from ``q_IP`` (Hamilton, scalar last).

    ``C_IP = R(q)`` and ``C_PI = C_IP^T``; ``theta = -asin(C_PI[0,2])``,
    ``phi = atan2(C_PI[1,2], C_PI[2,2])``, ``psi = atan2(C_PI[0,1], C_PI[0,0])``.
    """
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        return (math.nan, math.nan, math.nan)
    x, y, z, w = x / n, y / n, z / n, w / n
    # C_IP = R(q); C_PI[i, j] = C_IP[j, i]
    c_ip_20 = 2 * (x * z - w * y)  # C_PI[0,2]
    c_ip_21 = 2 * (y * z + w * x)  # C_PI[1,2]
    c_ip_22 = 1 - 2 * (x * x + y * y)  # C_PI[2,2]
    c_ip_10 = 2 * (x * y + w * z)  # C_PI[0,1]
    c_ip_00 = 1 - 2 * (y * y + z * z)  # C_PI[0,0]
    theta = -math.asin(max(-1.0, min(1.0, c_ip_20)))
    phi = math.atan2(c_ip_21, c_ip_22)
    psi = math.atan2(c_ip_10, c_ip_00)
    return phi, theta, psi


def tilt_from_axes(
    phi: float,
    theta: float,
    s_phi: float,
    s_theta: float,
    phi_dot: float,
    theta_dot: float,
    s_phi_dot: float,
    s_theta_dot: float,
) -> tuple[float, float, float, float]:
    """Small-angle tilt and tilt rate with conservative 1-sigma (root-sum-square of axes).

    tilt = sqrt(phi^2 + theta^2) (= arccos(C_PI[2,2]) to second order), rate =
    sqrt(phi_dot^2 + theta_dot^2); sigma = sqrt(s_a^2 + s_b^2) bounds the linearized sigma and
    does not vanish at zero tilt.
    """
    return (
        math.hypot(phi, theta),
        math.hypot(s_phi, s_theta),
        math.hypot(phi_dot, theta_dot),
        math.hypot(s_phi_dot, s_theta_dot),
    )


@dataclass
class Estimate:
    """Estimator output at time t (both axes)."""

    t: float
    names: dict[str, tuple[str, ...]]  # per axis
    x: dict[str, np.ndarray]  # per axis, reduced state (without the gyro bias)
    P: dict[str, np.ndarray]  # per axis, covariance of x
    bias: dict[str, float]
    tilt: float
    tilt_sigma: float
    tilt_rate: float
    tilt_rate_sigma: float
    valid: bool
    reason: str
    perfect_measurement: bool
    ages: dict[str, float] = field(default_factory=dict)


# the compiled predict / scalar update (shared with the batched programs of kf_kernels, so the
# one-at-a-time and the batched paths run the same machine code)
_kf_predict = kf_predict
_kf_update = kf_update


class AxisFilter:
    """Linear Kalman filter of one axis (compact own implementation, Joseph-form updates)."""

    def __init__(self, rm: ReducedModel, p: EstimatorParams, dt: float) -> None:
        n = rm.n
        self.rm = rm
        self.n = n + 1  # + gyro bias
        self.dt = dt
        A = np.zeros((self.n, self.n))
        A[:n, :n] = rm.A
        Bc = np.zeros((self.n, 1))
        Bc[:n] = rm.B
        Qc = np.zeros((self.n, self.n))
        Er = np.zeros((self.n, 3))
        Er[:n] = rm.E
        Qc += p.force_sigma**2 * (Er @ Er.T)
        ncoord = n // 2
        names = rm.state_names
        for i, r in enumerate(rm.roles):
            rate = ncoord + i
            if r == "delta":
                Qc[rate, rate] += p.actuator_accel_sigma**2
            else:
                Qc[rate, rate] += p.accel_sigma**2
            if r == "payload":
                # the gyro measures this rate; the model's prediction of it is off by the model
                # error times the lean, so the filter must follow the gyro, not the model
                Qc[rate, rate] += p.payload_accel_sigma**2
        Qc[n, n] = p.gyro_bias_rw**2
        self.F, self.Gam, self.Qd = _discretize(A, Bc, Qc, dt)
        c = rm.coords
        self.i_pay = names.index(c[2])
        self.i_pay_rate = names.index(c[2] + "_dot")
        self.i_tet = names.index(c[1])
        self.i_tet_rate = names.index(c[1] + "_dot")
        self.i_del = names.index(c[3])
        self.i_del_rate = names.index(c[3] + "_dot")
        self.i_bal = names.index(c[0])
        self.i_bal_rate = names.index(c[0] + "_dot")
        self.i_bias = n
        # the states the yaw-frame rotation turns (SHIFTS order), as a table for the programs
        self.s_idx = np.array(
            [self.i_tet, self.i_tet_rate, self.i_bal, self.i_bal_rate], dtype=np.int64
        )
        self.h = {
            "gyro": self._row({self.i_pay_rate: 1.0, self.i_bias: 1.0}),
            "star": self._row({self.i_pay: 1.0}),
            "encoder": self._row({self.i_tet: 1.0, self.i_pay: -1.0}),
            "act_pos": self._row({self.i_del: 1.0}),
            "act_vel": self._row({self.i_del_rate: 1.0}),
        }
        s0 = []
        for r in rm.roles:
            s0.append(
                {"delta": p.actuator_sigma_pos * 10, "xi": p.sigma0_xi}.get(r, p.sigma0_angle)
            )
        for r in rm.roles:
            s0.append(
                {"delta": p.actuator_sigma_vel * 10, "xi": p.sigma0_xi_rate}.get(r, p.sigma0_rate)
            )
        s0.append(p.gyro_bias_sigma0)
        self.P0 = np.diag(np.square(s0))
        self.x = np.zeros(self.n)
        self.P = self.P0.copy()

        self.hs = {
            k: (np.nonzero(h)[0].astype(np.int64), h[np.nonzero(h)[0]].copy())
            for k, h in self.h.items()
        }
        self.g = np.ascontiguousarray(self.Gam[:, 0])
        self.F = np.ascontiguousarray(self.F)
        self.Qd = np.ascontiguousarray(self.Qd)
        # measurement rows as tables for the compiled programs (code = position in KINDS,
        # len(KINDS) = the bias inflation of update("bias_inflate", ...))
        self.code = {k: i for i, k in enumerate(self.KINDS)}
        self.code["bias_inflate"] = len(self.KINDS)
        self.code.update(zip(self.SHIFTS, _SHIFT_CODES, strict=True))
        self.h_cnt = np.array([self.hs[k][0].shape[0] for k in self.KINDS], dtype=np.int64)
        w = int(self.h_cnt.max())
        self.h_idx = np.zeros((len(self.KINDS), w), dtype=np.int64)
        self.h_val = np.zeros((len(self.KINDS), w))
        for i, k in enumerate(self.KINDS):
            idx, val = self.hs[k]
            self.h_idx[i, : idx.shape[0]] = idx
            self.h_val[i, : idx.shape[0]] = val
        self.v_inf = np.zeros(self.n)
        self.v_inf[self.i_pay_rate] = self.v_inf[self.i_tet_rate] = 1.0
        self.v_inf[self.i_bias] = -1.0
        self.w_inf = np.zeros(self.n)
        self.w_inf[self.i_pay] = self.w_inf[self.i_tet] = 1.0
        # load/compile the numba kernels now, not inside the first control tick
        _kf_predict(self.x, self.P, self.F, self.g, self.Qd, 0.0)
        idx, val = self.hs["gyro"]
        _kf_update(self.x, self.P, idx, val, 0.0, 1.0)
        self.run(np.array([PREDICT, 0, len(self.KINDS)]), np.zeros(3), np.ones(3), np.ones(3, bool))
        self.x = np.zeros(self.n)
        self.P = self.P0.copy()

    #: measurement kinds of :meth:`update` in the order of the program codes (kf_kernels)
    KINDS = ("gyro", "star", "encoder", "act_pos", "act_vel")
    #: mean shifts of :meth:`update` (the yaw-frame rotation; codes after "bias_inflate")
    SHIFTS = ("shift_tet", "shift_tet_rate", "shift_bal", "shift_bal_rate")

    def run(
        self, code: np.ndarray, z: np.ndarray, r: np.ndarray, snap: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run a program of predicts / updates (:mod:`.kf_kernels`) from the current (x, P):
        bit-identical to the same :meth:`predict` / :meth:`update` calls one by one. Returns
        the snapshots (X (s, n), P (s, n, n)) and the NIS of every operation."""
        self.x, self.P, Xs, Ps, nis = kf_program(
            self.x,
            self.P,
            self.F,
            self.g,
            self.Qd,
            self.h_idx,
            self.h_val,
            self.h_cnt,
            self.v_inf,
            self.w_inf,
            self.s_idx,
            code,
            z,
            r,
            snap,
        )
        return Xs, Ps, nis

    def _row(self, entries: dict[int, float]) -> np.ndarray:
        h = np.zeros(self.n)
        for i, v in entries.items():
            h[i] = v
        return h

    def predict(self, u: float) -> None:
        self.x, self.P = _kf_predict(self.x, self.P, self.F, self.g, self.Qd, float(u))

    def update(self, kind: str, z: float, r: float) -> float:
        """Scalar update (Joseph form); returns the normalised innovation squared (NIS).

        ``bias_inflate`` is not a measurement but the covariance of a gyro bias jump of 1-sigma
        ``sqrt(z)`` that the filter took for payload rate (the gyro measures rate + bias): the
        rate error is +jump, the bias error -jump (``P += z v v'``, ``v = e_rate - e_bias``), and
        the payload angle has drifted by up to jump x ``sqrt(r)`` seconds (``+ z r`` on it)."""
        if kind in _SHIFT_J:  # the yaw-frame rotation: a shift of the mean, P unchanged
            x = self.x.copy()
            x[self.s_idx[_SHIFT_J[kind]]] += float(z)
            self.x = x
            return 0.0
        if kind == "bias_inflate":
            v = np.zeros(self.n)
            v[self.i_pay_rate] = v[self.i_tet_rate] = 1.0
            v[self.i_bias] = -1.0
            w = np.zeros(self.n)
            w[self.i_pay] = w[self.i_tet] = 1.0
            P = self.P + z * np.outer(v, v) + z * r * np.outer(w, w)
            self.P = 0.5 * (P + P.T)
            return 0.0
        idx, val = self.hs[kind]
        self.x, self.P, nis = _kf_update(self.x, self.P, idx, val, float(z), float(r))
        return nis


def _discretize(A: np.ndarray, B: np.ndarray, Qc: np.ndarray, dt: float):
    """ZOH F, Gamma and Van Loan's Qd for ``x_dot = A x + B u + w``, ``E[w w'] = Qc delta``."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    Ex = sla.expm(M * dt)
    F = Ex[n:, n:].T
    Qd = F @ Ex[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    Mb = sla.expm(np.block([[A, B], [np.zeros((B.shape[1], n + B.shape[1]))]]) * dt)
    return F, Mb[:n, n:], Qd


# which payload gyro axis / star angle / encoder axis belongs to each filter axis
_AXIS_GYRO = {"pitch": 1, "roll": 0}
_AXIS_ANGLE = {"pitch": 1, "roll": 0}  # index into (phi, theta)
_AXIS_ACT = {"pitch": 0, "roll": 1}


_SHIFT_J = {k: j for j, k in enumerate(AxisFilter.SHIFTS)}
#: kinds without a normalised innovation (not recorded in ``Estimator.nis``)
_NO_NIS = frozenset(("bias_inflate", *AxisFilter.SHIFTS))
#: program codes of the shifts (the same on both axes: AxisFilter.code)
_SHIFT_CODES = tuple(len(AxisFilter.KINDS) + 1 + j for j in range(len(AxisFilter.SHIFTS)))


@dataclass(slots=True)
class _Step:
    t: float
    u: tuple[float, float]  # command in force on [t, t + dt)
    meas: list[tuple[str, str, float, float]]  # (axis, kind, z, r) applied at t
    x: dict[str, np.ndarray] | None = None  # posterior after meas
    P: dict[str, np.ndarray] | None = None


_GYRO_PROGRAMS: dict[tuple, tuple[np.ndarray, ...]] = {}

#: the operation codes (kf_kernels) per axis of an encoder reading and an actuator state
_ENC_ACT_CODES = (
    AxisFilter.KINDS.index("encoder"),
    AxisFilter.KINDS.index("act_pos"),
    AxisFilter.KINDS.index("act_vel"),
)


def _gyro_program(
    n_pred: tuple[int, ...], extra: tuple[int, ...] = (), shifts: bool = False
) -> tuple[np.ndarray, ...]:
    """(code, snap, predict positions, gyro update positions) of the program of
    :meth:`Estimator.add_gyro_block`: per sample its predicts (a snapshot after each but the
    last, which the update's posterior replaces), with ``shifts`` the four yaw-frame shifts,
    the gyro update (code 0), a snapshot. ``extra``: the codes of the updates of
    :meth:`Estimator.feed_block` after the samples (encoder and/or act_pos, act_vel), one
    snapshot after them."""
    key = (n_pred, extra, shifts)
    prog = _GYRO_PROGRAMS.get(key)
    if prog is None:
        code: list[int] = []
        snap: list[bool] = []
        sh = list(_SHIFT_CODES) if shifts else []
        for k in n_pred:
            code += [PREDICT] * k + sh + [0]
            snap += [q < k - 1 for q in range(k)] + [False] * len(sh) + [True]
        if extra:
            code += list(extra)
            snap += [False] * (len(extra) - 1) + [True]
        c = np.array(code, dtype=np.int64)
        n_g = len(n_pred)
        prog = (
            c,
            np.array(snap, dtype=np.bool_),
            np.nonzero(c < 0)[0],
            np.nonzero(c == 0)[0][:n_g],
        )
        if len(_GYRO_PROGRAMS) < 256:
            _GYRO_PROGRAMS[key] = prog
    return prog


class Estimator:
    """Both axes, input validation, delayed star-tracker fusion, health and outputs.

    Feed it in time order per sensor: :meth:`add_gyro` every IMU sample (this advances the
    filter clock), :meth:`add_encoder`, :meth:`add_actuator`, :meth:`add_star` (any time after
    its exposure, within ``star_max_latency_s``), :meth:`set_command` after each control tick,
    and read :meth:`estimate` at the tick.
    """

    perfect_measurement = False

    def __init__(
        self, models: dict[str, ReducedModel], p: EstimatorParams, t0: float = 0.0
    ) -> None:
        self.p = p
        self.dt = 1.0 / p.imu_rate_hz
        self.axes = ("pitch", "roll")
        self.f = {ax: AxisFilter(models[ax], p, self.dt) for ax in self.axes}
        self.t = t0  # time of the current posterior
        self.u = (0.0, 0.0)
        nkeep = math.ceil(p.star_max_latency_s / self.dt) + 3
        self.hist: deque[_Step] = deque(maxlen=nkeep)
        self.hist.append(_Step(t0, self.u, [], self._snap_x(), self._snap_P()))
        self.last: dict[str, float] = {
            "imu": -math.inf,
            "encoder": -math.inf,
            "actuator": -math.inf,
            "star": -math.inf,
        }
        self.last_reject: dict[str, str] = {}
        self.n_rejected: dict[str, int] = {k: 0 for k in self.last}
        self.nis: list[tuple[float, str, str, float]] = []  # (t, axis, kind, nis), recent
        self.record_nis = False
        self.n_replays = 0
        # fault detection: active faults (key -> reason; the estimate is invalid while any is
        # active), an event log, the innovation windows and the stuck-encoder tracker
        self.faults: dict[str, str] = {}
        self.fault_log: list[tuple[float, str, str]] = []  # (t, "set"/"clear", reason)
        self._nis_win = {
            (k, ax): deque(maxlen=p.nis_window) for k in ("star", "encoder") for ax in self.axes
        }
        # gyro innovation monitor: per axis the last nis_gyro_window samples' "NIS above the
        # sample threshold" flags and their count
        self._gyro_win = {ax: deque(maxlen=p.nis_gyro_window) for ax in self.axes}
        self._gyro_hits = {ax: 0 for ax in self.axes}
        self._gyro_thr = p.nis_gyro_sample_threshold
        self._gyro_max = p.nis_gyro_max_fraction * p.nis_gyro_window
        self._enc_last: tuple[float, float] | None = None
        self._enc_same = 0
        self._enc_ref = (0.0, 0.0)
        self._enc_motion = 0.0
        # the two filters' constants stacked (pitch, roll) for the paired compiled programs
        fp, fr = self.f["pitch"], self.f["roll"]
        self._pair = (
            tuple(
                np.ascontiguousarray(np.stack([getattr(fp, k), getattr(fr, k)]))
                for k in ("F", "g", "Qd", "h_idx", "h_val", "h_cnt", "v_inf", "w_inf", "s_idx")
            )
            if fp.n == fr.n
            else None
        )
        # robust encoder test: innovation variance of the stated model uncertainty (fdir.py)
        self._enc_model = {
            ax: EncoderModelError(
                models[ax], p.nis_encoder_model_rel, p.nis_model_hold_s, p.encoder_period_s
            )
            for ax in self.axes
        }
        # the encoder row's P index (np.ix_ of its state indices) and weights, built once, and
        # (i, j, v_i, v_j) when it is +-1 at two states (scalar path of _encoder_test_scale)
        self._enc_ix = {}
        for ax in self.axes:
            idx, val = self.f[ax].hs["encoder"]
            ab = None
            if idx.shape[0] == 2 and all(v in (1.0, -1.0) for v in val.tolist()):
                ab = (int(idx[0]), int(idx[1]), float(val[0]), float(val[1]))
            self._enc_ix[ax] = (np.ix_(idx, idx), val, ab)
        self.now: float | None = None  # tick time (feed_canonical): later stamps are refused
        # gyro kinematics (_euler_rates): (cos phi, sin phi, tan theta) of the 3-2-1 angles at
        # the last control tick (set_command); identity until then
        self._kin = (1.0, 0.0, 0.0)
        # yaw-frame rotation (estimator.yaw_frame_rotation): per axis the shift of each SHIFTS
        # state per radian of payload yaw, from the other axis' states at the last control
        # tick (set_command); zero until then
        self._yaw = ((0.0,) * 4, (0.0,) * 4)
        self._limits: dict[str, float] | None = None  # health(): input age limits

    # ------------------------------------------------------------------ bookkeeping
    def _snap_x(self) -> dict[str, np.ndarray]:
        return {ax: self.f[ax].x.copy() for ax in self.axes}

    def _snap_P(self) -> dict[str, np.ndarray]:
        return {ax: self.f[ax].P.copy() for ax in self.axes}

    def _set_fault(self, key: str, reason: str | None) -> None:
        """Raise (reason) or clear (None) a detected fault, logging the transitions."""
        old = self.faults.get(key)
        if reason is None:
            if old is not None:
                del self.faults[key]
                self.fault_log.append((self.t, "clear", old))
        else:
            if old is None:
                self.fault_log.append((self.t, "set", reason))
            self.faults[key] = reason

    def _monitor(self, ax: str, kind: str, nis: float) -> list[tuple[str, str, float, float]]:
        """Innovation monitor of one star/encoder update; returns events to store (bias reset)."""
        win = self._nis_win[(kind, ax)]
        win.append(nis)
        p = self.p
        thr = p.nis_star_threshold if kind == "star" else p.nis_encoder_threshold
        key = f"{kind}_nis_{ax}"
        total = float(sum(win))
        if len(win) < win.maxlen or not total > thr:
            self._set_fault(key, None)
            return []
        what = "star tracker" if kind == "star" else "encoder"
        unit = "frames" if kind == "star" else "readings"
        hint = (
            ": gyro bias jump or star tracker fault"
            if kind == "star"
            else ": encoder or tether model fault"
        )
        rising = key not in self.faults
        self._set_fault(
            key,
            f"{what} innovation inconsistent on {ax} (NIS {total:.3g} over "
            f"{len(win)} {unit} > {thr:g}){hint}",
        )
        if kind == "star" and rising and p.nis_bias_reset_sigma > 0:
            t_win = len(win) * p.star_period_s
            return [(ax, "bias_inflate", p.nis_bias_reset_sigma**2, t_win**2)]
        return []

    def _gyro_monitor(self, ax: str, nis: float) -> None:
        """Gyro innovation monitor of one sample: a filter whose rate is consistent with the
        gyro has NIS > the chi-square 99.9 % point in 0.1 % of the samples; a rate biased by
        its model (docs/control.md, "Rate error under model error") in most of them."""
        win = self._gyro_win[ax]
        hit = nis > self._gyro_thr
        full = len(win) == win.maxlen
        if full and win[0]:
            self._gyro_hits[ax] -= 1
        win.append(hit)
        if hit:
            self._gyro_hits[ax] += 1
        key = f"gyro_nis_{ax}"
        n = self._gyro_hits[ax]
        if not (full and n > self._gyro_max):
            if key in self.faults:
                self._set_fault(key, None)
            return
        if key not in self.faults:
            self._set_fault(
                key,
                f"gyro innovation inconsistent on {ax} ({n} of the last {len(win)} samples "
                f"with NIS > {self._gyro_thr:g}): the filter's rate is off its model or the "
                "gyro",
            )

    def _reject(self, sensor: str, why: str) -> bool:
        self.n_rejected[sensor] += 1
        self.last_reject[sensor] = why
        return False

    def _advance_to(self, t: float) -> None:
        """Predict step by step (IMU period) up to t, recording each step."""
        while self.t + self.dt <= t + _EPS_T:
            for ax, fa in self.f.items():
                fa.predict(self.u[_AXIS_ACT[ax]])
            self.t = round((self.t + self.dt) / self.dt) * self.dt
            self.hist.append(_Step(self.t, self.u, [], self._snap_x(), self._snap_P()))

    def _apply(
        self, meas: list[tuple[str, str, float, float]], record: bool = True
    ) -> list[tuple[str, str, float, float]]:
        """Apply measurements (and stored events); on first application (``record``) run the
        innovation monitor. Returns ``meas`` plus the events it raised (to be stored)."""
        out = []
        for m in meas:
            ax, kind, z, r = m
            scale = self._encoder_test_scale(ax, r) if record and kind == "encoder" else 1.0
            nis = self.f[ax].update(kind, z, r)
            out.append(m)
            if record and kind == "gyro":
                self._gyro_monitor(ax, nis)
            elif record and kind in ("star", "encoder"):
                for ev in self._monitor(ax, kind, nis * scale):
                    self.f[ev[0]].update(ev[1], ev[2], ev[3])
                    out.append(ev)
            if self.record_nis and record and kind not in _NO_NIS:
                self.nis.append((self.t, ax, kind, nis))
        return out

    def _encoder_test_scale(
        self, ax: str, r: float, x: np.ndarray | None = None, P: np.ndarray | None = None
    ) -> float:
        """S / (S + v_model) of an encoder reading (prior state: the filter's, or ``x``, ``P``):
        the innovation test covers the stated model uncertainty (fdir.EncoderModelError); the
        filter update is unchanged."""
        fa = self.f[ax]
        if x is None or P is None:
            x, P = fa.x, fa.P
        ix, val, ab = self._enc_ix[ax]
        if ab is not None:
            # h = +-1 at two states: every product is exact, so val @ P[ix] @ val in scalars
            # (two-term sums) gives the same float as the matrix products
            i, j, vi, vj = ab
            s = (vi * P.item(i, i) + vj * P.item(j, i)) * vi
            s = float(s + (vi * P.item(i, j) + vj * P.item(j, j)) * vj) + r
        else:
            s = float(val @ P[ix] @ val) + r
        v = self._enc_model[ax].variance(self.t, x)
        return s / (s + v) if math.isfinite(v) else 0.0

    def _future(self, sensor: str, t: float) -> bool:
        """True (and the reading rejected) when stamped after the tick that delivers it."""
        if self.now is None or t <= self.now + self.p.max_future_stamp_s + _EPS_T:
            return False
        self._reject(sensor, f"{sensor} stamped {t - self.now:.3f} s in the future")
        return True

    def _fuse(self, t: float, meas: list[tuple[str, str, float, float]]) -> bool:
        """Fuse measurements stamped t: now, in the future (advance) or in the past (replay)."""
        if t > self.t - self.dt / 2 + _EPS_T or len(self.hist) == 0:
            self._advance_to(t)
            step = self.hist[-1]
            step.meas.extend(self._apply(meas))
            step.x, step.P = self._snap_x(), self._snap_P()
            return True
        # delayed: find the step at the stamp (nearest grid step at or before t)
        k = None
        for i in range(len(self.hist) - 1, -1, -1):
            if self.hist[i].t <= t + self.dt / 2:
                k = i
                break
        if k is None or abs(self.hist[k].t - t) > self.dt / 2 + _EPS_T:
            return False
        self.n_replays += 1
        steps = list(self.hist)
        st = steps[k]
        for ax in self.axes:
            self.f[ax].x = st.x[ax].copy()
            self.f[ax].P = st.P[ax].copy()
        save_t = self.t
        self.t = st.t
        st.meas.extend(self._apply(meas))
        st.x, st.P = self._snap_x(), self._snap_P()
        # re-run the later steps with their stored inputs and measurements (one compiled
        # program per axis: the predict and _apply(record=False) of every step, bit-identical)
        later = steps[k + 1 :]
        if later:
            if self._pair is not None:
                fp, fr = self.f["pitch"], self.f["roll"]
                fp.x, fp.P, Xp, Pp, _, fr.x, fr.P, Xr, Pr, _ = kf_program_pair(
                    fp.x, fp.P, fr.x, fr.P, *self._pair, *self._replay_programs(steps[k:])
                )
            else:
                (Xp, Pp), (Xr, Pr) = (self._replay_axis(ax, steps[k:]) for ax in self.axes)
            # the snapshot rows (views) of every later step, in step order
            for s, xp, xr, pp, pr in zip(later, Xp, Xr, Pp, Pr, strict=True):
                s.x = {"pitch": xp, "roll": xr}
                s.P = {"pitch": pp, "roll": pr}
        self.t = save_t
        return True

    def _replay_axis(self, ax: str, steps: list[_Step]) -> tuple[np.ndarray, np.ndarray]:
        """Snapshots of axis ``ax`` after each of ``steps[1:]`` re-run from the current filter
        state (= the posterior of ``steps[0]``), see :meth:`_replay_program`."""
        Xs, Ps, _ = self.f[ax].run(*self._replay_program(ax, steps))
        return Xs, Ps

    def _replay_programs(self, steps: list[_Step]) -> tuple[np.ndarray, ...]:
        """:meth:`_replay_program` of pitch then roll (code, z, r, snap of each), built in one
        pass over the steps (the same programs)."""
        cp = self.f["pitch"].code
        cr = self.f["roll"].code
        jp, jr = _AXIS_ACT["pitch"], _AXIS_ACT["roll"]
        code_p: list[int] = []
        z_p: list[float] = []
        r_p: list[float] = []
        snap_p: list[bool] = []
        code_r: list[int] = []
        z_r: list[float] = []
        r_r: list[float] = []
        snap_r: list[bool] = []
        for i in range(1, len(steps)):
            u = steps[i - 1].u
            code_p.append(PREDICT)
            z_p.append(u[jp])
            r_p.append(0.0)
            snap_p.append(False)
            code_r.append(PREDICT)
            z_r.append(u[jr])
            r_r.append(0.0)
            snap_r.append(False)
            for m_ax, kind, zz, rr in steps[i].meas:
                if m_ax == "pitch":
                    code_p.append(cp[kind])
                    z_p.append(zz)
                    r_p.append(rr)
                    snap_p.append(False)
                elif m_ax == "roll":
                    code_r.append(cr[kind])
                    z_r.append(zz)
                    r_r.append(rr)
                    snap_r.append(False)
            snap_p[-1] = True
            snap_r[-1] = True
        i64, b_ = np.int64, np.bool_
        return (
            np.array(code_p, dtype=i64),
            np.array(z_p, dtype=float),
            np.array(r_p, dtype=float),
            np.array(snap_p, dtype=b_),
            np.array(code_r, dtype=i64),
            np.array(z_r, dtype=float),
            np.array(r_r, dtype=float),
            np.array(snap_r, dtype=b_),
        )

    def _replay_program(self, ax: str, steps: list[_Step]) -> tuple[np.ndarray, ...]:
        """(code, z, r, snap) re-running ``steps[1:]`` on axis ``ax``: per step the predict with
        the previous step's command, then the step's stored measurements and events of that
        axis in order, a snapshot after the last of them."""
        fa = self.f[ax]
        j = _AXIS_ACT[ax]
        code: list[int] = []
        z: list[float] = []
        r: list[float] = []
        snap: list[bool] = []
        for i in range(1, len(steps)):
            code.append(PREDICT)
            z.append(steps[i - 1].u[j])
            r.append(0.0)
            snap.append(False)
            for m_ax, kind, zz, rr in steps[i].meas:
                if m_ax == ax:
                    code.append(fa.code[kind])
                    z.append(zz)
                    r.append(rr)
                    snap.append(False)
            snap[-1] = True
        return (
            np.array(code, dtype=np.int64),
            np.array(z, dtype=float),
            np.array(r, dtype=float),
            np.array(snap, dtype=np.bool_),
        )

    # ------------------------------------------------------------------ inputs
    def set_command(self, t: float, u: tuple[float, float] | np.ndarray) -> None:
        """The (shaped) command applied from t on; must be called after the step at t exists."""
        self._advance_to(t)
        self.u = (float(u[0]), float(u[1]))
        if self.hist and abs(self.hist[-1].t - t) < self.dt / 2:
            self.hist[-1].u = self.u
        if self.p.yaw_frame_rotation:
            # a lean fixed in inertial axes, seen from a payload that yaws by d_psi: theta
            # (about payload y) changes by -d_psi phi, phi by +d_psi theta (small angles);
            # the same for the rates
            fp, fr = self.f["pitch"], self.f["roll"]
            th = [fp.x.item(i) for i in fp.s_idx.tolist()]
            ph = [fr.x.item(i) for i in fr.s_idx.tolist()]
            if all(map(math.isfinite, th + ph)):
                self._yaw = (tuple(-v for v in ph), tuple(th))
        if self.p.gyro_euler_kinematics:
            phi = self.f["roll"].x.item(self.f["roll"].i_pay)
            theta = self.f["pitch"].x.item(self.f["pitch"].i_pay)
            if math.isfinite(phi) and math.isfinite(theta) and max(abs(phi), abs(theta)) < 1.0:
                self._kin = (math.cos(phi), math.sin(phi), math.tan(theta))

    def _euler_rates(self, wx: float, wy: float, wz: float) -> tuple[float, float]:
        """(phi_dot, theta_dot) of the payload's 3-2-1 angles from its body rates, at the
        angles of the last control tick: ``theta_dot = wy cos(phi) - wz sin(phi)``,
        ``phi_dot = wx + (wy sin(phi) + wz cos(phi)) tan(theta)``. The filters' angles are
        3-2-1 angles (what the star tracker gives); a gyro measures body rates, which differ
        from their rates by the yaw rate times the lean: 1.5-4e-4 rad/s at 3-4 deg of lean and
        the 3.5-8e-3 rad/s yaw rate of a windy flight, i.e. 2-4 star-tracker sigmas between two
        frames (docs/control.md, "Gyro kinematics"). At zero angles the floats are wx, wy."""
        c, s, tn = self._kin
        return wx + (wy * s + wz * c) * tn, wy * c - wz * s

    def add_gyro(
        self, t: float, omega_P: np.ndarray, var: np.ndarray | None = None, valid: bool = True
    ) -> bool:
        """Gyro sample: payload angular velocity in P [rad/s] (bias included), variances."""
        if not valid:
            return self._reject("imu", "IMU sample flagged invalid")
        wx, wy, wz = (float(v) for v in omega_P[:3])
        if not (math.isfinite(wx) and math.isfinite(wy) and math.isfinite(wz)):
            return self._reject("imu", "IMU gyro NaN/inf")
        wmax = max(abs(wx), abs(wy), abs(wz))
        if wmax > self.p.gyro_range:
            return self._reject("imu", f"gyro out of range |w| = {wmax:.3g} rad/s")
        if t <= self.last["imu"] + _EPS_T:
            return self._reject("imu", f"IMU stamp not increasing ({t:.3f} s)")
        if self._future("imu", t):
            return False
        r0 = self.p.gyro_noise**2
        if var is None:
            vx = vy = r0
        else:
            vx, vy = float(var[0]), float(var[1])
            if not (vx > 0 and vy > 0 and math.isfinite(vx) and math.isfinite(vy)):
                vx = vy = r0
        wx, wy = self._euler_rates(wx, wy, wz)
        meas = [("pitch", "gyro", wy, vy), ("roll", "gyro", wx, vx)]
        if self.p.yaw_frame_rotation:
            meas = self._yaw_meas(wz) + meas
        self._fuse(t, meas)
        self.last["imu"] = t
        return True

    def _yaw_shifts(self, wz: float) -> tuple[list[float], list[float]]:
        """The yaw-frame shifts (pitch, roll; SHIFTS order) of one gyro sample: the payload's
        yaw rate ``wz`` over one filter step times the other axis' states of the last tick."""
        d = wz * self.dt
        mp, mr = self._yaw
        return [m * d for m in mp], [m * d for m in mr]

    def _yaw_meas(self, wz: float) -> list[tuple[str, str, float, float]]:
        """:meth:`_yaw_shifts` as step measurements, pitch then roll: stored in the step like
        measurements, so that a replay applies them again."""
        zp, zr = self._yaw_shifts(wz)
        sh = AxisFilter.SHIFTS
        return [("pitch", k, z, 0.0) for k, z in zip(sh, zp, strict=True)] + [
            ("roll", k, z, 0.0) for k, z in zip(sh, zr, strict=True)
        ]

    def add_gyro_block(
        self, t: np.ndarray, omega_P: np.ndarray, var: np.ndarray | None = None
    ) -> None:
        """Gyro samples ``t`` (n,), ``omega_P`` (n, 3) in stamp order: the same as
        :meth:`add_gyro` for each sample in turn (same checks, bit-identical state), in one
        compiled program per axis. ``var``: None, one (3,) row for all samples, or (n, 3).
        A block with anything :meth:`add_gyro` would reject, or with a stamp that is not ahead
        of the filter clock, is fed sample by sample."""
        plan = self._gyro_plan(t, omega_P, var)
        if plan is None:
            return
        if plan is False:
            self._gyro_per_sample(t, omega_P, var)
            return
        code, sn, zp, rp, zr, rr = self._gyro_program_arrays(plan)
        fp, fr = self.f["pitch"], self.f["roll"]
        if self._pair is not None:
            fp.x, fp.P, Xp, Pp, nis_p, fr.x, fr.P, Xr, Pr, nis_r = kf_program_pair(
                fp.x, fp.P, fr.x, fr.P, *self._pair, code, zp, rp, sn, code, zr, rr, sn
            )
        else:
            Xp, Pp, nis_p = fp.run(code, zp, rp, sn)
            Xr, Pr, nis_r = fr.run(code, zr, rr, sn)
        self._gyro_commit(plan, Xp, Pp, nis_p, Xr, Pr, nis_r)

    def _gyro_per_sample(self, t, omega_P, var) -> None:
        """:meth:`add_gyro` for each sample of a block (the fallback of the block paths)."""
        ts = np.asarray(t, float).ravel().tolist()
        w = np.asarray(omega_P, float)
        vl = None if var is None else np.asarray(var, float).tolist()
        per_row = vl is not None and isinstance(vl[0], list)
        for i, ti in enumerate(ts):
            v = None if vl is None else np.asarray(vl[i] if per_row else vl, float)
            self.add_gyro(ti, w[i], var=v)

    def _gyro_plan(self, t, omega_P, var):
        """The filter-clock plan of a gyro block: None (no samples), False (a sample that
        :meth:`add_gyro` would reject or that is not ahead of the filter clock: feed them one
        by one) or (stamps, omega rows, variance rows (x, y), predicts per sample, filter clock
        after the block)."""
        ts = np.asarray(t, float).ravel().tolist()
        w = np.asarray(omega_P, float)
        n = len(ts)
        if n == 0:
            return None
        wl = w.tolist()
        vl = None if var is None else np.asarray(var, float).tolist()
        per_row = vl is not None and isinstance(vl[0], list)
        if w.shape != (n, 3) or (per_row and len(vl) != n):
            return False
        isf = math.isfinite
        # add_gyro's value checks on every sample (NaN/inf, |w| beyond gyro_range)
        flat = w.ravel().tolist()
        if not all(map(isf, flat)) or max(map(abs, flat)) > self.p.gyro_range:
            return False
        # a sample stamped after the delivering tick is refused by add_gyro (_future)
        t_future = math.inf if self.now is None else self.now + self.p.max_future_stamp_s + _EPS_T
        # the filter clock as add_gyro -> _fuse -> _advance_to would move it
        n_pred: list[int] = []
        t_cur = self.t
        t_last = self.last["imu"]
        dt = self.dt
        for i in range(n):
            ti = ts[i]
            if ti <= t_last + _EPS_T or not ti > t_cur - dt / 2 + _EPS_T or ti > t_future:
                return False
            k = 0
            while t_cur + dt <= ti + _EPS_T:
                t_cur = round((t_cur + dt) / dt) * dt
                k += 1
            n_pred.append(k)
            t_last = ti
        r0 = self.p.gyro_noise**2
        rx: list[float] = []
        ry: list[float] = []
        for i in range(n if per_row else 1):
            vx = vy = r0
            if vl is not None:
                vv = vl[i] if per_row else vl
                vx, vy = float(vv[0]), float(vv[1])
                if not (vx > 0 and vy > 0 and isf(vx) and isf(vy)):
                    vx = vy = r0
            rx.append(vx)
            ry.append(vy)
        if not per_row:  # one variance row (or none) for every sample
            rx, ry = rx * n, ry * n
        if self._kin != (1.0, 0.0, 0.0):  # add_gyro's body -> 3-2-1 angle rates
            er = self._euler_rates
            wl = [[*er(wx, wy, wz), wz] for wx, wy, wz in wl]
        return ts, wl, rx, ry, n_pred, t_cur

    def _gyro_program_arrays(self, plan, extra=(), extra_p=(), extra_r=()):
        """(code, snap, z pitch, r pitch, z roll, r roll) of a gyro block's program: per sample
        its predicts (command in force), the gyro update (pitch: payload y, roll: payload x);
        ``extra``: the codes of updates appended on both axes (:func:`_gyro_program`, one
        snapshot after them), ``extra_p`` / ``extra_r`` their (z, r) per axis."""
        ts, wl, rx, ry, n_pred, _ = plan
        n = len(ts)
        up, ur = self.u[_AXIS_ACT["pitch"]], self.u[_AXIS_ACT["roll"]]
        zp: list[float] = []
        zr: list[float] = []
        rp: list[float] = []
        rr: list[float] = []
        yaw = self.p.yaw_frame_rotation
        for i in range(n):
            k = n_pred[i]
            if k:
                zp += [up] * k
                zr += [ur] * k
                rp += [0.0] * k
                rr += [0.0] * k
            if yaw:  # the shifts of _yaw_meas (the same floats)
                sp, sr = self._yaw_shifts(wl[i][2])
                zp += sp
                zr += sr
                rp += [0.0] * len(sp)
                rr += [0.0] * len(sr)
            zp.append(wl[i][1])
            zr.append(wl[i][0])
            rp.append(ry[i])
            rr.append(rx[i])
        code, sn, _, _ = _gyro_program(tuple(n_pred), tuple(extra), yaw)
        for z, r in extra_p:
            zp.append(z)
            rp.append(r)
        for z, r in extra_r:
            zr.append(z)
            rr.append(r)
        return code, sn, np.array(zp), np.array(rp), np.array(zr), np.array(rr)

    def _gyro_commit(self, plan, Xp, Pp, nis_p, Xr, Pr, nis_r) -> None:
        """The history of a gyro block run as a program: one _Step per predicted step, each
        sample's measurements on its step, snapshots ``Xp[i]`` ... in program order."""
        ts, wl, rx, ry, n_pred, _ = plan
        n = len(ts)
        hist = self.hist
        u = self.u
        dt = self.dt
        yaw = self.p.yaw_frame_rotation
        js = 0
        i_upd = _gyro_program(tuple(n_pred), (), yaw)[3]
        mon = self._gyro_monitor
        for i in range(n):
            k = n_pred[i]
            for _ in range(k - 1):  # a gap: the predicted prior is that step's posterior
                self.t = round((self.t + dt) / dt) * dt
                hist.append(
                    _Step(
                        self.t,
                        u,
                        [],
                        {"pitch": Xp[js], "roll": Xr[js]},
                        {"pitch": Pp[js], "roll": Pr[js]},
                    )
                )
                js += 1
            wx, wy, wz = wl[i]
            meas = [("pitch", "gyro", wy, ry[i]), ("roll", "gyro", wx, rx[i])]
            if yaw:
                meas = self._yaw_meas(wz) + meas
            xs = {"pitch": Xp[js], "roll": Xr[js]}
            Ps = {"pitch": Pp[js], "roll": Pr[js]}
            js += 1
            if k:
                self.t = round((self.t + dt) / dt) * dt
                hist.append(_Step(self.t, u, meas, xs, Ps))
            else:
                st = hist[-1]
                st.meas.extend(meas)
                st.x, st.P = xs, Ps
            iu = int(i_upd[i])
            mon("pitch", float(nis_p[iu]))
            mon("roll", float(nis_r[iu]))
            if self.record_nis:
                self.nis.append((self.t, "pitch", "gyro", float(nis_p[iu])))
                self.nis.append((self.t, "roll", "gyro", float(nis_r[iu])))
        self.last["imu"] = ts[-1]

    def add_star(
        self,
        t_exposure: float,
        quaternion_xyzw: np.ndarray | None = None,
        cov: np.ndarray | None = None,
        valid: bool = True,
        angles: tuple[float, float] | None = None,
    ) -> bool:
        """Star tracker frame stamped at exposure (quaternion q_IP or (phi, theta) angles)."""
        if not valid:
            return self._reject("star", "star tracker frame flagged invalid")
        if angles is None:
            if quaternion_xyzw is None:
                return self._reject("star", "star tracker frame without attitude")
            phi, theta, _ = euler321_from_quaternion(quaternion_xyzw)
        else:
            phi, theta = angles
        if not (math.isfinite(phi) and math.isfinite(theta)):
            return self._reject("star", "star tracker NaN/inf")
        if max(abs(phi), abs(theta)) > self.p.angle_range:
            return self._reject(
                "star", f"star tracker angle out of range ({max(abs(phi), abs(theta)):.3g} rad)"
            )
        if self._future("star", t_exposure):
            return False
        if t_exposure < self.t - self.p.star_max_latency_s - _EPS_T:
            return self._reject(
                "star", f"star frame {self.t - t_exposure:.3f} s old exceeds star_max_latency_s"
            )
        rvar = self.p.star_sigma**2
        var = (rvar, rvar)
        if cov is not None:
            c = np.asarray(cov, float).ravel()
            if c.size >= 5 and c[0] > 0 and np.all(np.isfinite(c[[0, 4]])):
                var = (float(c[0]), float(c[4]))
        ang = (phi, theta)
        meas = [(ax, "star", float(ang[_AXIS_ANGLE[ax]]), var[_AXIS_ANGLE[ax]]) for ax in self.axes]
        if not self._fuse(t_exposure, meas):
            return self._reject("star", "star frame older than the replay buffer")
        self.last["star"] = max(self.last["star"], t_exposure)
        return True

    def add_encoder(
        self, t: float, angle: np.ndarray, valid: bool = True, var: float | None = None
    ) -> bool:
        """Encoder: tether angle relative to the payload about payload x (0) and y (1) [rad]."""
        a = np.asarray(angle, float)
        if not valid:
            return self._reject("encoder", "encoder reading flagged invalid")
        if a.shape[0] < 2 or not all_finite(a[:2]):
            return self._reject("encoder", "encoder NaN/inf")
        a_max = max(map(abs, a[:2].tolist())) if a.ndim == 1 else np.abs(a[:2]).max()
        if a_max > 2 * self.p.angle_range:
            return self._reject("encoder", f"encoder out of range ({np.max(np.abs(a)):.3g} rad)")
        r = var if var is not None else self.p.encoder_sigma**2
        if self._future("encoder", t):
            return False
        if self._stuck(a, r):
            return self._reject("encoder", "encoder stuck")
        meas = [(ax, "encoder", float(a[_AXIS_ANGLE[ax]]), r) for ax in self.axes]
        self._fuse(t, meas)
        self.last["encoder"] = t
        return True

    def _stuck(self, a: np.ndarray, r: float, pay: tuple[float, float] | None = None) -> bool:
        """Stuck-encoder check (module doc): True when this reading is to be rejected.
        ``pay``: the payload angles (about x, y) of the prior; default the filter's."""
        if pay is None:
            pay = (
                float(self.f["roll"].x[self.f["roll"].i_pay]),
                float(self.f["pitch"].x[self.f["pitch"].i_pay]),
            )  # about payload x, y
        val = (float(a[0]), float(a[1]))
        if self._enc_last is not None and val == self._enc_last:
            self._enc_same += 1
        else:
            self._enc_last, self._enc_same, self._enc_ref, self._enc_motion = val, 1, pay, 0.0
            self._set_fault("encoder_stuck", None)
        lsb = math.sqrt(12.0 * r)  # uniform quantization: variance lsb^2 / 12
        self._enc_motion = max(
            self._enc_motion,
            max(abs(pay[0] - self._enc_ref[0]), abs(pay[1] - self._enc_ref[1])) / lsb,
        )
        n = self.p.encoder_stuck_samples
        if self._enc_same >= n and self._enc_motion > self.p.encoder_stuck_motion_lsb:
            self._set_fault(
                "encoder_stuck",
                f"encoder stuck (identical reading on both axes "
                f"for {self._enc_same} samples while the payload moved "
                f"{self._enc_motion:.1f} LSB > {self.p.encoder_stuck_motion_lsb:g})",
            )
            return True
        return False

    def add_actuator(self, t: float, delta: np.ndarray, delta_dot: np.ndarray) -> bool:
        d = np.asarray(delta, float)
        v = np.asarray(delta_dot, float)
        if not (all_finite(d) and all_finite(v)):
            return self._reject("actuator", "actuator state NaN/inf")
        if _abs_max(d) > 1.0 or _abs_max(v) > 1.0:
            return self._reject("actuator", "actuator state out of range")
        rp, rv = self.p.actuator_sigma_pos**2, self.p.actuator_sigma_vel**2
        meas = []
        for ax in self.axes:
            j = _AXIS_ACT[ax]
            meas += [(ax, "act_pos", float(d[j]), rp), (ax, "act_vel", float(v[j]), rv)]
        self._fuse(t, meas)
        self.last["actuator"] = t
        return True

    def feed_block(
        self,
        t: float,
        gyro_t,
        gyro_w,
        gyro_var,
        encoders: list,
        stars: list,
        delta: np.ndarray,
        delta_dot: np.ndarray,
    ) -> None:
        """One control tick's deliveries, bit for bit as ``now = t``, :meth:`add_gyro_block`
        of the gyro samples (stamps ``gyro_t`` in order, rows ``gyro_w``, variances
        ``gyro_var``), then :func:`feed_canonical` of the encoder readings and star frames
        (its tuples) and the actuator state at t. A tick without star frames, with at most one
        encoder reading, everything accepted by the input checks and stamped at the filter's
        step after the gyro samples, runs as ONE compiled program per axis (the gyro samples,
        the encoder and actuator updates: the same kernels in the same order); the encoder's
        stuck tracker, robust test scale and innovation monitor then read that program's prior
        snapshot and NIS. Anything else goes the separate ways."""
        self.now = t
        if not (
            len(encoders) <= 1
            and self._pair is not None
            and self._feed_fused(t, gyro_t, gyro_w, gyro_var, encoders, stars, delta, delta_dot)
        ):
            self.add_gyro_block(gyro_t, gyro_w, gyro_var)
            feed_canonical(self, [], encoders, stars, t, delta, delta_dot)

    def _feed_fused(self, t, gyro_t, gyro_w, gyro_var, encoders, stars, delta, delta_dot) -> bool:
        """The one-program path of :meth:`feed_block`; False (nothing done) when it does not
        apply. With star frames: the gyro samples and the encoder reading in one program, then
        the frames and the actuator state the separate ways (feed_canonical's order)."""
        plan = self._gyro_plan(gyro_t, gyro_w, gyro_var)
        if not plan:
            return False
        t_cur = plan[5]  # the filter clock after the gyro samples
        p = self.p
        dt = self.dt
        isf = math.isfinite
        t_future = t + p.max_future_stamp_s + _EPS_T

        def at_step(ts: float) -> bool:  # _fuse: no predict, no replay; not in the future
            return ts > t_cur - dt / 2 + _EPS_T and t_cur + dt > ts + _EPS_T and ts <= t_future

        # the checks of add_encoder / add_actuator (any reject: the separate ways)
        enc = None
        if encoders:
            stamp, angle, valid, var = encoders[0]
            a = np.asarray(angle, float)
            if not valid or a.ndim != 1 or a.shape[0] < 2:
                return False
            a0, a1 = a[:2].tolist()
            if not (isf(a0) and isf(a1)) or max(abs(a0), abs(a1)) > 2 * p.angle_range:
                return False
            r = var if var is not None else p.encoder_sigma**2
            # _stuck: a reading unlike the last one restarts the count, so it is never
            # rejected (with encoder_stuck_samples >= 2)
            if not at_step(stamp) or (a0, a1) == self._enc_last or p.encoder_stuck_samples < 2:
                return False
            enc = (stamp, a, r, a0, a1)
        if stars:
            if enc is None:
                return False
            return self._feed_fused_run(
                plan, enc, _ENC_ACT_CODES[:1], [(a1, r)], [(a0, r)], t, stars, delta, delta_dot
            )
        d = np.asarray(delta, float)
        v = np.asarray(delta_dot, float)
        if d.shape != (2,) or v.shape != (2,) or not at_step(t):
            return False
        d0, d1 = d.tolist()
        v0, v1 = v.tolist()
        if not (isf(d0) and isf(d1) and isf(v0) and isf(v1)):
            return False
        if max(abs(d0), abs(d1)) > 1.0 or max(abs(v0), abs(v1)) > 1.0:
            return False
        rp, rv = p.actuator_sigma_pos**2, p.actuator_sigma_vel**2
        ex_p = [(d0, rp), (v0, rv)]
        ex_r = [(d1, rp), (v1, rv)]
        if enc is not None:
            ex_p.insert(0, (enc[4], enc[2]))  # pitch: encoder about payload y
            ex_r.insert(0, (enc[3], enc[2]))
        extra = _ENC_ACT_CODES if enc is not None else _ENC_ACT_CODES[1:]
        act = (d0, d1, v0, v1, rp, rv)
        return self._feed_fused_run(plan, enc, extra, ex_p, ex_r, t, (), delta, delta_dot, act)

    def _feed_fused_run(
        self, plan, enc, extra, ex_p, ex_r, t, stars, delta, delta_dot, act=None
    ) -> bool:
        """Run the program of :meth:`_feed_fused` and do its bookkeeping. ``stars``: frames
        fed after the encoder, then the actuator state (``delta``, ``delta_dot``) by
        :meth:`add_actuator`; no frames: the actuator updates were in the program, ``act`` =
        (d0, d1, v0, v1, rp, rv) their values."""
        code, sn, zp, rpp, zr, rrr = self._gyro_program_arrays(plan, extra, ex_p, ex_r)
        fp, fr = self.f["pitch"], self.f["roll"]
        fp.x, fp.P, Xp, Pp, nis_p, fr.x, fr.P, Xr, Pr, nis_r = kf_program_pair(
            fp.x, fp.P, fr.x, fr.P, *self._pair, code, zp, rpp, sn, code, zr, rrr, sn
        )
        self._gyro_commit(plan, Xp, Pp, nis_p, Xr, Pr, nis_r)
        step = self.hist[-1]
        if enc is not None:
            stamp, a, r, a0, a1 = enc
            ie = len(code) - len(ex_p)  # the encoder update's position in the program
            # prior = the posterior of the last gyro sample (snapshot -2)
            self._stuck(a, r, pay=(float(Xr[-2][fr.i_pay]), float(Xp[-2][fp.i_pay])))
            for ax, X, Pm, nis, z in (
                ("pitch", Xp[-2], Pp[-2], float(nis_p[ie]), a1),
                ("roll", Xr[-2], Pr[-2], float(nis_r[ie]), a0),
            ):
                scale = self._encoder_test_scale(ax, r, X, Pm)
                step.meas.append((ax, "encoder", z, r))
                self._monitor(ax, "encoder", nis * scale)  # no events (only star raises them)
                if self.record_nis:
                    self.nis.append((self.t, ax, "encoder", nis))
            self.last["encoder"] = stamp
        if stars:
            step.x = {"pitch": Xp[-1], "roll": Xr[-1]}
            step.P = {"pitch": Pp[-1], "roll": Pr[-1]}
            for stamp, _pub, _seq, q, cov, valid in sorted(stars, key=lambda m: (m[1], m[2])):
                self.add_star(stamp, quaternion_xyzw=q, cov=cov, valid=valid)
            self.add_actuator(t, delta, delta_dot)
            return True
        d0, d1, v0, v1, rp, rv = act
        na = len(code) - 2
        step.meas.extend(
            [
                ("pitch", "act_pos", d0, rp),
                ("pitch", "act_vel", v0, rv),
                ("roll", "act_pos", d1, rp),
                ("roll", "act_vel", v1, rv),
            ]
        )
        if self.record_nis:
            for ax, nis in (("pitch", nis_p), ("roll", nis_r)):
                self.nis.append((self.t, ax, "act_pos", float(nis[na])))
                self.nis.append((self.t, ax, "act_vel", float(nis[na + 1])))
        step.x = {"pitch": Xp[-1], "roll": Xr[-1]}
        step.P = {"pitch": Pp[-1], "roll": Pr[-1]}
        self.last["actuator"] = t
        return True

    # ------------------------------------------------------------------ outputs
    def health(self, t: float) -> tuple[bool, str, dict[str, float]]:
        p = self.p
        ages = {k: t - v for k, v in self.last.items()}
        limits = self._limits
        if limits is None:
            limits = self._limits = {
                "imu": p.imu_timeout_s,
                "encoder": p.encoder_timeout_s,
                "actuator": p.actuator_timeout_s,
                "star": p.star_timeout_periods * p.star_period_s,
            }
        reasons = []
        for k, lim in limits.items():
            if not ages[k] <= lim:
                why = self.last_reject.get(k, "")
                age = "never received" if math.isinf(ages[k]) else f"{ages[k]:.2f} s old"
                reasons.append(
                    f"{k} stale ({age} > {lim:.2f} s)" + (f"; last reject: {why}" if why else "")
                )
        for ax in self.axes:
            fa = self.f[ax]
            if not all_finite(fa.P) or not all_finite(fa.x):
                reasons.append(f"{ax} filter diverged (NaN)")
            b = fa.x.item(fa.i_bias)
            if abs(b) > p.gyro_bias_max:
                reasons.append(
                    f"{ax} gyro bias estimate {b:.2e} rad/s beyond gyro_bias_max "
                    f"{p.gyro_bias_max:.1e}: gyro out of family"
                )
        if self.faults:
            reasons += list(self.faults.values())
        return (not reasons), "; ".join(reasons), ages

    def estimate(self, t: float) -> Estimate:
        """Posterior at t (predicted forward if the last IMU step is older; not committed)."""
        x = {}
        P = {}
        bias = {}
        names = {}
        steps = round((t - self.t) / self.dt)
        for ax, fa in self.f.items():
            xa, Pa = fa.x, fa.P
            for _ in range(max(0, steps)):
                xa = fa.F @ xa + fa.Gam[:, 0] * self.u[_AXIS_ACT[ax]]
                Pa = fa.F @ Pa @ fa.F.T + fa.Qd
            n = fa.n - 1
            x[ax], P[ax], bias[ax] = xa[:n].copy(), Pa[:n, :n].copy(), xa.item(n)
            names[ax] = fa.rm.state_names
        fr, fp = self.f["roll"], self.f["pitch"]
        xr, xp, Pr, Pp = x["roll"], x["pitch"], P["roll"], P["pitch"]
        ir, ip, irr, ipr = fr.i_pay, fp.i_pay, fr.i_pay_rate, fp.i_pay_rate
        # Python floats of the same values (hypot / sqrt / max give the same results)
        tilt = tilt_from_axes(
            xr.item(ir),
            xp.item(ip),
            math.sqrt(max(Pr.item(ir, ir), 0)),
            math.sqrt(max(Pp.item(ip, ip), 0)),
            xr.item(irr),
            xp.item(ipr),
            math.sqrt(max(Pr.item(irr, irr), 0)),
            math.sqrt(max(Pp.item(ipr, ipr), 0)),
        )
        ok, reason, ages = self.health(t)
        # the covariance is that of the linear filter; its error grows with the motion it
        # linearises (kinematics latched at the last tick, reduced model, small-angle tilt):
        # a relative floor, validated against truth (docs/faults.md, "Sigma calibration")
        p = self.p
        return Estimate(
            t=t,
            names=names,
            x=x,
            P=P,
            bias=bias,
            tilt=tilt[0],
            tilt_sigma=math.hypot(tilt[1], p.tilt_sigma_rel * tilt[0]),
            tilt_rate=tilt[2],
            tilt_rate_sigma=math.hypot(tilt[3], p.rate_sigma_rel * tilt[2]),
            valid=ok,
            reason=reason,
            perfect_measurement=False,
            ages=ages,
        )


class TruthEstimator:
    """Perfect-measurement mode (paper reproduction): the reduced state is taken from truth.

    Every output carries ``perfect_measurement=True``. ``idx`` maps each axis' reduced state to
    the full state x = [q, q_dot] of the plant.

    Frames: the controller's axes are the payload's (the capsule moves along payload x and y),
    so the balloon and tether angles are given in the payload's yaw frame, as the real sensors
    see them (star tracker and encoder are payload-mounted). The plant's coordinates are not:
    the tether's ``phi_T, theta_T`` are angles from the inertial vertical in inertial axes, the
    balloon's ``phi_B, theta_B`` are in its own yaw frame (``psi_B``). With ``coords`` (the
    plant's coordinate names) each tilt pair is rotated by the yaw difference ``d = psi_P -
    psi_X`` (small-angle tilt vector, ``[phi', theta'] = [[c, s], [-s, c]] [phi, theta]``, rates
    with the ``d_dot`` term). Without the rotation (before 2026-12-13) the perfect-measurement
    runs did worse than the real estimator once the payload yawed: at 0.65 m/s^2 of air
    acceleration (wind x0.4 turning in 2 min) the tilt rms over the last 120 s was 2.3-3.2 deg
    and no drop, against 0.80 deg and drops at 219-229 s with it (``docs/control.md`` §6).
    """

    perfect_measurement = True

    def __init__(
        self, models: dict[str, ReducedModel], coords: tuple[str, ...] | list[str] | None = None
    ) -> None:
        self.models = models
        self.xfull: np.ndarray | None = None
        self.t = -math.inf
        self._rot: tuple | None = None  # (n, psi_P, [(psi_X or None, phi_X, theta_X)])
        if coords is not None and "psi_P" in coords:
            c = list(coords)
            pairs = [
                (
                    c.index(f"psi_{b}") if f"psi_{b}" in c else None,
                    c.index(f"phi_{b}"),
                    c.index(f"theta_{b}"),
                )
                for b in ("B", "T")
                if f"phi_{b}" in c and f"theta_{b}" in c
            ]
            self._rot = (len(c), c.index("psi_P"), pairs)

    def add_truth(self, t: float, q: np.ndarray, qd: np.ndarray) -> None:
        q = np.array(q, float)
        qd = np.array(qd, float)
        if self._rot is not None and q.shape[0] == self._rot[0]:
            _, i_psi, pairs = self._rot
            for j_psi, j_phi, j_th in pairs:
                d = q[i_psi] - (q[j_psi] if j_psi is not None else 0.0)
                dd = qd[i_psi] - (qd[j_psi] if j_psi is not None else 0.0)
                c, s = math.cos(d), math.sin(d)
                ph, th, phd, thd = q[j_phi], q[j_th], qd[j_phi], qd[j_th]
                q[j_phi], q[j_th] = c * ph + s * th, -s * ph + c * th
                qd[j_phi] = c * phd + s * thd + dd * (-s * ph + c * th)
                qd[j_th] = -s * phd + c * thd + dd * (-c * ph - s * th)
        self.xfull = np.concatenate([q, qd])
        self.t = t

    def set_command(self, t: float, u) -> None:  # interface parity with Estimator
        pass

    def estimate(self, t: float) -> Estimate:
        x, P, names = {}, {}, {}
        ok = self.xfull is not None and np.all(np.isfinite(self.xfull)) and abs(t - self.t) < 1e-6
        for ax, rm in self.models.items():
            xv = self.xfull[rm.idx] if self.xfull is not None else np.full(rm.n, np.nan)
            x[ax], P[ax], names[ax] = xv.copy(), np.zeros((rm.n, rm.n)), rm.state_names
        ip = {ax: rm.state_names.index(rm.coords[2]) for ax, rm in self.models.items()}
        ir = {ax: rm.state_names.index(rm.coords[2] + "_dot") for ax, rm in self.models.items()}
        tilt = tilt_from_axes(
            x["roll"][ip["roll"]],
            x["pitch"][ip["pitch"]],
            0,
            0,
            x["roll"][ir["roll"]],
            x["pitch"][ir["pitch"]],
            0,
            0,
        )
        return Estimate(
            t=t,
            names=names,
            x=x,
            P=P,
            bias={"pitch": 0.0, "roll": 0.0},
            tilt=tilt[0],
            tilt_sigma=0.0,
            tilt_rate=tilt[2],
            tilt_rate_sigma=0.0,
            valid=bool(ok),
            reason="" if ok else "no truth at this tick",
            perfect_measurement=True,
            ages={},
        )


def feed_canonical(
    est: Estimator,
    imus: list,
    encoders: list,
    stars: list,
    t: float,
    delta: np.ndarray,
    delta_dot: np.ndarray,
) -> None:
    """Feed one control tick's inputs in the canonical order of docs/architecture.md.

    IMU samples by stamp, encoder readings (arrival order), star tracker frames by publish stamp,
    then the actuator state at t. Items are plain tuples so the in-process runner and the node
    shell share this one function:

    * imu: ``(stamp, seq, omega_P[3], var[3] or None)``
    * encoder: ``(stamp, angle[2], valid, var)``
    * star: ``(stamp, publish_stamp, seq, quaternion_xyzw[4], covariance[9], valid)``
    """
    est.now = t
    for stamp, _seq, w, var in sorted(imus, key=lambda m: (m[0], m[1])):
        est.add_gyro(stamp, w, var=var)
    for stamp, angle, valid, var in encoders:
        est.add_encoder(stamp, angle, valid=valid, var=var)
    for stamp, _pub, _seq, q, cov, valid in sorted(stars, key=lambda m: (m[1], m[2])):
        est.add_star(stamp, quaternion_xyzw=q, cov=cov, valid=valid)
    est.add_actuator(t, delta, delta_dot)


def gyro_variance(cov9) -> np.ndarray | None:
    """Per-axis gyro variance from a row-major 3x3 covariance (None when unknown)."""
    c = np.asarray(cov9, float).ravel()
    return c[[0, 4, 8]] if c.size == 9 and c[0] > 0 else None
