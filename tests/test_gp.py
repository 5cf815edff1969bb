"""Signed-distance GP (report section 1 ii) against the real coal checker on planar_2dof."""
import numpy as np
import pytest
from scipy.special import ndtr

from fastron_ompl.errors import InputError
from fastron_ompl.models.features import JointFeatures
from fastron_ompl.probabilistic.gp import SignedDistanceGP, farthest_points
from fastron_ompl.probabilistic.mc_labels import PoseDistribution, distances_under_poses


@pytest.fixture(scope="module")
def gp_planar(planar2):
    scene, robot, gt = planar2
    rng = np.random.default_rng(0)
    Q = robot.sample_uniform(1500, rng)
    d = gt.distances(Q).distance
    gp = SignedDistanceGP(JointFeatures(robot), rng=np.random.default_rng(1), max_active=1500,
                          n_inducing=250).fit(Q, d)
    return scene, robot, gt, gp


def test_probability_rises_into_obstacle(gp_planar):
    scene, robot, gt, gp = gp_planar
    # q1 = 0.2: along q2 the true signed distance falls from +0.12 to -0.09 (into the rectangle)
    Q = np.column_stack([np.full(40, 0.2), np.linspace(-1.2, 0.2, 40)])
    d = gt.distances(Q).distance
    assert np.all(np.diff(d) <= 1e-9) and d[0] > 0.1 and d[-1] < -0.08
    p = gp.collision_probability(Q)
    assert p[0] < 0.01 and p[-1] > 0.99
    assert np.all(np.diff(p) >= -1e-6), np.round(p, 4)


def test_accuracy_and_protocol(gp_planar):
    scene, robot, gt, gp = gp_planar
    Qt = robot.sample_uniform(2000, np.random.default_rng(2))
    d = gt.distances(Qt).distance
    mu, var = gp.predict(Qt)
    assert np.sqrt(np.mean((mu - d) ** 2)) < 0.02
    assert np.mean((mu < 0) == (d < 0)) > 0.98
    p = gp.collision_probability(Qt)
    np.testing.assert_allclose(p, ndtr(-mu / np.sqrt(var + gp.noise_std_ ** 2)))
    np.testing.assert_allclose(gp.predict_proba(Qt).sum(1), 1.0)
    np.testing.assert_allclose(gp.clearance(Qt), mu)


def test_active_set_stays_bounded(planar2):
    scene, robot, gt = planar2
    rng = np.random.default_rng(3)
    gp = SignedDistanceGP(JointFeatures(robot), rng=np.random.default_rng(4), max_active=300, n_inducing=50)
    Q = robot.sample_uniform(200, rng)
    gp.fit(Q, gt.distances(Q).distance)
    hyper = (gp.lengthscale_, gp.signal_std_, gp.noise_std_)
    for _ in range(3):
        Q = robot.sample_uniform(200, rng)
        gp.update(Q, gt.distances(Q).distance)
        assert len(gp.X_) <= 300 and len(gp.Z_) <= 50
    np.testing.assert_allclose(gp.X_[-200:], JointFeatures(robot)(Q))     # the newest are kept
    assert (gp.lengthscale_, gp.signal_std_, gp.noise_std_) == hyper


def test_pose_noise_widens_the_probability(planar2):
    """Trained on distances under sampled obstacle poses, the GP's noise term carries the pose scatter."""
    scene, robot, gt = planar2
    rng = np.random.default_rng(5)
    pose = scene.obstacles[0].pose0
    pd = PoseDistribution(scene.obstacles, [pose], {"rectangle": (np.r_[pose[:3, 3], 0.0],
                                                                  np.diag([0.04 ** 2, 0.04 ** 2, 0, 0]))})
    Q = robot.sample_uniform(1500, rng)
    d = distances_under_poses(gt, Q, pd.sample(50, rng), rng)
    gp = SignedDistanceGP(JointFeatures(robot), rng=np.random.default_rng(6), n_inducing=250).fit(Q, d)
    assert 0.015 < gp.noise_std_ < 0.08
    Q = np.column_stack([np.full(40, 0.2), np.linspace(-1.2, 0.2, 40)])
    p = gp.collision_probability(Q)
    assert np.sum((p > 0.05) & (p < 0.95)) >= 5          # a band, not a step


def test_farthest_points_and_bad_input(planar2):
    scene, robot, gt = planar2
    X = np.random.default_rng(7).uniform(size=(100, 2))
    idx = farthest_points(X, 10, np.random.default_rng(8))
    assert len(set(idx.tolist())) == 10
    with pytest.raises(InputError, match="rng"):
        SignedDistanceGP(JointFeatures(robot), rng=0)
    gp = SignedDistanceGP(JointFeatures(robot), rng=np.random.default_rng(9))
    with pytest.raises(InputError, match="not fitted"):
        gp.collision_probability(np.zeros((1, 2)))
    with pytest.raises(InputError, match="d:"):
        gp.fit(np.zeros((5, 2)), np.zeros(4))
    with pytest.raises(InputError, match="d:"):
        gp.fit(np.zeros((2, 2)), np.array([0.0, np.nan]))
    with pytest.raises(InputError, match="lengthscale"):
        SignedDistanceGP(JointFeatures(robot), rng=np.random.default_rng(9), lengthscale=-1.0)
