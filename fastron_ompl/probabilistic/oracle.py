"""Monte-Carlo collision-probability oracle: exact ball checks under sampled obstacle poses.

With obstacle poses ``T`` uncertain (the trackers' predictive distributions, obstacles independent,
report section 3), the probability that configuration ``q`` collides is estimated by

    p_hat(q) = (1 / S) sum_{k=1..S} 1[q collides at poses T^(k)],   T^(k) ~ p(T)          (1)

with the exact ball check of :class:`~fastron_ompl.geometry.exact_balls.ExactBallChecker` as the indicator
(conservative by the cover's tolerance). ``p_hat`` is unbiased with standard error
``sqrt(p (1 - p) / S)`` (<= 0.016 at S = 1000). The same ``S`` pose sets are used for every
configuration (common random numbers: differences between configurations are not noise), and one
compiled call answers a batch: forward kinematics once per configuration, the static obstacles
once, then every sample's moving-obstacle poses.

Pose samples: :meth:`MonteCarloOracle.set_pose_distributions` draws them from Gaussians about mean
poses -- 3x3 covariance: position only, ``t = t_mean + d``, ``d ~ N(0, C)``; 6x6: ``[d, w] ~ N(0, C)``
with ``w`` a rotation vector in the world frame, ``R = Exp(w) R_mean`` (rotation about the
obstacle's own origin); ``None``: fixed. Or pass draws made elsewhere (for example
:meth:`fastron_ompl.probabilistic.mc_labels.PoseDistribution.sample`) to :meth:`~MonteCarloOracle.set_pose_samples`.
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.exact_balls import MODE_ANY, check_poses, fk_ball_mc, world_balls_check, world_cloud_check


class MonteCarloOracle:
    """``collision_probability(Q)`` = eq. (1) over ``n_samples`` pose sets, exact ball checks.

    ``checker``: an :class:`~fastron_ompl.geometry.exact_balls.ExactBallChecker` (its cover, margin, obstacles;
    its own poses are not changed). ``rng``: a seeded ``numpy.random.Generator`` (or an int seed).
    Until poses are given, every sample is the checker's current poses (p in {0, 1}).
    Attributes: ``poses_`` (S, O, 4, 4), ``moving_`` (O,) bool (obstacles whose pose varies over the
    samples), ``n_checks`` (configuration x sample checks answered).
    """

    def __init__(self, checker, n_samples: int = 1000, rng=0):
        if isinstance(n_samples, bool) or int(n_samples) < 1:
            raise InputError(f"n_samples: expected a positive integer, got {n_samples!r}")
        if isinstance(rng, (int, np.integer)):
            rng = np.random.default_rng(int(rng))
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng: expected a numpy.random.Generator or an int seed, got {type(rng).__name__}")
        self.checker = checker
        self.n_samples = int(n_samples)
        self.rng = rng
        self.n_checks = 0
        self.set_pose_samples(np.asarray(checker.poses, dtype=float).reshape(1, checker.n_obs, 4, 4))

    # ------------------------------------------------------------------ pose distributions
    def set_pose_distributions(self, means, covs) -> MonteCarloOracle:
        """Draw ``n_samples`` pose sets: ``means`` one 4x4 per obstacle, ``covs`` one per obstacle:
        None (fixed), (3, 3) position or (6, 6) position + rotation vector covariance (m, rad)."""
        O = self.checker.n_obs
        means = check_poses(means, O, "means")
        covs = list(covs) if covs is not None else [None] * O
        if len(covs) != O:
            raise InputError(f"covs: expected {O} covariances (None, 3x3 or 6x6), got {len(covs)}")
        S = self.n_samples
        out = np.repeat(means[None], S, axis=0)
        for k, C in enumerate(covs):
            if C is None:
                continue
            C = np.asarray(C, dtype=float)
            if C.shape not in ((3, 3), (6, 6)) or not np.all(np.isfinite(C)):
                raise InputError(f"covs[{k}]: expected None or a finite 3x3 / 6x6 covariance, got shape {C.shape}")
            C = 0.5 * (C + C.T)
            if np.linalg.eigvalsh(C).min() < -1e-12 * max(1.0, np.abs(C).max()):
                raise InputError(f"covs[{k}]: not positive semi-definite")
            if not C.any():
                continue
            x = self.rng.multivariate_normal(np.zeros(len(C)), C, size=S, method="eigh")
            out[:, k, :3, 3] += x[:, :3]
            if len(C) == 6:
                out[:, k, :3, :3] = _exp_so3(x[:, 3:]) @ means[k, :3, :3]
        return self.set_pose_samples(out)

    def set_pose_samples(self, poses) -> MonteCarloOracle:
        """Use the given draws ``poses`` (S, O, 4, 4) as the samples of eq. (1) (S may differ from
        ``n_samples``). Point clouds must be fixed across the samples."""
        P = np.asarray(poses, dtype=float)
        O = self.checker.n_obs
        if P.ndim != 4 or P.shape[1:] != (O, 4, 4) or len(P) < 1:
            raise InputError(f"poses: expected shape (S, {O}, 4, 4) with S >= 1, got {P.shape}")
        check_poses(P.reshape(-1, 4, 4), len(P) * O, "poses")
        ck = self.checker
        self.poses_ = P
        self.moving_ = ~np.all(P == P[:1], axis=(0, 2, 3))
        if self.moving_[ck._cloud_idx].any():
            k = int(ck._cloud_idx[self.moving_[ck._cloud_idx]][0])
            raise InputError(f"poses: point cloud obstacles[{k}] must have the same pose in every sample")
        prim = ck._prim_idx
        stat, mov = ~self.moving_[prim], self.moving_[prim]
        P0 = P[0, prim]
        self._static = (ck._kind[stat], ck._prm[stat], np.ascontiguousarray(P0[stat, :3, :3]),
                        np.ascontiguousarray(P0[stat, :3, 3]))
        Pm = P[:, prim[mov]]
        self._kind_m, self._prm_m = ck._kind[mov], ck._prm[mov]
        C = P[0, ck._cloud_idx] if len(ck._cloud_idx) else np.zeros((0, 4, 4))
        self._cloud_pose = (np.ascontiguousarray(C[:, :3, :3]), np.ascontiguousarray(C[:, :3, 3]))
        # the fixed base does not depend on q: a sample where it collides counts for every configuration
        base_hit = np.zeros(len(P), dtype=bool)
        if ck._base is not None and O:
            _, off, rad = ck._base
            Pb = np.ascontiguousarray(off[None])
            if _base_hits(Pb, rad, *self._static, ck.margin) or self._cloud_world_hits(Pb, rad).any():
                base_hit[:] = True
            else:
                for k in range(len(P)):
                    base_hit[k] = _base_hits(Pb, rad, self._kind_m, self._prm_m, np.ascontiguousarray(Pm[k, :, :3, :3]),
                                             np.ascontiguousarray(Pm[k, :, :3, 3]), ck.margin)
        self._n_base = int(base_hit.sum())
        free = ~base_hit
        self._oR_m = np.ascontiguousarray(Pm[free, :, :3, :3])
        self._ot_m = np.ascontiguousarray(Pm[free, :, :3, 3])
        return self

    def _cloud_world_hits(self, P, radii):
        ck = self.checker
        out = np.zeros(P.shape[:2], dtype=bool)
        if ck._clouds:
            world_cloud_check(P, np.ascontiguousarray(radii), *ck._cl, *self._cloud_pose, ck.margin, out)
        return out

    @property
    def n_pose_samples(self) -> int:
        return len(self.poses_)

    # ------------------------------------------------------------------ queries
    def collision_counts(self, Q) -> np.ndarray:
        """Number of pose samples (N,) int under which each configuration collides."""
        ck = self.checker
        Q = ck._check_Q(Q)
        n = len(Q)
        S = self.n_pose_samples
        self.n_checks += n * S
        counts = np.zeros(n, dtype=np.int64)
        skip = np.zeros(n, dtype=bool)
        if ck._clouds:     # fixed clouds: a configuration that touches one collides in every sample
            ck.robot.check_q(Q, "Q")
            ck._cloud_pass(Q, np.arange(n), MODE_ANY, skip, np.zeros((1, 1), dtype=bool), *self._cloud_pose)
            counts[skip] = S - self._n_base
        if self._n_base < S:
            if fk_ball_mc(Q, ck._ib, ck._fb_fixed, *self._static, self._kind_m, self._prm_m, self._oR_m, self._ot_m,
                          ck.margin, skip, counts):
                ck.robot.check_q(Q, "Q")      # raises the error naming the row
        else:
            ck.robot.check_q(Q, "Q")
        return counts + self._n_base

    def collision_probability(self, Q) -> np.ndarray:
        """Eq. (1): the fraction (N,) of pose samples under which each configuration collides."""
        return self.collision_counts(Q) / self.n_pose_samples

    def standard_error(self, p) -> np.ndarray:
        """Binomial standard error ``sqrt(p (1 - p) / S)`` of eq. (1)'s estimate ``p``."""
        p = np.asarray(p, dtype=float)
        return np.sqrt(p * (1.0 - p) / self.n_pose_samples)


def _base_hits(P, radii, kind, prm, oR, ot, margin) -> bool:
    if len(kind) == 0:
        return False
    out = np.zeros(P.shape[:2], dtype=bool)
    return bool(world_balls_check(P, radii, kind, prm, oR, ot, margin, out).any())




def _exp_so3(w) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors ``w`` (N, 3) (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w, axis=1)
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K -= K.transpose(0, 2, 1)
    small = th < 1e-8
    a = np.where(small, 1.0 - th ** 2 / 6, np.sin(th) / np.where(small, 1.0, th))
    b = np.where(small, 0.5 - th ** 2 / 24, (1.0 - np.cos(th)) / np.where(small, 1.0, th) ** 2)
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)

