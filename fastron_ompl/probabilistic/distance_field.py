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
step kernel. Per obstacle the balls' events are strongly correlated (one pose moves them all), so
the obstacle's probability is the largest ball's (ii); obstacles are tracked independently (one UKF
each), so ``P(q collides) = 1 - prod_k (1 - P_k(q))`` (iii). Over a prediction horizon each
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

from fastron_ompl.geometry import kinematics
from fastron_ompl.geometry.collision import half_extents
from fastron_ompl.errors import InputError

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
                      timed, times, stop_above, z_skip, out):
    """``out[s]`` = P(configuration ``Q[s]`` collides), eqs. (i)-(iii) of the module notes, with FK
    fused in. Balls are grouped by link (``link_ptr``; they share ``joints``), each group inside the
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
                    if gn > 1e-9:
                        gx, gy, gz = grad[0] / gn, grad[1] / gn, grad[2] / gn
                        var += (gx * (inst_f[i, 12] * gx + inst_f[i, 13] * gy + inst_f[i, 14] * gz)
                                + gy * (inst_f[i, 15] * gx + inst_f[i, 16] * gy + inst_f[i, 17] * gz)
                                + gz * (inst_f[i, 18] * gx + inst_f[i, 19] * gy + inst_f[i, 20] * gz))
                        ax, ay, az = inst_f[i, 21], inst_f[i, 22], inst_f[i, 23]
                        rot = gx * (ay * z - az * y) + gy * (az * x - ax * z) + gz * (ax * y - ay * x)
                        var += inst_f[i, 24] * rot * rot
                    zz = (rr - d) / math.sqrt(var)
                    if zz < -z_skip:
                        continue
                    p = 0.5 * math.erfc(-zz * 0.7071067811865476)                       # (i)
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
    return out


joint_transforms = kinematics.joint_transforms
if _nb is not None:
    _sdf_at = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_sdf_at)
    _box_sdf = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_box_sdf)
    _box_lower_bound = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_box_lower_bound)
    _to_table = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_to_table)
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

    def at(self, instances, t: float = 0.0) -> "PosedDistanceModel":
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

    def exact_at(self, poses, t: float = 0.0) -> "PosedDistanceModel":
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

    def current(self) -> "PosedDistanceModel | None":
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

    def _run(self, Q, times, stop_above, z_skip=SKIP_SIGMAS, checked=False) -> np.ndarray:
        if not checked:
            Q = np.ascontiguousarray(self.robot.check_q(Q, "Q", check_limits=False), dtype=np.float64)
        out = np.empty(len(Q))
        # (ignore: mypy lets an unpacked tuple of unknown length fill every parameter)
        field_probability(Q, *self._args, times is not None, _NO_TIMES if times is None else times,  # type: ignore[call-arg]
                          float(stop_above), float(z_skip), out)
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

    def exceeds(self, Q, p_max: float) -> np.ndarray:
        """Boolean (N,): P(collision) above ``p_max``: the OMPL adapters' validity decision.

        Decided in two passes. The first skips every ball-instance pair whose probability is below
        ``p_drop = p_max / (2 K)`` (``K`` moving obstacles; ``z`` below ``Phi^-1(p_drop)``, a much
        smaller shell of balls than the full answer's 4.5 sigma) and stops a row once it is above
        ``p_max``. Its answer ``P'`` is a lower bound, and ``1 - (1 - P') (1 - p_drop)^K`` an upper
        one (each obstacle's skipped balls are below ``p_drop``); rows between the two around
        ``p_max`` get the full answer."""
        Q = np.ascontiguousarray(self.robot.check_q(Q, "Q", check_limits=False), dtype=np.float64)
        p_max = float(p_max)
        K = max(1, self._n_groups - 1)
        p_drop = p_max / (2 * K)
        if p_drop <= 0:
            return self._run(Q, None, p_max, checked=True) > p_max
        z = min(SKIP_SIGMAS, -float(ndtri(p_drop)))
        lower = self._run(Q, None, p_max, z, checked=True)
        out = lower > p_max
        unsure = ~out & (1.0 - (1.0 - lower) * (1.0 - p_drop) ** K > p_max)
        if unsure.any():
            out[unsure] = self._run(Q[unsure], None, p_max, checked=True) > p_max
        return out

    def collides(self, Q) -> np.ndarray:
        return self.exceeds(Q, 0.5)

    def predict_proba(self, Q) -> np.ndarray:
        p = self.collision_probability(Q)
        return np.stack([1.0 - p, p], axis=1)
