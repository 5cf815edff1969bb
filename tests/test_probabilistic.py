"""Probabilistic Fastron (report section 4): Laplace posterior, expected kernels, moment matching, OMPL checker."""
import numpy as np
import pytest
from ompl import base as ob

from fastron_ompl.errors import InputError
from fastron_ompl.models.fastron import Fastron, kernel_matrix
from fastron_ompl.models.features import FKFeatures, JointFeatures
from fastron_ompl.ompl_adapters import ProbabilisticValidityChecker, array_to_state
from fastron_ompl.planners.setup import make_space
from fastron_ompl.probabilistic.laplace import (
    ProbabilisticFastron,
    expected_rbf_kernel,
    feature_gaussians,
    predictive_probability,
    unscented_kernel_moments,
)
from fastron_ompl.probabilistic.mc_labels import (
    PoseDistribution,
    collision_frequencies,
    majority_labels,
    sample_support_points,
    support_point_frequencies,
)


@pytest.fixture(scope="module")
def separable():
    """A tiny separable problem: collision iff x0 > 0, on [-1, 1]^2."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (1000, 2))
    y = np.where(X[:, 0] > 0, 1, -1)
    return X, y, Fastron(gamma=3.0, beta=1.0).fit(X, y)


@pytest.mark.parametrize("link", ["probit", "logistic"])
def test_laplace_separable_finite_and_sharp(separable, link):
    X, y, f = separable
    pf = ProbabilisticFastron(f, link=link).fit(X, y)
    assert np.all(np.isfinite(pf.w_)) and np.all(np.isfinite(pf.Sigma_))
    assert np.abs(pf.w_).max() < 1e3
    np.testing.assert_allclose(pf.Sigma_, pf.Sigma_.T)
    # bias='fixed' (eq. 40): b at its mode, Cov(w | b) positive definite, b's row and column zero
    np.testing.assert_array_equal(pf.Sigma_[0], 0.0)
    assert np.linalg.eigvalsh(pf.Sigma_[1:, 1:]).min() > 0
    far_free = np.column_stack([np.full(20, -0.6), np.linspace(-0.6, 0.6, 20)])
    far_coll = far_free * [-1, 1]
    boundary = np.column_stack([np.zeros(20), np.linspace(-0.6, 0.6, 20)])
    tail = {"probit": 0.03, "logistic": 0.1}[link]     # the logistic link has the heavier tails
    assert pf.collision_probability(far_free).max() < tail
    assert pf.collision_probability(far_coll).min() > 1 - tail
    pb = pf.collision_probability(boundary)
    assert np.all(np.abs(pb - 0.5) < 0.2), pb
    proba = pf.predict_proba(far_free)
    np.testing.assert_allclose(proba.sum(1), 1.0)
    np.testing.assert_array_equal(pf.predict(far_coll), 1)


@pytest.mark.parametrize("solver", ["primal", "dual"])
def test_fixed_bias_far_field_set_by_data_not_by_bias_prior(solver):
    """Far from every support point F = b. With b random its variance comes from the broad bias
    prior as much as from the data (the labels there are all free: a flat likelihood), so P there is
    ``Phi(b / sqrt(1 + Var b))`` (3x ``Phi(b)`` here, 0.01-0.3 in the replanning loop's fits, which
    rejected free goals at p_max = 0.01). With b fixed (eq. 40) it is ``Phi(b)``. Near the
    boundary both keep the weights' uncertainty; fixed-b's variance (the conditional one) is never
    the larger."""
    from scipy.special import ndtr

    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, (300, 2))
    y = np.where(np.linalg.norm(X - [0.5, 0.5], axis=1) < 0.3, 1, -1)     # a disc: most space free
    f = Fastron(gamma=30.0, beta=1.0).fit(X, y)
    fits = {b: ProbabilisticFastron(f, bias=b, solver=solver).fit(X, y) for b in ("fixed", "random")}
    fixed, random = fits["fixed"], fits["random"]
    np.testing.assert_allclose(fixed.w_, random.w_)                       # the same mode
    far = np.column_stack([np.full(10, -0.9), np.linspace(0.0, 0.9, 10)])
    assert np.abs(f.decision_function(far)).max() < 1e-6                  # out of every kernel's reach
    b = fixed.w_[0]
    np.testing.assert_allclose(fixed.collision_probability(far), ndtr(b), rtol=1e-6)
    np.testing.assert_allclose(random.collision_probability(far), ndtr(b / np.sqrt(1 + random.Sigma_[0, 0])), rtol=1e-6)
    assert random.collision_probability(far).min() > 2 * fixed.collision_probability(far).max()
    Q = rng.uniform(-1, 1, (400, 2))
    assert np.all(fixed.moments(Q)[1] <= random.moments(Q)[1] + 1e-9)
    inside = Q[np.linalg.norm(Q - [0.5, 0.5], axis=1) < 0.1]
    assert fixed.collision_probability(inside).min() > 0.5


def test_bias_kind_is_checked(separable):
    with pytest.raises(InputError, match="bias"):
        ProbabilisticFastron(separable[2], bias="free")


def test_stronger_prior_shrinks_weights_and_softens(separable):
    X, y, f = separable
    weak = ProbabilisticFastron(f, prior_precision=0.01, evidence_iters=0).fit(X, y)
    strong = ProbabilisticFastron(f, prior_precision=10.0, evidence_iters=0).fit(X, y)
    assert np.linalg.norm(strong.w_[1:]) < np.linalg.norm(weak.w_[1:])
    q = np.array([[-0.3, 0.0]])
    assert strong.collision_probability(q)[0] > weak.collision_probability(q)[0]


def test_soft_targets_equal_weighted_labels(separable):
    """A soft target t is the same objective as +1 with weight t plus -1 with weight 1 - t."""
    X, _, f = separable
    t = 1.0 / (1.0 + np.exp(-4.0 * X[:, 0]))
    soft = ProbabilisticFastron(f, evidence_iters=3).fit(X, t)
    XX = np.vstack([X, X])
    yy = np.concatenate([np.ones(len(X)), -np.ones(len(X))])
    ww = np.concatenate([t, 1.0 - t])
    hard = ProbabilisticFastron(f, evidence_iters=3).fit(XX, yy, sample_weight=ww)
    np.testing.assert_allclose(soft.w_, hard.w_, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(soft.Sigma_, hard.Sigma_, rtol=1e-6, atol=1e-10)
    # soft targets give intermediate probabilities near the boundary
    p = soft.collision_probability(np.array([[-0.1, 0.0], [0.1, 0.0]]))
    assert 0.2 < p[0] < 0.5 < p[1] < 0.8


def test_expected_kernel_matches_monte_carlo():
    rng = np.random.default_rng(1)
    gamma = 5.0
    m = rng.uniform(-0.5, 0.5, (3, 3))
    B = rng.normal(size=(3, 3, 3)) * 0.2
    C = B @ B.transpose(0, 2, 1) + 0.01 * np.eye(3)
    X = rng.uniform(-1, 1, (6, 3))
    n = 40000
    for order, g in ((1, gamma), (2, 2 * gamma)):
        E = expected_rbf_kernel(X, m, C, g)
        for j in range(3):
            s = rng.multivariate_normal(m[j], C[j], size=n)
            k = np.exp(-gamma * ((X[:, None] - s[None]) ** 2).sum(-1)) ** order
            se = k.std(1) / np.sqrt(n)
            assert np.all(np.abs(E[:, j] - k.mean(1)) < 4 * se + 1e-12), (order, j)
    # zero covariance: the plain kernel
    np.testing.assert_allclose(expected_rbf_kernel(X, m, np.zeros((3, 3, 3)), gamma),
                               kernel_matrix(X, m, gamma, "rbf"), rtol=1e-12)


def test_unscented_rq_moments_close_to_monte_carlo():
    rng = np.random.default_rng(2)
    m = np.array([[0.1, -0.2], [0.4, 0.3]])
    C = np.array([[[0.004, 0.001], [0.001, 0.003]], [[0.002, 0.0], [0.0, 0.005]]])
    X = rng.uniform(-0.5, 0.7, (5, 2))
    Ek, Ek2 = unscented_kernel_moments(X, m, C, None, 5.0, "rq")
    for j in range(2):
        s = rng.multivariate_normal(m[j], C[j], size=100000)
        k = kernel_matrix(X, s, 5.0, "rq")
        np.testing.assert_allclose(Ek[:, j], k.mean(1), rtol=0.02)
        np.testing.assert_allclose(Ek2[:, j], (k ** 2).mean(1), rtol=0.04)
        assert np.all(Ek2[:, j] >= Ek[:, j] ** 2 - 1e-15)


def test_moment_matching_matches_monte_carlo(separable):
    """Mean and variance of F with random weights and random support points, against sampling."""
    X, y, f = separable
    pf = ProbabilisticFastron(f).fit(X, y)
    rng = np.random.default_rng(3)
    M = pf.n_support_
    means = pf.support_ + rng.normal(0, 0.02, (M, 2))
    A = rng.normal(0, 0.08, (M, 2, 2))
    covs = A @ A.transpose(0, 2, 1)
    pf.set_support_distribution(means, covs)           # identity features: closed form exact
    Xq = np.array([[-0.2, 0.1], [0.05, -0.3], [0.3, 0.4]])
    mu, var = pf.moments(Xq)
    n = 20000
    W = rng.multivariate_normal(pf.w_, pf.Sigma_, size=n)                      # (n, M + 1)
    S = sample_support_points_free(means, covs, n, rng)                       # (n, M, 2)
    K = np.exp(-pf.gamma * ((Xq[None, :, None, :] - S[:, None]) ** 2).sum(-1))  # (n, 3, M)
    F = W[:, :1] + np.einsum("nqm,nm->nq", K, W[:, 1:])
    np.testing.assert_allclose(mu, F.mean(0), atol=4 * F.std(0).max() / np.sqrt(n))
    np.testing.assert_allclose(var, F.var(0), rtol=0.06)
    # wider support distributions raise the variance and pull the probability towards 1/2
    pf.set_support_distribution(means, 4.0 * covs)
    mu4, var4 = pf.moments(Xq)
    assert np.all(var4 > var)
    pf.clear_support_distribution()
    mu0, var0 = pf.moments(Xq)
    assert np.all(var0 < var)


def sample_support_points_free(means, covs, n, rng):
    L = np.linalg.cholesky(covs + 1e-15 * np.eye(covs.shape[1]))
    z = rng.standard_normal((n, len(means), means.shape[1]))
    return means[None] + np.einsum("mij,nmj->nmi", L, z)


def test_predictive_links_match_their_integrals():
    rng = np.random.default_rng(4)
    from scipy.special import expit, ndtr
    for mu, var in ((-2.0, 1.5), (0.7, 4.0), (3.0, 9.0)):
        F = rng.normal(mu, np.sqrt(var), 400000)
        assert abs(predictive_probability(mu, var, "probit") - ndtr(F).mean()) < 3e-3
        assert abs(predictive_probability(mu, var, "logistic") - expit(F).mean()) < 0.02
    # eq. 40 as printed (logistic with the probit denominator) overstates a small probability
    F = rng.normal(-4.0, 2.0, 400000)
    true = expit(F).mean()
    printed = expit(-4.0 / np.sqrt(1 + 4.0))
    assert printed > 1.5 * true
    assert abs(predictive_probability(-4.0, 4.0, "logistic") - true) < 0.3 * true


def test_feature_covariances(planar2):
    scene, robot, gt = planar2
    rng = np.random.default_rng(5)
    m = np.array([[0.3, -0.4], [1.0, 0.5]])
    C = np.array([[[1e-4, 2e-5], [2e-5, 3e-4]], [[2e-4, 0.0], [0.0, 1e-4]]])
    jf = JointFeatures(robot)
    mx, Cx = feature_gaussians(jf, m, C)
    S = rng.multivariate_normal(m[0], C[0], 50000)
    np.testing.assert_allclose(Cx[0], np.cov(jf(S).T), rtol=0.05)
    fk = FKFeatures(robot)
    mx, Cx = feature_gaussians(fk, m, C)
    Y = fk(S)
    np.testing.assert_allclose(mx[0], Y.mean(0), atol=1e-3)
    np.testing.assert_allclose(Cx[0], np.cov(Y.T), rtol=0.1, atol=1e-6 * np.abs(Cx[0]).max())


def test_fk_model_closed_form_close_to_unscented(planar2):
    scene, robot, gt = planar2
    rng = np.random.default_rng(6)
    Q = robot.sample_uniform(1500, rng)
    f = Fastron(gamma=30.0, beta=100.0, features=FKFeatures(robot)).fit(Q, gt.labels(Q))
    pf = ProbabilisticFastron(f).fit(Q, gt.labels(Q))
    M = pf.n_support_
    covs = np.tile(np.diag([4e-4, 4e-4]), (M, 1, 1))
    Qt = robot.sample_uniform(300, rng)
    p_closed = pf.set_support_distribution(pf.support_, covs, method="closed").collision_probability(Qt)
    p_ut = pf.set_support_distribution(pf.support_, covs, method="ut").collision_probability(Qt)
    assert np.max(np.abs(p_closed - p_ut)) < 0.1


def test_bad_input(separable, planar2):
    X, y, f = separable
    with pytest.raises(InputError, match="link"):
        ProbabilisticFastron(f, link="tanh")
    with pytest.raises(InputError, match="model"):
        ProbabilisticFastron(Fastron())
    with pytest.raises(InputError, match="not fitted"):
        ProbabilisticFastron(f).collision_probability(X[:2])
    pf = ProbabilisticFastron(f)
    with pytest.raises(InputError, match="targets"):
        pf.fit(X, np.full(len(X), 2.0))
    with pytest.raises(InputError, match="targets"):
        pf.fit(X, y[:-1])
    with pytest.raises(InputError, match="sample_weight"):
        pf.fit(X, y, sample_weight=-np.ones(len(X)))
    pf.fit(X, y)
    M = pf.n_support_
    with pytest.raises(InputError, match="means"):
        pf.set_support_distribution(np.zeros((M + 1, 2)), np.zeros((M + 1, 2, 2)))
    with pytest.raises(InputError, match="covs"):
        pf.set_support_distribution(pf.support_, np.zeros((M, 3, 3)))
    with pytest.raises(InputError, match="covs"):
        pf.set_support_distribution(pf.support_, -np.tile(np.eye(2), (M, 1, 1)))
    with pytest.raises(InputError, match="method"):
        pf.set_support_distribution(pf.support_, np.zeros((M, 2, 2)), method="magic")
    with pytest.raises(InputError, match="Q"):
        pf.collision_probability(np.array([[np.nan, 0.0]]))


def test_mc_labels(planar2):
    scene, robot, gt = planar2
    rng = np.random.default_rng(7)
    Q = robot.sample_uniform(400, rng)
    y = gt.labels(Q)
    # no uncertainty: the frequencies are the hard labels
    M = 50
    f0 = support_point_frequencies(gt, Q[:M], np.zeros((M, 2, 2)), 5, rng)
    np.testing.assert_array_equal(majority_labels(f0), y[:M])
    pd0 = PoseDistribution(scene.obstacles, [o.pose0 for o in scene.obstacles],
                           {"rectangle": (np.r_[scene.obstacles[0].pose0[:3, 3], 0.0], np.zeros((4, 4)))})
    np.testing.assert_array_equal(collision_frequencies(gt, Q, pd0.sample(3, rng)), (y == 1).astype(float))
    # with position uncertainty, configurations near the obstacle get fractional frequencies
    pd = PoseDistribution(scene.obstacles, [o.pose0 for o in scene.obstacles],
                          {"rectangle": (np.r_[scene.obstacles[0].pose0[:3, 3], 0.0],
                                         np.diag([0.05 ** 2, 0.05 ** 2, 0.0, 0.0]))})
    fr = collision_frequencies(gt, Q, pd.sample(40, rng))
    assert np.any((fr > 0) & (fr < 1))
    assert np.all((fr >= 0) & (fr <= 1))
    np.testing.assert_allclose(gt.poses[0], scene.obstacles[0].pose0)      # restored
    S = sample_support_points(robot, Q[:5], np.tile(np.eye(2), (5, 1, 1)), 100, rng)
    assert np.all((S >= robot.lower) & (S <= robot.upper))


def test_ompl_checker_thresholds_probability(separable):
    """The adapters' checker rejects a state above p_max and accepts it below, unchanged."""
    X, y, f = separable
    t = 1.0 / (1.0 + np.exp(-4.0 * X[:, 0]))
    pf = ProbabilisticFastron(f).fit(X, t)
    q = np.array([-0.15, 0.0])
    p = float(pf.collision_probability(q[None])[0])
    assert 0.05 < p < 0.5

    class Box:   # a 2-joint stand-in robot for make_space: limits [-1, 1]
        nq = 2
        lower = -np.ones(2)
        upper = np.ones(2)
        joint_names = ["j1", "j2"]

    space = make_space(Box())
    si = ob.SpaceInformation(space)
    for p_max, valid in ((p / 2, False), (min(1.0, p * 1.5), True)):
        chk = ProbabilisticValidityChecker(si, pf, p_max=p_max)
        assert chk.isValid(array_to_state(space, q)) is valid
        assert abs(chk.probability(array_to_state(space, q)) - p) < 1e-12


def test_make_probability_model_kinds(planar2):
    from fastron_ompl.models.per_link import PerLinkFastron
    from fastron_ompl.probabilistic.gp import SignedDistanceGP
    from fastron_ompl.probabilistic.laplace import make_probability_model
    scene, robot, gt = planar2
    rng = np.random.default_rng(9)
    Q = robot.sample_uniform(1500, rng)
    f = Fastron(gamma=30.0, beta=100.0, features=FKFeatures(robot)).fit(Q, gt.labels(Q))
    assert make_probability_model("fastron", f, robot, gt, rng) is f
    pf = make_probability_model("probabilistic", f, robot, gt, rng, n_fit=800)
    gp = make_probability_model("gp", f, robot, gt, rng, n_fit=400)
    assert isinstance(pf, ProbabilisticFastron) and isinstance(gp, SignedDistanceGP)
    Qt = robot.sample_uniform(500, rng)
    y = gt.collides(Qt)
    for m in (pf, gp):
        p = m.collision_probability(Qt)
        assert np.all((p >= 0) & (p <= 1)) and np.mean((p > 0.5) == y) > 0.97
    with pytest.raises(InputError, match="model"):
        make_probability_model("svm", f, robot, gt, rng)
    with pytest.raises(InputError, match="per_link"):
        make_probability_model("probabilistic", PerLinkFastron(robot), robot, gt, rng)
