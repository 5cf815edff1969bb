"""Compact RBF kernel: the compiled cell-list queries give the numbers of the dense kernel matrix."""
import dataclasses

import numpy as np
import pytest

from fastron_ompl import kernels
from fastron_ompl.active_learning import train_model
from fastron_ompl.fastron import CRBF_P, Fastron, kernel_matrix, projection3, support_radius


def test_kernel_is_zero_beyond_its_support_radius():
    g = 12.0
    R = support_radius(g)
    r = np.array([0.0, 0.5 * R, 0.999 * R, R, 1.5 * R])
    K = kernel_matrix(np.c_[r, np.zeros(5)], np.zeros((1, 2)), g, "crbf")[:, 0]
    np.testing.assert_allclose(K[:3], (1.0 - g * r[:3] ** 2 / CRBF_P) ** CRBF_P, rtol=1e-12)
    assert K[3] == 0.0 and K[4] == 0.0
    # the RBF's shape near the centre
    x = np.linspace(0, 0.3, 20) * R
    Kx = kernel_matrix(np.c_[x, np.zeros(20)], np.zeros((1, 2)), g, "crbf")[:, 0]
    assert np.all(np.abs(Kx - np.exp(-g * x ** 2)) < 0.02)


def test_projection_never_increases_distances():
    S = np.random.default_rng(0).standard_normal((200, 9)) * [3, 2, 1, 1, 1, 0.5, 0.5, 0.1, 0.1]
    P = projection3(S).astype(float)
    np.testing.assert_allclose(P @ P.T, np.eye(3), atol=1e-6)
    D = S[:50, None] - S[None, 50:]
    assert np.all(np.linalg.norm(D @ P.T, axis=2) <= np.linalg.norm(D, axis=2) + 1e-6)


@pytest.mark.parametrize("dim", [2, 3, 6, 9])
def test_cell_list_decision_equals_dense_kernel(dim):
    """Queries inside, at the edge of and far outside the support set's grid."""
    rng = np.random.default_rng(dim)
    Q = rng.uniform(-1, 1, (3000, dim))
    y = np.where(np.linalg.norm(Q - 0.2, axis=1) < 0.6, 1, -1)
    m = Fastron(gamma=15.0, kernel="crbf", beta=10.0).fit(Q, y)
    assert m.n_support_ > 10
    Qt = np.vstack([rng.uniform(-1.3, 1.3, (2000, dim)), rng.uniform(4, 5, (20, dim))])
    K = kernel_matrix(Qt, m.support_features_, 15.0, "crbf")
    F, M = K @ m.alpha_, K @ np.abs(m.alpha_)
    assert kernels.COMPILED
    np.testing.assert_allclose(m.decision_function(Qt), F, atol=1e-4 * max(1.0, np.abs(F).max()))
    np.testing.assert_allclose(m.margin(Qt), F / (M + 1e-3), atol=1e-4)
    assert np.all(m.decision_function(Qt[-20:]) == 0.0)        # far away: no support point in reach


def test_per_link_compact_model_matches_its_parts(planar4):
    """PerLinkFastron with the compact kernel: the fused cell-list OR equals the dense per-part OR."""
    scene, robot, gt = planar4
    settings = dataclasses.replace(scene.model, kernel="crbf", gamma=60.0, n_initial=3000, rounds=2)
    model = train_model(settings, robot, gt, np.random.default_rng(0))
    Q = robot.sample_uniform(3000, np.random.default_rng(1))
    X = model.all_features(Q)
    dense = np.zeros(len(Q), dtype=bool)
    for k in model.parts:
        mk = model.models_[k]
        dense |= kernel_matrix(X[:, model._columns[k]], mk.support_features_, 60.0, "crbf") @ mk.alpha_ > 0
    got = model.collides(Q)
    assert np.mean(got == dense) > 0.999          # float32 sums vs float64: ties at F ~ 0 only
    assert np.mean(np.where(got, 1, -1) == gt.labels(Q)) > 0.9


def test_weights_beyond_float32_warn_instead_of_silently_overflowing():
    rng = np.random.default_rng(0)
    Q = rng.uniform(-1, 1, (200, 2))
    m = Fastron(gamma=1.0).fit(Q, np.where(Q[:, 0] > 0, 1, -1))
    m.alpha_ = m.alpha_ * 1e40          # what a diverged training run leaves behind
    with pytest.warns(RuntimeWarning, match="training diverged"):
        m._set_query_arrays()
