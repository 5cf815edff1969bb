"""Ground-truth collision checking of a robot against obstacles: labels, signed distance, contacts.

Two backends answer the same questions: ``coal`` (through pinocchio's geometry model; the default,
about 7x faster from Python) and ``fcl`` (python-fcl). Labels follow the model's convention:
``+1`` = in collision, ``-1`` = free. Robot primitives may be meshes (coal / fcl BVH models of
the collision meshes). Robot-vs-obstacle pairs are always checked; the robot's ``self_pairs`` too
when its self-collision is on (:meth:`Robot.set_self_collision`): ``collides`` / ``labels`` then
answer "touches an obstacle or itself", the per-pair and per-ball queries stay robot-vs-obstacle.
A point-cloud obstacle (``shape: points``) is a union of balls, one per point (:class:`PointCloudGeometry`).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import coal
import fcl
import numpy as np
import pinocchio as pin

from fastron_ompl.errors import InputError
from fastron_ompl.validation import check_balls

BACKENDS = ("coal", "fcl")


@dataclass
class DistanceInfo:
    """Closest robot-obstacle pair per configuration (world frame). Negative distance = penetration."""

    distance: np.ndarray        # (N,)
    robot_point: np.ndarray     # (N, 3) on the robot primitive
    obstacle_point: np.ndarray  # (N, 3) on the obstacle
    primitive: np.ndarray       # (N,) index into robot.primitives
    obstacle: np.ndarray        # (N,) index into the obstacle list


@dataclass
class Contact:
    """One contact between a robot primitive and an obstacle (depth > 0 = penetration)."""

    primitive: int
    obstacle: int
    position: np.ndarray
    normal: np.ndarray
    depth: float


def coal_shape(shape: str, dims: dict):
    if shape == "points":
        raise InputError("shape: a point cloud is not one coal shape; GroundTruthChecker checks it "
                         "as balls (PointCloudGeometry)")
    if shape == "box":
        return coal.Box(*map(float, dims["size"]))
    if shape == "sphere":
        return coal.Sphere(float(dims["radius"]))
    if shape == "cylinder":
        return coal.Cylinder(float(dims["radius"]), float(dims["length"]))
    if shape == "capsule":
        return coal.Capsule(float(dims["radius"]), float(dims["length"]))
    raise InputError(f"shape: unknown {shape!r}")


def _fcl_shape(shape: str, dims: dict):
    if shape == "mesh":
        V, T = dims["vertices"], mesh_triangles_of(dims)
        m = fcl.BVHModel()
        m.beginModel(len(V), len(T))
        m.addSubModel(V, T)
        m.endModel()
        return m
    if shape == "box":
        return fcl.Box(*map(float, dims["size"]))
    if shape == "sphere":
        return fcl.Sphere(float(dims["radius"]))
    if shape == "cylinder":
        return fcl.Cylinder(float(dims["radius"]), float(dims["length"]))
    if shape == "capsule":
        return fcl.Capsule(float(dims["radius"]), float(dims["length"]))
    raise InputError(f"shape: unknown {shape!r}")


def mesh_triangles_of(dims: dict) -> np.ndarray:
    """Triangles (T, 3) of a mesh primitive's ``dims`` (read from coal's model once)."""
    from fastron_ompl.geometry.robot import Primitive, mesh_triangles

    return mesh_triangles(Primitive("", "mesh", dims, 0, "", np.eye(4), -1))


def bounding_radius(shape: str, dims: dict) -> float:
    """Radius of a sphere about the shape's centre (a mesh, a cloud: its frame's origin) that contains it."""
    if shape == "points":
        return float(np.max(np.linalg.norm(dims["points"], axis=1))) + float(dims["radius"])
    if shape == "mesh":
        return float(np.linalg.norm(dims["vertices"], axis=1).max())
    if shape == "sphere":
        return float(dims["radius"])
    if shape == "box":
        return 0.5 * float(np.linalg.norm(dims["size"]))
    if shape == "cylinder":
        return float(np.hypot(0.5 * dims["length"], dims["radius"]))
    return 0.5 * float(dims["length"]) + float(dims["radius"])  # capsule


def half_extents(shape: str, dims: dict) -> np.ndarray:
    """Half extents of a box about the shape's centre (in its frame) that contains it."""
    if shape == "points":    # about the cloud frame's origin
        return np.max(np.abs(dims["points"]), axis=0) + float(dims["radius"])
    if shape == "mesh":
        return np.abs(dims["vertices"]).max(axis=0)
    if shape == "box":
        return 0.5 * np.asarray(dims["size"], dtype=float)
    r = float(dims["radius"])
    if shape == "sphere":
        return np.array([r, r, r])
    if shape == "cylinder":
        return np.array([r, r, 0.5 * dims["length"]])
    return np.array([r, r, 0.5 * dims["length"] + r])  # capsule


class PointCloudGeometry:
    """A point-cloud obstacle for the ground truth: every point a ball of radius ``radius`` (the scene
    contract ``dims = {"points": (K, 3) in the obstacle frame, "radius": r}``).

    The balls sit once in a broad-phase tree of the backend (coal's or python-fcl's DynamicAABBTree:
    one C++ traversal per query instead of K geometry objects in pinocchio's pair list) in the cloud's
    own frame; a robot primitive is brought into that frame, so a moving cloud is a pose change, never
    a rebuild. In front of it, a KD-tree of the points (scipy ``cKDTree``) answers for a whole batch
    at once which primitives' bounding spheres come within ``radius`` of a point; only those reach the
    backend, which gives the exact answer (ball vs primitive). A spherical primitive is its own bounding
    sphere, so for it that query already is the exact ball-ball test (GroundTruthChecker uses it so).

    Distances always go through python-fcl's tree: coal 3.0.3's ``DistanceCallBackDefault`` keeps the
    distance of the last pair it computed, not the smallest (0.41 m reported for a true 0.043 m on a
    3000-point cloud, with every coal manager type), and a Python callback cannot be given to coal;
    python-fcl's default callback keeps the minimum. That tree is built on the first distance query.

    ``primitives``: the robot's primitives; ``coal_geoms``: their coal geometry (default: built from
    their shape and dims).
    """

    def __init__(self, points, radius: float, primitives, backend: str = "coal", coal_geoms=None):
        from scipy.spatial import cKDTree

        self.points = np.asarray(points, dtype=float)
        self.radius = float(radius)
        self.backend = backend
        # sampled surfaces put many points on shared planes; scipy's default (balanced, compacted) tree
        # answered 5-10x slower on them (panda_cloud: 6.3 vs 1.9 us per bounded query)
        self.tree = cKDTree(self.points, balanced_tree=False, compact_nodes=False)
        if backend == "coal":
            ball = coal.Sphere(self.radius)
            self._balls = [coal.CollisionObject(ball, coal.Transform3s(np.eye(3), p)) for p in self.points]
            self.manager = coal.DynamicAABBTreeCollisionManager()
            for b in self._balls:
                self.manager.registerObject(b)
            geoms = coal_geoms if coal_geoms is not None else [coal_shape(p.shape, p.dims) for p in primitives]
            self._prims = [coal.CollisionObject(g, coal.Transform3s()) for g in geoms]
            self.manager.setup()
        else:
            self.manager, self._prims = self._fcl_tree(primitives)
        self._primitives = primitives
        self._fcl = None if backend == "coal" else (self.manager, self._prims)

    def _fcl_tree(self, primitives):
        ball = fcl.Sphere(self.radius)
        self._fcl_balls = [fcl.CollisionObject(ball, fcl.Transform(p)) for p in self.points]
        manager = fcl.DynamicAABBTreeCollisionManager()
        manager.registerObjects(self._fcl_balls)
        manager.setup()
        return manager, [fcl.CollisionObject(_fcl_shape(p.shape, p.dims), fcl.Transform()) for p in primitives]

    def nearest(self, points, bound: float = np.inf) -> np.ndarray:
        """Distance (M,) from each point (cloud frame) to the nearest cloud point (inf beyond ``bound``)."""
        return self.tree.query(np.asarray(points, dtype=float).reshape(-1, 3), distance_upper_bound=bound)[0]

    def _place(self, k, R, t):
        obj = self._prims[k]
        if self.backend == "coal":
            obj.setTransform(coal.Transform3s(R, t))
            obj.computeAABB()
        else:
            obj.setTransform(fcl.Transform(R, t))
        return obj

    def collide(self, k, R, t, margin: float = 0.0, max_contacts: int = 0):
        """Primitive ``k`` at (R, t) in the cloud frame: True/False, or with ``max_contacts`` > 0 the
        contacts as (position, normal from the primitive into the cloud, depth > 0) in the cloud frame."""
        obj = self._place(k, R, t)
        if self.backend == "coal":
            cb = coal.CollisionCallBackDefault()
            cb.data.request.security_margin = margin
            if max_contacts:
                cb.data.request.enable_contact = True
                cb.data.request.num_max_contacts = max_contacts
            self.manager.collide(obj, cb)
            res = cb.data.result
            if not max_contacts:
                return res.isCollision()
            # the broad phase calls (ball, primitive): normals point from the ball, depths are negative
            return [(np.array(c.pos), -np.array(c.normal), -float(c.penetration_depth)) for c in res.getContacts()]
        data = fcl.CollisionData()
        data.request = fcl.CollisionRequest(num_max_contacts=max(1, max_contacts), enable_contact=bool(max_contacts))
        self.manager.collide(obj, data, fcl.defaultCollisionCallback)
        if not max_contacts:
            return bool(data.result.is_collision)
        return [(np.array(c.pos), -np.array(c.normal), float(c.penetration_depth)) for c in data.result.contacts]

    def distance(self, k, R, t):
        """Signed distance of primitive ``k`` at (R, t) to the cloud and the nearest points (robot,
        cloud), in the cloud frame."""
        if self._fcl is None:
            self._fcl = self._fcl_tree(self._primitives)
        manager, prims = self._fcl
        obj = prims[k]
        obj.setTransform(fcl.Transform(R, t))
        data = fcl.DistanceData()
        data.request = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
        manager.distance(obj, data, fcl.defaultDistanceCallback)
        res = data.result
        return float(res.min_distance), np.array(res.nearest_points[1]), np.array(res.nearest_points[0])


class GroundTruthChecker:
    """Geometric checker for a :class:`~fastron_ompl.geometry.robot.Robot` among obstacles.

    ``obstacles`` are objects with ``shape``, ``dims`` and ``pose0`` (scene obstacles). Poses are
    set for a world state with :meth:`set_poses`; ``n_checks`` counts labelled configurations.
    """

    def __init__(self, robot, obstacles, backend: str = "coal", poses=None, margin: float = 0.0):
        if backend not in BACKENDS:
            raise InputError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        if not (np.isfinite(margin) and margin >= 0):
            raise InputError(f"margin: expected a finite distance >= 0, got {margin}")
        if margin > 0 and backend != "coal":
            raise InputError("margin: only the coal backend supports a safety margin (security_margin)")
        # collision = closer than `margin` (coal's security_margin): labels for a conservative model
        self.margin = float(margin)
        self.robot = robot
        self.obstacles = list(obstacles)
        self.backend = backend
        self.n_checks = 0
        self.n_prim = len(robot.primitives)
        self.n_obs = len(self.obstacles)
        self.self_pairs = np.asarray(getattr(robot, "self_pairs", np.zeros((0, 2))), dtype=np.int64).reshape(-1, 2)
        # per-primitive moving joint (0 = base); used for per-link labels
        self.prim_joint = np.array([p.joint for p in robot.primitives])
        # broad phase: bounding spheres of the primitives against bounding boxes of the obstacles
        self._prim_radius = np.array([bounding_radius(p.shape, p.dims) for p in robot.primitives]) + self.margin
        self._obs_half = np.array([half_extents(o.shape, o.dims) for o in self.obstacles]).reshape(-1, 3)
        # point clouds: obstacle index -> PointCloudGeometry (built by _init_coal / _init_fcl)
        self._clouds: dict[int, PointCloudGeometry] = {}
        self._cloud_idx = np.array([k for k, o in enumerate(self.obstacles) if o.shape == "points"], dtype=int)
        if backend == "coal":
            self._init_coal()
        else:
            self._init_fcl()
        self.set_poses(poses if poses is not None else [o.pose0 for o in self.obstacles])

    @classmethod
    def from_scene(cls, scene, robot=None, backend: str = "coal", t: float = 0.0):
        robot = robot if robot is not None else scene.build_robot()
        return cls(robot, scene.obstacles, backend=backend, poses=scene.obstacle_poses(t))

    def with_margin(self, margin: float) -> GroundTruthChecker:
        """A checker of the same world that reports collision closer than ``margin`` (metres)."""
        return GroundTruthChecker(self.robot, self.obstacles, backend=self.backend, poses=self.poses,
                                  margin=margin)

    # ------------------------------------------------------------------ set-up
    def _init_coal(self):
        # a copy of the robot's collision model (primitive k is geometry k), plus the obstacles on the universe
        self._gm = pin.GeometryModel(self.robot.geom_model)
        self._gm.removeAllCollisionPairs()
        self._obs_ids = []
        for k, o in enumerate(self.obstacles):
            # a cloud keeps its slot (pair index = primitive * n_obs + obstacle) with a stand-in whose
            # pairs are switched off below; PointCloudGeometry answers for it
            geom = coal_shape(o.shape, o.dims) if o.shape != "points" else coal.Sphere(float(o.dims["radius"]))
            self._obs_ids.append(self._gm.addGeometryObject(
                pin.GeometryObject(f"obstacle:{getattr(o, 'name', k)}", 0, pin.SE3.Identity(), geom)))
        # pair index = primitive * n_obs + obstacle; then the self pairs (index n_prim * n_obs + k)
        for i in range(self.n_prim):
            for oid in self._obs_ids:
                self._gm.addCollisionPair(pin.CollisionPair(i, oid))
        for a, b in self.self_pairs:
            self._gm.addCollisionPair(pin.CollisionPair(int(a), int(b)))
        self._gd = self._gm.createData()
        for req in self._gd.collisionRequests:
            req.security_margin = self.margin
            # pinocchio's requests start GJK from the previous call's result; with coal 3.0.3 that made a
            # link 1.8 cm inside a box come out free, depending on the configuration checked before it
            req.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
            with warnings.catch_warnings():   # the older flag, deprecated but still read, and on
                warnings.simplefilter("ignore", DeprecationWarning)
                req.enable_cached_gjk_guess = False
        self._model, self._data = self.robot.model, self.robot.model.createData()
        if self._cloud_idx.size:
            for i in range(self.n_prim):
                for o in self._cloud_idx:
                    self._gd.deactivateCollisionPair(i * self.n_obs + int(o))
            prim_geoms = [self._gm.geometryObjects[p.geom_index].geometry for p in self.robot.primitives]
            for o in self._cloud_idx:
                d = self.obstacles[o].dims
                self._clouds[int(o)] = PointCloudGeometry(d["points"], d["radius"], self.robot.primitives, "coal",
                                                          coal_geoms=prim_geoms)

    def _init_fcl(self):
        self._fr = [fcl.CollisionObject(_fcl_shape(p.shape, p.dims), fcl.Transform()) for p in self.robot.primitives]
        self._fo = [fcl.CollisionObject(_fcl_shape(o.shape, o.dims), fcl.Transform()) if o.shape != "points" else None
                    for o in self.obstacles]   # a cloud: None here, PointCloudGeometry answers for it
        for o in self._cloud_idx:
            d = self.obstacles[o].dims
            self._clouds[int(o)] = PointCloudGeometry(d["points"], d["radius"], self.robot.primitives, "fcl")
        self._creq = fcl.CollisionRequest()
        self._dreq = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)

    def set_poses(self, poses) -> None:
        """Place the obstacles (list of 4x4 world poses, one per obstacle)."""
        poses = [np.asarray(T, dtype=float) for T in poses]
        if len(poses) != self.n_obs or any(T.shape != (4, 4) or not np.all(np.isfinite(T)) for T in poses):
            raise InputError(f"poses: expected {self.n_obs} finite 4x4 obstacle poses")
        self.poses = poses
        self._obs_R = np.array([T[:3, :3] for T in poses]).reshape(-1, 3, 3)
        self._obs_t = np.array([T[:3, 3] for T in poses]).reshape(-1, 3)
        if self.backend == "coal":
            for oid, T in zip(self._obs_ids, poses):
                self._gm.geometryObjects[oid].placement = pin.SE3(T[:3, :3], T[:3, 3])
        else:
            for obj, T in zip(self._fo, poses):
                if obj is not None:
                    obj.setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))

    def _fcl_place(self, R, t):
        for obj, Rk, tk in zip(self._fr, R, t):
            obj.setTransform(fcl.Transform(Rk, tk))

    # ------------------------------------------------------------------ queries
    def candidate_pairs(self, Q) -> np.ndarray:
        """Boolean (N, n_primitives, n_obstacles): pairs that may touch. A pair is left out only when
        the primitive's bounding sphere misses the obstacle's bounding box, so it is certainly apart."""
        _, c = self.robot.primitive_poses(Q)
        d = c[:, :, None, :] - self._obs_t[None, None]
        local = np.einsum("ngoa,oab->ngob", d, self._obs_R)  # R^T d, in each obstacle's frame
        gap = np.linalg.norm(np.maximum(np.abs(local) - self._obs_half, 0.0), axis=-1)
        return gap <= self._prim_radius[None, :, None] + 1e-9

    def _coal_pairs(self, q, pairs) -> np.ndarray:
        """Narrow phase (coal) on the given (primitive, obstacle) pairs of one configuration."""
        gm, gd, m, d = self._gm, self._gd, self._model, self._data
        pin.forwardKinematics(m, d, q)
        pin.updateGeometryPlacements(m, d, gm, gd)
        return np.array([pin.computeCollision(gm, gd, int(a) * self.n_obs + int(b)) for a, b in pairs], dtype=bool)

    def collides(self, Q) -> np.ndarray:
        """Boolean (N,): does configuration i touch any obstacle."""
        Q = self.robot.check_q(Q, "Q")
        self.n_checks += len(Q)
        out = np.zeros(len(Q), dtype=bool)
        if self.n_obs == 0 and len(self.self_pairs) == 0:
            return out
        if self.backend == "coal":
            # coal's own loop over all pairs (it bounds each pair first) beats the numpy broad phase
            # plus per-pair calls from Python here: 18 vs 35 us per Panda configuration
            gm, gd, m, d = self._gm, self._gd, self._model, self._data
            for i, q in enumerate(Q):
                out[i] = pin.computeCollisions(m, d, gm, gd, q, True)
        else:
            R, t = self.robot.primitive_poses(Q)
            for i in range(len(Q)):
                self._fcl_place(R[i], t[i])
                out[i] = self._fcl_any() or self._fcl_self()
        self._cloud_collisions(Q, hit=out)
        return out

    def self_collides(self, Q) -> np.ndarray:
        """Boolean (N,): does configuration i touch itself (a pair of ``self_pairs``; False when off)."""
        Q = self.robot.check_q(Q, "Q")
        self.n_checks += len(Q)
        out = np.zeros(len(Q), dtype=bool)
        if len(self.self_pairs) == 0:
            return out
        if self.backend == "coal":
            gm, gd, m, d = self._gm, self._gd, self._model, self._data
            first = self.n_prim * self.n_obs
            for i, q in enumerate(Q):
                pin.forwardKinematics(m, d, q)
                pin.updateGeometryPlacements(m, d, gm, gd)
                out[i] = any(pin.computeCollision(gm, gd, first + k) for k in range(len(self.self_pairs)))
        else:
            R, t = self.robot.primitive_poses(Q)
            for i in range(len(Q)):
                self._fcl_place(R[i], t[i])
                out[i] = self._fcl_self()
        return out

    def self_pair_collisions(self, q) -> np.ndarray:
        """Boolean (len(self_pairs),): which self pair touches at the one configuration ``q``."""
        Q = self.robot.check_q(q, "q")
        self.n_checks += 1
        if len(self.self_pairs) == 0:
            return np.zeros(0, dtype=bool)
        if self.backend == "coal":
            gm, gd, m, d = self._gm, self._gd, self._model, self._data
            pin.forwardKinematics(m, d, Q[0])
            pin.updateGeometryPlacements(m, d, gm, gd)
            first = self.n_prim * self.n_obs
            return np.array([pin.computeCollision(gm, gd, first + k) for k in range(len(self.self_pairs))], dtype=bool)
        R, t = self.robot.primitive_poses(Q)
        self._fcl_place(R[0], t[0])
        return np.array([fcl.collide(self._fr[a], self._fr[b], self._creq, fcl.CollisionResult()) > 0
                         for a, b in self.self_pairs], dtype=bool)

    def _fcl_any(self) -> bool:
        for a in self._fr:
            for b in self._fo:
                if b is not None and fcl.collide(a, b, self._creq, fcl.CollisionResult()):
                    return True
        return False

    def _fcl_self(self) -> bool:
        return any(fcl.collide(self._fr[a], self._fr[b], self._creq, fcl.CollisionResult())
                   for a, b in self.self_pairs)

    def labels(self, Q) -> np.ndarray:
        """Labels (N,) int8: +1 in collision, -1 free."""
        return np.where(self.collides(Q), 1, -1).astype(np.int8)

    def pair_collisions(self, Q) -> np.ndarray:
        """Boolean (N, n_primitives, n_obstacles): which primitive touches which obstacle."""
        Q = self.robot.check_q(Q, "Q")
        self.n_checks += len(Q)
        out = np.zeros((len(Q), self.n_prim, self.n_obs), dtype=bool)
        if self.n_obs == 0:
            return out
        if self.backend == "coal":
            cand = self.candidate_pairs(Q)
            cand[:, :, self._cloud_idx] = False     # clouds: _cloud_collisions below
            for i in np.flatnonzero(cand.any(axis=(1, 2))).tolist():
                pairs = np.argwhere(cand[i])
                # only the few pairs the broad phase keeps (about 4 of 234 on panda_shelf): 39 us per
                # configuration instead of 138 us for reading every pair's result from Python
                hits = self._coal_pairs(Q[i], pairs)
                out[i, pairs[hits, 0], pairs[hits, 1]] = True
        else:
            R, t = self.robot.primitive_poses(Q)
            for i in range(len(Q)):
                self._fcl_place(R[i], t[i])
                for a, oa in enumerate(self._fr):
                    for b, ob in enumerate(self._fo):
                        out[i, a, b] = ob is not None and fcl.collide(oa, ob, self._creq, fcl.CollisionResult()) > 0
        self._cloud_collisions(Q, pairs=out)
        return out

    def ball_collisions(self, P, radii) -> np.ndarray:
        """Boolean (N, K): does the ball of radius ``radii[k]`` centred at ``P[i, k]`` (world, metres)
        touch an obstacle (for coal: come closer than ``margin``). Labels of the workspace model's
        ball chains; a row counts as one labelled configuration."""
        P, radii = check_balls(P, radii)
        self.n_checks += len(P)
        out = np.zeros(P.shape[:2], dtype=bool)
        flat, hit = P.reshape(-1, 3), out.reshape(-1)
        r = np.tile(radii, len(P))
        if self.backend == "coal":
            if not hasattr(self, "_ball_req"):
                self._ball_req = coal.CollisionRequest()
                self._ball_req.security_margin = self.margin
                self._ball_obs = [coal_shape(ob.shape, ob.dims) if ob.shape != "points" else None
                                  for ob in self.obstacles]
            spheres = {float(v): coal.Sphere(float(v)) for v in np.unique(radii)}
            T_obs = [coal.Transform3s(T[:3, :3], T[:3, 3]) for T in self.poses]
            T_ball = coal.Transform3s()          # identity rotation; only its translation changes
        for o in range(self.n_obs):
            local = (flat - self._obs_t[o]) @ self._obs_R[o]
            if o in self._clouds:
                # ball vs the cloud's balls: centres closer than the sum of the radii (+ margin), the
                # test coal's sphere-sphere solver makes, for all balls at once through the KD-tree
                cloud = self._clouds[o]
                for rb in np.unique(radii):                  # one bounded query per ball radius: the tighter
                    reach = float(rb) + cloud.radius + self.margin   # the bound, the cheaper the query
                    todo = np.flatnonzero(~hit & (r == rb))
                    hit[todo] = cloud.nearest(local[todo], bound=reach + 1e-9) <= reach
                continue
            # broad phase against the obstacle's bounding box, then the backend on what is left
            gap = np.linalg.norm(np.maximum(np.abs(local) - self._obs_half[o], 0.0), axis=1)
            for i in np.flatnonzero(~hit & (gap <= r + self.margin + 1e-9)):
                if self.backend == "coal":
                    T_ball.setTranslation(flat[i])
                    hit[i] = coal.collide(spheres[float(r[i])], T_ball, self._ball_obs[o], T_obs[o], self._ball_req,
                                          coal.CollisionResult()) > 0
                else:
                    ball = fcl.CollisionObject(fcl.Sphere(float(r[i])), fcl.Transform(flat[i]))
                    hit[i] = fcl.collide(ball, self._fo[o], self._creq, fcl.CollisionResult()) > 0
        return out

    def base_collides(self) -> bool:
        """Does a primitive of the fixed base (joint 0) touch an obstacle (the same in every
        configuration; checked at the middle of the joint box, one labelled configuration)."""
        base = self.prim_joint == 0
        if not base.any():
            return False
        q = 0.5 * (self.robot.lower + self.robot.upper)
        return bool(self.pair_collisions(q[None])[0, base].any())

    def joint_collisions(self, Q, joints) -> np.ndarray:
        """Boolean (N, len(joints)): does any primitive carried by joint k touch an obstacle."""
        pc = np.asarray(self.pair_collisions(Q).any(axis=2))   # (N, G); asarray: typed as an array
        return np.stack([pc[:, self.prim_joint == j].any(axis=1) for j in joints], axis=1)

    def distances(self, Q) -> DistanceInfo:
        """Signed distance and nearest points of the closest robot-obstacle pair, per configuration.

        Point clouds: exact while apart; in penetration the distance is negative (so its sign is exact)
        but is the overlap with the first overlapping ball the backend's broad phase meets, not the
        deepest one (the backends' distance callbacks stop at the first overlap; a sampled surface
        has no interior to measure a depth against anyway)."""
        Q = self.robot.check_q(Q, "Q")
        n = len(Q)
        self.n_checks += n
        if self.n_obs == 0:
            raise InputError("distances: the scene has no obstacles")
        dist = np.empty(n)
        pr = np.empty((n, 3))
        po = np.empty((n, 3))
        prim = np.empty(n, dtype=int)
        obs = np.empty(n, dtype=int)
        if self.backend == "coal":
            gm, gd, m, d = self._gm, self._gd, self._model, self._data
            for i, q in enumerate(Q):
                pin.computeDistances(m, d, gm, gd, q)
                ds = np.array([r.min_distance for r in gd.distanceResults[:self.n_prim * self.n_obs]])
                k = int(np.argmin(ds))
                r = gd.distanceResults[k]
                dist[i], pr[i], po[i] = ds[k], r.getNearestPoint1(), r.getNearestPoint2()
                prim[i], obs[i] = divmod(k, self.n_obs)
        else:
            R, t = self.robot.primitive_poses(Q)
            for i in range(n):
                self._fcl_place(R[i], t[i])
                best = (np.inf, None, None, 0, 0)
                for a, oa in enumerate(self._fr):
                    for b, ob in enumerate(self._fo):
                        if ob is None:
                            continue
                        res = fcl.DistanceResult()
                        dv = fcl.distance(oa, ob, self._dreq, res)
                        if dv < best[0]:
                            best = (dv, res.nearest_points[0], res.nearest_points[1], a, b)
                dist[i], pr[i], po[i], prim[i], obs[i] = best
        info = DistanceInfo(dist, pr, po, prim, obs)
        self._cloud_distances(Q, info)
        return info

    def contacts(self, q, max_contacts: int = 4) -> list[Contact]:
        """Contacts of one configuration with penetration depth (> 0)."""
        Q = self.robot.check_q(q, "q")
        self.n_checks += 1
        out = []
        if self.backend == "coal":
            gm, gd = self._gm, self._gd
            for req in gd.collisionRequests:
                req.enable_contact = True
                req.num_max_contacts = max_contacts
            try:
                pin.computeCollisions(self._model, self._data, gm, gd, Q[0], False)
                for k, res in enumerate(gd.collisionResults):
                    if k >= self.n_prim * self.n_obs or not res.isCollision():   # robot-obstacle only
                        continue
                    a, b = divmod(k, self.n_obs)
                    for c in res.getContacts():
                        out.append(Contact(a, b, np.array(c.pos), np.array(c.normal), -float(c.penetration_depth)))
            finally:
                for req in gd.collisionRequests:
                    req.enable_contact = False
                    req.num_max_contacts = 1
            out += self._cloud_contacts(Q, max_contacts)
        else:
            R, t = self.robot.primitive_poses(Q)
            self._fcl_place(R[0], t[0])
            req = fcl.CollisionRequest(num_max_contacts=max_contacts, enable_contact=True)
            for a, oa in enumerate(self._fr):
                for b, ob in enumerate(self._fo):
                    res = fcl.CollisionResult()
                    if ob is not None and fcl.collide(oa, ob, req, res):
                        for c in res.contacts:
                            out.append(Contact(a, b, np.array(c.pos), np.array(c.normal), float(c.penetration_depth)))
            out += self._cloud_contacts(Q, max_contacts)
        return out

    # ------------------------------------------------------------------ point clouds
    def _cloud_frames(self, Q):
        """Per cloud: (obstacle index, cloud, R (N, P, 3, 3), t (N, P, 3)) of the primitives in the cloud's
        frame, and the gap (N, P) of each primitive's bounding sphere to the nearest ball (<= 0: may touch)."""
        if not self._clouds:
            return
        R, t = self.robot.primitive_poses(Q)
        for o, cloud in self._clouds.items():
            Ro, to = self._obs_R[o], self._obs_t[o]
            Rl = np.einsum("ba,ngbc->ngac", Ro, R)          # R_o^T R
            tl = (t - to) @ Ro                                # R_o^T (t - t_o)
            reach = self._prim_radius + cloud.radius          # _prim_radius includes the margin
            gap = cloud.nearest(tl, bound=float(reach.max()) + 1e-6).reshape(t.shape[:2]) - reach
            yield o, cloud, Rl, tl, gap

    def _cloud_collisions(self, Q, hit=None, pairs=None) -> None:
        """Clouds' share of :meth:`collides` (sets ``hit[i]``; configurations already hit are skipped)
        or of :meth:`pair_collisions` (sets ``pairs[i, k, o]``)."""
        # a spherical primitive is its own bounding sphere: its gap <= 0 is the exact ball-ball test
        # (centres closer than the radii + margin, as coal's sphere-sphere solver decides), no call needed
        ball = np.array([p.shape == "sphere" for p in self.robot.primitives])
        for o, cloud, Rl, tl, gap in self._cloud_frames(Q):
            near = gap <= 1e-9
            sure = (gap <= 0.0) & ball
            if hit is not None:
                hit |= sure.any(axis=1)
            else:
                pairs[:, :, o] |= sure
            near &= ~ball
            for i in np.flatnonzero(near.any(axis=1)):
                if hit is not None and hit[i]:
                    continue
                ks = np.flatnonzero(near[i])
                for k in ks[np.argsort(gap[i, ks])]:          # the deepest bounding sphere first: likeliest hit
                    if cloud.collide(k, Rl[i, k], tl[i, k], self.margin):
                        if hit is not None:
                            hit[i] = True
                            break
                        pairs[i, k, o] = True

    def _cloud_distances(self, Q, info: DistanceInfo) -> None:
        """Clouds' share of :meth:`distances`, in place. A primitive's signed distance to the balls is at
        least (centre to nearest point) - (bounding radius) - (ball radius): primitives are visited in
        the order of that bound and the search stops when it passes the best distance found, so the
        answer is exact while most primitives never reach the backend."""
        brad = self._prim_radius - self.margin
        for o, cloud, Rl, tl, _ in self._cloud_frames(Q):
            lb = cloud.nearest(tl).reshape(tl.shape[:2]) - brad - cloud.radius
            Ro, to = self._obs_R[o], self._obs_t[o]
            for i in range(len(Q)):
                for k in np.argsort(lb[i]):
                    if lb[i, k] >= info.distance[i]:
                        break
                    d, p_r, p_c = cloud.distance(k, Rl[i, k], tl[i, k])
                    if d < info.distance[i]:
                        info.distance[i], info.primitive[i], info.obstacle[i] = d, k, o
                        info.robot_point[i], info.obstacle_point[i] = Ro @ p_r + to, Ro @ p_c + to

    def _cloud_contacts(self, Q, max_contacts: int) -> list[Contact]:
        out = []
        for o, cloud, Rl, tl, gap in self._cloud_frames(Q):
            Ro, to = self._obs_R[o], self._obs_t[o]
            for k in np.flatnonzero(gap[0] <= 1e-9):
                for pos, normal, depth in cloud.collide(k, Rl[0, k], tl[0, k], self.margin, max_contacts):
                    out.append(Contact(int(k), o, Ro @ pos + to, Ro @ normal, depth))
        return out
