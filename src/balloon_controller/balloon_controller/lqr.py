"""LQR design for the capsule-displacement actuator on the reduced model of the paper.

Model reduction (paper eqs 29-38, made rigorous)
------------------------------------------------
The full linear model is x = [q, q_dot] (13 or 15 coordinates, docs/architecture.md) with
``x_dot = A x + B u + E_x F``; ``u = I_delta`` (delta_ddot = K_delta u). The reduced model of one
axis keeps the coordinates of that axis

* pitch: ``theta_B, theta_T, theta_P, delta_1`` (+ ``xi_1`` with the damper),
* roll:  ``phi_B,  phi_T,  phi_P,  delta_2`` (+ ``xi_2``),

and their rates. ``X_I, Y_I`` are cyclic (no stiffness), so eliminating their accelerations as in
eq 38 (Schur complement of M on those rows) is the same as deleting ``X_I, X_I_dot`` from the
first-order system, provided nothing that is kept depends on them. :func:`reduce_model` checks
exactly that (``A[kept, dropped] == 0`` to round-off) instead of assuming it; a dropped state that
feeds the kept ones (e.g. a linear drag on ``X_I_dot``) is kept and reported. ``Z_I``, ``psi_B``,
``psi_P`` and the other axis decouple in the linear model and are dropped by the same test.
The balloon angle stays: it is coupled to the tether and payload through M (eq 38 contains
``theta_B_ddot``) and the balloon pendulum mode would otherwise be misplaced; the paper's "eight
states, all observable and controllable" are these four coordinates and their rates.

Riccati verification
--------------------
``scipy``/``control.lqr`` may return a wrong S without raising when a mode is uncontrollable and
undamped. :func:`lqr_verified` therefore checks the relative Riccati residual, the symmetry and
semi-definiteness of S and that every closed-loop eigenvalue has a negative real part.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, is_dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import control
import numpy as np
import scipy.linalg as sla
import yaml

from .params import read_ros_params

__all__ = [
    "AXES",
    "AxisGains",
    "Gains",
    "LqrError",
    "LqrWeights",
    "ReducedModel",
    "closed_loop_full",
    "default_weights_path",
    "design_lqr",
    "lean_response",
    "load_gains",
    "load_weights",
    "lqr_verified",
    "modal_table",
    "params_hash",
    "reduce_model",
    "save_gains",
    "weights_path",
]

#: coordinates of each axis in the order of the reduced state; the damper coordinate is optional
AXES: dict[str, tuple[str, ...]] = {
    "pitch": ("theta_B", "theta_T", "theta_P", "delta_1", "xi_1"),
    "roll": ("phi_B", "phi_T", "phi_P", "delta_2", "xi_2"),
}
#: actuated coordinate of each axis
AXIS_ACTUATOR = {"pitch": "delta_1", "roll": "delta_2"}
#: generic role of each reduced coordinate (weights are given per role, same for both axes)
ROLES = ("balloon", "tether", "payload", "delta", "xi")

RESIDUAL_TOL = 1e-8
EIG_TOL = 1e-9


class LqrError(RuntimeError):
    """The Riccati solution failed verification (or the problem is ill-posed)."""


# --------------------------------------------------------------------------- weights
@dataclass(frozen=True)
class LqrWeights:
    """State and input weights per role (same for pitch and roll), see docs/control.md.

    ``Q = q_scale * diag(q_angle[role]..., q_rate[role]...)`` on the reduced state in SI units
    (rad, rad/s, m, m/s); ``R = r_u`` on u = I_delta.
    """

    q_angle: dict[str, float]
    q_rate: dict[str, float]
    q_scale: float
    r_u: float
    source: str = "default"

    def as_dict(self) -> dict[str, Any]:
        return {
            "q_angle": dict(self.q_angle),
            "q_rate": dict(self.q_rate),
            "q_scale": self.q_scale,
            "r_u": self.r_u,
        }

    def Q(self, roles: tuple[str, ...]) -> np.ndarray:
        d = [self.q_angle[r] for r in roles] + [self.q_rate[r] for r in roles]
        return self.q_scale * np.diag(d)


#: the packaged default weights (docs/control.md §2, "Weights in accelerating air"): the paper's
#: weights without the tether weight, Q x10; the paper's literal weights are lqr_weights.yaml
DEFAULT_WEIGHTS = "lqr_weights_lean_fast.yaml"


def default_weights_path() -> Path:
    return Path(str(resources.files("balloon_controller") / "config" / DEFAULT_WEIGHTS))


def weights_path(path: str | Path | None = None) -> Path:
    """The weights file ``path`` names: the packaged default for None or ""; a bare file name
    that is no file here but one of the packaged ``config/*.yaml`` (``lqr_weights_lean.yaml``,
    ``lqr_weights_fast.yaml``) is that packaged file; anything else is taken as given."""
    if not path:
        return default_weights_path()
    p = Path(path)
    if not p.is_file() and p.name == str(path):
        packaged = default_weights_path().parent / p.name
        if packaged.is_file():
            return packaged
    return p


def load_weights(path: str | Path | None = None) -> LqrWeights:
    """Load ``lqr.*`` from a ROS 2 parameter file (:func:`weights_path`: a packaged one by its
    bare name); every weight >= 0 and finite, r_u > 0."""
    path = weights_path(path)
    flat = read_ros_params(path)
    qa, qr = {}, {}
    known = {"lqr.q_scale", "lqr.r_u"}
    for role in ROLES:
        known |= {f"lqr.q_{role}", f"lqr.q_{role}_rate"}
    for k in flat:
        if k not in known:
            raise ValueError(f"{path}: unknown weight parameter {k!r}; known: {sorted(known)}")
    for role in ROLES:
        qa[role] = _weight(flat, f"lqr.q_{role}", 0.0, path)
        qr[role] = _weight(flat, f"lqr.q_{role}_rate", 0.0, path)
    q_scale = _weight(flat, "lqr.q_scale", 1.0, path)
    r_u = _weight(flat, "lqr.r_u", 1.0, path)
    if r_u <= 0 or q_scale <= 0:
        raise ValueError(
            f"{path}: lqr.r_u = {r_u} and lqr.q_scale = {q_scale} must be > 0 "
            "(valid range (0, inf))"
        )
    return LqrWeights(qa, qr, q_scale, r_u, source=str(path))


def _weight(flat: dict, name: str, default: float, path: Path) -> float:
    v = flat.get(name, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{path}: weight {name} = {v!r} is invalid; valid range [0, inf)")
    return float(v)


# --------------------------------------------------------------------------- reduction
@dataclass(frozen=True)
class ReducedModel:
    """One axis of the reduced model: ``x_r_dot = A x_r + B u + E F`` with ``x_r = x[idx]``."""

    axis: str
    coords: tuple[str, ...]
    roles: tuple[str, ...]
    state_names: tuple[str, ...]
    idx: np.ndarray  # indices of the reduced states in the full state x = [q, q_dot]
    A: np.ndarray
    B: np.ndarray  # n x 1, column of this axis' actuator
    E: np.ndarray  # n x 3, per unit inertial force on the balloon centre [N]
    notes: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def index(self, name: str) -> int:
        return self.state_names.index(name)


def _norm_name(s: str) -> str:
    return s.replace(" ", "")


def reduce_model(
    A: np.ndarray,
    B: np.ndarray,
    E: np.ndarray,
    coords: list[str] | tuple[str, ...],
    axis: str,
    tol: float = 1e-9,
) -> ReducedModel:
    """Extract the ``axis`` subsystem from the full first-order model, verifying it is exact.

    Parameters
    ----------
    A, B, E : full state-space matrices for x = [q, q_dot] (2n x 2n, 2n x 2, 2n x 3).
    coords : the n generalized coordinate names (docs/architecture.md).
    axis : "pitch" or "roll".
    tol : a dropped state "feeds" the kept ones when |A[kept, j]| > tol * max|A[kept, :]|.
    """
    coords = [_norm_name(c) for c in coords]
    n = len(coords)
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    E = np.asarray(E, float)
    if A.shape != (2 * n, 2 * n) or B.shape[0] != 2 * n:
        raise ValueError(f"A {A.shape} / B {B.shape} do not match {n} coordinates")
    want = [c for c in AXES[axis] if c in coords]
    missing = [c for c in AXES[axis][:4] if c not in coords]
    if missing:
        raise ValueError(f"model lacks coordinates {missing} needed for the {axis} axis")
    keep_q = [coords.index(c) for c in want]
    kept = keep_q + [n + i for i in keep_q]
    notes = []
    scale = np.max(np.abs(A[kept, :])) or 1.0
    while True:
        dropped = [j for j in range(2 * n) if j not in kept]
        feeding = [j for j in dropped if np.max(np.abs(A[kept, j])) > tol * scale]
        if not feeding:
            break
        for j in feeding:
            name = coords[j] if j < n else coords[j - n] + "_dot"
            notes.append(
                f"{name} feeds the {axis} subsystem (|A|={np.max(np.abs(A[kept, j])):.3g}): kept"
            )
        kept = kept + feeding
    names = [coords[j] if j < n else coords[j - n] + "_dot" for j in kept]
    col = coords.index(AXIS_ACTUATOR[axis])
    act_col = next(i for i, c in enumerate(["delta_1", "delta_2"]) if c == coords[col])
    other = 1 - act_col
    if B.shape[1] == 2 and np.max(np.abs(B[kept, other])) > tol * (np.max(np.abs(B)) or 1.0):
        notes.append(f"the other actuator enters the {axis} subsystem: axes do not decouple")
    roles = []
    for c in want:
        roles.append(ROLES[AXES[axis].index(c)])
    idx = np.array(kept)
    return ReducedModel(
        axis=axis,
        coords=tuple(want),
        roles=tuple(roles[: len(want)]),
        state_names=tuple(names),
        idx=idx,
        A=A[np.ix_(idx, idx)].copy(),
        B=B[idx, act_col : act_col + 1].copy(),
        E=E[idx, :].copy(),
        notes=tuple(notes),
    )


# --------------------------------------------------------------------------- Riccati
@dataclass(frozen=True)
class LqrResult:
    G: np.ndarray
    S: np.ndarray
    eig_cl: np.ndarray
    residual: float


def lqr_verified(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, residual_tol: float = RESIDUAL_TOL
) -> LqrResult:
    """Continuous LQR ``u = -G x`` minimising int x'Qx + u'Ru, with the solution verified.

    Checks: relative residual ``||A'S + SA - SBR^-1B'S + Q|| / (||A'S|| + ||SBR^-1B'S|| + ||Q||)``
    below ``residual_tol``; S symmetric and positive semi-definite; every eigenvalue of
    ``A - B G`` with real part < 0. Raises :class:`LqrError` naming the failed check.
    """
    A = np.atleast_2d(np.asarray(A, float))
    B = np.atleast_2d(np.asarray(B, float))
    Q = np.atleast_2d(np.asarray(Q, float))
    R = np.atleast_2d(np.asarray(R, float))
    try:
        G, S, _ = control.lqr(A, B, Q, R)
    except Exception as exc:  # scipy raises LinAlgError / ValueError on some failures
        raise LqrError(f"Riccati solver failed: {exc}") from exc
    G = np.asarray(G, float)
    S = np.asarray(S, float)
    if not np.all(np.isfinite(S)):
        raise LqrError("Riccati solution is not finite")
    SB = S @ B
    quad = SB @ np.linalg.solve(R, SB.T)
    res = A.T @ S + S @ A - quad + Q
    denom = np.linalg.norm(A.T @ S) + np.linalg.norm(quad) + np.linalg.norm(Q) or 1.0
    rel = float(np.linalg.norm(res) / denom)
    if not rel < residual_tol:
        raise LqrError(
            f"Riccati residual {rel:.3g} exceeds {residual_tol:.1g}: the solve is "
            "wrong (uncontrollable undamped mode?)"
        )
    if np.linalg.norm(S - S.T) > 1e-8 * (np.linalg.norm(S) or 1.0):
        raise LqrError("Riccati solution is not symmetric")
    ev = np.linalg.eigvalsh(0.5 * (S + S.T))
    if ev.min() < -1e-8 * max(abs(ev.max()), 1.0):
        raise LqrError(f"Riccati solution is not positive semi-definite (min eig {ev.min():.3g})")
    eig = np.linalg.eigvals(A - B @ G)
    worst = float(np.max(eig.real))
    if not worst < -EIG_TOL:
        raise LqrError(
            f"closed loop not asymptotically stable: max Re(eig) = {worst:.3g} "
            "(an uncontrollable or undetectable mode on/right of the imaginary axis)"
        )
    return LqrResult(G=G, S=S, eig_cl=eig, residual=rel)


PBH_TOL = 1e-5
B_LEAK_TOL = 1e-3


@dataclass(frozen=True)
class SplitLqr:
    """LQR on the controllable part; ``G`` acts on the whole reduced state."""

    G: np.ndarray
    eig_cl: np.ndarray  # closed-loop eigenvalues of the whole reduced model
    eig_controlled: np.ndarray  # of the controllable part
    eig_uncontrollable: np.ndarray
    residual: float
    n_controllable: int
    b_leak: float = 0.0


def lqr_stabilizable(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, pbh_tol: float = PBH_TOL
) -> SplitLqr:
    """LQR that leaves (numerically) uncontrollable modes alone instead of a garbage solve.

    Modes whose PBH measure (:func:`modal_controllability`) is below ``pbh_tol`` are split off
    with an ordered real Schur form ``A = U T U'``, ``U = [U1 U2]``, controllable eigenvalues
    first: ``span(U1)`` is the controllable invariant subspace and must contain ``range(B)``
    (checked). The verified LQR (:func:`lqr_verified`) is solved for ``(T11, U1'B, U1'QU1, R)``
    and ``G = G1 U1'``. The closed loop then has eig(T11 - B1 G1) (all Re < 0, verified) and the
    uncontrollable eig(T22), which must not lie in the right half plane (else not stabilizable).
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    n = A.shape[0]
    pbh = modal_controllability(A, B)
    unc = [z for z, v in pbh if v < pbh_tol] if pbh_tol > 0 else []
    if not unc:
        r = lqr_verified(A, B, Q, R)
        return SplitLqr(
            G=r.G,
            eig_cl=r.eig_cl,
            eig_controlled=r.eig_cl,
            eig_uncontrollable=np.array([]),
            residual=r.residual,
            n_controllable=n,
        )
    bad = [z for z in unc if z.real > EIG_TOL]
    if bad:
        raise LqrError(f"not stabilizable: uncontrollable unstable modes {bad}")
    scale = max(1.0, float(np.max(np.abs(np.linalg.eigvals(A)))))

    def keep(re: float, im: float = 0.0) -> bool:
        z = complex(re, im)
        return not any(min(abs(z - u), abs(z - np.conj(u))) < 1e-6 * scale for u in unc)

    T, U, sdim = sla.schur(A, output="real", sort=keep)
    U1 = U[:, :sdim]
    B1 = U1.T @ B
    leak = float(np.linalg.norm(B - U1 @ B1) / (np.linalg.norm(B) or 1.0))
    if leak > B_LEAK_TOL:
        raise LqrError(
            f"range(B) leaves the controllable invariant subspace by {leak:.3g} "
            f"(> {B_LEAK_TOL:g}): the split modes are not negligible"
        )
    T11 = T[:sdim, :sdim]
    Q1 = U1.T @ Q @ U1
    r = lqr_verified(T11, B1, 0.5 * (Q1 + Q1.T), R)
    G = r.G @ U1.T
    eig = np.linalg.eigvals(A - B @ G)
    eig_u = np.linalg.eigvals(T[sdim:, sdim:])
    if np.max(eig.real) > EIG_TOL * scale:
        raise LqrError(
            f"closed loop has Re(eig) = {np.max(eig.real):.3g} > 0 (the input leak "
            f"{leak:.2g} into the split-off modes destabilises them)"
        )
    return SplitLqr(
        G=G,
        eig_cl=eig,
        eig_controlled=r.eig_cl,
        eig_uncontrollable=eig_u,
        residual=r.residual,
        n_controllable=sdim,
        b_leak=leak,
    )


def modal_controllability(A: np.ndarray, B: np.ndarray) -> list[tuple[complex, float]]:
    """PBH measure per eigenvalue: sigma_min([A - lam I, B]) / ||[A, B]|| (0 = uncontrollable)."""
    n = A.shape[0]
    scale = np.linalg.norm(np.hstack([A, B]), 2) or 1.0
    out = []
    for lam in _unique_eigs(A):
        M = np.hstack([A - lam * np.eye(n), B])
        out.append((complex(lam), float(np.linalg.svd(M, compute_uv=False)[-1] / scale)))
    return out


def modal_observability(A: np.ndarray, C: np.ndarray) -> list[tuple[complex, float]]:
    """PBH measure per eigenvalue: sigma_min([A - lam I; C]) / ||[A; C]|| (0 = unobservable)."""
    return modal_controllability(A.T, C.T)


def _unique_eigs(A: np.ndarray) -> list[complex]:
    lams = np.linalg.eigvals(A)
    out: list[complex] = []
    for lam in sorted(lams, key=lambda z: (abs(z), z.imag)):
        if lam.imag < -1e-12:
            continue
        if not any(abs(lam - m) < 1e-9 * max(1.0, abs(m)) for m in out):
            out.append(lam)
    return out


def modal_table(
    A: np.ndarray, state_names: list[str] | tuple[str, ...], n_dominant: int = 2
) -> list[dict[str, Any]]:
    """Every mode of ``A``: eigenvalue, frequency [Hz], damping ratio, dominant coordinates.

    Complex pairs are listed once (positive imaginary part). Dominance is judged on the
    position part of the eigenvector (angles in rad, displacements in m).
    """
    lam, V = np.linalg.eig(A)
    npos = len(state_names) // 2
    rows = []
    for k in np.argsort(np.abs(lam)):
        z = lam[k]
        if z.imag < -1e-12:
            continue
        wn = abs(z)
        zeta = -z.real / wn if wn > 1e-12 else (1.0 if z.real < 0 else 0.0)
        if wn <= 1e-12:
            zeta = float("nan")
        v = np.abs(V[:npos, k])
        ang = np.array(
            [any(a in state_names[i] for a in ("phi", "theta", "psi")) for i in range(npos)]
        )
        pool = ang if np.any(v[ang] > 1e-9 * (v.max() or 1.0)) else ~ang
        w = np.where(pool, v, 0.0)
        w = w / (w.max() or 1.0)
        dom = [state_names[i] for i in np.argsort(-w)[:n_dominant] if w[i] > 0.05]
        rows.append(
            {
                "eig_re": float(z.real),
                "eig_im": float(z.imag),
                "freq_hz": float(wn / (2 * math.pi)),
                "damping": float(zeta),
                "dominant": dom,
            }
        )
    return rows


# --------------------------------------------------------------------------- gains
@dataclass(frozen=True)
class AxisGains:
    axis: str
    state_names: tuple[str, ...]
    idx: tuple[int, ...]  # indices into the full linear state
    G: np.ndarray  # 1 x n, u = -G x_r
    eig_cl: np.ndarray
    residual: float
    eig_uncontrollable: np.ndarray = field(default_factory=lambda: np.array([]))


@dataclass(frozen=True)
class Gains:
    """Designed gains with their provenance; see :func:`save_gains`/:func:`load_gains`."""

    axes: dict[str, AxisGains]
    weights: dict[str, Any]
    params_hash: str
    params_values: dict[str, Any]
    damper: bool
    K_delta: float
    report: dict[str, Any] = field(default_factory=dict)

    @property
    def gains_id(self) -> str:
        h = hashlib.sha256()
        h.update(self.params_hash.encode())
        h.update(json.dumps(self.weights, sort_keys=True).encode())
        h.update(str(self.damper).encode())
        for ax in sorted(self.axes):
            h.update(np.ascontiguousarray(self.axes[ax].G).tobytes())
        return h.hexdigest()[:16]

    def check_params(self, params: Any, damper: bool | None = None) -> None:
        """Refuse (ValueError) gains designed for other plant parameters or damper fitting."""
        values = _params_values(params)
        h = params_hash(values)
        if h != self.params_hash:
            diffs = []
            for k in sorted(set(values) | set(self.params_values)):
                a, b = self.params_values.get(k, "<absent>"), values.get(k, "<absent>")
                if a != b:
                    diffs.append(f"{k}: gains file {a!r} vs plant {b!r}")
            raise ValueError(
                "LQR gains file does not match the plant parameters (hash "
                f"{self.params_hash[:12]} vs {h[:12]}); differences: "
                + ("; ".join(diffs) if diffs else "none in values (hash only)")
                + ". Re-run `balloon design-lqr` for these parameters."
            )
        if damper is not None and bool(damper) != self.damper:
            raise ValueError(
                f"LQR gains were designed with damper={self.damper} but the plant "
                f"runs with damper={bool(damper)}; design gains with the matching "
                "--damper/--no-damper"
            )


#: plant parameters that do not enter the linear model the gains come from (weather, seeds,
#: integration step, IMU position): excluded from the provenance hash
NON_MODEL_PREFIXES = (
    "wind_",
    "vwind_",
    "gw_",
    "random_phases",
    "seed",
    "dt_plant",
    "n_substeps",
    "imu_",
)


def _params_values(params: Any) -> dict[str, Any]:
    if is_dataclass(params):
        d = asdict(params)
    elif isinstance(params, dict):
        d = dict(params)
    else:
        d = dict(vars(params))
    return {
        k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
        for k, v in d.items()
        if not k.startswith(NON_MODEL_PREFIXES)
    }


def params_hash(params: Any) -> str:
    """SHA-256 of the canonical JSON of the parameter values (floats via repr)."""
    values = params if isinstance(params, dict) else _params_values(params)
    canon = json.dumps({k: repr(v) for k, v in sorted(values.items())}, sort_keys=True)
    return hashlib.sha256(canon.encode()).hexdigest()


def design_from_reduced(
    models: dict[str, ReducedModel], weights: LqrWeights
) -> dict[str, AxisGains]:
    out = {}
    for ax, rm in models.items():
        roles = rm.roles + ("extra",) * (len(rm.state_names) // 2 - len(rm.roles))
        q = [weights.q_angle.get(r, 0.0) for r in roles] + [
            weights.q_rate.get(r, 0.0) for r in roles
        ]
        Q = weights.q_scale * np.diag(q)
        try:
            res = lqr_stabilizable(rm.A, rm.B, Q, np.array([[weights.r_u]]), pbh_tol=0.0)
        except LqrError as first:
            try:  # split off the (numerically) uncontrollable modes and retry
                res = lqr_stabilizable(rm.A, rm.B, Q, np.array([[weights.r_u]]))
            except LqrError as second:
                raise LqrError(
                    f"{ax}: direct LQR failed ({first}); split LQR failed ({second})"
                ) from second
        out[ax] = AxisGains(
            axis=ax,
            state_names=rm.state_names,
            idx=tuple(int(i) for i in rm.idx),
            G=res.G,
            eig_cl=res.eig_cl,
            residual=res.residual,
            eig_uncontrollable=res.eig_uncontrollable,
        )
    return out


def closed_loop_full(A: np.ndarray, B: np.ndarray, gains: dict[str, AxisGains]) -> np.ndarray:
    """Full-model closed loop ``A - B G_full`` with each axis' gain embedded in the full state."""
    Gf = np.zeros((B.shape[1], A.shape[0]))
    for ax, g in gains.items():
        row = 0 if ax == "pitch" else 1
        Gf[row, list(g.idx)] = g.G.ravel()
    return A - B @ Gf


def design_lqr(
    params: Any,
    weights: LqrWeights | None = None,
    *,
    damper: bool = False,
    model: Any = None,
    verbose_report: bool = True,
) -> Gains:
    """Design the pitch and roll LQR gains for ``params`` (a ``PlantParams``).

    ``model`` defaults to ``balloon_plant.model.linear_model(params, damper)``; any object with
    ``coords`` and ``state_space(K_delta) -> (A, B, E_x)`` works. The report holds the reduction
    notes, modal controllability and observability, open- and closed-loop modes of the reduced
    and of the full model (with the chosen damper fitting), and the discrete (ZOH) check.
    """
    weights = weights or load_weights()
    if model is None:
        from balloon_plant.model import linear_model  # plant package, ROS-free

        model = linear_model(params, damper)
    K_delta = float(getattr(params, "K_delta", 1.0))
    A, B, E = model.state_space(K_delta)
    coords = list(model.coords)
    reduced = {ax: reduce_model(A, B, E, coords, ax) for ax in ("pitch", "roll")}
    axes = design_from_reduced(reduced, weights)
    values = _params_values(params)
    report = design_report(A, B, coords, reduced, axes, weights) if verbose_report else {}
    return Gains(
        axes=axes,
        weights=weights.as_dict(),
        params_hash=params_hash(values),
        params_values=values,
        damper=bool(damper),
        K_delta=K_delta,
        report=report,
    )


def lean_response(rm: ReducedModel, G: np.ndarray) -> dict[str, float]:
    """Steady state of one axis' closed loop ``u = -G x`` under a uniform lean (linear model).

    In accelerating air the apparent gravity tilts by lambda (``tan lambda = a / g``); balloon,
    tether and payload then hang along it: the open-loop equilibrium ``x_lam`` has every
    absolute angle at lambda and the relative coordinates (stroke, damper ball) at 0. About it
    the dynamics are those of ``A`` (first order), while the controller still reads the angles
    from the true vertical: ``u = -G (x_lam + dx)``, so ``dx = (A - B G)^-1 B G x_lam`` at steady
    state. Per radian of lean it returns ``payload_tilt`` (the payload's angle from the vertical
    that stays: 0 would hold it vertical), ``delta`` (the stroke used [m]) and
    ``delta_vertical`` (the stroke that holds the payload vertical [m], from the static
    sensitivity of the payload angle to the stroke, ``payload_per_delta`` [rad/m]).
    """
    names = list(rm.state_names)
    na = len(names) // 2
    i_d = next(i for i, n in enumerate(names[:na]) if n.startswith("delta_"))
    i_p = next(i for i, n in enumerate(names[:na]) if n.startswith(("theta_P", "phi_P")))
    x_lam = np.zeros(len(names))
    for i, n in enumerate(names[:na]):
        if n.startswith(("theta_", "phi_")):  # absolute angles of balloon, tether, payload
            x_lam[i] = 1.0
    G = np.asarray(G, float).reshape(1, -1)
    dx = np.linalg.solve(rm.A - rm.B @ G, rm.B @ (G @ x_lam))
    x = x_lam + dx
    # static sensitivity: the free angles' equilibrium per metre of stroke (rates 0, u = 0)
    free = [i for i in range(na) if i != i_d]
    Aqq = rm.A[na:, :na]
    q_f = np.linalg.solve(Aqq[np.ix_(free, free)], -Aqq[free, i_d])
    s_p = float(q_f[free.index(i_p)])
    return {
        "payload_tilt": float(x[i_p]),
        "delta": float(x[i_d]),
        "payload_per_delta": s_p,
        "delta_vertical": -1.0 / s_p,
    }


def measurement_matrix(rm: ReducedModel) -> tuple[np.ndarray, list[str]]:
    """Sensor rows on the reduced state: star tracker (payload angle), gyro (payload rate),
    encoder (tether minus payload angle), actuator position and rate."""
    names = list(rm.state_names)
    c = rm.coords
    rows, labels = [], []

    def e(name: str) -> np.ndarray:
        v = np.zeros(len(names))
        v[names.index(name)] = 1.0
        return v

    rows.append(e(c[2]))
    labels.append("star_tracker")
    rows.append(e(c[2] + "_dot"))
    labels.append("gyro")
    rows.append(e(c[1]) - e(c[2]))
    labels.append("encoder")
    rows.append(e(c[3]))
    labels.append("actuator_pos")
    rows.append(e(c[3] + "_dot"))
    labels.append("actuator_vel")
    return np.array(rows), labels


def design_report(A, B, coords, reduced, axes, weights) -> dict[str, Any]:
    rep: dict[str, Any] = {"axes": {}}
    full_names = list(coords) + [c + "_dot" for c in coords]
    for ax, rm in reduced.items():
        C, _labels = measurement_matrix(rm)
        ctrb = modal_controllability(rm.A, rm.B)
        obsv = modal_observability(rm.A, C)
        obsv_st = modal_observability(rm.A, C[[1, 2, 3, 4]])  # without star tracker
        rank_c = int(np.linalg.matrix_rank(control.ctrb(rm.A, rm.B)))
        rank_o = int(np.linalg.matrix_rank(control.obsv(rm.A, C)))
        g = axes[ax]
        rep["axes"][ax] = {
            "states": list(rm.state_names),
            "reduction_notes": list(rm.notes),
            "ctrb_rank": rank_c,
            "obsv_rank": rank_o,
            "n": rm.n,
            "min_modal_controllability": min(v for _, v in ctrb),
            "modal_controllability": [{"freq_hz": abs(z) / 2 / math.pi, "pbh": v} for z, v in ctrb],
            "min_modal_observability": min(v for _, v in obsv),
            "min_modal_observability_without_star_tracker": min(v for _, v in obsv_st),
            "G": g.G.ravel().tolist(),
            "riccati_residual": g.residual,
            "uncontrollable_modes_hz": sorted(
                {round(abs(z) / 2 / math.pi, 5) for z in g.eig_uncontrollable}
            ),
            "open_loop": modal_table(rm.A, rm.state_names),
            "closed_loop": modal_table(rm.A - rm.B @ g.G, rm.state_names),
        }
    Acl = closed_loop_full(A, B, axes)
    rep["full_closed_loop"] = modal_table(Acl, full_names)
    rep["full_open_loop"] = modal_table(A, full_names)
    return rep


# --------------------------------------------------------------------------- files
def save_gains(gains: Gains, path: str | Path) -> Path:
    """Write the gains file (ROS 2 parameter layout, flattened matrices) with provenance."""
    path = Path(path)
    body: dict[str, Any] = {
        "gains_id": gains.gains_id,
        "params_hash": gains.params_hash,
        "damper": gains.damper,
        "K_delta": gains.K_delta,
        "weights": gains.weights,
        "params": {k: v for k, v in sorted(gains.params_values.items())},
    }
    for ax, g in gains.axes.items():
        body[ax] = {
            "state_names": list(g.state_names),
            "idx": list(g.idx),
            "G": [float(x) for x in g.G.ravel()],
            "riccati_residual": float(g.residual),
            "eig_cl_re": [float(z.real) for z in g.eig_cl],
            "eig_cl_im": [float(z.imag) for z in g.eig_cl],
        }
    doc = {"/**": {"ros__parameters": {"lqr_gains": body}}}
    header = (
        "# LQR gains generated by `balloon design-lqr`; do not edit by hand.\n"
        "# u = -G x_r per axis (x_r: state_names, SI units). The controller refuses this\n"
        "# file unless params_hash matches its plant parameters.\n"
    )
    path.write_text(header + yaml.safe_dump(doc, sort_keys=False, width=100))
    return path


def load_gains(path: str | Path) -> Gains:
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
        body = doc["/**"]["ros__parameters"]["lqr_gains"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not an LQR gains file ({exc})") from exc
    axes = {}
    for ax in ("pitch", "roll"):
        b = body[ax]
        G = np.array(b["G"], float).reshape(1, -1)
        if G.shape[1] != len(b["state_names"]) or not np.all(np.isfinite(G)):
            raise ValueError(
                f"{path}: {ax}.G has {G.shape[1]} finite entries expected {len(b['state_names'])}"
            )
        axes[ax] = AxisGains(
            axis=ax,
            state_names=tuple(b["state_names"]),
            idx=tuple(b["idx"]),
            G=G,
            eig_cl=np.array(b["eig_cl_re"]) + 1j * np.array(b["eig_cl_im"]),
            residual=float(b["riccati_residual"]),
        )
    g = Gains(
        axes=axes,
        weights=body["weights"],
        params_hash=body["params_hash"],
        params_values=body["params"],
        damper=bool(body["damper"]),
        K_delta=float(body["K_delta"]),
    )
    if body.get("gains_id") != g.gains_id:
        raise ValueError(
            f"{path}: gains_id {body.get('gains_id')} does not match its content "
            f"({g.gains_id}): the file was edited or corrupted"
        )
    if params_hash(g.params_values) != g.params_hash:
        raise ValueError(f"{path}: params_hash does not match the recorded parameter values")
    return g


def dlqr_check(A: np.ndarray, B: np.ndarray, G: np.ndarray, dt: float) -> np.ndarray:
    """Eigenvalues of the ZOH-sampled closed loop at period dt (|z| < 1 means stable)."""
    n = A.shape[0]
    Mx = sla.expm(np.block([[A, B], [np.zeros((B.shape[1], n + B.shape[1]))]]) * dt)
    Ad, Bd = Mx[:n, :n], Mx[:n, n:]
    return np.linalg.eigvals(Ad - Bd @ G)
