"""Ground-truth collision checking of a robot against obstacles: labels, signed distance, contacts.

Two backends answer the same questions: ``coal`` (through pinocchio's geometry model; the default,
about 7x faster from Python) and ``fcl`` (python-fcl). Labels follow the model's convention:
``+1`` = in collision, ``-1`` = free. Robot primitives may be meshes (coal / fcl BVH models of
the collision meshes). Robot-vs-obstacle pairs are always checked; the robot's ``self_pairs`` too
when its self-collision is on (:meth:`Robot.set_self_collision`): ``collides`` / ``labels`` then
answer "touches an obstacle or itself", the per-pair and per-ball queries stay robot-vs-obstacle.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import coal
import fcl
import numpy as np
import pinocchio as pin

from .errors import InputError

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
    from .robot import Primitive, mesh_triangles

    return mesh_triangles(Primitive("", "mesh", dims, 0, "", np.eye(4), -1))


def bounding_radius(shape: str, dims: dict) -> float:
    """Radius of a sphere about the shape's centre (a mesh: its frame's origin) that contains it."""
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


class GroundTruthChecker:
    """Geometric checker for a :class:`~fastron_ompl.robot.Robot` among obstacles.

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
        if backend == "coal":
            self._init_coal()
        else:
            self._init_fcl()
        self.set_poses(poses if poses is not None else [o.pose0 for o in self.obstacles])

    @classmethod
    def from_scene(cls, scene, robot=None, backend: str = "coal", t: float = 0.0):
        robot = robot if robot is not None else scene.build_robot()
        return cls(robot, scene.obstacles, backend=backend, poses=scene.obstacle_poses(t))

    def with_margin(self, margin: float) -> "GroundTruthChecker":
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
            self._obs_ids.append(self._gm.addGeometryObject(
                pin.GeometryObject(f"obstacle:{getattr(o, 'name', k)}", 0, pin.SE3.Identity(),
                                   coal_shape(o.shape, o.dims))))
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

    def _init_fcl(self):
        self._fr = [fcl.CollisionObject(_fcl_shape(p.shape, p.dims), fcl.Transform()) for p in self.robot.primitives]
        self._fo = [fcl.CollisionObject(_fcl_shape(o.shape, o.dims), fcl.Transform()) for o in self.obstacles]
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
                if fcl.collide(a, b, self._creq, fcl.CollisionResult()):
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
            for i in np.flatnonzero(cand.any(axis=(1, 2))):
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
                        out[i, a, b] = fcl.collide(oa, ob, self._creq, fcl.CollisionResult()) > 0
        return out

    def ball_collisions(self, P, radii) -> np.ndarray:
        """Boolean (N, K): does the ball of radius ``radii[k]`` centred at ``P[i, k]`` (world, metres)
        touch an obstacle (for coal: come closer than ``margin``). Labels of the workspace model's
        ball chains; a row counts as one labelled configuration."""
        P = np.asarray(P, dtype=float)
        radii = np.asarray(radii, dtype=float)
        if P.ndim != 3 or P.shape[2] != 3:
            raise InputError(f"P: expected ball centres of shape (N, K, 3), got {P.shape}")
        if radii.shape != (P.shape[1],) or not np.all(radii > 0):
            raise InputError(f"radii: expected {P.shape[1]} radii > 0, got shape {radii.shape}")
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(radii))):
            raise InputError("P: non-finite ball centre or radius")
        self.n_checks += len(P)
        out = np.zeros(P.shape[:2], dtype=bool)
        flat, hit = P.reshape(-1, 3), out.reshape(-1)
        r = np.tile(radii, len(P))
        if self.backend == "coal":
            if not hasattr(self, "_ball_req"):
                self._ball_req = coal.CollisionRequest()
                self._ball_req.security_margin = self.margin
                self._ball_obs = [coal_shape(ob.shape, ob.dims) for ob in self.obstacles]
            spheres = {float(v): coal.Sphere(float(v)) for v in np.unique(radii)}
            T_obs = [coal.Transform3s(T[:3, :3], T[:3, 3]) for T in self.poses]
            T_ball = coal.Transform3s()          # identity rotation; only its translation changes
        for o in range(self.n_obs):
            # broad phase against the obstacle's bounding box, then the backend on what is left
            local = (flat - self._obs_t[o]) @ self._obs_R[o]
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

    def joint_collisions(self, Q, joints) -> np.ndarray:
        """Boolean (N, len(joints)): does any primitive carried by joint k touch an obstacle."""
        pc = self.pair_collisions(Q).any(axis=2)
        return np.stack([pc[:, self.prim_joint == j].any(axis=1) for j in joints], axis=1)

    def distances(self, Q) -> DistanceInfo:
        """Signed distance and nearest points of the closest robot-obstacle pair, per configuration."""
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
                        res = fcl.DistanceResult()
                        dv = fcl.distance(oa, ob, self._dreq, res)
                        if dv < best[0]:
                            best = (dv, res.nearest_points[0], res.nearest_points[1], a, b)
                dist[i], pr[i], po[i], prim[i], obs[i] = best
        return DistanceInfo(dist, pr, po, prim, obs)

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
        else:
            R, t = self.robot.primitive_poses(Q)
            self._fcl_place(R[0], t[0])
            req = fcl.CollisionRequest(num_max_contacts=max_contacts, enable_contact=True)
            for a, oa in enumerate(self._fr):
                for b, ob in enumerate(self._fo):
                    res = fcl.CollisionResult()
                    if fcl.collide(oa, ob, req, res):
                        for c in res.contacts:
                            out.append(Contact(a, b, np.array(c.pos), np.array(c.normal), float(c.penetration_depth)))
        return out
