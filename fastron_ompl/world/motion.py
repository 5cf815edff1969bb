"""Obstacle motion over time: the truth a simulated world follows.

Every motion maps a time ``t`` (seconds, ``t >= 0``) to a 4x4 homogeneous world pose of the obstacle.
Scenes name a motion in an obstacle's ``motion`` block by its ``type``; :data:`MOTION_TYPES` maps
that name to a parser ``parse(block, pose0, where, seed) -> Motion``.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fastron_ompl.errors import SceneError
from fastron_ompl.geometry.transforms import rotation_from_rotvec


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


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _replace_yaw(R0: np.ndarray, yaw: float) -> np.ndarray:
    """``R0`` with its yaw (URDF rpy convention) replaced by ``yaw``: ``Rz(yaw) Rz(yaw0)^T R0``."""
    yaw0 = np.arctan2(R0[1, 0], R0[0, 0])
    d = yaw - yaw0
    c, s = np.cos(d), np.sin(d)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R0


class SetpointMotion(Motion):
    """The report's obstacle model (section 3, eq. 16-20, Figure 2), simulated at a fine step ``h``.

    Setpoints ``X_r = [r_rho, r_psi, r_z]`` (planar speed, heading, altitude; eq. 11) follow random
    walks (eq. 16), ``X_r(k+1) = X_r(k) + w_r(k)``, ``w_r ~ N(0, diag(s_rho^2, s_psi^2, s_z^2) h)``,
    and/or are set at scripted times. A first-order transfer function
    ``G(z) = (1 - a) / (z - a)``, ``a = exp(-h / tau)`` (the zero-order-hold discretisation of
    ``1 / (tau s + 1)``) maps setpoints to outputs ``X_y = [y_rho, y_psi, z]`` (eq. 12, 17):
    ``y(k+1) = a y(k) + (1 - a) r(k)``; for the heading the lag acts on the wrapped difference,
    ``y_psi(k+1) = y_psi(k) + (1 - a) wrap(r_psi(k) - y_psi(k))``. Planar position ``X_p = [x, y]``
    (eq. 13) integrates the outputs (eq. 18-20; eq. 18's ``y_n`` is the speed ``y_rho``)::

        x(k+1) = x(k) + h y_rho(k) cos(y_psi(k))
        y(k+1) = y(k) + h y_rho(k) sin(y_psi(k))

    The speed setpoint is reflected into ``speed_limits``. The trajectory is precomputed lazily in
    chunks from one ``numpy.random.Generator`` so ``pose(t)`` is deterministic for a seed whatever
    the order of queries; between steps states are interpolated (angles on the circle).
    """

    kind = "setpoint"
    CHUNK = 2000  # fine steps simulated per extension
    MAX_STEPS = 2_000_000  # fine steps simulated at most (1e4 s at the default step): a query beyond is an error

    def __init__(self, pose0, speed=0.0, heading=None, altitude=None, time_constant=0.5,
                 speed_noise=0.0, heading_noise=0.0, altitude_noise=0.0, changes=(),
                 speed_limits=(0.0, np.inf), step=0.005, yaw_follows_heading=False,
                 rng: np.random.Generator | None = None):
        self.pose0 = np.array(pose0, dtype=float)
        self.time_constant = float(time_constant)
        self.noise = np.array([speed_noise, heading_noise, altitude_noise], dtype=float)
        self.speed_limits = (float(speed_limits[0]), float(speed_limits[1]))
        self.step = float(step)
        self.yaw_follows_heading = bool(yaw_follows_heading)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        if heading is None:
            heading = np.arctan2(self.pose0[1, 0], self.pose0[0, 0])
        if altitude is None:
            altitude = self.pose0[2, 3]
        # scripted changes: sorted list of (step index, {0|1|2: value})
        self.changes = sorted((int(round(c["t"] / self.step)), c) for c in changes)
        self._change_at: dict[int, list] = {}
        for k, c in self.changes:
            self._change_at.setdefault(k, []).append(c)
        r0 = np.array([speed, wrap_angle(heading), altitude], dtype=float)
        # state rows: [r_rho, r_psi, r_z, y_rho, y_psi, z, x, y] (eq. 11-14; first-order G: X_m = X_y)
        self._states = np.array([[*r0, *r0, self.pose0[0, 3], self.pose0[1, 3]]])
        self._apply_changes(0, self._states[0])

    STATE_NAMES = ("r_rho", "r_psi", "r_z", "y_rho", "y_psi", "z", "x", "y")

    def _apply_changes(self, k, s):
        for c in self._change_at.get(k, ()):
            if "speed" in c:
                s[0] = c["speed"]
            if "heading" in c:
                s[1] = wrap_angle(c["heading"])
            if "altitude" in c:
                s[2] = c["altitude"]

    def _extend(self, k_needed: int) -> None:
        if k_needed > self.MAX_STEPS:
            from fastron_ompl.errors import InputError

            raise InputError(f"t: {k_needed * self.step:.6g} s is beyond the {self.MAX_STEPS * self.step:.6g} s a "
                             f"setpoint motion simulates (step {self.step} s)")
        h, a = self.step, np.exp(-self.step / self.time_constant)
        lo, hi = self.speed_limits
        while len(self._states) <= k_needed:
            n = self.CHUNK
            w = self.rng.standard_normal((n, 3)) * self.noise * np.sqrt(h)
            out = np.empty((n, 8))
            s = self._states[-1].copy()
            k0 = len(self._states) - 1
            for i in range(n):
                nxt = s.copy()
                # eq. 18-19 (position from the outputs at step k)
                nxt[6] = s[6] + h * s[3] * np.cos(s[4])
                nxt[7] = s[7] + h * s[3] * np.sin(s[4])
                # eq. 17: first-order G(z) from the setpoints at step k
                nxt[3] = a * s[3] + (1 - a) * s[0]
                nxt[4] = wrap_angle(s[4] + (1 - a) * wrap_angle(s[1] - s[4]))
                nxt[5] = a * s[5] + (1 - a) * s[2]
                # eq. 16: random-walk setpoints, speed reflected into its limits
                r = s[:3] + w[i]
                if r[0] < lo:
                    r[0] = 2 * lo - r[0]
                if r[0] > hi:
                    r[0] = 2 * hi - r[0]
                r[0] = min(max(r[0], lo), hi)
                r[1] = wrap_angle(r[1])
                nxt[:3] = r
                self._apply_changes(k0 + i + 1, nxt)
                out[i] = nxt
                s = nxt
            self._states = np.vstack([self._states, out])

    def state(self, t: float) -> np.ndarray:
        """True model state ``[r_rho, r_psi, r_z, y_rho, y_psi, z, x, y]`` at time ``t`` (eq. 14)."""
        t = max(float(t), 0.0)
        u = t / self.step
        if not u <= self.MAX_STEPS:            # also NaN / inf
            self._extend(self.MAX_STEPS + 1)   # raises, naming the limit
        k = int(np.floor(u))
        self._extend(k + 1)
        f = u - k
        s0, s1 = self._states[k], self._states[k + 1]
        s = (1 - f) * s0 + f * s1
        for j in (1, 4):
            s[j] = wrap_angle(s0[j] + f * wrap_angle(s1[j] - s0[j]))
        return s

    def states(self, times) -> np.ndarray:
        return np.stack([self.state(float(t)) for t in np.atleast_1d(times)])

    def pose(self, t: float) -> np.ndarray:
        s = self.state(t)
        T = self.pose0.copy()
        T[:3, 3] = (s[6], s[7], s[5])
        if self.yaw_follows_heading:
            T[:3, :3] = _replace_yaw(self.pose0[:3, :3], s[4])
        return T


class WaypointsMotion(Motion):
    """Scripted piecewise-linear motion through waypoints (starting at the obstacle's position).

    Either ``times`` (arrival time at each waypoint) or a constant ``speed``. After the last waypoint
    the obstacle holds still, or with ``loop`` goes back to the start (at the path's average speed)
    and repeats. With
    ``yaw_follows_heading`` the yaw points along the current segment.
    """

    kind = "waypoints"

    def __init__(self, pose0, points, times, loop=False, yaw_follows_heading=False):
        self.pose0 = np.array(pose0, dtype=float)
        pts = [self.pose0[:3, 3]] + [np.asarray(p, dtype=float) for p in points]
        ts = [0.0] + [float(t) for t in times]
        if loop:  # close the loop at the path's average speed
            length = sum(np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:]))
            back = np.linalg.norm(pts[-1] - pts[0])
            pts.append(pts[0].copy())
            ts.append(ts[-1] + (back * ts[-1] / length if length > 0 else 1.0))
        self.points = np.array(pts)
        self.times = np.array(ts)
        self.loop = bool(loop)
        self.yaw_follows_heading = bool(yaw_follows_heading)

    def _segment(self, t):
        t = max(float(t), 0.0)
        if self.loop:
            t = t % self.times[-1]
        if t >= self.times[-1]:
            return len(self.times) - 2, 1.0
        i = int(np.searchsorted(self.times, t, side="right") - 1)
        return i, (t - self.times[i]) / (self.times[i + 1] - self.times[i])

    def pose(self, t: float) -> np.ndarray:
        i, f = self._segment(t)
        T = self.pose0.copy()
        T[:3, 3] = (1 - f) * self.points[i] + f * self.points[i + 1]
        if self.yaw_follows_heading:
            d = self.points[i + 1] - self.points[i]
            if np.hypot(d[0], d[1]) > 1e-12:
                T[:3, :3] = _replace_yaw(self.pose0[:3, :3], np.arctan2(d[1], d[0]))
        return T


# ---------------------------------------------------------------- parsing helpers (shared by parsers)

def get_vector(block: dict, key: str, n: int, where: str, default=None) -> np.ndarray:
    """Read a finite numeric vector of length ``n`` from ``block[key]``; error names ``where.key``."""
    if key not in block:
        if default is None:
            raise SceneError(f"{where}.{key}: required")
        return np.asarray(default, dtype=float)
    value = block[key]
    if not _all_numbers(value):   # no booleans, numeric strings or nested lists
        raise SceneError(f"{where}.{key}: expected a list of {n} numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError):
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
    if not _is_number(value):     # not a boolean, not a string that happens to parse
        raise SceneError(f"{where}.{key}: expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(f"{where}.{key}: expected a number, got {value!r}") from None
    if not np.isfinite(x):
        raise SceneError(f"{where}.{key}: non-finite value {value!r}")
    if positive and x <= 0:
        raise SceneError(f"{where}.{key}: must be > 0, got {x}")
    if nonnegative and x < 0:
        raise SceneError(f"{where}.{key}: must be >= 0, got {x}")
    return x


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _all_numbers(value) -> bool:
    """A flat list / tuple / numeric array of numbers (what a vector field may hold)."""
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf"
    return isinstance(value, (list, tuple)) and all(_is_number(v) for v in value)


def check_keys(block: dict, allowed: set[str], where: str) -> None:
    if not isinstance(block, dict):
        raise SceneError(f"{where}: expected a mapping, got {type(block).__name__}")
    unknown = sorted(set(block) - set(allowed), key=repr)
    if unknown:
        raise SceneError(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")


def _parse_static(block, pose0, where, seed):
    check_keys(block, {"type"}, where)
    return StaticMotion(pose0)


def _parse_linear(block, pose0, where, seed):
    check_keys(block, {"type", "velocity", "angular_velocity"}, where)
    return LinearMotion(pose0, get_vector(block, "velocity", 3, where),
                        get_vector(block, "angular_velocity", 3, where, default=(0.0, 0.0, 0.0)))


def _get_flag(block, key, where, default=False):
    v = block.get(key, default)
    if not isinstance(v, bool):
        raise SceneError(f"{where}.{key}: expected true/false, got {v!r}")
    return v


def _motion_rng(seed: int) -> np.random.Generator:
    return np.random.default_rng([abs(int(seed)), int(seed < 0)])


def _parse_setpoint(block, pose0, where, seed):
    check_keys(block, {"type", "speed", "heading", "altitude", "time_constant", "speed_noise",
                       "heading_noise", "altitude_noise", "changes", "speed_limits", "step",
                       "yaw_follows_heading"}, where)
    lims = get_vector(block, "speed_limits", 2, where, default=(0.0, np.inf))
    if not (0 <= lims[0] < lims[1]):
        raise SceneError(f"{where}.speed_limits: expected 0 <= min < max, got {lims.tolist()}")
    speed = get_number(block, "speed", where, default=0.0)
    if not lims[0] <= speed <= lims[1]:
        raise SceneError(f"{where}.speed: {speed} is outside speed_limits {lims.tolist()}")
    changes = block.get("changes", [])
    if not isinstance(changes, list):
        raise SceneError(f"{where}.changes: expected a list of {{t, speed|heading|altitude}}")
    parsed = []
    for j, c in enumerate(changes):
        w = f"{where}.changes[{j}]"
        check_keys(c, {"t", "speed", "heading", "altitude"}, w)
        d = {"t": get_number(c, "t", w, nonnegative=True)}
        for key in ("speed", "heading", "altitude"):
            if key in c:
                d[key] = get_number(c, key, w)
        if len(d) == 1:
            raise SceneError(f"{w}: give at least one of speed, heading, altitude")
        if "speed" in d and not lims[0] <= d["speed"] <= lims[1]:
            raise SceneError(f"{w}.speed: {d['speed']} is outside speed_limits {lims.tolist()}")
        parsed.append(d)
    return SetpointMotion(
        pose0, speed=speed,
        heading=get_number(block, "heading", where) if "heading" in block else None,
        altitude=get_number(block, "altitude", where) if "altitude" in block else None,
        time_constant=get_number(block, "time_constant", where, default=0.5, positive=True),
        speed_noise=get_number(block, "speed_noise", where, default=0.0, nonnegative=True),
        heading_noise=get_number(block, "heading_noise", where, default=0.0, nonnegative=True),
        altitude_noise=get_number(block, "altitude_noise", where, default=0.0, nonnegative=True),
        changes=parsed, speed_limits=tuple(lims),
        step=get_number(block, "step", where, default=0.005, positive=True),
        yaw_follows_heading=_get_flag(block, "yaw_follows_heading", where),
        rng=_motion_rng(seed))


def _parse_waypoints(block, pose0, where, seed):
    check_keys(block, {"type", "points", "times", "speed", "loop", "yaw_follows_heading"}, where)
    pts = block.get("points")
    if not isinstance(pts, list) or not pts:
        raise SceneError(f"{where}.points: expected a non-empty list of [x, y, z]")
    points = [get_vector({f"points[{j}]": p}, f"points[{j}]", 3, where) for j, p in enumerate(pts)]
    if ("times" in block) == ("speed" in block):
        raise SceneError(f"{where}: give exactly one of 'times' or 'speed'")
    if "times" in block:
        times = get_vector(block, "times", len(points), where)
        if np.any(np.diff(np.concatenate([[0.0], times])) <= 0):
            raise SceneError(f"{where}.times: must be strictly increasing and > 0, got {times.tolist()}")
    else:
        speed = get_number(block, "speed", where, positive=True)
        allp = np.vstack([pose0[:3, 3]] + points)
        seg = np.linalg.norm(np.diff(allp, axis=0), axis=1)
        if np.any(seg <= 0):
            raise SceneError(f"{where}.points: consecutive waypoints must differ")
        times = np.cumsum(seg) / speed
    return WaypointsMotion(pose0, points, times, loop=_get_flag(block, "loop", where),
                           yaw_follows_heading=_get_flag(block, "yaw_follows_heading", where))


MOTION_TYPES: dict[str, Callable[[dict, np.ndarray, str, int], Motion]] = {
    "static": _parse_static,
    "linear": _parse_linear,
    "setpoint": _parse_setpoint,
    "waypoints": _parse_waypoints,
}


def parse_motion(block, pose0: np.ndarray, where: str, seed: int) -> Motion:
    """Build a :class:`Motion` from a scene's ``motion`` block (``None`` means static)."""
    if block is None:
        return StaticMotion(pose0)
    if not isinstance(block, dict):
        raise SceneError(f"{where}: expected a mapping with a 'type', got {block!r}")
    kind = block.get("type")
    if not isinstance(kind, str) or kind not in MOTION_TYPES:
        raise SceneError(f"{where}.type: unknown motion {kind!r} (known: {', '.join(sorted(MOTION_TYPES))})")
    return MOTION_TYPES[kind](block, pose0, where, seed)
