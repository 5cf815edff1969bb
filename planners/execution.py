"""Executed-motion simulation: the robot follows the current plan among the *true* moving obstacles.

Per control tick (``control_rate`` Hz, simulated time): the robot advances along its remaining
path by ``dt`` with all joints synchronised and the slowest at its velocity limit (times
``speed``); the obstacles are where their true motion puts them; the ground-truth checker
(coal) says whether the robot collides and how far it is from the obstacles. At every
``1/f_P`` the replanning loop runs one cycle. Three clocks:

- ``realtime`` (the default, and the basis of every safety number): the cycle's measured compute
  time passes on the simulated clock. The robot keeps following its last plan while the cycle runs;
  the cycle's plan takes effect when it ends (inside a control tick, to the microsecond); a cycle
  that overruns its period delays the next one (a deadline miss). Not bit-reproducible (compute
  times vary), but honest about latency.
- ``lockstep``: compute takes no simulated time, so a seed is a run. For debugging only.
- ``wall``: the loop runs in its own thread against the wall clock and the executor picks up
  whatever plan is published.

A new plan starts from the robot's state when it was made; the executor joins it from where
the robot is. A *hold* plan (no safe path found) stops the robot.

The episode ends at the first collision, at the goal, or after ``seconds``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from fastron_ompl.errors import InputError
from fastron_ompl.planners.replanning import LoopSettings, ReplanningLoop, RobotState

SUMMARY_FIELDS = ("scene", "seed", "p_max", "variant", "model", "mode", "reached_goal", "collision", "success",
                  "time_to_goal", "path_length", "n_replans", "n_cycles", "failed_cycles", "stale_cycles",
                  "plan_ms_mean", "plan_ms_max", "update_ms_mean", "cycle_ms_mean", "cycle_ms_p95", "cycle_ms_max",
                  "deadline_misses", "realtime_factor", "charge", "cycle_wall_ms_mean", "min_clearance", "hold_seconds",
                  "train_seconds", "wall_seconds")


@dataclass
class EpisodeSummary:
    scene: str
    seed: int
    p_max: float
    variant: str
    model: str
    reached_goal: bool
    collision: bool
    success: bool                   # goal reached within the time limit without any collision
    time_to_goal: float             # s from the start of motion (nan if not reached)
    path_length: float              # executed joint-space length (rad / m)
    n_replans: int                  # published plans after the first
    n_cycles: int
    failed_cycles: int
    stale_cycles: int
    plan_ms_mean: float             # planning time per cycle that planned
    plan_ms_max: float
    update_ms_mean: float           # model update (observe .. publish) per cycle
    cycle_ms_mean: float            # whole cycle
    min_clearance: float            # m, ground truth, over the ticks (<= 0: collision)
    hold_seconds: float             # s spent stopped on a hold plan
    train_seconds: float
    wall_seconds: float
    collision_time: float = float("nan")
    mode: str = "realtime"          # 'realtime' (compute charged), 'lockstep' (compute free) or 'wall'
    cycle_ms_p95: float = 0.0
    cycle_ms_max: float = 0.0
    deadline_misses: int = 0        # cycles longer than the period 1/f_P
    realtime_factor: float = float("inf")   # simulated seconds per second of loop compute (>= 1 keeps up)
    charge: str = "cpu"             # realtime: what a cycle costs, the loop thread's CPU time or its wall time
    cycle_wall_ms_mean: float = 0.0 # realtime: wall-clock time per cycle on this machine as it was

    def row(self) -> dict:
        return {k: getattr(self, k) for k in SUMMARY_FIELDS}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["cycle_ms"] = {"mean": self.cycle_ms_mean, "p95": self.cycle_ms_p95, "max": self.cycle_ms_max}
        return d


@dataclass
class EpisodeResult:
    summary: EpisodeSummary
    times: np.ndarray
    q: np.ndarray
    obstacle_poses: dict
    plans: list = field(default_factory=list)          # (t adopted, path, probabilities, reason)
    adoptions: list = field(default_factory=list)      # (t the plan was made, t it took effect, version)
    cycle_seconds: np.ndarray = field(default_factory=lambda: np.zeros(0))   # what each cycle was charged
    records: list = field(default_factory=list)        # CycleRecord per cycle
    stage_seconds: dict = field(default_factory=dict)

    def to_episode(self, p_max: float, title: str = ""):
        """The :class:`fastron_ompl.viz.episode.Episode` of this run (for ``write_episode_html``)."""
        from fastron_ompl.viz.episode import Episode, Replan

        replans = [Replan(t=t, path=P, probabilities=p, label=reason) for t, P, p, reason in self.plans if len(P) >= 1]
        s = self.summary
        lines = [f"p_max {p_max}, {s.variant}, {s.model}: "
                 f"{f'goal reached in {s.time_to_goal:.2f} s' if s.reached_goal else 'goal not reached'}"
                 f"{', COLLISION' if s.collision else ''}; {s.n_replans} replans; min clearance {s.min_clearance:.3f} m"]
        return Episode(times=self.times, q=self.q, obstacle_poses=self.obstacle_poses, replans=replans, p_max=p_max,
                       title=title or s.scene, lines=lines)


class PathFollower:
    """Follows a piecewise-linear path with synchronised joints at ``speed`` x velocity limits."""

    def __init__(self, robot, speed: float = 1.0):
        self.robot = robot
        self.vmax = robot.speed_limits(speed)
        self.path = np.zeros((0, robot.nq))
        self.k = 0                         # index of the next waypoint

    def set_path(self, q, path) -> None:
        """Follow ``path`` from ``q`` (its first waypoint is where the plan was made from: skipped
        when the robot is still there, else the robot first returns to it)."""
        path = np.atleast_2d(np.asarray(path, dtype=float))
        if len(path) == 0:
            self.path, self.k = np.zeros((0, self.robot.nq)), 0
            return
        start = 1 if np.max(np.abs(path[0] - q)) < 1e-9 else 0
        self.path = np.vstack([q[None, :], path[start:]])
        self.k = 1

    def remaining(self, q) -> np.ndarray:
        if len(self.path) == 0 or self.k >= len(self.path):
            return q[None, :].copy()
        return np.vstack([q[None, :], self.path[self.k:]])

    def advance(self, q, dt: float) -> np.ndarray:
        """Configuration after moving ``dt`` seconds along the path from ``q``."""
        q = q.copy()
        left = float(dt)
        while left > 1e-12 and self.k < len(self.path):
            target = self.path[self.k]
            need = float(np.max(np.abs(target - q) / self.vmax))
            if need <= left:
                q = target.copy()
                left -= need
                self.k += 1
            else:
                q = q + (target - q) * (left / need)
                left = 0.0
        return q


MODES = ("realtime", "lockstep", "wall")
CHARGES = ("cpu", "wall")
LOCKSTEP_PLAN_TIME = 0.5      # s of planning per cycle in lock-step (the budget before real time)


def simulate_episode(scene, robot=None, settings: LoopSettings | None = None, seed: int = 0, seconds: float = 20.0,
                     t0: float = 1.0, control_rate: float = 50.0, mode: str = "realtime", record: bool = True,
                     model=None, progress=None, charge: str = "cpu") -> EpisodeResult:
    """Run one episode (see the module notes) and return its summary and trajectory.

    ``mode``: 'realtime' (default: every cycle's compute time passes on the simulated clock -- the
    robot follows its last published plan meanwhile and a cycle's model and plan take effect when
    the cycle ends), 'lockstep' (compute is free: a seed is a run; for debugging only) or 'wall'
    (the loop in its own thread against the wall clock). ``t0``: the time the robot starts moving
    (the trackers see the obstacles from 0); ``seconds``: time limit after ``t0``. ``model``: a
    trained model to start from (default: trained at ``t0`` against the estimated world, as the
    robot would; the initial training is not charged). ``charge`` (real time): what a cycle costs
    on the clock -- 'cpu' (default), the loop thread's CPU time with BLAS held to one thread: the
    time the cycle takes on a core of its own, the same on a busy machine as on a quiet one; or
    'wall', its wall-clock time on this machine as it is (other processes' load included). Both are
    recorded per episode (``cycle_ms_*`` is the charged one, ``cycle_wall_ms_mean`` the wall one).
    ``progress(simulated_seconds, seconds, n_replans)``, if given, is called after every control tick.
    """
    from fastron_ompl.geometry.collision import GroundTruthChecker
    from fastron_ompl.world.scene import Scene, load_scene

    if mode not in MODES:
        raise InputError(f"mode: expected one of {MODES}, got {mode!r}")
    if charge not in CHARGES:
        raise InputError(f"charge: expected one of {CHARGES}, got {charge!r}")
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    robot = robot if robot is not None else scene.build_robot()
    s = settings if settings is not None else LoopSettings()
    if mode == "realtime" and charge == "cpu":
        s = dataclasses.replace(s, budget_clock="cpu")     # the planner's budget counts what is charged
    if mode == "lockstep":
        # compute is free: per-attempt budgets the planner rarely reaches keep a seed a run
        s = dataclasses.replace(s, plan_time=LOCKSTEP_PLAN_TIME if s.plan_time is None else s.plan_time,
                                plan_budget="attempt")
    if not (np.isfinite(seconds) and seconds > 0):
        raise InputError(f"seconds: expected a positive episode length, got {seconds!r}")
    if not (np.isfinite(control_rate) and control_rate > 0):
        raise InputError(f"control_rate: expected a rate in Hz > 0, got {control_rate!r}")
    if not any(o.moving for o in scene.obstacles):
        raise InputError(f"scene: {scene.name} has no moving obstacle")
    wall0 = time.perf_counter()
    truth = GroundTruthChecker.from_scene(scene, robot, t=t0)
    clock = None
    if mode == "wall":
        w0 = time.monotonic()
        clock = lambda: t0 + (time.monotonic() - w0)  # noqa: E731
    loop = ReplanningLoop(scene, robot, s, seed=seed, clock=clock, model=model)
    loop.initialise(t0)
    if mode == "wall":                                    # the clock starts now, after training
        w0 = time.monotonic()
    follower = PathFollower(robot, s.speed)
    q = np.array(scene.start, dtype=float)
    plan = loop.plan()
    follower.set_path(q, plan.path)
    plan_version = plan.version
    plans, adoptions = [], []

    def plan_probs(P, t):
        if len(P) == 0:
            return None
        _, m = loop.handle.view(t)
        return np.asarray(m.collision_probability(P), dtype=float)

    def adopt(p, t):
        nonlocal plan_version
        follower.set_path(q, p.path)
        plan_version = p.version
        adoptions.append((p.t, t, p.version))
        plans.append((t, p.path, plan_probs(p.path, t) if record else None, p.reason))

    plans.append((t0, plan.path, plan_probs(plan.path, t0) if record else None, plan.reason))
    dt = 1.0 / control_rate
    n_ticks = int(math.ceil(seconds * control_rate))
    per_cycle = max(1, int(round(loop.period * control_rate)))
    times, Q = [t0], [q.copy()]
    obstacle_poses = {o.name: [o.pose(t0)] for o in scene.obstacles} if record else {}
    truth.set_poses(scene.obstacle_poses(t0))
    min_clear = float(truth.distances(q[None, :]).distance[0])
    collision = bool(truth.collides(q[None, :])[0])
    collision_time = t0 if collision else float("nan")
    reached = False
    t_goal = float("nan")
    hold = 0.0
    length = 0.0
    charged = []                  # realtime: (start, charged compute seconds) per cycle
    walls = []                    # realtime: wall seconds per cycle
    blas_limit = None
    next_cycle = t0 + loop.period
    pending = None                # realtime: (time the running cycle ends, its plan)
    if mode == "wall":
        loop.start()
    if mode == "realtime" and charge == "cpu":
        # CPU-time charging counts the loop thread only: keep BLAS on it
        blas_limit = threadpool_limits(limits=1, user_api="blas")
    try:
        for i in range(1, n_ticks + 1):
            if collision or reached:
                break
            t_prev = t0 + (i - 1) * dt
            state = RobotState(t_prev, q.copy(), follower.remaining(q), plan_version)
            if mode == "lockstep" and (i - 1) % per_cycle == 0 and i > 1:
                loop.tick(t_prev, state)
            elif mode == "realtime" and pending is None and t_prev >= next_cycle - 1e-9:
                w, wc = time.perf_counter(), time.thread_time()
                loop.tick(t_prev, state)
                wall = time.perf_counter() - w
                c = time.thread_time() - wc if charge == "cpu" else wall
                charged.append((t_prev, c))
                walls.append(wall)
                pending = (t_prev + c, loop.plan())
                next_cycle = max(next_cycle + loop.period, t_prev + c)
            elif mode == "wall":
                loop.submit(state)
            step = dt
            if mode == "realtime":
                # the running cycle's plan takes effect when the cycle ends, inside this tick or later
                if pending is not None and pending[0] < t_prev + dt:
                    lead = max(0.0, pending[0] - t_prev)
                    q_new = follower.advance(q, lead)
                    length += float(np.linalg.norm(q_new - q))
                    if len(follower.path) == 0:
                        hold += lead
                    q = q_new
                    if pending[1].version != plan_version:
                        adopt(pending[1], pending[0])
                    pending, step = None, dt - lead
            else:
                p = loop.plan()
                if p.version != plan_version:
                    adopt(p, t_prev)
            if len(follower.path) == 0:
                hold += step
            q_new = follower.advance(q, step)
            length += float(np.linalg.norm(q_new - q))
            q = q_new
            t = t0 + i * dt
            if mode == "wall":
                lag = (t - t0) - (time.monotonic() - w0)
                if lag > 0:
                    time.sleep(lag)
            truth.set_poses(scene.obstacle_poses(t))
            d = float(truth.distances(q[None, :]).distance[0])
            min_clear = min(min_clear, d)
            if bool(truth.collides(q[None, :])[0]):
                collision, collision_time = True, t
            if np.max(np.abs(q - loop.goal)) <= 1e-6:
                reached, t_goal = True, t - t0
            times.append(t)
            Q.append(q.copy())
            if record:
                for o in scene.obstacles:
                    obstacle_poses[o.name].append(o.pose(t))
            if progress is not None:
                progress(t - t0, seconds, max(0, len(plans) - 1))
    finally:
        if mode == "wall":
            loop.stop()
        if blas_limit is not None:
            blas_limit.restore_original_limits()
    recs = list(loop.records)
    cyc = recs
    plan_ms = [r.seconds["replan"] * 1e3 for r in cyc if r.seconds.get("replan", 0) > 0]
    upd_keys = ("observe", "shift", "sample", "label", "update", "posterior", "horizon", "publish")
    # a cycle's time: charged wall time (realtime) or the sum of its stages
    cycle_s = np.array([c for _, c in charged]) if mode == "realtime" else \
        np.array([sum(r.seconds.values()) for r in cyc])
    sim_seconds = float(times[-1] - t0)
    summary = EpisodeSummary(
        scene=scene.name, seed=int(seed), p_max=float(s.p_max), variant=s.variant, model=loop.kind,
        reached_goal=reached, collision=collision, success=bool(reached and not collision),
        time_to_goal=t_goal, path_length=length, n_replans=max(0, len(plans) - 1), n_cycles=len(cyc),
        failed_cycles=sum(not r.ok for r in cyc), stale_cycles=sum(r.stale for r in cyc),
        plan_ms_mean=float(np.mean(plan_ms)) if plan_ms else 0.0, plan_ms_max=float(np.max(plan_ms)) if plan_ms else 0.0,
        update_ms_mean=float(np.mean([sum(r.seconds[k] for k in upd_keys) for r in cyc]) * 1e3) if cyc else 0.0,
        cycle_ms_mean=float(cycle_s.mean() * 1e3) if len(cycle_s) else 0.0,
        min_clearance=min_clear, hold_seconds=hold, train_seconds=loop.train_seconds,
        wall_seconds=time.perf_counter() - wall0, collision_time=collision_time, mode=mode,
        cycle_ms_p95=float(np.percentile(cycle_s, 95) * 1e3) if len(cycle_s) else 0.0,
        cycle_ms_max=float(cycle_s.max() * 1e3) if len(cycle_s) else 0.0,
        deadline_misses=int(np.sum(cycle_s > loop.period + 1e-9)),
        realtime_factor=float(sim_seconds / cycle_s.sum()) if cycle_s.sum() > 0 else float("inf"),
        charge=charge if mode == "realtime" else "", cycle_wall_ms_mean=float(np.mean(walls) * 1e3) if walls else 0.0)
    return EpisodeResult(summary=summary, times=np.array(times), q=np.array(Q),
                         obstacle_poses={k: np.stack(v) for k, v in obstacle_poses.items()},
                         plans=plans, adoptions=adoptions, records=recs, stage_seconds=loop.stage_seconds(),
                         cycle_seconds=cycle_s)
