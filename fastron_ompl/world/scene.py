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
        shape: box                    # box | sphere | cylinder | capsule | points
        size: [1.0, 0.6, 0.05]        # box: full extents x y z
        # radius: 0.1                 # sphere, cylinder, capsule
        # length: 0.3                 # cylinder, capsule (along the local z axis)
        # file: cloud.npz             # points: .npz with `points` (K, 3), .npy (K, 3) or .ply, in the obstacle
        # point_radius: 0.005         #   frame, relative to the scene file; each point a ball of this radius
        position: [0.5, 0.0, 0.2]     # optional for points (default: the world origin)
        rpy: [0, 0, 0]                # optional
        motion: {type: static}        # optional; see fastron_ompl.world.motion.MOTION_TYPES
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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from fastron_ompl.errors import SceneError
from fastron_ompl.geometry.robot import ROBOTS, example_robot_data_dir
from fastron_ompl.geometry.transforms import make_pose
from fastron_ompl.validation import LABEL_SOURCES, SETTING_BOUNDS, check_setting
from fastron_ompl.world.motion import Motion, _all_numbers, _is_number, check_keys, get_number, get_vector, parse_motion

SHAPES = {
    "box": {"size"},
    "sphere": {"radius"},
    "cylinder": {"radius", "length"},
    "capsule": {"radius", "length"},
    "points": {"file", "point_radius"},   # dims: {"points": (K, 3) in the obstacle frame, "radius": float}
}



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
    mesh_tolerance: float = 0.0      # m; > 0 and the arm has collision meshes: the workspace model covers its
                                     # meshes, boxes and cylinders tightly (every ball within this of the solid),
                                     # queried as a two-level ball tree (workspace.ball_tree)
    label_margin: float = 0.0        # m; training labels call "collision" closer than this (conservative)
    recall: float = 0.0              # > 0: set the operating point for this held-out collision recall
    n_calibration: int = 5000        # labels spent on that held-out set
    posterior_samples: int = 300     # labelled configurations per weight-posterior fit of the replanning loop
    labels: str = "auto"             # training label source: auto (exact balls for the workspace model, coal
                                     # otherwise) | coal | exact-balls (fastron_ompl.models.training.label_source)

    KINDS = {"kernel": {"rbf", "rq"}, "features": {"joint", "fk", "workspace"}, "split": {"link", "joint"},
             "labels": set(LABEL_SOURCES)}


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
    """Obstacle tracker (fastron_ompl.tracking.ukf). ``None``: taken from the obstacle's setpoint motion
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
    dims: dict                       # box: size (3,); points: points (K, 3) and radius; else radius/length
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
        from fastron_ompl.geometry.robot import Robot

        where = self.path or self.name
        try:
            robot = Robot.from_urdf(self.robot.urdf, locked_joints=self.robot.locked_joints,
                                    package_dirs=self.robot.package_dirs, srdf=self.robot.srdf,
                                    self_collision=self.robot.self_collision, name=self.robot.name)
        except SceneError as e:
            raise SceneError(f"{where}: {e}") from None
        except (ValueError, RuntimeError, OSError, IndexError) as e:   # pinocchio on a file that is not a URDF
            raise SceneError(f"{where}: robot.urdf: {self.robot.urdf} is not a loadable URDF "
                             f"({type(e).__name__}: {str(e).strip()[:200]})") from None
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


# ---------------------------------------------------------------------- physical bounds (a layer before parsing)

MAX_SEED = 2**62
# obstacle and motion fields -> (low, high) of every value (m, rad, s, m/s, rad/s); checked on the
# raw mapping before the parsers build anything, so no motion is simulated with absurd numbers
OBSTACLE_BOUNDS = {
    "position": (-1e3, 1e3), "rpy": (-1e3, 1e3), "size": (1e-6, 1e3), "radius": (1e-6, 1e3), "length": (1e-6, 1e3),
}
MOTION_BOUNDS = {
    "velocity": (-100.0, 100.0), "angular_velocity": (-100.0, 100.0),
    "speed": (0.0, 100.0), "heading": (-1e3, 1e3), "altitude": (-1e3, 1e3),
    "time_constant": (1e-3, 1e3), "speed_noise": (0.0, 100.0), "heading_noise": (0.0, 100.0),
    "altitude_noise": (0.0, 100.0), "speed_limits": (0.0, 100.0), "step": (1e-4, 1.0),
    "points": (-1e3, 1e3), "times": (0.0, 1e6),
}
CHANGE_BOUNDS = {"t": (0.0, 1e6), "speed": (0.0, 100.0), "heading": (-1e3, 1e3), "altitude": (-1e3, 1e3)}
MAX_OBSTACLES = 1000
MAX_WAYPOINTS = 10_000
MAX_CHANGES = 100_000


def _check_range(value, lo, hi, where):
    """Every number in ``value`` (a number or a (nested) list of numbers) within [lo, hi]; values of
    other kinds are left to the parser's own type checks."""
    vals = value if isinstance(value, (list, tuple)) else [value]
    for v in vals:
        if isinstance(v, (list, tuple)):
            _check_range(v, lo, hi, where)
        elif _is_number(v) and math.isfinite(v) and not (lo <= float(v) <= hi):   # non-finite: the parser's error
            raise SceneError(f"{where}: {v!r} is outside the allowed range [{lo:g}, {hi:g}]")


def check_physical(data: dict, where: str) -> None:
    """Physical bounds of the obstacle and motion fields of a raw scene mapping (each error names
    the field and the allowed range); counts of obstacles, waypoints and changes bounded too."""
    obs = data.get("obstacles")
    if not isinstance(obs, list):
        return
    if len(obs) > MAX_OBSTACLES:
        raise SceneError(f"{where}: obstacles: {len(obs)} obstacles, at most {MAX_OBSTACLES}")
    for i, b in enumerate(obs):
        if not isinstance(b, dict):
            continue
        w = f"{where}: obstacles[{i}]"
        for key, (lo, hi) in OBSTACLE_BOUNDS.items():
            if key in b:
                _check_range(b[key], lo, hi, f"{w}.{key}")
        m = b.get("motion")
        if not isinstance(m, dict):
            continue
        for key, (lo, hi) in MOTION_BOUNDS.items():
            if key in m:
                _check_range(m[key], lo, hi, f"{w}.motion.{key}")
        if isinstance(m.get("points"), list) and len(m["points"]) > MAX_WAYPOINTS:
            raise SceneError(f"{w}.motion.points: {len(m['points'])} waypoints, at most {MAX_WAYPOINTS}")
        changes = m.get("changes")
        if isinstance(changes, list):
            if len(changes) > MAX_CHANGES:
                raise SceneError(f"{w}.motion.changes: {len(changes)} changes, at most {MAX_CHANGES}")
            for j, c in enumerate(changes):
                if isinstance(c, dict):
                    for key, (lo, hi) in CHANGE_BOUNDS.items():
                        if key in c:
                            _check_range(c[key], lo, hi, f"{w}.motion.changes[{j}].{key}")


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
            if not isinstance(v, str) or v not in kinds:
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
    # physical bounds of each setting (fastron_ompl.validation.SETTING_BOUNDS), naming the range
    section = where.rsplit(": ", 1)[-1]
    for name, v in out.items():
        key = name if f"{section}.{name}" not in SETTING_BOUNDS else f"{section}.{name}"
        if key in SETTING_BOUNDS:
            check_setting(key, v, f"{where}.{name}", SceneError)
    return cls(**out)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _read_ply(path: Path, w: str) -> np.ndarray:
    """x, y, z of the vertices of a PLY file (ascii or binary, vertex the first element, scalar
    properties), as a depth camera's tools write it."""
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            raise SceneError(f"{w}: not a PLY file (no 'ply' magic line)")
        fmt, n, props, element = None, None, [], None
        for _ in range(1000):
            line = f.readline()
            if not line:
                raise SceneError(f"{w}: PLY header has no 'end_header'")
            words = line.decode("ascii", "replace").split()
            if not words or words[0] in ("comment", "obj_info"):
                continue
            if words[0] == "end_header":
                break
            if words[0] == "format" and len(words) >= 2:
                fmt = words[1]
            elif words[0] == "element" and len(words) == 3:
                element = words[1]
                if element == "vertex":
                    n = int(words[2]) if words[2].isdigit() else None
                elif n is None:
                    raise SceneError(f"{w}: PLY: the 'vertex' element must come first, got {element!r}")
            elif words[0] == "property" and element == "vertex":
                if len(words) != 3 or words[1] not in _PLY_TYPES:
                    raise SceneError(f"{w}: PLY: unsupported vertex property {' '.join(words[1:])!r}")
                props.append((words[2], _PLY_TYPES[words[1]]))
        names = [nm for nm, _ in props]
        if n is None or not {"x", "y", "z"} <= set(names):
            raise SceneError(f"{w}: PLY: needs an 'element vertex N' with properties x, y, z")
        if fmt == "ascii":
            rows = [r.split() for r in f.read().splitlines()[:n]]     # bounded by the file, not by n
            if len(rows) < n or any(len(r) < len(props) for r in rows):
                raise SceneError(f"{w}: PLY: fewer than {n} complete vertex lines")
            table = np.array([r[:len(props)] for r in rows], dtype=float).reshape(n, len(props))
            return table[:, [names.index(c) for c in "xyz"]]
        if fmt not in ("binary_little_endian", "binary_big_endian"):
            raise SceneError(f"{w}: PLY: unknown format {fmt!r}")
        end = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(nm, end + t) for nm, t in props])
        data = np.frombuffer(f.read(dt.itemsize * n), dtype=dt)
        if len(data) != n:
            raise SceneError(f"{w}: PLY: file ends after {len(data)} of {n} vertices")
        return np.column_stack([data[c] for c in "xyz"])


def load_cloud(path: Path, where: str) -> np.ndarray:
    """Points (K, 3) float64 from a ``.npz`` (array ``points``), ``.npy`` or ``.ply`` file (vertex x, y,
    z); any defect -> one SceneError naming the file and the field."""
    import zipfile

    w = f"{where}.file ({path})"
    if not path.is_file():
        raise SceneError(f"{w}: point-cloud file not found")
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".npy", ".ply"):
        raise SceneError(f"{w}: expected a .npz (with an array 'points'), .npy or .ply file, "
                         f"got {suffix or 'no suffix'!r}")
    try:
        if suffix == ".ply":
            raw = _read_ply(path, w)
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                if "points" not in z.files:
                    raise SceneError(f"{w}: no array 'points' in the .npz (has: {', '.join(z.files) or 'nothing'})")
                raw = z["points"]
        else:
            raw = np.load(path, allow_pickle=False)
            if not isinstance(raw, np.ndarray):
                raise SceneError(f"{w}: expected one array of points, got {type(raw).__name__}")
    except SceneError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:  # truncated, not numpy, pickled objects
        raise SceneError(f"{w}: not a readable {suffix} file ({type(e).__name__}: {e})") from None
    field = {".npz": "points", ".npy": "array", ".ply": "vertex"}[suffix]
    if raw.dtype.kind not in "fiu":
        raise SceneError(f"{w}: {field}: expected numbers, got dtype {raw.dtype}")
    if raw.ndim != 2 or raw.shape[1] != 3:
        raise SceneError(f"{w}: {field}: expected shape (K, 3), got {raw.shape}")
    if raw.shape[0] == 0:
        raise SceneError(f"{w}: {field}: the cloud is empty")
    pts = np.ascontiguousarray(raw, dtype=float)
    bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if bad.size:
        raise SceneError(f"{w}: {field}: {bad.size} non-finite point(s), the first at row {bad[0]}")
    return pts


def _parse_points(block, w, base_dir) -> dict:
    f = block.get("file")
    if not isinstance(f, str) or not f:
        raise SceneError(f"{w}.file: expected a file name (relative to the scene file), got {f!r}")
    radius = get_number(block, "point_radius", w, positive=True)
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    return {"points": load_cloud((base / f).resolve(), w), "radius": radius}


def _parse_obstacle(block, i, where, seed, names, base_dir=None):
    w = f"{where}: obstacles[{i}]"
    if not isinstance(block, dict):
        raise SceneError(f"{w}: expected a mapping, got {block!r}")
    shape = block.get("shape")
    if not isinstance(shape, str) or shape not in SHAPES:
        raise SceneError(f"{w}.shape: expected one of {sorted(SHAPES)}, got {shape!r}")
    check_keys(block, {"name", "shape", "position", "rpy", "motion"} | SHAPES[shape], w)
    name = block.get("name", f"obstacle{i}")
    if not isinstance(name, str) or name in names:
        raise SceneError(f"{w}.name: must be a unique string, got {name!r}")
    names.add(name)
    dims = {}
    for key in sorted(SHAPES[shape]) if shape != "points" else ():
        if key == "size":
            dims["size"] = get_vector(block, "size", 3, w)
            if np.any(dims["size"] <= 0):
                raise SceneError(f"{w}.size: extents must be > 0, got {dims['size'].tolist()}")
        else:
            dims[key] = get_number(block, key, w, positive=True)
    if shape == "points":
        dims = _parse_points(block, w, base_dir)
    position = get_vector(block, "position", 3, w, default=(0, 0, 0) if shape == "points" else None)
    pose0 = make_pose(position, get_vector(block, "rpy", 3, w, default=(0, 0, 0)))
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
        if not isinstance(block["name"], str) or block["name"] not in ROBOTS:
            raise SceneError(f"{w}.name: unknown robot {block['name']!r} (known: {', '.join(sorted(ROBOTS))})")
        entry = ROBOTS[block["name"]]
        share = example_robot_data_dir()
        urdf = share / "robots" / entry["urdf"]
        srdf = None if entry["srdf"] is None else share / "robots" / entry["srdf"]
        package_dirs = [share.parent]
        locked = dict(entry["locked"])
    else:
        if not isinstance(block["urdf"], str) or not block["urdf"]:
            raise SceneError(f"{w}.urdf: expected a file path, got {block['urdf']!r}")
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
    check_physical(data, where)
    base_dir = path.parent if path is not None else Path.cwd()
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or abs(seed) > MAX_SEED:
        raise SceneError(f"{where}: seed: expected an integer in [-{MAX_SEED}, {MAX_SEED}], got {seed!r}")
    if "name" in data and not (isinstance(data["name"], str) and data["name"]):
        raise SceneError(f"{where}: name: expected a non-empty string, got {data['name']!r}")
    robot = _parse_robot(data.get("robot"), where, base_dir)
    obs_blocks = data.get("obstacles", [])
    if not isinstance(obs_blocks, list):
        raise SceneError(f"{where}: obstacles: expected a list")
    names: set = set()
    obstacles = [_parse_obstacle(b, i, where, seed * 1000 + i, names, base_dir) for i, b in enumerate(obs_blocks)]
    prob = data.get("problem")
    if prob is None:
        raise SceneError(f"{where}: problem: required (start, goal)")
    check_keys(prob, {"start", "goal"}, f"{where}: problem")
    qs = {}
    for key in ("start", "goal"):
        if key not in prob:
            raise SceneError(f"{where}: problem.{key}: required")
        if not _all_numbers(prob[key]):
            raise SceneError(f"{where}: problem.{key}: expected a list of numbers, got {prob[key]!r}")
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
    """Read and validate a scene file. Errors name the file and the field.

    The file is read within bounds (:data:`MAX_SCENE_BYTES`, UTF-8, nesting depth
    :data:`MAX_YAML_DEPTH`, :data:`MAX_YAML_NODES` nodes with aliases expanded, no duplicate keys):
    whatever it holds, the answer is a Scene or a SceneError, quickly. ``path`` may name a shipped
    scene instead (``load_scene("panda_shelf")``, see :func:`resolve_scene`)."""
    path = resolve_scene(path)
    if not path.is_file():
        raise SceneError(f"{path}: scene file not found")
    return scene_from_dict(read_yaml(path), path)


# ---------------------------------------------------------------------- bounded YAML reading

MAX_SCENE_BYTES = 1 << 20     # a scene is a few kB; a URDF is a separate file
MAX_YAML_DEPTH = 32           # nesting of mappings and lists
MAX_YAML_NODES = 100_000      # nodes once aliases are expanded (a "billion laughs" file has 1e9)


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader that refuses duplicate keys."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                dup = key in seen
                seen.add(key)
            except TypeError:
                raise SceneError(f"line {key_node.start_mark.line + 1}: a mapping key must be a plain value, "
                                 f"got {type(key).__name__}") from None
            if dup:
                raise SceneError(f"line {key_node.start_mark.line + 1}: duplicate key {key!r}")
        return super().construct_mapping(node, deep=deep)


def _expanded_size(root) -> int:
    """Nodes of the document with every alias expanded, stopping once past MAX_YAML_NODES (aliases
    share their anchor's node object: memoised per node, so this costs one pass over the file's
    own nodes); also enforces MAX_YAML_DEPTH."""
    memo: dict[int, int] = {}
    active: set[int] = set()        # nodes whose children are being counted (a cycle leads back here)
    stack = [(root, 0, False)]
    while stack:
        node, depth, done = stack.pop()
        if id(node) in memo and not done:
            continue
        if depth > MAX_YAML_DEPTH:
            raise SceneError(f"line {node.start_mark.line + 1}: nested deeper than {MAX_YAML_DEPTH} levels")
        if isinstance(node, yaml.ScalarNode):
            memo[id(node)] = 1
            continue
        children = [c for kv in node.value for c in kv] if isinstance(node, yaml.MappingNode) else list(node.value)
        if done:
            active.discard(id(node))
            n = 1 + sum(memo.get(id(c), 1) for c in children)
            memo[id(node)] = min(n, MAX_YAML_NODES + 1)
            continue
        if any(id(c) in active or c is node for c in children):
            raise SceneError(f"line {node.start_mark.line + 1}: an alias refers to a value that contains it")
        active.add(id(node))
        memo[id(node)] = 1          # in progress
        stack.append((node, depth, True))
        stack.extend((c, depth + 1, False) for c in children if id(c) not in memo)
    return memo[id(root)]


def read_yaml(path):
    """The YAML document of ``path``, bounded as described in :func:`load_scene`."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_SCENE_BYTES:
            raise SceneError(f"{path}: {size} bytes, more than a scene file's {MAX_SCENE_BYTES} (is it a scene?)")
        raw = path.read_bytes()[:MAX_SCENE_BYTES + 1]
    except OSError as e:
        raise SceneError(f"{path}: cannot read the scene file ({e.strerror or e})") from None
    if len(raw) > MAX_SCENE_BYTES:
        raise SceneError(f"{path}: more than {MAX_SCENE_BYTES} bytes (is it a scene?)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(f"{path}: not a UTF-8 text file (byte {e.start}: {raw[e.start:e.start + 1]!r})") from None
    if "\x00" in text:
        raise SceneError(f"{path}: not a text file (NUL byte)")
    # the depth of brackets is bounded before the parser (it recurses once per level)
    depth = best = 0
    for ch in text:
        if ch in "[{":
            depth += 1
            best = max(best, depth)
        elif ch in "]}":
            depth = max(0, depth - 1)
    if best > MAX_YAML_DEPTH:
        raise SceneError(f"{path}: brackets nested deeper than {MAX_YAML_DEPTH} levels")
    loader = _BoundedLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_size(node) > MAX_YAML_NODES:
            raise SceneError(f"more than {MAX_YAML_NODES} values once aliases are expanded "
                             "(anchors and aliases repeat too much)")
        return loader.construct_document(node)
    except SceneError as e:
        raise SceneError(f"{path}: {e}") from None
    except yaml.YAMLError as e:
        raise SceneError(f"{path}: not valid YAML: {e}") from None
    except RecursionError:
        raise SceneError(f"{path}: nested too deeply") from None
    finally:
        loader.dispose()


def scenes_dir() -> Path:
    """The folder of the shipped scenes: the package data ``fastron_ompl.scenes`` of an installed
    wheel, or (in a checkout, where ``fastron_ompl.scenes`` maps to ``scenes/``) that folder."""
    import importlib.util

    spec = importlib.util.find_spec("fastron_ompl.scenes")
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return Path(__file__).resolve().parents[2] / "scenes"   # a checkout that is not installed


def resolve_scene(name) -> Path:
    """The scene file ``name`` names: a path to a file, else a shipped scene by name (``panda_shelf``
    or ``panda_shelf.yaml``); a name that is neither comes back as given, for :func:`load_scene` to
    report."""
    p = Path(name)
    if p.is_file():
        return p
    for cand in (scenes_dir() / name, scenes_dir() / f"{name}.yaml"):
        if cand.is_file():
            return cand
    return p  # load_scene reports the missing file
