"""Fixed-rate LQR controller with command shaping, anti-windup and safe mode (ROS-free core).

Tick at t_k (default 20 Hz): ``u_lqr = -G x_hat`` per axis (x_hat from the estimator, the
actuator entries replaced by the measured actuator state), then shaping, then the command is held
on [t_k, t_k + dt) (zero-order hold) and fed back to the estimator (the estimator propagates with
the APPLIED command: this is the anti-windup of the only dynamic element of the loop; the LQR
itself has no integrator state that could wind up).

Shaping (per axis; the actuator is kinematic, ``delta_ddot = K_delta u``, held constant over the
tick): the admissible acceleration interval is the intersection of
  1. ``|a| <= accel_max``;
  2. velocity: ``|v + a dt| <= delta_dot_max - delta_dot_margin``;
  3. braking distance: after the tick the capsule can still stop with deceleration
     ``brake_accel`` before ``delta_max - delta_margin``; the position peak INSIDE the tick is
     bounded too. Stroke side: ``d1 + max(v1, 0)^2 / (2 a_b) <= d_lim`` (and mirrored).
If the constraints conflict (only from a state outside the envelope), position wins over
velocity, velocity over the acceleration limit.

Modes: IDLE (no valid estimate yet: brake to rest and hold), CONTROL (LQR), SAFE (inputs stale or
invalid: return to centre at ``safe_speed``/``safe_accel`` and hold). SAFE is left only after the
inputs have been healthy for ``safe_exit_healthy_s``. Every mode change carries its reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .estimator import Estimate
from .kf_kernels import all_finite
from .lqr import Gains
from .params import ControllerParams

__all__ = ["MODE_CONTROL", "MODE_IDLE", "MODE_SAFE", "Command", "Controller", "shape_accel"]

MODE_IDLE = 0
MODE_CONTROL = 1
MODE_SAFE = 2
MODE_NAMES = {MODE_IDLE: "IDLE", MODE_CONTROL: "CONTROL", MODE_SAFE: "SAFE"}
_AXIS_ACT = {"pitch": 0, "roll": 1}


@dataclass(frozen=True)
class Command:
    t: float
    u: np.ndarray  # [m/s^2 per K_delta] applied (shaped) input per axis
    u_lqr: np.ndarray  # raw LQR input (NaN outside CONTROL)
    delta_target: np.ndarray  # [m] displacement the shaping steers to (NaN when unused)
    limited: np.ndarray  # bool per axis: shaping changed the command
    mode: int
    reason: str
    perfect_measurement: bool


def _brake_upper(d: float, v: float, dt: float, d_lim: float, a_b: float) -> float:
    """Largest a such that, after holding a for dt, braking at a_b stops before d_lim, and the
    position peak within the tick stays below d_lim."""
    # case A: v1 = v + a dt >= 0 at the end of the tick
    alpha, beta = 1.0 / (2.0 * a_b), dt / 2.0
    gamma = d + v * dt / 2.0 - d_lim  # f at v1 = 0 minus d_lim
    if gamma <= 0.0:
        w = (-beta + math.sqrt(beta * beta - 4.0 * alpha * gamma)) / (2.0 * alpha)
        return (w - v) / dt
    # case B: must reverse within the tick; the peak d + v^2/(2|a|) (v > 0) must stay <= d_lim
    room = d_lim - d
    if v > 0.0 and room > 0.0:
        return -max(v * v / (2.0 * room), v / dt)
    # already at/over the limit: drive back as hard as allowed (caller clips)
    return -math.inf


def shape_accel(
    a_cmd: float, d: float, v: float, dt: float, p: ControllerParams
) -> tuple[float, bool]:
    """Admissible acceleration closest to ``a_cmd`` for actuator state (d, v). See module doc."""
    d_lim = p.delta_max - p.delta_margin
    v_lim = p.delta_dot_max - p.delta_dot_margin
    a_max, a_b = p.accel_max, p.brake_accel
    finite = math.isfinite(a_cmd)
    if not finite:
        a_cmd = -v / dt  # brake
    lo_a, hi_a = -a_max, a_max
    lo_v, hi_v = (-v_lim - v) / dt, (v_lim - v) / dt
    hi_p = _brake_upper(d, v, dt, d_lim, a_b)
    lo_p = -_brake_upper(-d, -v, dt, d_lim, a_b)
    lo, hi = max(lo_a, lo_v, lo_p), min(hi_a, hi_v, hi_p)
    if lo <= hi:
        a = min(max(a_cmd, lo), hi)
    else:
        # conflict: position > velocity > acceleration
        a = min(max(a_cmd, lo_a), hi_a)
        if max(lo_v, lo_p) <= min(hi_v, hi_p):
            a = min(max(a, max(lo_v, lo_p)), min(hi_v, hi_p))
        else:
            a = min(max(a, lo_p), hi_p) if lo_p <= hi_p else (hi_p if d > 0 else lo_p)
            if not math.isfinite(a):
                a = -a_max if d > 0 else a_max
    return a, (not finite) or abs(a - a_cmd) > 1e-12 * max(1.0, abs(a_cmd))


class Controller:
    """u = -G x_hat with shaping and safe mode. Refuses gains that do not match the plant."""

    def __init__(
        self, gains: Gains, p: ControllerParams, plant_params=None, damper: bool | None = None
    ) -> None:
        if plant_params is not None:
            gains.check_params(plant_params, damper)
        self.gains = gains
        self.p = p
        self.dt = p.dt
        self.K_delta = gains.K_delta
        self.G = {ax: g.G.ravel().copy() for ax, g in gains.axes.items()}
        self.mode = MODE_IDLE
        self.reason = "initialising: no valid estimate yet"
        self.healthy_since: float | None = None
        self.transitions: list[tuple[float, int, str]] = []
        self._delta_ix: dict[str, tuple] = {}  # axis: (names, i_delta, i_delta_dot)

    def _set_mode(self, t: float, mode: int, reason: str) -> None:
        if mode != self.mode:
            self.transitions.append((t, mode, reason))
        self.mode, self.reason = mode, reason

    def _update_mode(self, t: float, est: Estimate) -> None:
        ok = est.valid
        for ax in self.G:
            if not all_finite(est.x[ax]):
                ok = False
        why = est.reason or ("estimate contains NaN" if not ok else "")
        if self.mode == MODE_IDLE:
            if ok:
                self._set_mode(t, MODE_CONTROL, "estimate valid: closed loop")
            else:
                self.reason = f"initialising: {why}"
        elif self.mode == MODE_CONTROL:
            if not ok:
                self.healthy_since = None
                self._set_mode(t, MODE_SAFE, f"safe mode: {why}")
        elif self.mode == MODE_SAFE:
            if not ok:
                self.healthy_since = None
                self.reason = f"safe mode: {why}"
            else:
                if self.healthy_since is None:
                    self.healthy_since = t
                if t - self.healthy_since >= self.p.safe_exit_healthy_s - 1e-9:
                    self._set_mode(
                        t,
                        MODE_CONTROL,
                        f"inputs healthy for {t - self.healthy_since:.2f} s: closed loop resumed",
                    )
                else:
                    self.reason = (
                        f"safe mode: recovering, inputs healthy for {t - self.healthy_since:.2f} s"
                    )

    def tick(self, t: float, est: Estimate, delta: np.ndarray, delta_dot: np.ndarray) -> Command:
        """One control tick at t with the estimate and the measured actuator state."""
        self._update_mode(t, est)
        d_meas = np.asarray(delta, float)
        v_meas = np.asarray(delta_dot, float)
        act_ok = bool(all_finite(d_meas) and all_finite(v_meas))
        if not act_ok and self.mode == MODE_CONTROL:
            self._set_mode(t, MODE_SAFE, "safe mode: actuator state NaN")
        # per actuator j (Python lists, arrays in the Command: the same values)
        u = [0.0, 0.0]
        u_lqr = [math.nan, math.nan]
        target = [math.nan, math.nan]
        limited = [False, False]
        for ax, G in self.G.items():
            j = _AXIS_ACT[ax]
            d = float(d_meas[j]) if act_ok else 0.0
            v = float(v_meas[j]) if act_ok else 0.0
            if self.mode == MODE_CONTROL:
                x = est.x[ax].copy()
                names = est.names[ax]
                ix = self._delta_ix.get(ax)
                if ix is None or ix[0] is not names:  # the estimate's state names, looked up once
                    ix = (names, names.index(f"delta_{j + 1}"), names.index(f"delta_{j + 1}_dot"))
                    self._delta_ix[ax] = ix
                x[ix[1]] = d
                x[ix[2]] = v
                u_lqr[j] = -float(G @ x)
                a_cmd = self.K_delta * u_lqr[j]
            elif self.mode == MODE_SAFE:
                target[j] = 0.0
                a_cmd = self._to_centre(d, v)
            else:
                target[j] = d
                a_cmd = -v / self.dt
            if not act_ok:
                a_cmd = 0.0
            a, lim = shape_accel(a_cmd, d, v, self.dt, self.p)
            u[j] = a / self.K_delta
            limited[j] = lim
        return Command(
            t=t,
            u=np.array(u),
            u_lqr=np.array(u_lqr),
            delta_target=np.array(target),
            limited=np.array(limited, dtype=bool),
            mode=self.mode,
            reason=self.reason,
            perfect_measurement=bool(est.perfect_measurement),
        )

    def _to_centre(self, d: float, v: float) -> float:
        """Acceleration towards the centre: speed <= safe_speed, accel <= safe_accel (faster
        braking allowed only while |v| exceeds safe_speed)."""
        vs, a_s = self.p.safe_speed, self.p.safe_accel
        tau = max(vs / a_s, 2.0 * self.dt)
        v_target = -min(max(d / tau, -vs), vs)
        v_target = math.copysign(min(abs(v_target), math.sqrt(2 * a_s * abs(d))), v_target)
        lim = a_s if abs(v) <= vs + 1e-9 else self.p.accel_max
        return min(max((v_target - v) / self.dt, -lim), lim)
