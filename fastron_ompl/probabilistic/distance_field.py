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
RISE_EPS = 1e-13      # a chain term known to be below this is bounded by it, not computed (_pair_joint)
EXCEEDS_SLACK = 1e-9  # exceeds accepts a row when its bound is this far below p_max (the sums' rounding)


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


def _lever2(inst_f, i, x, y, z):
    """``|a x p|^2`` for the table-frame point ``p`` (``a``: the world z axis in instance ``i``'s
    table frame): ``|a x p|`` bounds the yaw lever ``g . (a x p)`` of eq. (i) for any unit ``g``."""
    ax, ay, az = inst_f[i, 21], inst_f[i, 22], inst_f[i, 23]
    ux, uy, uz = ay * z - az * y, az * x - ax * z, ax * y - ay * x
    return ux * ux + uy * uy + uz * uz


def _shells(inst_int, inst_f, z_skip, rej_a, rej_k, rej_R, rej_f):
    """The rejection tests of one call: a ball-instance pair skipped by them has ``z < -z_skip``
    (``sigma^2 <= sp^2 + sy^2 |a x p|^2``: the position spread ``sp`` and the yaw's standard deviation
    ``sy``, the yaw's lever bounded by ``|a x p|``; ``rej_a = z_skip sp``, ``rej_k = z_skip sy``;
    a world sphere around the instance's box, from the looser ``sigma <= sp + sy |p|``)."""
    for i in range(inst_int.shape[0]):
        rho = inst_f[i, 32]
        rej_R[i] = rho
        rej_a[i], rej_k[i], rej_f[i] = 0.0, 0.0, 1.0
        if inst_int[i, 2] == 0:
            rej_a[i] = z_skip * inst_f[i, 27]
            rej_k[i] = z_skip * inst_f[i, 34]
            if rej_k[i] < 0.9:
                rej_R[i] = (rho + rej_a[i] + rej_k[i] * inst_f[i, 35]) / (1.0 - rej_k[i])
                rej_f[i] = 1.0 / (1.0 - rej_k[i])
            else:                             # a yaw this uncertain: every ball may matter
                rej_R[i] = 1e9


def _longest_link(link_ptr):
    most = 1
    for L in range(link_ptr.shape[0] - 1):
        most = max(most, link_ptr[L + 1] - link_ptr[L])
    return most


def _combine(m):
    """Eq. (iii): ``1 - prod_g (1 - m_g)`` over independent obstacle groups."""
    free = 1.0
    for g in range(m.shape[0]):
        free *= 1.0 - m[g]
    return 1.0 - free


def _state_pairs(R, t, joints, offsets, radii, link_ptr, link_c, link_r, inst_int, inst_f, vals, ptr, lo, shape, h,
                 c, half, off, ttol, margin, timed, tau, z_skip, rej_a, rej_k, rej_R, rej_f, stop_above, m, bw,
                 grad, pi, pk, pz, ps, ph, pp):
    """Eq. (i) for every ball-instance pair of one configuration (FK in ``R, t``) with ``z >= -z_skip``:
    instance ``pi``, ball ``pk``, ``z``, sigma, unit gradient and yaw lever ``ph``, probability ``pp``;
    a certain instance's hit is a pair with sigma 0 and probability 1. Per link, instance by
    instance, so each instance's pairs come in ball order (the chain's order; the chain is per
    instance). ``m``: per group the largest ball (a lower bound of eq. (ii)); a group at 1 is
    skipped from then on. Returns ``(n, above)``: the pairs, and whether eq. (iii) over ``m``
    passed ``stop_above`` (the enumeration stops there). ``bw``: scratch for a link's ball centres."""
    for g in range(m.shape[0]):
        m[g] = 0.0
    n_inst = inst_int.shape[0]
    n = 0
    for L in range(link_ptr.shape[0] - 1):
        j = joints[link_ptr[L]]
        lx = t[0, j, 0] + R[0, j, 0, 0] * link_c[L, 0] + R[0, j, 0, 1] * link_c[L, 1] + R[0, j, 0, 2] * link_c[L, 2]
        ly = t[0, j, 1] + R[0, j, 1, 0] * link_c[L, 0] + R[0, j, 1, 1] * link_c[L, 1] + R[0, j, 1, 2] * link_c[L, 2]
        lz = t[0, j, 2] + R[0, j, 2, 0] * link_c[L, 0] + R[0, j, 2, 1] * link_c[L, 1] + R[0, j, 2, 2] * link_c[L, 2]
        k0, k1 = link_ptr[L], link_ptr[L + 1]
        world = False                     # the link's ball centres, computed once a test needs them
        for i in range(n_inst):
            if timed and (tau < inst_f[i, 25] or tau >= inst_f[i, 26]):
                continue
            g = inst_int[i, 0]
            if m[g] >= 1.0:
                continue
            T = inst_int[i, 1]
            # the link's sphere against the table's box, in the table's frame
            lr = link_r[L] + margin + ttol[T]
            x, y, z, lb = _to_table(inst_int, inst_f, c, half, off, rej_R, rej_f, i, lx, ly, lz, lr)
            if lb == np.inf:
                continue
            lever = rej_k[i] * (math.sqrt(_lever2(inst_f, i, x, y, z)) + link_r[L])
            if lb - lr > math.sqrt(rej_a[i] * rej_a[i] + lever * lever):
                continue
            if not world:
                for k in range(k0, k1):
                    for d_ in range(3):
                        bw[k - k0, d_] = (t[0, j, d_] + R[0, j, d_, 0] * offsets[k, 0] + R[0, j, d_, 1] * offsets[k, 1]
                                          + R[0, j, d_, 2] * offsets[k, 2])
                world = True
            certain = inst_int[i, 2] == 1
            sa2, sk2 = rej_a[i] * rej_a[i], rej_k[i] * rej_k[i]
            hit = False
            for k in range(k0, k1):
                if m[g] >= 1.0:
                    break
                rr = radii[k] + margin + ttol[T]          # the ball's reach with this table's tolerance
                x, y, z, lb = _to_table(inst_int, inst_f, c, half, off, rej_R, rej_f, i,
                                        bw[k - k0, 0], bw[k - k0, 1], bw[k - k0, 2], rr)
                if lb == np.inf:
                    continue
                if certain:                                # a hit or nothing
                    if lb > rr:
                        continue
                    if _sdf_at(vals, ptr, lo, shape, h, c, half, off, T, x, y, z, grad, False) <= rr:
                        pi[n], pk[n], pz[n], ps[n], pp[n] = i, k, np.inf, 0.0, 1.0
                        n += 1
                        m[g] = 1.0
                        hit = True
                    continue
                # rejection against the largest spread the instance can give this ball (squared:
                # sigma^2 <= sp^2 + sy^2 |a x p|^2, times z_skip^2)
                bound2 = sa2 + sk2 * _lever2(inst_f, i, x, y, z)
                gap = lb - rr
                if gap > 0.0 and gap * gap > bound2:
                    continue
                d = _sdf_at(vals, ptr, lo, shape, h, c, half, off, T, x, y, z, grad, True)
                gap = d - rr
                if gap > 0.0 and gap * gap > bound2:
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
                p = 0.5 * math.erfc(-zz * 0.7071067811865476)                           # (i)
                pi[n], pk[n], pz[n], ps[n], pp[n] = i, k, zz, sd, p
                ph[n, 0], ph[n, 1], ph[n, 2], ph[n, 3] = gx, gy, gz, rot
                n += 1
                if p > m[g]:
                    m[g] = p
                    hit = True
            if hit and _combine(m) > stop_above:
                return n, True
    return n, False


def _chain(n, pi, pk, pz, ps, ph, pp, inst_int, inst_f, c_acc, c_z, c_s, c_h, c_q, path, b_z, b_s, b_h, lazy, par, sat):
    """Eq. (ii) over the pairs ``0..n-1`` in order, per instance: ``c_acc[i] += P(A_b \\ A_parent(b))``
    with the parent the earlier pair (of the previous one and the likeliest so far, and in path mode
    the same ball at its last state) with the larger joint probability. The chain's state (``c_z``,
    ``c_s``, ``c_h``, ``c_q``: the two candidates' z, sigma, gradient + lever, pair index; ``c_s = 0``:
    none yet) carries over between calls. ``lazy``: record each pair's two candidates in ``par``
    (pair indices, -1: none) instead of adding its term (:func:`field_exceeds` computes the terms
    that decide). Else an instance whose sum has reached 1 adds nothing more (its answer is
    ``min(1, sum)``), nor, outside path mode, any instance of its group once ``sat[group]`` is
    set (eq. iii is then 1)."""
    for q in range(n):
        i = pi[q]
        g = inst_int[i, 0]
        if not lazy and (c_acc[i] >= 1.0 or (not path and sat[g] > 0.0)):
            continue
        if ps[q] == 0.0:                    # a certain instance's hit
            c_acc[i] = 1.0
            sat[g] = 1.0
            continue
        zz, sd, p = pz[q], ps[q], pp[q]
        gx, gy, gz, rot = ph[q, 0], ph[q, 1], ph[q, 2], ph[q, 3]
        joint = 0.0                         # the largest P(A_b and A_parent) over the parents
        if lazy:
            par[q, 0], par[q, 1] = -1, -1
        if c_s[i, 0] > 0.0:                 # the previous pair and the likeliest so far
            for e in range(2):
                if e == 1 and c_z[i, 1] == c_z[i, 0] and c_s[i, 1] == c_s[i, 0]:
                    break                   # the previous pair is the likeliest
                if lazy:
                    par[q, e] = c_q[i, e]
                elif joint < p:             # (else the term is 0 whatever the other parent gives)
                    joint = max(joint, _pair_joint(inst_f, i, zz, sd, gx, gy, gz, rot, p, c_z[i, e], c_s[i, e], c_h[i, e]))
        k = pk[q]
        if path and b_s[i, k] > 0.0 and joint < p:                              # this ball, last time
            joint = max(joint, _pair_joint(inst_f, i, zz, sd, gx, gy, gz, rot, p, b_z[i, k], b_s[i, k], b_h[i, k]))
        if not lazy:
            c_acc[i] += max(0.0, p - joint)                                    # P(A_b \ A_parent)
            if c_acc[i] >= 1.0:
                sat[g] = 1.0
        for e in range(2):
            if e == 0 or c_s[i, 1] == 0.0 or zz > c_z[i, 1]:
                c_z[i, e], c_s[i, e], c_q[i, e] = zz, sd, q
                c_h[i, e, 0], c_h[i, e, 1], c_h[i, e, 2], c_h[i, e, 3] = gx, gy, gz, rot
        if path:
            b_z[i, k], b_s[i, k] = zz, sd
            b_h[i, k, 0], b_h[i, k, 1], b_h[i, k, 2], b_h[i, k, 3] = gx, gy, gz, rot


def field_probability(Q, parents, revolute, axes, M_R, M_t, idx_q, joints, offsets, radii,
                      link_ptr, link_c, link_r, inst_int, inst_f, vals, ptr, lo, shape, h, c, half, off, ttol, margin,
                      n_groups,
                      timed, times, stop_above, z_skip, union, path, acc_out, out):
    """``out[s]`` = P(configuration ``Q[s]`` collides), eqs. (i)-(iii) of the module notes, with FK
    fused in; ``union``: eq. (ii) as the chain bound over the balls (else the largest ball alone: a
    lower bound of it). Balls are grouped by link (``link_ptr``; they share ``joints``), each group
    inside the sphere ``link_c`` (link frame), ``link_r``: an instance far from a link's sphere skips
    its balls. ``timed``: judge row ``s`` at ``times[s]`` (else every instance: the maximum over the
    horizon); a row stops once its largest ball passes ``stop_above`` (its answer is then above it).
    ``path``: one chain per instance over every (state, ball) it judges, a ball's own last state a
    parent, its sums in ``acc_out`` (``out`` is then meaningless).

    Instance ``i``: ``inst_int[i] = (group, table, certain)``; ``inst_f[i]`` = world -> table
    rotation (9, row-major), origin (3), position covariance in the table frame (9), world z in the
    table frame (3), yaw variance, time window start and end (1 + 2), the position spread (the root
    of the covariance's largest eigenvalue and the floor), -, the box centre in the world (3), the box
    radius, -, the yaw's standard deviation and the lever of the box centre (see
    :meth:`TrackedDistanceModel.at`)."""
    nj = parents.shape[0]
    R = np.empty((1, nj, 3, 3))
    t = np.empty((1, nj, 3))
    grad = np.zeros(3)
    m = np.empty(n_groups)
    mu = np.empty(n_groups)
    sat = np.zeros(n_groups)
    n_inst = inst_int.shape[0]
    bw = np.empty((_longest_link(link_ptr), 3))
    n_max = radii.shape[0] * n_inst
    pi, pk = np.empty(n_max, np.int64), np.empty(n_max, np.int64)
    pz, ps, pp, ph = np.empty(n_max), np.empty(n_max), np.empty(n_max), np.empty((n_max, 4))
    par = np.empty((1, 2), np.int64)
    c_acc, c_z, c_s = np.zeros(n_inst), np.zeros((n_inst, 2)), np.zeros((n_inst, 2))   # c_s 0: none yet
    c_h, c_q = np.zeros((n_inst, 2, 4)), np.zeros((n_inst, 2), np.int64)
    nb = radii.shape[0] if path else 1
    b_z, b_s, b_h = np.zeros((n_inst, nb)), np.zeros((n_inst, nb)), np.zeros((n_inst, nb, 4))
    rej_a, rej_k, rej_R, rej_f = np.empty(n_inst), np.empty(n_inst), np.empty(n_inst), np.empty(n_inst)
    _shells(inst_int, inst_f, z_skip, rej_a, rej_k, rej_R, rej_f)
    for s in range(Q.shape[0]):
        joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
        if not path or s == 0:
            for i in range(n_inst):
                c_acc[i] = 0.0
                c_s[i, 0] = 0.0
                c_s[i, 1] = 0.0
        tau = times[s] if timed else 0.0
        n, _ = _state_pairs(R, t, joints, offsets, radii, link_ptr, link_c, link_r, inst_int, inst_f, vals, ptr, lo,
                            shape, h, c, half, off, ttol, margin, timed, tau, z_skip, rej_a,
                            rej_k, rej_R, rej_f, stop_above, m, bw, grad, pi, pk, pz, ps, ph, pp)
        if union:                                                                     # (ii)
            if not path or s == 0:
                for g in range(n_groups):
                    sat[g] = 0.0
            _chain(n, pi, pk, pz, ps, ph, pp, inst_int, inst_f, c_acc, c_z, c_s, c_h, c_q, path, b_z, b_s, b_h, False,
                   par, sat)
            for g in range(n_groups):
                mu[g] = m[g]
            for i in range(n_inst):
                mu[inst_int[i, 0]] = max(mu[inst_int[i, 0]], min(1.0, c_acc[i]))
            out[s] = _combine(mu)                                                     # (iii)
        else:
            out[s] = _combine(m)
    for i in range(n_inst):
        acc_out[i] = c_acc[i]
    return out


def field_exceeds(Q, parents, revolute, axes, M_R, M_t, idx_q, joints, offsets, radii,
                  link_ptr, link_c, link_r, inst_int, inst_f, vals, ptr, lo, shape, h, c, half, off, ttol, margin,
                  n_groups, p_max, slack, out, how):
    """``out[s]`` = eq. (iii) of :func:`field_probability`'s answer (union, over the horizon) above
    ``p_max``, decided with as little of eq. (ii) as the row needs. Per configuration:

    1. the pairs of :func:`_state_pairs`, stopped once the largest balls (a lower bound of the
       chain) pass ``p_max``: **above**;
    2. every pair's full probability in place of its chain term (``P(A_b \\ A_parent) <= P(A_b)``),
       an upper bound of the chain: at most ``p_max - slack`` (or 0): **within**;
    3. the chain's terms, largest pairs first: each replaces its probability in the upper bound and
       adds to a lower bound (the terms computed so far); the row is decided as soon as the upper
       bound is at most ``p_max - slack`` (within) or the lower one above ``p_max`` (above), and
       above when every term is in and the bound is still above ``p_max - slack``.

    So "within" implies the full answer is at most ``p_max`` (the ``slack`` covers the summation
    order), and "above" implies it is above ``p_max`` except in the band ``(p_max - slack, p_max]``,
    where the decision errs on the safe side. ``how[s]``: the step that decided (1, 2; 3 within, 4
    above)."""
    nj = parents.shape[0]
    R = np.empty((1, nj, 3, 3))
    t = np.empty((1, nj, 3))
    grad = np.zeros(3)
    m = np.empty(n_groups)
    mb = np.empty(n_groups)
    n_inst = inst_int.shape[0]
    bw = np.empty((_longest_link(link_ptr), 3))
    n_max = radii.shape[0] * n_inst
    pi, pk = np.empty(n_max, np.int64), np.empty(n_max, np.int64)
    pz, ps, pp, ph = np.empty(n_max), np.empty(n_max), np.empty(n_max), np.empty((n_max, 4))
    par = np.empty((n_max, 2), np.int64)
    c_acc, c_z, c_s = np.zeros(n_inst), np.zeros((n_inst, 2)), np.zeros((n_inst, 2))
    c_h, c_q = np.zeros((n_inst, 2, 4)), np.zeros((n_inst, 2), np.int64)
    b0 = np.zeros((n_inst, 1))
    b_h = np.zeros((n_inst, 1, 4))
    upper, lower = np.empty(n_inst), np.empty(n_inst)
    rej_a, rej_k, rej_R, rej_f = np.empty(n_inst), np.empty(n_inst), np.empty(n_inst), np.empty(n_inst)
    _shells(inst_int, inst_f, SKIP_SIGMAS, rej_a, rej_k, rej_R, rej_f)
    for s in range(Q.shape[0]):
        joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
        n, above = _state_pairs(R, t, joints, offsets, radii, link_ptr, link_c, link_r, inst_int, inst_f, vals, ptr,
                                lo, shape, h, c, half, off, ttol, margin, False, 0.0, SKIP_SIGMAS, rej_a, rej_k,
                                rej_R, rej_f, p_max, m, bw, grad, pi, pk, pz, ps, ph, pp)
        if above:                                                                     # 1.
            out[s], how[s] = True, 1
            continue
        for i in range(n_inst):
            upper[i], lower[i] = 0.0, 0.0
        for q in range(n):
            upper[pi[q]] += pp[q]
        pu = _group_bound(inst_int, upper, m, mb)
        if pu == 0.0 or pu <= p_max - slack:                                          # 2.
            out[s], how[s] = False, 2
            continue
        for i in range(n_inst):
            c_s[i, 0], c_s[i, 1] = 0.0, 0.0
        _chain(n, pi, pk, pz, ps, ph, pp, inst_int, inst_f, c_acc, c_z, c_s, c_h, c_q, False, b0, b0, b_h, True, par, mb)
        out[s], how[s] = True, 4
        for q in np.argsort(-pp[:n]):                                                 # 3.
            i, p = pi[q], pp[q]
            joint = 0.0
            for e in range(2):
                r = par[q, e]
                if r >= 0 and joint < p:
                    joint = max(joint, _pair_joint(inst_f, i, pz[q], ps[q], ph[q, 0], ph[q, 1], ph[q, 2], ph[q, 3],
                                                   p, pz[r], ps[r], ph[r]))
            term = max(0.0, p - joint)
            upper[i] -= p - term
            lower[i] += term
            if _group_bound(inst_int, upper, m, mb) <= p_max - slack:
                out[s], how[s] = False, 3
                break
            if _group_bound(inst_int, lower, m, mb) > p_max:
                break
    return out


def _group_bound(inst_int, acc, m, mb):
    """Eq. (iii) with each group's largest ``min(1, acc[i])`` over its instances (and ``m``, its
    largest ball)."""
    for g in range(m.shape[0]):
        mb[g] = m[g]
    for i in range(inst_int.shape[0]):
        g = inst_int[i, 0]
        mb[g] = max(mb[g], min(1.0, acc[i]))
    return _combine(mb)


def _pair_joint(inst_f, i, z1, s1, gx, gy, gz, rot, p1, z2, s2, h2):
    """P(A_1 and A_2) of two linearised ball events of instance ``i`` (eq. i: ``z``, sigma, unit
    gradient and yaw lever of each; ``p1 = Phi(z_1)``) as eq. (ii)'s chain uses it: the bivariate
    normal of their distances, correlation ``rho = h_1^T Sigma h_2 / (s_1 s_2)`` (the sigma floor
    left out of the numerator: a smaller correlation, a smaller joint, a larger rise -- the safe
    side) -- or, when the rise is certainly below ``RISE_EPS``, ``p1`` minus a bound of it and no
    bivariate normal: for ``rho >= 0``, with ``X = rho Y + sqrt(1 - rho^2) W``,
    ``P(A_1 \\ A_2) = P(X > h, Y <= k) <= Phi(-(h - rho k) / sqrt(1 - rho^2))`` (``h = -z_1``,
    ``k = -z_2``; nested, ``rho = 1``: 0 for ``h >= k``). Neighbouring balls on one face
    (``rho ~ 1``, the likelier parent) mostly end there; the chain is then larger by at most
    ``RISE_EPS`` per ball (the safe side)."""
    qx, qy, qz = h2[0], h2[1], h2[2]
    cv = (gx * (inst_f[i, 12] * qx + inst_f[i, 13] * qy + inst_f[i, 14] * qz)
          + gy * (inst_f[i, 15] * qx + inst_f[i, 16] * qy + inst_f[i, 17] * qz)
          + gz * (inst_f[i, 18] * qx + inst_f[i, 19] * qy + inst_f[i, 20] * qz)
          + inst_f[i, 24] * rot * h2[3])
    rho = min(1.0, max(-1.0, cv / (s1 * s2)))
    if rho >= 0.0:
        h, k = -z1, -z2
        if rho >= 1.0:
            rise = 0.0 if h >= k else 1.0
        else:
            rise = 0.5 * math.erfc((h - rho * k) / math.sqrt((1.0 - rho) * (1.0 + rho)) * 0.7071067811865476)
        if rise <= RISE_EPS:
            return max(0.0, p1 - rise)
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
    _lever2 = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_lever2)
    _shells = _nb.njit(fastmath=True, cache=True, nogil=True)(_shells)
    _longest_link = _nb.njit(cache=True, nogil=True, inline="always")(_longest_link)
    _combine = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_combine)
    _group_bound = _nb.njit(fastmath=True, cache=True, nogil=True)(_group_bound)
    _state_pairs = _nb.njit(fastmath=True, cache=True, nogil=True)(_state_pairs)
    _chain = _nb.njit(fastmath=True, cache=True, nogil=True)(_chain)
    field_probability = _nb.njit(fastmath=True, cache=True, nogil=True)(field_probability)
    field_exceeds = _nb.njit(fastmath=True, cache=True, nogil=True)(field_exceeds)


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
        I = np.array([(g, tb, 1 if C is None else 0) for g, tb, _, C, _, _ in rows], dtype=np.int64).reshape(n, 3)
        T = np.array([r[2] for r in rows]).reshape(n, 4, 4)
        C = np.array([np.zeros((4, 4)) if r[3] is None else r[3] for r in rows]).reshape(n, 4, 4)
        tb = I[:, 1]
        F = np.zeros((n, 36))
        Rt = T[:, :3, :3].transpose(0, 2, 1)              # world -> obstacle frame
        F[:, 0:9], F[:, 9:12], F[:, 21:24] = Rt.reshape(n, 9), T[:, :3, 3], Rt[:, :, 2]
        S = Rt @ C[:, :3, :3] @ T[:, :3, :3]               # the position covariance in the obstacle frame
        S = 0.5 * (S + S.transpose(0, 2, 1))
        F[:, 12:21] = S.reshape(n, 9)
        F[:, 24] = np.maximum(C[:, 3, 3], 0.0)
        F[:, 25], F[:, 26] = [r[4] for r in rows], [r[5] for r in rows]
        # spreads for the kernel's rejection tests: sigma^2 <= sp^2 + sy^2 |a x p|^2 for a ball at p
        # (sp^2: S's largest eigenvalue, at most its largest absolute row sum, plus the floor; sy: the
        # yaw's standard deviation), and sigma <= sp + sy |p|, a ball at distance b from the box
        # centre having |p| <= b + |c| (the world rejection sphere)
        F[:, 27] = np.sqrt(np.max(np.sum(np.abs(S), axis=2), axis=1) + SIGMA_FLOOR ** 2)
        F[:, 34] = np.sqrt(F[:, 24])
        centre = np.einsum("nij,nj->ni", T[:, :3, :3], self._c[tb])
        F[:, 29:32] = centre + T[:, :3, 3]
        F[:, 32] = np.linalg.norm(self._half[tb], axis=1) + self._off[tb]
        F[:, 35] = np.linalg.norm(centre, axis=1)
        return PosedDistanceModel(self, I, F, 1 + len(self.moving), float(t))

    def exact_at(self, poses, t: float = 0.0) -> PosedDistanceModel:
        """Every moving obstacle at the given pose (list over all obstacles), known exactly."""
        return self.at([Instance(k, poses[k], None) for k in self.moving], t)


def _query_times(times, n: int) -> np.ndarray:
    """``times`` broadcast to (n,) contiguous floats; one clear error for a non-finite one."""
    times = np.ascontiguousarray(np.broadcast_to(np.asarray(times, dtype=float), (n,)))
    if not np.all(np.isfinite(times)):
        raise InputError("times: expected finite query times")
    return times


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
        return self._run(Q, _query_times(times, len(Q)), np.inf)

    def largest_ball_probability(self, Q, times=None) -> np.ndarray:
        """A lower bound (N,) of :meth:`collision_probability` (with ``times``: of
        :meth:`probability_at`): the likeliest single ball, eq. (ii) without the union over the
        balls. Several times cheaper where many balls are uncertain: a key to rank candidates by,
        never a validity decision."""
        Q = np.ascontiguousarray(self.robot.check_q(Q, "Q", check_limits=False), dtype=np.float64)
        return self._run(Q, None if times is None else _query_times(times, len(Q)), np.inf, checked=True, union=False)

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
            times = _query_times(times, len(Q))
        acc = np.zeros(len(self._int))
        # (ignore: mypy lets an unpacked tuple of unknown length fill every parameter)
        field_probability(Q, *self._args, timed, times if timed else _NO_TIMES,  # type: ignore[call-arg]
                          np.inf, SKIP_SIGMAS, True, True, acc, np.empty(len(Q)))
        return self._int[:, 0].copy(), np.minimum(acc, 1.0)

    def exceeds(self, Q, p_max: float) -> np.ndarray:
        """Boolean (N,): ``collision_probability(Q) > p_max``, the OMPL adapters' validity decision,
        in one compiled call that computes as little of eq. (ii) as each row needs
        (:func:`field_exceeds`): the largest balls reject, every ball's probability summed (an upper
        bound of the chain) accepts, the chain's largest terms decide the rest. Never "within" where
        the full answer is above ``p_max``; "above" where it is within only in
        ``(p_max - EXCEEDS_SLACK, p_max]`` (rounding of the sums' order)."""
        return self.exceeds_steps(Q, p_max)[0]

    def exceeds_steps(self, Q, p_max: float) -> tuple[np.ndarray, np.ndarray]:
        """``(exceeds, step)``: :meth:`exceeds` and, per row, the step of :func:`field_exceeds` that
        decided it (1: the largest balls, above; 2: the sum, within; 3 / 4: the chain, within /
        above; 0: ``p_max = 1``, nothing is above)."""
        Q = np.ascontiguousarray(self.robot.check_q(Q, "Q", check_limits=False), dtype=np.float64)
        p_max = float(p_max)
        if not 0.0 <= p_max <= 1.0:
            raise InputError(f"p_max: expected a probability in [0, 1], got {p_max!r}")
        out, how = np.zeros(len(Q), dtype=np.bool_), np.zeros(len(Q), dtype=np.int8)
        if p_max < 1.0 and len(Q):
            # (ignore: mypy lets an unpacked tuple of unknown length fill every parameter)
            field_exceeds(Q, *self._args, p_max, EXCEEDS_SLACK, out, how)  # type: ignore[call-arg]
        return out, how

    def collides(self, Q) -> np.ndarray:
        return self.exceeds(Q, 0.5)

    def predict_proba(self, Q) -> np.ndarray:
        p = self.collision_probability(Q)
        return np.stack([1.0 - p, p], axis=1)
