"""Fastron training takes its Gram columns from kernel_matrix (row norms of the training features
computed once per fit and passed in: the same numbers)."""
import numpy as np
import pytest

from fastron_ompl.models.fastron import KERNELS, Fastron, kernel_matrix


@pytest.mark.parametrize("kind", KERNELS)
@pytest.mark.parametrize("dim", [2, 7, 21])
@pytest.mark.parametrize("order", ["C", "F"])
def test_precomputed_row_norms_give_the_same_columns(kind, dim, order):
    """Also for F-ordered features (per-link column selections), where summing the norm of one row
    alone differs in the last bit from the same row inside (X * X).sum(1)."""
    X = np.asarray(np.random.default_rng(dim).standard_normal((300, dim)), dtype=np.float32, order=order)
    X = X[:, ::-1] if order == "F" else X           # a column selection, as PerLinkFastron makes
    sq = (X * X).sum(1)
    for i in (0, 17, 299):
        np.testing.assert_array_equal(kernel_matrix(X, X[i:i + 1], 4.0, kind, sq_a=sq),
                                      kernel_matrix(X, X[i:i + 1], 4.0, kind))


def test_training_matches_a_kernel_matrix_reference():
    """A reference perceptron step with kernel_matrix columns picks the same first support points."""
    rng = np.random.default_rng(3)
    Q = rng.uniform(-1, 1, (400, 2))
    y = np.where(np.linalg.norm(Q - 0.2, axis=1) < 0.4, 1, -1)
    m = Fastron(gamma=10.0, beta=1.0, max_updates=3).fit(Q, y)
    Xk = Q.astype(np.float32)
    F, alpha, yf = np.zeros(len(Q)), np.zeros(len(Q)), y.astype(float)
    for _ in range(3):
        i = int(np.argmin(yf * F))
        d = (1.0 if yf[i] > 0 else -1.0) - F[i]
        F += d * kernel_matrix(Xk, Xk[i:i + 1], 10.0)[:, 0]
        alpha[i] += d
    np.testing.assert_array_equal(np.sort(m.support_, axis=0), np.sort(Q[alpha != 0], axis=0))
    np.testing.assert_allclose(np.sort(m.alpha_), np.sort(alpha[alpha != 0]))
