"""fastron-ompl: a learned, probabilistic collision checker (Fastron) for OMPL planners among moving,
noisily observed obstacles.

The public API, floor by floor (each sub-package imports only the ones before it)::

    import fastron_ompl as f
    scene = f.load_scene("panda_shelf")             # a shipped scene by name, or a path
    robot = scene.build_robot()
    gt = f.GroundTruthChecker.from_scene(scene, robot)
    model = f.train_model(scene.model, robot, gt, np.random.default_rng(0))
    res = f.plan(robot, model, scene.start, scene.goal, p_max=0.05, seed=0, gt_checker=gt)

Names are imported on first use, so ``import fastron_ompl`` (and ``fastron-ompl --help``) stays fast.
"""
from __future__ import annotations

import importlib

from fastron_ompl.errors import InputError, SceneError

__version__ = "0.1.0"

# public name -> module that defines it
_API = {
    # world: scenes
    "Scene": "fastron_ompl.world.scene",
    "load_scene": "fastron_ompl.world.scene",
    "scenes_dir": "fastron_ompl.world.scene",
    # geometry: the robot and the exact checks
    "Robot": "fastron_ompl.geometry.robot",
    "ROBOTS": "fastron_ompl.geometry.robot",
    "GroundTruthChecker": "fastron_ompl.geometry.collision",
    "ExactBallChecker": "fastron_ompl.geometry.exact_balls",
    # models
    "CollisionModel": "fastron_ompl.models.base",
    "Fastron": "fastron_ompl.models.fastron",
    "PerLinkFastron": "fastron_ompl.models.per_link",
    "WorkspaceFastron": "fastron_ompl.models.workspace",
    "make_model": "fastron_ompl.models.training",
    "train_model": "fastron_ompl.models.training",
    "save_model": "fastron_ompl.models.io",
    "load_model": "fastron_ompl.models.io",
    # probabilities
    "ProbabilisticFastron": "fastron_ompl.probabilistic.laplace",
    "TrackedDistanceModel": "fastron_ompl.probabilistic.distance_field",
    "MonteCarloOracle": "fastron_ompl.probabilistic.oracle",
    # tracking
    "SceneTracker": "fastron_ompl.tracking.ukf",
    "TrackedWorld": "fastron_ompl.tracking.worlds",
    "TruthWorld": "fastron_ompl.tracking.worlds",
    # the OMPL plugin
    "ProbabilisticValidityChecker": "fastron_ompl.ompl_adapters",
    "BatchedMotionValidator": "fastron_ompl.ompl_adapters",
    "RiskAwareObjective": "fastron_ompl.path_risk",
    "path_risk_bound": "fastron_ompl.path_risk",
    # planning and the replanning loop
    "plan": "fastron_ompl.planners.setup",
    "PlanResult": "fastron_ompl.planners.setup",
    "ReplanningLoop": "fastron_ompl.planners.replanning",
    "LoopSettings": "fastron_ompl.planners.replanning",
    "simulate_episode": "fastron_ompl.planners.execution",
}

__all__ = ["InputError", "SceneError", "__version__", *_API]


def __getattr__(name: str):
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'fastron_ompl' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value          # the next access skips this function
    return value


def __dir__():
    return sorted(__all__)
