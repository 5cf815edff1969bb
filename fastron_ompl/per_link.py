"""Per-link decomposition of the Fastron model.

The collision status of link k depends only on the joints between the base and link k, so each
link gets its own Fastron model in that lower-dimensional space (joint or FK features of the links
up to k), trained on that link's own labels. A configuration collides when any link does (OR):
``F(q) = max_k F_k(q)``. Primitives on the fixed base do not depend on ``q``; their status in the
current world is a constant.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .fastron import Fastron
from .features import FKFeatures, JointFeatures


class PerLinkFastron:
    """One :class:`Fastron` per moving link; same estimator interface as :class:`Fastron`.

    ``features='fk'``: link k's model sees the world positions of up to three points fixed on link k
    (the pose of that rigid body is all its collision status depends on), a 6-9 dimensional input
    whatever the arm's DOF. ``features='joint'``: the normalised values of the joints that move it.
    Features of all links come from one batched forward-kinematics pass.
    """

    def __init__(self, robot, features: str = "joint", gamma: float = 10.0, beta: float = 100.0,
                 kernel: str = "rbf", max_updates: int = 5000, max_support_points: int = 3000,
                 memory: int = 0):
        if features not in ("joint", "fk"):
            raise InputError(f"features: expected 'joint' or 'fk', got {features!r}")
        self.robot = robot
        self.features = features
        self.gamma, self.beta, self.kernel = gamma, beta, kernel
        self.max_updates, self.max_support_points = max_updates, max_support_points
        self.memory = memory
        self.joints = robot.moving_joints()
        self.models_: dict[int, Fastron] = {}
        self._columns: dict[int, np.ndarray] = {}
        pts_j, pts_o = [], []
        for j in self.joints:
            if features == "fk":
                offs = link_points(robot, j)
                self._columns[j] = np.arange(3 * len(pts_j), 3 * (len(pts_j) + len(offs)))
                pts_j += [j] * len(offs)
                pts_o += list(offs)
            else:
                self._columns[j] = np.array([robot._idx_q[k] for k in robot.ancestors[j]])
            self.models_[j] = Fastron(gamma=gamma, beta=beta, kernel=kernel, max_updates=max_updates,
                                      max_support_points=max_support_points, memory=memory,
                                      features=_Columns(self, self._columns[j]))
        self._fk = FKFeatures(robot, joints=pts_j, offsets=pts_o) if features == "fk" else JointFeatures(robot)
        self.base_collides_ = False

    def all_features(self, Q) -> np.ndarray:
        """Features of every link model for a batch, from one FK pass: (N, D_total)."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim == 1:
            Q = Q[None, :]
        if not np.all(np.isfinite(Q)):
            raise InputError("Q: non-finite configuration value")
        return self._fk(Q)

    def get_params(self) -> dict:
        return {"features": self.features, "gamma": self.gamma, "beta": self.beta, "kernel": self.kernel,
                "max_updates": self.max_updates, "max_support_points": self.max_support_points,
                "memory": self.memory}

    def labels_from_checker(self, checker, Q) -> np.ndarray:
        """Per-link labels (N, n_links) in +1/-1, and the base status as a side effect."""
        Y = checker.joint_collisions(Q, [0] + list(self.joints))
        self.base_collides_ = bool(Y[:, 0].any())
        return np.where(Y[:, 1:], 1, -1).astype(np.int8)

    def _check_Y(self, Y, n):
        Y = np.asarray(Y)
        if Y.shape != (n, len(self.joints)):
            raise InputError(f"y: expected per-link labels of shape {(n, len(self.joints))}, got {Y.shape}")
        return Y

    def fit(self, Q, Y) -> "PerLinkFastron":
        Y = self._check_Y(Y, len(Q))
        X = self.all_features(Q)
        for k, j in enumerate(self.joints):
            self.models_[j].fit(Q, Y[:, k], X=X[:, self._columns[j]])
        return self

    def update(self, Q, Y, support_labels=None) -> "PerLinkFastron":
        """Warm-start update; ``support_labels``: dict joint -> labels of that part's support points."""
        Y = self._check_Y(Y, len(Q))
        X = self.all_features(Q)
        for k, j in enumerate(self.joints):
            sl = None if support_labels is None else support_labels[j]
            self.models_[j].update(Q, Y[:, k], support_labels=sl, X=X[:, self._columns[j]])
        return self

    @property
    def n_support_(self) -> int:
        return sum(m.n_support_ for m in self.models_.values())

    def support_configurations(self) -> np.ndarray:
        return np.vstack([m.support_ for m in self.models_.values()])

    def link_decision_function(self, Q) -> np.ndarray:
        """(N, n_links) decision values of each link's model."""
        X = self.all_features(Q)
        return np.stack([self.models_[j].decision_function(None, X=X[:, self._columns[j]])
                         for j in self.joints], axis=1)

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
        for j in self.joints:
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
        return np.max([self.models_[j].margin(None, X=X[:, self._columns[j]]) for j in self.joints], axis=0)

    def predict(self, Q) -> np.ndarray:
        return np.where(self.decision_function(Q) > 0, 1, -1).astype(np.int8)

    def collision_probability(self, Q) -> np.ndarray:
        return (self.decision_function(Q) > 0).astype(float)

    def predict_proba(self, Q) -> np.ndarray:
        p = self.collision_probability(Q)
        return np.stack([1.0 - p, p], axis=1)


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
    else:
        return [c]
    return [c, c - half, c + half]


def link_points(robot, joint: int) -> list[np.ndarray]:
    """Up to three points fixed on ``joint``'s link that pin down its pose: the two candidates
    (primitive centres and long-axis ends) furthest apart and, if the link is not symmetric about
    that axis, the candidate furthest from it."""
    C = np.array([pt for p in robot.primitives if p.joint == joint for pt in _primitive_points(p)])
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
