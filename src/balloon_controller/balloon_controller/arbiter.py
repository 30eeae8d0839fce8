"""Drop-epoch arbiter (ROS-free core): release the capsule once, only on good data.

Conditions (with margin for the estimate's uncertainty, k_sigma, default 3)::

    tilt + k * sigma_tilt  < tilt_max                                   (0.5 deg)
    rate + k * sigma_rate  < tilt_rate_max - tilt_rate_allowance        (0.1 deg/s - 0)

(the allowance, packaged default 0: the estimator's sigma is calibrated against truth across
the campaign envelope, docs/faults.md "Sigma calibration"; a positive value is an extra margin)

held continuously for ``dwell_s`` on inputs that are OK: estimate valid (every sensor fresh and
every innovation monitor, star tracker, encoder and gyro, within its test), finite, not older than
``max_estimate_age_s``, backed by a VALID star-tracker frame exposed at most ``max_star_age_s``
before the tick (release-specific and stricter than the estimator's ``star_timeout_periods``: the
controller may coast on the gyros through a short outage, the release may not; docs/control.md,
"Fault detection"), controller in CONTROL mode (never SAFE/IDLE). Any bad input resets the
dwell and inhibits release; one that follows OK inputs (a fault, an innovation alarm, a SAFE
entry) also starts a hold-off of ``consistency_holdoff_s`` (it runs alongside the dwell) in
which no release is made: an estimate that was inconsistent a moment ago must stay consistent
for several windows of the innovation monitors before the arbiter trusts its sigma. The
release is issued once and latched; every evaluation carries its reason. The next-window
prediction propagates the current estimate with the disturbance-free closed-loop reduced model
(sampled at the control period) over ``prediction_horizon_s`` and reports the first time both
conditions would hold with the current uncertainty (0 inside a window, NaN if none within the
horizon or without a predictor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numba import njit

from .controller import MODE_CONTROL, MODE_NAMES
from .estimator import Estimate
from .params import ArbiterParams

__all__ = [
    "STATE_INHIBITED",
    "STATE_IN_WINDOW",
    "STATE_RELEASED",
    "STATE_WAITING",
    "Arbiter",
    "DropStatus",
    "Release",
    "WindowPredictor",
]

STATE_WAITING = 0
STATE_IN_WINDOW = 1
STATE_RELEASED = 2
STATE_INHIBITED = 3
STATE_NAMES = {0: "WAITING", 1: "IN_WINDOW", 2: "RELEASED", 3: "INHIBITED"}


@dataclass(frozen=True)
class DropStatus:
    t: float
    tilt: float
    tilt_limit: float
    tilt_margin: float
    tilt_rate: float
    tilt_rate_limit: float
    tilt_rate_margin: float
    k_sigma: float
    tilt_ok: bool
    tilt_rate_ok: bool
    inputs_ok: bool
    time_in_window: float
    dwell_required: float
    next_window_eta: float
    state: int
    armed: bool
    released: bool
    reason: str
    perfect_measurement: bool


@dataclass(frozen=True)
class Release:
    t: float
    tilt: float
    tilt_rate: float
    tilt_sigma: float
    tilt_rate_sigma: float
    reason: str
    perfect_measurement: bool


class WindowPredictor:
    """Disturbance-free closed-loop propagation of the estimate (both axes).

    ``Acl`` per axis is the reduced closed loop ``A - B G``; the powers of its ZOH transition over
    ``dt`` are precomputed so a prediction is one batched matrix product.
    """

    def __init__(
        self,
        Acl: dict[str, np.ndarray],
        i_angle: dict[str, int],
        i_rate: dict[str, int],
        dt: float,
        horizon_s: float,
    ) -> None:
        self.dt = dt
        n_steps = max(1, int(horizon_s / dt))
        self.rows = {}
        for ax, A in Acl.items():
            Phi = sla.expm(A * dt)
            P = np.empty((n_steps, 2, A.shape[0]))
            M = np.eye(A.shape[0])
            for k in range(n_steps):
                M = Phi @ M
                P[k, 0] = M[i_angle[ax]]
                P[k, 1] = M[i_rate[ax]]
            self.rows[ax] = np.ascontiguousarray(P.reshape(2 * n_steps, A.shape[0]))

    def eta(
        self,
        x: dict[str, np.ndarray],
        tilt_lim: float,
        rate_lim: float,
        s_tilt: float,
        s_rate: float,
        k: float,
    ) -> float:
        # step by step, stopping at the first step in the window (compiled: the same rows as
        # one product over the whole horizon, summed in order, only as many as needed)
        i = _first_window(
            self.rows["roll"],
            self.rows["pitch"],
            np.ascontiguousarray(x["roll"], dtype=float),
            np.ascontiguousarray(x["pitch"], dtype=float),
            tilt_lim,
            rate_lim,
            k * s_tilt,
            k * s_rate,
        )
        return float(i * self.dt) if i > 0 else math.nan


@njit(cache=True)
def _first_window(Pr, Pp, xr, xp, tilt_lim, rate_lim, ks_tilt, ks_rate):  # pragma: no cover
    """1-based index of the first predicted step with tilt and rate (plus their k-sigma
    margins) below the limits, -1 if none within the horizon. Row 2i / 2i+1 of Pr / Pp maps the
    roll / pitch state to the angle / rate at step i + 1."""
    n = Pr.shape[0] // 2
    m = xr.shape[0]
    for i in range(n):
        r0 = 0.0
        r1 = 0.0
        p0 = 0.0
        p1 = 0.0
        for j in range(m):
            r0 += Pr[2 * i, j] * xr[j]
            r1 += Pr[2 * i + 1, j] * xr[j]
            p0 += Pp[2 * i, j] * xp[j]
            p1 += Pp[2 * i + 1, j] * xp[j]
        if math.hypot(r0, p0) + ks_tilt < tilt_lim and math.hypot(r1, p1) + ks_rate < rate_lim:
            return i + 1
    return -1


class Arbiter:
    """Evaluate at every control tick; :meth:`update` returns (status, release or None)."""

    def __init__(self, p: ArbiterParams, predictor: WindowPredictor | None = None) -> None:
        self.p = p
        self.predictor = predictor
        self.tilt_lim = math.radians(p.tilt_max_deg)
        self.rate_lim = math.radians(p.tilt_rate_max_deg_s)
        # the limit the estimate is held to: the requirement less the model-error allowance
        self.rate_cond = self.rate_lim - math.radians(p.tilt_rate_allowance_deg_s)
        self.window_start: float | None = None
        # the last inhibited tick that followed an OK one (None: none yet; the start-up before
        # the first valid estimate is not a loss of consistency)
        self.last_lost: float | None = None
        self._was_ok = False
        self.released: Release | None = None
        self.first_window: float | None = None
        self.decisions: list[tuple[float, str]] = []
        self._last_reason = ""
        self._last_head = ""  # self._last_reason up to its first ':'
        self._next_status = -math.inf
        self._eta = math.nan
        self._eta_t: float | None = None

    def status_due(self, t: float) -> bool:
        """True at the steady status rate (the caller publishes then)."""
        if t + 1e-9 >= self._next_status:
            period = 1.0 / self.p.status_rate_hz
            self._next_status = (math.floor(t / period + 1e-9) + 1) * period
            return True
        return False

    def _inputs(self, t: float, est: Estimate | None, mode: int, mode_reason: str) -> str:
        if est is None:
            return "no estimate"
        if not est.valid:
            return f"estimate invalid: {est.reason}"
        isf = math.isfinite
        if not (
            isf(est.tilt)
            and isf(est.tilt_rate)
            and isf(est.tilt_sigma)
            and isf(est.tilt_rate_sigma)
        ):
            return "estimate contains NaN/inf"
        if t - est.t > self.p.max_estimate_age_s + 1e-9:
            return f"estimate stale ({t - est.t:.2f} s old)"
        if est.t > t + 1e-9:
            return f"estimate stamped in the future ({est.t - t:.2f} s)"
        if not est.perfect_measurement:
            # the newest fused (valid, accepted) star frame; a missing age counts as never
            age = (est.ages or {}).get("star", math.inf) + max(t - est.t, 0.0)
            if not age <= self.p.max_star_age_s + 1e-9:
                what = "no valid frame" if math.isinf(age) else f"{age:.2f} s old"
                return (
                    f"star tracker not fresh for release (newest valid frame {what} > "
                    f"max_star_age_s {self.p.max_star_age_s:.2f} s)"
                )
        if mode != MODE_CONTROL:
            return f"controller in {MODE_NAMES.get(mode, mode)}: {mode_reason}"
        return ""

    def update(
        self,
        t: float,
        est: Estimate | None,
        controller_mode: int,
        controller_reason: str = "",
        predict: bool = True,
    ) -> tuple[DropStatus, Release | None]:
        p = self.p
        bad = self._inputs(t, est, controller_mode, controller_reason)
        k = p.k_sigma
        isf = math.isfinite
        if est is not None and isf(est.tilt) and isf(est.tilt_sigma):
            tilt_m = self.tilt_lim - (est.tilt + k * est.tilt_sigma)
        else:
            tilt_m = math.nan
        if est is not None and isf(est.tilt_rate) and isf(est.tilt_rate_sigma):
            rate_m = self.rate_cond - (est.tilt_rate + k * est.tilt_rate_sigma)
        else:
            rate_m = math.nan
        tilt_ok = bool(tilt_m > 0)
        rate_ok = bool(rate_m > 0)
        inputs_ok = not bad
        release = None
        if self.released is not None:
            state, reason = STATE_RELEASED, f"released at {self.released.t:.2f} s (latched)"
            self.window_start = None
        elif not inputs_ok:
            state, reason = STATE_INHIBITED, f"inhibited: {bad}"
            self.window_start = None
            if self._was_ok or self.last_lost is not None:
                self.last_lost = t
        elif tilt_ok and rate_ok:
            if self.window_start is None:
                self.window_start = t
                if self.first_window is None:
                    self.first_window = t
            state = STATE_IN_WINDOW
            dwell = t - self.window_start
            # the hold-off runs alongside the dwell: release at the later of the two
            since = math.inf if self.last_lost is None else t - self.last_lost
            held_off = since < p.consistency_holdoff_s - 1e-9
            if (
                dwell + 1e-9 >= p.dwell_s
                and not held_off
                and p.armed
                and t + 1e-9 >= p.earliest_release_s
            ):
                reason = (
                    f"release: tilt margin {math.degrees(tilt_m):.3f} deg, rate margin "
                    f"{math.degrees(rate_m):.4f} deg/s held {dwell:.2f} s >= dwell "
                    f"{p.dwell_s:.2f} s at {k:g} sigma"
                    + (
                        f" and {p.tilt_rate_allowance_deg_s:g} deg/s rate allowance"
                        if p.tilt_rate_allowance_deg_s
                        else ""
                    )
                )
                release = Release(
                    t=t,
                    tilt=est.tilt,
                    tilt_rate=est.tilt_rate,
                    tilt_sigma=est.tilt_sigma,
                    tilt_rate_sigma=est.tilt_rate_sigma,
                    reason=reason,
                    perfect_measurement=est.perfect_measurement,
                )
                self.released = release
                state = STATE_RELEASED
            elif held_off:
                reason = (
                    f"in window {dwell:.2f} s; consistency hold-off {since:.2f}/"
                    f"{p.consistency_holdoff_s:.2f} s since the last inhibited tick"
                )
            elif not p.armed:
                reason = f"in window {dwell:.2f} s but not armed"
            elif t + 1e-9 < p.earliest_release_s:
                reason = f"in window {dwell:.2f} s; release not before {p.earliest_release_s} s"
            else:
                reason = f"in window, dwelling {dwell:.2f}/{p.dwell_s:.2f} s"
        else:
            self.window_start = None
            state = STATE_WAITING
            parts = []
            if not tilt_ok:
                parts.append(f"tilt margin {math.degrees(tilt_m):.3f} deg <= 0")
            if not rate_ok:
                parts.append(f"rate margin {math.degrees(rate_m):.4f} deg/s <= 0")
            reason = "waiting: " + ", ".join(parts)
        self._was_ok = self._was_ok or inputs_ok
        in_win = (t - self.window_start) if self.window_start is not None else 0.0
        eta = math.nan
        if state == STATE_IN_WINDOW:
            eta = 0.0
        elif (
            self.predictor is not None and est is not None and inputs_ok and state == STATE_WAITING
        ):
            if predict or self._eta_t is None:
                self._eta = self.predictor.eta(
                    est.x, self.tilt_lim, self.rate_cond, est.tilt_sigma, est.tilt_rate_sigma, k
                )
                self._eta_t = t
            # between predictions report the held prediction, aged
            eta = max(self._eta - (t - self._eta_t), 0.0) if math.isfinite(self._eta) else math.nan
        head = reason.partition(":")[0]
        if head != self._last_head or release is not None:
            self.decisions.append((t, reason))
        self._last_reason, self._last_head = reason, head
        status = DropStatus(
            t=t,
            tilt=est.tilt if est else math.nan,
            tilt_limit=self.tilt_lim,
            tilt_margin=tilt_m,
            tilt_rate=est.tilt_rate if est else math.nan,
            tilt_rate_limit=self.rate_lim,
            tilt_rate_margin=rate_m,
            k_sigma=k,
            tilt_ok=tilt_ok,
            tilt_rate_ok=rate_ok,
            inputs_ok=inputs_ok,
            time_in_window=in_win,
            dwell_required=p.dwell_s,
            next_window_eta=eta,
            state=state,
            armed=p.armed,
            released=self.released is not None,
            reason=reason,
            perfect_measurement=bool(est.perfect_measurement) if est else False,
        )
        return status, release
