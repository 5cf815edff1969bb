"""Gaussian-process alternative (report section 1 ii): a GP over the signed distance, ``P(d < 0)``.

The geometric checker gives the signed distance ``d(q)`` (negative = penetration). A GP prior
``d ~ GP(c, k)`` with the RBF kernel ``k(x, x') = s_f^2 exp(-||x - x'||^2 / (2 l^2))`` on the
model's features (normalised joints or FK points) and Gaussian noise ``s_n^2`` is regressed on
``(q_i, d_i)``; the collision probability of a configuration is

    P(collision | q) = P(d < 0) = Phi(-mu_d(q) / sigma_d(q)),   sigma_d^2 = var_f(q) + s_n^2.

``s_n^2`` is part of ``sigma_d``: trained on distances observed under obstacle poses drawn from the
tracker's predictive distribution (one pose per configuration,
:func:`~fastron_ompl.probabilistic.mc_labels.distances_under_poses`),
the noise is the scatter of ``d`` caused by the pose uncertainty, which is what the probability has to
carry. (For a translating obstacle with isotropic position covariance ``S``, ``Var[d] ~ n^T S n`` is
the same everywhere, so one homoscedastic noise term is a fair model.)

**Bounded cost.** The *active set* holds at most ``max_active`` labelled configurations (the newest:
a moving world makes old distances stale); the posterior is the DTC / projected-process
approximation on ``n_inducing`` inducing points chosen from the active set by farthest-point
selection (seeded), so fitting costs ``O(n m^2)`` and a query ``O(m^2)`` whatever the history:

    L_m = chol(K_mm),  V = L_m^-1 K_mn,  A = I + s_n^-2 V V^T
    mu_d(x)  = c + s_n^-2 v^T A^-1 V (d - c),        v = L_m^-1 k_m(x)
    var_f(x) = s_f^2 - v^T v + v^T A^-1 v

Hyperparameters ``(l, s_f, s_n)`` maximise the exact marginal likelihood on a seeded subsample of at
most ``n_hyper`` points (L-BFGS-B on their logarithms); ``c`` is the active set's mean distance.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.optimize import minimize
from scipy.special import ndtr

from fastron_ompl.errors import InputError
from fastron_ompl.models.features import apply_features


def _sqdist(A, B):
    r2 = (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * (A @ B.T)
    return np.maximum(r2, 0.0)


def farthest_points(X, m: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``m`` rows of ``X`` by greedy farthest-point selection from a random first row."""
    n = len(X)
    m = min(int(m), n)
    idx = np.empty(m, dtype=int)
    idx[0] = int(rng.integers(n))
    d = _sqdist(X, X[idx[:1]])[:, 0]
    for k in range(1, m):
        idx[k] = int(np.argmax(d))
        d = np.minimum(d, _sqdist(X, X[idx[k]:idx[k] + 1])[:, 0])
    return idx


class SignedDistanceGP:
    """Sparse GP over signed distance with a bounded active set; the ``collision_probability`` protocol.

    Parameters
    ----------
    features : callable (N, nq) -> (N, D), e.g. :class:`~fastron_ompl.models.features.JointFeatures`.
    max_active : labelled configurations kept (newest first).
    n_inducing : inducing points of the DTC approximation.
    lengthscale, signal_std, noise_std : fixed hyperparameters; ``None`` = fit by marginal likelihood.
    n_hyper : subsample size for the hyperparameter fit.
    rng : ``numpy.random.Generator`` for the subsample and the inducing-point selection.
    """

    def __init__(self, features, rng: np.random.Generator, max_active: int = 2000, n_inducing: int = 300,
                 lengthscale: float | None = None, signal_std: float | None = None,
                 noise_std: float | None = None, n_hyper: int = 500, chunk: int = 4096):
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        if int(max_active) < 2 or int(n_inducing) < 1:
            raise InputError(f"max_active/n_inducing: expected max_active >= 2 and n_inducing >= 1, "
                             f"got {max_active}, {n_inducing}")
        for name, v in (("lengthscale", lengthscale), ("signal_std", signal_std), ("noise_std", noise_std)):
            if v is not None and not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: expected a positive number, got {v}")
        self.features = features
        self.rng = rng
        self.max_active = int(max_active)
        self.n_inducing = int(n_inducing)
        self.fixed = {"lengthscale": lengthscale, "signal_std": signal_std, "noise_std": noise_std}
        self.n_hyper = int(n_hyper)
        self.chunk = int(chunk)

    # ------------------------------------------------------------------ helpers
    def _phi(self, Q):
        # identity features: once fitted, queries need the training width
        width = self.X_.shape[1] if self.features is None and hasattr(self, "X_") else None
        return apply_features(self.features, Q, width)

    def _k(self, A, B):
        return self.signal_std_ ** 2 * np.exp(-0.5 * _sqdist(A, B) / self.lengthscale_ ** 2)

    @staticmethod
    def _check_d(d, n):
        d = np.asarray(d, dtype=float).reshape(-1)
        if d.size != n:
            raise InputError(f"d: expected {n} signed distances, got {d.size}")
        if not np.all(np.isfinite(d)):
            raise InputError("d: non-finite signed distance")
        return d

    # ------------------------------------------------------------------ fitting
    def fit(self, Q, d) -> SignedDistanceGP:
        """Fit hyperparameters and the sparse posterior on ``(Q, d)`` (the newest ``max_active`` rows)."""
        X = self._phi(Q)
        d = self._check_d(d, len(X))
        if len(X) < 2:
            raise InputError("Q: need at least 2 configurations to fit the GP")
        self.X_, self.d_ = X[-self.max_active:].copy(), d[-self.max_active:].copy()
        self._fit_hyper()
        return self._refit()

    def update(self, Q, d) -> SignedDistanceGP:
        """Add labelled configurations, drop the oldest beyond ``max_active``, refit the posterior
        (hyperparameters kept)."""
        if not hasattr(self, "X_"):
            return self.fit(Q, d)
        X = self._phi(Q)
        d = self._check_d(d, len(X))
        self.X_ = np.vstack([self.X_, X])[-self.max_active:]
        self.d_ = np.concatenate([self.d_, d])[-self.max_active:]
        return self._refit()

    def _fit_hyper(self):
        X, d = self.X_, self.d_
        n = min(len(X), self.n_hyper)
        sub = self.rng.choice(len(X), size=n, replace=False)
        Xs, ds = X[sub], d[sub] - d.mean()
        R2 = _sqdist(Xs, Xs)
        spread = np.sqrt(np.median(R2[R2 > 0])) if np.any(R2 > 0) else 1.0
        sd = max(float(ds.std()), 1e-6)
        init = {"lengthscale": 0.3 * spread, "signal_std": sd, "noise_std": 0.05 * sd}
        names = ["lengthscale", "signal_std", "noise_std"]
        free = [k for k in names if self.fixed[k] is None]

        def unpack(theta):
            v = dict(self.fixed)
            for k, t in zip(free, theta):
                v[k] = float(np.exp(t))
            return v

        def nll(theta):
            """Negative log marginal likelihood and its gradient in the log-parameters."""
            v = unpack(theta)
            Kf = v["signal_std"] ** 2 * np.exp(-0.5 * R2 / v["lengthscale"] ** 2)
            K = Kf.copy()
            K[np.diag_indices_from(K)] += v["noise_std"] ** 2 + 1e-8 * v["signal_std"] ** 2
            try:
                c, low = cho_factor(K, lower=True)
            except np.linalg.LinAlgError:
                return 1e25, np.zeros(len(theta))
            a = cho_solve((c, low), ds)
            W = cho_solve((c, low), np.eye(len(ds))) - np.outer(a, a)       # K^-1 - a a^T
            dK = {"lengthscale": Kf * R2 / v["lengthscale"] ** 2, "signal_std": 2.0 * Kf,
                  "noise_std": 2.0 * v["noise_std"] ** 2 * np.eye(len(ds))}
            grad = np.array([0.5 * float((W * dK[k]).sum()) for k in free])
            return float(0.5 * ds @ a + np.log(np.diag(c)).sum()), grad

        if free:
            theta0 = np.log([init[k] for k in free])
            res = minimize(nll, theta0, jac=True, method="L-BFGS-B", bounds=[(t - 7.0, t + 7.0) for t in theta0])
            v = unpack(res.x)
        else:
            v = dict(self.fixed)
        self.lengthscale_ = float(v["lengthscale"])
        self.signal_std_ = float(v["signal_std"])
        self.noise_std_ = max(float(v["noise_std"]), 1e-6 * self.signal_std_)

    def _refit(self):
        X, d = self.X_, self.d_
        self.mean_ = float(d.mean())
        self.Z_ = X[farthest_points(X, self.n_inducing, self.rng)]
        m = len(self.Z_)
        Kmm = self._k(self.Z_, self.Z_) + 1e-6 * self.signal_std_ ** 2 * np.eye(m)
        self._Lm = np.linalg.cholesky(Kmm)
        V = solve_triangular(self._Lm, self._k(self.Z_, X), lower=True)       # (m, n)
        s2 = self.noise_std_ ** 2
        A = np.eye(m) + (V @ V.T) / s2
        self._LA = np.linalg.cholesky(A)
        self._beta = cho_solve((self._LA, True), V @ (d - self.mean_)) / s2   # A^-1 V (d - c) / s_n^2
        return self

    # ------------------------------------------------------------------ queries
    def predict(self, Q, return_var: bool = True):
        """Posterior mean of ``d`` (N,) and, with ``return_var``, the latent variance ``var_f`` (N,)."""
        if not hasattr(self, "_beta"):
            raise InputError("model: not fitted yet (call fit first)")
        X = self._phi(Q)
        mu = np.empty(len(X))
        var = np.empty(len(X))
        for s in range(0, len(X), self.chunk):
            v = solve_triangular(self._Lm, self._k(self.Z_, X[s:s + self.chunk]), lower=True)   # (m, n)
            mu[s:s + self.chunk] = self.mean_ + v.T @ self._beta
            if return_var:
                u = solve_triangular(self._LA, v, lower=True)
                var[s:s + self.chunk] = self.signal_std_ ** 2 - (v * v).sum(0) + (u * u).sum(0)
        return (mu, np.maximum(var, 0.0)) if return_var else mu

    def clearance(self, Q) -> np.ndarray:
        """Posterior mean signed distance (> 0 free)."""
        return self.predict(Q, return_var=False)

    def collision_probability(self, Q) -> np.ndarray:
        """``P(d(q) < 0) = Phi(-mu_d / sqrt(var_f + s_n^2))`` (N,)."""
        mu, var = self.predict(Q)
        return ndtr(-mu / np.sqrt(var + self.noise_std_ ** 2))

    def predict_proba(self, Q) -> np.ndarray:
        p = self.collision_probability(Q)
        return np.stack([1.0 - p, p], axis=1)
