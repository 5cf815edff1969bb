"""Drawing in meshcat: robot, obstacles, planned paths coloured by collision probability, obstacle tracks.

The robot is drawn by pinocchio's ``MeshcatVisualizer`` from its **collision** geometry (the
spheres, cylinders and boxes the checker and the model see). That geometry is what the collision
probabilities are about, it is tiny (no meshes), and the Panda's visual ``.dae`` meshes would add
megabytes of inlined mesh data to every self-contained HTML file. A robot whose collision geometry
is already meshes (the UR, xArm, SO arms) is drawn from its URDF's visual meshes when it has them.

Scene tree (under meshcat's ``/meshcat``)::

    robot/collisions/<geometry>        the robot (violet)
    obstacles/<name>/shape             obstacles; the node ``obstacles/<name>`` carries the pose
    path[/<k>]/trace                   end-effector trace (line, vertex colours = P(collision))
    path[/<k>]/states/<i>              one sphere per path state at the end effector, coloured
    path[/<k>]/ghosts/<j>/collisions   a few translucent robot configurations along the path
    tracks/<name>/observations         sensor observations (white points)
    tracks/<name>/estimate             filtered estimates (blue line + points)
    tracks/<name>/horizon/<i>          predicted means with 2-sigma ellipsoids

Every function takes plain arrays, so the replanning episode (and anything else) can call it.
"""
from __future__ import annotations

import contextlib
import io
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import meshcat.geometry as mg
import meshcat.transformations as mtf
import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.viz import colors

if TYPE_CHECKING:                 # imported where it is used
    from pinocchio.visualize import MeshcatVisualizer

# meshcat's cylinder axis is y; ours (URDF, coal) is z
_Z_TO_Y = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])


class _ZCylinder(mg.Cylinder):
    def intrinsic_transform(self):
        return _Z_TO_Y


def material(rgba, **kw) -> mg.MeshPhongMaterial:
    rgba = tuple(rgba) + (1.0,) * (4 - len(rgba))
    return mg.MeshPhongMaterial(color=colors.to_hex_int(rgba), opacity=float(rgba[3]),
                                transparent=bool(rgba[3] < 1.0), **kw)


def shape_geometry(shape: str, dims: dict):
    """meshcat geometry of an obstacle/primitive shape (box size full extents, z-axis cylinders)."""
    if shape == "box":
        return mg.Box(np.asarray(dims["size"], dtype=float).tolist())
    if shape == "sphere":
        return mg.Sphere(float(dims["radius"]))
    if shape == "cylinder":
        return _ZCylinder(float(dims["length"]), float(dims["radius"]))
    if shape == "capsule":
        from pinocchio.visualize.meshcat_visualizer import createCapsule

        return createCapsule(float(dims["length"]), float(dims["radius"]))
    raise InputError(f"shape: expected box, sphere, cylinder or capsule, got {shape!r}")


# ----------------------------------------------------------------------------- kinematics helpers

def tool_point(robot) -> tuple[int, np.ndarray]:
    """``(joint, offset)``: the outermost point of the robot's last link, in that joint's frame.

    Direction ``d``: from the joint origin towards the mean of the last link's primitive centres;
    the point is ``d`` times the largest extent of a primitive along ``d`` (planar arm: the link
    tip; Panda: between the fingertips).
    """
    joint = max(p.joint for p in robot.primitives)
    prims = [p for p in robot.primitives if p.joint == joint]
    centres = np.array([p.placement[:3, 3] for p in prims])
    d = centres.mean(axis=0)
    if np.linalg.norm(d) < 1e-9:
        return joint, np.zeros(3)
    d = d / np.linalg.norm(d)
    best = 0.0
    for p in prims:
        c = p.placement[:3, 3]
        dl = p.placement[:3, :3].T @ d          # d in the primitive frame
        if p.shape == "sphere":
            ext = p.dims["radius"]
        elif p.shape == "box":
            ext = float(np.abs(dl) @ (0.5 * np.asarray(p.dims["size"])))
        elif p.shape == "mesh":
            ext = float((p.dims["vertices"] @ dl).max())
        else:                                    # cylinder / capsule along local z
            ext = p.dims["radius"] * np.sqrt(max(0.0, 1 - dl[2] ** 2)) + 0.5 * p.dims["length"] * abs(dl[2])
            if p.shape == "capsule":
                ext += p.dims["radius"] * abs(dl[2])
        best = max(best, float(c @ d + ext))
    return joint, best * d


def tool_positions(robot, Q) -> np.ndarray:
    """World positions (N, 3) of :func:`tool_point` for configurations ``Q`` (N, nq)."""
    joint, offset = tool_point(robot)
    return robot.points(np.atleast_2d(Q), [joint], [offset])[:, 0]


def densify(path, max_step: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Straight-line interpolation of a joint-space path: ``(Q (M, nq), waypoint index (K,) in Q)``.

    Each segment is cut into ``ceil(||dq||_inf / max_step)`` pieces (radians/metres per joint).
    """
    path = np.atleast_2d(np.asarray(path, dtype=float))
    if len(path) == 0:
        raise InputError("path: empty")
    out, idx = [path[:1]], [0]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / max_step)))
        f = np.arange(1, n + 1)[:, None] / n
        out.append(a + f * (b - a))
        idx.append(idx[-1] + n)
    return np.vstack(out), np.array(idx)


def ellipsoid_transform(mean, cov, n_sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """``(radii (3,), 4x4 pose)`` of the ``n_sigma`` ellipsoid of a 3-D Gaussian (position block)."""
    cov = np.asarray(cov, dtype=float)[:3, :3]
    cov = 0.5 * (cov + cov.T)
    w, V = np.linalg.eigh(cov)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    T = np.eye(4)
    T[:3, :3] = V
    T[:3, 3] = np.asarray(mean, dtype=float)[:3]
    return n_sigma * np.sqrt(np.clip(w, 0.0, None)), T


# ----------------------------------------------------------------------------- plain data

@dataclass
class TrackData:
    """One obstacle's track for drawing. Positions are world ``[x, y, z]``; covariances 3x3 (or 4x4,
    the position block is used). Any part may be empty."""

    name: str
    observations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))   # (No, 3)
    estimates: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))      # (Ne, 3)
    horizon_means: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (Nh, 3)
    horizon_covs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    horizon_times: np.ndarray | None = None

    @classmethod
    def from_tracker(cls, name, track, horizon=None, observations=None, until: float | None = None) -> TrackData:
        """From a :mod:`fastron_ompl.tracking.ukf` track (its filtered history, through ``track.estimate``),
        an optional :class:`~fastron_ompl.tracking.ukf.Horizon` and observations (positions (N, 3), or
        :class:`~fastron_ompl.world.sensor.Observation` objects, ``None`` entries skipped)."""
        obs = []
        for z in observations or []:
            if z is None:
                continue
            if hasattr(z, "position"):
                if until is not None and z.t > until + 1e-9:
                    continue
                z = z.position
            obs.append(np.asarray(z, dtype=float)[:3])
        times = [t for t in getattr(track, "times", []) if until is None or t <= until + 1e-9]
        est = np.array([track.estimate(t)[0][:3] for t in times]).reshape(-1, 3)
        hm = np.asarray(horizon.means)[:, :3] if horizon is not None else np.zeros((0, 3))
        hc = np.asarray(horizon.covs) if horizon is not None else np.zeros((0, 3, 3))
        return cls(name=name, observations=np.array(obs).reshape(-1, 3), estimates=est, horizon_means=hm,
                   horizon_covs=hc, horizon_times=None if horizon is None else np.asarray(horizon.times))


# ----------------------------------------------------------------------------- the view

class MeshcatView:
    """Draws into a ``meshcat.Visualizer`` (see :mod:`fastron_ompl.viz.server` for a local one)."""

    def __init__(self, vis, robot=None, p_max: float = 0.05):
        self.vis = vis
        self.robot = robot
        self.p_max = colors.check_p_max(p_max)
        self._robots: dict[str, MeshcatVisualizer] = {}

    # ---- robot
    def robot_visualizer(self, node: str = "robot", rgba=colors.ROBOT_RGBA):
        """A pinocchio ``MeshcatVisualizer`` for ``self.robot`` drawn under ``node`` (collision geometry)."""
        if node in self._robots:
            return self._robots[node]
        from pinocchio.visualize import MeshcatVisualizer

        r = self.robot
        import pinocchio as pin

        # primitives: an empty visual model, the collision geometry is what we draw (pinocchio needs
        # one); mesh robots: their visual meshes when the URDF has them
        visual = r.visual_model() if any(p.shape == "mesh" for p in r.primitives) else None
        pv = MeshcatVisualizer(r.model, r.geom_model, visual if visual is not None else pin.GeometryModel(),
                               data=r.model.createData())
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            pv.initViewer(viewer=self.vis)
            # pinocchio truncates 255 * c; hand it the centre of our rounded byte so both agree
            rgb = [(round(255 * float(c)) + 0.5) / 255 for c in rgba[:3]]
            pv.loadViewerModel(rootNodeName=node, collision_color=rgb + [float(rgba[3])])
        pv.displayCollisions(visual is None)
        pv.displayVisuals(visual is not None)
        self._robots[node] = pv
        return pv

    def draw_robot(self, q, node: str = "robot", rgba=colors.ROBOT_RGBA):
        pv = self.robot_visualizer(node, rgba)
        q = self.robot.check_q(q, "q")[0]
        pv.display(q)
        return pv

    def robot_at_frame(self, frame_vis, q, node: str = "robot") -> None:
        """Record the robot at ``q`` into an animation frame (``Animation.at_frame(...)``)."""
        pv = self._robots[node]
        keep = pv.viewer
        pv.viewer = frame_vis
        try:
            pv.display(np.asarray(q, dtype=float))
        finally:
            pv.viewer = keep

    # ---- obstacles
    def draw_obstacles(self, obstacles, t: float = 0.0, node: str = "obstacles") -> None:
        """``obstacles``: objects with ``name, shape, dims, pose(t)`` (scene obstacles); moving ones teal."""
        for o in obstacles:
            moving = bool(getattr(o, "moving", False))
            rgba = colors.MOVING_RGBA if moving else colors.OBSTACLE_RGBA
            if o.shape == "points":    # a point cloud: its points, each drawn the size of its ball
                pts = np.asarray(o.dims["points"], dtype=np.float32).T
                rgb = np.tile(np.asarray(rgba[:3], dtype=np.float32)[:, None], (1, pts.shape[1]))
                self.vis[f"{node}/{o.name}/shape"].set_object(mg.PointCloud(pts, rgb, size=2 * float(o.dims["radius"])))
            else:
                self.vis[f"{node}/{o.name}/shape"].set_object(shape_geometry(o.shape, o.dims), material(rgba))
            self.vis[f"{node}/{o.name}"].set_transform(np.asarray(o.pose(t), dtype=float))

    def obstacle_poses_at(self, target, poses: dict, node: str = "obstacles") -> None:
        """Set obstacle poses (name -> 4x4) on ``target``: the visualizer or an animation frame."""
        for name, T in poses.items():
            target[f"{node}/{name}"].set_transform(np.asarray(T, dtype=float))

    # ---- paths
    def path_probabilities(self, model, Q) -> np.ndarray:
        return np.clip(np.asarray(model.collision_probability(np.atleast_2d(Q)), dtype=float).reshape(-1), 0, 1)

    def draw_path(self, path, probabilities=None, node: str = "path", n_ghosts: int = 4, model=None,
                  max_step: float = 0.05, state_radius: float | None = None, ghost_opacity: float = 0.22):
        """Draw a joint-space path: end-effector trace and one sphere per interpolated state, both
        coloured by P(collision) (from ``probabilities`` per interpolated state, or ``model``, else
        grey), plus ``n_ghosts`` translucent robot configurations evenly spaced between start and goal.

        Returns ``(Q_dense, p_dense)`` (``p_dense`` is None when neither was given).
        """
        r = self.robot
        path = r.check_q(path, "path")
        Q, _ = densify(path, max_step)
        p = None
        if probabilities is not None:
            p = np.asarray(probabilities, dtype=float).reshape(-1)
            if p.size == len(path) and p.size != len(Q):      # given per waypoint: hold between them
                p = np.interp(np.linspace(0, len(path) - 1, len(Q)), np.arange(len(path)), p)
            if p.size != len(Q):
                raise InputError(f"probabilities: expected {len(Q)} values (densified path) or {len(path)} "
                                 f"(waypoints), got {p.size}")
        elif model is not None:
            p = self.path_probabilities(model, Q)
        rgb = (colors.probability_rgb(p, self.p_max) if p is not None
               else np.tile([0.85, 0.85, 0.85], (len(Q), 1)))
        X = tool_positions(r, Q)
        self.vis[f"{node}/trace"].set_object(mg.Line(
            mg.PointsGeometry(X.T.astype(np.float32), color=rgb.T.astype(np.float32)),
            mg.LineBasicMaterial(vertexColors=True, linewidth=3)))
        if state_radius is None:
            span = float(np.ptp(X, axis=0).max()) if len(X) > 1 else 0.5
            state_radius = float(np.clip(0.012 * max(span, 0.3), 0.006, 0.02))
        for i, (x, c) in enumerate(zip(X, rgb)):
            self.vis[f"{node}/states/{i}"].set_object(mg.Sphere(state_radius), material(tuple(c) + (1.0,)))
            self.vis[f"{node}/states/{i}"].set_transform(mtf.translation_matrix(x))
        if n_ghosts > 0 and len(Q) > 1:
            # interior states: the robot itself shows the start (and, animated, the goal)
            picks = np.unique(np.round(np.linspace(0, len(Q) - 1, n_ghosts + 2)[1:-1]).astype(int))
            for j, k in enumerate(picks):
                c = rgb[k] if p is not None else np.array([0.85, 0.85, 0.85])
                self.draw_robot(Q[k], node=f"{node}/ghosts/{j}", rgba=tuple(c) + (ghost_opacity,))
        return Q, p

    # ---- tracks
    def draw_tracks(self, tracks, node: str = "tracks", n_sigma: float = 2.0, max_ellipsoids: int = 12) -> None:
        """Observations (white points), estimates (blue line), horizon means + ``n_sigma`` ellipsoids."""
        for tr in tracks:
            base = f"{node}/{tr.name}"
            obs = np.asarray(tr.observations, dtype=float).reshape(-1, 3)
            if len(obs):
                self.vis[f"{base}/observations"].set_object(mg.Points(
                    mg.PointsGeometry(obs.T.astype(np.float32),
                                      color=np.tile(np.array(colors.OBSERVATION_RGB)[:, None], (1, len(obs))).astype(np.float32)),
                    mg.PointsMaterial(size=0.02)))
            est = np.asarray(tr.estimates, dtype=float).reshape(-1, 3)
            if len(est) > 1:
                self.vis[f"{base}/estimate"].set_object(mg.Line(
                    mg.PointsGeometry(est.T.astype(np.float32)),
                    mg.LineBasicMaterial(color=colors.to_hex_int(colors.ESTIMATE_RGB), linewidth=2)))
            means = np.asarray(tr.horizon_means, dtype=float).reshape(-1, 3)
            covs = np.asarray(tr.horizon_covs, dtype=float)
            if len(means) > 1:
                self.vis[f"{base}/horizon_line"].set_object(mg.Line(
                    mg.PointsGeometry(means.T.astype(np.float32)),
                    mg.LineBasicMaterial(color=colors.to_hex_int(colors.PREDICTION_RGBA), linewidth=2)))
            if len(means):
                picks = np.unique(np.round(np.linspace(0, len(means) - 1, min(max_ellipsoids, len(means)))).astype(int))
                for i in picks:
                    radii, T = ellipsoid_transform(means[i], covs[i], n_sigma)
                    if np.all(radii < 1e-6):
                        continue
                    radii = np.maximum(radii, 1e-3)
                    self.vis[f"{base}/horizon/{i}"].set_object(mg.Ellipsoid(radii.tolist()),
                                                              material(colors.PREDICTION_RGBA))
                    self.vis[f"{base}/horizon/{i}"].set_transform(T)

    # ---- camera and background
    def set_camera(self, target, eye) -> None:
        """Look at ``target`` from ``eye`` (world coordinates, z up).

        meshcat's orbit controls always look at the viewer's origin (a translated camera node is
        moved, not re-aimed), so the drawing -- with the grid and axes -- is shifted by ``-target``
        and the camera placed at ``eye - target``."""
        target = np.asarray(target, dtype=float)
        rel = np.asarray(eye, dtype=float) - target
        shift = mtf.translation_matrix(-target)
        for node in (self.vis, self.vis["/Grid"], self.vis["/Axes"]):
            node.set_transform(shift)
        self.vis["/Cameras/default"].set_transform(np.eye(4))
        # the camera object lives in meshcat's y-up 'rotated' frame: (x, y, z) -> (x, z, -y)
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [rel[0], rel[2], -rel[1]])

    def frame_scene(self, points, direction=None, distance: float = 0.9, legend_shift: float = 0.12) -> None:
        """Point the camera at the bounding box of ``points`` (N, 3); ``direction`` from the centre to
        the eye (default: from above for flat scenes, else from the front-left, above). The eye is
        ``distance`` box diagonals away: at 0.9, meshcat's 75 deg vertical field of view shows 1.4
        diagonals, so the box's bounding sphere fits with a 10 % margin. ``legend_shift`` (a fraction
        of the view height) moves the box right on the screen, out from under the legend at the top
        left."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        lo, hi = P.min(axis=0), P.max(axis=0)
        c = 0.5 * (lo + hi)
        size = max(float(np.linalg.norm(hi - lo)), 0.5)
        planar = (hi[2] - lo[2]) < 0.35 * size
        if direction is None:
            direction = [0.1, -0.3, 1.0] if planar else [-1.0, -0.55, 0.75]
        direction = np.asarray(direction, dtype=float)
        direction = direction / np.linalg.norm(direction)
        right = np.cross(-direction, [0.0, 0.0, 1.0])     # the screen's right, in the world
        if np.linalg.norm(right) < 1e-9:                  # looking straight down: the screen's right is +x
            right = np.array([1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        view_height = 2.0 * distance * size * np.tan(np.radians(75.0) / 2)
        target = c - legend_shift * view_height * right
        self.set_camera(target, target + distance * size * direction)
