"""Feature maps from joint configurations to the space the Fastron kernel works in.

- :class:`JointFeatures`: joint values scaled to [-1, 1] by the joint limits.
- :class:`FKFeatures`: the forward-kinematics kernel's input (Das & Yip, RA-L 2020): stacked
  workspace positions of a few points along the arm, computed with the batched FK of
  :class:`~fastron_ompl.geometry.robot.Robot`, divided by a length scale so ``gamma`` stays O(1..10).
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.validation import as_batch


def feature_robot(features):
    """The robot a feature map reads configurations of (its joint count is the input width), or None."""
    robot = getattr(features, "robot", None)
    if robot is None and getattr(features, "parent", None) is not None:
        robot = getattr(features.parent, "robot", None)      # a per-link model's column selection
    return robot


def as_configurations(Q, features=None, ncols: int | None = None) -> np.ndarray:
    """A batch (N, nq) of finite configurations from ``Q`` ((N, nq) or one (nq,) row), checked by
    :func:`~fastron_ompl.validation.as_batch` against the width ``features`` read (its robot's
    joint count) or ``ncols``."""
    robot = feature_robot(features)
    if robot is not None:
        return robot.check_q(Q, "Q", check_limits=False)
    return as_batch(Q, ncols, "Q", what="configuration values", rows="configurations", item="configuration value")


def apply_features(features, Q, ncols: int | None = None) -> np.ndarray:
    """Kernel inputs of a configuration batch: ``features(Q)``, or ``Q`` itself when ``None``
    (``ncols``: the width then expected, e.g. a fitted model's support dimension)."""
    Q = as_configurations(Q, features, ncols)
    return Q if features is None else features(Q)


class JointFeatures:
    name = "joint"

    def __init__(self, robot, joints_used=None):
        self.robot = robot
        # joints_used: indices of the configuration columns that matter (per-link models use 1..k)
        self.columns = np.arange(robot.nq) if joints_used is None else np.asarray(joints_used, dtype=int)

    def __call__(self, Q) -> np.ndarray:
        return self.robot.normalize(Q)[:, self.columns]

    @property
    def dim(self) -> int:
        return len(self.columns)


class FKFeatures:
    """Stacked world positions of points fixed on links (joint origins plus link tips by default)."""

    name = "fk"

    def __init__(self, robot, joints=None, offsets=None, scale: float | None = None):
        self.robot = robot
        if joints is None:
            joints, offsets = default_fk_points(robot)
        self.joints = np.asarray(joints, dtype=int)
        self.offsets = np.asarray(offsets, dtype=float).reshape(len(self.joints), 3)
        # length scale: the arm's reach, so that features are O(1)
        self.scale = float(scale) if scale is not None else robot_reach(robot)

    def __call__(self, Q) -> np.ndarray:
        P = self.robot.points(Q, self.joints, self.offsets)
        return P.reshape(P.shape[0], self.dim) / self.scale

    @property
    def dim(self) -> int:
        return 3 * len(self.joints)


def robot_reach(robot) -> float:
    """A length scale of the arm: the largest distance from the base of any primitive centre at q=0."""
    R, t = robot.primitive_poses(np.zeros((1, robot.nq)))
    r = np.linalg.norm(t[0], axis=1)
    return max(float(r.max()), 1e-3)


def default_fk_points(robot, up_to_joint: int | None = None):
    """Points that pin down the arm's pose: for each moving joint with geometry, the centres of its
    primitives that lie furthest apart along the link (at most two per link)."""
    joints, offsets = [], []
    for j in robot.moving_joints():
        if up_to_joint is not None and j > up_to_joint:
            continue
        centres = np.array([p.placement[:3, 3] for p in robot.primitives if p.joint == j])
        # the two centres furthest apart (or the single one)
        if len(centres) == 1:
            pick = [centres[0]]
        else:
            d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
            a, b = np.unravel_index(np.argmax(d), d.shape)
            pick = [centres[a]] if d[a, b] < 1e-9 else [centres[a], centres[b]]
        for c in pick:
            joints.append(j)
            offsets.append(c)
    return joints, offsets
