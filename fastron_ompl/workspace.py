"""Workspace decomposition of the Fastron model: one 3-D Fastron per ball radius.

Every collision primitive of the arm is covered by a chain of balls on its long axis (spacing at
most ``ball_spacing``; the ball radius grows by the chord half-gap, so the chain contains the
primitive: a conservative cover). A ball of radius ``r`` centred at ``p`` touches an obstacle iff
``p`` lies in the obstacles grown by ``r`` -- a set in 3-D that does not depend on which link the
ball sits on. So all balls of one radius share one Fastron over the centre's world position (the
FK kernel of Das & Yip with a single point), trained on that radius's ball labels, and a
configuration collides when any of its balls does (OR, as for the per-link models).

A 3-D decision function is cheap to tabulate: after each fit every model's ``F`` (report eq. 1) and
kernel mass ``M = sum_j |alpha_j| k`` are splatted onto a regular grid of spacing ``grid_spacing``
(RBF terms below 1e-6 of their weight are skipped, as the dense query does), which keeps the margin
``u = (F - eps) / (M + eps)``; a query is the batched forward kinematics of the ball centres plus one
trilinear look-up per ball, with early exit. Query cost no longer grows with the support set.
The ``- eps`` (1e-3, in units of the weights) makes a ball far from every support point (``M -> 0``)
confidently free (``u -> -1``) instead of undecided (``F / M -> 0``): with 80 balls per
configuration, the max over balls of an undecided far field would hide how free the closest ball is.
"""
from __future__ import annotations

import numpy as np

from . import kernels
from .errors import InputError
from .fastron import ClassifierAnswers, Fastron

RADIUS_STEP = 5e-4   # ball radii are rounded up to this (m), so near-equal radii share a model
_EPS = 1e-3          # the margin's eps (as in Fastron.margin)
MAX_GRID_CELLS = 2e8  # all radii's grids together (float32: 0.8 GB)
MESH_MAX_BALLS = 24       # balls per collision mesh at most (query cost grows with the ball count)
MESH_RADIUS_STEP = 0.005  # m: mesh balls' radii rounded up to this (fewer radii, fewer models)
# radii of a tight mesh cover, in units of its tolerance: one ladder for every link (one model per radius)
TIGHT_RADII = (1.0, 1.5, 2.25, 3.4, 5.0, 7.6, 11.4)


def ball_chain(robot, spacing: float):
    """Balls covering the robot's moving primitives: ``(joints, offsets, radii)`` (see
    :func:`cover_primitives`; the fixed base, joint 0, is left out)."""
    return cover_primitives([p for p in robot.primitives if p.joint != 0], spacing)


def cover_primitives(primitives, spacing: float):
    """Balls covering ``primitives`` (robot primitives): ``(joints, offsets, radii)``, each centre
    in its primitive's joint frame.

    Sphere: itself. Cylinder / capsule: balls on the axis from end to end, ``n >= 2`` at gap
    ``s <= spacing``, radius ``sqrt(r^2 + (s/2)^2)`` (covers the cylinder between two balls and its
    end discs). Box: the same along its longest edge, with the cross-section's half-diagonal as
    ``r``. Balls inside another ball of the same link are dropped (the end spheres of the Panda's
    capsules). Radii are rounded up to :data:`RADIUS_STEP`. Mesh: its cached conservative cover
    (:func:`mesh_ball_cover`).
    """
    joints, offsets, radii, _ = _ball_cover(primitives, spacing)
    return joints, offsets, radii


def mesh_ball_cover(p, spacing: float):
    """The :class:`~fastron_ompl.mesh_cover.MeshCover` of mesh primitive ``p`` used by the ball
    chains: pieces of at most ``spacing / 2``, slabs of ``1.5 * spacing``, at most
    :data:`MESH_MAX_BALLS` balls, radii in steps of :data:`MESH_RADIUS_STEP`."""
    from .mesh_cover import mesh_cover
    from .robot import mesh_triangles

    return mesh_cover(p.dims["vertices"], lambda: mesh_triangles(p), tolerance=0.5 * spacing, slab=1.5 * spacing,
                      max_balls=MESH_MAX_BALLS, radius_step=MESH_RADIUS_STEP, path=p.dims.get("path"))


def mesh_tight_cover(p, tolerance: float):
    """The :func:`~fastron_ompl.mesh_cover.tight_cover` of primitive ``p`` (a mesh, or a box or
    cylinder as its enclosing triangle mesh): every ball within ``tolerance`` of the solid, radii
    from :data:`TIGHT_RADII` x ``tolerance``."""
    from .mesh_cover import primitive_mesh, tight_cover
    from .robot import mesh_triangles

    if p.shape == "mesh":
        V, T, path = p.dims["vertices"], (lambda: mesh_triangles(p)), p.dims.get("path")
    else:
        (V, T), path = primitive_mesh(p.shape, p.dims), None
    return tight_cover(V, T, tolerance, tolerance * np.array(TIGHT_RADII), max_edge=min(0.002, 0.5 * tolerance),
                       path=path)


def ball_tree(robot, spacing: float, mesh_tolerance: float, n_parents: int = MESH_MAX_BALLS):
    """A two-level ball cover of the robot's moving primitives: ``(joints, offsets, radii, parent)``.

    Spheres and capsules: their chains (:func:`cover_primitives`), leaves. Meshes, boxes and
    cylinders: their tight cover (:func:`mesh_tight_cover`, every ball within ``mesh_tolerance`` of
    the solid) as children, grouped in at most ``n_parents`` parent balls each, each holding its children
    (:func:`~fastron_ompl.mesh_cover.group_cover`). Top balls (``parent == -1``) come first, then the
    children, grouped by parent. A query visits a parent's children only where the parent is
    predicted to collide, so the tight cover costs little more than the coarse one far from obstacles."""
    from .mesh_cover import group_cover

    if not (np.isfinite(mesh_tolerance) and mesh_tolerance > 0):
        raise InputError(f"mesh_tolerance: expected a distance > 0 in metres, got {mesh_tolerance}")
    moving = [p for p in robot.primitives if p.joint != 0]
    # boxes and cylinders too (their chains' end balls reach a radius beyond the end faces):
    # tight covers of their triangle meshes; spheres and capsules keep their chains
    tight = [p for p in moving if p.shape in ("mesh", "box", "cylinder")]
    j, o, r, _ = _ball_cover([p for p in moving if p.shape not in ("mesh", "box", "cylinder")], spacing)
    top = [(int(a), b, float(c)) for a, b, c in zip(j, o, r)]
    kids = []    # (joint, offset, radius, top index)
    for p in tight:
        cov = mesh_tight_cover(p, mesh_tolerance)
        c, R = p.placement[:3, 3], p.placement[:3, :3]
        C = cov.centres @ R.T + c
        pc, pr, grp = group_cover(C, cov.radii, n_parents, MESH_RADIUS_STEP)
        base = len(top)
        top += [(p.joint, pc[k], float(pr[k])) for k in range(len(pr))]
        kids += [(p.joint, C[i], float(cov.radii[i]), base + int(grp[i])) for i in range(len(C))]
    kids.sort(key=lambda b: b[3])
    balls = top + [b[:3] for b in kids]
    joints = np.array([b[0] for b in balls], dtype=np.int64)
    offsets = np.array([b[1] for b in balls], dtype=float).reshape(-1, 3)
    # children keep their ladder radii (shared by every mesh already; rounding up would break both
    # the tolerance and the parents' hold on them)
    radii = np.array([np.ceil(b[2] / RADIUS_STEP - 1e-6) * RADIUS_STEP for b in top] + [b[2] for b in kids])
    parent = np.array([-1] * len(top) + [b[3] for b in kids], dtype=np.int64)
    return joints, offsets, radii, parent


def _robot_cover(robot, spacing: float):
    """Every primitive of ``robot`` covered, the fixed base included, with each ball's primitive
    index into ``robot.primitives`` (for self-collision: a ball stays unless its own primitive's
    ball holds it)."""
    return _ball_cover(robot.primitives, spacing, per_primitive=True)


def _ball_cover(primitives, spacing: float, per_primitive: bool = False):
    """:func:`cover_primitives` plus the index into ``primitives`` of every ball's primitive
    (``per_primitive``: a ball is dropped only when a ball of its own primitive holds it)."""
    if not (np.isfinite(spacing) and spacing > 0):
        raise InputError(f"ball_spacing: expected a distance > 0 in metres, got {spacing}")
    balls = []   # (joint, centre in joint frame, radius, primitive)
    for gi, p in enumerate(primitives):
        c, R = p.placement[:3, 3], p.placement[:3, :3]
        if p.shape == "mesh":
            cover = mesh_ball_cover(p, spacing)
            for cc, rr in zip(cover.centres, cover.radii):
                balls.append((p.joint, c + R @ cc, float(rr), gi))
            continue
        if p.shape == "sphere":
            balls.append((p.joint, c, p.dims["radius"], gi))
            continue
        if p.shape in ("cylinder", "capsule"):
            axis, length, r = R[:, 2], p.dims["length"], p.dims["radius"]
        else:  # box
            size = np.asarray(p.dims["size"], dtype=float)
            k = int(np.argmax(size))
            axis, length = R[:, k], size[k]
            r = 0.5 * float(np.linalg.norm(np.delete(size, k)))
        n = max(2, int(np.ceil(length / spacing - 1e-9)) + 1)
        gap = length / (n - 1)
        rho = float(np.hypot(r, gap / 2))
        for t in np.linspace(-length / 2, length / 2, n):
            balls.append((p.joint, c + t * axis, rho, gi))
    keep = []
    for i, (ji, ci, ri, pi) in enumerate(balls):
        # for self-collision a ball stays unless a ball of its own primitive holds it
        inside = any(j != i and jj == ji and (not per_primitive or pj == pi)
                     and np.linalg.norm(ci - cj) + ri <= rj + 1e-9 and (ri < rj or j < i)
                     for j, (jj, cj, rj, pj) in enumerate(balls))
        if not inside:
            keep.append(i)
    joints = np.array([balls[i][0] for i in keep], dtype=np.int64)
    offsets = np.array([balls[i][1] for i in keep], dtype=float).reshape(-1, 3)
    radii = np.array([np.ceil(balls[i][2] / RADIUS_STEP - 1e-6) * RADIUS_STEP for i in keep])
    prims = np.array([balls[i][3] for i in keep], dtype=np.int64)
    return joints, offsets, radii, prims


def reach_box(robot, joint: int, offset) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box certain to contain the point ``offset`` (frame ``joint``) in every
    configuration: centred on the first moving joint's origin (fixed in the world), half-width the
    sum of the link translations below it plus prismatic travel plus ``|offset|``."""
    chain = robot.ancestors[joint]          # from the base's child (its placement is in the world) out
    centre = robot._M_t[chain[0]]
    rho = float(np.linalg.norm(offset))
    for i in chain[1:]:
        rho += float(np.linalg.norm(robot._M_t[i]))
    for i in chain:
        if robot._kind[i][0] == "P":
            k = robot._idx_q[i]
            rho += max(abs(robot.lower[k]), abs(robot.upper[k]))
    return centre - rho, centre + rho


class WorkspaceFastron(ClassifierAnswers):
    """One 3-D :class:`Fastron` (RBF, ``gamma`` in 1/m^2) per ball radius; same estimator interface
    as :class:`~fastron_ompl.per_link.PerLinkFastron`.

    ``fit(Q, Y)`` / ``update(Q, Y)`` take configurations and per-ball labels ``Y`` (N, n_balls) from
    :meth:`labels_from_checker`. Each model trains on at most ``max_points`` (ball centre, label)
    rows per call, drawn with ``random_state``; an update keeps every row the current model gets
    wrong first. Support points remember the configuration they came from (``support_``), so
    active learning samples around support configurations as for the other models.

    Learned attributes: ``models_`` (radius index -> Fastron), ``radii_``, ``grids_``,
    ``ball_order_`` (query order, set by ``fit``), ``base_collides_``, ``threshold_`` (operating
    point on the margin, or None).
    """

    def __init__(self, robot, gamma: float = 300.0, beta: float = 100.0, kernel: str = "rbf",
                 max_updates: int = 20000, max_support_points: int = 5000, memory: int = 0,
                 conflict_kernel: float = 1.0, ball_spacing: float = 0.02, grid_spacing: float = 0.02,
                 max_points: int = 40000, random_state: int = 0, mesh_tolerance: float = 0.0):
        if kernel != "rbf":
            raise InputError(f"kernel: the workspace model tabulates RBF terms within their cutoff; "
                             f"expected 'rbf', got {kernel!r}")
        if not (np.isfinite(grid_spacing) and grid_spacing > 0):
            raise InputError(f"grid_spacing: expected a distance > 0 in metres, got {grid_spacing}")
        if isinstance(max_points, bool) or int(max_points) < 1:
            raise InputError(f"max_points: expected a positive integer, got {max_points!r}")
        self.robot = robot
        self.gamma, self.beta, self.kernel = float(gamma), float(beta), kernel
        self.max_updates, self.max_support_points = int(max_updates), int(max_support_points)
        self.memory, self.conflict_kernel = int(memory), float(conflict_kernel)
        self.ball_spacing, self.grid_spacing = float(ball_spacing), float(grid_spacing)
        self.max_points, self.random_state = int(max_points), int(random_state)
        self.mesh_tolerance = float(mesh_tolerance)
        self._rng = np.random.default_rng(self.random_state)
        if self.mesh_tolerance > 0 and any(p.shape == "mesh" and p.joint != 0 for p in robot.primitives):
            self.ball_joints, self.ball_offsets, self.ball_radii, self.ball_parent = ball_tree(
                robot, self.ball_spacing, self.mesh_tolerance)
        else:
            if not (np.isfinite(self.mesh_tolerance) and self.mesh_tolerance >= 0):
                raise InputError(f"mesh_tolerance: expected a distance >= 0 in metres, got {mesh_tolerance}")
            self.ball_joints, self.ball_offsets, self.ball_radii = ball_chain(robot, self.ball_spacing)
            self.ball_parent = np.full(len(self.ball_radii), -1, dtype=np.int64)
        if len(self.ball_radii) == 0:
            raise InputError("robot: no moving collision primitive to cover with balls")
        self.radii_, self.ball_group = np.unique(self.ball_radii, return_inverse=True)
        self.ball_group = self.ball_group.astype(np.int64)
        self.models_ = {g: Fastron(gamma=gamma, beta=beta, kernel="rbf", max_updates=max_updates,
                                   max_support_points=max_support_points, memory=memory,
                                   conflict_kernel=conflict_kernel, features=_BallCentres())
                        for g in range(len(self.radii_))}
        self.base_collides_ = False
        self.threshold_ = None
        self.set_ball_order(np.arange(self.n_balls))
        self._self_check = SelfCheck(robot, self.ball_spacing)
        # one grid per radius, covering every position its balls can reach
        lo, hi = [], []
        for g in range(len(self.radii_)):
            boxes = [reach_box(robot, int(j), o) for j, o in
                     zip(self.ball_joints[self.ball_group == g], self.ball_offsets[self.ball_group == g])]
            lo.append(np.min([b[0] for b in boxes], axis=0) - self.grid_spacing)
            hi.append(np.max([b[1] for b in boxes], axis=0) + self.grid_spacing)
        self._grid_lo = np.array(lo)
        self._grid_shape = (np.ceil((np.array(hi) - self._grid_lo) / self.grid_spacing).astype(np.int64) + 1)
        cells = float(np.prod(self._grid_shape.astype(float), axis=1).sum())
        if cells > MAX_GRID_CELLS:
            raise InputError(f"grid_spacing: {self.grid_spacing} m needs {cells:.3g} grid cells for this arm's reach, "
                             f"more than {MAX_GRID_CELLS:.0e}; use a coarser grid")

    # ------------------------------------------------------------------ data
    def get_params(self) -> dict:
        return {"gamma": self.gamma, "beta": self.beta, "kernel": self.kernel, "max_updates": self.max_updates,
                "max_support_points": self.max_support_points, "memory": self.memory,
                "conflict_kernel": self.conflict_kernel, "ball_spacing": self.ball_spacing,
                "grid_spacing": self.grid_spacing, "max_points": self.max_points,
                "random_state": self.random_state, "mesh_tolerance": self.mesh_tolerance}

    @property
    def n_balls(self) -> int:
        return len(self.ball_radii)

    def ball_centres(self, Q) -> np.ndarray:
        """World positions (N, n_balls, 3) of the ball centres (one batched FK pass)."""
        Q = self.robot.check_q(Q, "Q", check_limits=False)
        return self.robot.points(Q, self.ball_joints, self.ball_offsets)

    def labels_from_checker(self, checker, Q) -> np.ndarray:
        """Per-ball labels (N, n_balls) in +1/-1 from ``checker``, and the base status as a side effect.

        ``checker``: a label source with ``ball_collisions(P, radii)`` and ``base_collides()`` -- the
        ground-truth checker (coal / fcl) or the :class:`~fastron_ompl.exact_balls.ExactBallChecker`."""
        Q = self.robot.check_q(Q, "Q")
        self.base_collides_ = bool(checker.base_collides())
        out = np.empty((len(Q), self.n_balls), dtype=np.int8)
        step = max(1, int(4e6 // max(self.n_balls, 1)))     # bounded memory for the centres of a tight cover
        for a in range(0, len(Q), step):
            P = self.robot.points(Q[a:a + step], self.ball_joints, self.ball_offsets)
            out[a:a + step] = np.where(checker.ball_collisions(P, self.ball_radii), 1, -1)
        return out

    def _rows(self, Q, Y, g, first=None):
        """(configuration, centre, label) rows of radius ``g``'s balls, at most ``max_points``: every
        ``first`` row (a callable of the candidate rows' centres and labels), then a uniform draw.
        A child ball's rows are those whose parent collides: elsewhere the parent answers for it."""
        cols = np.flatnonzero(self.ball_group == g)
        par = self.ball_parent[cols]
        valid = np.ones((len(Q), len(cols)), dtype=bool)
        kid = par >= 0
        if kid.any():
            valid[:, kid] = Y[:, par[kid]] > 0
        i, c = np.nonzero(valid)
        R, t = self.robot.joint_transforms(Q)
        k = cols[c]
        j = self.ball_joints[k]

        def centres(sel):
            return t[i[sel], j[sel]] + np.einsum("nab,nb->na", R[i[sel], j[sel]], self.ball_offsets[k[sel]])

        y = Y[i, k]
        if first is None:
            pick = self._sample(len(y), np.zeros(len(y), dtype=bool))
            X = centres(pick)
        else:
            X = centres(slice(None))
            pick = self._sample(len(y), first(X, y))
            X = X[pick]
        return Q[i[pick]], X, y[pick]

    def _check_Y(self, Q, Y):
        Q = self.robot.check_q(Q, "Q")
        Y = np.asarray(Y)
        if Y.shape != (len(Q), self.n_balls):
            raise InputError(f"y: expected per-ball labels of shape {(len(Q), self.n_balls)}, got {Y.shape}")
        return Q, Y

    # ------------------------------------------------------------------ training
    def fit(self, Q, Y) -> "WorkspaceFastron":
        Q, Y = self._check_Y(Q, Y)
        self.set_ball_order(collision_first_order(Y > 0))
        for g, m in self.models_.items():
            Qg, Xg, yg = self._rows(Q, Y, g)
            m.fit(Qg, yg, X=Xg)
        self._tabulate()
        return self

    def update(self, Q, Y, support_labels=None) -> "WorkspaceFastron":
        """Warm-start update; ``support_labels``: dict radius index -> labels of its support points."""
        if not hasattr(self, "grids_"):
            return self.fit(Q, Y)
        Q, Y = self._check_Y(Q, Y)
        for g, m in self.models_.items():
            Qg, Xg, yg = self._rows(Q, Y, g, first=lambda X, y, g=g: (self._group_margin(g, X) > 0) != (y > 0))
            sl = None if support_labels is None else support_labels[g]
            m.update(Qg, yg, support_labels=sl, X=Xg)
        self._tabulate()
        return self

    def set_ball_order(self, order) -> None:
        """The order queries visit the balls in (``ball_order_``): a row stops at its first colliding
        ball, so balls that often collide go first (:func:`collision_first_order`)."""
        order = np.asarray(order, dtype=np.int64)
        if sorted(order.tolist()) != list(range(self.n_balls)):
            raise InputError(f"ball_order: expected a permutation of the {self.n_balls} balls")
        self.ball_order_ = order
        # the tree in that order: top balls, each with its children (in the same order) after it
        rank = np.empty(self.n_balls, dtype=np.int64)
        rank[order] = np.arange(self.n_balls)
        top = order[self.ball_parent[order] < 0]
        kids = np.flatnonzero(self.ball_parent >= 0)
        pos = np.empty(self.n_balls, dtype=np.int64)
        pos[top] = np.arange(len(top))
        kids = kids[np.lexsort((rank[kids], pos[self.ball_parent[kids]]))]
        ptr = np.searchsorted(pos[self.ball_parent[kids]], np.arange(len(top) + 1)).astype(np.int64)
        self._q_balls = (self.ball_joints[top], np.ascontiguousarray(self.ball_offsets[top]), self.ball_group[top],
                         ptr, self.ball_joints[kids], np.ascontiguousarray(self.ball_offsets[kids]),
                         self.ball_group[kids])

    def _sample(self, n, first) -> np.ndarray:
        """At most ``max_points`` row indices: every ``first`` row, then a uniform draw of the rest."""
        must = np.flatnonzero(first)
        rest = np.flatnonzero(~first)
        room = self.max_points - len(must)
        if room <= 0:
            return np.sort(self._rng.choice(must, self.max_points, replace=False))
        if len(rest) > room:
            rest = self._rng.choice(rest, room, replace=False)
        return np.sort(np.concatenate([must, rest]))

    def _tabulate(self):
        """Splat every model's F and kernel mass onto its grid; keep ``u = (F - eps) / (M + eps)``."""
        grids, offsets, start = [], [0], 0
        for g in range(len(self.radii_)):
            m = self.models_[g]
            shape = self._grid_shape[g]
            F = np.zeros(int(np.prod(shape)), dtype=np.float32)
            M = np.zeros_like(F)
            kernels.splat_rbf(np.ascontiguousarray(m.support_features_, dtype=np.float64),
                              np.asarray(m.alpha_, dtype=np.float64), self.gamma, self._grid_lo[g],
                              self.grid_spacing, shape, F, M)
            grids.append((F - np.float32(_EPS)) / (M + np.float32(_EPS)))
            start += F.size
            offsets.append(start)
        self.grids_ = np.concatenate(grids)
        self._grid_ptr = np.array(offsets, dtype=np.int64)

    # ------------------------------------------------------------------ queries
    @property
    def n_support_(self) -> int:
        return sum(m.n_support_ for m in self.models_.values())

    def support_configurations(self) -> np.ndarray:
        return np.vstack([m.support_ for m in self.models_.values()])

    def _group_margin(self, g, X) -> np.ndarray:
        """Tabulated margin of radius ``g``'s model at centres ``X`` (K, 3)."""
        P = np.asarray(X, dtype=np.float64).reshape(-1, 1, 3)
        out = np.empty(len(P))
        return self._lookup(P, np.full(1, g, dtype=np.int64), np.inf, out)

    def _lookup(self, P, group, stop_above, out):
        return kernels.grid_max(P, group, self.grids_, self._grid_ptr, self._grid_lo, self._grid_shape,
                                self.grid_spacing, stop_above, out)

    def _query(self, Q, stop_above: float) -> np.ndarray:
        """max over balls of the tabulated margin per configuration (a row stops above ``stop_above``)."""
        self._check_fitted()
        if not (type(Q) is np.ndarray and Q.dtype == np.float64 and Q.ndim == 2 and Q.shape[1] == self.robot.nq
                and Q.flags.c_contiguous and kernels.COMPILED):
            Q = self.robot.check_q(Q, "Q", check_limits=False)
        if self.base_collides_:
            return np.ones(len(Q))
        if not kernels.COMPILED:  # pragma: no cover
            leaf = np.flatnonzero(~np.isin(np.arange(self.n_balls), self.ball_parent))   # every child, no parent
            return self._lookup(self.ball_centres(Q)[:, leaf], self.ball_group[leaf], stop_above, np.empty(len(Q)))
        # FK and look-ups in one compiled call (it also spots non-finite rows): for one state the
        # call overhead is most of the cost. A parent at most min(0, stop) answers for its children.
        out = np.empty(len(Q))
        if kernels.fk_grid_max(np.ascontiguousarray(Q), *self.robot._fk_arrays, *self._q_balls, self.grids_,
                               self._grid_ptr, self._grid_lo, self._grid_shape, self.grid_spacing,
                               min(0.0, stop_above), stop_above, out):
            self.robot.check_q(Q, "Q", check_limits=False)   # raises the error that names the row
        if self._self_check.n_pairs:
            out[self._self_check.collides(Q)] = 1.0        # self-collision: exact on the ball covers
        return out

    def margin(self, Q) -> np.ndarray:
        """max over balls of the tabulated normalised margin (> 0: collision); 1 if the base collides."""
        return self._query(Q, np.inf)

    decision_function = margin

    def collides(self, Q) -> np.ndarray:
        """Boolean (N,): some ball's margin above 0 (or above ``threshold_``); stops at the first."""
        thr = 0.0 if self.threshold_ is None else float(self.threshold_)
        return self._query(Q, thr) > thr

    def _check_fitted(self):
        if not hasattr(self, "grids_"):
            raise InputError("model: not fitted yet (call fit first)")


class SelfCheck:
    """Self-collision of a robot on its ball covers, exact and conservative: primitives ``a``, ``b``
    of a pair in ``robot.self_pairs`` collide when a ball of ``a`` and a ball of ``b`` overlap.

    Self-collision depends on the configuration only, not on the world, so the models do not learn
    it: the workspace model ORs this check into its answer (margin 1 where it hits), fused with FK in
    one compiled call. A pair is first tested on the bounding balls of its two primitives' balls.
    Base primitives (joint 0) are covered too here, as they can be hit by the arm. Pairs whose
    covers overlap where their meshes do not, at the reference configuration, are not checked
    (``unchecked_pairs``; see :meth:`_drop_overlapping`).
    """

    def __init__(self, robot, spacing: float):
        self.robot = robot
        pairs = np.asarray(getattr(robot, "self_pairs", np.zeros((0, 2))), dtype=np.int64).reshape(-1, 2)
        self.unchecked_pairs = np.zeros((0, 2), dtype=np.int64)
        self.n_pairs = len(pairs)
        if not self.n_pairs:
            return
        pairs = self._drop_overlapping(robot, pairs, spacing)
        self.n_pairs = len(pairs)
        if not self.n_pairs:
            return
        j, o, r, prim = _robot_cover(robot, spacing)
        order = np.argsort(prim, kind="stable")
        j, o, r, prim = j[order], o[order], r[order], prim[order]
        n_prim = len(robot.primitives)
        self.ptr = np.searchsorted(prim, np.arange(n_prim + 1)).astype(np.int64)
        self.ball_joint, self.ball_offset, self.ball_radius = j, np.ascontiguousarray(o), r
        # bounding ball of each primitive's balls, in its joint frame
        bj = np.zeros(n_prim, dtype=np.int64)
        bo = np.zeros((n_prim, 3))
        br = np.zeros(n_prim)
        for k in range(n_prim):
            a, b = self.ptr[k], self.ptr[k + 1]
            if b > a:
                bj[k] = j[a]
                bo[k] = 0.5 * (o[a:b].min(axis=0) + o[a:b].max(axis=0))
                br[k] = float((np.linalg.norm(o[a:b] - bo[k], axis=1) + r[a:b]).max())
        self.bound_joint, self.bound_offset, self.bound_radius = bj, bo, br
        self.pair_a, self.pair_b = pairs[:, 0].copy(), pairs[:, 1].copy()

    def _drop_overlapping(self, robot, pairs, spacing):
        """Leave out (``unchecked_pairs``) the pairs whose covers overlap at the robot's reference
        configuration (0 clipped to the limits) where coal finds their meshes apart: there the covers
        cannot tell (the Z1's links two joints apart), and the check would call every configuration
        a collision. An SRDF that disables such pairs is the proper fix."""
        from .collision import GroundTruthChecker

        q0 = np.clip(np.zeros(robot.nq), robot.lower, robot.upper)
        saved = robot.self_pairs
        try:
            robot.self_pairs = pairs
            exact = GroundTruthChecker(robot, []).self_pair_collisions(q0)
        finally:
            robot.self_pairs = saved
        j, o, r, prim = _robot_cover(robot, spacing)
        P = robot.points(q0[None], j, o)[0]
        keep = []
        for k, (a, b) in enumerate(pairs):
            A, B = prim == a, prim == b
            d = np.linalg.norm(P[A][:, None] - P[B][None], axis=2)
            overlap = bool(np.any(d < r[A][:, None] + r[B][None]))
            keep.append(not (overlap and not exact[k]))
        keep = np.array(keep, dtype=bool)
        self.unchecked_pairs = pairs[~keep]
        return pairs[keep]

    def collides(self, Q) -> np.ndarray:
        """Boolean (N,): some pair's covers overlap (``Q`` validated by the caller)."""
        out = np.zeros(len(Q), dtype=np.bool_)
        if self.n_pairs:
            _fk_self_collide(np.ascontiguousarray(Q, dtype=float), *self.robot._fk_arrays, self.bound_joint,
                             self.bound_offset, self.bound_radius, self.ptr, self.ball_joint, self.ball_offset,
                             self.ball_radius, self.pair_a, self.pair_b, out)
        return out


def _point(R, t, j, off):
    x = t[0, j, 0] + R[0, j, 0, 0] * off[0] + R[0, j, 0, 1] * off[1] + R[0, j, 0, 2] * off[2]
    y = t[0, j, 1] + R[0, j, 1, 0] * off[0] + R[0, j, 1, 1] * off[1] + R[0, j, 1, 2] * off[2]
    z = t[0, j, 2] + R[0, j, 2, 0] * off[0] + R[0, j, 2, 1] * off[1] + R[0, j, 2, 2] * off[2]
    return x, y, z


def _fk_self_collide(Q, parents, revolute, axes, M_R, M_t, idx_q, bj, bo, br, ptr, j, o, r, pa, pb, out):
    nj = parents.shape[0]
    R = np.empty((1, nj, 3, 3))
    t = np.empty((1, nj, 3))
    for s in range(Q.shape[0]):
        kernels.joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
        hit = False
        for p in range(pa.shape[0]):
            a, b = pa[p], pb[p]
            xa, ya, za = _point(R, t, bj[a], bo[a])
            xb, yb, zb = _point(R, t, bj[b], bo[b])
            rr = br[a] + br[b]
            if (xa - xb) ** 2 + (ya - yb) ** 2 + (za - zb) ** 2 > rr * rr:
                continue
            for i in range(ptr[a], ptr[a + 1]):
                xi, yi, zi = _point(R, t, j[i], o[i])
                rb = r[i] + br[b]
                if (xi - xb) ** 2 + (yi - yb) ** 2 + (zi - zb) ** 2 > rb * rb:
                    continue
                for k in range(ptr[b], ptr[b + 1]):
                    xk, yk, zk = _point(R, t, j[k], o[k])
                    rk = r[i] + r[k]
                    if (xi - xk) ** 2 + (yi - yk) ** 2 + (zi - zk) ** 2 < rk * rk:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                break
        out[s] = hit


if kernels._nb is not None:
    _point = kernels._nb.njit(cache=True, nogil=True, inline="always")(_point)
    _fk_self_collide = kernels._nb.njit(cache=True, nogil=True)(_fk_self_collide)


def collision_first_order(Y) -> np.ndarray:
    """Balls in the order that ends the most colliding rows of ``Y`` (N, n_balls) bool soonest: greedy,
    each next ball the one that collides in most of the rows no earlier ball does."""
    Y = np.asarray(Y, dtype=bool)
    left = np.ones(len(Y), dtype=bool)
    rest = list(range(Y.shape[1]))
    order = []
    while rest:
        hits = Y[np.ix_(left, rest)].sum(axis=0)
        k = rest.pop(int(np.argmax(hits)))
        order.append(k)
        left &= ~Y[:, k]
    return np.array(order, dtype=np.int64)


class _BallCentres:
    """Feature map of one radius's model: ball centres in metres, passed in as ``X`` by the parent
    (a row is one ball of one configuration, so it cannot be recomputed from the configuration)."""

    name = "workspace"
    dim = 3

    def __call__(self, Q):
        raise InputError("workspace model: pass the ball centres as X (rows are balls, not configurations)")
