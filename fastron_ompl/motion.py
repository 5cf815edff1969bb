"""Obstacle motion over time: the truth a simulated world follows.

Every motion maps a time ``t`` (seconds, ``t >= 0``) to a 4x4 homogeneous world pose of the obstacle.
Scenes name a motion in an obstacle's ``motion`` block by its ``type``; :data:`MOTION_TYPES` maps
that name to a parser ``parse(block, pose0, where, seed) -> Motion``.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import SceneError
from .transforms import rotation_from_rotvec


class Motion:
    """Base class: ``pose(t)`` is the obstacle's world pose at time ``t``."""

    kind = "motion"

    def pose(self, t: float) -> np.ndarray:
        raise NotImplementedError

    def poses(self, times) -> np.ndarray:
        """Poses at several times, shape (len(times), 4, 4)."""
        return np.stack([self.pose(float(t)) for t in np.atleast_1d(times)])


class StaticMotion(Motion):
    kind = "static"

    def __init__(self, pose0: np.ndarray):
        self.pose0 = np.array(pose0, dtype=float)

    def pose(self, t: float) -> np.ndarray:
        return self.pose0.copy()


class LinearMotion(Motion):
    """Constant linear velocity (world frame) and constant angular velocity about the obstacle's centre."""

    kind = "linear"

    def __init__(self, pose0: np.ndarray, velocity, angular_velocity=(0.0, 0.0, 0.0)):
        self.pose0 = np.array(pose0, dtype=float)
        self.velocity = np.asarray(velocity, dtype=float)
        self.angular_velocity = np.asarray(angular_velocity, dtype=float)

    def pose(self, t: float) -> np.ndarray:
        T = self.pose0.copy()
        T[:3, 3] += self.velocity * t
        T[:3, :3] = rotation_from_rotvec(self.angular_velocity * t) @ self.pose0[:3, :3]
        return T


# ---------------------------------------------------------------- parsing helpers (shared by parsers)

def get_vector(block: dict, key: str, n: int, where: str, default=None) -> np.ndarray:
    """Read a finite numeric vector of length ``n`` from ``block[key]``; error names ``where.key``."""
    if key not in block:
        if default is None:
            raise SceneError(f"{where}.{key}: required")
        return np.asarray(default, dtype=float)
    value = block[key]
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise SceneError(f"{where}.{key}: expected {n} numbers, got {value!r}") from None
    if arr.size != n:
        raise SceneError(f"{where}.{key}: expected {n} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"{where}.{key}: non-finite value in {value!r}")
    return arr


def get_number(block: dict, key: str, where: str, default=None, positive: bool = False,
               nonnegative: bool = False) -> float:
    if key not in block:
        if default is None:
            raise SceneError(f"{where}.{key}: required")
        return float(default)
    value = block[key]
    if isinstance(value, bool):
        raise SceneError(f"{where}.{key}: expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{where}.{key}: expected a number, got {value!r}") from None
    if not np.isfinite(x):
        raise SceneError(f"{where}.{key}: non-finite value {value!r}")
    if positive and x <= 0:
        raise SceneError(f"{where}.{key}: must be > 0, got {x}")
    if nonnegative and x < 0:
        raise SceneError(f"{where}.{key}: must be >= 0, got {x}")
    return x


def check_keys(block: dict, allowed: set[str], where: str) -> None:
    if not isinstance(block, dict):
        raise SceneError(f"{where}: expected a mapping, got {type(block).__name__}")
    unknown = sorted(set(block) - set(allowed))
    if unknown:
        raise SceneError(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")


def _parse_static(block, pose0, where, seed):
    check_keys(block, {"type"}, where)
    return StaticMotion(pose0)


def _parse_linear(block, pose0, where, seed):
    check_keys(block, {"type", "velocity", "angular_velocity"}, where)
    return LinearMotion(pose0, get_vector(block, "velocity", 3, where),
                        get_vector(block, "angular_velocity", 3, where, default=(0.0, 0.0, 0.0)))


MOTION_TYPES: dict[str, Callable[[dict, np.ndarray, str, int], Motion]] = {
    "static": _parse_static,
    "linear": _parse_linear,
}


def parse_motion(block, pose0: np.ndarray, where: str, seed: int) -> Motion:
    """Build a :class:`Motion` from a scene's ``motion`` block (``None`` means static)."""
    if block is None:
        return StaticMotion(pose0)
    if not isinstance(block, dict):
        raise SceneError(f"{where}: expected a mapping with a 'type', got {block!r}")
    kind = block.get("type")
    if kind not in MOTION_TYPES:
        raise SceneError(f"{where}.type: unknown motion {kind!r} (known: {', '.join(sorted(MOTION_TYPES))})")
    return MOTION_TYPES[kind](block, pose0, where, seed)
