"""Compiled loops of the models: decision-function kernels ``F_i = sum_j a_j k(x_i, s_j)`` fused in
float32, and the workspace model's grid look-ups (forward kinematics: :mod:`fastron_ompl.geometry.kinematics`).

numpy's route (``X @ S.T`` then ``exp``) costs ~20-30 ns per kernel evaluation at the small feature
dimensions Fastron uses (BLAS is poor at an inner dimension of 2-9, and every pass touches memory);
the fused numba loops below, with support points stored column-wise so the inner loop vectorises,
cost ~1-1.5 ns. The RBF loop skips terms whose weight ``|a_j| exp(-gamma r^2)`` is below ``1e-6``
(``gamma r^2 > cutoff``), which keeps far-away support points from costing an ``exp``.
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.kinematics import COMPILED as COMPILED  # re-exported: the models ask kernels.COMPILED
from fastron_ompl.geometry.kinematics import _nb, _row_finite, joint_transforms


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


def parts_collide(X, col_ptr, cols, sv_ptr, ST, a, cutoffs, gamma, rq, use_margin, threshold, out):
    """OR over parts of per-part kernel models, with early exit per row (PerLinkFastron.collides).

    Part k reads feature columns ``cols[col_ptr[k]:col_ptr[k+1]]`` of X (d_k of them); its M_k =
    ``sv_ptr[k+1] - sv_ptr[k]`` support points are stored column-wise, block after block, in the
    flat ``ST`` (a d_k x M_k block per part) and their weights in ``a[sv_ptr[k]:sv_ptr[k+1]]``.
    A part collides when ``F_k > 0`` or, with ``use_margin``, ``F_k / (mass_k + 1e-3) > threshold``.
    """
    n = X.shape[0]
    nparts = col_ptr.shape[0] - 1
    mmax = 0
    for k in range(nparts):
        mmax = max(mmax, sv_ptr[k + 1] - sv_ptr[k])
    r2 = np.empty(max(mmax, 1), dtype=np.float32)
    xrow = np.empty((1, cols.shape[0]), dtype=np.float32)
    h = np.float32(0.5) * gamma
    for i in range(n):
        hit = False
        st_off = 0
        for k in range(nparts):
            c0, c1 = col_ptr[k], col_ptr[k + 1]
            s0, s1 = sv_ptr[k], sv_ptr[k + 1]
            m = s1 - s0
            d = c1 - c0
            if m > 0:
                STk = ST[st_off:st_off + d * m].reshape((d, m))
                for c in range(d):
                    xrow[0, c] = X[i, cols[c0 + c]]
                _sqdist_row(xrow, 0, STk, r2)
                acc = np.float32(0.0)
                macc = np.float32(0.0)
                # separate loops so that each one vectorises (no mass when it is not needed)
                if rq and use_margin:
                    for j in range(m):
                        u = np.float32(1.0) + h * r2[j]
                        kv = np.float32(1.0) / (u * u)
                        acc += a[s0 + j] * kv
                        macc += abs(a[s0 + j]) * kv
                elif rq:
                    for j in range(m):
                        u = np.float32(1.0) + h * r2[j]
                        acc += a[s0 + j] / (u * u)
                elif use_margin:
                    cut = cutoffs[k]
                    for j in range(m):
                        e = gamma * r2[j]
                        if e < cut:
                            kv = np.exp(-e)
                            acc += a[s0 + j] * kv
                            macc += abs(a[s0 + j]) * kv
                else:
                    cut = cutoffs[k]
                    for j in range(m):
                        e = gamma * r2[j]
                        if e < cut:
                            acc += a[s0 + j] * np.exp(-e)
                hit = acc / (macc + np.float32(1e-3)) > threshold if use_margin else acc > 0
            if hit:
                break
            st_off += d * m
        out[i] = hit
    return out


def splat_rbf(S, a, gamma, lo, h, shape, F, M):
    """Tabulate ``F = sum_j a_j exp(-gamma |x - s_j|^2)`` and the mass ``sum_j |a_j| exp(...)`` on a
    regular 3-D grid (flat, C order, spacing ``h`` from ``lo``), adding into ``F`` and ``M``. A term
    only touches the box of cells where ``|a_j| exp(-gamma r^2)`` can exceed 1e-6 (the dense query's
    cutoff rule, per term); the exponential is separable over the three axes."""
    ny, nz = shape[1], shape[2]
    for j in range(S.shape[0]):
        aj = a[j]
        w = abs(aj)
        if w <= 1e-6:
            continue
        r = np.sqrt(np.log(w / 1e-6) / gamma)
        lo_i = np.empty(3, np.int64)
        hi_i = np.empty(3, np.int64)
        for d in range(3):
            lo_i[d] = max(0, int(np.ceil((S[j, d] - r - lo[d]) / h)))
            hi_i[d] = min(shape[d] - 1, int(np.floor((S[j, d] + r - lo[d]) / h)))
        if lo_i[0] > hi_i[0] or lo_i[1] > hi_i[1] or lo_i[2] > hi_i[2]:
            continue
        ey = np.empty(hi_i[1] - lo_i[1] + 1)
        ez = np.empty(hi_i[2] - lo_i[2] + 1)
        for y in range(lo_i[1], hi_i[1] + 1):
            dy = lo[1] + y * h - S[j, 1]
            ey[y - lo_i[1]] = np.exp(-gamma * dy * dy)
        for z in range(lo_i[2], hi_i[2] + 1):
            dz = lo[2] + z * h - S[j, 2]
            ez[z - lo_i[2]] = np.exp(-gamma * dz * dz)
        for x in range(lo_i[0], hi_i[0] + 1):
            dx = lo[0] + x * h - S[j, 0]
            ex = np.exp(-gamma * dx * dx)
            for y in range(lo_i[1], hi_i[1] + 1):
                exy = ex * ey[y - lo_i[1]]
                base = (x * ny + y) * nz
                for z in range(lo_i[2], hi_i[2] + 1):
                    k = exy * ez[z - lo_i[2]]
                    F[base + z] += aj * k
                    M[base + z] += w * k
    return F, M


def _grid_value(grids, ptr, lo, shape, h, g, x, y, z):
    """Trilinear interpolation of grid ``g`` (flat, C order, from ``lo`` at spacing ``h``) at
    ``(x, y, z)``, clamped to the grid (its box covers every reachable position)."""
    nx, ny, nz = shape[g, 0], shape[g, 1], shape[g, 2]
    fx = min(max((x - lo[g, 0]) / h, 0.0), nx - 1.0)
    fy = min(max((y - lo[g, 1]) / h, 0.0), ny - 1.0)
    fz = min(max((z - lo[g, 2]) / h, 0.0), nz - 1.0)
    ix = min(int(fx), nx - 2)
    iy = min(int(fy), ny - 2)
    iz = min(int(fz), nz - 2)
    ux, uy, uz = fx - ix, fy - iy, fz - iz
    b = ptr[g] + (ix * ny + iy) * nz + iz
    sx, sy = ny * nz, nz
    c00 = grids[b] * (1 - uz) + grids[b + 1] * uz
    c01 = grids[b + sy] * (1 - uz) + grids[b + sy + 1] * uz
    c10 = grids[b + sx] * (1 - uz) + grids[b + sx + 1] * uz
    c11 = grids[b + sx + sy] * (1 - uz) + grids[b + sx + sy + 1] * uz
    return (c00 * (1 - uy) + c01 * uy) * (1 - ux) + (c10 * (1 - uy) + c11 * uy) * ux


def grid_max(P, group, grids, ptr, lo, shape, h, stop_above, out):
    """out[s] = max over balls k of grid ``group[k]`` interpolated at ``P[s, k]`` (``group`` of
    length 1 applies to every ball); a row stops at the first value above ``stop_above``."""
    one = group.shape[0] == 1
    for s in range(P.shape[0]):
        best = -np.inf
        for k in range(P.shape[1]):
            v = _grid_value(grids, ptr, lo, shape, h, group[0] if one else group[k], P[s, k, 0], P[s, k, 1], P[s, k, 2])
            if v > best:
                best = v
                if best > stop_above:
                    break
        out[s] = best
    return out


def fk_grid_max(Q, parents, revolute, axes, M_R, M_t, idx_q, joints, offsets, group, child_ptr, c_joints,
                c_offsets, c_group, grids, ptr, lo, shape, h, descend_above, stop_above, out):
    """:func:`grid_max` over a two-level tree of points fixed on links (``offsets[k]`` in frame
    ``joints[k]``), from the configurations themselves: :func:`joint_transforms`, then each point's
    position only when it is reached (a row that stops early skips the rest), in one compiled call
    per batch. Top point ``k`` has children ``child_ptr[k]:child_ptr[k + 1]`` (``c_*`` arrays; none:
    a leaf). A parent whose value is at most ``descend_above`` answers for its children (they lie in
    it); otherwise its children's values count instead of its own.
    Returns the number of rows with a non-finite joint value (their ``out`` is NaN)."""
    nj = parents.shape[0]
    R = np.empty((1, nj, 3, 3))
    t = np.empty((1, nj, 3))
    bad = 0
    for s in range(Q.shape[0]):
        if not _row_finite(Q, s):
            out[s] = np.nan
            bad += 1
            continue
        joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
        best = -np.inf
        for k in range(joints.shape[0]):
            v = _tree_point_value(R, t, joints[k], offsets[k], group[k], grids, ptr, lo, shape, h)
            a, b = child_ptr[k], child_ptr[k + 1]
            if b > a and v > descend_above:
                for i in range(a, b):
                    vc = _tree_point_value(R, t, c_joints[i], c_offsets[i], c_group[i], grids, ptr, lo, shape, h)
                    if vc > best:
                        best = vc
                        if best > stop_above:
                            break
            elif v > best:
                best = v
            if best > stop_above:
                break
        out[s] = best
    return bad


def _tree_point_value(R, t, j, off, g, grids, ptr, lo, shape, h):
    x = t[0, j, 0] + R[0, j, 0, 0] * off[0] + R[0, j, 0, 1] * off[1] + R[0, j, 0, 2] * off[2]
    y = t[0, j, 1] + R[0, j, 1, 0] * off[0] + R[0, j, 1, 1] * off[1] + R[0, j, 1, 2] * off[2]
    z = t[0, j, 2] + R[0, j, 2, 0] * off[0] + R[0, j, 2, 1] * off[1] + R[0, j, 2, 2] * off[2]
    return _grid_value(grids, ptr, lo, shape, h, g, x, y, z)


if _nb is not None:
    parts_collide = _nb.njit(fastmath=True, cache=True, nogil=True)(parts_collide)
    splat_rbf = _nb.njit(fastmath=True, cache=True, nogil=True)(splat_rbf)
    _grid_value = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_grid_value)
    grid_max = _nb.njit(fastmath=True, cache=True, nogil=True)(grid_max)
    _sqdist_row = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_sqdist_row)
    _decision_rbf = _nb.njit(fastmath=True, cache=True, nogil=True)(_decision_rbf)
    _decision_rq = _nb.njit(fastmath=True, cache=True, nogil=True)(_decision_rq)
    _tree_point_value = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_tree_point_value)
    fk_grid_max = _nb.njit(fastmath=True, cache=True, nogil=True)(fk_grid_max)


def cutoff_for(a: np.ndarray) -> np.float32:
    """Skip RBF terms whose weight |a_j| exp(-e) is below 1e-6: e > log(max|a| / 1e-6)."""
    amax = float(np.abs(a).max()) if len(a) else 0.0
    return np.float32(np.log(amax / 1e-6)) if amax > 0 else np.float32(0.0)


def decision(X: np.ndarray, ST: np.ndarray, a: np.ndarray, gamma: float, kind: str,
             with_mass: bool = False, cutoff=None):
    """Fused ``K(X, S) @ a`` with ``ST = S.T`` (D, M) float32 contiguous; returns float64 (N,).

    ``with_mass``: also return ``K(X, S) @ |a|``, the kernel mass behind each answer.
    ``cutoff``: precomputed :func:`cutoff_for` ``(a)`` (saves a pass over ``a`` per call).
    """
    if X.dtype != np.float32 or not X.flags.c_contiguous:
        X = np.ascontiguousarray(X, dtype=np.float32)
    # the loops index D columns of X and M weights: never read past either
    if X.ndim != 2 or ST.ndim != 2 or X.shape[1] != ST.shape[0] or a.shape != (ST.shape[1],):
        raise InputError(f"X: expected feature rows of width {ST.shape[0]} for {ST.shape[1]} support points "
                         f"with {a.shape} weights, got shape {X.shape}")
    out = np.zeros(len(X), dtype=np.float32)
    mass = np.zeros(len(X) if with_mass else 1, dtype=np.float32)
    if len(a) and len(X):
        fn = _decision_rbf if kind == "rbf" else _decision_rq
        fn(X, ST, a, np.float32(gamma), cutoff_for(a) if cutoff is None else cutoff, out, mass, with_mass)
    if with_mass:
        return out.astype(np.float64), mass.astype(np.float64)
    return out.astype(np.float64)
