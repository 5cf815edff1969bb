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
    """One :class:`Fastron` per moving link; same estimator interface as :class:`Fastron`."""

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
        for j in self.joints:
            chain = robot.ancestors[j]
            if features == "fk":
                pts = [(k, p.placement[:3, 3]) for k in chain for p in robot.primitives if p.joint == k]
                joints = [k for k, _ in pts]
                feat = FKFeatures(robot, joints=joints, offsets=[o for _, o in pts])
            else:
                feat = JointFeatures(robot, joints_used=[robot._idx_q[k] for k in chain])
            self.models_[j] = Fastron(gamma=gamma, beta=beta, kernel=kernel, max_updates=max_updates,
                                      max_support_points=max_support_points, features=feat,
                                      memory=memory)
        self.base_collides_ = False

    def get_params(self) -> dict:
        return {"features": self.features, "gamma": self.gamma, "beta": self.beta, "kernel": self.kernel,
                "max_updates": self.max_updates, "max_support_points": self.max_support_points,
                "memory": self.memory}

    def labels_from_checker(self, checker, Q) -> np.ndarray:
        """Per-link labels (N, n_links) in +1/-1, and the base status as a side effect."""
        pc = checker.pair_collisions(Q).any(axis=2)
        base = checker.prim_joint == 0
        self.base_collides_ = bool(pc[:, base].any()) if base.any() and len(Q) else False
        Y = np.stack([pc[:, checker.prim_joint == j].any(axis=1) for j in self.joints], axis=1)
        return np.where(Y, 1, -1).astype(np.int8)

    def _check_Y(self, Y, n):
        Y = np.asarray(Y)
        if Y.shape != (n, len(self.joints)):
            raise InputError(f"y: expected per-link labels of shape {(n, len(self.joints))}, got {Y.shape}")
        return Y

    def fit(self, Q, Y) -> "PerLinkFastron":
        Y = self._check_Y(Y, len(Q))
        for k, j in enumerate(self.joints):
            self.models_[j].fit(Q, Y[:, k])
        return self

    def update(self, Q, Y, support_labels=None) -> "PerLinkFastron":
        """Warm-start update; ``support_labels``: dict joint -> labels of that part's support points."""
        Y = self._check_Y(Y, len(Q))
        for k, j in enumerate(self.joints):
            sl = None if support_labels is None else support_labels[j]
            self.models_[j].update(Q, Y[:, k], support_labels=sl)
        return self

    @property
    def n_support_(self) -> int:
        return sum(m.n_support_ for m in self.models_.values())

    def support_configurations(self) -> np.ndarray:
        return np.vstack([m.support_ for m in self.models_.values()])

    def link_decision_function(self, Q) -> np.ndarray:
        """(N, n_links) decision values of each link's model."""
        return np.stack([self.models_[j].decision_function(Q) for j in self.joints], axis=1)

    def decision_function(self, Q) -> np.ndarray:
        """max over links of F_k(q) (OR of the link models); +inf if the base collides."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim == 1:
            Q = Q[None, :]
        if self.base_collides_:
            return np.full(len(Q), np.inf)
        F = np.full(len(Q), -np.inf)
        todo = np.arange(len(Q))
        # links nearer the base are cheaper (fewer features); once a row collides, skip it
        for j in self.joints:
            if len(todo) == 0:
                break
            Fj = self.models_[j].decision_function(Q[todo])
            F[todo] = np.maximum(F[todo], Fj)
            todo = todo[Fj <= 0]
        return F

    def predict(self, Q) -> np.ndarray:
        return np.where(self.decision_function(Q) > 0, 1, -1).astype(np.int8)

    def collision_probability(self, Q) -> np.ndarray:
        return (self.decision_function(Q) > 0).astype(float)

    def predict_proba(self, Q) -> np.ndarray:
        p = self.collision_probability(Q)
        return np.stack([1.0 - p, p], axis=1)
