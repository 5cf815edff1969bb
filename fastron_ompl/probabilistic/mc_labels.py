"""Monte-Carlo labels (report section 4.1, step 3) and obstacle-pose sampling from the tracker.

Two sources of randomness make a label a Bernoulli variable rather than a sign:

- the **support point** is a Gaussian ``N(m, C)`` (the IK shift of issue 5 with the tracker's
  covariance): :func:`support_point_frequencies` samples it ``K`` times and labels each sample with
  the geometric checker at the estimated obstacle poses;
- the **obstacle pose** is a Gaussian (the tracker's predictive distribution ``N(m_pose, C_pose)``
  of ``[x, y, z, yaw]`` per moving obstacle, :class:`PoseDistribution`):
  :func:`collision_frequencies` labels each configuration under ``K`` sampled poses.

Either way the label is the sampled frequency ``p_hat = (#collisions) / K``. The probabilistic
models train on it as a **soft target** ``t = p_hat`` in the Bernoulli likelihood
``t log g(F) + (1 - t) log g(-F)`` (report eq. 38), not as ``K`` weighted hard labels: for that
likelihood the two are the same objective (weights ``t`` on +1 and ``1 - t`` on -1), but the soft
target keeps one row per configuration, so the design matrix and the Hessian stay ``N x M`` instead
of ``2N x M``. The deterministic Fastron (whose perceptron only takes +1/-1) gets the majority label
``p_hat > 1/2`` (:func:`majority_labels`).

The same frequencies over many poses are the calibration ground truth of ``bench/bench_calibration.py``.
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.models.training import reflect_into_limits


def _rz(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(np.shape(yaw) + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


class PoseDistribution:
    """Independent Gaussian poses of the moving obstacles; the others fixed (section 3: obstacles independent).

    ``obstacles``: the scene's obstacle list; ``fixed``: list of 4x4 poses (one per obstacle, used
    for those without a Gaussian); ``gaussians``: name -> ``(mean (4,), cov (4, 4))`` of
    ``[x, y, z, yaw]``. A sampled pose keeps the fixed pose's roll and pitch and turns it about the
    world z axis by ``yaw - yaw_fixed``.
    """

    def __init__(self, obstacles, fixed, gaussians: dict):
        self.names = [o.name for o in obstacles]
        self.fixed = [np.asarray(T, dtype=float) for T in fixed]
        if len(self.fixed) != len(self.names):
            raise InputError(f"fixed: expected {len(self.names)} poses, got {len(self.fixed)}")
        unknown = set(gaussians) - set(self.names)
        if unknown:
            raise InputError(f"gaussians: unknown obstacle(s) {sorted(unknown)}")
        self.gaussians = {}
        for name, (m, C) in gaussians.items():
            m, C = np.asarray(m, dtype=float), np.asarray(C, dtype=float)
            if m.shape != (4,) or C.shape != (4, 4) or not (np.all(np.isfinite(m)) and np.all(np.isfinite(C))):
                raise InputError(f"gaussians[{name}]: expected a finite mean (4,) and covariance (4, 4)")
            self.gaussians[name] = (m, 0.5 * (C + C.T))

    @classmethod
    def from_horizon(cls, scene, horizon: dict, t: float) -> PoseDistribution:
        """From :meth:`SceneTracker.predict_horizon` output (name -> Horizon) at time ``t``."""
        g = {}
        for o in scene.obstacles:
            if o.moving:
                if o.name not in horizon:
                    raise InputError(f"horizon: no prediction for moving obstacle {o.name!r}")
                g[o.name] = horizon[o.name].at(t)
        fixed = []
        for o in scene.obstacles:
            T = np.array(o.pose0, dtype=float)
            if o.name in g:
                T = planar_pose(T, g[o.name][0])
            fixed.append(T)
        return cls(scene.obstacles, fixed, g)

    def mean_poses(self) -> list[np.ndarray]:
        """The poses at the Gaussians' means (the tracker's point estimate)."""
        return [planar_pose(T, self.gaussians[n][0]) if n in self.gaussians else T.copy()
                for n, T in zip(self.names, self.fixed)]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` joint draws of all obstacle poses, shape (n, n_obstacles, 4, 4)."""
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        out = np.tile(np.stack(self.fixed), (int(n), 1, 1, 1))
        for k, name in enumerate(self.names):
            if name not in self.gaussians:
                continue
            m, C = self.gaussians[name]
            x = rng.multivariate_normal(m, C, size=int(n), method="eigh")
            out[:, k] = planar_pose(self.fixed[k], x)
        return out


def planar_pose(T0, xyzyaw) -> np.ndarray:
    """Pose(s) with position ``xyzyaw[..., :3]`` and yaw ``xyzyaw[..., 3]``, roll/pitch as in ``T0``."""
    x = np.asarray(xyzyaw, dtype=float)
    yaw0 = np.arctan2(T0[1, 0], T0[0, 0])
    out = np.broadcast_to(np.eye(4), x.shape[:-1] + (4, 4)).copy()
    out[..., :3, :3] = _rz(x[..., 3] - yaw0) @ T0[:3, :3]
    out[..., :3, 3] = x[..., :3]
    return out


def collision_frequencies(checker, Q, poses) -> np.ndarray:
    """Per configuration, the fraction of obstacle poses ``poses`` (K, n_obs, 4, 4) under which it collides.

    Every configuration sees every pose (K * N geometric checks). The checker's poses are restored.
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 4 or poses.shape[1:] != (checker.n_obs, 4, 4) or len(poses) == 0:
        raise InputError(f"poses: expected shape (K, {checker.n_obs}, 4, 4) with K >= 1, got {poses.shape}")
    saved = checker.poses
    hits = np.zeros(len(np.atleast_2d(Q)))
    try:
        for P in poses:
            checker.set_poses(list(P))
            hits += checker.collides(Q)
    finally:
        checker.set_poses(saved)
    return hits / len(poses)


def distances_under_poses(checker, Q, poses, rng: np.random.Generator) -> np.ndarray:
    """Signed distance of each configuration under ONE pose drawn at random from ``poses`` (K, n_obs, 4, 4).

    A sample of ``d(q, pose)`` with ``pose`` from the pose distribution: what the GP of
    :mod:`fastron_ompl.probabilistic.gp` regresses on (its noise variance then absorbs the pose scatter).
    """
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 4 or poses.shape[1:] != (checker.n_obs, 4, 4) or len(poses) == 0:
        raise InputError(f"poses: expected shape (K, {checker.n_obs}, 4, 4) with K >= 1, got {poses.shape}")
    pick = rng.integers(0, len(poses), size=len(Q))
    out = np.empty(len(Q))
    saved = checker.poses
    try:
        for k in np.unique(pick):
            rows = np.flatnonzero(pick == k)
            checker.set_poses(list(poses[k]))
            out[rows] = checker.distances(Q[rows]).distance
    finally:
        checker.set_poses(saved)
    return out


def sample_support_points(robot, means, covs, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """``n_samples`` draws of each ``N(means[j], covs[j])`` (joint space), (M, K, nq), folded into the limits."""
    means = np.atleast_2d(np.asarray(means, dtype=float))
    M, nq = means.shape
    covs = np.asarray(covs, dtype=float)
    if covs.shape != (M, nq, nq):
        raise InputError(f"covs: expected shape {(M, nq, nq)}, got {covs.shape}")
    if int(n_samples) < 1:
        raise InputError(f"n_samples: expected >= 1, got {n_samples}")
    w, V = np.linalg.eigh(0.5 * (covs + covs.transpose(0, 2, 1)))
    L = V * np.sqrt(np.maximum(w, 0.0))[:, None, :]
    z = rng.standard_normal((M, int(n_samples), nq))
    S = means[:, None, :] + np.einsum("mij,mkj->mki", L, z)
    return reflect_into_limits(S.reshape(-1, nq), robot.lower, robot.upper).reshape(M, int(n_samples), nq)


def support_point_frequencies(checker, means, covs, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """Monte-Carlo label of each uncertain support point: its sampled collision frequency (M,) in [0, 1]."""
    S = sample_support_points(checker.robot, means, covs, n_samples, rng)
    M, K, nq = S.shape
    return checker.collides(S.reshape(-1, nq)).reshape(M, K).mean(axis=1)


def majority_labels(freq) -> np.ndarray:
    """+1 where the Monte-Carlo frequency is above 1/2, else -1 (for the deterministic Fastron)."""
    return np.where(np.asarray(freq, dtype=float) > 0.5, 1, -1).astype(np.int8)
