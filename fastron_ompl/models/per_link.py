"""Per-link decomposition of the Fastron model.

The collision status of a rigid body of the arm depends only on that body's pose, so each body
(a URDF link; ``split='joint'`` groups all links moved by the same joint instead) gets its own
Fastron model over a low-dimensional input -- world positions of a few points fixed on it (FK
features) or the joints that move it -- trained on that body's own labels. A configuration
collides when any part does (OR): ``F(q) = max_k F_k(q)``. Primitives on the fixed base do not
depend on ``q``; their status in the current world is a constant.
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.models import kernels
from fastron_ompl.models.base import LearnedModel, check_params, restore_flag
from fastron_ompl.models.fastron import Fastron
from fastron_ompl.models.features import FKFeatures, JointFeatures, apply_features


class PerLinkFastron(LearnedModel):
    """One :class:`Fastron` per moving link; same estimator interface as :class:`Fastron`.

    ``features='fk'``: link k's model sees the world positions of up to three points fixed on link k
    (the pose of that rigid body is all its collision status depends on), a 6-9 dimensional input
    whatever the arm's DOF. ``features='joint'``: the normalised values of the joints that move it.
    Features of all links come from one batched forward-kinematics pass.
    """

    def __init__(self, robot, features: str = "joint", gamma: float = 10.0, beta: float = 100.0,
                 kernel: str = "rbf", max_updates: int = 5000, max_support_points: int = 3000,
                 memory: int = 0, split: str = "link", conflict_kernel: float = 1.0):
        if features not in ("joint", "fk"):
            raise InputError(f"features: expected 'joint' or 'fk', got {features!r}")
        if split not in ("link", "joint"):
            raise InputError(f"split: expected 'link' or 'joint', got {split!r}")
        self.robot = robot
        self.features = features
        self.split = split
        self.gamma, self.beta, self.kernel = gamma, beta, kernel
        self.max_updates, self.max_support_points = max_updates, max_support_points
        self.memory = memory
        self.conflict_kernel = conflict_kernel
        # parts: groups of moving primitives, ordered from the base outwards
        groups: dict = {}
        for k, p in enumerate(robot.primitives):
            if p.joint > 0:
                groups.setdefault(p.link if split == "link" else p.joint, []).append(k)
        ordered = sorted(groups.items(), key=lambda kv: (robot.primitives[kv[1][0]].joint, kv[1][0]))
        self.part_names = [str(name) for name, _ in ordered]
        self.part_primitives = [np.array(prims) for _, prims in ordered]
        self.part_joint = [robot.primitives[prims[0]].joint for _, prims in ordered]
        self.parts = list(range(len(ordered)))
        self.models_: dict[int, Fastron] = {}
        self._columns: dict[int, np.ndarray] = {}
        pts_j: list[int] = []            # fk features: every part's points, in one FK pass
        pts_o: list[np.ndarray] = []
        for k in self.parts:
            j = self.part_joint[k]
            if features == "fk":
                offs = link_points([robot.primitives[i] for i in self.part_primitives[k]])
                self._columns[k] = np.arange(3 * len(pts_j), 3 * (len(pts_j) + len(offs)))
                pts_j += [j] * len(offs)
                pts_o += list(offs)
            else:
                self._columns[k] = np.array([robot._idx_q[a] for a in robot.ancestors[j]])
            self.models_[k] = Fastron(gamma=gamma, beta=beta, kernel=kernel, max_updates=max_updates,
                                      max_support_points=max_support_points, memory=memory,
                                      conflict_kernel=conflict_kernel, features=_Columns(self, self._columns[k]))
        self._fk = FKFeatures(robot, joints=pts_j, offsets=pts_o) if features == "fk" else JointFeatures(robot)
        self.base_collides_ = False

    def all_features(self, Q) -> np.ndarray:
        """Features of every link model for a batch, from one FK pass: (N, D_total)."""
        return apply_features(self._fk, Q)

    def get_params(self) -> dict:
        return {"features": self.features, "gamma": self.gamma, "beta": self.beta, "kernel": self.kernel,
                "max_updates": self.max_updates, "max_support_points": self.max_support_points,
                "memory": self.memory, "split": self.split, "conflict_kernel": self.conflict_kernel}

    def labels_from_checker(self, checker, Q) -> np.ndarray:
        """Per-part labels (N, n_parts) in +1/-1, and the base status as a side effect."""
        pc = checker.pair_collisions(Q).any(axis=2)
        self.base_collides_ = bool(pc[:, checker.prim_joint == 0].any())
        Y = np.stack([pc[:, prims].any(axis=1) for prims in self.part_primitives], axis=1)
        return np.where(Y, 1, -1).astype(np.int8)

    def _check_Y(self, Y, n):
        Y = np.asarray(Y)
        if Y.shape != (n, len(self.parts)):
            raise InputError(f"y: expected per-link labels of shape {(n, len(self.parts))}, got {Y.shape}")
        return Y

    def fit(self, Q, Y) -> PerLinkFastron:
        Q = self.robot.check_q(Q, "Q", check_limits=False)
        Y = self._check_Y(Y, len(Q))
        X = self.all_features(Q)
        for k in self.parts:
            self.models_[k].fit(Q, Y[:, k], X=X[:, self._columns[k]])
        return self

    def update(self, Q, Y, support_labels=None) -> PerLinkFastron:
        """Warm-start update; ``support_labels``: dict part -> labels of that part's support points."""
        Q = Fastron._phi_input(Q, None, self.robot.nq)   # an empty batch is allowed here
        Y = self._check_Y(Y, len(Q))
        X = self.all_features(Q)
        for k in self.parts:
            sl = None if support_labels is None else support_labels[k]
            self.models_[k].update(Q, Y[:, k], support_labels=sl, X=X[:, self._columns[k]])
        return self

    # ------------------------------------------------------------------ the model protocol
    def fastron_parts(self) -> dict:
        return self.models_

    def cspace_parts(self) -> list:
        return [(k, self.models_[k], np.asarray(self.part_primitives[k])) for k in self.parts]

    def to_arrays(self) -> tuple[dict, dict]:
        meta, arrays = super().to_arrays()
        meta["per_link"] = self.get_params()
        meta["base_collides"] = bool(self.base_collides_)
        return meta, arrays

    @classmethod
    def from_arrays(cls, robot, meta: dict, data: dict, where: str) -> PerLinkFastron:
        model = cls(robot, **check_params(meta.get("per_link"), f"{where}: per_link"))
        model.restore_parts(meta["parts"], data, robot, where)
        model.base_collides_ = restore_flag(meta, "base_collides", where)
        return model

    def link_decision_function(self, Q) -> np.ndarray:
        """(N, n_links) decision values of each link's model."""
        X = self.all_features(Q)
        return np.stack([self.models_[j].decision_function(None, X=X[:, self._columns[j]])
                         for j in self.parts], axis=1)

    def decision_function(self, Q) -> np.ndarray:
        """max over links of F_k(q) (OR of the link models); +inf if the base collides.

        The sign is exact; for a colliding row the value is that of the first colliding link
        (later links are skipped once a row is known to collide).
        """
        X = self.all_features(Q)
        if self.base_collides_:
            return np.full(len(X), np.inf)
        F = np.full(len(X), -np.inf)
        todo = np.arange(len(X))
        for j in self.parts:
            if len(todo) == 0:
                break
            Fj = self.models_[j].decision_function(None, X=X[np.ix_(todo, self._columns[j])])
            F[todo] = np.maximum(F[todo], Fj)
            todo = todo[Fj <= 0]
        return F

    def margin(self, Q) -> np.ndarray:
        """max over links of the normalised margins: the most colliding link, or for a free answer
        the link least sure it is free. Same sign as :meth:`decision_function`."""
        X = self.all_features(Q)
        if self.base_collides_:
            return np.ones(len(X))
        return np.max([self.models_[j].margin(None, X=X[:, self._columns[j]]) for j in self.parts], axis=0)

    threshold_ = None  # learned operating point on the margin (see set_operating_point)

    def _packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """All parts' support sets in one flat float32 layout for :func:`kernels.parts_collide`;
        rebuilt whenever a part was refitted (its query arrays are new objects then)."""
        key = tuple(id(self.models_[k]._a) for k in self.parts)
        if getattr(self, "_pack_key", None) != key:
            ms = [self.models_[k] for k in self.parts]
            cols = [self._columns[k] for k in self.parts]
            self._pack = (np.cumsum([0] + [len(c) for c in cols]).astype(np.int64),
                          np.concatenate(cols).astype(np.int64),
                          np.cumsum([0] + [len(m._a) for m in ms]).astype(np.int64),
                          np.concatenate([m._ST.reshape(-1) for m in ms]).astype(np.float32),
                          np.concatenate([m._a for m in ms]).astype(np.float32),
                          np.array([m._cutoff for m in ms], dtype=np.float32))
            self._pack_key = key
        return self._pack

    def collides(self, Q) -> np.ndarray:
        """Boolean (N,): any part collides (``F_k > 0``, or ``margin_k > threshold_`` once an
        operating point is set). Rows known to collide skip the remaining parts."""
        X = self.all_features(Q)
        out = np.full(len(X), self.base_collides_)
        if self.base_collides_:
            return out
        if kernels.COMPILED:
            thr = self.threshold_
            return kernels.parts_collide(np.ascontiguousarray(X, dtype=np.float32), *self._packed(),
                                         np.float32(self.gamma), self.kernel == "rq", thr is not None,
                                         np.float32(0.0 if thr is None else thr), out)
        todo = np.arange(len(X))
        for k in self.parts:
            if len(todo) == 0:
                break
            hit = self.models_[k].collides(None, X=X[np.ix_(todo, self._columns[k])]) if self.threshold_ is None \
                else self.models_[k].margin(None, X=X[np.ix_(todo, self._columns[k])]) > self.threshold_
            out[todo[hit]] = True
            todo = todo[~hit]
        return out


class _Columns:
    """Feature map of one link's model: its columns of the combined per-link features."""

    def __init__(self, parent, columns):
        self.parent, self.columns = parent, columns
        self.name = parent.features

    def __call__(self, Q):
        return self.parent.all_features(Q)[:, self.columns]

    @property
    def dim(self) -> int:
        return len(self.columns)


def _primitive_points(p) -> list[np.ndarray]:
    """Centre of a primitive and, for elongated ones, the two ends of its long axis (link frame)."""
    c, R = p.placement[:3, 3], p.placement[:3, :3]
    if p.shape in ("cylinder", "capsule"):
        half = R[:, 2] * 0.5 * p.dims["length"]
    elif p.shape == "box":
        k = int(np.argmax(p.dims["size"]))
        half = R[:, k] * 0.5 * p.dims["size"][k]
    elif p.shape == "mesh":
        # the vertices' centroid and the ends of their principal axis
        V = p.dims["vertices"] @ R.T + c
        m = V.mean(axis=0)
        u = np.linalg.svd(V - m, full_matrices=False)[2][0]
        s = (V - m) @ u
        return [m, m + s.min() * u, m + s.max() * u]
    else:
        return [c]
    return [c, c - half, c + half]


def link_points(primitives) -> list[np.ndarray]:
    """Up to three points fixed on one rigid body (given by its primitives, all on the same joint
    frame) that pin down its pose: the two candidates (primitive centres and long-axis ends)
    furthest apart and, if the body is not symmetric about that axis, the candidate furthest from it."""
    C = np.array([pt for p in primitives for pt in _primitive_points(p)])
    if len(C) == 1:
        return [C[0]]
    D = np.linalg.norm(C[:, None] - C[None], axis=2)
    a, b = np.unravel_index(np.argmax(D), D.shape)
    if D[a, b] < 1e-6:
        return [C[a]]
    u = (C[b] - C[a]) / D[a, b]
    off = C - C[a]
    perp = np.linalg.norm(off - np.outer(off @ u, u), axis=1)
    c = int(np.argmax(perp))
    return [C[a], C[b]] + ([C[c]] if perp[c] > 0.01 else [])
