"""Scene files: robot, obstacles (with motion), planning problem, model settings.

Schema (YAML; every key is checked, unknown keys are errors)::

    name: panda_shelf                 # optional, defaults to the file stem
    seed: 0                           # optional; seeds random obstacle motion
    robot:
      name: ur5                       # a robot from example-robot-data (see ROBOTS), or
      urdf: planar_2dof.urdf          # a URDF path relative to the scene file
      package_dirs: [../my_pkgs]      # optional (urdf); where package:// URIs resolve (default: the
                                      # URDF's folder and its parents, and example-robot-data's share)
      srdf: my_robot.srdf             # optional (urdf); its disable_collisions pairs skip self-collision
      locked_joints: {panda_finger_joint1: 0.0}   # optional; joint name -> fixed value (replaces the
                                      # named robot's default, which locks its gripper)
      self_collision: false           # optional; true: also check link pairs (not adjacent, not SRDF-disabled)
    obstacles:
      - name: table                   # unique
        shape: box                    # box | sphere | cylinder | capsule
        size: [1.0, 0.6, 0.05]        # box: full extents x y z
        # radius: 0.1                 # sphere, cylinder, capsule
        # length: 0.3                 # cylinder, capsule (along the local z axis)
        position: [0.5, 0.0, 0.2]
        rpy: [0, 0, 0]                # optional
        motion: {type: static}        # optional; see fastron_ompl.motion.MOTION_TYPES
    problem:
      start: [...]                    # one value per (unlocked) joint, inside the joint limits
      goal: [...]
    model: {...}                      # optional; keys of ModelSettings
    sensor: {...}                     # optional; keys of SensorSettings (simulated observations)
    tracker: {...}                    # optional; keys of TrackerSettings (obstacle tracking)
"""
from __future__ import annotations

import dataclasses
import math
import site
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .errors import SceneError
from .motion import Motion, check_keys, get_number, get_vector, parse_motion
from .transforms import make_pose

SHAPES = {
    "box": {"size"},
    "sphere": {"radius"},
    "cylinder": {"radius", "length"},
    "capsule": {"radius", "length"},
}

# Fixed-base arms shipped by example-robot-data: name -> URDF and SRDF (under robots/; srdf None when
# none ships) and the joints locked by default (grippers). ``panda`` is the primitive (capsule) model;
# ``panda_mesh`` the same arm with its collision meshes.
ROBOTS = {
    "panda": {"urdf": "panda_description/urdf/panda_collision.urdf", "srdf": "panda_description/srdf/panda.srdf",
              "locked": {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}},
    "panda_mesh": {"urdf": "panda_description/urdf/panda.urdf", "srdf": "panda_description/srdf/panda.srdf",
                   "locked": {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}},
    "ur3": {"urdf": "ur_description/urdf/ur3_joint_limited_robot.urdf", "srdf": "ur_description/srdf/ur5.srdf",
            "locked": {}},
    "ur5": {"urdf": "ur_description/urdf/ur5_joint_limited_robot.urdf",
            "srdf": "ur_description/srdf/ur5_joint_limited_robot.srdf", "locked": {}},
    "ur10": {"urdf": "ur_description/urdf/ur10_joint_limited_robot.urdf", "srdf": "ur_description/srdf/ur5.srdf",
             "locked": {}},
    "xarm7": {"urdf": "xarm_description/urdf/xarm7.urdf", "srdf": "xarm_description/srdf/xarm7.srdf", "locked": {}},
    "z1": {"urdf": "z1_description/urdf/z1.urdf", "srdf": "z1_description/srdf/z1.srdf",
           "locked": {"jointGripper": 0.0}},
    "so100": {"urdf": "so_arm_description/urdf/so100.urdf", "srdf": None, "locked": {"gripper": 0.0}},
    "so101": {"urdf": "so_arm_description/urdf/so101.urdf", "srdf": None, "locked": {"gripper": 0.0}},
}


def example_robot_data_dir() -> Path:
    """The ``share/example-robot-data`` folder installed by the ``example-robot-data`` wheel."""
    candidates = list(sys.path)
    try:
        candidates += site.getsitepackages() + [site.getusersitepackages()]
    except AttributeError:  # virtualenvs without site.getsitepackages
        pass
    for base in candidates:
        d = Path(base) / "cmeel.prefix" / "share" / "example-robot-data"
        if (d / "robots").is_dir():
            return d
    raise SceneError("robot.name: example-robot-data is not installed (pip install example-robot-data)")


@dataclass
class ModelSettings:
    """Fastron hyperparameters and active-learning budget (DESIGN.md, 'The model')."""

    kernel: str = "rbf"              # rbf | rq
    features: str = "joint"          # joint | fk (FK kernel: stacked workspace points) | workspace
                                     # (one 3-D model per ball radius of a ball cover; gamma in 1/m^2)
    gamma: float = 10.0
    beta: float = 100.0
    max_updates: int = 5000
    max_support_points: int = 3000
    conflict_kernel: float = 1.0     # < 1: no new support point this similar to an opposite-label one (1 = off)
    n_initial: int = 10000           # uniform samples of the first fit
    allowance: int = 500             # labels per active-learning round
    rounds: int = 5                  # active-learning rounds after the first fit
    sigma: float = 0.1               # exploitation std-dev, in normalised joint units
    exploration: float = 0.5         # share of the allowance given to uniform exploration
    per_link: bool = False           # one model per rigid body of the arm, combined by OR
    split: str = "link"              # per_link parts: one per URDF link, or one per moving joint
    ball_spacing: float = 0.02       # m; workspace model: largest gap between the balls covering a primitive
    grid_spacing: float = 0.02       # m; workspace model: spacing of the grid its decision function is tabulated on
    label_margin: float = 0.0        # m; training labels call "collision" closer than this (conservative)
    recall: float = 0.0              # > 0: set the operating point for this held-out collision recall
    n_calibration: int = 5000        # labels spent on that held-out set
    posterior_samples: int = 300     # labelled configurations per weight-posterior fit of the replanning loop

    KINDS = {"kernel": {"rbf", "rq"}, "features": {"joint", "fk", "workspace"}, "split": {"link", "joint"}}


@dataclass
class SensorSettings:
    """Simulated obstacle sensor (used by tracking)."""

    rate: float = 10.0               # f_O, Hz
    position_noise: float = 0.01     # std-dev, m
    heading_noise: float | None = None  # std-dev, rad; None: heading not observed
    dropout: float = 0.0             # probability a frame is missing
    outlier: float = 0.0             # probability a frame is an outlier
    outlier_scale: float = 0.5       # outlier offset std-dev, m


@dataclass
class TrackerSettings:
    """Obstacle tracker (fastron_ompl.tracking). ``None``: taken from the obstacle's setpoint motion
    (the report assumes the obstacle dynamics known), else the defaults in ``tracking.py``."""

    rate: float = 10.0               # f_P, Hz: rate of predictions (and of horizon steps)
    time_constant: float | None = None   # tau of G(z), s
    speed_noise: float | None = None     # setpoint random-walk std-dev, (m/s)/sqrt(s)
    heading_noise: float | None = None   # rad/sqrt(s)
    altitude_noise: float | None = None  # m/sqrt(s)
    gate: float = 0.9999             # NIS gate: chi-square quantile above which an observation is rejected
    max_rejections: int = 5          # consecutive rejections after which the track restarts
    init_window: float = 0.5         # s of observations fitted to start a track
    cv_accel_noise: float = 0.5      # CV-KF baseline: white-noise acceleration std-dev, m/s^2


@dataclass
class Obstacle:
    name: str
    shape: str
    dims: dict                       # box: size (3,), else radius/length floats
    pose0: np.ndarray                # 4x4 world pose at t = 0
    motion: Motion

    def pose(self, t: float) -> np.ndarray:
        return self.motion.pose(t)

    @property
    def moving(self) -> bool:
        return self.motion.kind != "static"


@dataclass
class RobotSpec:
    urdf: Path
    locked_joints: dict
    package_dirs: list | None          # None: Robot.from_urdf's default search path
    self_collision: bool = False
    name: str | None = None
    srdf: Path | None = None


@dataclass
class Scene:
    name: str
    path: Path | None
    robot: RobotSpec
    obstacles: list[Obstacle]
    start: np.ndarray
    goal: np.ndarray
    model: ModelSettings = field(default_factory=ModelSettings)
    sensor: SensorSettings = field(default_factory=SensorSettings)
    seed: int = 0
    tracker: TrackerSettings = field(default_factory=TrackerSettings)

    def obstacle_poses(self, t: float) -> list[np.ndarray]:
        return [o.pose(t) for o in self.obstacles]

    def build_robot(self):
        """Load the robot model (pinocchio) and check the problem against its joints."""
        from .robot import Robot

        where = self.path or self.name
        try:
            robot = Robot.from_urdf(self.robot.urdf, locked_joints=self.robot.locked_joints,
                                    package_dirs=self.robot.package_dirs, srdf=self.robot.srdf,
                                    self_collision=self.robot.self_collision, name=self.robot.name)
        except SceneError as e:
            raise SceneError(f"{where}: {e}") from None
        for key in ("start", "goal"):
            q = getattr(self, key)
            if q.size != robot.nq:
                raise SceneError(f"{where}: problem.{key}: expected {robot.nq} joint values "
                                 f"({', '.join(robot.joint_names)}), got {q.size}")
            bad = np.flatnonzero((q < robot.lower) | (q > robot.upper))
            if bad.size:
                j = bad[0]
                raise SceneError(f"{where}: problem.{key}[{j}] ({robot.joint_names[j]}) = {q[j]} is outside "
                                 f"the joint limits [{robot.lower[j]}, {robot.upper[j]}]")
        return robot


def _parse_settings(cls, block, where):
    if block is None:
        return cls()
    names = {f.name for f in dataclasses.fields(cls)}
    check_keys(block, names, where)
    out = {}
    for f in dataclasses.fields(cls):
        if f.name not in block:
            continue
        v = block[f.name]
        kinds = getattr(cls, "KINDS", {}).get(f.name)
        if kinds is not None:
            if v not in kinds:
                raise SceneError(f"{where}.{f.name}: expected one of {sorted(kinds)}, got {v!r}")
            out[f.name] = v
        elif f.type in ("bool",):
            if not isinstance(v, bool):
                raise SceneError(f"{where}.{f.name}: expected true/false, got {v!r}")
            out[f.name] = v
        elif f.type in ("int",):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise SceneError(f"{where}.{f.name}: expected a non-negative integer, got {v!r}")
            out[f.name] = v
        elif v is None and "None" in str(f.type):
            out[f.name] = None
        else:
            out[f.name] = get_number(block, f.name, where, nonnegative=True)
    return cls(**out)


def _parse_obstacle(block, i, where, seed, names):
    w = f"{where}: obstacles[{i}]"
    if not isinstance(block, dict):
        raise SceneError(f"{w}: expected a mapping, got {block!r}")
    shape = block.get("shape")
    if shape not in SHAPES:
        raise SceneError(f"{w}.shape: expected one of {sorted(SHAPES)}, got {shape!r}")
    check_keys(block, {"name", "shape", "position", "rpy", "motion"} | SHAPES[shape], w)
    name = block.get("name", f"obstacle{i}")
    if not isinstance(name, str) or name in names:
        raise SceneError(f"{w}.name: must be a unique string, got {name!r}")
    names.add(name)
    dims = {}
    for key in sorted(SHAPES[shape]):
        if key == "size":
            dims["size"] = get_vector(block, "size", 3, w)
            if np.any(dims["size"] <= 0):
                raise SceneError(f"{w}.size: extents must be > 0, got {dims['size'].tolist()}")
        else:
            dims[key] = get_number(block, key, w, positive=True)
    pose0 = make_pose(get_vector(block, "position", 3, w), get_vector(block, "rpy", 3, w, default=(0, 0, 0)))
    motion = parse_motion(block.get("motion"), pose0, f"{w}.motion", seed)
    return Obstacle(name=name, shape=shape, dims=dims, pose0=pose0, motion=motion)


def _parse_robot(block, where, base_dir):
    w = f"{where}: robot"
    if block is None:
        raise SceneError(f"{w}: required (give robot.name or robot.urdf)")
    if not isinstance(block, dict):
        raise SceneError(f"{w}: expected a mapping, got {block!r}")
    check_keys(block, {"name", "urdf", "package_dirs", "srdf", "locked_joints", "self_collision"}, w)
    if ("name" in block) == ("urdf" in block):
        raise SceneError(f"{w}: give exactly one of 'name' or 'urdf'")
    if "name" in block:
        for key in ("package_dirs", "srdf"):
            if key in block:
                raise SceneError(f"{w}.{key}: only with robot.urdf (a named robot brings its own)")
        if block["name"] not in ROBOTS:
            raise SceneError(f"{w}.name: unknown robot {block['name']!r} (known: {', '.join(sorted(ROBOTS))})")
        entry = ROBOTS[block["name"]]
        share = example_robot_data_dir()
        urdf = share / "robots" / entry["urdf"]
        srdf = None if entry["srdf"] is None else share / "robots" / entry["srdf"]
        package_dirs = [share.parent]
        locked = dict(entry["locked"])
    else:
        if not isinstance(block["urdf"], str):
            raise SceneError(f"{w}.urdf: expected a path, got {block['urdf']!r}")
        urdf = (base_dir / block["urdf"]).resolve()
        if not urdf.is_file():
            raise SceneError(f"{w}.urdf: file not found: {urdf}")
        srdf = None
        if "srdf" in block:
            if not isinstance(block["srdf"], str):
                raise SceneError(f"{w}.srdf: expected a path, got {block['srdf']!r}")
            srdf = (base_dir / block["srdf"]).resolve()
            if not srdf.is_file():
                raise SceneError(f"{w}.srdf: file not found: {srdf}")
        package_dirs = None
        if "package_dirs" in block:
            pd = block["package_dirs"]
            if not isinstance(pd, list) or not all(isinstance(d, str) for d in pd):
                raise SceneError(f"{w}.package_dirs: expected a list of folder paths, got {pd!r}")
            package_dirs = [(base_dir / d).resolve() for d in pd]
            for k, d in enumerate(package_dirs):
                if not d.is_dir():
                    raise SceneError(f"{w}.package_dirs[{k}]: folder not found: {d}")
        locked = {}
    lj = block.get("locked_joints", None)
    if lj is not None:
        if not isinstance(lj, dict):
            raise SceneError(f"{w}.locked_joints: expected a mapping joint -> value, got {lj!r}")
        for k in lj:
            get_number(lj, k, f"{w}.locked_joints")
        locked = {str(k): float(v) for k, v in lj.items()}
    sc = block.get("self_collision", False)
    if not isinstance(sc, bool):
        raise SceneError(f"{w}.self_collision: expected true/false, got {sc!r}")
    return RobotSpec(urdf=urdf, locked_joints=locked, package_dirs=package_dirs, self_collision=sc,
                     name=block.get("name"), srdf=srdf)


def scene_from_dict(data: dict, path: Path | None = None) -> Scene:
    """Validate a scene mapping (as read from YAML). ``path`` names the file in errors."""
    where = str(path) if path is not None else "<scene>"
    if not isinstance(data, dict):
        raise SceneError(f"{where}: expected a mapping at the top level")
    check_keys(data, {"name", "seed", "robot", "obstacles", "problem", "model", "sensor", "tracker"}, where)
    base_dir = path.parent if path is not None else Path.cwd()
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise SceneError(f"{where}: seed: expected an integer, got {seed!r}")
    robot = _parse_robot(data.get("robot"), where, base_dir)
    obs_blocks = data.get("obstacles", [])
    if not isinstance(obs_blocks, list):
        raise SceneError(f"{where}: obstacles: expected a list")
    names: set = set()
    obstacles = [_parse_obstacle(b, i, where, seed * 1000 + i, names) for i, b in enumerate(obs_blocks)]
    prob = data.get("problem")
    if prob is None:
        raise SceneError(f"{where}: problem: required (start, goal)")
    check_keys(prob, {"start", "goal"}, f"{where}: problem")
    qs = {}
    for key in ("start", "goal"):
        if key not in prob:
            raise SceneError(f"{where}: problem.{key}: required")
        try:
            q = np.asarray(prob[key], dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise SceneError(f"{where}: problem.{key}: expected a list of numbers, got {prob[key]!r}") from None
        if not np.all(np.isfinite(q)):
            raise SceneError(f"{where}: problem.{key}: non-finite value in {prob[key]!r}")
        qs[key] = q
    model = _parse_settings(ModelSettings, data.get("model"), f"{where}: model")
    if model.posterior_samples < 10:
        raise SceneError(f"{where}: model.posterior_samples: expected an integer >= 10, got {model.posterior_samples}")
    if not 0.0 < model.conflict_kernel <= 1.0:
        raise SceneError(f"{where}: model.conflict_kernel: expected a number in (0, 1], got {model.conflict_kernel}")
    for key in ("ball_spacing", "grid_spacing"):
        if not getattr(model, key) > 0:
            raise SceneError(f"{where}: model.{key}: expected a distance > 0 in metres, got {getattr(model, key)}")
    if model.features == "workspace" and model.kernel != "rbf":
        raise SceneError(f"{where}: model.kernel: the workspace model needs 'rbf', got {model.kernel!r}")
    if model.features == "workspace" and model.per_link:
        raise SceneError(f"{where}: model.per_link: the workspace model is already one model per ball radius; "
                         "leave per_link false")
    sensor = _parse_settings(SensorSettings, data.get("sensor"), f"{where}: sensor")
    tracker = _parse_settings(TrackerSettings, data.get("tracker"), f"{where}: tracker")
    name = data.get("name", path.stem if path is not None else "scene")
    return Scene(name=str(name), path=path, robot=robot, obstacles=obstacles, start=qs["start"],
                 goal=qs["goal"], model=model, sensor=sensor, seed=seed, tracker=tracker)


def load_scene(path) -> Scene:
    """Read and validate a scene file. Errors name the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: scene file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise SceneError(f"{path}: not valid YAML: {e}") from None
    return scene_from_dict(data, path)


def scenes_dir() -> Path:
    """The ``scenes/`` folder shipped with the project."""
    return Path(__file__).resolve().parent.parent / "scenes"
