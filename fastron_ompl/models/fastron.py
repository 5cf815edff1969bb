"""The Fastron model: a sparse kernel perceptron over configurations (report section 2 and 4.1).

Training follows the reference Fastron (Das & Yip): weights ``alpha``, hypothesis ``F = K alpha``
with Gram columns computed lazily (never an N x N matrix). Each step takes the worst margin
``i = argmin y_i F_i``; if ``y_i F_i <= 0`` the weight moves so that ``F_i`` hits its target
(``beta`` for collisions, ``-1`` for free points: the conditional bias); otherwise the most
redundant support point (largest ``y_j (F_j - alpha_j) > 0``) is removed; training stops when
neither applies or after ``max_updates`` steps. Optionally (``conflict_kernel < 1``), a misclassified
point is not made a new support point when its kernel value with a support point of the opposite
label exceeds ``conflict_kernel``: such near-duplicate pairs can only be separated with huge weights,
exhaust ``max_updates`` and keep redundant points from being removed (seen in the replanning loop).

Labels: ``+1`` = collision, ``-1`` = free.
"""
from __future__ import annotations

import warnings

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.models import kernels
from fastron_ompl.models.base import LearnedModel, check_params
from fastron_ompl.models.features import FKFeatures, JointFeatures, apply_features, feature_robot
from fastron_ompl.validation import as_batch, check_width

KERNELS = ("rbf", "rq")


def kernel_matrix(A: np.ndarray, B: np.ndarray, gamma: float, kind: str = "rbf", sq_a=None) -> np.ndarray:
    """K[i, j] = k(A_i, B_j): RBF ``exp(-gamma r^2)`` or rational quadratic ``(1 + gamma/2 r^2)^-2``.

    ``sq_a``: ``(A * A).sum(1)`` when the caller already has it (training asks for many columns
    against the same ``A``); the result is the same, bit for bit."""
    sa = (A * A).sum(1) if sq_a is None else sq_a
    r2 = sa[:, None] + (B * B).sum(1)[None, :] - 2.0 * (A @ B.T)
    np.maximum(r2, 0.0, out=r2)
    if kind == "rbf":
        np.multiply(r2, -gamma, out=r2)
        return np.exp(r2, out=r2)
    r2 *= 0.5 * gamma
    r2 += 1.0
    np.square(r2, out=r2)
    return np.reciprocal(r2, out=r2)


class Fastron(LearnedModel):
    """Sparse kernel perceptron collision model, scikit-learn style.

    Parameters
    ----------
    gamma, kernel : kernel width and kind (``'rbf'`` or ``'rq'``).
    beta : conditional bias; target of collision points (``> 1`` makes the model conservative).
    max_updates, max_support_points : training budget.
    conflict_kernel : in (0, 1]; a misclassified point whose kernel value with an opposite-label
        support point exceeds it is left out instead of added (1 = off, the reference Fastron).
    features : callable mapping configurations (N, nq) to kernel inputs (N, D); ``None`` = identity.
    memory : labelled non-support points kept for later updates (0 = the reference Fastron, which
        keeps only support points; static active learning keeps them all so that adding support
        points cannot silently break what earlier labels taught).
    chunk : rows per block when evaluating, so memory stays bounded.
    cache_mb : memory budget for cached Gram columns during training.

    Learned attributes: ``support_`` (configurations), ``support_features_``, ``alpha_``,
    ``support_labels_``, ``n_updates_``.
    """

    def __init__(self, gamma: float = 10.0, beta: float = 100.0, kernel: str = "rbf",
                 max_updates: int = 5000, max_support_points: int = 3000, features=None,
                 memory: int = 0, chunk: int = 4096, cache_mb: float = 512.0, dtype=np.float32,
                 conflict_kernel: float = 1.0):
        if kernel not in KERNELS:
            raise InputError(f"kernel: expected one of {KERNELS}, got {kernel!r}")
        if not 0.0 < float(conflict_kernel) <= 1.0:
            raise InputError(f"conflict_kernel: expected a number in (0, 1], got {conflict_kernel!r}")
        from fastron_ompl.validation import check_setting

        for name, v in (("gamma", gamma), ("beta", beta), ("max_updates", max_updates),
                        ("max_support_points", max_support_points), ("memory", memory), ("chunk", chunk),
                        ("cache_mb", cache_mb)):
            check_setting(name, v, name)
        self.conflict_kernel = float(conflict_kernel)
        self.gamma = float(gamma)
        self.beta = float(beta)
        self.kernel = kernel
        self.max_updates = int(max_updates)
        self.max_support_points = int(max_support_points)
        self.features = features
        self.memory = int(memory)
        self.chunk = int(chunk)
        self.cache_mb = float(cache_mb)
        self.dtype = dtype

    # ------------------------------------------------------------------ helpers
    def _phi(self, Q) -> np.ndarray:
        # identity features: a fitted model's queries need the support points' width
        width = self.support_features_.shape[1] if self.features is None and hasattr(self, "support_features_") else None
        return apply_features(self.features, Q, width)

    def _features_of(self, Q, X) -> np.ndarray:
        """Kernel inputs of a query: ``X`` (checked against the support set's width) or ``phi(Q)``."""
        if X is None:
            return self._phi(Q)
        return check_width(X, self.support_features_.shape[1], "X")

    @staticmethod
    def _phi_input(Q, n=None, ncols=None) -> np.ndarray:
        """The configurations kept with the training rows (support points remember them): a finite
        (N, nq) batch, ``n`` rows when features ``X`` come with them; an empty batch is (0, nq)."""
        if isinstance(Q, (list, tuple, np.ndarray)) and len(Q) == 0:
            width = ncols if ncols is not None else (Q.shape[1] if isinstance(Q, np.ndarray) and Q.ndim == 2 else 0)
            Q = np.zeros((0, width))
        else:
            Q = as_batch(Q, ncols, "Q", what="configuration values", rows="configurations",
                         item="configuration value")
        if n is not None and len(Q) != n:
            raise InputError(f"Q: expected {n} configurations (one per feature row), got {len(Q)}")
        return Q

    @staticmethod
    def _check_labels(y, n) -> np.ndarray:
        y = np.asarray(y).reshape(-1)
        if y.size != n:
            raise InputError(f"y: expected {n} labels, got {y.size}")
        if not np.all((y == 1) | (y == -1)):
            raise InputError("y: labels must be +1 (collision) or -1 (free)")
        return y.astype(np.float64)

    def _targets(self, y):
        return np.where(y > 0, self.beta, -1.0)

    # ------------------------------------------------------------------ training
    def fit(self, Q, y, X=None) -> Fastron:
        """Train from scratch on configurations ``Q`` (N, nq) with labels ``y`` (+1/-1).

        ``X``: the features of ``Q`` when the caller already has them (skips the feature map).
        """
        if X is None:
            Q = self._phi_input(Q)
            X = apply_features(self.features, Q)     # a refit may change the width
        else:
            X = check_width(X, None, "X")
            Q = self._phi_input(Q, len(X))
        y = self._check_labels(y, len(X))
        alpha = np.zeros(len(X))
        F = np.zeros(len(X))
        self._train(Q, X, y, alpha, F)
        return self

    def update(self, Q, y, support_labels=None, X=None) -> Fastron:
        """Warm-start update on new data (report: ``S_{t+1} = kernel_perceptron(S_t, ...)``).

        The current support points keep their weights and join the training set with
        ``support_labels`` (their re-labelled status; default: unchanged labels). Points that turn
        redundant are removed, wrong ones corrected, new ones added.
        """
        if not hasattr(self, "alpha_"):
            return self.fit(Q, y, X=X)
        nq = self.support_.shape[1]
        if X is not None:
            Xn = check_width(X, self.support_features_.shape[1], "X")
            Q = self._phi_input(Q, len(Xn), nq)
        else:
            Q = self._phi_input(Q, None, nq)
            Xn = self._phi(Q) if len(Q) else np.zeros((0, self.support_features_.shape[1]))
        yn = self._check_labels(y, len(Xn)) if len(Q) else np.zeros(0)
        ys = self.support_labels_.astype(float) if support_labels is None else \
            self._check_labels(support_labels, len(self.alpha_))
        Qm, Xm, ym = self._memory
        QU = np.vstack([self.support_, Qm, Q])
        XU = np.vstack([self.support_features_, Xm, Xn])
        yU = np.concatenate([ys, ym, yn])
        alpha = np.concatenate([self.alpha_, np.zeros(len(Xm) + len(Xn))])
        F = self._decision_features(XU)
        self._train(QU, XU, yU, alpha, F)
        return self

    def _train(self, Q, X, y, alpha, F):
        n = len(X)
        Xk = X.astype(self.dtype)
        sq = (Xk * Xk).sum(1)   # kernel_matrix's own row norms of Xk (same expression), once per fit
        cache: dict[int, np.ndarray] = {}
        budget = int(self.cache_mb * 2**20 / (n * np.dtype(self.dtype).itemsize)) if n else 0

        def column(i):
            c = cache.get(i)
            if c is None:
                # X is often F-ordered here (column selections): the row norm of X[i] alone is summed in
                # another order than inside (X * X).sum(1), so kernel_matrix still computes that one
                c = kernel_matrix(Xk, Xk[i:i + 1], self.gamma, self.kernel, sq_a=sq)[:, 0]
                if len(cache) < budget:
                    cache[i] = c
            return c

        support = alpha != 0
        n_support = int(support.sum())
        targets = self._targets(y)
        left_out = np.zeros(n, dtype=bool)     # points refused by the conflict rule, for this fit only
        any_left_out = False
        updates = 0
        for updates in range(1, self.max_updates + 1):  # noqa: B007 - the count is read after the loop
            margin = y * F
            if any_left_out:
                margin[left_out] = np.inf
            if n_support >= self.max_support_points:
                margin = np.where(support, margin, np.inf)
            i = int(np.argmin(margin))
            if margin[i] <= 0:
                if self.conflict_kernel < 1.0 and not support[i]:
                    opposite = support & (y != y[i])
                    if opposite.any() and column(i)[opposite].max() > self.conflict_kernel:
                        left_out[i] = any_left_out = True
                        continue
                delta = targets[i] - F[i]
                F += delta * column(i)
                alpha[i] += delta
                if not support[i]:
                    support[i] = True
                    n_support += 1
                continue
            if n_support == 0:
                break
            sidx = np.flatnonzero(support)
            redundancy = y[sidx] * (F[sidx] - alpha[sidx])
            k = int(np.argmax(redundancy))
            if redundancy[k] <= 0:
                break
            j = int(sidx[k])
            F -= alpha[j] * column(j)
            alpha[j] = 0.0
            support[j] = False
            n_support -= 1
            cache.pop(j, None)
        keep = np.flatnonzero(support)
        rest = np.flatnonzero(~support)[-self.memory:] if self.memory > 0 else np.zeros(0, dtype=int)
        self._memory = (Q[rest].copy(), X[rest].copy(), y[rest].copy())
        self.support_ = Q[keep].copy()
        self.support_features_ = X[keep].copy()
        self.alpha_ = alpha[keep].copy()
        self.support_labels_ = y[keep].astype(np.int8)
        self.n_updates_ = updates
        # training-set fit, useful for diagnostics
        self.train_accuracy_ = float(np.mean(np.sign(F + 1e-300) == y)) if n else float("nan")
        self._set_query_arrays()
        return self

    def set_support(self, Q, alpha, labels, X=None) -> Fastron:
        """Install a support set (as :meth:`to_arrays` wrote it): configurations ``Q`` (M, nq), weights,
        labels +1/-1 and, when the features are not a function of ``Q`` alone, their values ``X``."""
        Q = np.asarray(Q, dtype=float)
        if X is None:
            if self.features is None or getattr(self.features, "name", None) == "workspace":
                raise InputError("X: this model's support features are not a function of the configuration: give them")
            X = self._phi(Q) if len(Q) else np.zeros((0, self.features.dim))
        self.support_, self.support_features_ = Q, np.asarray(X, dtype=float)
        self.alpha_, self.support_labels_ = np.asarray(alpha, dtype=float), np.asarray(labels, dtype=np.int8)
        self.n_updates_ = 0
        self._memory = (np.zeros((0, Q.shape[1])), np.zeros((0, self.support_features_.shape[1])), np.zeros(0))
        self._set_query_arrays()
        return self

    # ------------------------------------------------------------------ the model protocol
    def fastron_parts(self) -> dict:
        return {0: self}

    def labels_from_checker(self, checker, Q) -> np.ndarray:
        return checker.labels(Q)

    def fingerprint_robot(self):
        return feature_robot(self.features)

    @classmethod
    def from_arrays(cls, robot, meta: dict, data: dict, where: str) -> Fastron:
        parts = meta["parts"]
        if len(parts) != 1 or parts[0].get("key") != 0:
            raise InputError(f"{where}: parts: a Fastron has one part with key 0")
        kind = parts[0].get("features")
        if kind not in ("joint", "fk"):
            raise InputError(f"{where}: parts[0].features: expected 'joint' or 'fk', got {kind!r}")
        features = FKFeatures(robot) if kind == "fk" else JointFeatures(robot)
        model = cls(features=features, **check_params(parts[0].get("params"), f"{where}: parts[0].params"))
        model.restore_parts(parts, data, robot, where)
        return model

    def _set_query_arrays(self):
        """Query-time copies of the support set: float32, support points column-wise."""
        self._S = self.support_features_.astype(self.dtype)
        self._ST = np.ascontiguousarray(self._S.T, dtype=np.float32)
        if self.alpha_.size and np.abs(self.alpha_).max() > np.finfo(self.dtype).max / 10:
            # unregularised perceptron updates on a near-singular Gram matrix (close support points
            # with opposite labels, a non-positive-definite or very narrow kernel): the model is unusable
            warnings.warn(f"Fastron: weights reached {np.abs(self.alpha_).max():.3g}, beyond {self.dtype.__name__} "
                          f"(training diverged; try a smaller beta or gamma, or kernel='rbf')",
                          RuntimeWarning, stacklevel=3)
        with np.errstate(over="ignore"):
            self._a = self.alpha_.astype(self.dtype)
        self._cutoff = kernels.cutoff_for(self._a)

    # ------------------------------------------------------------------ queries
    def _compiled_decision(self, X, with_mass=False):
        return kernels.decision(X, self._ST, self._a, self.gamma, self.kernel, with_mass=with_mass,
                                cutoff=self._cutoff)

    def _decision_features(self, X) -> np.ndarray:
        if kernels.COMPILED and self.dtype == np.float32:
            return self._compiled_decision(X)
        out = np.empty(len(X))
        S, a = self._S, self._a
        if len(a) == 0:
            out[:] = 0.0
            return out
        for s in range(0, len(X), self.chunk):
            Xb = X[s:s + self.chunk].astype(self.dtype)
            out[s:s + self.chunk] = kernel_matrix(Xb, S, self.gamma, self.kernel) @ a
        return out

    def margin(self, Q, X=None, eps: float = 1e-3) -> np.ndarray:
        """Normalised margin ``F / (sum_j |alpha_j| k(q, s_j) + eps)`` in (-1, 1): near 0 where the
        support points around ``q`` disagree or are far away. Same sign as ``F``."""
        self._check_fitted()
        X = self._features_of(Q, X)
        if kernels.COMPILED and self.dtype == np.float32:
            F, M = self._compiled_decision(X, with_mass=True)
        else:
            K = kernel_matrix(np.asarray(X, dtype=float), self.support_features_, self.gamma, self.kernel)
            F, M = K @ self.alpha_, K @ np.abs(self.alpha_)
        return F / (M + eps)

    def decision_function(self, Q, X=None) -> np.ndarray:
        """F(q) = sum_j alpha_j k(q, s_j), batched over rows of Q; > 0 means collision."""
        self._check_fitted()
        return self._decision_features(self._features_of(Q, X))

    threshold_ = None  # learned operating point on the margin (see set_operating_point); None: sign of F

    def collides(self, Q, X=None) -> np.ndarray:
        """Boolean (N,): ``F > 0``, or ``margin > threshold_`` once an operating point is set."""
        if self.threshold_ is None:
            return self.decision_function(Q, X=X) > 0
        return self.margin(Q, X=X) > self.threshold_

    def _check_fitted(self):
        if not hasattr(self, "alpha_"):
            raise InputError("model: not fitted yet (call fit first)")

    def get_params(self) -> dict:
        return {"gamma": self.gamma, "beta": self.beta, "kernel": self.kernel, "memory": self.memory,
                "max_updates": self.max_updates, "max_support_points": self.max_support_points,
                "conflict_kernel": self.conflict_kernel}
