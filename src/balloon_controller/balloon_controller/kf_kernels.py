"""Compiled Kalman-filter programs for :mod:`balloon_controller.estimator` (ROS-free, numba).

One call runs a whole sequence of filter operations on one axis (the predicts and scalar updates
of the gyro samples of a control tick, or the re-run of the steps after a delayed star frame), so
the per-sample cost is the arithmetic, not a Python call per operation. Every operation calls the
SAME compiled kernels as the one-at-a-time path (:func:`kf_predict`, :func:`kf_update`; no
fastmath, no re-association), so a program gives bit-identical floats to the per-operation calls
(``test_estimator.py`` asserts it with ``np.array_equal``).

Program encoding (arrays of equal length m): ``code[i]`` is ``PREDICT`` (-1: ``x <- F x + g u``,
``P <- F P F' + Qd`` with ``u = z[i]``), ``0 .. K-1`` (scalar update with measurement row
``code[i]`` of the tables ``h_idx``/``h_val``/``h_cnt``, value ``z[i]``, variance ``r[i]``) or
``K`` (the gyro-bias covariance inflation of ``AxisFilter.update("bias_inflate", z, r)``) or
``K + 1 + j`` (a shift of the mean, ``x[s_idx[j]] += z``, P unchanged: the yaw-frame rotation of
``AxisFilter.update("shift_...", z, r)``); ``snap[i]`` true stores (x, P) after operation i.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["PREDICT", "kf_predict", "kf_program", "kf_program_pair", "kf_update"]

PREDICT = -1


def all_finite(a) -> bool:
    """``bool(np.all(np.isfinite(a)))`` of a float array, cheap for the small per-tick arrays
    (a 1-D one in Python floats, others compiled)."""
    if a.ndim == 1:
        return all(map(math.isfinite, a.tolist()))
    return bool(_all_finite_nd(np.ascontiguousarray(a, dtype=np.float64).reshape(-1)))


@njit(cache=True)
def _all_finite_nd(a):  # pragma: no cover - compiled
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            return False
    return True


@njit(cache=True)
def kf_predict(x, P, F, g, Qd, u):  # pragma: no cover - compiled
    """x <- F x + g u, P <- F P F' + Qd."""
    return F @ x + g * u, F @ P @ F.T + Qd


@njit(cache=True)
def kf_update(x, P, idx, val, z, r):  # pragma: no cover - compiled
    """Scalar update with sparse h (entries val at idx), Joseph form in O(n^2):
    A = (I - k h) P = P - k (P h')', P+ = A (I - k h)' + r k k' = A - (A h') k' + r k k'.

    Written as loops, element by element in the order of the array expressions
    ``Ph = sum_j val_j P[:, idx_j]``, ``A = P - outer(k, Ph)``, ``Ah = sum_j val_j A[:, idx_j]``,
    ``Pn = A - outer(Ah, k) + r outer(k, k)``, ``0.5 (Pn + Pn')`` (same floats, fewer
    temporaries; ``test_estimator_batch.py`` checks it against the numpy expressions)."""
    n = x.shape[0]
    m = idx.shape[0]
    Ph = np.zeros(n)
    for j in range(m):
        c = idx[j]
        v = val[j]
        for i in range(n):
            Ph[i] += v * P[i, c]
    s = r
    hx = 0.0
    for j in range(m):
        s += val[j] * Ph[idx[j]]
        hx += val[j] * x[idx[j]]
    nu = z - hx
    k = np.empty(n)
    xn = np.empty(n)
    for i in range(n):
        k[i] = Ph[i] / s
        xn[i] = x[i] + k[i] * nu
    A = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            A[i, j] = P[i, j] - k[i] * Ph[j]
    Ah = np.zeros(n)
    for j in range(m):
        c = idx[j]
        v = val[j]
        for i in range(n):
            Ah[i] += v * A[i, c]
    Q = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Q[i, j] = A[i, j] - Ah[i] * k[j] + r * (k[i] * k[j])
    Pn = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Pn[i, j] = 0.5 * (Q[i, j] + Q[j, i])
    return xn, Pn, nu * nu / s


@njit(cache=True)
def _bias_inflate(P, v, w, z, r):  # pragma: no cover - compiled
    """P + z v v' + z r w w', symmetrised (the arithmetic order of AxisFilter.update)."""
    n = P.shape[0]
    zr = z * r
    Q = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Q[i, j] = P[i, j] + z * (v[i] * v[j]) + zr * (w[i] * w[j])
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (Q[i, j] + Q[j, i])
    return out


@njit(cache=True)
def kf_program(x, P, F, g, Qd, h_idx, h_val, h_cnt, v_inf, w_inf, s_idx, code, z, r, snap):
    """Run the program (module doc) from (x, P); returns (x, P, X (s, n), Ps (s, n, n), nis (m,))
    with s the number of snapshots (nis 0 for predicts and inflations)."""
    m = code.shape[0]
    n = x.shape[0]
    ns = 0
    for i in range(m):
        if snap[i]:
            ns += 1
    Xs = np.empty((ns, n))
    Ps = np.empty((ns, n, n))
    nis = np.zeros(m)
    k_inf = h_cnt.shape[0]
    j = 0
    for i in range(m):
        c = code[i]
        if c < 0:
            x, P = kf_predict(x, P, F, g, Qd, z[i])
        elif c == k_inf:
            P = _bias_inflate(P, v_inf, w_inf, z[i], r[i])
        elif c > k_inf:
            x = x.copy()
            x[s_idx[c - k_inf - 1]] += z[i]
        else:
            cnt = h_cnt[c]
            x, P, nis[i] = kf_update(x, P, h_idx[c, :cnt], h_val[c, :cnt], z[i], r[i])
        if snap[i]:
            Xs[j] = x
            Ps[j] = P
            j += 1
    return x, P, Xs, Ps, nis


@njit(cache=True)
def kf_program_pair(
    xa,
    Pa,
    xb,
    Pb,
    F,
    g,
    Qd,
    h_idx,
    h_val,
    h_cnt,
    v_inf,
    w_inf,
    s_idx,
    ca,
    za,
    ra,
    sa,
    cb,
    zb,
    rb,
    sb,
):  # pragma: no cover - compiled
    """:func:`kf_program` on the two axes (pitch ``a``, roll ``b``) in one call: the per-axis
    constants stacked on a leading axis of length 2 (F, g, Qd, h_idx, h_val, h_cnt, v_inf,
    w_inf, s_idx), one program (code, z, r, snap) per axis; returns
    ``(xa, Pa, Xa, Psa, nisa, xb, Pb, Xb, Psb, nisb)``."""
    xa, Pa, Xa, Psa, na = kf_program(
        xa,
        Pa,
        F[0],
        g[0],
        Qd[0],
        h_idx[0],
        h_val[0],
        h_cnt[0],
        v_inf[0],
        w_inf[0],
        s_idx[0],
        ca,
        za,
        ra,
        sa,
    )
    xb, Pb, Xb, Psb, nb = kf_program(
        xb,
        Pb,
        F[1],
        g[1],
        Qd[1],
        h_idx[1],
        h_val[1],
        h_cnt[1],
        v_inf[1],
        w_inf[1],
        s_idx[1],
        cb,
        zb,
        rb,
        sb,
    )
    return xa, Pa, Xa, Psa, na, xb, Pb, Xb, Psb, nb
