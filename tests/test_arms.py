"""Any arm (issue 20): robots by name, any URDF with package:// meshes, mesh covers, self-collision."""
from __future__ import annotations

import re
import shutil

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

from fastron_ompl.errors import InputError, SceneError
from fastron_ompl.geometry.balls import ball_chain
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.geometry.exact_balls import ExactBallChecker
from fastron_ompl.geometry.robot import ROBOTS, example_robot_data_dir
from fastron_ompl.models.workspace import SelfCheck
from fastron_ompl.world.scene import load_scene, scene_from_dict, scenes_dir

SPACING = 0.02


def robot_by_name(name, self_collision=False):
    sc = scene_from_dict({"robot": {"name": name, "self_collision": self_collision},
                          "problem": {"start": [0.0], "goal": [0.0]}})
    from fastron_ompl.geometry.robot import Robot

    s = sc.robot
    return Robot.from_urdf(s.urdf, s.locked_joints, s.package_dirs, s.srdf, s.self_collision, name)


EXPECTED_DOF = {"panda": 7, "panda_mesh": 7, "ur3": 6, "ur5": 6, "ur10": 6, "xarm7": 7, "z1": 6, "so100": 5,
                "so101": 5}


def test_registry_lists_the_robots():
    assert set(EXPECTED_DOF) == set(ROBOTS)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED_DOF))
def test_robot_loads_by_name_and_its_cover_holds_its_meshes(name):
    robot = robot_by_name(name)
    assert robot.nq == EXPECTED_DOF[name]
    joints, offsets, radii = ball_chain(robot, SPACING)
    meshes = [p for p in robot.primitives if p.shape == "mesh" and p.joint > 0]
    if name != "panda":
        assert meshes, "expected collision meshes"
    for p in meshes:
        # the mesh's vertices in its joint frame, each inside a ball on that joint
        V = p.dims["vertices"] @ p.placement[:3, :3].T + p.placement[:3, 3]
        mine = joints == p.joint
        C, r = offsets[mine], radii[mine]
        d, k = cKDTree(C).query(V, k=min(len(C), 8))
        d, k = d.reshape(len(V), -1), k.reshape(len(V), -1)
        inside = np.any(d <= r[k] + 1e-9, axis=1)
        if not inside.all():   # the nearest centres need not hold the point: check all balls
            rest = V[~inside]
            inside[~inside] = np.any(np.linalg.norm(rest[:, None] - C[None], axis=2) <= r[None] + 1e-9, axis=1)
        assert inside.all(), f"{p.name}: {int((~inside).sum())} vertices outside the cover"


def _copy_ur5_outside(tmp_path):
    """The UR5's URDF and meshes copied to ``tmp_path/my_arm_description`` with package:// URIs."""
    share = example_robot_data_dir() / "robots" / "ur_description"
    pkg = tmp_path / "my_arm_description"
    (pkg / "urdf").mkdir(parents=True)
    shutil.copytree(share / "meshes" / "ur5", pkg / "meshes" / "ur5")
    text = (share / "urdf" / "ur5_joint_limited_robot.urdf").read_text()
    text = text.replace("package://example-robot-data/robots/ur_description/", "package://my_arm_description/")
    assert "package://my_arm_description/meshes/ur5/collision" in text
    (pkg / "urdf" / "my_arm.urdf").write_text(text)
    return pkg


def test_urdf_outside_the_repository_with_package_meshes(tmp_path):
    pkg = _copy_ur5_outside(tmp_path)
    scene = {"robot": {"urdf": str(pkg / "urdf" / "my_arm.urdf")},
             "obstacles": [{"shape": "box", "size": [0.3, 0.3, 0.3], "position": [0.5, 0.0, 0.3]}],
             "problem": {"start": [0.0] * 6, "goal": [0.5] * 6}}
    sc = scene_from_dict(scene, tmp_path / "s.yaml")
    robot = sc.build_robot()
    meshes = [p for p in robot.primitives if p.shape == "mesh"]
    assert len(meshes) == 7 and all(str(tmp_path) in p.dims["path"] for p in meshes)
    # the same geometry as the shipped UR5: the same labels on coal
    ref = robot_by_name("ur5")
    Q = robot.sample_uniform(200, np.random.default_rng(0))
    a = GroundTruthChecker(robot, sc.obstacles).labels(Q)
    b = GroundTruthChecker(ref, sc.obstacles).labels(Q)
    assert 0 < (a == 1).mean() < 1 and np.array_equal(a, b)
    # package_dirs given explicitly works too; the folder that holds the package
    scene["robot"]["package_dirs"] = [str(tmp_path)]
    assert scene_from_dict(scene, tmp_path / "s.yaml").build_robot().nq == 6


def test_mesh_ground_truth_coal_and_fcl_agree():
    robot = robot_by_name("ur5")
    sc = load_scene(scenes_dir() / "ur5_bins.yaml")
    Q = robot.sample_uniform(150, np.random.default_rng(1))
    a = GroundTruthChecker(robot, sc.obstacles, backend="coal").labels(Q)
    b = GroundTruthChecker(robot, sc.obstacles, backend="fcl").labels(Q)
    assert 0.1 < (a == 1).mean() < 0.95 and np.array_equal(a, b)


def test_self_collision_off_by_default_and_on_when_asked():
    assert len(robot_by_name("ur5").self_pairs) == 0
    robot = robot_by_name("ur5", self_collision=True)
    pairs = {frozenset((robot.primitives[a].link, robot.primitives[b].link)) for a, b in robot.self_pairs}
    assert pairs
    # adjacent links and the SRDF's disabled pairs are left out
    assert frozenset(("upper_arm_link", "forearm_link")) not in pairs       # adjacent
    assert frozenset(("forearm_link", "wrist_3_link")) not in pairs         # SRDF
    assert frozenset(("base_link", "forearm_link")) in pairs


def test_self_collision_labels_agree_with_coal_on_the_meshes():
    robot = robot_by_name("ur5", self_collision=True)
    Q = robot.sample_uniform(400, np.random.default_rng(2))
    coal = GroundTruthChecker(robot, [], backend="coal")
    s = coal.self_collides(Q)
    assert 0.02 < s.mean() < 0.6
    # the same answer from python-fcl on the meshes, and in labels (no obstacles here)
    assert np.array_equal(s, GroundTruthChecker(robot, [], backend="fcl").self_collides(Q))
    assert np.array_equal(coal.labels(Q) == 1, s)
    # q = 0 (arm stretched out) is free of self-collision
    assert not coal.self_collides(np.zeros((1, 6)))[0]
    # the models' check on the ball covers is conservative: every self-collision is caught
    b = SelfCheck(robot, SPACING).collides(Q)
    assert b[s].all()
    assert np.mean(b == s) > 0.9


def test_workspace_model_reports_self_collision():
    from fastron_ompl.models.workspace import WorkspaceFastron

    robot = robot_by_name("ur5", self_collision=True)
    sc = load_scene(scenes_dir() / "ur5_bins.yaml")
    gt = GroundTruthChecker(robot, sc.obstacles)
    Q = robot.sample_uniform(300, np.random.default_rng(3))
    model = WorkspaceFastron(robot, max_updates=200, max_support_points=300, max_points=3000)
    model.fit(Q, model.labels_from_checker(gt, Q))
    s = gt.self_collides(Q)
    assert s.any() and model.collides(Q[s]).all()


@pytest.mark.slow
def test_ur5_reduced_budget_against_coal_on_the_meshes():
    import dataclasses
    import time

    from fastron_ompl.models.training import train_model

    sc = load_scene(scenes_dir() / "ur5_bins.yaml")
    assert sc.model.mesh_tolerance > 0          # the tight cover of the meshes, queried as a ball tree
    robot = sc.build_robot()
    gt = GroundTruthChecker.from_scene(sc, robot)
    settings = dataclasses.replace(sc.model, n_initial=5000, rounds=3, allowance=1000)
    model = train_model(settings, robot, gt, np.random.default_rng(0))
    Q = robot.sample_uniform(3000, np.random.default_rng(7))
    y = gt.labels(Q)
    p = model.predict(Q)
    coll = y == 1
    assert 0.3 < coll.mean() < 0.9
    assert np.mean(p[coll] == 1) > 0.99          # collision recall against coal on the meshes
    assert np.mean(p == y) > 0.97                # accuracy against coal on the meshes
    # speed as a ratio in the same run: batched queries of the model against coal on the meshes
    Z = Q[:1000]
    model.collides(Z[:5])

    def cost(f, Z):
        t = time.perf_counter()
        f(Z)
        return time.perf_counter() - t

    ratio = min(cost(gt.collides, Z) for _ in range(2)) / min(cost(model.collides, Z) for _ in range(3))
    assert ratio > 3.0


def _scene_file(tmp_path, robot_block, n=6):
    f = tmp_path / "scene.yaml"
    f.write_text(yaml.safe_dump({"robot": robot_block, "problem": {"start": [0.0] * n, "goal": [0.0] * n}}))
    return f


BAD_JOINT = """<robot name="x"><link name="base"/><link name="l1"><collision><geometry>
<mesh filename="package://pkg/meshes/MESH"/></geometry></collision></link>
<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"""


@pytest.mark.parametrize("case, field", [
    ("unparseable", "broken.urdf"), ("missing_mesh", "nope.stl"), ("unreadable_mesh", "bad.stl"),
    ("locked", "robot.locked_joints"), ("name", "robot.name"), ("package_dirs", "robot.package_dirs[0]"),
    ("srdf", "robot.srdf")])
def test_bad_robot_input_is_one_scene_error(tmp_path, case, field):
    (tmp_path / "pkg" / "meshes").mkdir(parents=True)
    (tmp_path / "pkg" / "meshes" / "bad.stl").write_text("not a mesh")
    (tmp_path / "broken.urdf").write_text('<robot name="x"><link name="a"/>')
    (tmp_path / "nope.urdf").write_text(BAD_JOINT.replace("MESH", "nope.stl"))
    (tmp_path / "bad.urdf").write_text(BAD_JOINT.replace("MESH", "bad.stl"))
    block = {"unparseable": {"urdf": "broken.urdf"}, "missing_mesh": {"urdf": "nope.urdf"},
             "unreadable_mesh": {"urdf": "bad.urdf"},
             "locked": {"name": "ur5", "locked_joints": {"no_such_joint": 0.0}},
             "name": {"name": "r2d2"}, "package_dirs": {"urdf": "bad.urdf", "package_dirs": ["nowhere"]},
             "srdf": {"urdf": "bad.urdf", "srdf": "missing.srdf"}}[case]
    with pytest.raises(SceneError) as e:
        load_scene(_scene_file(tmp_path, block)).build_robot()
    msg = str(e.value)
    assert field in msg and "Traceback" not in msg
    if case == "name":
        assert all(n in msg for n in ROBOTS)
    assert len(re.findall("SceneError", msg)) == 0


def test_viewer_draws_the_ur5_visual_meshes(tmp_path):
    import base64

    import umsgpack

    from fastron_ompl.viz.episode import episode_from_path, write_episode_html

    sc = load_scene(scenes_dir() / "ur5_bins.yaml")
    robot = sc.build_robot()
    visual = robot.visual_model()
    assert visual is not None and all(o.meshPath.endswith(".dae") for o in visual.geometryObjects)
    ep = episode_from_path(sc, robot, np.vstack([sc.start, sc.goal]), np.zeros(2), title="ur5")
    out = write_episode_html(ep, sc.obstacles, robot, tmp_path / "ur5.html")
    page = out.read_text()
    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', page)
    paths = {c["path"] for c in (umsgpack.unpackb(base64.b64decode(b)) for b in blobs) if c["type"] == "set_object"}
    assert all(f"/meshcat/robot/visuals/{o.name}" in paths for o in visual.geometryObjects)


def _box_mesh(half):
    """A closed triangle mesh of the box [-half, half]."""
    V = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) * half
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    T = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return V, T


def _box_sdf(X, half):
    q = np.abs(X) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def test_tight_cover_holds_every_face_and_stays_within_its_tolerance():
    from fastron_ompl.geometry.mesh_cover import group_cover, tight_cover

    half = np.array([0.05, 0.03, 0.02])
    V, T = _box_mesh(half)
    tol = 0.006
    cov = tight_cover(V, T, tol, tol * np.array([1.0, 1.5, 2.25, 3.4]), max_edge=0.002, use_cache=False)
    C, r = cov.centres, cov.radii
    # every ball lies within the tolerance of the solid: r + signed distance of its centre <= tol
    assert np.all(r + _box_sdf(C, half) <= tol + 1e-9)
    assert cov.bound == tol and cov.overapprox <= tol + 1e-9
    # every vertex and every point of every face is inside some ball (faces sampled densely)
    rng = np.random.default_rng(0)
    u = rng.random((20000, 2))
    u = np.where(u.sum(axis=1, keepdims=True) > 1, 1 - u, u)
    t = rng.integers(len(T), size=len(u))
    X = V[T[t, 0]] + u[:, :1] * (V[T[t, 1]] - V[T[t, 0]]) + u[:, 1:] * (V[T[t, 2]] - V[T[t, 0]])
    X = np.vstack([X, V])
    d = np.linalg.norm(X[:, None] - C[None], axis=2) <= r[None] + 1e-12
    assert d.any(axis=1).all()
    # a tighter tolerance: more balls, still within it
    cov2 = tight_cover(V, T, 0.004, 0.004 * np.array([1.0, 1.5, 2.25, 3.4, 5.0]), max_edge=0.002, use_cache=False)
    assert len(cov2.radii) > len(r) and np.all(cov2.radii + _box_sdf(cov2.centres, half) <= 0.004 + 1e-9)
    # parents of the two-level tree hold their children's balls
    pc, pr, grp = group_cover(C, r, 6, 0.005)
    assert len(pr) <= 6 and np.all(np.linalg.norm(C - pc[grp], axis=1) + r <= pr[grp] + 1e-12)


@pytest.mark.slow
def test_ball_tree_query_and_round_trip(tmp_path):
    """The compiled two-level query answers as its definition says, and survives save / load."""
    from fastron_ompl.models.io import load_model, save_model
    from fastron_ompl.models.workspace import WorkspaceFastron

    sc = load_scene(scenes_dir() / "ur5_bins.yaml")
    robot = sc.build_robot()
    gt = GroundTruthChecker.from_scene(sc, robot)
    Q = robot.sample_uniform(400, np.random.default_rng(4))
    model = WorkspaceFastron(robot, max_updates=300, max_support_points=500, max_points=4000, mesh_tolerance=0.008)
    par = model.ball_parent
    assert (par >= 0).sum() > 5 * (par < 0).sum()          # many children under few parents
    # each parent holds its children
    kid = np.flatnonzero(par >= 0)
    gap = np.linalg.norm(model.ball_offsets[kid] - model.ball_offsets[par[kid]], axis=1) + model.ball_radii[kid]
    assert np.all(gap <= model.ball_radii[par[kid]] + 1e-9) and np.all(model.ball_joints[kid] == model.ball_joints[par[kid]])
    model.fit(Q, model.labels_from_checker(gt, Q))
    # reference: a parent at most 0 answers for its children, else its children's maximum counts
    Z = robot.sample_uniform(200, np.random.default_rng(5))
    P = model.ball_centres(Z)
    v = np.stack([model._group_margin(int(model.ball_group[k]), P[:, k]) for k in range(model.n_balls)], axis=1)
    ref = np.full(len(Z), -np.inf)
    for k in np.flatnonzero(par < 0):
        mine = np.flatnonzero(par == k)
        top = v[:, k]
        if len(mine):
            top = np.where(top > 0, v[:, mine].max(axis=1), top)
        ref = np.maximum(ref, top)
    assert np.allclose(model.margin(Z), ref, atol=1e-5)
    assert np.array_equal(model.collides(Z), ref > 0)
    save_model(model, tmp_path / "m.npz")
    again = load_model(tmp_path / "m.npz", robot)
    assert again.n_balls == model.n_balls and np.allclose(again.margin(Z), model.margin(Z))


def test_mesh_arm_ball_labels_take_the_base_from_coal():
    """The Z1's base cylinder stands on the table: its ball chain touches it, the cylinder does not.
    The tight cover's exact ball labels must not call every configuration a collision for that."""
    from fastron_ompl.models.training import label_source

    sc = load_scene(scenes_dir() / "z1_bins.yaml")
    robot = sc.build_robot()
    gt = GroundTruthChecker.from_scene(sc, robot)
    name, chk = label_source(sc.model, gt, robot)
    assert name == "exact-balls" and isinstance(chk, ExactBallChecker)
    assert not gt.base_collides() and not chk.base_collides()
    # the workspace model's cover: the tight cover's leaves, each within its tolerance of the solid
    assert chk.n_balls > 1000 and chk.cover_tolerance_ == pytest.approx(sc.model.mesh_tolerance)
    # the base's own balls (a cover reaching past the cylinder) touch the table; coal decides instead
    own = ExactBallChecker(robot, sc.obstacles, poses=gt.poses, mesh_tolerance=0.0)
    assert own.base_collides()


def test_exact_ball_checker_on_the_tight_cover_is_conservative_against_coal():
    """The exact check of the workspace model's tight cover (the strongest baseline): never free where
    coal on the meshes collides, and wrong only where the arm is within the cover's tolerance."""
    sc = load_scene(scenes_dir() / "z1_bins.yaml")
    robot = sc.build_robot()
    gt = GroundTruthChecker.from_scene(sc, robot)
    ex = ExactBallChecker.from_scene(sc, robot)
    coarse = ExactBallChecker.from_scene(sc, robot, mesh_tolerance=0.0, base=gt)
    assert ex.mesh_tolerance == sc.model.mesh_tolerance and not ex.base_collides()
    Q = robot.sample_uniform(300, np.random.default_rng(3))
    y, h = gt.collides(Q), ex.collides(Q)
    assert y.any() and np.all(h[y])                    # conservative
    fa = h & ~y
    if fa.any():                                       # false alarms only within the tolerance
        assert np.all(gt.distances(Q[fa]).distance <= ex.cover_tolerance_ + 1e-6)
    assert fa.sum() <= (coarse.collides(Q) & ~y).sum()     # tighter than the coarse cover
    with pytest.raises(InputError, match="mesh_tolerance"):
        ExactBallChecker(robot, sc.obstacles, mesh_tolerance=-1.0)
    with pytest.raises(InputError, match="base"):
        ExactBallChecker(robot, sc.obstacles, base=object())


def test_ball_tree_fits_radii_whose_parents_never_collide():
    """A radius whose balls are all children of parents that never collide in the training set (no
    obstacle near: every label free) is fitted on its own labels, not left an empty fit (the UR10's
    first fit stopped there)."""
    from fastron_ompl.models.workspace import WorkspaceFastron

    robot = load_scene(scenes_dir() / "z1_bins.yaml").build_robot()
    Q = robot.sample_uniform(40, np.random.default_rng(5))
    model = WorkspaceFastron(robot, max_updates=200, max_support_points=200, max_points=2000, mesh_tolerance=0.008)
    Y = model.labels_from_checker(GroundTruthChecker(robot, []), Q)
    assert np.all(Y == -1) and (model.ball_parent >= 0).any()
    model.fit(Q, Y)
    assert not model.collides(Q).any()
    model.update(Q[:10], Y[:10])
    assert not model.collides(Q).any()
