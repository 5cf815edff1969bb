import numpy as np
import pytest

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.world.scene import load_scene, scenes_dir


@pytest.mark.slow
def test_coal_and_fcl_agree_on_2000_panda_configurations(panda):
    scene, robot, coal_checker = panda
    fcl_checker = GroundTruthChecker.from_scene(scene, robot, backend="fcl")
    Q = robot.sample_uniform(2000, np.random.default_rng(7))
    a, b = coal_checker.labels(Q), fcl_checker.labels(Q)
    assert 0.2 < (a == 1).mean() < 0.8
    assert np.array_equal(a, b), f"{np.sum(a != b)} disagreements"


def test_backends_agree_planar_and_pairs(planar4, rng):
    scene, robot, coal_checker = planar4
    fcl_checker = GroundTruthChecker.from_scene(scene, robot, backend="fcl")
    Q = robot.sample_uniform(300, rng)
    assert np.array_equal(coal_checker.pair_collisions(Q), fcl_checker.pair_collisions(Q))


def test_signed_distance_sign_matches_labels(planar2, rng):
    scene, robot, checker = planar2
    Q = robot.sample_uniform(400, rng)
    labels = checker.labels(Q)
    info = checker.distances(Q)
    assert np.all((info.distance <= 1e-9) == (labels == 1))
    free = info.distance > 0
    gap = np.linalg.norm(info.robot_point - info.obstacle_point, axis=1)
    np.testing.assert_allclose(gap[free], info.distance[free], atol=1e-6)


def test_contacts_have_positive_depth(panda, rng):
    scene, robot, checker = panda
    Q = robot.sample_uniform(200, rng)
    hit = Q[checker.labels(Q) == 1][:10]
    for backend in ("coal", "fcl"):
        c = checker if backend == "coal" else GroundTruthChecker.from_scene(scene, robot, backend="fcl")
        for q in hit:
            contacts = c.contacts(q)
            assert contacts and all(k.depth > 0 for k in contacts)
    # a free configuration has none, and the request flags are restored afterwards
    q_free = Q[checker.labels(Q) == -1][0]
    assert checker.contacts(q_free) == []
    assert checker.labels(hit).tolist() == [1] * len(hit)


def test_moving_an_obstacle_changes_labels(planar2):
    scene, robot, checker = planar2
    c = GroundTruthChecker.from_scene(scene, robot)
    q = np.array([0.6, 0.0])  # link 1 points into the rectangle
    assert c.labels(q)[0] == 1
    T = scene.obstacles[0].pose0.copy()
    T[:3, 3] += [0.0, 2.0, 0.0]
    c.set_poses([T])
    assert c.labels(q)[0] == -1


def test_per_joint_labels_or_to_labels(panda, rng):
    scene, robot, checker = panda
    Q = robot.sample_uniform(300, rng)
    per = checker.joint_collisions(Q, range(robot.njoints))
    assert np.array_equal(per.any(axis=1), checker.labels(Q) == 1)


def test_broad_phase_never_drops_a_touching_pair(panda, rng):
    scene, robot, checker = panda
    Q = robot.sample_uniform(300, rng)
    cand = checker.candidate_pairs(Q)
    fcl_pairs = GroundTruthChecker.from_scene(scene, robot, backend="fcl").pair_collisions(Q)
    assert not np.any(fcl_pairs & ~cand)
    assert cand.mean() < 0.2  # and it does prune
    assert np.array_equal(checker.pair_collisions(Q), fcl_pairs)


def test_safety_margin_labels_near_misses_as_collisions(planar2, rng):
    scene, robot, checker = planar2
    Q = robot.sample_uniform(600, rng)
    d = checker.distances(Q).distance
    grown = checker.with_margin(0.02)
    assert np.array_equal(grown.labels(Q) == 1, d < 0.02)
    assert np.array_equal(grown.pair_collisions(Q).any(axis=(1, 2)), d < 0.02)
    with pytest.raises(InputError, match="margin"):
        GroundTruthChecker.from_scene(scene, robot, backend="fcl").with_margin(0.01)


def test_labels_do_not_depend_on_the_configuration_checked_before():
    """pinocchio's collision requests warm-start coal's GJK from the previous call; with coal 3.0.3
    that called link 4 free, 1.8 cm inside the block, when checked right after ``before``."""
    scene = load_scene(scenes_dir() / "planar_4dof_moving.yaml")
    robot = scene.build_robot()
    checker = GroundTruthChecker.from_scene(scene, robot)
    before = [-1.7236464812639785, -1.8858979381658139, 1.5602880240183072, -1.6956320849218172]
    q = [-2.543724437983164, 0.4846237873132817, 0.14685949002946996, 0.23285465664472715]
    link4 = [k for k, p in enumerate(robot.primitives) if p.link == "link4"]
    block = [o.name for o in scene.obstacles].index("block")
    assert checker.pair_collisions([before, q])[1, link4, block].all()
    assert checker.pair_collisions([q])[0, link4, block].all()
    assert checker.collides([before, q])[1]
