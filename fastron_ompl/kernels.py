"""Compiled decision-function kernels: ``F_i = sum_j a_j k(x_i, s_j)`` fused, float32.

numpy's route (``X @ S.T`` then ``exp``) costs ~20-30 ns per kernel evaluation at the small feature
dimensions Fastron uses (BLAS is poor at an inner dimension of 2-9, and every pass touches memory);
the fused numba loops below, with support points stored column-wise so the inner loop vectorises,
cost ~1-1.5 ns. The RBF loop skips terms whose weight ``|a_j| exp(-gamma r^2)`` is below ``1e-6``
(``gamma r^2 > cutoff``), which keeps far-away support points from costing an ``exp``.
"""
from __future__ import annotations

import numpy as np

try:
    import numba as _nb
except ImportError:  # pragma: no cover - numba is a declared dependency
    _nb = None


def _sqdist_row(X, i, ST, r2):
    """r2[j] = ||X_i - S_j||^2, looping over support points innermost so it vectorises."""
    d, m = ST.shape
    for j in range(m):
        r2[j] = 0.0
    for k in range(d):
        xk = X[i, k]
        for j in range(m):
            t = xk - ST[k, j]
            r2[j] += t * t


def _decision_rbf(X, ST, a, gamma, cutoff, out, mass, want_mass):
    n, d = X.shape
    m = ST.shape[1]
    r2 = np.empty(m, dtype=np.float32)
    for i in range(n):
        _sqdist_row(X, i, ST, r2)
        acc = np.float32(0.0)
        macc = np.float32(0.0)
        for j in range(m):
            e = gamma * r2[j]
            if e < cutoff:
                k = np.exp(-e)
                acc += a[j] * k
                if want_mass:
                    macc += abs(a[j]) * k
        out[i] = acc
        if want_mass:
            mass[i] = macc
    return out


def _decision_rq(X, ST, a, gamma, cutoff, out, mass, want_mass):
    n, d = X.shape
    m = ST.shape[1]
    r2 = np.empty(m, dtype=np.float32)
    h = np.float32(0.5) * gamma
    for i in range(n):
        _sqdist_row(X, i, ST, r2)
        acc = np.float32(0.0)
        macc = np.float32(0.0)
        for j in range(m):
            u = np.float32(1.0) + h * r2[j]
            k = np.float32(1.0) / (u * u)
            acc += a[j] * k
            if want_mass:
                macc += abs(a[j]) * k
        out[i] = acc
        if want_mass:
            mass[i] = macc
    return out


if _nb is not None:
    _sqdist_row = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_sqdist_row)
    _decision_rbf = _nb.njit(fastmath=True, cache=True, nogil=True)(_decision_rbf)
    _decision_rq = _nb.njit(fastmath=True, cache=True, nogil=True)(_decision_rq)
    COMPILED = True
else:  # pragma: no cover
    COMPILED = False


def decision(X: np.ndarray, ST: np.ndarray, a: np.ndarray, gamma: float, kind: str,
             with_mass: bool = False):
    """Fused ``K(X, S) @ a`` with ``ST = S.T`` (D, M) float32 contiguous; returns float64 (N,).

    ``with_mass``: also return ``K(X, S) @ |a|``, the kernel mass behind each answer.
    """
    X = np.ascontiguousarray(X, dtype=np.float32)
    out = np.zeros(len(X), dtype=np.float32)
    mass = np.zeros(len(X) if with_mass else 1, dtype=np.float32)
    if len(a) and len(X):
        amax = float(np.abs(a).max())
        cutoff = np.float32(np.log(max(amax, 1e-30) / 1e-6)) if amax > 0 else np.float32(0.0)
        fn = _decision_rbf if kind == "rbf" else _decision_rq
        fn(X, ST, a, np.float32(gamma), cutoff, out, mass, with_mass)
    if with_mass:
        return out.astype(np.float64), mass.astype(np.float64)
    return out.astype(np.float64)
