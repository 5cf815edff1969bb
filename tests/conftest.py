import numpy as np
import pytest

from fastron_ompl.collision import GroundTruthChecker
from fastron_ompl.scene import load_scene, scenes_dir


@pytest.fixture(scope="session")
def planar2():
    scene = load_scene(scenes_dir() / "planar_2dof.yaml")
    robot = scene.build_robot()
    return scene, robot, GroundTruthChecker.from_scene(scene, robot)


@pytest.fixture(scope="session")
def planar4():
    scene = load_scene(scenes_dir() / "planar_4dof.yaml")
    robot = scene.build_robot()
    return scene, robot, GroundTruthChecker.from_scene(scene, robot)


@pytest.fixture(scope="session")
def panda():
    scene = load_scene(scenes_dir() / "panda_shelf.yaml")
    robot = scene.build_robot()
    return scene, robot, GroundTruthChecker.from_scene(scene, robot)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
