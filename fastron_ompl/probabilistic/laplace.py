"""Probabilistic Fastron: weight posterior, uncertain support points, collision probability (report section 4).

The report (eq. 36-40, after Thai et al. / Tipping's RVM) treats the decision function
``F(x) = Phi_x^T w + b`` with ``Phi_x = [k(x, s_1), ..., k(x, s_M)]`` as a Gaussian random variable
and turns it into ``P(y = +1 | x)``. This module does it in three steps, one function per equation:

1. **Weight posterior (eq. 36-38, Laplace).** The perceptron weights ``alpha`` of a fitted
   :class:`~fastron_ompl.models.fastron.Fastron` are not the mode of any likelihood (they hit targets
   ``beta`` / ``-1``), so :meth:`ProbabilisticFastron.fit` keeps the Fastron's *support set* as the
   basis (the relevance vectors) and refits ``w = [b, w_1..w_M]`` to the mode of

       log p(t | w) + log N(w | 0, A^-1),   log p(t | w) = sum_l t_l log g(F_l) + (1 - t_l) log g(-F_l)   (38)

   by Newton's method (IRLS), with targets ``t_l in [0, 1]`` (``t = (1 + y) / 2`` for hard labels,
   Monte-Carlo frequencies for soft ones, see :mod:`fastron_ompl.probabilistic.mc_labels`). The covariance is the
   inverse Hessian at the mode, ``Sigma = (Phi^T B Phi + A)^-1`` with ``B = diag(-d^2 log p / dF^2)``.
   ``A = diag(a_b, a, ..., a)``: the weight precision ``a`` is re-estimated by MacKay's evidence
   update ``a = (M - a tr Sigma_ww) / ||w||^2`` (RVM-style, one shared ``a`` instead of one per
   weight so that no support point is pruned: the support set belongs to the Fastron model).
   Without the prior the mode does not exist on separable data (the weights diverge).

2. **Link (eq. 40), one and the same in the likelihood and the predictive.** ``g`` is the probit
   ``Phi`` by default; then, with ``F ~ N(mu_F, s^2)``, ``P(y=+1) = E[Phi(F)] = Phi(mu_F / sqrt(1 + s^2))``
   exactly. The report's eq. 40 writes the logistic ``sigma`` with that probit denominator, which
   overstates small probabilities; with ``link='logistic'`` this module uses the logistic likelihood
   and MacKay's approximation ``sigma(mu_F / sqrt(1 + pi/8 s^2))`` instead. Deviation from eq. 38:
   probit is the default because the Gaussian integral is then exact, not approximated.

3. **Uncertain support points (eq. 37, integral over S).** When support point ``j`` is a Gaussian
   ``s_j ~ N(m_j, C_j)`` (the IK-shifted support points of issue 5, in joint space), ``F`` is random
   through the kernel values too. For the RBF kernel on a feature space where ``s_j`` is Gaussian,
   with ``A_j = I + 2 gamma C_j``:

       E[k(x, s_j)]   = |A_j|^-1/2 exp(-gamma (x - m_j)^T A_j^-1 (x - m_j))
       E[k(x, s_j)^2] = the same with 2 gamma                                      (expected_rbf_kernel)

   and with ``w ~ N(mu, Sigma)`` independent of the support points and the support points
   independent of each other (moment matching of ``F`` to a Gaussian):

       E[F]   = mu^T E[phi]
       Var[F] = E[phi]^T Sigma E[phi] + sum_j (Sigma_jj + mu_j^2) Var[k_j]              (support_moments)

   then step 2. Joint-space covariances reach the kernel's feature space exactly for
   :class:`~fastron_ompl.models.features.JointFeatures` (a linear map) and by **linearisation** of the
   forward kinematics (``C_x = J C J^T`` with the stacked point Jacobians) for
   :class:`~fastron_ompl.models.features.FKFeatures`; ``method='ut'`` instead pushes ``2 n`` symmetric
   sigma points (equal weights ``1/(2n)``, so every weight is positive and ``Var[k] >= 0``) through
   features and kernel and averages ``k`` and ``k^2`` directly, the fallback for the
   rational-quadratic kernel (no closed form). Deviation: shifted support points near the same
   obstacle are correlated (they share the obstacle's displacement); treating them as independent
   drops the cross terms ``Cov(k_j, k_l)``.

Labels: ``+1`` = collision. Everything is batched over rows of ``Q`` and evaluated in chunks.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve, cholesky, solve_triangular
from scipy.special import expit, log_ndtr, ndtr

from fastron_ompl.errors import InputError
from fastron_ompl.models.fastron import Fastron, kernel_matrix
from fastron_ompl.models.features import FKFeatures, JointFeatures
from fastron_ompl.validation import check_width

LINKS = ("probit", "logistic")
BIAS_KINDS = ("fixed", "random")
SOLVERS = ("auto", "primal", "dual")
_LOG_2PI_HALF = 0.5 * np.log(2.0 * np.pi)


# ---------------------------------------------------------------------------------------- links

def _inv_mills(f):
    """lambda(f) = N(f) / Phi(f), computed in log space (stable for f << 0)."""
    return np.exp(-0.5 * f * f - _LOG_2PI_HALF - log_ndtr(f))


def link_loglik(F, t, link):
    """Per-point ``t log g(F) + (1 - t) log g(-F)`` (eq. 38 with link g)."""
    if link == "probit":
        return t * log_ndtr(F) + (1.0 - t) * log_ndtr(-F)
    return -(t * np.logaddexp(0.0, -F) + (1.0 - t) * np.logaddexp(0.0, F))


def link_grad_hess(F, t, link):
    """First derivative and minus the second derivative of :func:`link_loglik` in ``F``."""
    if link == "probit":
        lp, lm = _inv_mills(F), _inv_mills(-F)
        g = t * lp - (1.0 - t) * lm
        b = t * lp * (F + lp) + (1.0 - t) * lm * (lm - F)
        return g, b
    s = expit(F)
    return t - s, s * (1.0 - s)


def predictive_probability(mu, var, link):
    """``P(y = +1)`` for ``F ~ N(mu, var)`` (eq. 40 with a consistent link).

    probit: ``Phi(mu / sqrt(1 + var))`` (exact); logistic: ``sigma(mu / sqrt(1 + pi/8 var))`` (MacKay).
    """
    var = np.maximum(var, 0.0)
    if link == "probit":
        return ndtr(mu / np.sqrt(1.0 + var))
    return expit(mu / np.sqrt(1.0 + np.pi / 8.0 * var))


def _check_link(link):
    if link not in LINKS:
        raise InputError(f"link: expected one of {LINKS}, got {link!r}")
    return link


# ------------------------------------------------------------------------- uncertain support points

class ExpectedRBF:
    """The factors of ``E[exp(-gamma ||x - s_j||^2)]``, ``s_j ~ N(m_j, C_j)``, computed once per
    support distribution (:func:`expected_rbf_kernel` without re-factorising on every query).

    Full rank (``covs`` (M, D, D)): with ``A_j = I + 2 gamma C_j = L_j L_j^T`` the exponent is
    ``||z_j||^2``, ``z_j = L_j^-1 x - L_j^-1 m_j``; the rows of every ``L_j^-1`` are stacked into one
    (D, M D) matrix, so a block of queries costs one matrix product (BLAS) instead of a batched einsum
    over (n, M, D). ``A_j >= I``, so ``L_j^-1`` has norm <= 1 and the subtraction loses nothing
    noticeable.

    Low rank (``factor`` (M, D, r) with ``C_j = G_j G_j^T``, ``r < D``: the forward-kinematics
    features, where ``C_x = J C_q J^T`` has rank ``nq``): with ``S_j = sqrt(2 gamma) G_j`` and
    ``K_j = I_r + S_j^T S_j = R_j R_j^T`` (matrix inversion lemma and the determinant lemma),

        (x - m)^T A_j^-1 (x - m) = ||x - m||^2 - ||R_j^-1 S_j^T (x - m)||^2,   |A_j| = |K_j|,

    an (r, r) factorisation per support point and an (n, M r) product per query block.
    Tests compare both forms with the direct one.
    """

    def __init__(self, means, covs=None, gamma: float = 1.0, factor=None, block: int = 1 << 22):
        means = np.atleast_2d(np.asarray(means, dtype=float))
        M, D = means.shape
        self.gamma, self.M, self.D = float(gamma), M, D
        self.means = means
        if factor is not None:
            factor = np.asarray(factor, dtype=float)
            if factor.ndim != 3 or factor.shape[:2] != (M, D):
                raise InputError(f"factor: expected shape {(M, D)} + (r,), got {factor.shape}")
            if factor.shape[2] >= D:
                covs, factor = factor @ factor.transpose(0, 2, 1), None
        if factor is not None:
            r = factor.shape[2]
            S = np.sqrt(2.0 * gamma) * factor                                  # (M, D, r)
            K = np.eye(r)[None] + S.transpose(0, 2, 1) @ S                     # (M, r, r)
            R = np.linalg.cholesky(K)
            self.logdet_half = np.log(np.diagonal(R, axis1=1, axis2=2)).sum(axis=1)
            U = np.linalg.solve(R, S.transpose(0, 2, 1))                        # (M, r, D): R^-1 S^T
            self.r, self.low_rank = r, True
            self.m2 = np.einsum("md,md->m", means, means)
        else:
            covs = np.asarray(covs, dtype=float)
            if covs.shape != (M, D, D):
                raise InputError(f"covs: expected shape {(M, D, D)}, got {covs.shape}")
            A = np.eye(D)[None] + 2.0 * gamma * covs
            L = np.linalg.cholesky(A)                              # (M, D, D); A_j = L_j L_j^T
            self.logdet_half = np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)   # log |A_j|^1/2
            U = np.linalg.inv(L)                                   # (M, D, D); A_j^-1 = U^T U
            self.r, self.low_rank = D, False
        # column k M + j holds row k of U_j: the sum over k is then over contiguous blocks (fast)
        self.W = np.ascontiguousarray(U.transpose(2, 1, 0)).reshape(D, self.r * M)            # (D, r M)
        self.c = np.ascontiguousarray(np.einsum("mab,mb->am", U, means)).reshape(self.r * M)  # (r M,)
        self.rows = max(1, int(block) // max(M * self.r, 1))      # query rows per block (bounded memory)

    def __call__(self, X) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[1] != self.D:
            raise InputError(f"X: expected {self.D} feature columns, got {X.shape[1]}")
        M, r = self.M, self.r
        out = np.empty((len(X), M))
        for s in range(0, len(X), self.rows):
            Xb = X[s:s + self.rows]
            Z = Xb @ self.W                                        # (n, r M)
            Z -= self.c
            np.square(Z, out=Z)
            z2 = _sum_blocks(Z, r)
            if self.low_rank:                                      # ||x - m||^2 - ||R^-1 S^T (x - m)||^2
                q = (Xb * Xb).sum(axis=1)[:, None] + self.m2[None, :] - 2.0 * (Xb @ self.means.T)
                q -= z2
                np.maximum(q, 0.0, out=q)
            else:
                q = z2
            q *= -self.gamma
            q -= self.logdet_half
            out[s:s + self.rows] = np.exp(q, out=q)
        return out


def _sum_blocks(Z, r):
    """``Z`` (n, r K) -> (n, K): the sum of its r column blocks (a plain reduction over a short
    last axis is an order of magnitude slower in numpy)."""
    K = Z.shape[1] // r
    out = Z[:, :K].copy()
    for k in range(1, r):
        out += Z[:, k * K:(k + 1) * K]
    return out


def expected_rbf_kernel(X, means, covs, gamma: float, chunk: int = 2048) -> np.ndarray:
    """``E[exp(-gamma ||x - s||^2)]`` for ``s ~ N(m_j, C_j)`` (closed form), shape (N, M).

    ``X`` (N, D) query features, ``means`` (M, D), ``covs`` (M, D, D) in the same feature space.
    ``E = |I + 2 gamma C|^-1/2 exp(-gamma (x - m)^T (I + 2 gamma C)^-1 (x - m))``; the second
    moment ``E[k^2]`` is this function with ``2 gamma``. (``chunk`` is kept for compatibility; the
    blocks are sized by :class:`ExpectedRBF`.) Repeated queries on one distribution: build an
    :class:`ExpectedRBF` once.
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    means = np.atleast_2d(np.asarray(means, dtype=float))
    if X.shape[1] != means.shape[1]:
        raise InputError(f"X: expected {means.shape[1]} feature columns, got {X.shape[1]}")
    return ExpectedRBF(means, covs, gamma)(X)


def unscented_kernel_moments(X, means_q, covs_q, features, gamma: float, kind: str,
                             chunk: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """``E[k(x, s_j)]`` and ``E[k(x, s_j)^2]`` (N, M) by the unscented transform in joint space.

    Sigma points ``m_j +/- sqrt(n) L_j e_i`` (``C_j = L_j L_j^T``, ``n`` = joints), weights ``1/(2n)``
    (the symmetric set with kappa = 0: it matches mean and covariance and keeps every weight positive).
    Each goes through ``features`` (``None`` = identity) and the kernel (``'rbf'`` or ``'rq'``).
    """
    means_q = np.atleast_2d(np.asarray(means_q, dtype=float))
    M, n = means_q.shape
    covs_q = _check_covs(covs_q, M, n, "covs")
    L = _psd_sqrt(covs_q)                                  # (M, n, n)
    offs = np.sqrt(n) * np.concatenate([L.transpose(0, 2, 1), -L.transpose(0, 2, 1)], axis=1)  # (M, 2n, n)
    sig = (means_q[:, None, :] + offs).reshape(-1, n)      # (M * 2n, n)
    S = sig if features is None else features(sig)
    X = np.atleast_2d(np.asarray(X, dtype=float))
    Ek = np.empty((len(X), M))
    Ek2 = np.empty((len(X), M))
    for s in range(0, len(X), chunk):
        K = kernel_matrix(X[s:s + chunk], S, gamma, kind).reshape(-1, M, 2 * n)
        Ek[s:s + chunk] = K.mean(axis=2)
        Ek2[s:s + chunk] = (K * K).mean(axis=2)
    return Ek, Ek2


def _psd_sqrt(C):
    """A square root ``L`` with ``L L^T = C`` per matrix (Cholesky, eigen-decomposition if singular)."""
    try:
        return np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(C)
        return V * np.sqrt(np.maximum(w, 0.0))[:, None, :]


def _check_covs(covs, M, n, name):
    covs = np.asarray(covs, dtype=float)
    if covs.shape != (M, n, n):
        raise InputError(f"{name}: expected shape {(M, n, n)} (one covariance per support point), got {covs.shape}")
    if not np.all(np.isfinite(covs)):
        raise InputError(f"{name}: non-finite value")
    if not np.allclose(covs, covs.transpose(0, 2, 1), atol=1e-10 * max(1.0, float(np.abs(covs).max()))):
        raise InputError(f"{name}: covariances must be symmetric")
    if np.any(np.linalg.eigvalsh(covs)[:, 0] < -1e-10 * max(1.0, float(np.abs(covs).max()))):
        raise InputError(f"{name}: covariances must be positive semi-definite")
    return covs


def _feature_jacobians(features, means_q):
    """Feature means (M, D) and the linear(ised) map (M, D, nq) of joint-space deviations."""
    M, n = means_q.shape
    if features is None:
        return means_q.copy(), np.broadcast_to(np.eye(n), (M, n, n))
    if isinstance(features, JointFeatures):
        r = features.robot
        Dm = np.diag(2.0 / (r.upper - r.lower))[features.columns]      # (D, n)
        return features(means_q), np.broadcast_to(Dm, (M,) + Dm.shape)
    if isinstance(features, FKFeatures):
        r = features.robot
        J = np.concatenate([r.point_jacobians(means_q, np.full(M, j), np.tile(o, (M, 1)))
                            for j, o in zip(features.joints, features.offsets)], axis=1) / features.scale
        return features(means_q), J
    raise InputError(f"features: no covariance map for {type(features).__name__} (use method='ut')")


def feature_gaussians(features, means_q, covs_q) -> tuple[np.ndarray, np.ndarray]:
    """Joint-space Gaussians ``N(m_j, C_j)`` mapped to the kernel's feature space: means (M, D), covs (M, D, D).

    ``None`` (identity) and :class:`JointFeatures` (``x = 2 (q - lower) / (upper - lower) - 1``, then
    a column subset) are linear, so ``C_x = D C D^T`` is exact. :class:`FKFeatures` is linearised at
    the mean: ``x ~ N(f(m), J C J^T)`` with ``J`` the stacked translational point Jacobians divided by
    the feature scale (use :func:`unscented_kernel_moments` when the linearisation is too coarse).
    """
    means_q = np.atleast_2d(np.asarray(means_q, dtype=float))
    M, n = means_q.shape
    covs_q = _check_covs(covs_q, M, n, "covs")
    mx, J = _feature_jacobians(features, means_q)
    return mx, J @ covs_q @ J.transpose(0, 2, 1)


def feature_gaussian_factors(features, means_q, covs_q) -> tuple[np.ndarray, np.ndarray]:
    """:func:`feature_gaussians` as means (M, D) and factors ``G_j = J_j L_j`` (M, D, nq) with
    ``C_x = G G^T`` (``L_j L_j^T = C_j``): rank ``nq`` when the features have more dimensions."""
    means_q = np.atleast_2d(np.asarray(means_q, dtype=float))
    M, n = means_q.shape
    covs_q = _check_covs(covs_q, M, n, "covs")
    mx, J = _feature_jacobians(features, means_q)
    return mx, J @ _psd_sqrt(covs_q)


# ----------------------------------------------------------------------------- the model

class ProbabilisticFastron:
    """Collision probabilities from a fitted :class:`~fastron_ompl.models.fastron.Fastron` (report eq. 36-40).

    Parameters
    ----------
    model : a fitted ``Fastron``; its support set (``support_``, ``support_features_``), kernel,
        ``gamma`` and ``features`` are the basis. The model itself is not modified.
    link : ``'probit'`` (default) or ``'logistic'``, used in the likelihood *and* the predictive.
    prior_precision : initial weight precision ``a`` (``A = a I`` on the support weights).
    bias_precision : fixed precision of the bias ``b`` (a broad prior).
    bias : ``'fixed'`` (default, eq. 40): ``b`` enters the predictive at its posterior mode and the
        weights' covariance is the one given ``b`` (Laplace: the inverse of the Hessian's weight
        block), so far from every support point ``P = sigma(b)``, set by the data. ``'random'``:
        ``b`` is one more Gaussian weight; on separable labels its likelihood is flat and its
        variance stays near the prior's, so the far field gets ``sigma(b / sqrt(1 + Var b))``, a
        few per cent set by ``bias_precision`` rather than by the data.
    evidence_iters : MacKay re-estimations of ``a`` (0 keeps ``prior_precision``).
    min_precision, max_precision : bounds on the re-estimated ``a``. On separable data (hard labels)
        the evidence keeps lowering ``a`` and the weights grow without end, the same failure as no
        prior at all; the floor plays the role of the RVM's Gamma hyperprior on ``a``.
    max_newton, tol : Newton (IRLS) iterations per mode search and the stopping tolerance on the step.
    solver : ``'auto'`` (default), ``'primal'`` or ``'dual'``: how the Newton steps and the covariance
        are computed (the same mode and ``Sigma`` either way, see :meth:`fit`).
    init_weights : optional starting point ``[b, w_1..w_M]`` of the Newton search (a warm start; the
        mode does not depend on it, only the number of steps does).

    Fitted: ``w_`` (M + 1,) = ``[b, w_1..w_M]`` (posterior mean), ``Sigma_`` (M + 1, M + 1),
    ``prior_precision_``, ``n_newton_`` (with ``bias='fixed'`` the row and column of ``b`` in
    ``Sigma_`` are zero), and a snapshot of the basis (``support_``,
    ``support_features_``): after the Fastron is updated (new support set) call :meth:`fit` again.
    """

    def __init__(self, model: Fastron, link: str = "probit", prior_precision: float = 1.0,
                 bias_precision: float = 1e-2, bias: str = "fixed", evidence_iters: int = 10, min_precision: float = 1e-2,
                 max_precision: float = 1e4, max_newton: int = 50,
                 tol: float = 1e-6, chunk: int = 2048, solver: str = "auto", init_weights=None):
        if not isinstance(model, Fastron):
            raise InputError(f"model: expected a fitted Fastron, got {type(model).__name__} "
                             "(per-link models are combined by OR and have no single weight posterior)")
        if not hasattr(model, "alpha_"):
            raise InputError("model: not fitted yet (call fit first)")
        self.model = model
        self.link = _check_link(link)
        for name, v in (("prior_precision", prior_precision), ("bias_precision", bias_precision)):
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: expected a positive number, got {v}")
        self.prior_precision = float(prior_precision)
        self.bias_precision = float(bias_precision)
        if bias not in BIAS_KINDS:
            raise InputError(f"bias: expected one of {BIAS_KINDS}, got {bias!r}")
        self.bias = bias
        self.evidence_iters = int(evidence_iters)
        if not (0 < min_precision <= max_precision):
            raise InputError(f"min_precision: expected 0 < min_precision <= max_precision, got {min_precision}")
        self.min_precision = float(min_precision)
        self.max_precision = float(max_precision)
        self.max_newton = int(max_newton)
        self.tol = float(tol)
        self.chunk = int(chunk)
        if solver not in SOLVERS:
            raise InputError(f"solver: expected one of {SOLVERS}, got {solver!r}")
        self.solver = solver
        self.init_weights = init_weights
        self.support_means_ = None
        self.support_covs_ = None
        self._uncertain: tuple | None = None    # ("closed", mx, Gx, E[k], E[k^2]) or ("ut",)

    # ------------------------------------------------------------------ helpers
    @property
    def gamma(self) -> float:
        return self.model.gamma

    @property
    def kernel(self) -> str:
        return self.model.kernel

    @property
    def alpha_(self) -> np.ndarray:
        """Posterior-mean weights of the support points (``w_[1:]``; the bias is ``w_[0]``)."""
        return self.w_[1:]

    @property
    def feature_model(self):
        """The Fastron whose features this model answers from: models sharing it can share
        :meth:`features_of` (one forward-kinematics pass for a whole horizon)."""
        return self.model

    def features_of(self, Q) -> np.ndarray:
        """The kernel inputs of ``Q``, to pass back as ``collision_probability(Q, X=...)``."""
        return self._phi(Q)

    def _phi(self, Q):
        return self.model._phi(Q)

    def _design(self, X):
        """``[1, k(x, s_1), ..., k(x, s_M)]`` rows (N, M + 1) on the support features."""
        K = kernel_matrix(np.asarray(X, dtype=float), self.support_features_, self.gamma, self.kernel)
        return np.hstack([np.ones((len(K), 1)), K])

    @staticmethod
    def _targets(y, n):
        t = np.asarray(y, dtype=float).reshape(-1)
        if t.size != n:
            raise InputError(f"targets: expected {n} values, got {t.size}")
        if not np.all(np.isfinite(t)):
            raise InputError("targets: non-finite value")
        if np.all((t == 1) | (t == -1)) and np.any(t == -1):
            return 0.5 * (1.0 + t)                          # hard labels +1/-1 -> 1/0
        if np.any(t < 0) or np.any(t > 1):
            raise InputError("targets: expected labels +1/-1 or collision frequencies in [0, 1]")
        return t

    # ------------------------------------------------------------------ fit (eq. 36-38)
    def fit(self, Q=None, targets=None, sample_weight=None, X=None) -> ProbabilisticFastron:
        """Laplace weight posterior on the Fastron's support set.

        ``Q`` (N, nq) with ``targets``: labels ``+1/-1`` or soft targets in ``[0, 1]`` (Monte-Carlo
        collision frequencies); ``sample_weight`` (N,) optional weights per point (weighted labels;
        a soft target ``t`` is the same objective as the label +1 with weight ``t`` plus -1 with
        weight ``1 - t``). Without ``Q`` the support points with their own labels are the data.

        Two exact ways to the same mode and covariance (``solver``; ``solver_`` says which ran):
        ``'primal'`` factorises the (M+1) x (M+1) Hessian ``Phi^T B Phi + A`` per Newton step;
        ``'dual'`` works in the N x N data space with the matrix inversion lemma (as GP
        classification does, Rasmussen & Williams alg. 3.1): with ``W = diag(weights * b)``,
        ``K = Phi A^-1 Phi^T`` (one Gram matrix per fit, rescaled when the evidence changes ``a``)
        and ``C = I + W^1/2 K W^1/2 = Lc Lc^T``,

            H^-1 v = A^-1 v - A^-1 Phi^T W^1/2 C^-1 W^1/2 Phi A^-1 v,
            Sigma  = A^-1 - V^T V,   V = Lc^-1 W^1/2 Phi A^-1        (N x (M+1), kept instead of Sigma)

        so a Newton step costs O(N^3 + N M) instead of O(N M^2 + M^3). ``'auto'`` picks the one
        with fewer flops per step (dual when ``N^3/3 < N P^2 + P^3/3``, ``P = M + 1``: the Panda's
        1158 support points against a few hundred labels).
        """
        m = self.model
        if Q is None:
            if len(m.alpha_) == 0:
                raise InputError("model: has no support points")
            X, t = m.support_features_, 0.5 * (1.0 + m.support_labels_.astype(float))
        else:
            X = self.model._features_of(Q, X)
            t = self._targets(targets, len(X))
        wts = np.ones(len(X)) if sample_weight is None else np.asarray(sample_weight, dtype=float).reshape(-1)
        if wts.size != len(X) or not np.all(np.isfinite(wts)) or np.any(wts < 0):
            raise InputError(f"sample_weight: expected {len(X)} finite non-negative weights")
        self.support_ = m.support_.copy()                      # snapshot: the basis of this posterior
        self.support_features_ = m.support_features_.copy()
        Phi = self._design(X)
        N, P = Phi.shape
        solver = self.solver
        if solver == "auto":
            solver = "dual" if N ** 3 / 3.0 < N * P * P + P ** 3 / 3.0 else "primal"
        self.solver_ = solver
        self._Sigma = self._V = None
        G = Phi[:, 1:] @ Phi[:, 1:].T if solver == "dual" else None     # (N, N), once per fit
        a = self.prior_precision
        w = np.zeros(P) if self.init_weights is None else self._initial_weights(P)
        self.n_newton_ = 0
        self.evidence_log_ = [a]
        for _ in range(max(self.evidence_iters, 0)):
            if solver == "primal":
                w, H = self._mode(Phi, t, wts, self._prior(P, a), w)
                if P == 1:
                    break
                Sigma = cho_solve(cho_factor(H, lower=True), np.eye(P))
                tr = float(np.trace(Sigma) - Sigma[0, 0])
            else:
                assert G is not None            # the dual solver's Gram matrix
                Adiag = self._prior(P, a)
                w, V = self._mode_dual(Phi, t, wts, Adiag, w, G / a + 1.0 / self.bias_precision)
                if P == 1:
                    break
                tr = float((1.0 / Adiag[1:]).sum() - np.einsum("ij,ij->", V[:, 1:], V[:, 1:]))
            # MacKay / RVM evidence update of the shared precision (support weights only)
            g_eff = (P - 1) - a * tr
            a_new = float(np.clip(max(g_eff, 1e-6) / max(float(w[1:] @ w[1:]), 1e-12),
                                  self.min_precision, self.max_precision))
            self.evidence_log_.append(a_new)
            converged = abs(np.log(a_new / a)) < 1e-3
            a = a_new
            if converged:
                break
        Adiag = self._prior(P, a)
        if solver == "primal":
            w, H = self._mode(Phi, t, wts, Adiag, w)
            if self.bias == "fixed":            # Cov(w | b) = (H_ww)^-1; b's row and column are 0
                Sigma = np.zeros((P, P))
                Sigma[1:, 1:] = cho_solve(cho_factor(H[1:, 1:], lower=True), np.eye(P - 1))
            else:
                Sigma = cho_solve(cho_factor(H, lower=True), np.eye(P))
            self._Sigma = 0.5 * (Sigma + Sigma.T)
            self._L = np.linalg.cholesky(self._Sigma + 1e-12 * np.eye(P))
            # Var[F] = phi^T Sigma phi = ||phi L||^2
            self._var_diag, self._var_factor, self._var_sign = None, self._L, 1.0
            self._Sigma_diag = np.diag(self._Sigma).copy()
        else:
            assert G is not None                # the dual solver's Gram matrix
            w, V = self._mode_dual(Phi, t, wts, Adiag, w, G / a + 1.0 / self.bias_precision)
            if self.bias == "fixed":
                # Cov(w | b) = Sigma - c c^T / c_0 with c = Sigma e_0: one more row of V
                c = -(V.T @ V[:, 0])
                c[0] += 1.0 / Adiag[0]
                V = np.vstack([V, c[None, :] / np.sqrt(c[0])])
            self._V = V
            # Var[F] = phi^T A^-1 phi - ||V phi||^2
            self._var_diag, self._var_factor, self._var_sign = 1.0 / Adiag, np.ascontiguousarray(V.T), -1.0
            self._Sigma_diag = 1.0 / Adiag - np.einsum("ij,ij->j", V, V)
        self.w_ = w
        self.prior_precision_ = a
        self.n_support_ = P - 1
        self.train_loglik_ = float((wts * link_loglik(Phi @ w, t, self.link)).sum())
        return self

    @property
    def Sigma_(self) -> np.ndarray:
        """Posterior covariance (M + 1, M + 1) of ``[b, w_1..w_M]`` (built on first use after a dual fit)."""
        if getattr(self, "_Sigma", None) is None:
            if getattr(self, "_V", None) is None:
                raise AttributeError("Sigma_")
            assert self._V is not None and self._var_diag is not None   # both set by a dual fit
            S = np.diag(self._var_diag) - self._V.T @ self._V
            self._Sigma = 0.5 * (S + S.T)
        assert self._Sigma is not None
        return self._Sigma

    def _initial_weights(self, P):
        w0 = np.asarray(self.init_weights, dtype=float).reshape(-1)
        if w0.size != P or not np.all(np.isfinite(w0)):
            raise InputError(f"init_weights: expected {P} finite values ([b, w_1..w_M]), got {w0.size}")
        return w0.copy()

    def _prior(self, P, a):
        Adiag = np.full(P, a)
        Adiag[0] = self.bias_precision
        return Adiag

    def _objective(self, Phi, t, wts, Adiag, w_):
        return float((wts * link_loglik(Phi @ w_, t, self.link)).sum() - 0.5 * (Adiag * w_ * w_).sum())

    def _line_search(self, Phi, t, wts, Adiag, w, obj, step):
        lr = 1.0
        while True:
            w_new = w + lr * step
            obj_new = self._objective(Phi, t, wts, Adiag, w_new)
            if obj_new >= obj - 1e-12 * abs(obj) or lr < 1e-6:
                return w_new, obj_new, lr
            lr *= 0.5

    def _mode(self, Phi, t, wts, Adiag, w):
        """Newton (IRLS) ascent to the posterior mode; returns (w, Hessian of minus the log posterior)."""
        obj = self._objective(Phi, t, wts, Adiag, w)
        H = None
        for _ in range(self.max_newton):
            self.n_newton_ += 1
            F = Phi @ w
            g, b = link_grad_hess(F, t, self.link)
            grad = Phi.T @ (wts * g) - Adiag * w
            H = (Phi * (wts * b)[:, None]).T @ Phi + np.diag(Adiag)
            step = cho_solve(cho_factor(H, lower=True), grad)
            w, obj, lr = self._line_search(Phi, t, wts, Adiag, w, obj, step)
            if np.max(np.abs(lr * step)) < self.tol * (1.0 + np.max(np.abs(w))):
                break
        F = Phi @ w
        _, b = link_grad_hess(F, t, self.link)
        H = (Phi * (wts * b)[:, None]).T @ Phi + np.diag(Adiag)
        return w, H

    def _mode_dual(self, Phi, t, wts, Adiag, w, K):
        """:meth:`_mode` in data space: the same Newton steps through ``K = Phi A^-1 Phi^T`` (N, N).
        Returns (w, V) with ``Sigma = A^-1 - V^T V`` at the mode (see :meth:`fit`)."""
        Ainv = 1.0 / Adiag
        N = len(Phi)
        eye = np.eye(N)

        def factor(F):
            _, b = link_grad_hess(F, t, self.link)
            sW = np.sqrt(np.maximum(wts * b, 0.0))
            C = eye + sW[:, None] * K * sW[None, :]
            return sW, cholesky(C, lower=True)

        obj = self._objective(Phi, t, wts, Adiag, w)
        for _ in range(self.max_newton):
            self.n_newton_ += 1
            F = Phi @ w
            g, b = link_grad_hess(F, t, self.link)
            grad = Phi.T @ (wts * g) - Adiag * w
            sW = np.sqrt(np.maximum(wts * b, 0.0))
            Lc = cholesky(eye + sW[:, None] * K * sW[None, :], lower=True)
            u = Ainv * grad
            r = cho_solve((Lc, True), sW * (Phi @ u))
            step = u - Ainv * (Phi.T @ (sW * r))                # H^-1 grad
            w, obj, lr = self._line_search(Phi, t, wts, Adiag, w, obj, step)
            if np.max(np.abs(lr * step)) < self.tol * (1.0 + np.max(np.abs(w))):
                break
        sW, Lc = factor(Phi @ w)
        V = solve_triangular(Lc, sW[:, None] * Phi * Ainv[None, :], lower=True)
        return w, V

    # ------------------------------------------------------------------ uncertain support points
    def set_support_distribution(self, means, covs, method: str = "auto") -> ProbabilisticFastron:
        """Treat support point ``j`` as ``N(means[j], covs[j])`` in joint space (report eq. 37).

        ``means`` (M, nq): e.g. the IK-shifted support configurations ``theta + E[dtheta]``;
        ``covs`` (M, nq, nq): ``Cov(dtheta)``. ``method``: ``'closed'`` (expected RBF kernel, with
        the feature covariances of :func:`feature_gaussians`), ``'ut'`` (unscented transform, any
        kernel or features) or ``'auto'`` (closed form for RBF, UT for RQ). The weight posterior
        stays the one fitted on the support set (the means replace the support configurations).
        """
        self._check_fitted()
        M = self.n_support_
        nq = self.support_.shape[1]
        means = np.atleast_2d(np.asarray(means, dtype=float))
        if means.shape != (M, nq):
            raise InputError(f"means: expected shape {(M, nq)} (one per support point), got {means.shape}")
        if not np.all(np.isfinite(means)):
            raise InputError("means: non-finite value")
        covs = _check_covs(covs, M, nq, "covs")
        if method == "auto":
            method = "closed" if self.kernel == "rbf" else "ut"
        if method not in ("closed", "ut"):
            raise InputError(f"method: expected 'auto', 'closed' or 'ut', got {method!r}")
        if method == "closed" and self.kernel != "rbf":
            raise InputError("method: the closed form exists for the RBF kernel only (use 'ut' for 'rq')")
        self.support_means_, self.support_covs_, self.support_method_ = means, covs, method
        if method == "closed":
            mx, Gx = feature_gaussian_factors(self.model.features, means, covs)
            # factorised once here, not on every query (the planner asks many small batches)
            self._uncertain = ("closed", mx, Gx, ExpectedRBF(mx, gamma=self.gamma, factor=Gx),
                               ExpectedRBF(mx, gamma=2.0 * self.gamma, factor=Gx))
        else:
            self._uncertain = ("ut",)
        return self

    def clear_support_distribution(self) -> ProbabilisticFastron:
        self.support_means_ = self.support_covs_ = None
        self._uncertain = None
        return self

    def kernel_moments(self, X) -> tuple[np.ndarray, np.ndarray]:
        """``E[k(x, s_j)]``, ``E[k(x, s_j)^2]`` (N, M) under the current support distribution."""
        if self._uncertain is None:
            raise InputError("kernel_moments: no support distribution (call set_support_distribution first)")
        kind = self._uncertain[0]
        if kind == "closed":
            _, _, _, e1, e2 = self._uncertain
            return e1(X), e2(X)
        return unscented_kernel_moments(X, self.support_means_, self.support_covs_, self.model.features,
                                        self.gamma, self.kernel, self.chunk)

    # ------------------------------------------------------------------ predictions
    def moments(self, Q, X=None) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of ``F(q)`` (N,), (N,) under the weight posterior (and support distribution).

        Fixed support points: ``E[F] = phi^T mu``, ``Var[F] = phi^T Sigma phi`` (eq. 40).
        Uncertain ones: ``E[F] = E[phi]^T mu``, ``Var[F] = E[phi]^T Sigma E[phi] + sum_j (Sigma_jj +
        mu_j^2) Var[k_j]`` (moment matching; support points independent of each other and of ``w``).
        """
        self._check_fitted()
        X = self._phi(Q) if X is None else check_width(X, self.support_features_.shape[1], "X")
        mu = np.empty(len(X))
        var = np.empty(len(X))
        w, Fv, sign, d = self.w_, self._var_factor, self._var_sign, self._var_diag
        dvar = self._Sigma_diag[1:] + w[1:] ** 2
        for s in range(0, len(X), self.chunk):
            Xb = X[s:s + self.chunk]
            if self._uncertain is None:
                Phi = self._design(Xb)
                extra = 0.0
            else:
                Ek, Ek2 = self.kernel_moments(Xb)
                Phi = np.hstack([np.ones((len(Ek), 1)), Ek])
                extra = np.maximum(Ek2 - Ek * Ek, 0.0) @ dvar
            mu[s:s + self.chunk] = Phi @ w
            Z = Phi @ Fv                    # Var_w[F] = phi^T Sigma phi (see fit: primal or dual form)
            vw = sign * np.einsum("ij,ij->i", Z, Z)
            if d is not None:
                vw += (Phi * Phi) @ d
            var[s:s + self.chunk] = vw + extra
        return mu, var

    def decision_function(self, Q) -> np.ndarray:
        """Posterior mean of ``F(q)`` (> 0: collision more likely than not)."""
        return self.moments(Q)[0]

    def collision_probability(self, Q, X=None) -> np.ndarray:
        """``P(collision | q)`` (N,): the OMPL adapters' protocol (eq. 40 with the model's link).
        ``X``: the features of ``Q`` when the caller has them already (predicted models share them)."""
        mu, var = self.moments(Q, X)
        return predictive_probability(mu, var, self.link)

    def predict_proba(self, Q) -> np.ndarray:
        """(N, 2) ``[P(free), P(collision)]``, scikit-learn style."""
        p = self.collision_probability(Q)
        return np.stack([1.0 - p, p], axis=1)

    def predict(self, Q) -> np.ndarray:
        """Labels (N,) int8 at probability 0.5."""
        return np.where(self.collision_probability(Q) > 0.5, 1, -1).astype(np.int8)

    def _check_fitted(self):
        if not hasattr(self, "w_"):
            raise InputError("model: weight posterior not fitted yet (call fit first)")


# ----------------------------------------------------------------------------- CLI glue

MODEL_KINDS = ("fastron", "probabilistic", "gp")


def make_probability_model(kind: str, model, robot, checker, rng: np.random.Generator, n_fit: int = 3000,
                           sigma: float = 0.05):
    """The ``--model`` choice of the plan CLI, built on a trained Fastron ``model``.

    ``'fastron'``: ``model`` itself (0/1 answers). ``'probabilistic'``: :class:`ProbabilisticFastron`
    on its support set, fitted on ``n_fit`` configurations (half Gaussian around the support points,
    half uniform) labelled by ``checker`` at its current obstacle poses. ``'gp'``:
    :class:`~fastron_ompl.probabilistic.gp.SignedDistanceGP` on the signed distances of the same kind of set, with
    the model's features (joint features for per-link models). With a known pose distribution, fit
    on Monte-Carlo frequencies instead (see ``bench/bench_calibration.py``).
    """
    from fastron_ompl.models.training import active_samples
    from fastron_ompl.probabilistic.gp import SignedDistanceGP

    if kind not in MODEL_KINDS:
        raise InputError(f"model: expected one of {MODEL_KINDS}, got {kind!r}")
    if kind == "fastron":
        return model
    if kind == "probabilistic" and not isinstance(model, Fastron):
        raise InputError("model: 'probabilistic' needs a single Fastron (the scene's model is per link or per "
                         "ball radius; use 'gp' or a scene with per_link: false and features 'joint' or 'fk')")
    Q = active_samples(robot, model.support_configurations(), int(n_fit), sigma, 0.5, rng)
    if kind == "probabilistic":
        return ProbabilisticFastron(model).fit(Q, checker.labels(Q))
    features = model.features if isinstance(model, Fastron) else JointFeatures(robot)
    return SignedDistanceGP(features, rng=rng).fit(Q, checker.distances(Q).distance)


# ----------------------------------------------------------------------------- predicted models together

class SharedPosteriorStack:
    """Collision probabilities of several :class:`ProbabilisticFastron` that share one weight
    posterior and carry closed-form support distributions (the predicted models of a horizon,
    :func:`fastron_ompl.planners.spacetime.predict_horizon`), all computed with one matrix product per block.

    The same formulas as :meth:`ProbabilisticFastron.moments` (the expected kernels of every model
    and both moments come from one (D, 2 H M r) product instead of 2 H small ones); it only saves
    the per-call overhead that dominates when the planner checks a handful of states at a time.
    :meth:`applies` says whether a list of models qualifies.
    """

    def __init__(self, models, block: int = 1 << 22):
        if not self.applies(models):
            raise InputError("models: expected fitted ProbabilisticFastron sharing one posterior, "
                             "each with a closed-form support distribution")
        ref = models[0]
        self.H, self.M = len(models), ref.n_support_
        es = [e for m in models for e in m._uncertain[3:5]]             # per model: E[k], E[k^2]
        self.low_rank, self.r, self.D = es[0].low_rank, es[0].r, es[0].D
        D, r, M = self.D, self.r, self.M                                 # columns: (k, model, moment, j)
        self.W = np.ascontiguousarray(np.stack([e.W.reshape(D, r, M) for e in es], axis=2)).reshape(D, -1)
        self.c = np.ascontiguousarray(np.stack([e.c.reshape(r, M) for e in es], axis=1)).reshape(-1)
        self.gamma = np.array([e.gamma for e in es]).reshape(self.H, 2, 1)
        self.logdet = np.stack([e.logdet_half for e in es]).reshape(self.H, 2, self.M)
        if self.low_rank:
            means = np.concatenate([m._uncertain[3].means for m in models])     # (H M, D)
            self.meansT = np.ascontiguousarray(means.T)
            self.m2 = np.einsum("md,md->m", means, means).reshape(self.H, 1, self.M)
        w = ref.w_
        self.w0, self.w = float(w[0]), w[1:]
        self.F0, self.F = ref._var_factor[0], ref._var_factor[1:]            # Var_w: sign ||phi F||^2 (+ phi^2 d)
        self.sign = ref._var_sign
        self.d0: float | None
        self.d: np.ndarray | None
        self.d0, self.d = (None, None) if ref._var_diag is None else (float(ref._var_diag[0]), ref._var_diag[1:])
        self.dvar = ref._Sigma_diag[1:] + w[1:] ** 2
        self.link = ref.link
        self.rows = max(1, int(block) // max(2 * self.H * self.M * max(self.r, 1), 1))

    @staticmethod
    def applies(models) -> bool:
        if len(models) < 2 or not all(isinstance(m, ProbabilisticFastron) and hasattr(m, "w_") for m in models):
            return False
        ref = models[0]
        if not all(m._uncertain is not None and m._uncertain[0] == "closed" for m in models):
            return False
        e = ref._uncertain[3]
        return all(m.w_ is ref.w_ and m._var_factor is ref._var_factor and m.model is ref.model
                   and m._uncertain[3].low_rank == e.low_rank and m._uncertain[3].r == e.r
                   and m._uncertain[3].M == e.M for m in models)

    def collision_probability(self, X) -> np.ndarray:
        """(H, N) ``P(collision)`` of the feature rows ``X`` under every model."""
        X = check_width(X, self.D, "X")
        H, M, r = self.H, self.M, self.r
        out = np.empty((H, len(X)))
        for s in range(0, len(X), self.rows):
            Xb = X[s:s + self.rows]
            n = len(Xb)
            Z = Xb @ self.W
            Z -= self.c
            np.square(Z, out=Z)
            q = _sum_blocks(Z, r).reshape(n, H, 2, M)                          # (n, H, 2, M)
            if self.low_rank:
                d2 = (Xb * Xb).sum(axis=1)[:, None] - 2.0 * (Xb @ self.meansT)  # (n, H M)
                d2 = d2.reshape(n, H, 1, M) + self.m2
                q = d2 - q
                np.maximum(q, 0.0, out=q)
            q *= -self.gamma
            q -= self.logdet
            E = np.exp(q, out=q)
            Ek, Ek2 = E[:, :, 0, :], E[:, :, 1, :]                              # (n, H, M)
            mu = self.w0 + Ek @ self.w                                         # (n, H)
            Zv = Ek @ self.F + self.F0                                         # (n, H, r')
            var = self.sign * np.einsum("nhk,nhk->nh", Zv, Zv)
            if self.d is not None:
                var += self.d0 + (Ek * Ek) @ self.d
            var += np.maximum(Ek2 - Ek * Ek, 0.0) @ self.dvar
            out[:, s:s + n] = predictive_probability(mu, var, self.link).T
        return out
