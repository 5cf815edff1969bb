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

from fastron_ompl.errors import InputError
from fastron_ompl.geometry import kinematics
from fastron_ompl.geometry.balls import _robot_cover, ball_chain, ball_tree, reach_box
from fastron_ompl.models import kernels
from fastron_ompl.models.base import RETRAIN, LearnedModel, check_params, digest, restore_flag
from fastron_ompl.models.fastron import Fastron

_EPS = 1e-3          # the margin's eps (as in Fastron.margin)
MAX_GRID_CELLS = 2e8  # all radii's grids together (float32: 0.8 GB)


class WorkspaceFastron(LearnedModel):
    """One 3-D :class:`Fastron` (RBF, ``gamma`` in 1/m^2) per ball radius; same estimator interface
    as :class:`~fastron_ompl.models.per_link.PerLinkFastron`.

    ``fit(Q, Y)`` / ``update(Q, Y)`` take configurations and per-ball labels ``Y`` (N, n_balls) from
    :meth:`labels_from_checker`. Each model trains on at most ``max_points`` (ball centre, label)
    rows per call, drawn with ``random_state``; an update keeps every row the current model gets
    wrong first. Support points remember the configuration they came from (``support_``), so
    active learning samples around support configurations as for the other models.

    Learned attributes: ``models_`` (radius index -> Fastron), ``radii_``, ``grids_``,
    ``ball_order_`` (query order, set by ``fit``), ``base_collides_``, ``threshold_`` (operating
    point on the margin, or None), ``saturated_`` (radius indices whose last fit or update ran
    out of ``max_support_points`` or ``max_updates``, see :meth:`saturation`).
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
        ground-truth checker (coal / fcl) or the :class:`~fastron_ompl.geometry.exact_balls.ExactBallChecker`."""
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
        A child ball's rows are those whose parent collides: elsewhere the parent answers for it. A
        radius whose balls are all children of parents that never collide in ``Q`` (one of the UR10's
        23) takes every row instead: its own labels, not an empty fit."""
        cols = np.flatnonzero(self.ball_group == g)
        par = self.ball_parent[cols]
        valid = np.ones((len(Q), len(cols)), dtype=bool)
        kid = par >= 0
        if kid.any():
            valid[:, kid] = Y[:, par[kid]] > 0
            if not valid.any():
                valid[:] = True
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
    def fit(self, Q, Y) -> WorkspaceFastron:
        Q, Y = self._check_Y(Q, Y)
        self.set_ball_order(collision_first_order(Y > 0))
        for g, m in self.models_.items():
            Qg, Xg, yg = self._rows(Q, Y, g)
            m.fit(Qg, yg, X=Xg)
        self._note_saturation()
        self._tabulate()
        return self

    def update(self, Q, Y, support_labels=None) -> WorkspaceFastron:
        """Warm-start update; ``support_labels``: dict radius index -> labels of its support points."""
        if not hasattr(self, "grids_"):
            return self.fit(Q, Y)
        Q, Y = self._check_Y(Q, Y)
        for g, m in self.models_.items():
            Qg, Xg, yg = self._rows(Q, Y, g, first=lambda X, y, g=g: (self._group_margin(g, X) > 0) != (y > 0))
            sl = None if support_labels is None else support_labels[g]
            m.update(Qg, yg, support_labels=sl, X=Xg)
        self._note_saturation()
        self._tabulate()
        return self

    def _note_saturation(self):
        # a model at its support cap only re-weights its support points (new wrong rows are ignored),
        # one at max_updates stopped early: either way more labels do not make it more accurate.
        # On a tight mesh cover the ladder radii's models each learn every obstacle grown by their
        # radius over the arm's whole reach (the UR10's: 5 000 support points were not enough)
        self.saturated_ = [g for g, m in self.models_.items()
                           if len(m.alpha_) >= m.max_support_points or m.n_updates_ >= m.max_updates]

    def saturation(self) -> list:
        """The radii (m) whose models ran out of their training budget in the last fit or update
        (``saturated_``): a model at ``max_support_points`` can only re-weight its support points, one
        at ``max_updates`` stopped before fitting its rows. The tabulated query does not grow with
        the support set, so raising both costs training time only."""
        return [float(self.radii_[g]) for g in getattr(self, "saturated_", [])]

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
    # ------------------------------------------------------------------ the model protocol
    stores_features = True     # a part's inputs are ball centres, not a function of the configuration alone

    def fastron_parts(self) -> dict:
        return self.models_

    def cspace_parts(self) -> list:
        raise InputError("model.features: the 'workspace' model is for static scenes; the dynamic loop shifts "
                         "configuration-space support points (use features 'fk' or 'joint')")

    def ball_fingerprint(self) -> dict:
        return {"n_balls": int(self.n_balls), "digest": digest(self.ball_joints, self.ball_offsets, self.ball_radii)}

    def fingerprint(self) -> dict:
        return {**super().fingerprint(), "balls": self.ball_fingerprint()}

    def to_arrays(self) -> tuple[dict, dict]:
        meta, arrays = super().to_arrays()
        meta["workspace"] = self.get_params()
        meta["base_collides"] = bool(self.base_collides_)
        arrays["ball_order"] = self.ball_order_
        return meta, arrays

    @classmethod
    def from_arrays(cls, robot, meta: dict, data: dict, where: str) -> WorkspaceFastron:
        model = cls(robot, **check_params(meta.get("workspace"), f"{where}: workspace"))
        balls, mine = meta.get("balls"), model.ball_fingerprint()
        if balls is not None and balls != mine:       # format-1 files carry no cover fingerprint
            theirs = balls if isinstance(balls, dict) else {}
            raise InputError(f"{where}: balls: the model was trained for another robot or ball cover "
                             f"({theirs.get('n_balls', balls)!r} balls, digest {theirs.get('digest', '?')}); this robot "
                             f"and ball_spacing give {mine['n_balls']} balls (digest {mine['digest']}); {RETRAIN}")
        if "ball_order" in data:            # files written before the order existed keep the default
            order = data["ball_order"]
            if order.ndim == 1 and order.size != model.n_balls:
                # format 1 has no ball fingerprint: a cover of another size is the first sign
                raise InputError(f"{where}: ball_order: the model's ball cover ({order.size} balls) is not this "
                                 f"robot's ({model.n_balls} balls): trained for another robot or ball_spacing; "
                                 f"{RETRAIN}")
            if order.shape != (model.n_balls,) or order.dtype.kind not in "iu":
                raise InputError(f"{where}: ball_order: expected {model.n_balls} ball indices, got {order.shape} {order.dtype}")
            try:
                model.set_ball_order(order)
            except InputError as e:
                raise InputError(f"{where}: {e}") from None
        model.restore_parts(meta["parts"], data, robot, where)
        model.base_collides_ = restore_flag(meta, "base_collides", where)
        model._tabulate()
        return model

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
        # (ignore: mypy lets an unpacked tuple of unknown length fill every parameter)
        if kernels.fk_grid_max(np.ascontiguousarray(Q), *self.robot._fk_arrays, *self._q_balls, self.grids_,  # type: ignore[call-arg]
                               self._grid_ptr, self._grid_lo, self._grid_shape, self.grid_spacing,
                               min(0.0, stop_above), stop_above, out):
            self.robot.check_q(Q, "Q", check_limits=False)   # raises the error that names the row
        if self._self_check.n_pairs:
            out[self._self_check.collides(Q)] = 1.0        # self-collision: exact on the ball covers
        return out

    def margin(self, Q, stop_above: float = np.inf) -> np.ndarray:
        """max over balls of the tabulated normalised margin (> 0: collision); 1 if the base collides.
        A row stops at the first ball above ``stop_above`` (its value then only some margin above it):
        enough for a caller that only asks whether the max exceeds ``stop_above`` (the hybrid's band)."""
        return self._query(Q, float(stop_above))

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
        from fastron_ompl.geometry.collision import GroundTruthChecker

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
            # (ignore: mypy lets an unpacked tuple of unknown length fill every parameter)
            _fk_self_collide(np.ascontiguousarray(Q, dtype=float), *self.robot._fk_arrays, self.bound_joint,  # type: ignore[call-arg]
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
        kinematics.joint_transforms(Q[s:s + 1], parents, revolute, axes, M_R, M_t, idx_q, R, t)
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
        hits = Y[np.ix_(left, np.asarray(rest))].sum(axis=0)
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
