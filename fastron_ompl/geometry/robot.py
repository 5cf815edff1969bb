"""Robot kinematics: pinocchio model, batched forward kinematics of collision primitives, point Jacobians.

The hot paths (FK of a batch of configurations, Jacobians of points fixed on links) are vectorised
numpy over the batch, built from the pinocchio model's joint placements; pinocchio itself is the
reference the tests compare against (to 1e-12).
"""
from __future__ import annotations

import site
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import pinocchio as pin

from fastron_ompl.errors import InputError, SceneError
from fastron_ompl.geometry import kinematics
from fastron_ompl.validation import as_batch

_AXES = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}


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
class Primitive:
    """One collision primitive of the robot: shape, dims, parent joint, placement in that joint."""

    name: str
    shape: str          # sphere | box | cylinder | capsule | mesh
    dims: dict          # sphere: radius; box: size (full); cylinder/capsule: radius, length;
                        # mesh: vertices (V, 3) in the geometry frame (as coal loaded them, scale
                        # applied), path (the mesh file), bvh (coal's model); see mesh_triangles
    joint: int          # parent joint index in the pinocchio model (0 = fixed base)
    link: str           # parent link (frame) name
    placement: np.ndarray  # 4x4, in the parent joint frame
    geom_index: int     # index in the pinocchio GeometryModel


def _primitive_of(gobj, model, index) -> Primitive:
    import coal

    g = gobj.geometry
    dims: dict                    # per shape, see Primitive.dims
    if isinstance(g, coal.Sphere):
        shape, dims = "sphere", {"radius": float(g.radius)}
    elif isinstance(g, coal.Box):
        shape, dims = "box", {"size": 2.0 * np.asarray(g.halfSide, dtype=float)}
    elif isinstance(g, coal.Capsule):
        shape, dims = "capsule", {"radius": float(g.radius), "length": 2.0 * float(g.halfLength)}
    elif isinstance(g, coal.Cylinder):
        shape, dims = "cylinder", {"radius": float(g.radius), "length": 2.0 * float(g.halfLength)}
    elif isinstance(g, coal.BVHModelBase) and g.num_tris > 0:
        shape, dims = "mesh", {"vertices": np.array(g.vertices(), dtype=float), "path": str(gobj.meshPath),
                               "bvh": g}
    else:
        raise SceneError(f"robot geometry {gobj.name}: unsupported collision shape {type(g).__name__} "
                         "(use sphere, box, cylinder or capsule primitives, or STL/DAE/OBJ meshes)")
    return Primitive(name=gobj.name, shape=shape, dims=dims, joint=int(gobj.parentJoint),
                     link=model.frames[gobj.parentFrame].name, placement=gobj.placement.homogeneous.copy(),
                     geom_index=index)


class Robot:
    """A fixed-base serial (tree) arm with 1-DOF revolute/prismatic joints.

    Attributes: ``model`` / ``geom_model`` (pinocchio, collision geometry), ``nq``, ``joint_names``,
    ``lower`` / ``upper`` (joint limits), ``velocity_limit``, ``primitives`` (list of Primitive).
    """

    # set by from_urdf only (other robots lack them: read with getattr)
    urdf: Path
    package_dirs: list[str]
    srdf: Path | None
    disabled_pairs: set[frozenset[str]]

    def __init__(self, model: pin.Model, geom_model: pin.GeometryModel, name: str = "robot"):
        self.model = model
        self.geom_model = geom_model
        self.name = name
        self.data = model.createData()
        if model.nq != model.nv:
            raise SceneError(f"robot {name}: only 1-DOF revolute/prismatic joints are supported "
                             f"(nq={model.nq}, nv={model.nv})")
        self.nq = model.nq
        self.joint_names = [model.names[i] for i in range(1, model.njoints)]
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            raise SceneError(f"robot {name}: every joint needs finite position limits in the URDF")
        self.velocity_limit = np.array(model.velocityLimit, dtype=float)
        self.parents = [int(p) for p in model.parents]
        self._kind: list[tuple[str, np.ndarray] | None] = [None]   # per joint: ('R'|'P', axis); base None
        self._M_R = [np.eye(3)]
        self._M_t = [np.zeros(3)]
        self._idx_q = [-1]
        for i in range(1, model.njoints):
            j = model.joints[i]
            short = j.shortname()
            if short.startswith("JointModelR") and short[-1] in _AXES and len(short) == len("JointModelRX"):
                kind = ("R", _AXES[short[-1]])
            elif short == "JointModelRevoluteUnaligned":
                kind = ("R", np.asarray(j.extract().axis, dtype=float))
            elif short.startswith("JointModelP") and short[-1] in _AXES and len(short) == len("JointModelPX"):
                kind = ("P", _AXES[short[-1]])
            elif short == "JointModelPrismaticUnaligned":
                kind = ("P", np.asarray(j.extract().axis, dtype=float))
            else:
                raise SceneError(f"robot {name}: joint {model.names[i]} has unsupported type {short}")
            self._kind.append(kind)
            M = model.jointPlacements[i]
            self._M_R.append(np.array(M.rotation))
            self._M_t.append(np.array(M.translation))
            self._idx_q.append(int(j.idx_q))
        self.njoints = model.njoints
        # flat arrays for the compiled FK loop
        self._fk_arrays = (np.array(self.parents, dtype=np.int64),
                           np.array([k is not None and k[0] == "R" for k in self._kind]),
                           np.array([np.zeros(3) if k is None else k[1] for k in self._kind]),
                           np.array(self._M_R), np.array(self._M_t), np.array(self._idx_q, dtype=np.int64))
        self.primitives = [_primitive_of(g, model, k) for k, g in enumerate(geom_model.geometryObjects)]
        self.self_collision = False
        self.self_pairs = np.zeros((0, 2), dtype=np.int64)
        # ancestors[i]: joints on the path from the base to joint i (inclusive), base excluded
        self.ancestors = []
        for i in range(self.njoints):
            chain, k = [], i
            while k > 0:
                chain.append(k)
                k = self.parents[k]
            self.ancestors.append(chain[::-1])

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(cls, urdf, locked_joints: dict | None = None, package_dirs=None, srdf=None,
                  self_collision: bool = False, name: str | None = None) -> Robot:
        """Load a URDF's kinematics and collision geometry (primitives and STL/DAE/OBJ meshes).

        ``package_dirs``: folders that ``package://`` URIs resolve against; default
        :func:`default_package_dirs` (the URDF's folder and its parents, and example-robot-data's
        share). ``srdf``: its ``disable_collisions`` pairs are left out of self-collision, which
        ``self_collision`` turns on (:meth:`set_self_collision`). Errors name the file or field.
        """
        urdf = Path(urdf)
        if not urdf.is_file():
            raise SceneError(f"robot.urdf: file not found: {urdf}")
        if package_dirs is None:
            pkg = default_package_dirs(urdf)
        else:
            pkg = [Path(p) for p in package_dirs]
            for k, d in enumerate(pkg):
                if not d.is_dir():
                    raise SceneError(f"robot.package_dirs[{k}]: folder not found: {d}")
        model, geom = _build_models(urdf, [str(p) for p in pkg])
        locked_joints = dict(locked_joints or {})
        if locked_joints:
            q_ref = pin.neutral(model)
            ids = []
            for jname, value in locked_joints.items():
                if not model.existJointName(jname):
                    raise SceneError(f"robot.locked_joints: no joint named {jname!r} in {urdf.name} "
                                     f"(joints: {', '.join(model.names[1:])})")
                jid = model.getJointId(jname)
                q_ref[model.joints[jid].idx_q] = value
                ids.append(jid)
                # a link named like the joint (the SO-100's "gripper") makes buildReducedModel's
                # frame look-up ambiguous: that link's frame becomes "<name> (link)"
                for i, f in enumerate(model.frames):
                    if f.name == jname and f.type != pin.FrameType.JOINT:
                        f.name = f"{jname} (link)"
                        model.frames[i] = f
            model, geom = pin.buildReducedModel(model, geom, ids, q_ref)
        robot = cls(model, geom, name=name or urdf.stem)
        robot.urdf = urdf
        robot.package_dirs = [str(p) for p in pkg]
        robot.srdf = None if srdf is None else Path(srdf)
        robot.disabled_pairs = set() if srdf is None else read_srdf_disabled(srdf)
        robot.set_self_collision(self_collision)
        return robot

    def visual_model(self):
        """The URDF's visual geometry on this (reduced) model, for drawing; None when the robot was
        not loaded from a URDF, has no visual geometry, or pinocchio cannot attach it."""
        if not hasattr(self, "_visual"):
            self._visual = None
            if getattr(self, "urdf", None) is not None:
                try:
                    gm = pin.buildGeomFromUrdf(self.model, str(self.urdf), pin.VISUAL,
                                               package_dirs=self.package_dirs)
                    self._visual = gm if len(gm.geometryObjects) else None
                except (OSError, ValueError, RuntimeError):
                    self._visual = None
        return self._visual

    def set_self_collision(self, on: bool) -> None:
        """Turn self-collision checking on or off. ``self_pairs`` (P, 2): the primitive pairs that are
        checked -- primitives on different joints that are not adjacent (one joint the other's
        parent) and whose links the SRDF does not disable. Empty when off."""
        self.self_collision = bool(on)
        pairs = []
        if self.self_collision:
            disabled: set[frozenset[str]] = getattr(self, "disabled_pairs", set())
            for a, pa in enumerate(self.primitives):
                for b in range(a + 1, len(self.primitives)):
                    pb = self.primitives[b]
                    if pa.joint == pb.joint or self.parents[pa.joint] == pb.joint or self.parents[pb.joint] == pa.joint:
                        continue
                    if frozenset((pa.link, pb.link)) in disabled:
                        continue
                    pairs.append((a, b))
        self.self_pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)

    # ------------------------------------------------------------------ input checks
    def check_q(self, Q, name: str = "Q", check_limits: bool = True) -> np.ndarray:
        """Validate a batch of configurations: shape (N, nq) (or (nq,)), finite, inside the limits."""
        # shape, dtype and finiteness: the models' one helper (fastron_ompl.validation)
        Q = as_batch(Q, self.nq, name, what=f"joint values ({', '.join(self.joint_names)})",
                     rows="configurations", item="joint value")
        if check_limits:
            bad = (Q < self.lower - 1e-9) | (Q > self.upper + 1e-9)
            if bad.any():
                row, col = map(int, np.argwhere(bad)[0])
                raise InputError(f"{name}[{row}][{col}] ({self.joint_names[col]}) = {Q[row, col]} is outside "
                                 f"the joint limits [{self.lower[col]}, {self.upper[col]}]")
        return Q

    def normalize(self, Q) -> np.ndarray:
        """Joint values scaled to [-1, 1] by the joint limits."""
        return 2.0 * (np.asarray(Q, dtype=float) - self.lower) / (self.upper - self.lower) - 1.0

    def denormalize(self, X) -> np.ndarray:
        return self.lower + (np.asarray(X, dtype=float) + 1.0) * 0.5 * (self.upper - self.lower)

    def speed_limits(self, fraction: float = 1.0) -> np.ndarray:
        """Joint speed limits (nq,) times ``fraction``; a joint the URDF gives no limit moves at 1."""
        return np.where(self.velocity_limit > 0, self.velocity_limit, 1.0) * float(fraction)

    def sample_uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.lower, self.upper, size=(n, self.nq))

    # ------------------------------------------------------------------ batched kinematics
    def joint_transforms(self, Q) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (N, njoints, 3, 3) and origins (N, njoints, 3) of every joint frame."""
        Q = self.check_q(Q, "Q", check_limits=False)   # the compiled loop indexes nq columns
        n = Q.shape[0]
        R = np.empty((n, self.njoints, 3, 3))
        t = np.empty((n, self.njoints, 3))
        if kinematics.COMPILED:
            return kinematics.joint_transforms(Q, *self._fk_arrays, R, t)
        R[:, 0] = np.eye(3)
        t[:, 0] = 0.0
        for i in range(1, self.njoints):
            p = self.parents[i]
            Rp, tp = R[:, p], t[:, p]
            kind, axis = cast("tuple[str, np.ndarray]", self._kind[i])   # i >= 1: a moving joint
            q = Q[:, self._idx_q[i]]
            base_R = Rp @ self._M_R[i]
            t[:, i] = tp + Rp @ self._M_t[i]
            if kind == "R":
                R[:, i] = base_R @ _axis_rotation(axis, q)
            else:
                R[:, i] = base_R
                t[:, i] += (base_R @ axis) * q[:, None]
        return R, t

    def primitive_poses(self, Q, primitives=None) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (N, G, 3, 3) and positions (N, G, 3) of the collision primitives."""
        prims = self.primitives if primitives is None else primitives
        R, t = self.joint_transforms(Q)
        joints = np.array([p.joint for p in prims])
        PR = np.stack([p.placement[:3, :3] for p in prims])
        Pt = np.stack([p.placement[:3, 3] for p in prims])
        Rj, tj = R[:, joints], t[:, joints]
        return Rj @ PR, tj + np.einsum("ngab,gb->nga", Rj, Pt)

    def points(self, Q, joints, offsets) -> np.ndarray:
        """World positions (N, P, 3) of points fixed on links: ``offsets[k]`` in frame ``joints[k]``."""
        R, t = self.joint_transforms(Q)
        joints = np.asarray(joints, dtype=np.int64).reshape(-1)
        offsets = np.asarray(offsets, dtype=float).reshape(len(joints), 3)
        if kinematics.COMPILED:
            return kinematics.link_points(R, t, joints, offsets, np.empty((len(R), len(joints), 3)))
        return t[:, joints] + np.einsum("npab,pb->npa", R[:, joints], offsets)

    def point_jacobians(self, Q, joints, offsets) -> np.ndarray:
        """Translational Jacobians (N, 3, nq) of points given in their link frames (batched).

        Column of an ancestor revolute joint j: (R_j a_j) x (x - o_j); prismatic: R_j a_j.
        """
        Q = np.asarray(Q, dtype=float)
        if Q.ndim == 1:
            Q = Q[None, :]
        joints = np.broadcast_to(np.asarray(joints, dtype=int), (Q.shape[0],))
        offsets = np.broadcast_to(np.asarray(offsets, dtype=float), (Q.shape[0], 3))
        R, t = self.joint_transforms(Q)
        rows = np.arange(Q.shape[0])
        x = t[rows, joints] + np.einsum("nab,nb->na", R[rows, joints], offsets)
        J = np.zeros((Q.shape[0], 3, self.nq))
        for j in range(1, self.njoints):
            kind, axis = cast("tuple[str, np.ndarray]", self._kind[j])   # j >= 1: a moving joint
            # rows whose point lies on a link that joint j moves
            mask = np.array([j in self.ancestors[k] for k in range(self.njoints)])[joints]
            if not mask.any():
                continue
            a = R[mask, j] @ axis
            col = np.cross(a, x[mask] - t[mask, j]) if kind == "R" else a
            J[mask, :, self._idx_q[j]] = col
        return J

    # ------------------------------------------------------------------ pinocchio references
    def point_jacobian(self, q, joint: int, offset) -> np.ndarray:
        """Translational Jacobian (3, nq) of a point fixed on ``joint``'s frame, via pinocchio."""
        q = self.check_q(q, "q")[0]
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        J6 = pin.getJointJacobian(self.model, self.data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        r = self.data.oMi[joint].rotation @ np.asarray(offset, dtype=float)
        # LOCAL_WORLD_ALIGNED linear part is the velocity of the joint origin; shift it to the point
        return J6[:3] - _skew(r) @ J6[3:]

    def pin_primitive_poses(self, q) -> list[np.ndarray]:
        """4x4 world poses of the primitives for one configuration, via pinocchio."""
        gdata = self.geom_model.createData()
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, gdata)
        return [gdata.oMg[p.geom_index].homogeneous.copy() for p in self.primitives]

    def moving_joints(self) -> list[int]:
        """Joints (1..njoints-1) that carry at least one collision primitive."""
        return sorted({p.joint for p in self.primitives if p.joint > 0})


def mesh_triangles(p: Primitive) -> np.ndarray:
    """Vertex indices (T, 3) of a mesh primitive's triangles (read from coal once, then kept)."""
    if "triangles" not in p.dims:
        g = p.dims["bvh"]
        p.dims["triangles"] = np.array([[t[0], t[1], t[2]] for t in (g.tri_indices(i) for i in range(g.num_tris))],
                                       dtype=np.int64).reshape(-1, 3)
    return p.dims["triangles"]


def default_package_dirs(urdf) -> list[Path]:
    """Where ``package://`` URIs of ``urdf`` are looked up: its folder and each parent folder (a
    package's URDF usually sits in ``<package>/urdf/``), then example-robot-data's ``share`` folder
    (its URIs read ``package://example-robot-data/robots/...``) when that is installed."""
    urdf = Path(urdf).resolve()
    dirs = [urdf.parent, *urdf.parent.parents]
    try:
        dirs.append(example_robot_data_dir().parent)
    except SceneError:
        pass
    return dirs


def _build_models(urdf: Path, package_dirs: list[str]):
    """pinocchio's kinematic and collision models, its errors turned into one SceneError."""
    import xml.etree.ElementTree as ET

    try:
        ET.parse(urdf)
    except ET.ParseError as e:
        raise SceneError(f"robot.urdf: {urdf} is not valid XML: {e}") from None
    try:
        return pin.buildModelsFromUrdf(str(urdf), package_dirs=package_dirs, geometry_types=pin.COLLISION)[:2]
    except (OSError, ValueError, RuntimeError) as e:
        # coal's loader errors start with its source location; keep from its "message:" on
        lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()]
        at = next((i for i, ln in enumerate(lines) if ln.startswith("message:")), None)
        msg = (" ".join(lines[at:])[len("message:"):].strip() if at is not None
               else (lines[0] if lines else type(e).__name__))
        raise SceneError(f"robot.urdf: {urdf}: {msg} (package_dirs: {', '.join(package_dirs)})") from None


def read_srdf_disabled(srdf) -> set:
    """The SRDF's ``disable_collisions`` link pairs, as frozensets of two link names."""
    import xml.etree.ElementTree as ET

    srdf = Path(srdf)
    if not srdf.is_file():
        raise SceneError(f"robot.srdf: file not found: {srdf}")
    try:
        root = ET.parse(srdf).getroot()
    except ET.ParseError as e:
        raise SceneError(f"robot.srdf: {srdf} is not valid XML: {e}") from None
    out = set()
    for el in root.iter("disable_collisions"):
        a, b = el.get("link1"), el.get("link2")
        if not a or not b:
            raise SceneError(f"robot.srdf: {srdf}: disable_collisions needs link1 and link2")
        out.add(frozenset((a, b)))
    return out


def _skew(v) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _axis_rotation(axis: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) about a fixed unit axis by angles q (Rodrigues)."""
    c, s = np.cos(q), np.sin(q)
    n = q.shape[0]
    R = np.zeros((n, 3, 3))
    if axis[0] == 1.0 and axis[1] == 0 and axis[2] == 0:
        R[:, 0, 0] = 1; R[:, 1, 1] = c; R[:, 1, 2] = -s; R[:, 2, 1] = s; R[:, 2, 2] = c
    elif axis[1] == 1.0 and axis[0] == 0 and axis[2] == 0:
        R[:, 1, 1] = 1; R[:, 0, 0] = c; R[:, 0, 2] = s; R[:, 2, 0] = -s; R[:, 2, 2] = c
    elif axis[2] == 1.0 and axis[0] == 0 and axis[1] == 0:
        R[:, 2, 2] = 1; R[:, 0, 0] = c; R[:, 0, 1] = -s; R[:, 1, 0] = s; R[:, 1, 1] = c
    else:
        K = _skew(axis)
        R[:] = np.eye(3) + s[:, None, None] * K + (1 - c)[:, None, None] * (K @ K)
    return R
