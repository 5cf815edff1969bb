"""The world over time: obstacle poses at any time ``t`` from the truth or from the tracker's belief.

Two sources answer the same questions (report section 2.1 and 3.1):

- :class:`TruthWorld`: the scene's own obstacle motion (``Obstacle.pose(t)``), known exactly. The
  ablation switch of the dynamic update ("truth-driven").
- :class:`TrackedWorld`: what the robot believes. A simulated sensor (:mod:`fastron_ompl.world.sensor`)
  observes the moving obstacles and one UKF per obstacle (:class:`~fastron_ompl.tracking.ukf.SceneTracker`)
  filters them; ``state(t)`` is the filtered estimate, ``motion(t, dt)`` the predicted motion from
  ``t`` to ``t + dt`` with its uncertainty (sigma points of the filter state pushed through the
  process model, eq. 16-20). Static obstacles are known from the map.

Both give a :class:`WorldState` (``poses``: one 4x4 per obstacle) that a
:class:`~fastron_ompl.geometry.collision.GroundTruthChecker` is set to with :meth:`WorldState.apply`, and an
:class:`ObstacleMotion`: per obstacle the relative transform ``D_k = T_k(t+dt) T_k(t)^-1`` that
carries a point fixed in the obstacle's (generalised) rigid body from ``t`` to ``t + dt``
(``p' = D_k p``, report section 2.1), and optionally an unscented set of such transforms from which
``Cov(dx)`` follows for any point.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.transforms import inverse, rotation_from_rotvec, yaw_of
from fastron_ompl.world.motion import Motion


@dataclass
class WorldState:
    """Obstacle poses at time ``t``: ``poses[k]`` (4x4, world); ``covs[k]`` the (4, 4) covariance of
    ``[x, y, z, yaw]`` (``None`` when the pose is known exactly); ``source`` 'truth' | 'estimate' |
    'prediction'."""

    t: float
    poses: list
    covs: list
    source: str

    def apply(self, checker) -> None:
        """Set ``checker`` (a GroundTruthChecker) to this world state."""
        checker.set_poses(self.poses)


@dataclass
class ObstacleMotion:
    """Motion of every obstacle from ``t`` to ``t + dt``.

    ``transforms`` (K, 4, 4): mean relative transforms ``D_k = T_k(t+dt) T_k(t)^-1``.
    ``sigma`` (K, S, 4, 4) with weights ``wm``, ``wc`` (S,): an unscented set of relative transforms
    per obstacle (``None``: the motion is known exactly). Obstacles known to be static have
    ``D_k = I`` in every sigma point.
    """

    t: float
    dt: float
    transforms: np.ndarray
    sigma: np.ndarray | None = None
    wm: np.ndarray | None = None
    wc: np.ndarray | None = None

    def displacement(self, points, obstacles) -> tuple[np.ndarray, np.ndarray | None]:
        """``dx = D_k p - p`` (M, 3) for world points ``p`` (M, 3) moving with obstacle ``k``
        (``obstacles`` (M,)), and ``Cov(dx)`` (M, 3, 3) or ``None`` (report section 2.1 / 3.1).

        With sigma points the mean and covariance are the unscented transform of
        ``D -> D p - p`` (eq. 27-28 applied to the displacement); rotation of the obstacle is
        included, so a point away from the obstacle's centre sweeps an arc, not a translation.
        """
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        k = np.asarray(obstacles, dtype=int).reshape(-1)
        if len(k) != len(P):
            raise InputError(f"obstacles: expected {len(P)} obstacle indices, got {len(k)}")
        if len(k) and (k.min() < 0 or k.max() >= len(self.transforms)):
            raise InputError(f"obstacles: index out of range 0..{len(self.transforms) - 1}")
        if self.sigma is None:
            D = self.transforms[k]
            return np.einsum("mab,mb->ma", D[:, :3, :3], P) + D[:, :3, 3] - P, None
        assert self.wm is not None and self.wc is not None         # given with the sigma points
        S = self.sigma[k]                                           # (M, S, 4, 4)
        dxs = np.einsum("msab,mb->msa", S[..., :3, :3], P) + S[..., :3, 3] - P[:, None, :]
        mean = np.einsum("s,msa->ma", self.wm, dxs)
        r = dxs - mean[:, None, :]
        cov = np.einsum("s,msa,msb->mab", self.wc, r, r)
        return mean, cov


def pose_from_mean(m, reference: np.ndarray) -> np.ndarray:
    """4x4 pose from a tracker mean ``[x, y, z, yaw]``: roll and pitch of ``reference`` kept, yaw
    replaced (``Rz(yaw - yaw_ref) R_ref``)."""
    T = np.array(reference, dtype=float)
    d = float(m[3]) - yaw_of(reference)
    c, s = np.cos(d), np.sin(d)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ reference[:3, :3]
    T[:3, 3] = m[:3]
    return T


class TruthWorld:
    """The scene's true obstacle motion (``obstacles``: objects with ``.pose(t)``)."""

    source = "truth"

    def __init__(self, obstacles):
        self.obstacles = list(obstacles)

    @classmethod
    def from_scene(cls, scene) -> TruthWorld:
        return cls(scene.obstacles)

    def advance(self, t: float) -> None:
        """Nothing to observe: the truth is known at any time."""

    def state(self, t: float) -> WorldState:
        _check_time(t, "t")
        return WorldState(float(t), [o.pose(t) for o in self.obstacles], [None] * len(self.obstacles),
                          "truth")

    def next_state(self, t: float, dt: float) -> WorldState:
        """The world the model is labelled against for time ``t + dt`` (the truth there)."""
        return self.state(t + dt)

    def states(self, t: float, times, step: float | None = None) -> list[WorldState]:
        """The truth at each of ``times``."""
        return [self.state(float(tau)) for tau in _check_times(t, times)]

    def motion(self, t: float, dt: float) -> ObstacleMotion:
        _check_time(t, "t")
        _check_time(dt, "dt", positive=True)
        D = np.stack([o.pose(t + dt) @ inverse(o.pose(t)) for o in self.obstacles]) \
            if self.obstacles else np.zeros((0, 4, 4))
        return ObstacleMotion(float(t), float(dt), D)


class TrackedWorld:
    """The robot's belief: a simulated sensor plus one UKF per moving obstacle.

    ``advance(t)`` fuses every sensor frame up to ``t``. ``state(t)`` is the filtered estimate;
    ``next_state(t, dt)`` the prediction at ``t + dt`` (the world the model is labelled against);
    ``motion(t, dt)``: the relative transforms from the estimate at ``t`` to the prediction at
    ``t + dt``, with sigma points of the filter state (Merwe, the filter's own parameters) pushed
    through the noise-free process model ``F`` (eq. 16-20) so ``Cov(dx)`` carries the uncertainty
    of the obstacle's speed, heading and position. Process noise enters the setpoints only (eq. 16)
    and reaches the position two filter steps later, so over one step it does not change ``dx``;
    over longer ``dt`` it is left out (``dx`` then is slightly over-confident).

    Rotation: the filter knows the yaw only of obstacles whose yaw follows their heading; a spinning
    obstacle (``linear`` motion with ``angular_velocity``) is tracked with its fixed initial yaw.
    """

    source = "estimate"

    def __init__(self, scene, rng: np.random.Generator, sensor=None, tracker=None):
        from fastron_ompl.tracking.ukf import SceneTracker
        from fastron_ompl.world.sensor import SimulatedSensor

        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        self.scene = scene
        self.obstacles = list(scene.obstacles)
        self.sensor = sensor if sensor is not None else SimulatedSensor.from_scene(scene, rng=rng)
        self.tracker = tracker if tracker is not None else SceneTracker(scene)
        for name, tr in self.tracker.tracks.items():
            if tr.method != "ukf":
                raise InputError(f"tracker.method: TrackedWorld needs the UKF, track {name!r} is {tr.method!r}")
        self.t_observed = -np.inf
        self._frame_k = 0

    def advance(self, t: float) -> None:
        """Fuse sensor frames at ``k / f_O <= t`` not fused yet."""
        _check_time(t, "t")
        rate = self.sensor.rate
        while self._frame_k / rate <= t + 1e-9:
            self.tracker.process(self.sensor.frame(self._frame_k / rate))
            self._frame_k += 1
        self.t_observed = max(self.t_observed, float(t))

    def _moving(self):
        return [(k, o, self.tracker.tracks[o.name]) for k, o in enumerate(self.obstacles)
                if o.name in self.tracker.tracks]

    def state(self, t: float) -> WorldState:
        self.advance(t)
        poses = [o.pose0.copy() for o in self.obstacles]
        covs: list = [None] * len(self.obstacles)
        for k, o, tr in self._moving():
            m, C = tr.estimate(t)
            poses[k] = pose_from_mean(m, o.pose0)
            covs[k] = C
        return WorldState(float(t), poses, covs, "estimate")

    def next_state(self, t: float, dt: float) -> WorldState:
        _check_time(dt, "dt", positive=True)
        self.advance(t)
        poses = [o.pose0.copy() for o in self.obstacles]
        covs: list = [None] * len(self.obstacles)
        for k, o, tr in self._moving():
            m, C = tr.estimate(t + dt)        # after the last filter step this predicts
            poses[k] = pose_from_mean(m, o.pose0)
            covs[k] = C
        return WorldState(float(t + dt), poses, covs, "prediction")

    def states(self, t: float, times, step: float | None = None) -> list[WorldState]:
        """The belief at ``t`` about each of ``times`` (>= ``t``): per track one horizon prediction
        (predict steps of ``step`` s, default the tracker's 1/f_P; eq. 26-28) interpolated at the
        times, instead of one prediction per time (the replanning loop asks for a whole horizon
        every cycle)."""
        from fastron_ompl.tracking.ukf import _interp

        times = _check_times(t, times)
        self.advance(t)
        poses = [[o.pose0.copy() for o in self.obstacles] for _ in times]
        covs: list = [[None] * len(self.obstacles) for _ in times]
        for k, o, tr in self._moving():
            hz = None
            if tr.initialized and times[-1] > tr.t + 1e-9:
                T = times[-1] - tr.t
                hz = tr.predict_horizon(T, None if step is None else T / max(1, int(np.ceil(T / step - 1e-9))))
                m0, C0 = tr.estimate(tr.t)
                hz_t = np.r_[tr.t, hz.times]
                hz_m, hz_C = np.vstack([m0, hz.means]), np.concatenate([C0[None], hz.covs])
            for j, tau in enumerate(times):
                m, C = tr.estimate(tau) if hz is None or tau <= tr.t + 1e-9 else _interp(hz_t, hz_m, hz_C, tau)
                poses[j][k] = pose_from_mean(m, o.pose0)
                covs[j][k] = C
        src = ["estimate" if tau <= t + 1e-12 else "prediction" for tau in times]
        return [WorldState(float(tau), P, C, sv) for tau, P, C, sv in zip(times, poses, covs, src)]

    def motion(self, t: float, dt: float) -> ObstacleMotion:
        from filterpy.kalman import MerweScaledSigmaPoints

        from fastron_ompl.tracking.ukf import fx_setpoint

        _check_time(dt, "dt", positive=True)
        self.advance(t)
        K = len(self.obstacles)
        moving = self._moving()
        n = 8
        pts = None
        for _, _, tr in moving:
            if tr.initialized:
                c = tr.config
                pts = MerweScaledSigmaPoints(n, alpha=c.alpha, beta=c.beta, kappa=c.kappa)
                break
        S = 2 * n + 1
        sigma = np.tile(np.eye(4), (K, S, 1, 1))
        D = np.tile(np.eye(4), (K, 1, 1))
        if pts is None:   # no track started: hold still, no spread (the caller sees no motion)
            return ObstacleMotion(float(t), float(dt), D, sigma, np.full(S, 1.0 / S), np.zeros(S))
        for k, o, tr in moving:
            if not tr.initialized:
                continue
            cfg = tr.config
            # the filter state at t (tracks step at the sensor/prediction ticks; predict to t if behind)
            x, P = tr.x.copy(), tr.P.copy()
            steps_to_t = max(0, int(round((t - tr.t) / cfg.step)))
            chi = pts.sigma_points(x, 0.5 * (P + P.T))
            chi_t = chi.copy()
            for _ in range(steps_to_t):
                chi_t = fx_setpoint(chi_t, cfg.step, cfg.time_constant)
            chi_n = chi_t.copy()
            n_steps = max(1, int(round(dt / cfg.step)))
            for _ in range(n_steps):
                chi_n = fx_setpoint(chi_n, dt / n_steps, cfg.time_constant)
            yaw_fixed = None if cfg.yaw_follows_heading else float(tr.estimate(t)[0][3])
            for i in range(S):
                Ta = _pose_of_state(chi_t[i], o.pose0, yaw_fixed)
                Tb = _pose_of_state(chi_n[i], o.pose0, yaw_fixed)
                sigma[k, i] = Tb @ inverse(Ta)
            xm_t = _pose_of_state(pts.Wm @ chi_t, o.pose0, yaw_fixed, chi_t, pts.Wm)
            xm_n = _pose_of_state(pts.Wm @ chi_n, o.pose0, yaw_fixed, chi_n, pts.Wm)
            D[k] = xm_n @ inverse(xm_t)
        return ObstacleMotion(float(t), float(dt), D, sigma, pts.Wm.copy(), pts.Wc.copy())


def _pose_of_state(x, reference, yaw_fixed, chi=None, wm=None) -> np.ndarray:
    """Pose of a UKF state ``[r_rho, r_psi, r_z, y_rho, y_psi, z, x, y]`` (yaw = heading ``y_psi``
    when the obstacle's yaw follows it, else ``yaw_fixed``); circular mean of the heading when
    ``chi``/``wm`` are given."""
    if yaw_fixed is not None:
        yaw = yaw_fixed
    elif chi is not None:
        yaw = float(np.arctan2(wm @ np.sin(chi[:, 4]), wm @ np.cos(chi[:, 4])))
    else:
        yaw = float(x[4])
    return pose_from_mean(np.array([x[6], x[7], x[5], yaw]), reference)


class CrossingMotion(Motion):
    """Constant velocity through a centre point at time ``t_mid``, optionally spinning at a constant
    angular velocity about the obstacle's own centre (used by the benchmark to sweep speeds while
    keeping the pass by the robot at the same time): ``p(t) = c + v (t - t_mid)``,
    ``R(t) = Rot(w (t - t_mid)) R_c``."""

    kind = "linear"

    def __init__(self, centre_pose, velocity, angular_velocity=(0.0, 0.0, 0.0), t_mid: float = 0.0):
        self.centre_pose = np.array(centre_pose, dtype=float)
        self.velocity = np.asarray(velocity, dtype=float)
        self.angular_velocity = np.asarray(angular_velocity, dtype=float)
        self.t_mid = float(t_mid)
        if self.velocity.shape != (3,) or self.angular_velocity.shape != (3,):
            raise InputError("velocity, angular_velocity: expected 3 numbers each")
        self.pose0 = self.pose(0.0)

    def pose(self, t: float) -> np.ndarray:
        s = float(t) - self.t_mid
        T = self.centre_pose.copy()
        T[:3, 3] += self.velocity * s
        T[:3, :3] = rotation_from_rotvec(self.angular_velocity * s) @ self.centre_pose[:3, :3]
        return T


def _check_times(t, times) -> np.ndarray:
    _check_time(t, "t")
    times = np.asarray(times, dtype=float).reshape(-1)
    if len(times) == 0 or not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0) or times[0] < t - 1e-9:
        raise InputError(f"times: expected finite, non-decreasing times from t = {t} on, got {times}")
    return times


def _check_time(t, name, positive=False):
    try:
        v = float(t)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {t!r}") from None
    if not np.isfinite(v) or (positive and v <= 0):
        raise InputError(f"{name}: expected a finite number{' > 0' if positive else ''}, got {t!r}")


class OrbitMotion(Motion):
    """Translation along a horizontal circle about a vertical axis through ``axis_point`` at a
    constant tangential ``speed`` (m/s; the sign sets the direction), starting from ``pose0``, with
    an optional constant spin ``spin`` (rad/s) about the obstacle's own vertical axis. Without spin
    the orientation is fixed (a pure, curved translation). Used by the benchmark: an obstacle that
    stays within the arm's reach at any speed."""

    kind = "linear"

    def __init__(self, pose0, axis_point=(0.0, 0.0, 0.0), speed: float = 0.1, spin: float = 0.0):
        self.pose0 = np.array(pose0, dtype=float)
        self.axis_point = np.asarray(axis_point, dtype=float)
        r = self.pose0[:2, 3] - self.axis_point[:2]
        self.radius = float(np.hypot(*r))
        if self.radius < 1e-9:
            raise InputError("axis_point: the obstacle's start lies on the orbit axis (radius 0)")
        self.phase0 = float(np.arctan2(r[1], r[0]))
        self.speed, self.spin = float(speed), float(spin)

    def pose(self, t: float) -> np.ndarray:
        a = self.phase0 + self.speed * float(t) / self.radius
        T = self.pose0.copy()
        T[0, 3] = self.axis_point[0] + self.radius * np.cos(a)
        T[1, 3] = self.axis_point[1] + self.radius * np.sin(a)
        T[:3, :3] = rotation_from_rotvec((0.0, 0.0, self.spin * float(t))) @ self.pose0[:3, :3]
        return T
