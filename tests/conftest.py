import numpy as np
import pytest

from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.world.scene import load_scene, scenes_dir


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


@pytest.fixture(scope="session")
def panda_workspace(panda):
    """The panda_shelf workspace model on a reduced budget (11 000 labelled configurations, ~16 s),
    with the scene's start and goal as focus, as `fastron-ompl plan` trains it."""
    import dataclasses

    from fastron_ompl.models.training import train_model

    scene, robot, gt = panda
    settings = dataclasses.replace(scene.model, n_initial=5000, rounds=3, allowance=2000)
    return train_model(settings, robot, gt, np.random.default_rng(0), focus=np.vstack([scene.start, scene.goal]))
