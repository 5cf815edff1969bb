"""The fast paths of the probabilistic Fastron give the old answers: dual (data-space) posterior fit
vs the primal Hessian, factorised expected kernels (full and low rank) vs the direct formula, and
horizon models sharing their features."""
import copy

import numpy as np
import pytest

from fastron_ompl.errors import InputError
from fastron_ompl.models.fastron import Fastron
from fastron_ompl.planners.spacetime import HorizonModel
from fastron_ompl.probabilistic.laplace import (
    ExpectedRBF,
    ProbabilisticFastron,
    expected_rbf_kernel,
    feature_gaussian_factors,
    feature_gaussians,
)


@pytest.fixture(scope="module")
def problem():
    """Collision iff x0 > 0.3 sin(8 x1) on [-1, 1]^2; a Fastron with many support points."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (1500, 2))
    y = np.where(X[:, 0] > 0.3 * np.sin(8 * X[:, 1]), 1, -1)
    f = Fastron(gamma=100.0, beta=1.0).fit(X, y)
    return X, y, f, rng


def _direct_expected_rbf(X, means, covs, gamma):
    """The closed form term by term (no factorisation shared between queries)."""
    out = np.empty((len(X), len(means)))
    D = means.shape[1]
    for j, (m, C) in enumerate(zip(means, covs)):
        A = np.eye(D) + 2 * gamma * C
        d = X - m
        out[:, j] = np.exp(-gamma * np.einsum("na,na->n", d, np.linalg.solve(A, d.T).T)) / np.sqrt(np.linalg.det(A))
    return out


@pytest.mark.parametrize("bias", ["fixed", "random"])
@pytest.mark.parametrize("link", ["probit", "logistic"])
@pytest.mark.parametrize("n", [40, 600])
def test_dual_fit_equals_primal(problem, link, n, bias):
    X, y, f, rng = problem
    assert f.n_support_ > 40                       # n = 40: fewer data than weights (the dual's case)
    idx = np.random.default_rng(n).choice(len(X), n, replace=False)
    wts = np.random.default_rng(1).uniform(0.5, 2.0, n)
    fits = {s: ProbabilisticFastron(f, link=link, solver=s, bias=bias, evidence_iters=4).fit(X[idx], y[idx], sample_weight=wts)
            for s in ("primal", "dual")}
    p, d = fits["primal"], fits["dual"]
    assert (p.solver_, d.solver_) == ("primal", "dual")
    np.testing.assert_allclose(d.prior_precision_, p.prior_precision_, rtol=1e-9)
    np.testing.assert_allclose(d.w_, p.w_, rtol=1e-7, atol=1e-9 * np.abs(p.w_).max())
    np.testing.assert_allclose(d.Sigma_, p.Sigma_, rtol=1e-6, atol=1e-9 * np.abs(p.Sigma_).max())
    Q = rng.uniform(-1, 1, (300, 2))
    mp, vp = p.moments(Q)
    md, vd = d.moments(Q)
    np.testing.assert_allclose(md, mp, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(vd, vp, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(d.collision_probability(Q), p.collision_probability(Q), atol=1e-9)
    # uncertain support points go through the same posterior
    M = f.n_support_
    covs = np.tile(0.01 * np.eye(2), (M, 1, 1))
    for m_ in (p, d):
        m_.set_support_distribution(f.support_ + 0.02, covs)
    np.testing.assert_allclose(d.collision_probability(Q), p.collision_probability(Q), atol=1e-9)


def test_auto_solver_picks_by_size(problem):
    X, y, f, _ = problem
    assert ProbabilisticFastron(f, evidence_iters=0).fit(X[:30], y[:30]).solver_ == "dual"
    assert ProbabilisticFastron(f, evidence_iters=0).fit(X, y).solver_ == "primal"


def test_warm_start_reaches_the_same_mode(problem):
    X, y, f, _ = problem
    cold = ProbabilisticFastron(f, evidence_iters=0, prior_precision=0.1).fit(X[:300], y[:300])
    warm = ProbabilisticFastron(f, evidence_iters=0, prior_precision=0.1,
                                init_weights=cold.w_ * 0.9).fit(X[:300], y[:300])
    np.testing.assert_allclose(warm.w_, cold.w_, rtol=1e-5, atol=1e-6 * np.abs(cold.w_).max())
    assert warm.n_newton_ < cold.n_newton_
    with pytest.raises(InputError, match="init_weights"):
        ProbabilisticFastron(f, init_weights=np.zeros(3)).fit(X[:300], y[:300])
    with pytest.raises(InputError, match="solver"):
        ProbabilisticFastron(f, solver="qr")


@pytest.mark.parametrize("D,r", [(2, 2), (3, 3), (12, 2), (42, 7)])
def test_factorised_expected_kernel_equals_direct(D, r):
    rng = np.random.default_rng(D * 100 + r)
    M, gamma = 25, 5.0
    means = rng.normal(size=(M, D)) * 0.3
    G = rng.normal(size=(M, D, r)) * 0.1
    G[:3] *= 20                                     # a few very spread support points
    covs = G @ G.transpose(0, 2, 1)
    if r == D:
        covs = covs + 1e-3 * np.eye(D)
        G = np.linalg.cholesky(covs)
    X = means[rng.integers(0, M, 40)] + rng.normal(size=(40, D)) * 0.2
    for g in (gamma, 2 * gamma):
        ref = _direct_expected_rbf(X, means, covs, g)
        lo = ExpectedRBF(means, gamma=g, factor=G)
        assert lo.low_rank == (r < D)
        np.testing.assert_allclose(lo(X), ref, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(ExpectedRBF(means, covs, g)(X), ref, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(expected_rbf_kernel(X, means, covs, g), ref, rtol=1e-9, atol=1e-14)
        small = ExpectedRBF(means, gamma=g, factor=G, block=1)          # one query row per block
        np.testing.assert_allclose(small(X), ref, rtol=1e-9, atol=1e-14)


def test_feature_factors_match_feature_covariances(planar2):
    from fastron_ompl.models.features import FKFeatures, JointFeatures

    _, robot, _ = planar2
    rng = np.random.default_rng(5)
    Q = rng.uniform(robot.lower, robot.upper, (6, robot.nq))
    B = rng.normal(size=(6, robot.nq, robot.nq)) * 0.05
    C = B @ B.transpose(0, 2, 1) + 1e-6 * np.eye(robot.nq)
    for feats in (None, JointFeatures(robot), FKFeatures(robot)):
        m1, Cx = feature_gaussians(feats, Q, C)
        m2, Gx = feature_gaussian_factors(feats, Q, C)
        np.testing.assert_allclose(m2, m1)
        np.testing.assert_allclose(Gx @ Gx.transpose(0, 2, 1), Cx, rtol=1e-10, atol=1e-14)


def test_horizon_shares_features_and_answers_as_its_models(problem):
    X, y, f, rng = problem
    pf = ProbabilisticFastron(f, evidence_iters=2).fit(X[:400], y[:400])
    M = f.n_support_
    models = [pf]
    for k in (1, 2):
        m = copy.copy(pf)
        m.set_support_distribution(f.support_ + 0.03 * k, np.tile(0.002 * k * np.eye(2), (M, 1, 1)))
        models.append(m)
    hz = HorizonModel([0.0, 0.5, 1.0], models)
    Q = rng.uniform(-1, 1, (50, 2))
    each = np.stack([m.collision_probability(Q) for m in models])
    np.testing.assert_allclose(hz.all_probabilities(Q), each, atol=1e-15)
    np.testing.assert_allclose(hz.collision_probability(Q), each.max(axis=0), atol=1e-15)
