"""Tracked distance fields: the workspace model for moving, uncertain obstacles (real-time loop).

The workspace model (:mod:`fastron_ompl.models.workspace`) learns, per ball radius ``r``, the set of ball
centres that touch an obstacle: the obstacles grown by ``r``. Two facts make that set cheap to carry
through motion and uncertainty when it is kept **per obstacle, in the obstacle's own frame**:

- *Motion.* A support point learned against obstacle ``k`` moves rigidly with ``k``: the report's IK
  shift (section 2.1, ``dtheta = J^+ dx``) with ``J = I``, since these points already live in the
  workspace. Nothing needs relabelling while the obstacle keeps its shape; a new pose is one 4x4.
- *Radius.* "Grown by ``r``" for every ``r`` is one function of the centre: the signed distance
  ``d_k(x)`` to obstacle ``k`` (a ball touches iff ``d_k(x) <= r``). So each obstacle keeps one
  table, its signed distance field (SDF) sampled on a grid in its frame (trilinear, with gradient),
  instead of one learned set per radius; static obstacles share one world-frame table (their union's
  SDF, the minimum). Primitives get their exact SDF at the nodes; point clouds the KD-tree distance.

**Uncertainty** (report section 4.1, the uncertain obstacle). With the tracker's pose estimate
``T_k ~ (mean, Cov)`` -- position covariance ``S`` and yaw variance ``v`` -- a ball at ``x`` (obstacle
frame) is displaced relative to the obstacle by ``dx = -(dp + dpsi a x)``; linearising the SDF along
its gradient ``g``, ``d_k ~ N(d_k(x), s^2)`` with ``s^2 = g^T S g + v (g . (a x x))^2`` (``a``: the
world z axis in the obstacle frame), so

    P(ball collides) = Phi((r + m - d_k(x)) / s)                                        (i)

exact for a planar face and a translating obstacle, the expected-kernel result of section 4.1 for a
step kernel, and an upper bound for any convex obstacle under translation (a convex SDF lies above
its tangent plane, so the linearised event contains the true one); the yaw term is linearised.

Per obstacle one pose error ``w = (dp, dpsi)`` moves every ball: ball ``b`` collides when
``h_b . w >= d_b - r`` with ``h_b = (g_b, g_b . (a x x_b))`` -- half-spaces of one Gaussian, so two
balls' events are a bivariate normal with correlation ``rho = h_a^T Cov h_b / (s_a s_b)``. The
obstacle's probability is bounded by a chain over its balls (Hunter's bound on a tree: every ball
after the first counts only what its parent's event leaves out)::

    P_k(q) = P(U_b A_b) <= P(A_1) + sum_{b > 1} P(A_b \\ A_parent(b)),
    P(A_b \\ A_c) = Phi(z_b) - Phi_2(z_b, z_c; rho_bc)                                  (ii)

with ``parent(b)`` the earlier ball (of the two: the previous one, the likeliest so far) with the
larger joint probability. Balls on one face give ``rho ~ 1`` and add nothing beyond the largest; balls
on different faces (an arm reaching round an edge) add what the largest misses. (Until 2026-12-17
the largest ball alone stood for the union: below the Monte Carlo on states touching two faces,
up to 0.65 against 0.86; measured in BENCHMARKS.md, "Path-level risk".) Obstacles are tracked
independently (one UKF each), so ``P(q collides) = 1 - prod_k (1 - P_k(q))`` (iii). Over a prediction horizon each
``(obstacle, time)`` is an *instance* with its own mean and covariance; ``collision_probability``
takes the maximum over the horizon (the conservative space-time rule), ``probability_at`` the
instance whose time window holds the query time.

The answer is conservative by construction where it matters: the ball cover contains the arm, and
trilinear interpolation of a distance function under-estimates it near creases; a per-table ``tolerance``
(default ``h^2 / (8 r_min) + 0.5 mm``, the interpolation error bound of a distance function whose
level sets curve no more tightly than the smallest ball) is added to the margin. Outside its grid a
table answers the signed distance to the obstacle's bounding box (a lower bound).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri

from fastron_ompl.errors import InputError
from fastron_ompl.geometry import kinematics
from fastron_ompl.geometry.collision import half_extents

try:
    import numba as _nb
except ImportError:  # pragma: no cover
    _nb = None  # type: ignore[assignment]  # the pure-Python fallback, never taken in an install

SHAPES = ("box", "sphere", "cylinder", "capsule", "points")
_NO_TIMES = np.zeros(1)
SIGMA_FLOOR = 1e-4   # m: the spread of a pose known exactly (turns (i) into a step)
SKIP_SIGMAS = 4.5    # a ball further than this many sigma from an obstacle contributes P < 4e-6


# ---------------------------------------------------------------------------- signed distances

def shape_sdf(shape: str, dims: dict, X: np.ndarray) -> np.ndarray:
    """Signed distance (m; < 0 inside) from points ``X`` (N, 3) in the shape's frame to the shape
    (centred; cylinder and capsule along z, as coal places them); point clouds: distance to the
    nearest point minus the point radius."""
    X = np.asarray(X, dtype=float)
    if shape == "box":
        q = np.abs(X) - 0.5 * np.asarray(dims["size"], dtype=float)
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    if shape == "sphere":
        return np.linalg.norm(X, axis=1) - float(dims["radius"])
    if shape == "cylinder":
        d = np.stack([np.hypot(X[:, 0], X[:, 1]) - float(dims["radius"]),
                      np.abs(X[:, 2]) - 0.5 * float(dims["length"])], axis=1)
        return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)
    if shape == "capsule":
        h = 0.5 * float(dims["length"])
        z = np.clip(X[:, 2], -h, h)
        return np.linalg.norm(X - np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1), axis=1) \
            - float(dims["radius"])
    if shape == "points":
        from scipy.spatial import cKDTree

        d, _ = cKDTree(np.asarray(dims["points"], dtype=float)).query(X, workers=-1)
        return d - float(dims["radius"])
    raise InputError(f"shape: the distance field knows {', '.join(SHAPES)}, got {shape!r}")


def shape_box(shape: str, dims: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(centre, half extents)`` of a box containing the shape, in its frame."""
    if shape not in SHAPES:
        raise InputError(f"shape: the distance field knows {', '.join(SHAPES)}, got {shape!r}")
    if shape == "points":
        P = np.asarray(dims["points"], dtype=float)
        lo, hi = P.min(axis=0), P.max(axis=0)
        return 0.5 * (lo + hi), 0.5 * (hi - lo) + float(dims["radius"])
    return np.zeros(3), half_extents(shape, dims)


@dataclass(frozen=True)
class DistanceTable:
    """A signed distance field sampled on a grid (C order, spacing ``h`` from ``lo``); outside the
    grid, the signed distance to the box ``centre +- half`` plus ``offset`` (a lower bound)."""

    values: np.ndarray        # float32, flat
    lo: np.ndarray
    shape: np.ndarray         # int64 (3,)
    h: float
    centre: np.ndarray
    half: np.ndarray
    offset: float


def _grid_nodes(lo, shape, h):
    axes = [lo[d] + h * np.arange(shape[d]) for d in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def obstacle_table(shape: str, dims: dict, reach: float, h: float) -> DistanceTable:
    """The SDF of one obstacle in its own frame, tabulated out to ``reach`` beyond its box."""
    c, half = shape_box(shape, dims)
    lo = c - half - reach
    n = np.ceil(2 * (half + reach) / h).astype(np.int64) + 1
    vals = shape_sdf(shape, dims, _grid_nodes(lo, n, h)).astype(np.float32)
    return DistanceTable(vals, lo, n, float(h), c, half, 0.0)


def union_table(obstacles, poses, lo, hi, reach: float, h: float) -> DistanceTable | None:
    """The SDF of the union of ``obstacles`` at ``poses`` in the world frame, tabulated on the part
    of the box ``[lo, hi]`` within ``reach`` of their boxes (the robot's reach: nothing beyond it
    is ever queried). Outside the grid every obstacle is at least ``reach`` away."""
    if not obstacles:
        return None
    boxes = []
    for o, T in zip(obstacles, poses):
        c, half = shape_box(o.shape, o.dims)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + c
        W = corners @ T[:3, :3].T + T[:3, 3]
        boxes.append((W.min(axis=0) - reach, W.max(axis=0) + reach))
    g_lo = np.maximum(np.min([b[0] for b in boxes], axis=0), lo)
    g_hi = np.minimum(np.max([b[1] for b in boxes], axis=0), hi)
    if np.any(g_hi <= g_lo):          # out of reach: a single far cell
        g_lo, g_hi = lo, lo + h
    n = np.ceil((g_hi - g_lo) / h).astype(np.int64) + 1
    vals = np.full(tuple(n), 1e3)
    for o, T, (b_lo, b_hi) in zip(obstacles, poses, boxes):
        # only the nodes within reach of this obstacle's box: beyond it the minimum is >= reach anyway
        i0 = np.clip(np.floor((b_lo - g_lo) / h).astype(np.int64), 0, n - 1)
        i1 = np.clip(np.ceil((b_hi - g_lo) / h).astype(np.int64), 0, n - 1) + 1
        X = _grid_nodes(g_lo + i0 * h, i1 - i0, h)
        d = shape_sdf(o.shape, o.dims, (X - T[:3, 3]) @ T[:3, :3]).reshape(tuple(i1 - i0))
        sl = tuple(slice(a, b) for a, b in zip(i0, i1))
        vals[sl] = np.minimum(vals[sl], d)
    vals = vals.reshape(-1).astype(np.float32)
    centre = g_lo + 0.5 * (n - 1) * h
    return DistanceTable(vals, g_lo, n, float(h), centre, 0.5 * (n - 1) * h, float(reach))


# ---------------------------------------------------------------------------- bivariate normal

# Gauss-Legendre points and weights (half of each symmetric rule) for n = 6, 12, 20
_GL_W = np.array([[0.1713244923791705, 0.3607615730481384, 0.4679139345726904, 0, 0, 0, 0, 0, 0, 0],
                  [.04717533638651177, 0.1069393259953183, 0.1600783285433464, 0.2031674267230659,
                   0.2334925365383547, 0.2491470458134029, 0, 0, 0, 0],
                  [.01761400713915212, .04060142980038694, .06267204833410906, .08327674157670475,
                   0.1019301198172404, 0.1181945319615184, 0.1316886384491766, 0.1420961093183821,
                   0.1491729864726037, 0.1527533871307259]])
_GL_X = np.array([[0.9324695142031522, 0.6612093864662647, 0.2386191860831970, 0, 0, 0, 0, 0, 0, 0],
                  [0.9815606342467191, 0.9041172563704750, 0.7699026741943050, 0.5873179542866171,
                   0.3678314989981802, 0.1252334085114692, 0, 0, 0, 0],
                  [0.9931285991850949, 0.9639719272779138, 0.9122344282513259, 0.8391169718222188,
                   0.7463319064601508, 0.6360536807265150, 0.5108670019508271, 0.3737060887154196,
                   0.2277858511416451, 0.07652652113349733]])

def _phid(x):
    return 0.5 * math.erfc(-x * 0.7071067811865476)


def bvn_upper(dh, dk, r):
    """``P(X > dh, Y > dk)`` for standard normal ``X, Y`` with correlation ``r``: A. Genz's ``bvnu``
    (Drezner-Wesolowsky with Gauss-Legendre quadrature, absolute error ~1e-15)."""
    if abs(r) < 0.3:
        ng, lg = 0, 3
    elif abs(r) < 0.75:
        ng, lg = 1, 6
    else:
        ng, lg = 2, 10
    h, k = dh, dk
    hk = h * k
    bvn = 0.0
    if abs(r) < 0.925:
        hs = (h * h + k * k) / 2
        asr = math.asin(r)
        for i in range(lg):
            sn = math.sin(asr * (1 - _GL_X[ng, i]) / 2)
            bvn += _GL_W[ng, i] * math.exp((sn * hk - hs) / (1 - sn * sn))
            sn = math.sin(asr * (1 + _GL_X[ng, i]) / 2)
            bvn += _GL_W[ng, i] * math.exp((sn * hk - hs) / (1 - sn * sn))
        bvn = bvn * asr / (4 * math.pi) + _phid(-h) * _phid(-k)
    else:
        if r < 0:
            k = -k
            hk = -hk
        if abs(r) < 1:
            as_ = (1 - r) * (1 + r)
            a = math.sqrt(as_)
            bs = (h - k) ** 2
            c = (4 - hk) / 8
            d = (12 - hk) / 16
            asr = -(bs / as_ + hk) / 2
            if asr > -100:
                bvn = a * math.exp(asr) * (1 - c * (bs - as_) * (1 - d * bs / 5) / 3 + c * d * as_ * as_ / 5)
            if hk > -100:
                b = math.sqrt(bs)
                sp = math.sqrt(2 * math.pi) * _phid(-b / a)
                bvn -= math.exp(-hk / 2) * sp * b * (1 - c * bs * (1 - d * bs / 5) / 3)
            a = a / 2
            for i in range(lg):
                for is_ in (-1.0, 1.0):
                    xs = (a + a * is_ * _GL_X[ng, i]) ** 2
                    rs = math.sqrt(1 - xs)
                    asr = -(bs / xs + hk) / 2
                    if asr > -100:
                        sp = 1 + c * xs * (1 + d * xs)
                        ep = math.exp(-hk * xs / (2 * (1 + rs) ** 2)) / rs
                        bvn += a * _GL_W[ng, i] * math.exp(asr) * (ep - sp)
            bvn = -bvn / (2 * math.pi)
        if r > 0:
            bvn += _phid(-max(h, k))
        elif h >= k:
            bvn = -bvn
        else:
            L = _phid(k) - _phid(h) if h < 0 else _phid(-h) - _phid(-k)
            bvn = L - bvn
    return max(0.0, min(1.0, bvn))


# ---------------------------------------------------------------------------- compiled query

def _sdf_at(vals, ptr, lo, shape, h, c, half, off, T, x, y, z, grad, want_grad):
    """Signed distance of table ``T`` at ``(x, y, z)``; its gradient into ``grad`` if ``want_grad``."""
    nx, ny, nz = shape[T, 0], shape[T, 1], shape[T, 2]
    hh = h[T]
    fx = (x - lo[T, 0]) / hh
    fy = (y - lo[T, 1]) / hh
    fz = (z - lo[T, 2]) / hh
    if fx >= 0.0 and fy >= 0.0 and fz >= 0.0 and fx <= nx - 1.0 and fy <= ny - 1.0 and fz <= nz - 1.0:
        ix = min(int(fx), nx - 2)
        iy = min(int(fy), ny - 2)
        iz = min(int(fz), nz - 2)
        ux, uy, uz = fx - ix, fy - iy, fz - iz
        b = ptr[T] + (ix * ny + iy) * nz + iz
        sx, sy = ny * nz, nz
        v000, v001 = vals[b], vals[b + 1]
        v010, v011 = vals[b + sy], vals[b + sy + 1]
        v100, v101 = vals[b + sx], vals[b + sx + 1]
        v110, v111 = vals[b + sx + sy], vals[b + sx + sy + 1]
        c00 = v000 * (1 - uz) + v001 * uz
        c01 = v010 * (1 - uz) + v011 * uz
        c10 = v100 * (1 - uz) + v101 * uz
        c11 = v110 * (1 - uz) + v111 * uz
        c0 = c00 * (1 - uy) + c01 * uy
        c1 = c10 * (1 - uy) + c11 * uy
        if want_grad:
            grad[0] = (c1 - c0) / hh
            grad[1] = ((c01 - c00) * (1 - ux) + (c11 - c10) * ux) / hh
            d0 = (v000 * (1 - uy) + v010 * uy) * (1 - ux) + (v100 * (1 - uy) + v110 * uy) * ux
            d1 = (v001 * (1 - uy) + v011 * uy) * (1 - ux) + (v101 * (1 - uy) + v111 * uy) * ux
            grad[2] = (d1 - d0) / hh
        return c0 * (1 - ux) + c1 * ux
    return _box_sdf(c, half, T, x, y, z, grad) + off[T]


def _box_sdf(c, half, T, x, y, z, grad):
    """Signed distance to the box ``c[T] +- half[T]`` and its gradient."""
    qx = abs(x - c[T, 0]) - half[T, 0]
    qy = abs(y - c[T, 1]) - half[T, 1]
    qz = abs(z - c[T, 2]) - half[T, 2]
    ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
    out = math.sqrt(ox * ox + oy * oy + oz * oz)
    sx = 1.0 if x >= c[T, 0] else -1.0
    sy = 1.0 if y >= c[T, 1] else -1.0
    sz = 1.0 if z >= c[T, 2] else -1.0
    if out > 0.0:
        grad[0], grad[1], grad[2] = sx * ox / out, sy * oy / out, sz * oz / out
        return out
    grad[0], grad[1], grad[2] = 0.0, 0.0, 0.0
    m = max(qx, qy, qz)
    if m == qx:
        grad[0] = sx
    elif m == qy:
        grad[1] = sy
    else:
        grad[2] = sz
    return m


def _box_lower_bound(c, half, T, x, y, z):
    qx = max(abs(x - c[T, 0]) - half[T, 0], 0.0)
    qy = max(abs(y - c[T, 1]) - half[T, 1], 0.0)
    qz = max(abs(z - c[T, 2]) - half[T, 2], 0.0)
    return math.sqrt(qx * qx + qy * qy + qz * qz)


def _to_table(inst_int, inst_f, c, half, off, rej_R, rej_f, i, px, py, pz, reach):
    """World point ``p`` (a ball or a link's sphere of ``reach``) in instance ``i``'s table frame:
    ``(x, y, z, lb)`` with ``lb`` a lower bound of its signed distance, or ``lb = inf`` when the
    instance's rejection sphere (world frame) already rules it out."""
    ex, ey, ez = px - inst_f[i, 29], py - inst_f[i, 30], pz - inst_f[i, 31]
    rb = rej_R[i] + reach * rej_f[i]
    if ex * ex + ey * ey + ez * ez > rb * rb:
        return 0.0, 0.0, 0.0, np.inf
    dx, dy, dz = px - inst_f[i, 9], py - inst_f[i, 10], pz - inst_f[i, 11]
    x = inst_f[i, 0] * dx + inst_f[i, 1] * dy + inst_f[i, 2] * dz
    y = inst_f[i, 3] * dx + inst_f[i, 4] * dy + inst_f[i, 5] * dz
    z = inst_f[i, 6] * dx + inst_f[i, 7] * dy + inst_f[i, 8] * dz
    T = inst_int[i, 1]
    lb = _box_lower_bound(c, half, T, x, y, z)
    if lb > 0.0:
        lb += off[T]              # outside the grid: the table's own lower bound
    return x, y, z, lb


def field_probability(Q, parents, revolute, axes, M_R, M_t, idx_q, joints, offsets, radii,
                      link_ptr, link_c, link_r, inst_int, inst_f, vals, ptr, lo, shape, h, c, half, off, ttol, margin,
                      n_groups,
                      timed, times, stop_above, z_skip, union, path, acc_out, out):
    """``out[s]`` = P(configuration ``Q[s]`` collides), eqs. (i)-(iii) of the module notes, with FK
    fused in; ``union``: eq. (ii) as the chain bound over the balls (else the largest ball alone: a
    lower bound of it, :meth:`PosedDistanceModel.exceeds`'s first pass). Balls are grouped by link (``link_ptr``; they
    share ``joints``), each group inside the
    sphere ``link_c`` (link frame), ``link_r``: an instance far from a link's sphere skips its balls.
    ``timed``: judge row ``s`` at ``times[s]`` (else every instance: the maximum over the
    horizon); a row stops once its probability exceeds ``stop_above``.

    Instance ``i``: ``inst_int[i] = (group, table, certain)``; ``inst_f[i]`` = world -> table
    rotation (9, row-major), origin (3), position covariance in the table frame (9), world z in the
    table frame (3), yaw variance, time window start and end, rejection radius (1 + 3 + 9 + 3 + 4 =
    29 values), a rejection radius, the box centre in the world, the box radius, the reach factor and the
    yaw allowance (1 + 3 + 1 + 1 + 1: see :meth:`TrackedDistanceModel.at`)."""
    nj = parents.shape[0]
    R = np.empty((1, nj, 3, 3))
    t = np.empty((1, nj, 3))
    grad = np.zeros(3)
    m = np.empty(n_groups)
    n_inst = inst_int.shape[0]
    active = np.empty(n_inst, np.int64)
    # eq. (ii) per instance: the chain's sum, and its last ball's z, unit gradient + yaw lever, sigma
    c_acc, c_z, c_s = np.zeros(n_inst), np.zeros((n_inst, 2)), np.zeros((n_inst, 2))   # c_s 0: none yet
    c_h = np.zeros((n_inst, 2, 4))
    # path mode: one chain per instance over every (state, ball) it judges; a ball's own last state a parent
    nb = radii.shape[0] if path else 1
    b_z, b_s, b_h = np.zeros((n_inst, nb)), np.zeros((n_inst, nb)), np.zeros((n_inst, nb, 4))
    # rejection radii for this call: a ball-instance pair skipped by any test below has z < -z_skip
    rej_a, rej_k = np.zeros(n_inst), np.zeros(n_inst)
    rej_R, rej_f = np.empty(n_inst), np.ones(n_inst)
    for i in range(n_inst):
        rho = inst_f[i, 32]
        rej_R[i] = rho
        if inst_int[i, 2] == 0:
            rej_a[i] = z_skip * inst_f[i, 27]
            rej_k[i] = z_skip * inst_f[i, 34]
            if rej_k[i] < 0.9:
                rej_R[i] = (rho + rej_a[i] + rej_k[i] * inst_f[i, 35]) / (1.0 - rej_k[i])
                rej_f[i] = 1.0 / (1.0 - rej_k[i])
            else:                             # a yaw this uncertain: every ball may matter
                rej_R[i] = 1e9
    for s in range(Q.shape[0]):
        joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
        for g in range(n_groups):
            m[g] = 0.0
        if not path or s == 0:
            for i in range(n_inst):
                c_acc[i] = 0.0
                c_s[i, 0] = 0.0
                c_s[i, 1] = 0.0
        tau = times[s] if timed else 0.0
        prob = 0.0
        done = False
        for L in range(link_ptr.shape[0] - 1):
            j = joints[link_ptr[L]]
            lx = t[0, j, 0] + R[0, j, 0, 0] * link_c[L, 0] + R[0, j, 0, 1] * link_c[L, 1] + R[0, j, 0, 2] * link_c[L, 2]
            ly = t[0, j, 1] + R[0, j, 1, 0] * link_c[L, 0] + R[0, j, 1, 1] * link_c[L, 1] + R[0, j, 1, 2] * link_c[L, 2]
            lz = t[0, j, 2] + R[0, j, 2, 0] * link_c[L, 0] + R[0, j, 2, 1] * link_c[L, 1] + R[0, j, 2, 2] * link_c[L, 2]
            n_act = 0
            for i in range(n_inst):
                if timed and (tau < inst_f[i, 25] or tau >= inst_f[i, 26]):
                    continue
                if m[inst_int[i, 0]] >= 1.0:
                    continue
                # the link's sphere against the table's box, in the table's frame
                lr = link_r[L] + margin + ttol[inst_int[i, 1]]
                x, y, z, lb = _to_table(inst_int, inst_f, c, half, off, rej_R, rej_f, i, lx, ly, lz, lr)
                if lb == np.inf:
                    continue
                lever = math.sqrt(x * x + y * y + z * z) + link_r[L]
                if lb - lr > rej_a[i] + rej_k[i] * lever:
                    continue
                active[n_act] = i
                n_act += 1
            if n_act == 0:
                continue
            for k in range(link_ptr[L], link_ptr[L + 1]):
                px = t[0, j, 0] + R[0, j, 0, 0] * offsets[k, 0] + R[0, j, 0, 1] * offsets[k, 1] + R[0, j, 0, 2] * offsets[k, 2]
                py = t[0, j, 1] + R[0, j, 1, 0] * offsets[k, 0] + R[0, j, 1, 1] * offsets[k, 1] + R[0, j, 1, 2] * offsets[k, 2]
                pz = t[0, j, 2] + R[0, j, 2, 0] * offsets[k, 0] + R[0, j, 2, 1] * offsets[k, 1] + R[0, j, 2, 2] * offsets[k, 2]
                reach = radii[k] + margin
                hit = False
                for a_ in range(n_act):
                    i = active[a_]
                    g = inst_int[i, 0]
                    if m[g] >= 1.0:
                        continue
                    T = inst_int[i, 1]
                    rr = reach + ttol[T]                      # the ball's reach with this table's tolerance
                    x, y, z, lb = _to_table(inst_int, inst_f, c, half, off, rej_R, rej_f, i, px, py, pz, rr)
                    if lb == np.inf:
                        continue
                    certain = inst_int[i, 2] == 1
                    if certain:
                        if lb > rr:
                            continue
                        if _sdf_at(vals, ptr, lo, shape, h, c, half, off, T, x, y, z, grad, False) <= rr:
                            m[g] = 1.0
                            c_acc[i] = 1.0
                            hit = True
                        continue
                    # rejection against the largest spread the instance can give: sigma <= sp + sy |x|
                    # (position: root of the covariance's trace and the floor; yaw: its lever arm)
                    lever = math.sqrt(x * x + y * y + z * z)
                    if lb - rr > rej_a[i] + rej_k[i] * lever:
                        continue
                    d = _sdf_at(vals, ptr, lo, shape, h, c, half, off, T, x, y, z, grad, True)
                    if rr - d < -(rej_a[i] + rej_k[i] * lever):
                        continue                     # beyond z_skip sigma of the largest spread
                    gn = math.sqrt(grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2])
                    var = SIGMA_FLOOR * SIGMA_FLOOR
                    gx, gy, gz, rot = 0.0, 0.0, 0.0, 0.0
                    if gn > 1e-9:
                        gx, gy, gz = grad[0] / gn, grad[1] / gn, grad[2] / gn
                        var += (gx * (inst_f[i, 12] * gx + inst_f[i, 13] * gy + inst_f[i, 14] * gz)
                                + gy * (inst_f[i, 15] * gx + inst_f[i, 16] * gy + inst_f[i, 17] * gz)
                                + gz * (inst_f[i, 18] * gx + inst_f[i, 19] * gy + inst_f[i, 20] * gz))
                        ax, ay, az = inst_f[i, 21], inst_f[i, 22], inst_f[i, 23]
                        rot = gx * (ay * z - az * y) + gy * (az * x - ax * z) + gz * (ax * y - ay * x)
                        var += inst_f[i, 24] * rot * rot
                    sd = math.sqrt(var)
                    zz = (rr - d) / sd
                    if zz < -z_skip:
                        continue
                    p = 0.5 * math.erfc(-zz * 0.7071067811865476)                       # (i)
                    if union:                                                         # (ii)
                        joint = 0.0               # the largest P(A_b and A_parent) over the parents
                        if c_s[i, 0] > 0.0:       # the previous ball and the likeliest so far
                            for e in range(2):
                                if e == 1 and c_z[i, 1] == c_z[i, 0] and c_s[i, 1] == c_s[i, 0]:
                                    break                  # the previous ball is the likeliest
                                joint = max(joint, _pair_joint(inst_f, i, zz, sd, gx, gy, gz, rot,
                                                               c_z[i, e], c_s[i, e], c_h[i, e]))
                        if path and b_s[i, k] > 0.0:                                    # this ball, last time
                            joint = max(joint, _pair_joint(inst_f, i, zz, sd, gx, gy, gz, rot,
                                                           b_z[i, k], b_s[i, k], b_h[i, k]))
                        c_acc[i] += max(0.0, p - joint)                   # P(A_b \ A_parent)
                        for e in range(2):
                            if e == 0 or c_s[i, 1] == 0.0 or zz > c_z[i, 1]:
                                c_z[i, e], c_s[i, e] = zz, sd
                                c_h[i, e, 0], c_h[i, e, 1], c_h[i, e, 2], c_h[i, e, 3] = gx, gy, gz, rot
                        if path:
                            b_z[i, k], b_s[i, k] = zz, sd
                            b_h[i, k, 0], b_h[i, k, 1], b_h[i, k, 2], b_h[i, k, 3] = gx, gy, gz, rot
                        p = min(1.0, c_acc[i])
                    if p > m[g]:
                        m[g] = p                                                      # (ii)
                        hit = True
                if hit:
                    free = 1.0
                    for g in range(n_groups):
                        free *= 1.0 - m[g]
                    prob = 1.0 - free                                                 # (iii)
                    if prob > stop_above:
                        done = True
                        break
            if done:
                break
        out[s] = prob
    for i in range(n_inst):
        acc_out[i] = c_acc[i]
    return out


def _pair_joint(inst_f, i, z1, s1, gx, gy, gz, rot, z2, s2, h2):
    """P(A_1 and A_2) of two linearised ball events of instance ``i`` (eq. i: ``z``, sigma, unit
    gradient and yaw lever of each): the bivariate normal of their distances, correlation
    ``h_1^T Sigma h_2 / (s_1 s_2)`` (the sigma floor left out of the numerator: a smaller correlation,
    a smaller joint, a larger rise -- the safe side)."""
    qx, qy, qz = h2[0], h2[1], h2[2]
    cv = (gx * (inst_f[i, 12] * qx + inst_f[i, 13] * qy + inst_f[i, 14] * qz)
          + gy * (inst_f[i, 15] * qx + inst_f[i, 16] * qy + inst_f[i, 17] * qz)
          + gz * (inst_f[i, 18] * qx + inst_f[i, 19] * qy + inst_f[i, 20] * qz)
          + inst_f[i, 24] * rot * h2[3])
    rho = min(1.0, max(-1.0, cv / (s1 * s2)))
    return bvn_upper(-z1, -z2, rho)


joint_transforms = kinematics.joint_transforms
if _nb is not None:
    _sdf_at = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_sdf_at)
    _box_sdf = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_box_sdf)
    _box_lower_bound = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_box_lower_bound)
    _to_table = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_to_table)
    _phid = _nb.njit(fastmath=True, cache=True, nogil=True)(_phid)
    bvn_upper = _nb.njit(fastmath=True, cache=True, nogil=True)(bvn_upper)
    _pair_joint = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_pair_joint)
    field_probability = _nb.njit(fastmath=True, cache=True, nogil=True)(field_probability)


# ---------------------------------------------------------------------------- the model

@dataclass(frozen=True)
class Instance:
    """One obstacle at one predicted time: ``pose`` (4x4 world), ``cov`` (4x4 over x, y, z, yaw, or
    None when known), valid for query times in ``[t0, t1)``."""

    obstacle: int
    pose: np.ndarray
    cov: np.ndarray | None
    t0: float = -np.inf
    t1: float = np.inf


class TrackedDistanceModel:
    """Collision probabilities of a ball-covered arm among static and tracked moving obstacles.

    ``obstacles``: the scene's obstacles; those with ``moving`` False form the static map (one
    world-frame table at their fixed poses); every moving obstacle gets a table in its own frame.
    ``cover``: ``(joints, offsets, radii)`` of the arm's balls (default: the workspace model's
    :func:`~fastron_ompl.models.workspace.ball_chain` at ``ball_spacing``). ``margin``: safety margin (m),
    the scene's ``label_margin`` in the loop. ``spacing``: the moving obstacles' table grid (m); the
    static map's is twice as coarse.

    :meth:`at` returns an immutable :class:`PosedDistanceModel` for a list of :class:`Instance` (the
    replanning loop publishes one per cycle); building it costs a few small matrix products.
    """

    def __init__(self, robot, obstacles, cover=None, margin: float = 0.0, spacing: float = 0.01,
                 ball_spacing: float = 0.02, tolerance: float | None = None):
        from fastron_ompl.geometry.balls import ball_chain, reach_box

        if not (np.isfinite(margin) and margin >= 0):
            raise InputError(f"margin: expected a distance >= 0 in metres, got {margin!r}")
        if not (np.isfinite(spacing) and 1e-3 <= spacing <= 0.1):
            raise InputError(f"spacing: expected a grid spacing in [0.001, 0.1] m, got {spacing!r}")
        self.robot = robot
        self.obstacles = list(obstacles)
        joints, offsets, radii = cover if cover is not None else ball_chain(robot, ball_spacing)
        self.ball_joints = np.ascontiguousarray(joints, dtype=np.int64)
        self.ball_offsets = np.ascontiguousarray(offsets, dtype=np.float64).reshape(-1, 3)
        self.ball_radii = np.ascontiguousarray(radii, dtype=np.float64)
        if len(self.ball_radii) == 0:
            raise InputError("robot: no moving collision primitive to cover with balls")
        order = np.argsort(self.ball_joints, kind="stable")      # balls grouped by link
        self.ball_joints, self.ball_offsets, self.ball_radii = (
            self.ball_joints[order], self.ball_offsets[order], self.ball_radii[order])
        starts = np.flatnonzero(np.r_[True, np.diff(self.ball_joints) != 0])
        self._link_ptr = np.r_[starts, len(self.ball_joints)].astype(np.int64)
        lc, lr = [], []
        for a, b in zip(self._link_ptr[:-1], self._link_ptr[1:]):
            cen = 0.5 * (self.ball_offsets[a:b].min(axis=0) + self.ball_offsets[a:b].max(axis=0))
            lc.append(cen)
            lr.append(float(np.max(np.linalg.norm(self.ball_offsets[a:b] - cen, axis=1) + self.ball_radii[a:b])))
        self._link_c, self._link_r = np.array(lc).reshape(-1, 3), np.array(lr)
        r_min, r_max = float(self.ball_radii.min()), float(self.ball_radii.max())
        # the static map's table covers the robot's whole reach: twice as coarse (8x fewer nodes)
        self.spacing, self.static_spacing = float(spacing), 2.0 * float(spacing)
        h = self.static_spacing

        def tol(spacing):   # the interpolation error bound of a table (module notes), unless given
            return float(spacing ** 2 / (8 * r_min) + 5e-4) if tolerance is None else float(tolerance)

        self.tolerance = tol(h)                       # the largest (the static map's)
        self.margin = float(margin)
        reach = r_max + self.margin + self.tolerance + 2 * h
        static = [(k, o) for k, o in enumerate(self.obstacles) if not o.moving]
        boxes = [reach_box(robot, int(j), o) for j, o in zip(self.ball_joints, self.ball_offsets)]
        lo = np.min([b[0] for b in boxes], axis=0) - reach
        hi = np.max([b[1] for b in boxes], axis=0) + reach
        tables: list[DistanceTable] = []
        self.table_of: dict[int, int] = {}      # moving obstacle -> its table
        st = union_table([o for _, o in static], [o.pose0 for _, o in static], lo, hi, reach, self.static_spacing)
        self.static_table = None
        if st is not None:
            self.static_table = len(tables)
            tables.append(st)
        for k, o in enumerate(self.obstacles):
            if o.moving:
                self.table_of[k] = len(tables)
                tables.append(obstacle_table(o.shape, o.dims, reach, spacing))
        self.tables = tables
        self._vals = np.concatenate([tb.values for tb in tables]) if tables else np.zeros(1, np.float32)
        self._ptr = np.cumsum([0] + [tb.values.size for tb in tables]).astype(np.int64)
        self._lo = np.array([tb.lo for tb in tables]).reshape(-1, 3)
        self._shape = np.array([tb.shape for tb in tables], dtype=np.int64).reshape(-1, 3)
        self._h = np.array([tb.h for tb in tables], dtype=np.float64)
        self._c = np.array([tb.centre for tb in tables]).reshape(-1, 3)
        self._half = np.array([tb.half for tb in tables]).reshape(-1, 3)
        self._off = np.array([tb.offset for tb in tables], dtype=np.float64)
        self._tol = np.array([tol(tb.h) for tb in tables], dtype=np.float64)

    @property
    def moving(self) -> list[int]:
        """Indices of the moving obstacles (the ones :meth:`at` needs instances for)."""
        return sorted(self.table_of)

    def at(self, instances, t: float = 0.0) -> PosedDistanceModel:
        """The model with the moving obstacles at ``instances`` (any number per obstacle; an
        obstacle without one is left out: the caller decides what an unseen obstacle means)."""
        rows: list[tuple[int, int, np.ndarray, np.ndarray | None, float, float]] = []
        if self.static_table is not None:
            rows.append((0, self.static_table, np.eye(4), None, -np.inf, np.inf))
        group = {k: g + 1 for g, k in enumerate(self.moving)}
        for ins in instances:
            if ins.obstacle not in self.table_of:
                raise InputError(f"instances: obstacle {ins.obstacle} is not a moving obstacle of this model")
            T = np.asarray(ins.pose, dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise InputError(f"instances[{ins.obstacle}].pose: expected a finite 4x4 pose")
            C = None if ins.cov is None else np.asarray(ins.cov, dtype=float)
            if C is not None and (C.shape != (4, 4) or not np.all(np.isfinite(C))):
                raise InputError(f"instances[{ins.obstacle}].cov: expected a finite 4x4 covariance of x, y, z, yaw")
            rows.append((group[ins.obstacle], self.table_of[ins.obstacle], T, C, float(ins.t0), float(ins.t1)))
        n = len(rows)
        I = np.zeros((n, 3), np.int64)
        F = np.zeros((n, 36))
        for i, (g, tb, T, C, t0, t1) in enumerate(rows):
            Rt = T[:3, :3].T                          # world -> obstacle frame
            I[i] = (g, tb, 1 if C is None else 0)
            F[i, 0:9], F[i, 9:12], F[i, 21:24] = Rt.reshape(-1), T[:3, 3], Rt[:, 2]
            trace = 0.0
            if C is not None:
                S = Rt @ C[:3, :3] @ Rt.T
                F[i, 12:21] = (0.5 * (S + S.T)).reshape(-1)
                F[i, 24] = max(float(C[3, 3]), 0.0)
                trace = float(np.trace(S))
            F[i, 25], F[i, 26] = t0, t1
            # spreads for the kernel's rejection tests: sigma <= sp + sy |x| for a ball at x (the
            # root of the position covariance's trace and the floor, the yaw's standard deviation
            # times its lever arm), a ball at distance b from the box centre has lever arm <= b + |c|
            tab = self.tables[tb]
            F[i, 27] = np.sqrt(max(trace, 0.0) + SIGMA_FLOOR ** 2)
            F[i, 34] = np.sqrt(F[i, 24])
            F[i, 29:32] = T[:3, :3] @ tab.centre + T[:3, 3]
            F[i, 32] = float(np.linalg.norm(tab.half)) + tab.offset
            F[i, 35] = float(np.linalg.norm(T[:3, :3] @ tab.centre))
        return PosedDistanceModel(self, I, F, 1 + len(self.moving), float(t))

    def exact_at(self, poses, t: float = 0.0) -> PosedDistanceModel:
        """Every moving obstacle at the given pose (list over all obstacles), known exactly."""
        return self.at([Instance(k, poses[k], None) for k in self.moving], t)


class PosedDistanceModel:
    """An immutable snapshot of :class:`TrackedDistanceModel` at given obstacle instances; the OMPL
    adapters' protocol (``collision_probability``) plus ``probability_at`` for space-time checks."""

    def __init__(self, base: TrackedDistanceModel, inst_int: np.ndarray, inst_f: np.ndarray, n_groups: int,
                 t: float):
        self.base, self._int, self._f, self._n_groups, self.t = base, inst_int, inst_f, n_groups, t
        self.robot = base.robot
        b = base
        self._args = (*self.robot._fk_arrays, b.ball_joints, b.ball_offsets, b.ball_radii, b._link_ptr, b._link_c,
                      b._link_r, inst_int, inst_f,
                      b._vals, b._ptr, b._lo, b._shape, b._h, b._c, b._half, b._off, b._tol, b.margin,
                      n_groups)

    @property
    def n_instances(self) -> int:
        return len(self._int)

    def current(self) -> PosedDistanceModel | None:
        """The instances of the earliest time window alone (None if there is no later one)."""
        first = self._f[:, 25] == -np.inf
        if first.all():
            return None
        return PosedDistanceModel(self.base, self._int[first], self._f[first], self._n_groups, self.t)

    def parts(self) -> list:
        """``[(group, model, windows)]`` per obstacle group present (0: the static map, then one per
        moving obstacle): the snapshot with that group's instances alone and their time windows
        ``(n, 2)`` (``t0, t1``) -- for per-obstacle path-risk bounds (:mod:`fastron_ompl.path_risk`)."""
        out = []
        for g in np.unique(self._int[:, 0]):
            rows = np.flatnonzero(self._int[:, 0] == g)
            out.append((int(g), PosedDistanceModel(self.base, self._int[rows], self._f[rows], self._n_groups, self.t),
                        self._f[rows][:, 25:27].copy()))
        return out

    def _run(self, Q, times, stop_above, z_skip=SKIP_SIGMAS, checked=False, union=True) -> np.ndarray:
        if not checked:
            Q = np.ascontiguousarray(self.robot.check_q(Q, "Q", check_limits=False), dtype=np.float64)
        out = np.empty(len(Q))
        # (ignore: mypy lets an unpacked tuple of unknown length fill every parameter)
        field_probability(Q, *self._args, times is not None, _NO_TIMES if times is None else times,  # type: ignore[call-arg]
                          float(stop_above), float(z_skip), union, False, np.empty(len(self._int)), out)
        return out

    def collision_probability(self, Q) -> np.ndarray:
        """P(collision) (N,), the maximum over every instance's time (eqs. i-iii)."""
        return self._run(Q, None, np.inf)

    def probability_at(self, Q, times) -> np.ndarray:
        """P(collision) of ``Q[s]`` at ``times[s]``: the instances whose window holds that time."""
        Q = self.robot.check_q(Q, "Q", check_limits=False)
        times = np.ascontiguousarray(np.broadcast_to(np.asarray(times, dtype=float), (len(Q),)))
        if not np.all(np.isfinite(times)):
            raise InputError("times: expected finite query times")
        return self._run(Q, times, np.inf)

    def path_chain(self, Q, times=None) -> tuple[np.ndarray, np.ndarray]:
        """``(group, bound)`` per instance: an upper bound on P(some state of the path ``Q`` (N, nq)
        collides with the instance's obstacle while the instance judges it) -- eq. (ii)'s chain run
        over every (state, ball) pair of the instance in path order (``times`` (N,): each state
        judged by the instances whose window holds its time; None: by every instance), each
        ball's parents the previous pair, the likeliest so far and the same ball at its last state.
        One pose error per instance moves all of them, so no assumption about how the states' events
        nest is needed (:mod:`fastron_ompl.path_risk`)."""
        Q = np.ascontiguousarray(self.robot.check_q(Q, "Q", check_limits=False), dtype=np.float64)
        timed = times is not None
        if timed:
            times = np.ascontiguousarray(np.broadcast_to(np.asarray(times, dtype=float), (len(Q),)))
            if not np.all(np.isfinite(times)):
                raise InputError("times: expected finite query times")
        acc = np.zeros(len(self._int))
        # (ignore: mypy lets an unpacked tuple of unknown length fill every parameter)
        field_probability(Q, *self._args, timed, times if timed else _NO_TIMES,  # type: ignore[call-arg]
                          np.inf, SKIP_SIGMAS, True, True, acc, np.empty(len(Q)))
        return self._int[:, 0].copy(), np.minimum(acc, 1.0)

    def exceeds(self, Q, p_max: float) -> np.ndarray:
        """Boolean (N,): P(collision) above ``p_max``: the OMPL adapters' validity decision.

        Decided in up to three passes, each on the rows the one before left open:

        1. the largest ball alone (a lower bound of eq. (ii)'s chain), skipping every ball-instance
           pair below ``p_drop = p_max / (2 K)`` (``K`` moving obstacles; ``z < Phi^-1(p_drop)``, a
           much smaller shell than the full answer's 4.5 sigma), a row stopped once above ``p_max``:
           above there, above in the full answer -- **exceeds**;
        2. the chain over the pairs with ``z >= -z_t``, ``z_t^2`` the chi-square (4 dof) quantile
           of ``tau = p_max / (2 K)``: every skipped ball's event lies in ``|w| > z_t`` of its
           instance's whitened pose error ``w``, so per obstacle their union is below ``tau`` and
           ``P <= P_chain + K tau`` (``prod (a_k - tau) >= prod a_k - K tau``); at most ``p_max``
           there -- **within**;
        3. the full answer, ``collision_probability(Q) > p_max``.

        So a row decided "within" in pass 2 has an upper bound at most ``p_max`` -- the true
        probability under the model is -- while its full chain (another upper bound, over more
        balls) can in rare cases exceed ``p_max`` (measured: none in 20 000 configurations of
        ``panda_moving``; a test holds it to 1 %)."""
        from scipy.special import chdtri

        Q = np.ascontiguousarray(self.robot.check_q(Q, "Q", check_limits=False), dtype=np.float64)
        p_max = float(p_max)
        K = max(1, self._n_groups - 1)
        p_drop = p_max / (2 * K)
        if p_drop <= 0:
            return self._run(Q, None, p_max, checked=True) > p_max
        z = min(SKIP_SIGMAS, -float(ndtri(p_drop)))
        out = self._run(Q, None, p_max, z, checked=True, union=False) > p_max
        rest = np.flatnonzero(~out)
        z_t = math.sqrt(float(chdtri(4, p_drop)))
        if rest.size and z_t < SKIP_SIGMAS:
            within = self._run(Q[rest], None, p_max - K * p_drop, z_t, checked=True) + K * p_drop <= p_max
            rest = rest[~within]
        if rest.size:
            out[rest] = self._run(Q[rest], None, p_max, checked=True) > p_max
        return out

    def collides(self, Q) -> np.ndarray:
        return self.exceeds(Q, 0.5)

    def predict_proba(self, Q) -> np.ndarray:
        p = self.collision_probability(Q)
        return np.stack([1.0 - p, p], axis=1)
