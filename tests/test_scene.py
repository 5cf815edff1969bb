import copy
import math

import numpy as np
import pytest
import yaml

from fastron_ompl.errors import SceneError
from fastron_ompl.world.scene import load_scene, scenes_dir


def _write(tmp_path, data, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    # the planar URDF is referenced relative to the scene file
    (tmp_path / "planar_2dof.urdf").write_text((scenes_dir() / "planar_2dof.urdf").read_text())
    return p


@pytest.fixture
def base():
    return yaml.safe_load((scenes_dir() / "planar_2dof.yaml").read_text())


@pytest.mark.parametrize("name", sorted(p.stem for p in scenes_dir().glob("*.yaml")))
def test_shipped_scenes_load_with_free_start_and_goal(name):
    from fastron_ompl.geometry.collision import GroundTruthChecker

    scene = load_scene(scenes_dir() / f"{name}.yaml")
    robot = scene.build_robot()
    assert scene.start.size == robot.nq and scene.obstacles
    gt = GroundTruthChecker.from_scene(scene, robot, t=0.0)
    np.testing.assert_array_equal(gt.labels(np.array([scene.start, scene.goal])), -1)


def test_panda_has_seven_joints_and_dense_scene(panda, rng):
    scene, robot, checker = panda
    assert robot.nq == 7 and robot.joint_names[0] == "panda_joint1"
    share = (checker.labels(robot.sample_uniform(2000, rng)) == 1).mean()
    assert 0.3 <= share <= 0.6
    assert checker.labels(scene.start)[0] == -1 and checker.labels(scene.goal)[0] == -1


def _expect(tmp_path, data, *fragments):
    path = _write(tmp_path, data)
    with pytest.raises(SceneError) as e:
        load_scene(path).build_robot()
    msg = str(e.value)
    assert str(path) in msg, msg
    for f in fragments:
        assert f in msg, msg


def test_unknown_key(tmp_path, base):
    base["obstacles"][0]["colour"] = "red"
    _expect(tmp_path, base, "obstacles[0]", "colour")


def test_unknown_top_level_key(tmp_path, base):
    base["robots"] = {}
    _expect(tmp_path, base, "robots")


def test_wrong_joint_count(tmp_path, base):
    base["problem"]["start"] = [0.0, 0.0, 0.0]
    _expect(tmp_path, base, "problem.start", "expected 2")


def test_missing_robot(tmp_path, base):
    del base["robot"]
    _expect(tmp_path, base, "robot", "required")


def test_unknown_robot_name(tmp_path, base):
    base["robot"] = {"name": "r2d2"}
    _expect(tmp_path, base, "robot.name", "r2d2")


def test_non_finite_number(tmp_path, base):
    base["obstacles"][0]["position"] = [0.5, math.nan, 0.0]
    _expect(tmp_path, base, "obstacles[0].position", "non-finite")


def test_goal_outside_limits(tmp_path, base):
    base["problem"]["goal"] = [4.0, 0.0]
    _expect(tmp_path, base, "problem.goal[0]", "joint1", "limits")


def test_bad_shape_and_size(tmp_path, base):
    b = copy.deepcopy(base)
    b["obstacles"][0]["shape"] = "torus"
    _expect(tmp_path, b, "obstacles[0].shape", "torus")
    b = copy.deepcopy(base)
    b["obstacles"][0]["size"] = [0.1, -0.2, 0.1]
    _expect(tmp_path, b, "obstacles[0].size")


def test_bad_model_setting(tmp_path, base):
    base["model"]["kernel"] = "laplace"
    _expect(tmp_path, base, "model.kernel", "laplace")
    base["model"]["kernel"] = "rbf"
    base["model"]["posterior_samples"] = 5
    _expect(tmp_path, base, "model.posterior_samples", ">= 10")
    base["model"]["posterior_samples"] = 300
    base["model"]["conflict_kernel"] = 1.5
    _expect(tmp_path, base, "model.conflict_kernel", "(0, 1]")


def test_model_labels_setting_is_read_and_used_by_train_model(tmp_path, base):
    """model.labels picks the training label source; train_model reads it from the settings (the
    exact ball checker's labels spend no check of the given checker)."""
    import dataclasses

    from fastron_ompl.geometry.collision import GroundTruthChecker
    from fastron_ompl.models.training import train_model

    assert load_scene(_write(tmp_path, base)).model.labels == "auto"
    base["model"]["labels"] = "octree"
    _expect(tmp_path, base, "model.labels", "octree")
    base["model"]["labels"] = 3
    _expect(tmp_path, base, "model.labels")
    spent = {}
    for source in ("coal", "exact-balls"):
        base["model"]["labels"] = source
        scene = load_scene(_write(tmp_path, base))
        assert scene.model.labels == source
        robot = scene.build_robot()
        gt = GroundTruthChecker.from_scene(scene, robot)
        settings = dataclasses.replace(scene.model, n_initial=300, rounds=1, allowance=100)
        model = train_model(settings, robot, gt, np.random.default_rng(0))
        assert model.label_source_ == source
        spent[source] = gt.n_checks
    assert spent["coal"] >= 400 and spent["exact-balls"] == 0


def test_unknown_locked_joint(tmp_path):
    data = yaml.safe_load((scenes_dir() / "panda_shelf.yaml").read_text())
    data["robot"]["locked_joints"] = {"panda_finger_joint9": 0.0}
    _expect(tmp_path, data, "locked_joints", "panda_finger_joint9")


def test_linear_motion_moves_obstacle(tmp_path, base):
    base["obstacles"][0]["motion"] = {"type": "linear", "velocity": [0.1, 0.0, 0.0],
                                      "angular_velocity": [0.0, 0.0, 0.5]}
    scene = load_scene(_write(tmp_path, base))
    T0, T2 = scene.obstacles[0].pose(0.0), scene.obstacles[0].pose(2.0)
    np.testing.assert_allclose(T2[:3, 3] - T0[:3, 3], [0.2, 0.0, 0.0])
    assert np.isclose(np.arctan2(T2[1, 0], T2[0, 0]), 1.0)


def test_unknown_motion_type(tmp_path, base):
    base["obstacles"][0]["motion"] = {"type": "teleport"}
    _expect(tmp_path, base, "motion.type", "teleport")
