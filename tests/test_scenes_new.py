"""The cluttered, point-cloud and moving Panda scenes (issue 17 item 3, issue 18 item 3), point-cloud
obstacles in the loader and the ground truth on them."""
import numpy as np
import pytest
import yaml

from fastron_ompl.errors import SceneError
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.ompl_adapters import dense_path
from fastron_ompl.world.scene import load_scene, scenes_dir

MOVING = ["panda_conveyor", "panda_hand", "panda_multi"]
STATIC = ["panda_clutter", "panda_cloud"]
T0 = 1.0          # the robot starts moving at t0 (fastron_ompl.planners.execution.simulate_episode's default)
EPISODE = 12.0    # s: t0 + the 10 s of `fastron-ompl run`, and some


@pytest.fixture(scope="module")
def panda_robot():
    return load_scene(scenes_dir() / "panda_shelf.yaml").build_robot()


def _scene(name):
    return load_scene(scenes_dir() / f"{name}.yaml")


@pytest.mark.parametrize("name", MOVING + STATIC)
def test_new_scene_loads_with_free_start_and_goal(name, panda_robot):
    scene = _scene(name)
    gt = GroundTruthChecker.from_scene(scene, panda_robot)
    assert not gt.collides(np.vstack([scene.start, scene.goal])).any()


@pytest.mark.parametrize("name", MOVING)
def test_moving_scene_start_and_goal_stay_clear_over_the_episode(name, panda_robot):
    scene = _scene(name)
    assert sum(o.moving for o in scene.obstacles) >= (2 if name == "panda_multi" else 1)
    moving = [o for o in scene.obstacles if o.moving]
    gt = GroundTruthChecker(panda_robot, moving)
    SG = np.vstack([scene.start, scene.goal])
    clearance = np.inf
    for t in np.arange(0.0, EPISODE + 1e-9, 0.05):
        gt.set_poses([o.pose(t) for o in moving])
        clearance = min(clearance, gt.distances(SG).distance.min())
    assert clearance >= 0.05      # m: more than 3 sigma of the sensor's noise from any moving obstacle


def _line_hits(robot, scene, depart):
    """Times at which the straight joint-space line start -> goal, run from ``depart`` at the joint speed
    limits (as PathFollower executes a path), touches a moving obstacle."""
    from fastron_ompl.planners.execution import PathFollower

    moving = [o for o in scene.obstacles if o.moving]
    gt = GroundTruthChecker(robot, moving)
    follower = PathFollower(robot)
    q = scene.start.copy()
    follower.set_path(q, np.vstack([scene.start, scene.goal]))
    hits, t, dt = [], depart, 0.01
    while t <= EPISODE:
        gt.set_poses([o.pose(t) for o in moving])
        if gt.collides(q[None])[0]:
            hits.append(t)
        if np.allclose(q, scene.goal):
            break
        q = follower.advance(q, dt)
        t += dt
    return np.array(hits)


@pytest.mark.parametrize("name", MOVING)
def test_direct_path_is_blocked_by_a_moving_obstacle_for_a_while(name, panda_robot):
    scene = _scene(name)
    static = [o for o in scene.obstacles if not o.moving]
    line = dense_path(np.vstack([scene.start, scene.goal]), 0.01)
    # the static scene leaves the line free: what blocks it is the moving obstacle
    assert not GroundTruthChecker(panda_robot, static).collides(line).any()
    hits = _line_hits(panda_robot, scene, T0)
    assert hits.size and 1.0 <= hits[0] <= 6.0
    # and waiting half a second is not enough: the way stays blocked for a while
    assert _line_hits(panda_robot, scene, T0 + 0.5).size


def test_clutter_has_100_reachable_small_objects():
    scene = _scene("panda_clutter")
    base = {o.name for o in _scene("panda_shelf").obstacles}
    objects = [o for o in scene.obstacles if o.name not in base]
    assert len(objects) >= 100
    assert {o.shape for o in objects} == {"box", "cylinder", "sphere"}
    shoulder = np.array([0.0, 0.0, 0.333])
    for o in objects:
        from fastron_ompl.geometry.collision import bounding_radius

        assert bounding_radius(o.shape, o.dims) <= 0.1                       # small
        assert np.linalg.norm(o.pose0[:3, 3] - shoulder) <= 1.0               # within the arm's reach
    np.testing.assert_array_equal(scene.start, _scene("panda_shelf").start)
    np.testing.assert_array_equal(scene.goal, _scene("panda_shelf").goal)


def test_cloud_scene_is_only_points_from_a_small_file():
    scene = _scene("panda_cloud")
    assert [o.shape for o in scene.obstacles] == ["box", "points"]           # the table, the cloud
    cloud = scene.obstacles[1]
    assert cloud.dims["points"].shape[0] >= 20000 and cloud.dims["points"].shape[1] == 3
    assert cloud.dims["radius"] == 0.005
    path = scenes_dir() / "panda_cloud.npz"
    assert path.stat().st_size < 1_000_000
    with np.load(path) as z:
        assert z["points"].dtype == np.float32


@pytest.mark.slow
@pytest.mark.parametrize("name", STATIC)
def test_static_new_scenes_are_solvable_with_coal(name, panda_robot):
    from fastron_ompl.ompl_adapters import GroundTruthModel
    from fastron_ompl.planners.setup import plan

    scene = _scene(name)
    gt = GroundTruthChecker.from_scene(scene, panda_robot)
    # coal behind the adapters, then the project's fine verification (and repair) with coal
    res = plan(panda_robot, GroundTruthModel(gt), scene.start, scene.goal, time_limit=30.0, seed=0, gt_checker=gt,
               resolution=0.003)
    assert res.solved and res.verification.valid


# ---------------------------------------------------------------- point-cloud files: bad input

def _cloud_scene(tmp_path, file="c.npz", radius=0.005, **extra):
    data = yaml.safe_load((scenes_dir() / "panda_shelf.yaml").read_text())
    data["obstacles"] = [data["obstacles"][0], {"name": "cloud", "shape": "points", "file": file,
                                                "point_radius": radius, **extra}]
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _bad(tmp_path, write, radius=0.005, file="c.npz"):
    target = tmp_path / file
    if write is not None:
        write(target)
    with pytest.raises(SceneError) as e:
        load_scene(_cloud_scene(tmp_path, file=file, radius=radius))
    return str(e.value)


@pytest.mark.parametrize("case, write, field", [
    ("missing", None, "not found"),
    ("corrupt", lambda p: p.write_bytes(b"PK\x03\x04 this is not a zip archive"), "not a readable"),
    ("text", lambda p: p.write_text("0 0 0\n1 1 1\n"), "not a readable"),
    ("no points", lambda p: np.savez(p, xyz=np.zeros((5, 3))), "no array 'points'"),
    ("wrong shape", lambda p: np.savez(p, points=np.zeros((5, 2))), "shape (K, 3)"),
    ("flat", lambda p: np.savez(p, points=np.zeros(15)), "shape (K, 3)"),
    ("nan", lambda p: np.savez(p, points=np.array([[0, 0, 0], [np.nan, 1, 1.0]])), "non-finite point"),
    ("empty", lambda p: np.savez(p, points=np.zeros((0, 3))), "empty"),
    ("strings", lambda p: np.savez(p, points=np.array([["a", "b", "c"]])), "expected numbers"),
    ("pickled", lambda p: np.savez(p, points=np.array([[None, 1, 2]], dtype=object)), "not a readable"),
])
def test_bad_cloud_file_is_one_scene_error_naming_file_and_field(tmp_path, case, write, field):
    msg = _bad(tmp_path, write)
    assert "obstacles[1].file" in msg and "c.npz" in msg and field in msg, msg


def test_bad_cloud_suffix_and_radius(tmp_path):
    msg = _bad(tmp_path, lambda p: p.write_text("0 0 0\n"), file="c.xyz")
    assert "c.xyz" in msg and ".npz" in msg
    good = lambda p: np.savez(p, points=np.ones((4, 3)))  # noqa: E731
    for r in (0.0, -0.01, "big"):
        msg = _bad(tmp_path, good, radius=r)
        assert "obstacles[1].point_radius" in msg, msg


def _ply(path, pts, fmt="binary_little_endian", n=None, extra=""):
    head = (f"ply\nformat {fmt} 1.0\ncomment depth camera\nelement vertex {len(pts) if n is None else n}\n"
            f"property float x\nproperty float y\nproperty float z\nproperty uchar red\n{extra}end_header\n")
    rows = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1")])
    rows["x"], rows["y"], rows["z"] = pts.T
    if fmt == "ascii":
        body = "".join(f"{x} {y} {z} 7\n" for x, y, z in pts).encode()
    else:
        body = rows.tobytes()
    path.write_bytes(head.encode() + body)


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_cloud_from_ply(tmp_path, fmt):
    pts = np.random.default_rng(1).uniform(-1, 1, (30, 3)).astype(np.float32)
    _ply(tmp_path / "c.ply", pts, fmt)
    cloud = load_scene(_cloud_scene(tmp_path, file="c.ply")).obstacles[1]
    np.testing.assert_allclose(cloud.dims["points"], pts, rtol=1e-6)


@pytest.mark.parametrize("write, field", [
    (lambda p: _ply(p, np.zeros((10, 3)), n=11), "ends after 10 of 11"),
    (lambda p: _ply(p, np.zeros((10, 3)), fmt="ascii", n=11), "fewer than 11"),
    (lambda p: p.write_text("ply\nformat ascii 1.0\nelement face 2\nproperty list uchar int vertex_indices\n"
                            "element vertex 3\nend_header\n"), "must come first"),
    (lambda p: p.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n"), "x, y, z"),
    (lambda p: p.write_text("ply\nformat ascii 1.0\n"), "end_header"),
    (lambda p: p.write_text("not a ply\n"), "magic"),
    (lambda p: _ply(p, np.array([[0, np.nan, 0]])), "non-finite"),
])
def test_bad_ply_is_one_scene_error(tmp_path, write, field):
    msg = _bad(tmp_path, write, file="c.ply")
    assert "obstacles[1].file" in msg and "c.ply" in msg and field in msg, msg


def test_cloud_from_npy_and_rigid_motion(tmp_path):
    pts = np.random.default_rng(0).uniform(-0.1, 0.1, (50, 3))
    np.save(tmp_path / "c.npy", pts)
    scene = load_scene(_cloud_scene(tmp_path, file="c.npy", position=[0.5, 0.0, 0.3],
                                    motion={"type": "linear", "velocity": [0.0, 0.2, 0.0]}))
    cloud = scene.obstacles[1]
    assert cloud.shape == "points" and set(cloud.dims) == {"points", "radius"}
    np.testing.assert_allclose(cloud.dims["points"], pts)                  # kept in the obstacle frame
    np.testing.assert_allclose(cloud.pose(2.0)[:3, 3], [0.5, 0.4, 0.3])


# ---------------------------------------------------------------- ground truth on clouds

def _ref(robot, Q, P, r):
    """Brute force: per configuration and primitive, the signed distance to the nearest ball (numpy; the
    Panda's collision model is spheres and cylinders)."""
    Rs, ts = robot.primitive_poses(Q)
    out = np.empty((len(Q), len(robot.primitives)))
    for k, p in enumerate(robot.primitives):
        loc = np.einsum("nmb,nba->nma", P[None] - ts[:, k, None], Rs[:, k])
        rad = p.dims["radius"]
        if p.shape == "sphere":
            d = np.linalg.norm(loc, axis=-1) - rad
        else:
            dr = np.hypot(loc[..., 0], loc[..., 1]) - rad
            dz = np.abs(loc[..., 2]) - 0.5 * p.dims["length"]
            d = np.where((dr > 0) | (dz > 0), np.hypot(np.maximum(dr, 0), np.maximum(dz, 0)), np.maximum(dr, dz))
        out[:, k] = d.min(axis=1) - r
    return out


@pytest.fixture(scope="module")
def small_cloud(tmp_path_factory):
    """2000 points on two boards in front of the Panda, posed (moved and turned) as an obstacle."""
    rng = np.random.default_rng(3)
    K = 2000
    P = np.column_stack([rng.uniform(-0.25, 0.25, K), rng.uniform(-0.4, 0.4, K), rng.choice([-0.2, 0.2], K)])
    d = tmp_path_factory.mktemp("cloud")
    np.savez(d / "c.npz", points=P)
    return load_scene(_cloud_scene(d, position=[0.55, 0.05, 0.45], rpy=[0.1, 0.0, 0.3],
                                   motion={"type": "linear", "velocity": [0.0, -0.1, 0.0]}))


@pytest.mark.parametrize("backend", ["coal", "fcl"])
def test_cloud_ground_truth_matches_brute_force(small_cloud, panda_robot, backend):
    scene, robot = small_cloud, panda_robot
    cloud = scene.obstacles[1]
    T = cloud.pose(1.5)                                   # the cloud moved rigidly
    Pw = cloud.dims["points"] @ T[:3, :3].T + T[:3, 3]
    Q = robot.sample_uniform(200, np.random.default_rng(4))
    ref = _ref(robot, Q, Pw, cloud.dims["radius"])
    gt = GroundTruthChecker.from_scene(scene, robot, backend=backend, t=1.5)
    table = GroundTruthChecker(robot, scene.obstacles[:1], backend=backend)
    hit = ref.min(axis=1) <= 0
    assert 0.1 < hit.mean() < 0.9
    np.testing.assert_array_equal(gt.collides(Q), hit | table.collides(Q))
    pc = gt.pair_collisions(Q)
    np.testing.assert_array_equal(pc[:, :, 1], ref <= 0)
    np.testing.assert_array_equal(pc[:, :, 0], table.pair_collisions(Q)[:, :, 0])
    # distances: exact while apart, negative exactly when colliding
    info = gt.distances(Q[:60])
    truth = np.minimum(ref[:60].min(axis=1), table.distances(Q[:60]).distance)
    free = truth > 0
    np.testing.assert_allclose(info.distance[free], truth[free], atol=1e-4)   # python-fcl GJK: within 0.1 mm
    np.testing.assert_array_equal(info.distance <= 0, ~free)
    i = int(np.flatnonzero(free & (info.obstacle == 1))[0])
    np.testing.assert_allclose(np.linalg.norm(info.robot_point[i] - info.obstacle_point[i]), info.distance[i], atol=1e-4)
    # contacts of a configuration touching only the cloud
    j = int(np.flatnonzero(hit & ~table.collides(Q))[0])
    cs = gt.contacts(Q[j])
    assert cs and all(c.obstacle == 1 and c.depth > 0 for c in cs)
    assert {c.primitive for c in cs} <= set(np.flatnonzero(ref[j] <= 0))


def test_cloud_ball_labels_and_margin(small_cloud, panda_robot):
    scene, robot = small_cloud, panda_robot
    cloud = scene.obstacles[1]
    Pw = cloud.dims["points"] @ cloud.pose0[:3, :3].T + cloud.pose0[:3, 3]
    rng = np.random.default_rng(5)
    B = rng.uniform([0.2, -0.5, 0.1], [0.9, 0.5, 0.8], (40, 25, 3))
    radii = rng.uniform(0.01, 0.06, 25)
    near = np.linalg.norm(B[:, :, None] - Pw[None, None], axis=-1).min(axis=-1)
    for margin in (0.0, 0.02):
        gt = GroundTruthChecker(robot, scene.obstacles[1:], margin=margin)
        np.testing.assert_array_equal(gt.ball_collisions(B, radii), near <= radii + cloud.dims["radius"] + margin)
    # a margin makes configurations collide exactly when they come within it
    Q = robot.sample_uniform(200, rng)
    ref = _ref(robot, Q, Pw, cloud.dims["radius"]).min(axis=1)
    gt = GroundTruthChecker(robot, scene.obstacles[1:], margin=0.02)
    agree = gt.collides(Q) == (ref <= 0.02)
    assert agree[np.abs(ref - 0.02) > 1e-6].all()


def test_other_consumers_refuse_a_cloud_clearly():
    from fastron_ompl.errors import InputError
    from fastron_ompl.geometry.collision import coal_shape

    with pytest.raises(InputError, match="point cloud"):
        coal_shape("points", {"points": np.zeros((1, 3)), "radius": 0.01})
