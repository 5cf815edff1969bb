"""Compiled loops: decision-function kernels ``F_i = sum_j a_j k(x_i, s_j)`` fused in float32,
and batched forward kinematics.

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


def _cell_sum(x, d, S, s_off, a, a_off, P, p_off, o, h, dims, starts, st_off, items, i_off, g, nsq,
              want_mass):
    """Compact-kernel sum ``sum_j a_j k(x, s_j)`` over one model's support points near ``x``.

    Row j of the model (d features) is ``S[s_off + j d : s_off + (j+1) d]``, its weight
    ``a[a_off + j]``. Only the points listed in the cell of ``P x`` -- a 3-D orthonormal projection,
    so ``|P(x - s)| <= |x - s|`` -- can lie inside the kernel's support ``g r^2 < 1``; the cell list
    is CSR: ``starts[st_off + cell] .. starts[st_off + cell + 1]`` index ``items[i_off + ...]``.
    k = (1 - g r^2)^(2^nsq) inside the support, 0 outside.
    """
    z0 = np.float32(0.0)
    z1 = np.float32(0.0)
    z2 = np.float32(0.0)
    for c in range(d):
        z0 += P[p_off + c] * x[c]
        z1 += P[p_off + d + c] * x[c]
        z2 += P[p_off + 2 * d + c] * x[c]
    acc = np.float32(0.0)
    macc = np.float32(0.0)
    f0 = np.floor((z0 - o[0]) / h)
    f1 = np.floor((z1 - o[1]) / h)
    f2 = np.floor((z2 - o[2]) / h)
    # the grid covers every point within the support radius of a support point: outside it, F = 0
    if f0 < 0 or f1 < 0 or f2 < 0 or f0 >= dims[0] or f1 >= dims[1] or f2 >= dims[2]:
        return acc, macc
    cell = (int(f0) * dims[1] + int(f1)) * dims[2] + int(f2)
    for q in range(starts[st_off + cell], starts[st_off + cell + 1]):
        j = items[i_off + q]
        row = s_off + j * d
        r2 = np.float32(0.0)
        for c in range(d):
            t = x[c] - S[row + c]
            r2 += t * t
        t = np.float32(1.0) - g * r2
        if t > 0:
            for _ in range(nsq):
                t = t * t
            acc += a[a_off + j] * t
            if want_mass:
                macc += abs(a[a_off + j]) * t
    return acc, macc


def decision_cells(X, S, a, P, o, h, dims, starts, items, g, nsq, out, mass, want_mass):
    """F_i = sum_j a_j k(X_i, S_j) for the compact kernel through a cell list (one model)."""
    d = X.shape[1]
    x = np.empty(d, dtype=np.float32)
    for i in range(X.shape[0]):
        for c in range(d):
            x[c] = X[i, c]
        acc, macc = _cell_sum(x, d, S, 0, a, 0, P, 0, o, h, dims, starts, 0, items, 0, g, nsq, want_mass)
        out[i] = acc
        if want_mass:
            mass[i] = macc
    return out


def parts_collide_cells(X, col_ptr, cols, sv_ptr, S, a, P, O, H, D, cell_ptr, starts, item_ptr, items,
                        g, nsq, use_margin, threshold, out):
    """:func:`parts_collide` for the compact kernel, each part through its own cell list.

    Part k: feature columns ``cols[col_ptr[k]:col_ptr[k+1]]`` (d_k), support rows row-major in ``S``
    block after block, weights ``a[sv_ptr[k]:sv_ptr[k+1]]``, projection (3 x d_k) at ``3 col_ptr[k]``
    in ``P``, grid origin/cell size/shape ``O[k], H[k], D[k]``, cell starts at ``cell_ptr[k]`` in
    ``starts`` (local item indices) and items at ``item_ptr[k]`` in ``items``.
    """
    n = X.shape[0]
    nparts = col_ptr.shape[0] - 1
    x = np.empty(max(cols.shape[0], 1), dtype=np.float32)
    for i in range(n):
        hit = False
        s_off = 0
        for k in range(nparts):
            c0, c1 = col_ptr[k], col_ptr[k + 1]
            d = c1 - c0
            if sv_ptr[k + 1] > sv_ptr[k]:
                for c in range(d):
                    x[c] = X[i, cols[c0 + c]]
                acc, macc = _cell_sum(x, d, S, s_off, a, sv_ptr[k], P, 3 * c0, O[k], H[k], D[k], starts,
                                      cell_ptr[k], items, item_ptr[k], g, nsq, use_margin)
                hit = acc / (macc + np.float32(1e-3)) > threshold if use_margin else acc > 0
            if hit:
                break
            s_off += d * (sv_ptr[k + 1] - sv_ptr[k])
        out[i] = hit
    return out


def cell_list(Z, radius):
    """CSR cell list over projected support points ``Z`` (m, 3) for a kernel of support ``radius``:
    cell size ``radius / 2``; point j is listed in every cell whose box lies within ``radius`` of
    ``Z_j``, so a query's candidates are its cell's list. Returns (origin, h, dims, starts, items)."""
    Z = np.asarray(Z, dtype=np.float64).reshape(-1, 3)
    h = radius / 2.0
    if len(Z):  # a very narrow kernel would need a huge grid: cap it at ~2M cells (longer lists)
        h = max(h, float((Z.max(0) - Z.min(0)).max() + 2 * radius) / 128.0)
    if len(Z) == 0:
        return (np.zeros(3, np.float32), np.float32(h), np.ones(3, np.int64), np.zeros(2, np.int64),
                np.zeros(0, np.int64))
    origin = Z.min(0) - radius - 1e-6 * max(radius, 1.0)
    dims = np.floor((Z.max(0) + radius - origin) / h).astype(np.int64) + 1
    span = int(np.ceil(2 * radius / h)) + 1
    off = np.stack(np.meshgrid(*[np.arange(span)] * 3, indexing="ij"), -1).reshape(-1, 3)
    lo = np.floor((Z - radius - origin) / h).astype(np.int64)
    cells = lo[:, None, :] + off[None]                                  # (m, span^3, 3)
    box_lo = origin + cells * h
    gap = np.maximum(np.maximum(box_lo - Z[:, None], Z[:, None] - (box_lo + h)), 0.0)
    keep = ((gap ** 2).sum(-1) <= radius ** 2) & (cells >= 0).all(-1) & (cells < dims).all(-1)
    j = np.broadcast_to(np.arange(len(Z))[:, None], keep.shape)[keep]
    flat = np.ravel_multi_index(tuple(cells[keep].T), tuple(dims))
    order = np.lexsort((j, flat))
    starts = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=int(np.prod(dims))), out=starts[1:])
    return (origin.astype(np.float32), np.float32(h), dims, starts, j[order].astype(np.int64))


def joint_transforms(Q, parents, revolute, axes, M_R, M_t, idx_q, R, t):
    """Forward kinematics of a 1-DOF-joint tree for a batch: fills R (N, J, 3, 3) and t (N, J, 3).

    Joint i: oMi = oMparent * M_i * exp(q a_i); Rodrigues for revolute joints, a translation along
    a_i for prismatic ones. Joint 0 is the fixed base (identity).
    """
    n = Q.shape[0]
    nj = parents.shape[0]
    B = np.empty((3, 3))
    E = np.empty((3, 3))
    for s in range(n):
        for a in range(3):
            t[s, 0, a] = 0.0
            for b in range(3):
                R[s, 0, a, b] = 1.0 if a == b else 0.0
        for i in range(1, nj):
            p = parents[i]
            q = Q[s, idx_q[i]]
            for a in range(3):
                acc = t[s, p, a]
                for b in range(3):
                    acc += R[s, p, a, b] * M_t[i, b]
                t[s, i, a] = acc
                for b in range(3):
                    v = 0.0
                    for c in range(3):
                        v += R[s, p, a, c] * M_R[i, c, b]
                    B[a, b] = v
            x, y, z = axes[i, 0], axes[i, 1], axes[i, 2]
            if revolute[i]:
                c_, s_ = np.cos(q), np.sin(q)
                C = 1.0 - c_
                E[0, 0] = c_ + x * x * C
                E[0, 1] = x * y * C - z * s_
                E[0, 2] = x * z * C + y * s_
                E[1, 0] = y * x * C + z * s_
                E[1, 1] = c_ + y * y * C
                E[1, 2] = y * z * C - x * s_
                E[2, 0] = z * x * C - y * s_
                E[2, 1] = z * y * C + x * s_
                E[2, 2] = c_ + z * z * C
                for a in range(3):
                    for b in range(3):
                        R[s, i, a, b] = B[a, 0] * E[0, b] + B[a, 1] * E[1, b] + B[a, 2] * E[2, b]
            else:
                for a in range(3):
                    t[s, i, a] += (B[a, 0] * x + B[a, 1] * y + B[a, 2] * z) * q
                    for b in range(3):
                        R[s, i, a, b] = B[a, b]
    return R, t


def link_points(R, t, joints, offsets, out):
    """out[s, k] = R[s, joints[k]] @ offsets[k] + t[s, joints[k]]  (world positions of link points)."""
    for s in range(R.shape[0]):
        for k in range(joints.shape[0]):
            j = joints[k]
            for a in range(3):
                out[s, k, a] = (t[s, j, a] + R[s, j, a, 0] * offsets[k, 0] + R[s, j, a, 1] * offsets[k, 1]
                                + R[s, j, a, 2] * offsets[k, 2])
    return out


if _nb is not None:
    parts_collide = _nb.njit(fastmath=True, cache=True, nogil=True)(parts_collide)
    link_points = _nb.njit(cache=True, nogil=True)(link_points)
    joint_transforms = _nb.njit(fastmath=False, cache=True, nogil=True)(joint_transforms)
    _sqdist_row = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_sqdist_row)
    _decision_rbf = _nb.njit(fastmath=True, cache=True, nogil=True)(_decision_rbf)
    _decision_rq = _nb.njit(fastmath=True, cache=True, nogil=True)(_decision_rq)
    _cell_sum = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_cell_sum)
    decision_cells = _nb.njit(fastmath=True, cache=True, nogil=True)(decision_cells)
    parts_collide_cells = _nb.njit(fastmath=True, cache=True, nogil=True)(parts_collide_cells)
    COMPILED = True
else:  # pragma: no cover
    COMPILED = False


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
    out = np.zeros(len(X), dtype=np.float32)
    mass = np.zeros(len(X) if with_mass else 1, dtype=np.float32)
    if len(a) and len(X):
        fn = _decision_rbf if kind == "rbf" else _decision_rq
        fn(X, ST, a, np.float32(gamma), cutoff_for(a) if cutoff is None else cutoff, out, mass, with_mass)
    if with_mass:
        return out.astype(np.float64), mass.astype(np.float64)
    return out.astype(np.float64)


def decision_compact(X, S, a, P, cells, g, p, with_mass=False):
    """Compact-kernel ``K(X, S) @ a`` (and ``K @ |a|``) through a :func:`cell_list`; float64 (N,)."""
    X = np.ascontiguousarray(X, dtype=np.float32)
    out = np.zeros(len(X), dtype=np.float32)
    mass = np.zeros(len(X) if with_mass else 1, dtype=np.float32)
    if len(a) and len(X):
        o, h, dims, starts, items = cells
        decision_cells(X, np.ascontiguousarray(S, dtype=np.float32).reshape(-1), a, P.reshape(-1), o, h,
                       dims, starts, items, np.float32(g), int(np.log2(p)), out, mass, with_mass)
    if with_mass:
        return out.astype(np.float64), mass.astype(np.float64)
    return out.astype(np.float64)
