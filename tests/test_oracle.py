"""MonteCarloOracle: converges to exact probabilities (seeded, statistical bounds), agrees with the
checker sample by sample, handles static obstacles, the base and clouds; calibration scores."""
import numpy as np
import pytest
from scipy.stats import ncx2, norm

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.exact_balls import ExactBallChecker
from fastron_ompl.probabilistic.calibration import brier, ece, reliability
from fastron_ompl.probabilistic.oracle import MonteCarloOracle
from fastron_ompl.world.motion import parse_motion
from fastron_ompl.world.scene import Obstacle

BALL = ([2], [[0.0, 0.0, 0.0]], [0.05])    # one ball on the planar arm's elbow (joint 2 origin)


def obstacle(shape, dims, pose, name="o"):
    return Obstacle(name=name, shape=shape, dims=dims, pose0=pose, motion=parse_motion(None, pose, name, 0))


def translation(x):
    T = np.eye(4)
    T[:3, 3] = x
    return T


def test_sphere_with_gaussian_position_converges_to_the_noncentral_chi_square(planar2):
    """Ball (centre c(q), radius r) vs sphere (radius a) at N(mu, s^2 I): collision iff |X - c| <= a + r + m,
    so P = ncx2(df 3, nc |mu - c|^2 / s^2).cdf(((a + r + m) / s)^2)."""
    _, robot, _ = planar2
    a, s, margin = 0.1, 0.06, 0.01
    mu = np.array([0.5 * np.cos(0.5), 0.5 * np.sin(0.5), 0.0])     # on the elbow's circle, at q1 = 0.5
    checker = ExactBallChecker(robot, [obstacle("sphere", {"radius": a}, translation(mu))], cover=BALL,
                               margin=margin)
    S = 20000
    oracle = MonteCarloOracle(checker, n_samples=S, rng=np.random.default_rng(42))
    oracle.set_pose_distributions([translation(mu)], [s ** 2 * np.eye(3)])
    Q = np.column_stack([np.linspace(-0.5, 1.5, 15), np.zeros(15)])
    c = robot.points(Q, *BALL[:2])[:, 0]
    exact = ncx2(3, ((mu - c) ** 2).sum(1) / s ** 2).cdf(((a + 0.05 + margin) / s) ** 2)
    p = oracle.collision_probability(Q)
    assert exact.min() < 0.02 and exact.max() > 0.9        # the sweep crosses the whole range
    se = np.sqrt(exact * (1 - exact) / S)
    assert np.all(np.abs(p - exact) <= 5 * se + 1e-12)
    assert oracle.n_checks == len(Q) * S


def test_half_space_with_position_and_yaw_uncertainty_converges_to_phi(planar2):
    """A wide slab below the ball, its height N(z0, s^2) and a yaw uncertainty (6x6 covariance) that does not
    move its top face: P = Phi((z_top - (z_c - r - m)) / s)."""
    _, robot, _ = planar2
    s, half, margin = 0.03, 0.05, 0.005
    slab = obstacle("box", {"size": [40.0, 40.0, 2 * half]}, translation([0, 0, -0.1]))
    checker = ExactBallChecker(robot, [slab], cover=BALL, margin=margin)
    C = np.zeros((6, 6))
    C[2, 2], C[5, 5] = s ** 2, 0.3 ** 2
    S = 20000
    oracle = MonteCarloOracle(checker, n_samples=S, rng=np.random.default_rng(7))
    Q = np.zeros((5, 2))
    zc = 0.0                                              # the elbow stays at z = 0
    for z0 in (-0.2, -0.13, -0.1, -0.08, -0.02):
        oracle.set_pose_distributions([translation([0, 0, z0])], [C])
        exact = norm.cdf((z0 + half - (zc - 0.05 - margin)) / s)
        p = oracle.collision_probability(Q)
        assert np.all(p == p[0])                          # common random numbers: the same draws for every q
        assert abs(p[0] - exact) <= 5 * np.sqrt(exact * (1 - exact) / S) + 1e-12
    assert not np.allclose(oracle.poses_[:, 0, :3, :3], np.eye(3))    # the yaw was sampled


def test_oracle_equals_the_checker_sample_by_sample_with_static_obstacles_and_base(panda, rng):
    """Counts equal looping ExactBallChecker.collides over the samples (a moving box, a fixed one, a cloud)."""
    scene, robot, _ = panda
    obs = [obstacle("box", {"size": [0.3, 0.3, 0.3]}, translation([0.5, 0.0, 0.4]), "moving"),
           obstacle("cylinder", {"radius": 0.1, "length": 0.4}, translation([0.0, 0.5, 0.4]), "fixed"),
           obstacle("points", {"points": rng.uniform(-0.1, 0.1, (500, 3)), "radius": 0.01},
                    translation([-0.4, 0.0, 0.5]), "cloud")]
    checker = ExactBallChecker(robot, obs)
    oracle = MonteCarloOracle(checker, n_samples=40, rng=np.random.default_rng(1))
    C6 = np.diag([0.05, 0.05, 0.05, 0.3, 0.3, 0.3]) ** 2
    means = [o.pose0 for o in obs]
    oracle.set_pose_distributions(means, [C6, None, None])
    assert oracle.moving_.tolist() == [True, False, False]
    Q = robot.sample_uniform(300, rng)
    loop = np.zeros(len(Q))
    saved = list(checker.poses)
    for P in oracle.poses_:
        checker.set_poses(list(P))
        loop += checker.collides(Q)
    checker.set_poses(saved)
    p = oracle.collision_probability(Q)
    np.testing.assert_array_equal(p, loop / 40)
    assert ((p > 0) & (p < 1)).any() and (p == 1).any() and (p == 0).any()
    # a moving obstacle that sometimes covers the fixed base: those samples collide for every q
    base = [obstacle("sphere", {"radius": 0.05}, translation([0.2, 0.0, 0.05]), "near_base")]
    ob = MonteCarloOracle(ExactBallChecker(robot, base), n_samples=400, rng=np.random.default_rng(2))
    ob.set_pose_distributions([translation([0.2, 0.0, 0.05])], [0.1 ** 2 * np.eye(3)])
    assert 0 < ob._n_base < 400
    assert ob.collision_probability(Q).min() >= ob._n_base / 400
    with pytest.raises(InputError, match="point cloud"):
        oracle.set_pose_distributions(means, [None, None, 0.01 * np.eye(3)])


def test_oracle_bad_input(planar2):
    _, robot, _ = planar2
    checker = ExactBallChecker(robot, [obstacle("sphere", {"radius": 0.1}, translation([0.5, 0.2, 0.0]))])
    with pytest.raises(InputError, match="n_samples"):
        MonteCarloOracle(checker, n_samples=0)
    with pytest.raises(InputError, match="rng"):
        MonteCarloOracle(checker, rng="seed")
    oracle = MonteCarloOracle(checker, n_samples=10, rng=0)
    with pytest.raises(InputError, match="means"):
        oracle.set_pose_distributions([np.eye(3)], [None])
    with pytest.raises(InputError, match=r"covs\[0\]"):
        oracle.set_pose_distributions([np.eye(4)], [np.eye(4)])
    with pytest.raises(InputError, match=r"covs\[0\]: not positive"):
        oracle.set_pose_distributions([np.eye(4)], [-np.eye(3)])
    with pytest.raises(InputError, match="covs"):
        oracle.set_pose_distributions([np.eye(4)], [None, None])
    with pytest.raises(InputError, match="poses"):
        oracle.set_pose_samples(np.zeros((3, 1, 4, 4)))
    with pytest.raises(InputError, match=r"Q\[0\]: non-finite"):
        oracle.collision_probability([[np.nan, 0.0]])
    with pytest.raises(InputError, match="Q"):
        oracle.collision_probability(np.zeros((1, 3)))
    # before any distribution: the checker's own poses, p in {0, 1}
    Q = robot.sample_uniform(50, np.random.default_rng(0))
    np.testing.assert_array_equal(MonteCarloOracle(checker).collision_probability(Q), checker.collides(Q))


def test_calibration_scores():
    p = np.array([0.05, 0.15, 0.95, 0.9, 0.5])
    f = np.array([0.0, 0.2, 1.0, 1.0, 0.5])
    rows = reliability(p, f, bins=10)
    assert len(rows) == 10 and sum(r[2] for r in rows) == 5
    # bins: 0.05 -> [0, .1), 0.15 -> [.1, .2), 0.5 -> [.5, .6), 0.9 and 0.95 -> [.9, 1]
    expected = (0.05 + 0.05 + 0 + 2 * abs(0.925 - 1.0)) / 5
    assert ece(p, f) == pytest.approx(expected)
    assert brier(p, f) == pytest.approx(np.mean((p - f) ** 2 + f * (1 - f)))
    assert ece(f, f) == 0.0
    with pytest.raises(InputError, match="f"):
        ece(p, f[:3])
    with pytest.raises(InputError, match="p"):
        brier(p + 1, f)
