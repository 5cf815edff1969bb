"""Animated episodes in meshcat: the robot moving, obstacles moving, the path changing at each replan.

An :class:`Episode` is plain data, so the replanning loop (issue 7) fills it directly::

    ep = Episode(times=t,                              # (T,) seconds
                 q=Q,                                  # (T, nq) executed configurations
                 obstacle_poses={"box": poses},        # name -> (T, 4, 4) true poses
                 replans=[Replan(t=0.0, path=P0, probabilities=p0, tracks=[TrackData(...)]), ...],
                 p_max=0.05, title="panda_shelf, seed 0")
    write_episode_html(ep, scene.obstacles, robot, "out.html")          # self-contained file
    write_episode_html(ep, scene.obstacles, robot, None, open_live=True) # live viewer on 127.0.0.1

Each replan's path (trace, coloured states, ghosts) and its tracks (observations, estimates,
predicted horizon with 2-sigma ellipsoids) live in their own node ``paths/<k>``; the animation
shows node ``k`` from ``replans[k].t`` until the next replan (``visible`` keyframes), moves the
robot along ``q`` and the obstacles along their poses. Without a replanning loop,
:func:`episode_from_path` builds an episode from one planned path, timed by the joint velocity
limits, with obstacles following their scene motion.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.viz import colors
from fastron_ompl.viz.html import default_items, legend_html, write_html
from fastron_ompl.viz.meshcat_view import MeshcatView, TrackData, tool_positions


@dataclass
class Replan:
    t: float                                   # when this path became the plan
    path: np.ndarray                           # (K, nq) waypoints
    probabilities: np.ndarray | None = None    # per waypoint (K,) or per densified state; None: unknown
    tracks: list[TrackData] = field(default_factory=list)
    label: str = ""


@dataclass
class Episode:
    times: np.ndarray                          # (T,)
    q: np.ndarray                              # (T, nq)
    obstacle_poses: dict = field(default_factory=dict)   # name -> (T, 4, 4)
    replans: list[Replan] = field(default_factory=list)
    p_max: float = 0.05
    title: str = ""
    lines: list[str] = field(default_factory=list)       # extra legend lines
    prob_label: str = "P(collision)"
    show_scale: bool = True                              # legend: the probability colour bar

    def check(self, robot=None) -> Episode:
        self.times = np.asarray(self.times, dtype=float).reshape(-1)
        self.q = np.atleast_2d(np.asarray(self.q, dtype=float))
        if len(self.times) == 0:
            raise InputError("episode.times: empty")
        if np.any(np.diff(self.times) < 0) or not np.all(np.isfinite(self.times)):
            raise InputError("episode.times: expected finite, non-decreasing times")
        if len(self.q) != len(self.times):
            raise InputError(f"episode.q: expected {len(self.times)} configurations (one per time), got {len(self.q)}")
        if robot is not None:
            robot.check_q(self.q, "episode.q")
        for name, P in self.obstacle_poses.items():
            P = np.asarray(P, dtype=float)
            if P.shape != (len(self.times), 4, 4):
                raise InputError(f"episode.obstacle_poses[{name!r}]: expected shape ({len(self.times)}, 4, 4), "
                                 f"got {P.shape}")
            self.obstacle_poses[name] = P
        colors.check_p_max(self.p_max)
        return self


def time_path(robot, path, speed: float = 0.5, fps: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """``(times, Q)``: the path at ``fps`` samples per second, each segment lasting
    ``max_j |dq_j| / (speed * v_max_j)`` (``speed``: fraction of the URDF velocity limits)."""
    path = robot.check_q(path, "path")
    vmax = robot.speed_limits(speed)
    seg = np.array([np.max(np.abs(b - a) / vmax) for a, b in zip(path[:-1], path[1:])])
    knots = np.concatenate([[0.0], np.cumsum(seg)])
    T = float(knots[-1])
    times = np.arange(0.0, T + 1e-9, 1.0 / fps)
    if times[-1] < T - 1e-9:
        times = np.append(times, T)
    if len(path) == 1:
        return np.array([0.0]), path.copy()
    Q = np.stack([np.interp(times, knots, path[:, j]) for j in range(robot.nq)], axis=1)
    return times, Q


def episode_from_path(scene, robot, path, probabilities=None, p_max: float = 0.05, speed: float = 0.5,
                      fps: float = 20.0, tracks=None, title: str = "", t0: float = 0.0) -> Episode:
    """One planned path executed open-loop from ``t0``; obstacles follow their scene motion."""
    times, Q = time_path(robot, path, speed, fps)
    times = times + t0
    poses = {o.name: np.stack([o.pose(t) for t in times]) for o in scene.obstacles}
    return Episode(times=times, q=Q, obstacle_poses=poses, p_max=p_max, title=title or scene.name,
                   replans=[Replan(t=t0, path=np.atleast_2d(path), probabilities=probabilities,
                                   tracks=list(tracks or []))]).check(robot)


def draw_episode(view: MeshcatView, episode: Episode, obstacles, fps: float | None = None, n_ghosts: int = 3,
                 play: bool = True, repetitions: int = 1, camera: bool = True, camera_direction=None):
    """Draw ``episode`` into ``view`` (static state at ``times[0]``) and attach the animation.

    ``obstacles``: scene obstacles (shapes; poses come from the episode where it has them).
    Returns the ``meshcat.animation.Animation``.
    """
    from meshcat.animation import Animation

    ep = episode.check(view.robot)
    view.p_max = colors.check_p_max(ep.p_max)
    view.draw_obstacles(obstacles, t=float(ep.times[0]))
    view.obstacle_poses_at(view.vis, {n: P[0] for n, P in ep.obstacle_poses.items()})
    view.draw_robot(ep.q[0])
    pts = [tool_positions(view.robot, ep.q)]
    for k, rp in enumerate(ep.replans):
        Qd, _ = view.draw_path(rp.path, rp.probabilities, node=f"paths/{k}", n_ghosts=n_ghosts)
        pts.append(tool_positions(view.robot, Qd))
        if rp.tracks:
            view.draw_tracks(rp.tracks, node=f"paths/{k}/tracks")
    starts = np.array([rp.t for rp in ep.replans])
    if len(ep.replans) > 1:
        active0 = _active(starts, ep.times[0])
        for k in range(len(ep.replans)):
            view.vis[f"paths/{k}"].set_property("visible", bool(k == active0))
    if camera:
        origin = np.zeros((1, 3))
        obst = np.array([P[:, :3, 3] for P in ep.obstacle_poses.values()]).reshape(-1, 3) if ep.obstacle_poses \
            else np.zeros((0, 3))
        view.frame_scene(np.vstack(pts + [origin, obst]), direction=camera_direction)
    if len(ep.times) < 2:
        return None
    if fps is None:
        dt = np.diff(ep.times)
        fps = float(np.clip(1.0 / np.median(dt[dt > 0]), 1.0, 60.0)) if np.any(dt > 0) else 20.0
    anim = Animation(default_framerate=fps)
    last = -1
    for i, t in enumerate(ep.times):
        frame = int(round((t - ep.times[0]) * fps))
        if frame == last:
            continue
        last = frame
        with anim.at_frame(view.vis, frame) as f:
            view.robot_at_frame(f, ep.q[i])
            view.obstacle_poses_at(f, {n: P[i] for n, P in ep.obstacle_poses.items()})
            if len(ep.replans) > 1:
                a = _active(starts, t)
                for k in range(len(ep.replans)):
                    f[f"paths/{k}"].set_property("visible", "boolean", bool(k == a))
    view.vis.set_animation(anim, play=play, repetitions=repetitions)
    return anim


def _active(starts, t) -> int:
    k = int(np.searchsorted(starts, t + 1e-9, side="right") - 1)
    return max(k, 0)


def episode_legend(ep: Episode, tracks: bool | None = None, obstacles=None) -> str:
    """The HTML legend; with ``obstacles`` (the scene's), only the kinds of obstacle present."""
    if tracks is None:
        tracks = any(rp.tracks for rp in ep.replans)
    kinds = {} if obstacles is None else {"static": any(not o.moving for o in obstacles),
                                          "moving": any(o.moving for o in obstacles)}
    lines = list(ep.lines)
    span = float(ep.times[-1] - ep.times[0])
    lines.append(f"{len(ep.replans)} plan(s), {span:.1f} s animated (meshcat: Open Controls > Animations)"
                 if len(ep.times) > 1 else "static view")
    return legend_html(ep.p_max if ep.show_scale else None, ep.title, lines, default_items(tracks, **kinds),
                       ep.prob_label)


def write_episode_html(episode: Episode, obstacles, robot, out, open_live: bool = False, title: str | None = None,
                       n_ghosts: int = 3, camera_direction=None, wait=None):
    """Write ``episode`` as one self-contained HTML file (``out``; None: skip) and/or, with
    ``open_live``, serve it live on 127.0.0.1 until ``wait()`` returns (default: Enter on stdin).

    Needs a local meshcat server only while writing; it is started here and shut down on return.
    Returns the written path (or None).
    """
    from fastron_ompl.viz.server import MeshcatServer

    written = None
    with MeshcatServer() as server:
        vis = server.visualizer()
        view = MeshcatView(vis, robot, episode.p_max)
        draw_episode(view, episode, obstacles, n_ghosts=n_ghosts, camera_direction=camera_direction)
        if out is not None:
            written = write_html(vis, out, episode_legend(episode, obstacles=obstacles),
                                 title or episode.title or "fastron-ompl")
        if open_live:
            print(f"live meshcat viewer: {server.web_url}  (Enter to stop)", flush=True)
            try:
                (wait or input)()
            except (EOFError, KeyboardInterrupt):
                pass
    return Path(written) if written is not None else None
