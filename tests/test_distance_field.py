"""Tracked distance fields (the real-time loop's workspace model): exact signed distances, the
rigid shift with the obstacle's pose, conservatism against coal, probabilities against a
Monte-Carlo reference under pose covariance, bad input."""
import coal
import numpy as np
import pytest

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import GroundTruthChecker, coal_shape
from fastron_ompl.geometry.transforms import make_pose
from fastron_ompl.probabilistic.distance_field import (
    EXCEEDS_SLACK,
    Instance,
    PosedDistanceModel,
    TrackedDistanceModel,
    shape_sdf,
)
from fastron_ompl.world.motion import Motion
from fastron_ompl.world.scene import Obstacle, load_scene, scenes_dir

SHAPES = [("box", {"size": np.array([0.3, 0.1, 0.2])}), ("sphere", {"radius": 0.12}),
          ("cylinder", {"radius": 0.08, "length": 0.3}), ("capsule", {"radius": 0.05, "length": 0.25})]


@pytest.mark.parametrize("shape,dims", SHAPES)
def test_signed_distance_matches_coal(shape, dims):
    rng = np.random.default_rng(1)
    X = rng.uniform(-0.4, 0.4, (300, 3))
    d = shape_sdf(shape, dims, X)
    geom, probe = coal_shape(shape, dims), coal.Sphere(1e-9)
    ref = []
    for x in X:
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        tf = coal.Transform3s()
        tf.setTranslation(x)
        ref.append(coal.distance(geom, coal.Transform3s(), probe, tf, req, res))
    ref = np.array(ref)
    out = ref > 1e-6
    assert out.sum() > 100 and np.allclose(d[out], ref[out], atol=1e-6)
    assert np.all(d[~out] <= 1e-6)                     # inside: negative


@pytest.fixture(scope="module")
def moving():
    scene = load_scene(scenes_dir() / "panda_moving.yaml")
    robot = scene.build_robot()
    return scene, robot, TrackedDistanceModel(robot, scene.obstacles)


def test_known_poses_are_conservative_against_coal(moving):
    scene, robot, field = moving
    Q = robot.sample_uniform(3000, np.random.default_rng(0))
    for t in (1.0, 3.0):
        poses = scene.obstacle_poses(t)
        p = field.exact_at(poses, t).collision_probability(Q)
        assert set(np.unique(p)) <= {0.0, 1.0}          # known poses: a 0/1 answer
        y = GroundTruthChecker(robot, scene.obstacles, poses=poses).collides(Q)
        assert y.mean() > 0.1
        assert not np.any(y & (p < 0.5))               # never calls a collision free
        assert np.mean(y == (p > 0.5)) >= 0.985        # the cover's and the grid's slack


class _At(Motion):
    """A fixed pose reported as moving (so the obstacle gets its own table)."""

    kind = "linear"

    def __init__(self, T):
        self.T = T

    def pose(self, t):
        return self.T


class _Fixed(_At):
    kind = "static"


def test_the_shift_is_exact_for_a_translating_and_rotating_box(moving):
    """The table learned in the box's own frame, posed at a new pose, answers what a table built
    for the box at that pose answers (the report's shift with J = I)."""
    scene, robot, _ = moving
    dims = {"size": np.array([0.25, 0.12, 0.18])}
    T0 = make_pose([0.45, 0.0, 0.5], [0.0, 0.0, 0.0])
    T1 = make_pose([0.35, 0.2, 0.6], [0.3, -0.2, 0.9])           # translated and rotated
    box = Obstacle("box", "box", dims, T0, _At(T0))
    field = TrackedDistanceModel(robot, [box])
    static = Obstacle("box", "box", dims, T1, _Fixed(T1))
    rebuilt = TrackedDistanceModel(robot, [static])
    Q = robot.sample_uniform(4000, np.random.default_rng(2))
    a = field.at([Instance(0, T1, None)]).collision_probability(Q) > 0.5
    b = rebuilt.at([]).collision_probability(Q) > 0.5
    assert a.mean() > 0.05 and np.mean(a == b) >= 0.99


def _ece(p, y, bins=10):
    idx = np.minimum((p * bins).astype(int), bins - 1)
    return sum(np.sum(idx == b) / len(p) * abs(p[idx == b].mean() - y[idx == b].mean())
               for b in range(bins) if np.any(idx == b))


@pytest.mark.slow
def test_probabilities_under_pose_covariance_match_the_monte_carlo_oracle(moving):
    """Closed-form probabilities (eqs. i-iii) against the Monte-Carlo oracle: obstacle poses sampled
    from the same covariance, every ball checked exactly (ExactBallChecker, no tables): an upper
    bound, and a close one."""
    from fastron_ompl.geometry.exact_balls import ExactBallChecker
    from fastron_ompl.probabilistic.oracle import MonteCarloOracle

    scene, robot, field = moving
    rng = np.random.default_rng(3)
    poses = scene.obstacle_poses(2.0)
    cov = np.diag([0.02 ** 2, 0.015 ** 2, 0.01 ** 2, 0.08 ** 2])       # x, y, z, yaw
    cov[0, 1] = cov[1, 0] = 0.5 * 0.02 * 0.015
    six = np.zeros((6, 6))                                           # position, rotation vector
    six[:3, :3], six[5, 5] = cov[:3, :3], cov[3, 3]
    Q = robot.sample_uniform(1000, rng)
    p = field.at([Instance(k, poses[k], cov) for k in field.moving]).collision_probability(Q)
    oracle = MonteCarloOracle(ExactBallChecker(robot, scene.obstacles, poses=poses,
                                               cover=(field.ball_joints, field.ball_offsets, field.ball_radii)),
                              n_samples=600, rng=rng)
    mc = oracle.set_pose_distributions(poses, [six if k in field.moving else None
                                               for k in range(len(poses))]).collision_probability(Q)
    near = ((mc > 0) & (mc < 1)) | ((p > 1e-3) & (p < 1 - 1e-3))
    assert near.sum() >= 100                              # the test is about the uncertain ones
    # an upper bound (eq. ii: the chain over the balls): below the oracle by more than 3 standard
    # errors on almost none (expected 0.3 of ~200 if it held with equality); the largest ball alone
    # falls below on several (measured: 5-6 of ~210 at 2000 samples)
    se = np.sqrt(np.maximum(mc * (1 - mc), 1 / 600) / 600)
    assert np.sum((p < mc - 3 * se)[near]) <= 2
    # ... and not a loose one: measured mean excess 0.045 (the largest ball's: 0.029)
    assert _ece(p, mc) <= 0.03 and np.mean((p - mc)[near]) <= 0.07


def test_horizon_windows_and_the_current_model(moving):
    scene, robot, field = moving
    times = [1.0, 1.5, 2.0]
    ins = [Instance(k, scene.obstacle_poses(t)[k], None, -np.inf if i == 0 else t - 0.25,
                    np.inf if i == len(times) - 1 else t + 0.25)
           for i, t in enumerate(times) for k in field.moving]
    hz = field.at(ins, 1.0)
    Q = robot.sample_uniform(2000, np.random.default_rng(4))
    each = [field.exact_at(scene.obstacle_poses(t)).collision_probability(Q) for t in times]
    assert np.array_equal(hz.collision_probability(Q), np.max(each, axis=0))     # max over the horizon
    assert np.array_equal(hz.probability_at(Q, np.full(len(Q), 1.5)), each[1])  # the window holding 1.5
    assert np.array_equal(hz.current().collision_probability(Q), each[0])
    cov = np.diag([0.02 ** 2, 0.02 ** 2, 0.01 ** 2, 0.05 ** 2])
    soft = field.at([Instance(i.obstacle, i.pose, cov, i.t0, i.t1) for i in ins], 1.0)
    p = soft.collision_probability(Q)
    assert 0.02 < np.mean((p > 1e-3) & (p < 0.999))
    for p_max in (0.01, 0.05, 0.3):                     # the early-exit decision the adapters use
        assert np.array_equal(soft.exceeds(Q, p_max), p > p_max)


def _uncertain_horizon(scene, field, t0=1.0, steps=4, dt=0.25):
    """The moving obstacles over a horizon, with a covariance that grows along it (yaw included)."""
    cov = np.diag([0.02 ** 2, 0.015 ** 2, 0.01 ** 2, 0.06 ** 2])
    return field.at([Instance(k, scene.obstacle_poses(t0 + dt * j)[k], cov * (1 + j),
                              -np.inf if j == 0 else t0 + dt * (j - 0.5), np.inf if j == steps - 1 else t0 + dt * (j + 0.5))
                     for j in range(steps) for k in field.moving], t0)


def _near(robot, model, n, rng):
    """Configurations of which about half have 1e-6 < P < 1 - 1e-6 (a uniform draw, then small
    steps from the uncertain ones): the rows where the decision is not trivial."""
    Q = robot.sample_uniform(4 * n, rng)
    p = model.collision_probability(Q)
    mid = Q[(p > 1e-6) & (p < 1 - 1e-6)]
    steps = mid[rng.integers(0, len(mid), n)] + rng.normal(0.0, 0.05, (n, robot.nq))
    return np.vstack([Q[:n], np.clip(steps, robot.lower, robot.upper)])


def test_exceeds_matches_the_full_answer_at_every_step(moving):
    """``exceeds`` (one compiled call: the largest balls reject, the balls' summed probabilities
    accept, the chain's largest terms decide the rest) against ``collision_probability > p_max``:
    never within where the full answer is above; above where it is within only in the slack band
    below ``p_max``; each of the four steps decides rows."""
    scene, robot, field = moving
    rng = np.random.default_rng(11)
    soft = _uncertain_horizon(scene, field)
    Q = _near(robot, soft, 1500, rng)
    p = soft.collision_probability(Q)
    assert np.mean((p > 1e-3) & (p < 0.999)) > 0.2
    steps = np.zeros(5, int)
    for p_max in (0.0, 1e-4, 0.002, 0.01, 0.05, 0.1, 0.3, 0.6, 0.95, 1.0):
        e, how = soft.exceeds_steps(Q, p_max)
        assert np.array_equal(e, soft.exceeds(Q, p_max))
        assert not np.any(~e & (p > p_max)), p_max                  # never within where the bound is above
        assert not np.any(e & (p <= p_max - EXCEEDS_SLACK)), p_max  # above only in the slack band
        assert np.all(e[how == 1]) and not np.any(e[how == 2]) and not np.any(e[how == 3]) and np.all(e[how == 4])
        steps += np.bincount(how, minlength=5)
        # single rows (the validity checker's calls) decide as the batch does
        for j in rng.choice(len(Q), 20, replace=False):
            assert soft.exceeds(Q[j:j + 1], p_max)[0] == e[j]
    assert np.all(steps[1:] >= 50), steps                          # every step is exercised
    assert steps[0] == len(Q)                                      # p_max = 1: nothing is above
    with pytest.raises(InputError, match="p_max"):
        soft.exceeds(Q[:1], 1.5)
    with pytest.raises(InputError, match="p_max"):
        soft.exceeds(Q[:1], float("nan"))


def test_the_largest_ball_is_a_lower_bound_of_the_union(moving):
    """``largest_ball_probability`` (the evasion's ranking key) never exceeds the union over the
    balls, over the horizon and at given times, and falls strictly below it on some uncertain rows
    (arms touching with more than one ball)."""
    scene, robot, field = moving
    rng = np.random.default_rng(5)
    soft = _uncertain_horizon(scene, field)
    Q = _near(robot, soft, 800, rng)
    times = rng.uniform(0.8, 2.0, len(Q))
    for lo, full in ((soft.largest_ball_probability(Q), soft.collision_probability(Q)),
                     (soft.largest_ball_probability(Q, times), soft.probability_at(Q, times))):
        assert np.all(lo <= full + 1e-12)
        assert np.mean(lo < full - 1e-3) > 0.01
    with pytest.raises(InputError, match="times"):
        soft.largest_ball_probability(Q[:2], [0.0, np.nan])


def test_the_rejection_tests_skip_only_pairs_beyond_the_shell(moving):
    """The spreads that only the rejection tests read (position: the largest-eigenvalue bound; yaw:
    the standard deviation) inflated 3x: more balls reach the distance lookup, none more counts,
    so every probability is the same."""
    scene, robot, field = moving
    soft = _uncertain_horizon(scene, field)
    F = soft._f.copy()
    F[:, 27] *= 3.0
    F[:, 34] *= 3.0
    loose = PosedDistanceModel(field, soft._int, F, soft._n_groups, soft.t)
    Q = _near(robot, soft, 1000, np.random.default_rng(12))
    assert np.array_equal(soft.collision_probability(Q), loose.collision_probability(Q))
    assert np.array_equal(soft.exceeds(Q, 0.05), loose.exceeds(Q, 0.05))


def test_bad_input_names_the_field(moving):
    scene, robot, field = moving
    k = field.moving[0]
    with pytest.raises(InputError, match="pose"):
        field.at([Instance(k, np.eye(3), None)])
    with pytest.raises(InputError, match="cov"):
        field.at([Instance(k, np.eye(4), np.full((4, 4), np.nan))])
    with pytest.raises(InputError, match="not a moving obstacle"):
        field.at([Instance(0, np.eye(4), None)])                 # the table is static
    m = field.exact_at(scene.obstacle_poses(1.0))
    with pytest.raises(InputError, match="Q"):
        m.collision_probability(np.full((1, robot.nq), np.nan))
    with pytest.raises(InputError, match="Q"):
        m.collision_probability(np.zeros((2, robot.nq - 1)))
    with pytest.raises(InputError, match="times"):
        m.probability_at(np.zeros((1, robot.nq)), [np.nan])
    with pytest.raises(InputError, match="shape"):
        TrackedDistanceModel(robot, [Obstacle("x", "cone", {}, np.eye(4), _At(np.eye(4)))])
    with pytest.raises(InputError, match="margin"):
        TrackedDistanceModel(robot, scene.obstacles, margin=-1.0)
