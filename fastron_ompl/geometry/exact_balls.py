"""Exact collision check of a ball cover of the arm against obstacle primitives and point clouds.

The arm is replaced by a ball cover (default: :func:`~fastron_ompl.models.workspace.ball_chain`, the
workspace model's 83 balls on the Panda at 2 cm spacing; with ``mesh_tolerance > 0`` on a mesh arm the
workspace model's tight cover, :func:`~fastron_ompl.geometry.balls.tight_leaves`: 1 000-3 300 balls,
each within ``mesh_tolerance`` of the meshes; any ``(joints, offsets, radii)`` cover works). A ball of
centre ``c`` and radius ``r`` is in collision with an obstacle ``O`` when

    d_O(c) <= r + margin,                                                     (1)

``d_O`` the signed distance to the solid obstacle (negative inside): box ``|max(|l| - h, 0)| +
min(max_i(|l_i| - h_i), 0)`` with ``l = R^T (c - t)`` the centre in the box frame; sphere ``|l| - r_o``;
cylinder (axis z, radius ``r_o``, half length ``h``) with ``a = |l_xy| - r_o``, ``b = |l_z| - h``:
``|max((a, b), 0)| + min(max(a, b), 0)``; capsule ``|l - clamp(l_z, -h, h) e_z| - r_o``. For a point
cloud (points ``x_i`` of radius ``rho``) ``d_O(c) = min_i |c - x_i| - rho``. Each cloud is indexed
once, in its own frame: a scipy ``cKDTree`` (for distances), a distance field (the Euclidean
distance transform of the points snapped to a 1.5 cm grid) and buckets of points (3 cm cells). In
the compiled call the field's 1-Lipschitz bounds decide most balls and cut whole groups; a ball
within the bounds' band scans the buckets it reaches, exactly (20 000 points: ~5 us per Panda
configuration instead of ~110-165 us for batched ``cKDTree.query`` of every ball; the tree still
answers :meth:`ExactBallChecker.min_distance`). Equation (1) is exact for the balls; the cover
contains the arm, so the check is conservative: it can call a configuration colliding when the
real arm is up to ``cover_tolerance_`` (metres) from an obstacle, never the other way round.

A configuration collides when any ball does (or the fixed base does, below). One compiled call
(numba, nogil) does forward kinematics and (1) for a batch, with two cuts per row: balls are
grouped (at most ``group_size`` neighbouring balls of one link, bounding radius ``R_g`` about
``c_g``; groups in chunks of at most 4, bounded the same way), a chunk or group is skipped for an
obstacle when ``d_O(c_g) > R_g + margin`` (``d_O`` is 1-Lipschitz, so no ball of it can hit), and a
row stops at its first colliding ball. With many obstacles (>= ``grid_min_obstacles``), a uniform
grid over the arm's reach, rebuilt at each :meth:`~ExactBallChecker.set_poses`, lists per cell the
obstacles that can reach a chunk centred there, so a chunk meets only those (panda_clutter, 126
obstacles: ~5x fewer microseconds than against all of them).

The fixed base (primitives on joint 0) does not depend on the configuration: it is covered with
balls the same way and checked at every :meth:`ExactBallChecker.set_poses`; when it touches an
obstacle, every configuration collides (``base_collides_``), as for the workspace model.

Re-posing is cheap (:meth:`~ExactBallChecker.set_poses` validates and copies ``O`` 4x4 poses in
compiled loops and checks the base; no rebuild, KD-trees and fields kept: 70 us for panda_shelf's
6 boxes, 170 us for 102 obstacles, measured at load average 5 on 2 cores), so one checker can follow
moving obstacles cycle by cycle: ``checker.set_poses(predicted_poses)`` and query again.
"""
from __future__ import annotations

import copy
from typing import Any

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.geometry import kinematics
from fastron_ompl.geometry.balls import ball_chain, cover_primitives, reach_box, tight_leaves
from fastron_ompl.validation import check_balls

try:
    import numba as _nb
except ImportError:  # pragma: no cover - numba is a declared dependency
    _nb = None  # type: ignore[assignment]  # the pure-Python fallback, never taken in an install

PRIMITIVE_SHAPES = {"box": 0, "sphere": 1, "cylinder": 2, "capsule": 3}
SHAPES = tuple(PRIMITIVE_SHAPES) + ("points",)
MODE_ANY, MODE_BALLS, MODE_DISTANCE = 0, 1, 2


# ---------------------------------------------------------------------- compiled kernels

def _sd(kind, prm, oR, ot, o, x, y, z):
    """Signed distance (1) from the world point (x, y, z) to primitive ``o``."""
    dx, dy, dz = x - ot[o, 0], y - ot[o, 1], z - ot[o, 2]
    lx = oR[o, 0, 0] * dx + oR[o, 1, 0] * dy + oR[o, 2, 0] * dz
    ly = oR[o, 0, 1] * dx + oR[o, 1, 1] * dy + oR[o, 2, 1] * dz
    lz = oR[o, 0, 2] * dx + oR[o, 1, 2] * dy + oR[o, 2, 2] * dz
    k = kind[o]
    if k == 0:      # box, prm = half extents
        qx, qy, qz = abs(lx) - prm[o, 0], abs(ly) - prm[o, 1], abs(lz) - prm[o, 2]
        ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
        return np.sqrt(ox * ox + oy * oy + oz * oz) + min(max(qx, max(qy, qz)), 0.0)
    if k == 1:      # sphere, prm[0] = radius
        return np.sqrt(lx * lx + ly * ly + lz * lz) - prm[o, 0]
    if k == 2:      # cylinder, prm = radius, half length
        a = np.sqrt(lx * lx + ly * ly) - prm[o, 0]
        b = abs(lz) - prm[o, 1]
        oa, ob = max(a, 0.0), max(b, 0.0)
        return np.sqrt(oa * oa + ob * ob) + min(max(a, b), 0.0)
    h = prm[o, 1]   # capsule, prm = radius, half length
    ez = lz - min(max(lz, -h), h)
    return np.sqrt(lx * lx + ly * ly + ez * ez) - prm[o, 0]


def _row_ok(Q, s, lower, upper):
    """Row ``s`` finite and inside the limits (compiled without fastmath, which would assume finite)."""
    for a in range(Q.shape[1]):
        v = Q[s, a]
        if not np.isfinite(v) or v < lower[a] - 1e-9 or v > upper[a] + 1e-9:
            return False
    return True


def _place(R, t, j, off, k, C, i):
    """C[i] = R[0, j] @ off[k] + t[0, j]: a point fixed on joint ``j`` in the world (R: (1, J, 3, 3))."""
    for a in range(3):
        C[i, a] = t[0, j, a] + R[0, j, a, 0] * off[k, 0] + R[0, j, a, 1] * off[k, 1] + R[0, j, a, 2] * off[k, 2]


def _grid_cell(gi, gf, x, y, z):
    """``(first, last)``: the slice of the obstacle grid's id list for the cell holding (x, y, z).
    Grid ``gi`` = (nx, ny, nz, start (cells + 1), ids), ``gf`` = (lo x y z, cell)."""
    nx, ny, nz = gi[0], gi[1], gi[2]
    cs = gf[3]
    ix = min(max(int(np.floor((x - gf[0]) / cs)), 0), nx - 1)
    iy = min(max(int(np.floor((y - gf[1]) / cs)), 0), ny - 1)
    iz = min(max(int(np.floor((z - gf[2]) / cs)), 0), nz - 1)
    c = 3 + (ix * ny + iy) * nz + iz
    return gi[c], gi[c + 1]


def build_obstacle_grid(ot, br, grow, lo, cs, nx, ny, nz):
    """The obstacle grid (see :func:`_grid_cell`): obstacle ``o`` (centre ``ot[o]``, bounding radius
    ``br[o]``) is listed in every cell that meets its bounding box grown by ``grow`` (the largest chunk
    radius plus the margin), so the cell of a chunk's centre lists every obstacle that can reach the
    chunk: one look-up per chunk, no duplicates."""
    ncell = nx * ny * nz
    start = np.zeros(ncell + 1, dtype=np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            for c in range(ncell):
                start[c + 1] += start[c]
            ids = np.empty(start[ncell], dtype=np.int64)
            fill = start[:ncell].copy()
        for o in range(ot.shape[0]):
            r = br[o] + grow
            x0 = max(int(np.floor((ot[o, 0] - r - lo[0]) / cs)), 0)
            x1 = min(int(np.floor((ot[o, 0] + r - lo[0]) / cs)), nx - 1)
            y0 = max(int(np.floor((ot[o, 1] - r - lo[1]) / cs)), 0)
            y1 = min(int(np.floor((ot[o, 1] + r - lo[1]) / cs)), ny - 1)
            z0 = max(int(np.floor((ot[o, 2] - r - lo[2]) / cs)), 0)
            z1 = min(int(np.floor((ot[o, 2] + r - lo[2]) / cs)), nz - 1)
            for ix in range(x0, x1 + 1):
                for iy in range(y0, y1 + 1):
                    for iz in range(z0, z1 + 1):
                        c = (ix * ny + iy) * nz + iz
                        if pass_ == 0:
                            start[c + 1] += 1
                        else:
                            ids[fill[c]] = o
                            fill[c] += 1
    out = np.empty(3 + ncell + 1 + ids.shape[0], dtype=np.int64)
    out[0], out[1], out[2] = nx, ny, nz
    out[3:3 + ncell + 1] = start
    out[3 + ncell + 1:] = ids
    return out


def _scan(R, t, cov, kind, prm, oR, ot, margin, mode, balls_row, best, Cb, Cg, Cu, gdone, grid):
    """One configuration's balls against the obstacles, through two levels of bounding balls (link
    chunks ``u`` -> groups ``g`` -> balls ``k``; a level is skipped for an obstacle when
    ``d_O(centre) - radius > margin``, as ``d_O`` is 1-Lipschitz). MODE_ANY: True at the first hit;
    MODE_BALLS: fills ``balls_row`` (every ball); MODE_DISTANCE: the min of ``d_O(c) - r`` in
    ``best[0]`` (a level is skipped when it cannot beat it). Centres are placed when first needed
    (``Cu``, ``Cg``, ``Cb``; ``gdone[g]`` marks groups placed, reset by the caller per configuration).
    ``cov``: the packed cover (see :func:`_unpack_cover`). ``grid`` = (gi, gf): the obstacle grid
    (``gi[0] == 0``: none), which lists the obstacles that can reach a chunk (not in MODE_DISTANCE)."""
    joints, offsets, radii, grp_ptr, grp_joint, grp_offset, grp_radius, sup_ptr, sup_joint, sup_offset, \
        sup_radius = cov
    gi, gf = grid
    use_grid = gi[0] > 0 and mode != MODE_DISTANCE
    ids0 = 3 + gi[0] * gi[1] * gi[2] + 1
    hit = False
    for u in range(sup_ptr.shape[0] - 1):
        _place(R, t, sup_joint[u], sup_offset, u, Cu, 0)
        j0, j1 = 0, kind.shape[0]
        if use_grid:
            j0, j1 = _grid_cell(gi, gf, Cu[0, 0], Cu[0, 1], Cu[0, 2])
        for j in range(j0, j1):
            o = gi[ids0 + j] if use_grid else j
            du = _sd(kind, prm, oR, ot, o, Cu[0, 0], Cu[0, 1], Cu[0, 2]) - sup_radius[u]
            if mode == MODE_DISTANCE:
                if du >= best[0]:
                    continue
            elif du > margin:
                continue
            for g in range(sup_ptr[u], sup_ptr[u + 1]):
                _place_group(R, t, g, grp_joint, grp_offset, grp_ptr, joints, offsets, Cg, Cb, gdone)
                dg = _sd(kind, prm, oR, ot, o, Cg[g, 0], Cg[g, 1], Cg[g, 2]) - grp_radius[g]
                if mode == MODE_DISTANCE:
                    if dg >= best[0]:
                        continue
                elif dg > margin:
                    continue
                for k in range(grp_ptr[g], grp_ptr[g + 1]):
                    d = _sd(kind, prm, oR, ot, o, Cb[k, 0], Cb[k, 1], Cb[k, 2]) - radii[k]
                    if mode == MODE_DISTANCE:
                        if d < best[0]:
                            best[0] = d
                    elif d <= margin:
                        hit = True
                        if mode == MODE_ANY:
                            return True
                        balls_row[k] = True
    return hit


def fk_ball_check(Q, lower, upper, parents, revolute, axes, M_R, M_t, idx_q, cov, kind, prm, oR, ot, clouds, cR, ct,
                  gi, gf, margin, mode, hit, balls, dist):
    """Forward kinematics and (1) for a batch, fused: the primitives, then the point clouds
    (``clouds`` = (meta_i, meta_f, D, start, points), poses ``cR``, ``ct``) with the centres already
    placed. ``mode`` MODE_ANY fills ``hit`` (N,) with early exit; MODE_BALLS also ``balls`` (N, B);
    MODE_DISTANCE fills ``dist`` (N,) (min over balls and primitives of ``d_O(c) - r``, no margin;
    clouds left out). Returns the number of rows that are non-finite or outside the limits (left
    False / NaN; the caller raises)."""
    mi, mf, D, start, pts = clouds
    grid = (gi, gf)
    nj = parents.shape[0]
    R = np.empty((1, nj, 3, 3))
    t = np.empty((1, nj, 3))
    Cb = np.empty((cov[0].shape[0], 3))
    Cg = np.empty((cov[4].shape[0], 3))
    Cu = np.empty((1, 3))
    gdone = np.zeros(cov[4].shape[0], dtype=np.bool_)
    best = np.empty(1)
    dummy = np.zeros(cov[0].shape[0], dtype=np.bool_)
    bad = 0
    for s in range(Q.shape[0]):
        if not _row_ok(Q, s, lower, upper):
            bad += 1
            hit[s] = False
            if mode == MODE_DISTANCE:
                dist[s] = np.nan
            continue
        kinematics.joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
        gdone[:] = False
        best[0] = np.inf
        row = balls[s] if mode == MODE_BALLS else dummy
        h = _scan(R, t, cov, kind, prm, oR, ot, margin, mode, row, best, Cb, Cg, Cu, gdone, grid)
        if mi.shape[0] and mode != MODE_DISTANCE and not (h and mode == MODE_ANY):
            h = _scan_clouds(R, t, cov, mi, mf, D, start, pts, cR, ct, margin, mode, row, Cb, Cg, Cu, gdone) or h
        hit[s] = h
        if mode == MODE_DISTANCE:
            dist[s] = best[0]
    return bad


def _place_group(R, t, g, grp_joint, grp_offset, grp_ptr, joints, offsets, Cg, Cb, gdone):
    """Place group ``g``'s bounding ball and its balls (world) the first time the group is reached."""
    if not gdone[g]:
        _place(R, t, grp_joint[g], grp_offset, g, Cg, g)
        for k in range(grp_ptr[g], grp_ptr[g + 1]):
            _place(R, t, joints[k], offsets, k, Cb, k)
        gdone[g] = True


def _unpack_robot(ib, fb, nj, nq):
    """The robot's arrays from the packed buffers (after the 5-int header): ``(parents, revolute,
    idx_q, lower, upper, axes, M_R, M_t)`` and the positions after them."""
    i = 5
    parents = ib[i:i + nj]; i += nj
    revolute = ib[i:i + nj]; i += nj
    idx_q = ib[i:i + nj]; i += nj
    f = 0
    lower = fb[f:f + nq]; f += nq
    upper = fb[f:f + nq]; f += nq
    axes = fb[f:f + 3 * nj].reshape((nj, 3)); f += 3 * nj
    M_R = fb[f:f + 9 * nj].reshape((nj, 3, 3)); f += 9 * nj
    M_t = fb[f:f + 3 * nj].reshape((nj, 3)); f += 3 * nj
    return (parents, revolute, idx_q, lower, upper, axes, M_R, M_t), i, f


def _unpack_cover(ib, fb, i, f, nb, ng, nu):
    """The cover's arrays from the packed buffers, from positions ``i`` (ints) and ``f`` (floats):
    ``(joints, offsets, radii, grp_ptr, grp_joint, grp_offset, grp_radius, sup_ptr, sup_joint,
    sup_offset, sup_radius)`` and the positions after them."""
    joints = ib[i:i + nb]; i += nb
    grp_ptr = ib[i:i + ng + 1]; i += ng + 1
    grp_joint = ib[i:i + ng]; i += ng
    sup_ptr = ib[i:i + nu + 1]; i += nu + 1
    sup_joint = ib[i:i + nu]; i += nu
    offsets = fb[f:f + 3 * nb].reshape((nb, 3)); f += 3 * nb
    radii = fb[f:f + nb]; f += nb
    grp_offset = fb[f:f + 3 * ng].reshape((ng, 3)); f += 3 * ng
    grp_radius = fb[f:f + ng]; f += ng
    sup_offset = fb[f:f + 3 * nu].reshape((nu, 3)); f += 3 * nu
    sup_radius = fb[f:f + nu]; f += nu
    return (joints, offsets, radii, grp_ptr, grp_joint, grp_offset, grp_radius, sup_ptr, sup_joint, sup_offset,
            sup_radius), i, f


def _unpack_clouds(ci, cf):
    """``(meta_i, meta_f, D, start, points)`` from the packed cloud buffers (:func:`pack_clouds`)."""
    nc, ns = ci[0], ci[1]
    mi = ci[2:2 + 8 * nc].reshape((nc, 8))
    start = ci[2 + 8 * nc:2 + 8 * nc + ns]
    nd = ci[2 + 8 * nc + ns]
    mf = cf[:16 * nc].reshape((nc, 16))
    D = cf[16 * nc:16 * nc + nd]
    npts = (cf.shape[0] - 16 * nc - nd) // 3
    pts = cf[16 * nc + nd:].reshape((npts, 3))
    return mi, mf, D, start, pts


def fk_ball_check_packed(Q, ib, fb, ci, cf, gi, margin, mode, hit, balls, dist):
    """:func:`fk_ball_check` with its arrays packed into one int64 and one float64 buffer (see
    :meth:`ExactBallChecker._pack`; the clouds' in ``ci``, ``cf``, their poses after the primitives'
    in ``fb``, then the obstacle grid's (lo, cell); its lists in ``gi``): numba's per-argument dispatch
    cost (~0.25 us per array on this machine) was most of a
    one-state call with 23 arguments."""
    nj, nb, ng, nu, no, nq = ib[0], ib[1], ib[2], ib[3], ib[4], Q.shape[1]
    (parents, revolute, idx_q, lower, upper, axes, M_R, M_t), i, f = _unpack_robot(ib, fb, nj, nq)
    cov, i, f = _unpack_cover(ib, fb, i, f, nb, ng, nu)
    kind = ib[i:i + no]
    prm = fb[f:f + 3 * no].reshape((no, 3)); f += 3 * no
    oR = fb[f:f + 9 * no].reshape((no, 3, 3)); f += 9 * no
    ot = fb[f:f + 3 * no].reshape((no, 3)); f += 3 * no
    clouds = _unpack_clouds(ci, cf)
    nc = ci[0]
    cR = fb[f:f + 9 * nc].reshape((nc, 3, 3)); f += 9 * nc
    ct = fb[f:f + 3 * nc].reshape((nc, 3)); f += 3 * nc
    gf = fb[f:f + 4]
    return fk_ball_check(Q, lower, upper, parents, revolute, axes, M_R, M_t, idx_q, cov, kind, prm, oR, ot, clouds,
                         cR, ct, gi, gf, margin, mode, hit, balls, dist)


def world_balls_check(P, radii, kind, prm, oR, ot, margin, out):
    """out[i, k] |= (1) for the ball of radius ``radii[k]`` at the world point ``P[i, k]``."""
    for i in range(P.shape[0]):
        for k in range(P.shape[1]):
            if out[i, k]:
                continue
            for o in range(kind.shape[0]):
                if _sd(kind, prm, oR, ot, o, P[i, k, 0], P[i, k, 1], P[i, k, 2]) - radii[k] <= margin:
                    out[i, k] = True
                    break
    return out


def points_signed_distance(P, kind, prm, oR, ot, out):
    """out[i] = min over primitives of the signed distance (1) of the point P[i] (inf if none)."""
    for i in range(P.shape[0]):
        best = np.inf
        for o in range(kind.shape[0]):
            d = _sd(kind, prm, oR, ot, o, P[i, 0], P[i, 1], P[i, 2])
            if d < best:
                best = d
        out[i] = best
    return out


def fk_ball_mc(Q, ib, fb, kind_s, prm_s, oR_s, ot_s, kind_m, prm_m, oR_m, ot_m, margin, skip, counts):
    """Monte-Carlo counts: ``counts[s]`` = number of pose samples ``k`` (``oR_m[k]``, ``ot_m[k]``: the
    moving obstacles' poses in sample ``k``) under which configuration ``s`` collides. Forward
    kinematics once per configuration (and each ball placed once), the static obstacles checked
    once (a hit counts every sample). ``ib``, ``fb``: the checker's packed buffers (robot and cover).
    Rows with ``skip[s]`` are left alone. Returns the number of bad rows (as above)."""
    nj, nb, ng, nu, nq = ib[0], ib[1], ib[2], ib[3], Q.shape[1]
    (parents, revolute, idx_q, lower, upper, axes, M_R, M_t), i, f = _unpack_robot(ib, fb, nj, nq)
    cov, i, f = _unpack_cover(ib, fb, i, f, nb, ng, nu)
    n_samples = oR_m.shape[0]
    R = np.empty((1, nj, 3, 3))
    t = np.empty((1, nj, 3))
    Cb = np.empty((nb, 3))
    Cg = np.empty((ng, 3))
    Cu = np.empty((1, 3))
    gdone = np.zeros(ng, dtype=np.bool_)
    best = np.empty(1)
    dummy = np.zeros(nb, dtype=np.bool_)
    no_grid = (np.zeros(3, dtype=np.int64), np.zeros(4))
    bad = 0
    for s in range(Q.shape[0]):
        if skip[s]:
            continue
        if not _row_ok(Q, s, lower, upper):
            bad += 1
            continue
        kinematics.joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
        gdone[:] = False
        if _scan(R, t, cov, kind_s, prm_s, oR_s, ot_s, margin, MODE_ANY, dummy, best, Cb, Cg, Cu, gdone, no_grid):
            counts[s] = n_samples
            continue
        c = 0
        for k in range(n_samples):
            if _scan(R, t, cov, kind_m, prm_m, oR_m[k], ot_m[k], margin, MODE_ANY, dummy, best, Cb, Cg, Cu, gdone,
                     no_grid):
                c += 1
        counts[s] = c
    return bad


# Point clouds, compiled. Cloud c (its own frame): a distance field D on grid points lo + i h -- the
# Euclidean distance transform of the grid points that hold a cloud point (each point snapped to its
# nearest grid point, at most ``eps`` <= h sqrt(3) / 2 away), so the distance from a grid point to the
# nearest cloud point lies within ``D -+ eps`` -- and the points bucketed in cells of side hb (CSR:
# start[cell] .. start[cell + 1]). With ``x_g`` the grid point nearest to ``x`` and ``delta = |x - x_g|``,
# the nearest-point distance obeys ``D(x_g) - eps - delta <= d(x) <= D(x_g) + eps + delta`` (1-Lipschitz),
# and ``d(x) >= |x - box|`` (the points' box): the bounds decide most balls; the rest scan the buckets
# their ball reaches, exactly.
# meta_i[c] = (nx, ny, nz, bx, by, bz, D offset, start offset);
# meta_f[c] = (lo x y z, h, lob x y z, hb, point radius, box lo x y z, box hi x y z, eps).

def _cloud_bounds(c, mi, mf, D, lx, ly, lz):
    """(lower, upper) bounds of the distance from the cloud-frame point (lx, ly, lz) to cloud ``c``'s
    nearest point (not minus the point radius)."""
    h = mf[c, 3]
    ix = min(max(int(np.floor((lx - mf[c, 0]) / h + 0.5)), 0), mi[c, 0] - 1)
    iy = min(max(int(np.floor((ly - mf[c, 1]) / h + 0.5)), 0), mi[c, 1] - 1)
    iz = min(max(int(np.floor((lz - mf[c, 2]) / h + 0.5)), 0), mi[c, 2] - 1)
    gx, gy, gz = lx - (mf[c, 0] + ix * h), ly - (mf[c, 1] + iy * h), lz - (mf[c, 2] + iz * h)
    delta = np.sqrt(gx * gx + gy * gy + gz * gz)
    d = D[mi[c, 6] + (ix * mi[c, 1] + iy) * mi[c, 2] + iz]
    delta += mf[c, 15]
    ox = max(max(mf[c, 9] - lx, lx - mf[c, 12]), 0.0)
    oy = max(max(mf[c, 10] - ly, ly - mf[c, 13]), 0.0)
    oz = max(max(mf[c, 11] - lz, lz - mf[c, 14]), 0.0)
    return max(d - delta, np.sqrt(ox * ox + oy * oy + oz * oz)), d + delta


def _cloud_near(c, mi, mf, start, pts, lx, ly, lz, rho):
    """Is a point of cloud ``c`` within ``rho`` of (lx, ly, lz) (cloud frame): every bucket the ball reaches."""
    hb = mf[c, 7]
    x0 = max(int(np.floor((lx - rho - mf[c, 4]) / hb)), 0)
    x1 = min(int(np.floor((lx + rho - mf[c, 4]) / hb)), mi[c, 3] - 1)
    y0 = max(int(np.floor((ly - rho - mf[c, 5]) / hb)), 0)
    y1 = min(int(np.floor((ly + rho - mf[c, 5]) / hb)), mi[c, 4] - 1)
    z0 = max(int(np.floor((lz - rho - mf[c, 6]) / hb)), 0)
    z1 = min(int(np.floor((lz + rho - mf[c, 6]) / hb)), mi[c, 5] - 1)
    r2 = rho * rho
    base = mi[c, 7]
    for ix in range(x0, x1 + 1):
        for iy in range(y0, y1 + 1):
            cell = base + (ix * mi[c, 4] + iy) * mi[c, 5]
            for p in range(start[cell + z0], start[cell + z1 + 1]):   # buckets z0..z1 are contiguous
                dx, dy, dz = pts[p, 0] - lx, pts[p, 1] - ly, pts[p, 2] - lz
                if dx * dx + dy * dy + dz * dz <= r2:
                    return True
    return False


def _cloud_local(cR, ct, c, x, y, z):
    dx, dy, dz = x - ct[c, 0], y - ct[c, 1], z - ct[c, 2]
    return (cR[c, 0, 0] * dx + cR[c, 1, 0] * dy + cR[c, 2, 0] * dz,
            cR[c, 0, 1] * dx + cR[c, 1, 1] * dy + cR[c, 2, 1] * dz,
            cR[c, 0, 2] * dx + cR[c, 1, 2] * dy + cR[c, 2, 2] * dz)


def _cloud_ball(c, mi, mf, D, start, pts, lx, ly, lz, rho):
    """Exact: a point of cloud ``c`` within ``rho`` of (lx, ly, lz); the bounds first, then the buckets."""
    lb, ub = _cloud_bounds(c, mi, mf, D, lx, ly, lz)
    if lb > rho:
        return False
    if ub <= rho:
        return True
    return _cloud_near(c, mi, mf, start, pts, lx, ly, lz, rho)


def _scan_clouds(R, t, cov, mi, mf, D, start, pts, cR, ct, margin, mode, balls_row, Cb, Cg, Cu, gdone):
    """:func:`_scan` for the clouds (MODE_ANY / MODE_BALLS): the levels are cut with the lower bound."""
    joints, offsets, radii, grp_ptr, grp_joint, grp_offset, grp_radius, sup_ptr, sup_joint, sup_offset, \
        sup_radius = cov
    hit = False
    for u in range(sup_ptr.shape[0] - 1):
        _place(R, t, sup_joint[u], sup_offset, u, Cu, 0)
        for c in range(mi.shape[0]):
            extra = mf[c, 8] + margin
            lx, ly, lz = _cloud_local(cR, ct, c, Cu[0, 0], Cu[0, 1], Cu[0, 2])
            if _cloud_bounds(c, mi, mf, D, lx, ly, lz)[0] > sup_radius[u] + extra:
                continue
            for g in range(sup_ptr[u], sup_ptr[u + 1]):
                _place_group(R, t, g, grp_joint, grp_offset, grp_ptr, joints, offsets, Cg, Cb, gdone)
                lx, ly, lz = _cloud_local(cR, ct, c, Cg[g, 0], Cg[g, 1], Cg[g, 2])
                if _cloud_bounds(c, mi, mf, D, lx, ly, lz)[0] > grp_radius[g] + extra:
                    continue
                for k in range(grp_ptr[g], grp_ptr[g + 1]):
                    if mode == MODE_BALLS and balls_row[k]:
                        continue
                    lx, ly, lz = _cloud_local(cR, ct, c, Cb[k, 0], Cb[k, 1], Cb[k, 2])
                    if _cloud_ball(c, mi, mf, D, start, pts, lx, ly, lz, radii[k] + extra):
                        hit = True
                        if mode == MODE_ANY:
                            return True
                        balls_row[k] = True
    return hit


def fk_cloud_check(Q, rows, ib, fb, ci, cf, cR, ct, margin, mode, hit, balls):
    """The clouds alone (poses ``cR``, ``ct``) over the configurations ``Q[rows]`` (validated
    already): MODE_ANY sets ``hit[row]``, MODE_BALLS ORs into ``balls[row]`` (kernel order).
    ``ib``, ``fb``: robot and cover; ``ci``, ``cf``: the packed clouds."""
    mi, mf, D, start, pts = _unpack_clouds(ci, cf)
    nj, nb, ng, nu, nq = ib[0], ib[1], ib[2], ib[3], Q.shape[1]
    i = 5
    parents = ib[i:i + nj]; i += nj
    revolute = ib[i:i + nj]; i += nj
    idx_q = ib[i:i + nj]; i += nj
    f = 2 * nq
    axes = fb[f:f + 3 * nj].reshape((nj, 3)); f += 3 * nj
    M_R = fb[f:f + 9 * nj].reshape((nj, 3, 3)); f += 9 * nj
    M_t = fb[f:f + 3 * nj].reshape((nj, 3)); f += 3 * nj
    cov, i, f = _unpack_cover(ib, fb, i, f, nb, ng, nu)
    R = np.empty((1, nj, 3, 3))
    t = np.empty((1, nj, 3))
    Cb = np.empty((nb, 3))
    Cg = np.empty((ng, 3))
    Cu = np.empty((1, 3))
    gdone = np.zeros(ng, dtype=np.bool_)
    dummy = np.zeros(nb, dtype=np.bool_)
    for r in range(rows.shape[0]):
        s = rows[r]
        kinematics.joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
        gdone[:] = False
        row = balls[s] if mode == MODE_BALLS else dummy
        if _scan_clouds(R, t, cov, mi, mf, D, start, pts, cR, ct, margin, mode, row, Cb, Cg, Cu, gdone):
            hit[s] = True
    return hit


def world_cloud_check(P, radii, ci, cf, cR, ct, margin, out):
    """out[i, k] |= a cloud point within ``radii[k] + point radius + margin`` of the world point ``P[i, k]``."""
    mi, mf, D, start, pts = _unpack_clouds(ci, cf)
    for i in range(P.shape[0]):
        for k in range(P.shape[1]):
            if out[i, k]:
                continue
            for c in range(mi.shape[0]):
                lx, ly, lz = _cloud_local(cR, ct, c, P[i, k, 0], P[i, k, 1], P[i, k, 2])
                if _cloud_ball(c, mi, mf, D, start, pts, lx, ly, lz, radii[k] + mf[c, 8] + margin):
                    out[i, k] = True
                    break
    return out


if _nb is not None:
    _sd = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_sd)
    _row_ok = _nb.njit(fastmath=False, cache=True, nogil=True)(_row_ok)
    _place = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_place)
    _unpack_robot = _nb.njit(cache=True, nogil=True)(_unpack_robot)
    _place_group = _nb.njit(cache=True, nogil=True, inline="always")(_place_group)
    _unpack_cover = _nb.njit(cache=True, nogil=True)(_unpack_cover)
    _unpack_clouds = _nb.njit(cache=True, nogil=True)(_unpack_clouds)
    _scan = _nb.njit(fastmath=True, cache=True, nogil=True)(_scan)
    fk_ball_check = _nb.njit(fastmath=True, cache=True, nogil=True)(fk_ball_check)
    fk_ball_check_packed = _nb.njit(fastmath=True, cache=True, nogil=True)(fk_ball_check_packed)
    world_balls_check = _nb.njit(fastmath=True, cache=True, nogil=True)(world_balls_check)
    points_signed_distance = _nb.njit(fastmath=True, cache=True, nogil=True)(points_signed_distance)
    fk_ball_mc = _nb.njit(fastmath=True, cache=True, nogil=True)(fk_ball_mc)
    _grid_cell = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_grid_cell)
    build_obstacle_grid = _nb.njit(fastmath=True, cache=True, nogil=True)(build_obstacle_grid)
    _cloud_bounds = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_cloud_bounds)
    _cloud_near = _nb.njit(fastmath=True, cache=True, nogil=True)(_cloud_near)
    _cloud_local = _nb.njit(fastmath=True, cache=True, nogil=True, inline="always")(_cloud_local)
    _cloud_ball = _nb.njit(fastmath=True, cache=True, nogil=True)(_cloud_ball)
    _scan_clouds = _nb.njit(fastmath=True, cache=True, nogil=True)(_scan_clouds)
    fk_cloud_check = _nb.njit(fastmath=True, cache=True, nogil=True)(fk_cloud_check)
    world_cloud_check = _nb.njit(fastmath=True, cache=True, nogil=True)(world_cloud_check)


# ---------------------------------------------------------------------- helpers

def primitive_params(shape: str, dims: dict, where: str = "obstacle") -> np.ndarray:
    """The kernel's 3 parameters of a primitive: box half extents; sphere (r, 0, 0); cylinder and
    capsule (r, half length, 0). Errors name ``where``."""
    if shape not in PRIMITIVE_SHAPES:
        raise InputError(f"{where}.shape: the exact ball checker handles {', '.join(SHAPES)}; got {shape!r}")
    try:
        if shape == "box":
            v = 0.5 * np.asarray(dims["size"], dtype=float).reshape(3)
        elif shape == "sphere":
            v = np.array([float(dims["radius"]), 0.0, 0.0])
        else:
            v = np.array([float(dims["radius"]), 0.5 * float(dims["length"]), 0.0])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}.dims: malformed dimensions for a {shape}: {dims!r}") from None
    if not (np.all(np.isfinite(v)) and np.all(v[: 3 if shape == "box" else 1] > 0) and np.all(v >= 0)):
        raise InputError(f"{where}.dims: dimensions of a {shape} must be finite and > 0, got {dims!r}")
    return v


def _pose_errors(T, bad):
    """bad[k] = 1 non-finite, 2 not rigid (rotation orthonormal to 1e-6 with det > 0, last row
    0 0 0 1 to 1e-9), else 0; returns the first bad index or -1 (no fastmath: NaN must be seen)."""
    first = -1
    for k in range(T.shape[0]):
        code = 0
        for a in range(4):
            for b in range(4):
                if not np.isfinite(T[k, a, b]):
                    code = 1
        if code == 0:
            for a in range(3):
                for b in range(3):
                    v = T[k, 0, a] * T[k, 0, b] + T[k, 1, a] * T[k, 1, b] + T[k, 2, a] * T[k, 2, b]
                    if abs(v - (1.0 if a == b else 0.0)) > 1e-6:
                        code = 2
            det = (T[k, 0, 0] * (T[k, 1, 1] * T[k, 2, 2] - T[k, 1, 2] * T[k, 2, 1])
                   - T[k, 0, 1] * (T[k, 1, 0] * T[k, 2, 2] - T[k, 1, 2] * T[k, 2, 0])
                   + T[k, 0, 2] * (T[k, 1, 0] * T[k, 2, 1] - T[k, 1, 1] * T[k, 2, 0]))
            if det <= 0 or abs(T[k, 3, 0]) > 1e-9 or abs(T[k, 3, 1]) > 1e-9 or abs(T[k, 3, 2]) > 1e-9 \
                    or abs(T[k, 3, 3] - 1.0) > 1e-9:
                code = 2
        bad[k] = code
        if code and first < 0:
            first = k
    return first


def _fill_poses(T, idx, fb, f):
    """fb[f:] = the rotations (9 each, row-major) then the translations (3 each) of poses ``T[idx]``."""
    n = idx.shape[0]
    for i in range(n):
        k = idx[i]
        for a in range(3):
            for b in range(3):
                fb[f + 9 * i + 3 * a + b] = T[k, a, b]
            fb[f + 9 * n + 3 * i + a] = T[k, a, 3]
    return f + 12 * n


if _nb is not None:
    _pose_errors = _nb.njit(fastmath=False, cache=True, nogil=True)(_pose_errors)
    _fill_poses = _nb.njit(cache=True, nogil=True)(_fill_poses)


def check_poses(poses, n: int, name: str = "poses") -> np.ndarray:
    """``n`` rigid 4x4 poses as an (n, 4, 4) float array: finite, rotation orthonormal with det +1,
    last row (0, 0, 0, 1); otherwise an error naming ``name[k]``."""
    try:
        T = np.ascontiguousarray(poses, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected {n} 4x4 poses") from None
    if n == 0 and T.size == 0:
        T = T.reshape(0, 4, 4)
    if T.shape != (n, 4, 4):
        raise InputError(f"{name}: expected {n} 4x4 poses (one per obstacle), got shape {T.shape}")
    bad = np.empty(n, dtype=np.int64)
    k = _pose_errors(T, bad)
    if k >= 0:
        if bad[k] == 1:
            raise InputError(f"{name}[{k}]: non-finite pose")
        raise InputError(f"{name}[{k}]: not a rigid transform "
                         "(rotation must be orthonormal with det +1, last row 0 0 0 1)")
    return T


def check_cover(cover, robot):
    """``(joints (B,), offsets (B, 3), radii (B,))`` of a ball cover, validated against ``robot``."""
    try:
        joints, offsets, radii = cover
        joints = np.asarray(joints, dtype=np.int64).reshape(-1)
        offsets = np.asarray(offsets, dtype=float)
        radii = np.asarray(radii, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError("cover: expected (joints, offsets, radii)") from None
    B = len(joints)
    if B == 0 or offsets.shape != (B, 3) or radii.shape != (B,):
        raise InputError(f"cover: expected B >= 1 joints, offsets (B, 3) and radii (B,), got "
                         f"{joints.shape}, {offsets.shape}, {radii.shape}")
    if np.any((joints < 1) | (joints >= robot.njoints)):
        raise InputError(f"cover.joints: expected moving joint indices in 1..{robot.njoints - 1}")
    if not (np.all(np.isfinite(offsets)) and np.all(np.isfinite(radii)) and np.all(radii > 0)):
        raise InputError("cover: offsets must be finite and radii finite and > 0")
    return joints, offsets, radii


def _bounding(offsets, radii, idx):
    """A ball containing the balls ``idx``: centre at the middle of their centres' box."""
    c = 0.5 * (offsets[idx].min(axis=0) + offsets[idx].max(axis=0))
    return c, float(np.max(np.linalg.norm(offsets[idx] - c, axis=1) + radii[idx])) + 1e-12


def group_balls(joints, offsets, radii, group_size: int, groups_per_chunk: int = 4):
    """Two levels of bounding balls over the cover, per joint: groups of at most ``group_size``
    neighbouring balls (sorted along the principal axis of the joint's ball centres), and chunks of
    at most ``groups_per_chunk`` neighbouring groups. Returns ``order`` (ball permutation: kernel
    position -> cover index), then ``(ptr, joint, centre, radius)`` of the groups (``ptr`` into the
    permuted balls) and of the chunks (``ptr`` into the groups)."""
    order, gptr, gj, gc, gr = [], [0], [], [], []
    uptr, uj, uc, ur = [0], [], [], []
    for j in np.unique(joints):
        idx = np.flatnonzero(joints == j)
        X = offsets[idx]
        if len(idx) > 1:
            _, _, Vt = np.linalg.svd(X - X.mean(axis=0), full_matrices=False)
            idx = idx[np.argsort((X - X.mean(axis=0)) @ Vt[0], kind="stable")]
        groups = np.array_split(idx, int(np.ceil(len(idx) / group_size)))
        for chunk in np.array_split(np.arange(len(groups)), int(np.ceil(len(groups) / groups_per_chunk))):
            members = np.concatenate([groups[g] for g in chunk])
            for g in chunk:
                c, r = _bounding(offsets, radii, groups[g])
                order.extend(groups[g].tolist())
                gptr.append(len(order))
                gj.append(j)
                gc.append(c)
                gr.append(r)
            c, r = _bounding(offsets, radii, members)
            uptr.append(len(gj))
            uj.append(j)
            uc.append(c)
            ur.append(r)

    def arrays(ptr, jj, cc, rr):
        return (np.array(ptr, dtype=np.int64), np.array(jj, dtype=np.int64), np.array(cc, dtype=float).reshape(-1, 3),
                np.array(rr, dtype=float))

    return np.array(order, dtype=np.int64), arrays(gptr, gj, gc, gr), arrays(uptr, uj, uc, ur)


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def cover_tolerance(robot, joints, offsets, radii, n_points: int = 2000) -> np.ndarray:
    """Per ball, how far it reaches beyond the robot's primitives on its joint: the max over
    ``n_points`` points of its surface of the distance to the union of those primitives (0 when the
    ball lies inside them). A sampled max: the distance is 1-Lipschitz and the 2000-point lattice's
    covering chord is 0.058 (unit sphere), so it is below the true sup by at most 0.058 r (5 mm for
    a 9 cm ball) in the worst case; in practice the max sits at a smooth point and the error is
    second order: on the Panda and the planar arms 2000 and 50 000 points agree to 0.03 mm."""
    U = fibonacci_sphere(n_points)
    out = np.zeros(len(radii))
    for j in np.unique(joints):
        prims = [p for p in robot.primitives if p.joint == j]
        if not prims:
            out[joints == j] = np.inf   # nothing to cover: the ball is all over-approximation
            continue
        # meshes: the distance to their nearest vertex (at least the distance to the surface, so
        # the tolerance is over-stated, never under-stated)
        meshes = [p for p in prims if p.shape == "mesh"]
        prims = [p for p in prims if p.shape != "mesh"]
        tree = None
        if meshes:
            from scipy.spatial import cKDTree

            tree = cKDTree(np.vstack([p.dims["vertices"] @ p.placement[:3, :3].T + p.placement[:3, 3] for p in meshes]))
        if prims:
            kind = np.array([PRIMITIVE_SHAPES[p.shape] for p in prims], dtype=np.int64)
            prm = np.array([primitive_params(p.shape, p.dims, f"robot primitive {p.name}") for p in prims])
            oR = np.ascontiguousarray(np.array([p.placement[:3, :3] for p in prims]))
            ot = np.ascontiguousarray(np.array([p.placement[:3, 3] for p in prims]))
        for k in np.flatnonzero(joints == j):
            P = np.ascontiguousarray(offsets[k] + radii[k] * U)
            d = np.full(len(P), np.inf)
            if prims:
                d = points_signed_distance(P, kind, prm, oR, ot, np.empty(len(P)))
            if tree is not None:
                d = np.minimum(d, tree.query(P)[0])
            out[k] = max(0.0, float(d.max()))
    return out


class _Cloud:
    """A point-cloud obstacle in its own frame: KD-tree (distances), distance field and buckets (see
    the compiled cloud kernels above), built once. ``field_spacing`` h (m): the bounds decide a ball
    unless it is within ``h sqrt(3)`` of touching; ``bucket_spacing`` (m): cells of the scan."""

    def __init__(self, dims, where, field_spacing: float = 0.015, bucket_spacing: float = 0.03, workers: int = 1):
        from scipy.ndimage import distance_transform_edt
        from scipy.spatial import cKDTree

        if not isinstance(dims, dict) or "points" not in dims or "radius" not in dims:
            raise InputError(f"{where}.dims: a point cloud needs 'points' (K, 3) and 'radius'")
        try:
            pts = np.asarray(dims["points"], dtype=float)
            self.radius = float(dims["radius"])
        except (TypeError, ValueError):
            raise InputError(f"{where}.dims: points must be a (K, 3) array of numbers and radius a number") from None
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise InputError(f"{where}.dims.points: expected a non-empty (K, 3) array, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            row = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
            raise InputError(f"{where}.dims.points: non-finite point at row {row}")
        if not (np.isfinite(self.radius) and self.radius >= 0):
            raise InputError(f"{where}.dims.radius: expected a finite point radius >= 0 (m), got {dims['radius']!r}")
        self.tree = cKDTree(pts)
        self.lo, self.hi = pts.min(axis=0), pts.max(axis=0)
        self.n_points = len(pts)
        h, hb = float(field_spacing), float(bucket_spacing)
        # the distance field: grid points from 2 h below the box to 2 h above it; the EDT of the snapped
        # points (0.4 s for 44 000 points over 1.2 x 1.6 x 1.1 m at 1.5 cm; a KD query per grid point
        # took 28 s)
        f_lo = self.lo - 2 * h
        self.field_shape = np.ceil((self.hi + 2 * h - f_lo) / h).astype(np.int64) + 1
        snap = np.rint((pts - f_lo) / h).astype(np.int64)
        self.eps = float(np.linalg.norm(pts - (f_lo + h * snap), axis=1).max())
        empty = np.ones(tuple(self.field_shape), dtype=bool)
        empty[snap[:, 0], snap[:, 1], snap[:, 2]] = False
        self.field = np.ascontiguousarray(distance_transform_edt(empty, sampling=h), dtype=np.float64).reshape(-1)
        # buckets over the box, points sorted by bucket (C order)
        self.bucket_shape = np.floor((self.hi - self.lo) / hb).astype(np.int64) + 1
        cell = np.minimum(np.floor((pts - self.lo) / hb).astype(np.int64), self.bucket_shape - 1)
        flat = (cell[:, 0] * self.bucket_shape[1] + cell[:, 1]) * self.bucket_shape[2] + cell[:, 2]
        order = np.argsort(flat, kind="stable")
        self.points = np.ascontiguousarray(pts[order])
        self.start = np.searchsorted(flat[order], np.arange(int(np.prod(self.bucket_shape)) + 1)).astype(np.int64)
        self.meta_f = np.concatenate([f_lo, [h], self.lo, [hb, self.radius], self.lo, self.hi, [self.eps]])

    def distances(self, P, R, t, workers):
        """Distance (N, K) from the world points P to the nearest point of the cloud, minus its radius."""
        L = (P - t) @ R
        d, _ = self.tree.query(L.reshape(-1, 3), k=1, workers=workers)
        return d.reshape(P.shape[:2]) - self.radius


def pack_clouds(clouds):
    """The clouds' arrays for the compiled kernels in two buffers: ints ``(n clouds, n starts,
    meta_i (C, 8), start, n field values)``, floats ``(meta_f (C, 16), D, points)``."""
    mi, mf, D, start, pts = [], [], [], [], []
    d_off = s_off = p_off = 0
    for c in clouds:
        mi.append(np.concatenate([c.field_shape, c.bucket_shape, [d_off, s_off]]))
        mf.append(c.meta_f)
        D.append(c.field)
        start.append(c.start[:-1] + p_off)
        pts.append(c.points)
        d_off += len(c.field)
        s_off += len(c.start) - 1
        p_off += len(c.points)
    start.append(np.array([p_off]))
    start = np.concatenate(start).astype(np.int64)
    ci = np.concatenate([[len(clouds), len(start)], np.array(mi, dtype=np.int64).reshape(-1), start, [d_off]])
    cf = np.concatenate([np.array(mf, dtype=float).reshape(-1)] + D + [p.reshape(-1) for p in pts])
    return ci.astype(np.int64), cf.astype(np.float64)


# ---------------------------------------------------------------------- the checker

class ExactBallChecker:
    """Exact, compiled check of a ball cover of ``robot`` against ``obstacles`` (see the module notes).

    Parameters: ``obstacles`` -- objects with ``shape`` (box | sphere | cylinder | capsule | points),
    ``dims`` (box ``size`` (3,), sphere ``radius``, cylinder / capsule ``radius`` and ``length`` along
    local z; points: ``points`` (K, 3) in the obstacle frame and ``radius`` per point) and ``pose0``
    (used when ``poses`` is None); ``margin`` (m) -- collision when closer than this (eq. 1);
    ``cover`` -- ``(joints, offsets, radii)``, default ``ball_chain(robot, ball_spacing)``, or with
    ``mesh_tolerance > 0`` on an arm with collision meshes the leaves of the workspace model's ball
    tree (:func:`~fastron_ompl.geometry.balls.tight_leaves`: every mesh, box and cylinder under its
    tight cover, every ball within ``mesh_tolerance`` of the solid), the fixed base covered the same way;
    ``base`` -- None (the fixed base's status from its balls) or a ground-truth checker
    (:class:`~fastron_ompl.geometry.collision.GroundTruthChecker`) that decides it on the base's own
    geometry at every :meth:`set_poses` (a mesh arm's base stands on the table: the UR5's is 5 mm above
    it, so a cover reaching 8 mm beyond it would make every configuration collide);
    ``group_size`` -- balls per culling group; ``workers`` -- threads of the KD-tree (cloud set-up, distances);
    ``cloud_spacing`` -- (distance field, bucket) spacings of the clouds' index (m); ``grid_cell`` (m),
    ``grid_min_obstacles`` -- with at least that many primitives, a uniform grid over the arm's reach
    (rebuilt by :meth:`set_poses`) lists the obstacles near each link chunk, so a chunk is not
    measured against every obstacle of a cluttered scene.

    Attributes: ``cover_`` (joints, offsets, radii as given), ``n_balls``, ``cover_tolerance_`` (m: how far
    the cover reaches beyond the arm's primitives at most, :func:`cover_tolerance`; a configuration
    whose arm is farther than ``cover_tolerance_ + margin`` from every obstacle is always free here),
    ``ball_tolerance_`` (per ball), ``base_collides_``, ``n_checks`` (configurations / ball rows checked).

    Protocols: the OMPL adapters' model (``collision_probability``, ``clearance``), the ground-truth
    checker's label interface (``collides``, ``labels``, ``ball_collisions``, ``base_collides``,
    ``set_poses``, ``with_margin``, ``n_checks``), so it can label the workspace model's training.
    Bad input raises :class:`~fastron_ompl.errors.InputError` naming the field.
    """

    def __init__(self, robot, obstacles, poses=None, margin: float = 0.0, cover=None, ball_spacing: float = 0.02,
                 group_size: int = 8, workers: int = 1, cloud_spacing=(0.015, 0.03), grid_cell: float = 0.1,
                 grid_min_obstacles: int = 16, mesh_tolerance: float = 0.0, base=None):
        if not (np.isfinite(margin) and margin >= 0):
            raise InputError(f"margin: expected a finite distance >= 0 (m), got {margin}")
        if isinstance(group_size, bool) or int(group_size) < 1:
            raise InputError(f"group_size: expected a positive integer, got {group_size!r}")
        self.robot = robot
        self.obstacles = list(obstacles)
        self.margin = float(margin)
        self.ball_spacing = float(ball_spacing)
        self.group_size = int(group_size)
        self.workers = int(workers)
        try:
            self.cloud_spacing = tuple(float(v) for v in cloud_spacing)
        except (TypeError, ValueError):
            raise InputError(f"cloud_spacing: expected (field, bucket) spacings in metres, got {cloud_spacing!r}") from None
        if len(self.cloud_spacing) != 2 or not all(np.isfinite(v) and v > 0 for v in self.cloud_spacing):
            raise InputError(f"cloud_spacing: expected (field, bucket) spacings > 0 in metres, got {cloud_spacing!r}")
        if not (np.isfinite(grid_cell) and grid_cell > 0):
            raise InputError(f"grid_cell: expected a cell size > 0 in metres, got {grid_cell!r}")
        self.grid_cell, self.grid_min_obstacles = float(grid_cell), int(grid_min_obstacles)
        if not (np.isfinite(mesh_tolerance) and mesh_tolerance >= 0):
            raise InputError(f"mesh_tolerance: expected a distance >= 0 in metres, got {mesh_tolerance}")
        self.mesh_tolerance = float(mesh_tolerance)
        # the workspace model's condition for its ball tree (WorkspaceFastron): the same cover here
        tight = self.mesh_tolerance > 0 and any(p.shape == "mesh" and p.joint != 0 for p in robot.primitives)
        if base is not None and not (hasattr(base, "base_collides") and hasattr(base, "with_margin")):
            raise InputError(f"base: expected None or a ground-truth checker (base_collides, with_margin), "
                             f"got {type(base).__name__}")
        # a private copy at this checker's margin: set_poses moves it with this checker, not the caller's
        self._base_checker = base.with_margin(self.margin) if base is not None else None
        self.n_checks = 0
        self.n_obs = len(self.obstacles)
        self.prim_joint = np.array([p.joint for p in robot.primitives])
        # obstacles: primitives go to the compiled kernel, clouds to KD-trees
        prim_idx: list[int] = []
        cloud_idx: list[int] = []
        kinds, prms, self._clouds = [], [], []
        for k, o in enumerate(self.obstacles):
            where = f"obstacles[{k}] ({getattr(o, 'name', k)})"
            shape: Any = getattr(o, "shape", None)    # unvalidated until primitive_params
            if shape == "points":
                cloud_idx.append(k)
                self._clouds.append(_Cloud(getattr(o, "dims", None), where, *self.cloud_spacing, workers=self.workers))
            else:
                prms.append(primitive_params(shape, getattr(o, "dims", {}), where))
                kinds.append(PRIMITIVE_SHAPES[shape])
                prim_idx.append(k)
        self._prim_idx = np.array(prim_idx, dtype=np.int64)
        self._cloud_idx = np.array(cloud_idx, dtype=np.int64)
        self._cl = pack_clouds(self._clouds)
        self._kind = np.array(kinds, dtype=np.int64)
        self._prm = np.array(prms, dtype=float).reshape(-1, 3)
        # bounding radii about the obstacle origins (box: half diagonal; cylinder: hypot; capsule: h + r)
        p0, p1 = self._prm[:, 0], self._prm[:, 1]
        self._obs_br = np.select([self._kind == 0, self._kind == 1, self._kind == 2],
                                 [np.linalg.norm(self._prm, axis=1), p0, np.hypot(p0, p1)], p0 + p1) + 1e-9
        # the cover, grouped for the kernel
        bounded = None     # balls whose reach beyond the solid is known (a tight cover's: mesh_tolerance)
        if cover is None and tight:
            *cover, bounded = tight_leaves([p for p in robot.primitives if p.joint != 0], self.ball_spacing,
                                           self.mesh_tolerance)
        elif cover is None:
            cover = ball_chain(robot, self.ball_spacing)
        joints, offsets, radii = check_cover(cover, robot)
        self.cover_ = (joints, offsets, radii)
        order, self._groups, self._chunks = group_balls(joints, offsets, radii, self.group_size)
        self._order = order                     # kernel position -> cover index
        self._joints = np.ascontiguousarray(joints[order])
        self._offsets = np.ascontiguousarray(offsets[order])
        self._radii = np.ascontiguousarray(radii[order])
        if bounded is None:
            self.ball_tolerance_ = cover_tolerance(robot, joints, offsets, radii)
        else:   # a mesh's nearest vertex would overstate it by its triangles' size (14 cm on the UR5)
            self.ball_tolerance_ = np.full(len(radii), self.mesh_tolerance)
            rest = ~bounded
            if rest.any():
                self.ball_tolerance_[rest] = cover_tolerance(robot, joints[rest], offsets[rest], radii[rest])
        self.cover_tolerance_ = float(self.ball_tolerance_.max())
        # the fixed base, covered the same way (world = joint 0 frame)
        base_prims = [p for p in robot.primitives if p.joint == 0]
        if not base_prims:
            self._base = None
        elif tight:
            self._base = tight_leaves(base_prims, self.ball_spacing, self.mesh_tolerance)[:3]
        else:
            self._base = cover_primitives(base_prims, self.ball_spacing)
        self._lower = np.asarray(robot.lower, dtype=float)
        self._upper = np.asarray(robot.upper, dtype=float)
        self._pack()
        # the box every chunk centre stays in: the obstacle grid's extent
        _, uj, uc, _ = self._chunks
        boxes = [reach_box(robot, int(j), c) for j, c in zip(uj, uc)]
        self._reach_lo = np.min([b[0] for b in boxes], axis=0)
        self._reach_hi = np.max([b[1] for b in boxes], axis=0)
        self.set_poses(poses if poses is not None else [o.pose0 for o in self.obstacles])

    @classmethod
    def from_scene(cls, scene, robot=None, t: float = 0.0, margin: float = 0.0, **kw) -> ExactBallChecker:
        """The scene's obstacles at time ``t``; ``kw`` as for the constructor (``cover``, ``ball_spacing``...),
        ``ball_spacing`` and ``mesh_tolerance`` by default the scene's (``model``: the workspace model's
        cover). With a tight mesh cover the fixed base's status comes from coal (``base``)."""
        robot = robot if robot is not None else scene.build_robot()
        kw.setdefault("ball_spacing", scene.model.ball_spacing)
        kw.setdefault("mesh_tolerance", scene.model.mesh_tolerance)
        if kw["mesh_tolerance"] > 0 and any(p.joint == 0 for p in robot.primitives) and "base" not in kw:
            from fastron_ompl.geometry.collision import GroundTruthChecker

            kw["base"] = GroundTruthChecker.from_scene(scene, robot, t=t)
        return cls(robot, scene.obstacles, poses=scene.obstacle_poses(t), margin=margin, **kw)

    def with_margin(self, margin: float) -> ExactBallChecker:
        """The same checker (cover, KD-trees, poses shared) reporting collision closer than ``margin``."""
        if not (np.isfinite(margin) and margin >= 0):
            raise InputError(f"margin: expected a finite distance >= 0 (m), got {margin}")
        other = copy.copy(self)
        other.margin = float(margin)
        other.n_checks = 0
        if self._base_checker is not None:
            other._base_checker = self._base_checker.with_margin(margin)
        other.set_poses(self.poses)          # the obstacle grid and the base depend on the margin
        return other

    def posed(self, poses) -> ExactBallChecker:
        """The same checker (cover, KD-trees shared) at other obstacle poses: cheap, one per
        predicted instant of the replanning loop's horizon."""
        other = copy.copy(self)
        other.n_checks = 0
        other.set_poses(poses)          # (a shared base checker moves too; each copy keeps its verdict)
        return other

    def _pack(self):
        """The kernel's fixed arrays in two flat buffers (layout: :func:`fk_ball_check_packed`); the
        obstacle poses are appended to the float one by :meth:`set_poses`."""
        parents, revolute, axes, M_R, M_t, idx_q = self.robot._fk_arrays
        (gptr, gj, gc, gr), (uptr, uj, uc, ur) = self._groups, self._chunks
        nj, nb, ng, nu, no = len(parents), self.n_balls, len(gj), len(uj), len(self._kind)
        self._ib = np.concatenate([[nj, nb, ng, nu, no], parents, revolute.astype(np.int64), idx_q, self._joints,
                                   gptr, gj, uptr, uj, self._kind]).astype(np.int64)
        self._fb_fixed = np.concatenate([self._lower, self._upper, axes.reshape(-1), M_R.reshape(-1), M_t.reshape(-1),
                                         self._offsets.reshape(-1), self._radii, gc.reshape(-1), gr, uc.reshape(-1),
                                         ur, self._prm.reshape(-1)]).astype(np.float64)

    @property
    def n_balls(self) -> int:
        return len(self._radii)

    # ------------------------------------------------------------------ poses
    def set_poses(self, poses) -> None:
        """Place the obstacles: a list (or (O, 4, 4) array) of rigid 4x4 world poses, one per obstacle.
        Cheap (no rebuild): the hook for following moving obstacles every cycle."""
        T = check_poses(poses, self.n_obs)
        self.poses = list(T)
        # a new buffer each time (a with_margin copy keeps its own); the pose arrays are views into it
        no, nc = len(self._prim_idx), len(self._cloud_idx)
        n0 = len(self._fb_fixed)
        fb = np.empty(n0 + 12 * (no + nc) + 4)
        fb[:n0] = self._fb_fixed
        f = _fill_poses(T, self._prim_idx, fb, n0)
        f2 = _fill_poses(T, self._cloud_idx, fb, f)
        self._fb = fb
        self._oR, self._ot = fb[n0:n0 + 9 * no].reshape(no, 3, 3), fb[n0 + 9 * no:f].reshape(no, 3)
        self._cR, self._ct = fb[f:f + 9 * nc].reshape(nc, 3, 3), fb[f + 9 * nc:f2].reshape(nc, 3)
        self._build_grid(fb[f2:])
        self._cloud_T = [(T[k, :3, :3], T[k, :3, 3]) for k in self._cloud_idx]
        self._set_base()

    def _build_grid(self, gf):
        """The obstacle grid over the chunk centres' reach box (when there are at least
        ``grid_min_obstacles`` primitives): ``gf`` = (lo, cell) is written, the lists go to ``_gi``."""
        gf[:] = 0.0
        self._gi = np.zeros(3, dtype=np.int64)
        if len(self._kind) < self.grid_min_obstacles:
            return
        lo, hi = self._reach_lo, self._reach_hi
        shape = np.maximum(np.ceil((hi - lo) / self.grid_cell).astype(np.int64), 1)
        gf[:3], gf[3] = lo, self.grid_cell
        self._gi = build_obstacle_grid(self._ot, self._obs_br, float(self._chunks[3].max()) + self.margin,
                                       np.ascontiguousarray(lo), self.grid_cell, *map(int, shape))

    def _set_base(self):
        self.base_collides_ = False
        if self._base_checker is not None:
            self._base_checker.set_poses(self.poses)
            self.base_collides_ = bool(self._base_checker.base_collides())
        elif self._base is not None and self.n_obs:
            _, off, rad = self._base
            self.base_collides_ = bool(self._world_hits(off[None], rad).any())

    def base_collides(self) -> bool:
        """Does the fixed base touch an obstacle (then every configuration collides)."""
        return self.base_collides_

    # ------------------------------------------------------------------ queries
    def _check_Q(self, Q) -> np.ndarray:
        if type(Q) is np.ndarray and Q.ndim == 2 and Q.dtype == np.float64 and Q.flags.c_contiguous \
                and Q.shape[1] == self.robot.nq:
            return Q                                # the adapters' (1, nq) arrays: no copy, no checks
        Q = np.asarray(Q, dtype=float)
        if Q.ndim == 1:
            Q = Q[None, :]
        if Q.ndim != 2 or Q.shape[1] != self.robot.nq:
            Q = self.robot.check_q(Q, "Q")          # raises the error naming the shape
        return np.ascontiguousarray(Q)

    def _kernel(self, Q, mode):
        n = len(Q)
        hit = np.zeros(n, dtype=bool)
        balls = np.zeros((n, self.n_balls) if mode == MODE_BALLS else (1, 1), dtype=bool)
        dist = np.empty(n if mode == MODE_DISTANCE else 1)
        if fk_ball_check_packed(Q, self._ib, self._fb, *self._cl, self._gi, self.margin, mode, hit, balls, dist):
            self.robot.check_q(Q, "Q")              # raises the error that names the row
        return hit, balls, dist

    def _cloud_pass(self, Q, rows, mode, hit, balls, cR=None, ct=None):
        """The compiled clouds' pass (:func:`fk_cloud_check`) over ``Q[rows]`` (validated rows), at the
        checker's cloud poses unless ``cR``, ``ct`` are given."""
        if len(rows) and self._clouds:
            fk_cloud_check(Q, np.asarray(rows, dtype=np.int64), self._ib, self._fb, *self._cl,
                           self._cR if cR is None else cR, self._ct if ct is None else ct, self.margin, mode, hit,
                           balls)
        return hit

    def collides(self, Q) -> np.ndarray:
        """Boolean (N,): some ball of the cover (or the base) within ``margin`` of an obstacle."""
        Q = self._check_Q(Q)
        self.n_checks += len(Q)
        if self.base_collides_:
            self.robot.check_q(Q, "Q")
            return np.ones(len(Q), dtype=bool)
        hit, _, _ = self._kernel(Q, MODE_ANY)
        return hit

    def ball_hits(self, Q) -> np.ndarray:
        """Boolean (N, n_balls), in the cover's order: which ball collides (the base is not included;
        see ``base_collides_``). ``collides(Q) == ball_hits(Q).any(1) | base_collides_``."""
        Q = self._check_Q(Q)
        self.n_checks += len(Q)
        _, balls, _ = self._kernel(Q, MODE_BALLS)
        out = np.empty_like(balls)
        out[:, self._order] = balls
        return out

    def labels(self, Q) -> np.ndarray:
        """Labels (N,) int8: +1 in collision, -1 free."""
        return np.where(self.collides(Q), 1, -1).astype(np.int8)

    def collision_probability(self, Q) -> np.ndarray:
        """The OMPL adapters' protocol: 1.0 where :meth:`collides`, else 0.0."""
        return self.collides(Q).astype(float)

    def min_distance(self, Q) -> np.ndarray:
        """Signed distance (N,) of the cover to the obstacles: min over balls and obstacles of
        ``d_O(c) - r`` (negative: penetration; no margin; ``-inf`` if the base collides). ``inf``
        without obstacles."""
        Q = self._check_Q(Q)
        self.n_checks += len(Q)
        _, _, dist = self._kernel(Q, MODE_DISTANCE)
        if self._clouds and len(Q):
            P = self.robot.points(Q, self._joints, self._offsets)
            for cloud, (R, t) in zip(self._clouds, self._cloud_T):
                dist = np.minimum(dist, (cloud.distances(P, R, t, self.workers) - self._radii).min(axis=1))
        if self.base_collides_:
            dist[:] = -np.inf
        return dist

    def clearance(self, Q) -> np.ndarray:
        """``min_distance - margin``: > 0 exactly where the configuration is free here."""
        return self.min_distance(Q) - self.margin

    # ------------------------------------------------------------------ label-source interface
    def _world_hits(self, P, radii):
        out = np.zeros(P.shape[:2], dtype=bool)
        if len(self._kind):
            world_balls_check(np.ascontiguousarray(P), np.ascontiguousarray(radii), self._kind, self._prm, self._oR,
                              self._ot, self.margin, out)
        if self._clouds:
            world_cloud_check(np.ascontiguousarray(P), np.ascontiguousarray(radii), *self._cl, self._cR, self._ct,
                              self.margin, out)
        return out

    def ball_collisions(self, P, radii) -> np.ndarray:
        """Boolean (N, K): does the ball of radius ``radii[k]`` centred at ``P[i, k]`` (world, metres)
        come within ``margin`` of an obstacle -- :meth:`GroundTruthChecker.ball_collisions`'s
        question, answered exactly; a row counts as one labelled configuration."""
        P, radii = check_balls(P, radii)
        self.n_checks += len(P)
        return self._world_hits(P, radii)

