"""Plant simulator: nonlinear (generated EOM) or linear model, fixed-step RK4, stepper limits.

State x = [q, q_dot] in the coordinate order of docs/architecture.md (n = 13, or 15 with the
damper). Integration with step h = dt_plant / n_substeps: the nonlinear model by classical RK4; the
linear model by its exact zero-order-hold discretization (matrix exponential; the balloon force
-- drag, Froude-Krylov -- evaluated at mid-step), which is both exact for the linear part and
~5x cheaper. The capsule acceleration is piecewise constant over each substep (zero-order hold
of the command at the control rate, then limited per substep), so delta and delta_dot are
integrated exactly by both.

Stepper motor (kinematic actuator, delta_ddot = K_delta u) limits, per substep h:
- rate: if |delta_dot + a h| would exceed delta_dot_max, a is cut so it lands on the limit;
- hard stop: if delta would pass +-delta_max, the capsule is brought to rest within the substep
  (a = -delta_dot / h, overshoot <= delta_dot h / 2, then delta is clamped to the stop); a
  command pushing into a stop at rest is ignored.
Both are flagged in :meth:`Plant.actuator_state`.

The hot loop (all substeps of one :meth:`Plant.advance` call) runs in numba.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit
from scipy.linalg import expm

from . import _generated_eom as eom
from .atmosphere import local_atmosphere
from .disturbances import DisturbanceTruth, Weather, balloon_force, force_constants
from .model import ACTUATED, COORDS, COORDS_DAMPER, linear_model, pack_params
from .params import PlantParams

__all__ = ["ActuatorState", "Plant", "PlantSim", "PlantTruth", "TruthBatch"]

_IG = eom.P_NAMES.index("g")
_FREE13 = np.array([i for i in range(13) if i not in ACTUATED])
_FREE15 = np.array([i for i in range(15) if i not in ACTUATED])


@njit(cache=True)
def _chol_solve(A, b):
    """Solve A x = b for symmetric positive definite A in place (Cholesky, small n)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * b[k]
        b[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= A[k, i] * b[k]
        b[i] = s / A[i, i]
    return b


@njit(cache=True)
def _qdd_nonlinear(t, x, acc, nq, free, p, wp, ap, fbuf):
    q = np.zeros(15)
    qd = np.zeros(15)
    q[:nq] = x[:nq]
    qd[:nq] = x[nq:]
    M = eom.mass_matrix(q, p)
    f = eom.forcing(q, qd, p)
    balloon_force(t, q[0:3], qd[0:3], wp, ap, True, fbuf)
    f[0] += fbuf[0]
    f[1] += fbuf[1]
    f[2] += fbuf[2]
    nf = free.shape[0]
    Mff = np.empty((nf, nf))
    rhs = np.empty(nf)
    for i in range(nf):
        fi = free[i]
        rhs[i] = f[fi] - M[fi, 11] * acc[0] - M[fi, 12] * acc[1]
        for j in range(nf):
            Mff[i, j] = M[fi, free[j]]
    sol = _chol_solve(Mff, rhs)
    qdd = np.zeros(nq)
    for i in range(nf):
        qdd[free[i]] = sol[i]
    qdd[11] = acc[0]
    qdd[12] = acc[1]
    return qdd


@njit(cache=True)
def _qdd_linear(t, x, acc, nq, Alow, Bacc, Ex, wp, ap, fbuf):
    balloon_force(t, x[0:3], x[nq : nq + 3], wp, ap, False, fbuf)
    return Alow @ x + Bacc @ acc + Ex @ fbuf[0:3]


@njit(cache=True)
def _deriv(t, x, acc, nq, linear, free, p, wp, ap, Alow, Bacc, Ex, fbuf):
    if linear:
        qdd = _qdd_linear(t, x, acc, nq, Alow, Bacc, Ex, wp, ap, fbuf)
    else:
        qdd = _qdd_nonlinear(t, x, acc, nq, free, p, wp, ap, fbuf)
    dx = np.empty(2 * nq)
    dx[:nq] = x[nq:]
    dx[nq:] = qdd
    return dx


@njit(cache=True)
def _integrate(
    x,
    t,
    acc_cmd,
    nsub,
    h,
    nq,
    linear,
    free,
    p,
    wp,
    ap,
    Alow,
    Bacc,
    Ex,
    Phi_ptr,
    Phi_col,
    Phi_val,
    Gam,
    lim,
    flags,
    acc_out,
):
    """nsub substeps of size h; returns (x, t). flags[j] += rate, flags[2+j] += stop.

    Nonlinear: classical RK4. Linear: exact discretization x+ = Phi x + Gam [acc; F] of
    x_dot = A x + B acc + E_x F with the balloon force F at mid-step (zero-order hold).
    """
    fbuf = np.zeros(10)
    acc = np.zeros(2)
    dmax, vmax = lim[0], lim[1]
    for _ in range(nsub):
        stop_hit = np.zeros(2, dtype=np.bool_)
        for j in range(2):
            dl = x[11 + j]
            v = x[nq + 11 + j]
            a = acc_cmd[j]
            vn = v + a * h
            if vn > vmax:
                a = (vmax - v) / h
                flags[j] += 1
            elif vn < -vmax:
                a = (-vmax - v) / h
                flags[j] += 1
            dn = dl + v * h + 0.5 * a * h * h
            if dn > dmax:
                a = -v / h if v > 0.0 else 0.0
                stop_hit[j] = True
                flags[2 + j] += 1
            elif dn < -dmax:
                a = -v / h if v < 0.0 else 0.0
                stop_hit[j] = True
                flags[2 + j] += 1
            acc[j] = a
        if linear:
            # exact (zero-order-hold) step of the linear part; force at the mid-step
            rm = np.empty(3)
            for i in range(3):
                rm[i] = x[i] + 0.5 * h * x[nq + i]
            balloon_force(t + 0.5 * h, rm, x[nq : nq + 3], wp, ap, False, fbuf)
            xn = np.empty(2 * nq)
            for i in range(2 * nq):
                s = Gam[i, 0] * acc[0] + Gam[i, 1] * acc[1]
                s += Gam[i, 2] * fbuf[0] + Gam[i, 3] * fbuf[1] + Gam[i, 4] * fbuf[2]
                for k in range(Phi_ptr[i], Phi_ptr[i + 1]):  # Phi is block sparse (CSR)
                    s += Phi_val[k] * x[Phi_col[k]]
                xn[i] = s
            x = xn
        else:
            k1 = _deriv(t, x, acc, nq, linear, free, p, wp, ap, Alow, Bacc, Ex, fbuf)
            k2 = _deriv(
                t + 0.5 * h,
                x + 0.5 * h * k1,
                acc,
                nq,
                linear,
                free,
                p,
                wp,
                ap,
                Alow,
                Bacc,
                Ex,
                fbuf,
            )
            k3 = _deriv(
                t + 0.5 * h,
                x + 0.5 * h * k2,
                acc,
                nq,
                linear,
                free,
                p,
                wp,
                ap,
                Alow,
                Bacc,
                Ex,
                fbuf,
            )
            k4 = _deriv(t + h, x + h * k3, acc, nq, linear, free, p, wp, ap, Alow, Bacc, Ex, fbuf)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        t = t + h
        for j in range(2):
            if stop_hit[j]:
                x[11 + j] = min(max(x[11 + j], -dmax), dmax)
                x[nq + 11 + j] = 0.0
        acc_out[0] = acc[0]
        acc_out[1] = acc[1]
    return x, t


@njit(cache=True)
def _energy(x, nq, linear, p, Mlin, Klin, V0, ebuoy):
    """Total mechanical energy; ebuoy = [rho0 V g0 H_rho, H_rho] for the buoyancy potential."""
    if linear:
        e = 0.0
        for i in range(nq):
            for j in range(nq):
                e += 0.5 * (x[nq + i] * Mlin[i, j] * x[nq + j] + x[i] * Klin[i, j] * x[j])
        return e
    q = np.zeros(15)
    qd = np.zeros(15)
    q[:nq] = x[:nq]
    qd[:nq] = x[nq:]
    e = eom.kinetic_energy(q, qd, p) + eom.potential_energy(q, p) - V0
    return e - ebuoy[0] * (1.0 - math.exp(-q[2] / ebuoy[1]))


@njit(cache=True)
def _truth_vec(t, x, acc, nq, linear, free, p, wp, ap, Alow, Bacc, Ex, Mlin, Klin, V0, ebuoy):
    """[qdd (nq), C_PI (9), w_P (3), specific force P (3), r_imu (3), encoder (2), tilt,
    tilt rate, energy]."""
    fbuf = np.zeros(10)
    dx = _deriv(t, x, acc, nq, linear, free, p, wp, ap, Alow, Bacc, Ex, fbuf)
    q = np.zeros(15)
    qd = np.zeros(15)
    a = np.zeros(15)
    q[:nq] = x[:nq]
    qd[:nq] = x[nq:]
    a[:nq] = dx[nq:]
    y = eom.truth_kinematics(q, qd, a, p)
    C = y[0:9].reshape(3, 3)
    CT = y[9:18].reshape(3, 3)
    w = y[18:21]
    g0 = p[_IG]
    out = np.empty(nq + 24)
    out[:nq] = dx[nq:]
    out[nq : nq + 9] = y[0:9]
    out[nq + 9 : nq + 12] = w
    for i in range(3):
        out[nq + 12 + i] = C[i, 0] * y[24] + C[i, 1] * y[25] + C[i, 2] * (y[26] + g0)
    out[nq + 15 : nq + 18] = y[21:24]
    # tether direction (up along the tether) in P: C_PI C_TI^T e3
    tp = np.empty(3)
    for i in range(3):
        tp[i] = C[i, 0] * CT[2, 0] + C[i, 1] * CT[2, 1] + C[i, 2] * CT[2, 2]
    out[nq + 18] = math.atan2(-tp[1], tp[2])
    out[nq + 19] = math.atan2(tp[0], tp[2])
    out[nq + 20] = math.acos(min(1.0, max(-1.0, C[2, 2])))
    wx = C[0, 0] * w[0] + C[1, 0] * w[1] + C[2, 0] * w[2]
    wy = C[0, 1] * w[0] + C[1, 1] * w[1] + C[2, 1] * w[2]
    out[nq + 21] = math.sqrt(wx * wx + wy * wy)
    out[nq + 22] = _energy(x, nq, linear, p, Mlin, Klin, V0, ebuoy)
    out[nq + 23] = 0.0
    return out


@njit(cache=True)
def _integrate_record(
    x,
    t,
    acc_cmd,
    nsteps,
    nsub,
    h,
    nq,
    linear,
    free,
    p,
    wp,
    ap,
    Alow,
    Bacc,
    Ex,
    Phi_ptr,
    Phi_col,
    Phi_val,
    Gam,
    lim,
    flags,
    acc_out,
    Mlin,
    Klin,
    V0,
    ebuoy,
    flag_from,
):
    """nsteps plant steps of nsub substeps; row k = [t, x (2 nq), _truth_vec] after step k.
    ``flags`` are zeroed before step ``flag_from`` (they count that step and the later ones)."""
    width = 1 + 2 * nq + nq + 24
    rec = np.empty((nsteps, width))
    for k in range(nsteps):
        if k == flag_from:
            flags[:] = 0
        x, t = _integrate(
            x,
            t,
            acc_cmd,
            nsub,
            h,
            nq,
            linear,
            free,
            p,
            wp,
            ap,
            Alow,
            Bacc,
            Ex,
            Phi_ptr,
            Phi_col,
            Phi_val,
            Gam,
            lim,
            flags,
            acc_out,
        )
        rec[k, 0] = t
        rec[k, 1 : 1 + 2 * nq] = x
        rec[k, 1 + 2 * nq :] = _truth_vec(
            t, x, acc_out, nq, linear, free, p, wp, ap, Alow, Bacc, Ex, Mlin, Klin, V0, ebuoy
        )
    return x, t, rec


def _salt_numba_cache(*dispatchers) -> str:
    """Make the on-disk numba cache of this module depend on the code it calls.

    ``njit(cache=True)`` keys a compiled function on its own source file and bytecode only; the
    njit functions it calls in OTHER modules (the generated EOM, the balloon-force kernel) are
    frozen into the cached machine code. Regenerating ``_generated_eom.py`` (or editing
    ``disturbances.py``) would then silently keep the old physics in this module's cache. The
    index key of every cached function here is therefore salted with a hash of those sources
    (a changed callee = a cache miss = one recompile). Returns the salt.
    """
    import hashlib
    from pathlib import Path

    from . import disturbances

    h = hashlib.sha256()
    for mod in (eom, disturbances):
        h.update(Path(mod.__file__).read_bytes())
    salt = h.hexdigest()[:16]
    for disp in dispatchers:
        cache = getattr(disp, "_cache", None)
        orig = getattr(cache, "_index_key", None)
        if orig is None:  # numba without this hook: no caching rather than a stale cache
            continue

        def salted(sig, codegen, _orig=orig):
            return (*_orig(sig, codegen), salt)

        cache._index_key = salted
    return salt


_CACHE_SALT = _salt_numba_cache(
    _chol_solve,
    _qdd_nonlinear,
    _qdd_linear,
    _deriv,
    _integrate,
    _energy,
    _truth_vec,
    _integrate_record,
)


@dataclasses.dataclass(frozen=True)
class TruthBatch:
    """Truth after each plant step of one :meth:`Plant.advance_record` call (row k = step k)."""

    t: np.ndarray  #: [s] (k,)
    q: np.ndarray  #: (k, n)
    qd: np.ndarray  #: (k, n)
    qdd: np.ndarray  #: (k, n)
    C_PI: np.ndarray  #: (k, 3, 3)
    omega_P: np.ndarray  #: [rad/s] (k, 3)
    specific_force_P: np.ndarray  #: [m/s^2] (k, 3)
    r_imu_I: np.ndarray  #: [m] (k, 3)
    encoder: np.ndarray  #: [rad] (k, 2)
    tilt: np.ndarray  #: [rad] (k,)
    tilt_rate: np.ndarray  #: [rad/s] (k,)
    energy: np.ndarray  #: [J] (k,)


@dataclasses.dataclass(frozen=True)
class PlantTruth:
    """True plant state at time t (frames per docs/architecture.md; I is z-up inertial)."""

    t: float  #: [s] simulation time
    q: np.ndarray  #: [m, rad] generalized coordinates (n,)
    qd: np.ndarray  #: [m/s, rad/s] their rates (n,)
    qdd: np.ndarray  #: [m/s^2, rad/s^2] their accelerations (n,)
    C_PI: np.ndarray  #: [-] payload rotation, v_P = C_PI v_I (3, 3)
    omega_P: np.ndarray  #: [rad/s] payload angular velocity w.r.t. I, in P (3,)
    specific_force_P: np.ndarray  #: [m/s^2] a - g at the IMU point, in P (3,) (at rest ~ +g z)
    r_imu_I: np.ndarray  #: [m] IMU position in I (3,)
    encoder: np.ndarray  #: [rad] tether-to-payload angles (about x_P, about y_P) (2,)
    tilt: float  #: [rad] capsule tilt from vertical, arccos(C_PI[2, 2])
    tilt_rate: float  #: [rad/s] norm of the horizontal (I) components of payload ang. vel.
    energy: float  #: [J] total mechanical energy (kinetic + gravity + buoyancy potential)


@dataclasses.dataclass(frozen=True)
class ActuatorState:
    """Stepper state and limit flags over the last advance() call."""

    t: float  #: [s]
    delta: np.ndarray  #: [m] capsule displacement (delta_1, delta_2)
    delta_dot: np.ndarray  #: [m/s]
    accel: np.ndarray  #: [m/s^2] acceleration applied in the last substep (after limits)
    rate_limited: np.ndarray  #: [bool] rate limit hit during the last advance (2,)
    at_stop: np.ndarray  #: [bool] hard stop hit during the last advance (2,)


class Plant:
    """Balloon-system plant: ``reset``, ``advance``/``step``, ``truth``, ``energy``.

    Parameters
    ----------
    params : PlantParams, optional
    damper : bool
        Fit the ball damper (adds xi_1, xi_2).
    linear : bool
        Integrate the linear model (drag, Froude-Krylov forcing kept nonlinear as in eq 33).
    weather : Weather, optional
        Default ``Weather(params)``.
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        *,
        damper: bool = False,
        linear: bool = False,
        weather: Weather | None = None,
    ) -> None:
        self.params = PlantParams() if params is None else params
        self.damper = bool(damper)
        self.linear = bool(linear)
        self.weather = Weather(self.params) if weather is None else weather
        self.nq = 15 if self.damper else 13
        self.coords = COORDS_DAMPER if self.damper else COORDS
        self._free = _FREE15 if self.damper else _FREE13
        self._p = pack_params(self.params, self.damper)
        self.atm = local_atmosphere(self.params.h_float)
        self._ap = force_constants(self.params, self.atm)
        self._lim = np.array([self.params.delta_max, self.params.delta_dot_max])
        self.h = self.params.dt_plant / self.params.n_substeps
        lm = linear_model(self.params, self.damper)
        self.linear_model = lm
        A, B, Ex = lm.state_space(1.0)
        n = self.nq
        self._Alow = np.ascontiguousarray(A[n:, :])
        self._Bacc = np.ascontiguousarray(B[n:, :])
        self._Ex = np.ascontiguousarray(Ex[n:, :])
        # exact discretization of the linear part over one substep (augmented expm)
        na = 2 * n + 5
        aug = np.zeros((na, na))
        aug[: 2 * n, : 2 * n] = A
        aug[: 2 * n, 2 * n : 2 * n + 2] = B
        aug[: 2 * n, 2 * n + 2 :] = Ex
        disc = expm(aug * self.h)
        self._Phi = np.ascontiguousarray(disc[: 2 * n, : 2 * n])
        nz = self._Phi != 0.0
        self._Phi_csr = (
            np.concatenate([[0], np.cumsum(nz.sum(axis=1))]).astype(np.int64),
            np.nonzero(nz)[1].astype(np.int64),
            self._Phi[nz].copy(),
        )
        self._Gam = np.ascontiguousarray(disc[: 2 * n, 2 * n :])
        self._fbuf = np.zeros(10)
        self._Mlin = np.ascontiguousarray(lm.M)
        self._Klin = np.ascontiguousarray(lm.K)
        self._V0 = float(eom.potential_energy(np.zeros(15), self._p))
        vol = self.params.m_air / self.atm.rho0
        self._ebuoy = np.array([self.atm.rho0 * vol * self.atm.g0 * self.atm.H_rho, self.atm.H_rho])
        self.reset()

    # -- state -------------------------------------------------------------------------------
    def reset(self, x0: np.ndarray | None = None, t0: float = 0.0) -> np.ndarray:
        """Set the state and time; return the state.

        Default ``x0=None``: the hanging equilibrium drifting with the air, i.e. all bodies at
        q = 0 translating with the wind at (t0, origin) (zero relative wind, as a balloon at
        float), so no start-up transient of the drift is excited.
        """
        if x0 is None:
            x = np.zeros(2 * self.nq)
            x[self.nq : self.nq + 3] = self.weather.wind(t0)
        else:
            x = np.array(x0, dtype=float).copy()
        if x.shape != (2 * self.nq,):
            raise ValueError(f"x0 must have shape ({2 * self.nq},), got {x.shape}")
        self.x = x
        self.t = float(t0)
        self._flags = np.zeros(4, dtype=np.int64)
        self._acc = np.zeros(2)
        return self.x.copy()

    @property
    def q(self) -> np.ndarray:
        """Generalized coordinates (copy)."""
        return self.x[: self.nq].copy()

    @property
    def qd(self) -> np.ndarray:
        """Generalized velocities (copy)."""
        return self.x[self.nq :].copy()

    def advance(self, u, dt: float) -> np.ndarray:
        """Apply command u = (u_1, u_2) (zero-order hold) for dt [s]; return the new state.

        dt must be a whole number of substeps h = dt_plant / n_substeps.
        """
        u = np.asarray(u, dtype=float).reshape(2)
        nsub = round(dt / self.h)
        if nsub < 1 or abs(nsub * self.h - dt) > 1e-9 * max(1.0, dt):
            raise ValueError(
                f"dt = {dt!r} s must be a positive multiple of the substep {self.h!r} s"
            )
        acc_cmd = self.params.K_delta * u
        self._flags[:] = 0
        self.x, self.t = _integrate(
            self.x,
            self.t,
            acc_cmd,
            nsub,
            self.h,
            self.nq,
            self.linear,
            self._free,
            self._p,
            self.weather.wp,
            self._ap,
            self._Alow,
            self._Bacc,
            self._Ex,
            *self._Phi_csr,
            self._Gam,
            self._lim,
            self._flags,
            self._acc,
        )
        return self.x.copy()

    step = advance  # contract name: step(u, dt) -> x

    def advance_record(self, u, dt: float, flags_last_step: bool = False) -> TruthBatch:
        """Like :meth:`advance`, and return the truth after every plant step (dt_plant).

        One numba call for the whole interval: use it for 100 Hz truth/IMU sampling at the
        20 Hz control rate (``advance_record(u, 0.05)`` gives 5 rows).
        ``flags_last_step``: :meth:`actuator_state`'s limit flags cover the last plant step
        only, as after step-by-step :meth:`advance` calls of ``dt_plant`` (default: the whole
        call, as one ``advance(u, dt)``); the state is the same either way (the flags are
        outputs of the integration, never inputs).
        """
        u = np.asarray(u, dtype=float).reshape(2)
        nsub = self.params.n_substeps
        nsteps = round(dt / self.params.dt_plant)
        if nsteps < 1 or abs(nsteps * self.params.dt_plant - dt) > 1e-9 * max(1.0, dt):
            raise ValueError(
                f"dt = {dt!r} s must be a positive multiple of dt_plant {self.params.dt_plant!r} s"
            )
        self._flags[:] = 0
        self.x, self.t, rec = _integrate_record(
            self.x,
            self.t,
            self.params.K_delta * u,
            nsteps,
            nsub,
            self.h,
            self.nq,
            self.linear,
            self._free,
            self._p,
            self.weather.wp,
            self._ap,
            self._Alow,
            self._Bacc,
            self._Ex,
            *self._Phi_csr,
            self._Gam,
            self._lim,
            self._flags,
            self._acc,
            self._Mlin,
            self._Klin,
            self._V0,
            self._ebuoy,
            nsteps - 1 if flags_last_step else 0,
        )
        n = self.nq
        o = 1 + 2 * n
        return TruthBatch(
            t=rec[:, 0],
            q=rec[:, 1 : 1 + n],
            qd=rec[:, 1 + n : o],
            qdd=rec[:, o : o + n],
            C_PI=rec[:, o + n : o + n + 9].reshape(-1, 3, 3),
            omega_P=rec[:, o + n + 9 : o + n + 12],
            specific_force_P=rec[:, o + n + 12 : o + n + 15],
            r_imu_I=rec[:, o + n + 15 : o + n + 18],
            encoder=rec[:, o + n + 18 : o + n + 20],
            tilt=rec[:, o + n + 20],
            tilt_rate=rec[:, o + n + 21],
            energy=rec[:, o + n + 22],
        )

    # -- outputs -----------------------------------------------------------------------------
    def qdd(self) -> np.ndarray:
        """Generalized accelerations at the current state with the last applied actuator accel."""
        dx = _deriv(
            self.t,
            self.x,
            self._acc,
            self.nq,
            self.linear,
            self._free,
            self._p,
            self.weather.wp,
            self._ap,
            self._Alow,
            self._Bacc,
            self._Ex,
            self._fbuf,
        )
        return dx[self.nq :]

    def energy(self) -> float:
        """Total mechanical energy [J]: kinetic + gravity + buoyancy potential (0 at rest).

        For the linear plant the quadratic form q^T K q / 2 + q_dot^T M q_dot / 2.
        """
        return float(
            _energy(
                self.x, self.nq, self.linear, self._p, self._Mlin, self._Klin, self._V0, self._ebuoy
            )
        )

    def truth(self) -> PlantTruth:
        """True state and derived outputs (one numba call; cheap enough for 100 Hz)."""
        n = self.nq
        y = _truth_vec(
            self.t,
            self.x,
            self._acc,
            n,
            self.linear,
            self._free,
            self._p,
            self.weather.wp,
            self._ap,
            self._Alow,
            self._Bacc,
            self._Ex,
            self._Mlin,
            self._Klin,
            self._V0,
            self._ebuoy,
        )
        return PlantTruth(
            t=self.t,
            q=self.x[:n].copy(),
            qd=self.x[n:].copy(),
            qdd=y[:n],
            C_PI=y[n : n + 9].reshape(3, 3),
            omega_P=y[n + 9 : n + 12],
            specific_force_P=y[n + 12 : n + 15],
            r_imu_I=y[n + 15 : n + 18],
            encoder=y[n + 18 : n + 20],
            tilt=float(y[n + 20]),
            tilt_rate=float(y[n + 21]),
            energy=float(y[n + 22]),
        )

    def actuator_state(self) -> ActuatorState:
        """Capsule displacement, rate, applied acceleration and limit flags."""
        n = self.nq
        return ActuatorState(
            t=self.t,
            delta=self.x[11:13].copy(),
            delta_dot=self.x[n + 11 : n + 13].copy(),
            accel=self._acc.copy(),
            rate_limited=self._flags[0:2] > 0,
            at_stop=self._flags[2:4] > 0,
        )

    def disturbance_truth(self) -> DisturbanceTruth:
        """Wind, air acceleration, gravity-wave velocity, density and force at the balloon."""
        n = self.nq
        buf = np.zeros(10)
        balloon_force(
            self.t, self.x[0:3], self.x[n : n + 3], self.weather.wp, self._ap, not self.linear, buf
        )
        fk = self._ap[0] * buf[6:9]
        buoy = np.zeros(3)
        if not self.linear:
            buoy[2] = self._ap[2] * math.exp(-self.x[2] / self._ap[3])
        return DisturbanceTruth(
            t=self.t,
            wind_I=buf[3:6].copy(),
            wind_accel_I=buf[6:9].copy(),
            gw_vel=float(buf[9]),
            density=self.atm.density(float(self.x[2])),
            force_I=buf[0:3].copy(),
            drag_I=buf[0:3] - fk - buoy,
            froude_krylov_I=fk,
            buoyancy_I=buoy,
        )


PlantSim = Plant  #: alias
