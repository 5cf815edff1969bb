"""ExactBallChecker: the compiled ball test against a numpy closest-point reference and coal, conservative
against coal on the Panda, per-ball / distance answers consistent, point clouds, bad input, planning."""
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.balls import ball_chain
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.geometry.exact_balls import ExactBallChecker
from fastron_ompl.models.workspace import WorkspaceFastron
from fastron_ompl.world.motion import parse_motion
from fastron_ompl.world.scene import Obstacle, scenes_dir

SHAPES = ("box", "sphere", "cylinder", "capsule")


def obstacle(shape, dims, pose, name="o"):
    return Obstacle(name=name, shape=shape, dims=dims, pose0=pose, motion=parse_motion(None, pose, name, 0))


def random_pose(rng, centre=(0.0, 0.0, 0.0), spread=0.3):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    T[:3, 3] = np.asarray(centre) + rng.uniform(-spread, spread, 3)
    return T


def random_dims(shape, rng):
    if shape == "box":
        return {"size": rng.uniform(0.05, 0.5, 3)}
    if shape == "sphere":
        return {"radius": float(rng.uniform(0.03, 0.25))}
    return {"radius": float(rng.uniform(0.03, 0.2)), "length": float(rng.uniform(0.05, 0.5))}


def reference_distance(shape, dims, T, X):
    """Signed distance of world points X (M, 3) to the solid, by closest points (numpy, no shortcuts)."""
    L = (X - T[:3, 3]) @ T[:3, :3]
    if shape == "sphere":
        return np.linalg.norm(L, axis=1) - dims["radius"]
    if shape == "box":
        h = 0.5 * np.asarray(dims["size"])
        closest = np.clip(L, -h, h)
        outside = np.linalg.norm(L - closest, axis=1)
        inside = np.all(np.abs(L) <= h, axis=1)
        depth = np.min(h - np.abs(L), axis=1)
        return np.where(inside, -depth, outside)
    r, h = dims["radius"], 0.5 * dims["length"]
    if shape == "capsule":
        seg = np.stack([np.zeros(len(L)), np.zeros(len(L)), np.clip(L[:, 2], -h, h)], axis=1)
        return np.linalg.norm(L - seg, axis=1) - r
    rho = np.linalg.norm(L[:, :2], axis=1)     # cylinder
    closest_rho, closest_z = np.minimum(rho, r), np.clip(L[:, 2], -h, h)
    outside = np.hypot(rho - closest_rho, L[:, 2] - closest_z)
    inside = (rho <= r) & (np.abs(L[:, 2]) <= h)
    return np.where(inside, -np.minimum(r - rho, h - np.abs(L[:, 2])), outside)


@pytest.fixture(scope="module")
def panda_exact(panda):
    scene, robot, gt = panda
    return ExactBallChecker.from_scene(scene, robot)


@pytest.mark.parametrize("shape", SHAPES)
def test_ball_test_matches_the_closest_point_reference_and_coal(panda, shape, rng):
    """Random dims, rotated poses, margins: the compiled test (1) equals the numpy reference, and the
    coal ball labels agree away from the boundary (coal's own tolerance)."""
    _, robot, _ = panda
    for trial in range(4):
        obs = [obstacle(shape, random_dims(shape, rng), random_pose(rng), f"o{k}") for k in range(3)]
        P = rng.uniform(-0.45, 0.45, size=(300, 5, 3))
        radii = rng.uniform(0.01, 0.1, 5)
        d = np.min([reference_distance(o.shape, o.dims, o.pose0, P.reshape(-1, 3)).reshape(300, 5) for o in obs],
                   axis=0) - radii
        for margin in (0.0, 0.013, 0.05):
            ex = ExactBallChecker(robot, obs, margin=margin)
            got = ex.ball_collisions(P, radii)
            clear = np.abs(d - margin) > 1e-9
            assert np.array_equal(got[clear], (d <= margin)[clear])
            assert 0.02 < got.mean() < 0.98          # both answers well represented
            if margin == 0.0 or trial == 0:
                coal = GroundTruthChecker(robot, obs, margin=margin).ball_collisions(P, radii)
                far = np.abs(d - margin) > 1e-4
                assert np.array_equal(got[far], coal[far])


def test_fused_fk_check_matches_the_reference_on_rotated_obstacles(panda, rng):
    """collides / ball_hits / min_distance from configurations equal the reference on the ball centres."""
    _, robot, _ = panda
    centres = [(0.55, 0.0, 0.5), (0.0, 0.55, 0.5), (-0.55, 0.0, 0.6), (0.0, -0.55, 0.3)]
    obs = [obstacle(s, {k: 0.5 * np.asarray(v) for k, v in random_dims(s, rng).items()},
                    random_pose(rng, centre=c, spread=0.1), s) for s, c in zip(SHAPES, centres)]
    joints, offsets, radii = ball_chain(robot, 0.02)
    Q = robot.sample_uniform(400, rng)
    P = robot.points(Q, joints, offsets)
    d = np.min([reference_distance(o.shape, o.dims, o.pose0, P.reshape(-1, 3)).reshape(P.shape[:2]) for o in obs],
               axis=0) - radii
    for margin in (0.0, 0.02):
        ex = ExactBallChecker(robot, obs, margin=margin)
        B = ex.ball_hits(Q)
        clear = np.abs(d - margin) > 1e-9
        assert np.array_equal(B[clear], (d <= margin)[clear])
        assert np.array_equal(ex.collides(Q), B.any(axis=1))
        np.testing.assert_allclose(ex.min_distance(Q), d.min(axis=1), atol=1e-9)
        assert np.array_equal(ex.clearance(Q) <= 0, ex.collides(Q))
        assert np.array_equal(ex.labels(Q), np.where(ex.collides(Q), 1, -1))
        assert np.array_equal(ex.collision_probability(Q), ex.collides(Q).astype(float))
    assert 0.1 < ex.collides(Q).mean() < 0.9 and 0.001 < B.mean() < 0.1


@pytest.mark.slow
def test_conservative_against_coal_on_5000_panda_configurations(panda, panda_exact):
    """No configuration coal calls colliding is called free; false alarms stay within the cover's tolerance."""
    _, robot, gt = panda
    Q = robot.sample_uniform(5000, np.random.default_rng(7))
    y = gt.collides(Q)
    p = panda_exact.collides(Q)
    assert not (y & ~p).any()
    assert y.mean() > 0.3 and np.mean(p == y) > 0.99
    # a false alarm is a configuration coal finds within the cover's tolerance of an obstacle
    fa = np.flatnonzero(p & ~y)
    assert panda_exact.cover_tolerance_ < 0.005
    assert np.all(gt.distances(Q[fa]).distance <= panda_exact.cover_tolerance_ + 1e-6)
    # the same with a margin: coal's margin labels are covered as well
    ex2, gt2 = panda_exact.with_margin(0.02), gt.with_margin(0.02)
    assert not (gt2.collides(Q[:1000]) & ~ex2.collides(Q[:1000])).any()


def test_ball_labels_agree_with_coal_and_train_the_workspace_model(panda, panda_exact):
    """ball_collisions answers GroundTruthChecker.ball_collisions's question: per-ball labels of the
    workspace model's cover agree, so it can be labels_from_checker's source (base status included)."""
    _, robot, gt = panda
    m = WorkspaceFastron(robot)
    Q = robot.sample_uniform(300, np.random.default_rng(3))
    for margin in (0.0, 0.02):
        a = m.labels_from_checker(panda_exact.with_margin(margin), Q)
        b = m.labels_from_checker(gt.with_margin(margin), Q)
        assert np.mean(a == b) > 0.9999 and (a > 0).mean() > 0.01
        assert m.base_collides_ is False
    n0 = panda_exact.n_checks
    panda_exact.ball_collisions(robot.points(Q, m.ball_joints, m.ball_offsets), m.ball_radii)
    assert panda_exact.n_checks == n0 + len(Q)


def test_fixed_base_collision_makes_every_configuration_collide(panda):
    _, robot, _ = panda
    obs = [obstacle("sphere", {"radius": 0.05}, np.eye(4) @ np.diag([1, 1, 1, 1.0]), "at_base")]
    ex = ExactBallChecker(robot, obs)
    gt = GroundTruthChecker(robot, obs)
    Q = robot.sample_uniform(50, np.random.default_rng(0))
    assert ex.base_collides() and gt.base_collides()
    assert ex.collides(Q).all() and gt.collides(Q).all()
    assert ex.min_distance(Q[:3]).max() == -np.inf
    far = np.eye(4)
    far[:3, 3] = [3.0, 3.0, 3.0]
    ex.set_poses([far])
    assert not ex.base_collides() and not ex.collides(Q).any()
    m = WorkspaceFastron(robot)
    m.labels_from_checker(ExactBallChecker(robot, obs), Q[:2])
    assert m.base_collides_ is True


def test_set_poses_re_poses_like_a_fresh_checker(panda, rng):
    scene, robot, _ = panda
    ex = ExactBallChecker.from_scene(scene, robot)
    Q = robot.sample_uniform(500, rng)
    poses = [random_pose(rng, centre=T[:3, 3], spread=0.1) for T in scene.obstacle_poses(0.0)]
    ex.set_poses(poses)
    fresh = ExactBallChecker(robot, scene.obstacles, poses=poses)
    assert np.array_equal(ex.collides(Q), fresh.collides(Q))
    assert np.array_equal(ex.ball_hits(Q), fresh.ball_hits(Q))
    ex.set_poses(np.stack(scene.obstacle_poses(0.0)))    # an (O, 4, 4) array works too
    assert np.array_equal(ex.collides(Q), ExactBallChecker.from_scene(scene, robot).collides(Q))


def test_a_custom_cover_and_the_cover_tolerance(planar2):
    """Any (joints, offsets, radii) cover works; the planar arm's box links make the chain conservative
    by the cross-section half-diagonal, which cover_tolerance_ reports."""
    scene, robot, gt = planar2
    ex = ExactBallChecker.from_scene(scene, robot)
    # box links: the end balls are centred on the end faces, so they reach a whole radius beyond them
    # (sampled surface: at most ~1.6 mm below the true reach)
    assert ex.cover_[2].max() - 2e-3 < ex.cover_tolerance_ <= ex.cover_[2].max() + 1e-9
    Q = robot.sample_uniform(2000, np.random.default_rng(1))
    y, p = gt.collides(Q), ex.collides(Q)
    assert not (y & ~p).any() and (p & ~y).any()
    one = ExactBallChecker(robot, scene.obstacles, cover=([2], [[0.0, 0.0, 0.0]], [0.05]))
    assert one.n_balls == 1
    c = robot.points(Q, [2], [[0.0, 0.0, 0.0]])
    d = reference_distance("box", scene.obstacles[0].dims, scene.obstacles[0].pose0, c[:, 0]) - 0.05
    np.testing.assert_allclose(one.min_distance(Q), d, atol=1e-9)


def test_point_cloud_obstacles_match_brute_force(panda, rng):
    """A cloud (obstacle frame, rotated pose) through the KD-tree equals min over every point, for
    ball labels, configurations and distances; mixed with a primitive."""
    _, robot, _ = panda
    pts = rng.uniform([-0.2, -0.2, -0.05], [0.2, 0.2, 0.05], size=(3000, 3))
    T = random_pose(rng, centre=(0.45, 0.0, 0.45), spread=0.05)
    cloud = obstacle("points", {"points": pts, "radius": 0.005}, T, "cloud")
    box = obstacle("box", {"size": [0.1, 0.1, 0.1]}, random_pose(rng, centre=(0.0, 0.5, 0.4), spread=0.05), "box")
    pts2 = rng.normal(0.0, 0.08, size=(800, 3))        # a second cloud: another set of offsets when packed
    T2 = random_pose(rng, centre=(-0.3, -0.3, 0.6), spread=0.05)
    cloud2 = obstacle("points", {"points": pts2, "radius": 0.0}, T2, "cloud2")
    world = pts @ T[:3, :3].T + T[:3, 3]
    world2 = pts2 @ T2[:3, :3].T + T2[:3, 3]
    joints, offsets, radii = ball_chain(robot, 0.02)
    Q = robot.sample_uniform(300, rng)
    P = robot.points(Q, joints, offsets)

    def nearest(W):
        return np.array([np.linalg.norm(P[i][:, None] - W[None], axis=2).min(axis=1) for i in range(len(P))])

    d_cloud = np.minimum(nearest(world) - 0.005, nearest(world2)) - radii
    d_box = reference_distance("box", box.dims, box.pose0, P.reshape(-1, 3)).reshape(P.shape[:2]) - radii
    d = np.minimum(d_cloud, d_box)
    for margin in (0.0, 0.03):
        ex = ExactBallChecker(robot, [cloud, box, cloud2], margin=margin)
        clear = np.abs(d - margin) > 1e-9
        B = ex.ball_hits(Q)
        assert np.array_equal(B[clear], (d <= margin)[clear])
        assert np.array_equal(ex.collides(Q), B.any(axis=1))
        got = ex.ball_collisions(P, radii)
        assert np.array_equal(got[clear], (d <= margin)[clear])
        np.testing.assert_allclose(ex.min_distance(Q), d.min(axis=1), atol=1e-9)
    assert 0.05 < ex.collides(Q).mean() < 0.95


def test_bad_input_names_the_field(panda, panda_exact):
    scene, robot, _ = panda
    box = obstacle("box", {"size": [0.1, 0.1, 0.1]}, np.eye(4))
    with pytest.raises(InputError, match="shape"):
        ExactBallChecker(robot, [obstacle("mesh", {}, np.eye(4))])
    with pytest.raises(InputError, match="dims"):
        ExactBallChecker(robot, [obstacle("box", {"size": [0.1, -1, 0.1]}, np.eye(4))])
    with pytest.raises(InputError, match="points"):
        ExactBallChecker(robot, [obstacle("points", {"points": np.zeros((0, 3)), "radius": 0.01}, np.eye(4))])
    with pytest.raises(InputError, match="points"):
        ExactBallChecker(robot, [obstacle("points", {"points": [[0, 0, np.nan]], "radius": 0.01}, np.eye(4))])
    with pytest.raises(InputError, match="radius"):
        ExactBallChecker(robot, [obstacle("points", {"points": [[0, 0, 1.0]], "radius": -1}, np.eye(4))])
    with pytest.raises(InputError, match="margin"):
        ExactBallChecker(robot, [box], margin=np.nan)
    with pytest.raises(InputError, match="cover"):
        ExactBallChecker(robot, [box], cover=([1], [[0, 0]], [0.1]))
    ex = ExactBallChecker(robot, [box])
    with pytest.raises(InputError, match="poses"):
        ex.set_poses([np.eye(3)])
    with pytest.raises(InputError, match="poses"):
        ex.set_poses([np.eye(4), np.eye(4)])
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(InputError, match=r"poses\[0\]: non-finite"):
        ex.set_poses([bad])
    with pytest.raises(InputError, match=r"poses\[0\]: not a rigid"):
        ex.set_poses([np.diag([2.0, 1, 1, 1])])
    q = 0.5 * (robot.lower + robot.upper)
    for fn in (panda_exact.collides, panda_exact.ball_hits, panda_exact.min_distance,
               panda_exact.collision_probability):
        with pytest.raises(InputError, match="Q"):
            fn(np.zeros((2, robot.nq + 1)))
        Q = np.tile(q, (3, 1))
        Q[1, 2] = np.nan
        with pytest.raises(InputError, match=r"Q\[1\]: non-finite"):
            fn(Q)
        Q[1, 2] = 10.0
        with pytest.raises(InputError, match=r"Q\[1\]\[2\]"):
            fn(Q)
    with pytest.raises(InputError, match="P"):
        panda_exact.ball_collisions(np.zeros((2, 3)), [0.1])
    with pytest.raises(InputError, match="radii"):
        panda_exact.ball_collisions(np.zeros((2, 1, 3)), [0.0])


def test_batched_faster_than_coal(panda, panda_exact):
    """Same run, same configurations: the fused check beats coal by a wide ratio (not a clock time)."""
    import time

    _, robot, gt = panda
    Q = robot.sample_uniform(2000, np.random.default_rng(2))
    panda_exact.collides(Q[:5])

    def best(fn, Z):
        t = []
        for _ in range(3):
            t0 = time.perf_counter()
            fn(Z)
            t.append(time.perf_counter() - t0)
        return min(t)

    assert best(gt.collides, Q[:500]) / 500 > 5 * best(panda_exact.collides, Q) / 2000


@pytest.mark.slow
def test_plan_cli_with_the_exact_ball_model_solves_and_verifies(tmp_path):
    """`fastron-ompl plan scenes/panda_shelf.yaml --model exact-balls --planner RRTConnect --out p.json`."""
    import argparse

    from fastron_ompl.cli.plan import add_arguments, run

    ap = argparse.ArgumentParser()
    add_arguments(ap)
    out = tmp_path / "p.json"
    args = ap.parse_args([str(scenes_dir() / "panda_shelf.yaml"), "--model", "exact-balls", "--planner",
                          "RRTConnect", "--out", str(out), "--quiet"])
    assert run(args) == 0
    res = json.loads(out.read_text())
    assert res["solved"] and res["verified"]
    assert res["model"]["type"] == "ExactBallChecker"


@pytest.mark.slow
def test_workspace_training_on_exact_ball_labels_gives_the_coal_model(panda):
    """Label source: the workspace model trained on exact ball labels is the one trained on coal's
    (same labels, so the same support set and weights), without spending coal checks."""
    import dataclasses

    from fastron_ompl.models.training import label_source, train_model

    scene, robot, _ = panda
    settings = dataclasses.replace(scene.model, n_initial=1500, rounds=1, allowance=500)
    models, spent = {}, {}
    for source in ("coal", "exact-balls"):
        gt = GroundTruthChecker.from_scene(scene, robot)
        models[source] = train_model(settings, robot, gt, np.random.default_rng(0), labels=source)
        spent[source] = gt.n_checks
        assert models[source].label_source_ == source
    a, b = models["coal"], models["exact-balls"]
    for g in a.models_:
        np.testing.assert_array_equal(a.models_[g].alpha_, b.models_[g].alpha_)
        np.testing.assert_array_equal(a.models_[g].support_features_, b.models_[g].support_features_)
    assert spent["coal"] >= 2000 and spent["exact-balls"] == 0
    assert label_source(settings, GroundTruthChecker.from_scene(scene, robot), robot)[0] == "exact-balls"
    with pytest.raises(InputError, match="labels"):
        label_source(settings, None, robot, "octree")
    with pytest.raises(InputError, match="labels: a per-link"):
        label_source(dataclasses.replace(settings, features="fk", per_link=True), None, robot, "exact-balls")


def test_obstacle_grid_changes_nothing_but_the_work(panda, rng):
    """Cluttered scenes: the obstacle grid (listing the obstacles near each link chunk) gives the same
    answers as measuring every chunk against every obstacle, with and without a margin and after re-posing."""
    _, robot, _ = panda
    def place():      # in front of the arm, clear of its base
        T = random_pose(rng)
        T[:3, 3] = rng.uniform([0.35, -0.7, 0.1], [0.9, 0.7, 1.0])
        return T

    obs = []
    for k in range(60):
        shape = SHAPES[k % 4]
        dims = {k2: 0.25 * np.asarray(v) for k2, v in random_dims(shape, rng).items()}
        obs.append(obstacle(shape, dims, place(), f"o{k}"))
    Q = robot.sample_uniform(1500, rng)
    for margin in (0.0, 0.02):
        grid = ExactBallChecker(robot, obs, margin=margin, grid_min_obstacles=1)
        flat = ExactBallChecker(robot, obs, margin=margin, grid_min_obstacles=10 ** 9)
        assert grid._gi[0] > 0 and flat._gi[0] == 0
        assert np.array_equal(grid.collides(Q), flat.collides(Q))
        assert np.array_equal(grid.ball_hits(Q), flat.ball_hits(Q))
        assert np.array_equal(grid.with_margin(0.05).collides(Q), flat.with_margin(0.05).collides(Q))
    assert not flat.base_collides_ and 0.2 < flat.collides(Q).mean() < 0.9
    poses = [place() for _ in obs]
    grid.set_poses(poses)
    flat.set_poses(poses)
    assert np.array_equal(grid.collides(Q), flat.collides(Q))
