"""The background replanning loop: one cycle at ``f_P`` from observations to a checked (new) path.

One cycle at time ``t`` (:meth:`ReplanningLoop.tick`), each stage timed:

1. ``observe``  -- fuse the sensor frames up to ``t`` into the UKF trackers (``world.advance``);
2. ``shift``    -- equivalent targets and IK shift of the support points (``DynamicUpdater``);
3. ``sample`` / ``label`` -- active set, labelled against the predicted world at ``t + 1/f_P``;
4. ``update``   -- warm-start Fastron update on a private working copy;
5. ``posterior`` -- weight posterior on a frozen copy (``ProbabilisticFastron``; skipped for 0/1
   models) and ``horizon`` -- predicted models over the next seconds (:mod:`fastron_ompl.planners.spacetime`);
6. ``publish``  -- :meth:`ModelHandle.publish`: one reference assignment of an immutable snapshot
   (**atomic swap**): a query holds either the old or the new snapshot, never a mixture;
7. ``check``    -- the remaining path (from the robot's reported state) against the new model:
   each state at the time the robot will be there (``spacetime='timed'``) or the maximum over the
   horizon (``'max'``, conservative default); risk = the largest P(collision) along it;
8. ``replan``   -- from the robot's state when the risk exceeds ``p_max``, when there is no plan, or
   every ``replan_period`` s (kept only if it reaches the goal sooner). When the robot's own state
   is above ``p_max`` (the obstacle is coming to it), it first *evades* (``escape='evade'``): of
   ``evade_candidates`` straight moves of up to ``evade_time`` s, it takes the one whose largest
   P(collision) is lowest, if that is below staying put; only when no move lowers the risk does it
   plan with the threshold relaxed to just above its own state. A failed plan below ``p_max``
   publishes a *hold* (empty) plan: the robot stops.

The loop runs either in lock-step (the executed-motion simulation calls :meth:`tick` at simulated
times: deterministic, a seed is a run) or as a background thread (:meth:`start` / :meth:`stop`)
paced by a clock, fed through a **bounded queue** of robot states (:meth:`submit`; when full the
oldest state is dropped). An exception in a cycle is logged, counted and survived; when no model
has been published for longer than ``stale_after`` seconds the handle answers P = 1 everywhere
(every state unsafe) until a cycle succeeds again.
"""
from __future__ import annotations

import collections
import copy
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.ompl_adapters import check_p_max
from fastron_ompl.planners.spacetime import HorizonModel, path_times, predict_horizon, relative_motion, timed_dense_path
from fastron_ompl.validation import as_batch

if TYPE_CHECKING:                 # these are imported where they are used
    from fastron_ompl.dynamic.exploitation import NearestPairs
    from fastron_ompl.dynamic.updater import DynamicUpdater
    from fastron_ompl.models.base import LearnedModel
    from fastron_ompl.probabilistic.distance_field import TrackedDistanceModel

log = logging.getLogger("fastron_ompl.replanning")

VARIANTS = ("ik", "gaussian", "frozen", "workspace", "exact")
FIELD_VARIANTS = ("workspace", "exact")   # tracked distance fields (no C-space model, no labels per cycle)
MODEL_KINDS = ("auto", "probabilistic", "fastron", "exact-balls")
SPACETIME = ("max", "timed")
ESCAPES = ("evade", "plan")
RISK_RULES = ("state", "path")   # remaining path judged by its largest P, or by its path-risk bound
SIMPLIFY_SHARE = 0.1          # of a cycle period for OMPL's path simplification (it runs to its limit)
MIN_ATTEMPT = 0.005           # s: a planning attempt with less of the cycle's budget left is not started
INITIAL_PLAN_TIME = 1.0       # s: the first plan, made before the robot moves (not charged)
CYCLE_SHARE = 0.7             # of a period: a cycle's planning stops this long after the cycle began
EVADE_MAX_STATES = 2048       # states per evasion move set at the full count; planar arms need <= 1024
EVADE_COARSE_STATES = 8       # states per move when ranking every candidate
EVADE_REFINE = 4              # best-ranked candidates judged at the full count
STAGES = ("observe", "shift", "sample", "label", "update", "posterior", "horizon", "publish", "check", "replan")
# Escape by a relaxed plan: tried only while the robot's own P(collision) is below RELAX_CEILING
# (above it the model calls the state a collision: leaving it is the evasion's job), with the
# threshold just above that P (RELAX_FACTOR), so the start passes and no state on the path is
# riskier than standing still.
RELAX_CEILING = 0.5
RELAX_FACTOR = 1.05


class Trigger(StrEnum):
    """Why a cycle plans."""

    NO_PLAN = "no plan"        # the robot holds or its path is used up
    RISK = "risk"              # the remaining path's risk is above risk_limit
    PERIODIC = "periodic"      # replan_period elapsed: look for a faster path


class Outcome(StrEnum):
    """What a replanning call did."""

    ADOPTED = "adopted"        # a new path to the goal takes effect
    EVADED = "evaded"          # the robot's own state is above p_max: an evasive move takes effect
    NOT_FASTER = "not faster"  # periodic: a path was found but reaches the goal no sooner; kept the old
    KEPT = "kept"              # no new path; the current one stays (periodic, or holding is riskier)
    NO_PATH_EVADED = "no path, evaded"   # no path to the goal; an evasive move instead
    HELD = "held"              # no path and no evasion: the robot holds where it is


@dataclass(frozen=True)
class Replan:
    """A replanning call's trigger and outcome (``str``: "risk: adopted")."""

    trigger: Trigger
    outcome: Outcome

    def __str__(self) -> str:
        return f"{self.trigger.value}: {self.outcome.value}"



# ---------------------------------------------------------------------------- atomic swap

@dataclass(frozen=True)
class ModelSnapshot:
    """An immutable published model: ``model`` answers ``collision_probability`` (a
    :class:`~fastron_ompl.planners.spacetime.HorizonModel`); ``t`` the world time it stands for."""

    version: int
    t: float
    model: object
    published_at: float


class AllUnsafe:
    """The stale-model answer: P(collision) = 1 for every configuration."""

    def collision_probability(self, Q) -> np.ndarray:
        return np.ones(len(as_batch(Q, None, "Q")))

    def probability_at(self, Q, times) -> np.ndarray:
        return self.collision_probability(Q)


class ModelHandle:
    """Holds the current :class:`ModelSnapshot`; planner queries read it, the loop swaps it.

    ``publish`` builds a new snapshot and replaces the one reference ``_snap`` (a single attribute
    store: atomic under the interpreter; writers are serialised by a lock so versions increase).
    Readers never lock: :meth:`snapshot` reads ``_snap`` once and everything they compute comes from
    that object. Published models must not be mutated afterwards (the loop publishes copies).

    Stale rule: with ``stale_after`` (s), a snapshot older than that at ``clock()`` (the same time
    base as ``t``) is replaced by :class:`AllUnsafe` in :meth:`view` and
    :meth:`collision_probability`.
    """

    def __init__(self, clock=time.monotonic, stale_after: float | None = None):
        if stale_after is not None and not (np.isfinite(stale_after) and stale_after > 0):
            raise InputError(f"stale_after: expected a positive number of seconds or None, got {stale_after!r}")
        self.clock = clock
        self.stale_after = stale_after
        self._snap: ModelSnapshot | None = None
        self._lock = threading.Lock()
        self.n_published = 0

    def publish(self, model, t: float) -> ModelSnapshot:
        if not callable(getattr(model, "collision_probability", None)):
            raise InputError(f"model: expected an object with collision_probability(Q), got {type(model).__name__}")
        with self._lock:
            v = 0 if self._snap is None else self._snap.version + 1
            snap = ModelSnapshot(v, float(t), model, float(self.clock()))
            self._snap = snap                       # the swap
            self.n_published += 1
        return snap

    def snapshot(self) -> ModelSnapshot:
        snap = self._snap
        if snap is None:
            raise InputError("model: nothing published yet")
        return snap

    def age(self, snap: ModelSnapshot | None = None, now: float | None = None) -> float:
        snap = snap or self.snapshot()
        return float((self.clock() if now is None else now) - snap.t)

    def is_stale(self, snap: ModelSnapshot | None = None, now: float | None = None) -> bool:
        return self.stale_after is not None and self.age(snap, now) > self.stale_after

    def view(self, now: float | None = None):
        """``(snapshot, model)``: the model to judge with now (:class:`AllUnsafe` when stale)."""
        snap = self.snapshot()
        return snap, (AllUnsafe() if self.is_stale(snap, now) else snap.model)

    def query(self, Q, now: float | None = None) -> tuple[int, np.ndarray]:
        """``(version, P(collision))`` of ``Q`` from one snapshot (version -1: stale, all unsafe)."""
        snap, m = self.view(now)
        p = np.asarray(m.collision_probability(Q), dtype=float)
        return (-1 if isinstance(m, AllUnsafe) else snap.version), p

    def collision_probability(self, Q) -> np.ndarray:
        """The OMPL adapters' protocol, per call consistent (one snapshot per call)."""
        return self.query(Q)[1]


@dataclass(frozen=True)
class PlanSnapshot:
    """A published plan: ``path`` (K, nq) waypoints from the robot's state at ``t`` to the goal, or
    an empty path (``hold``: stop where you are)."""

    version: int
    t: float
    path: np.ndarray
    reason: str

    @property
    def hold(self) -> bool:
        return len(self.path) == 0


@dataclass
class RobotState:
    """What the executor reports: time, configuration and the remaining path it is following
    (``remaining[0] == q``), plus the plan version it follows."""

    t: float
    q: np.ndarray
    remaining: np.ndarray
    plan_version: int = -1


# ---------------------------------------------------------------------------- settings

@dataclass
class LoopSettings:
    """Replanning-loop parameters.

    ``rate``: f_P (Hz; None: the scene's ``tracker.rate``); ``variant``: 'ik' | 'gaussian'
    exploitation, or 'frozen' (the model trained at the start, never updated) -- the report's
    C-space Fastron -- or 'workspace' (:class:`~fastron_ompl.probabilistic.distance_field.TrackedDistanceModel`:
    per-obstacle distance fields moved with the tracked poses, probabilities from the trackers'
    covariances; nothing to train or label) or 'exact' (the same at the tracked means, covariances
    ignored: true collision knowledge at the tracked poses, the best a 0/1 model can do with these
    trackers); ``model``:
    'probabilistic' (weight posterior, real probabilities; single Fastron only), 'fastron' (0/1),
    'auto' (probabilistic when possible), or 'exact-balls' with the field variants (the exact ball
    checker of :mod:`fastron_ompl.geometry.exact_balls` at the tracked means, 0/1); ``horizon`` (s) and
    ``horizon_steps``: predicted models
    (probabilistic only); ``spacetime``: 'max' | 'timed' path checks; ``stale_after`` (s; None:
    never stale; default 3 cycles); ``replan_period`` (s; 0: only when unsafe); ``planner``,
    ``plan_time`` (s of planning per cycle, shared by its attempts; None: half the period); ``speed``: fraction of the
    joint velocity limits; ``queue_size``:
    bounded robot-state queue of the threaded loop; ``allowance`` / ``sigma`` / ``exploration``:
    cycle budget (None: the scene's model settings); ``n_fit``: labelled configurations per
    weight-posterior fit (None: the scene's ``model.posterior_samples``); ``prior_precision``: the weight posterior's
    prior precision ``a`` (None: MacKay evidence on the first fit, kept afterwards). On separable
    labels the evidence runs to its floor 0.01 (prior variance 100 per weight); the data then barely
    constrain the weights, the predicted models multiply that variance by the support points' spread,
    and P(collision) exceeds 0.01 on free space, the goal included. a = 1 was chosen on seeds 0-29 of
    ``planar_2dof_crossing`` (success at p_max 0.01 from 15/30 to 30/30, no collision); the recorded
    sweep uses other seeds. ``evade_time`` / ``evade_candidates``: the evasive step (see the module
    notes; ``evade_time=0``: hold); ``escape``: 'evade' first (default) or 'plan' first (a relaxed
    plan to the goal; the order before 2026-12-16: on ``planar_4dof_crossing``, whose model is
    softer, such plans led through states at P ~ 0.2 into the box).
    ``risk_rule``: the remaining path is held to ``p_max`` by its largest P(collision) ('state') or
    to ``path_risk`` by its path-risk bound ('path': :mod:`fastron_ompl.path_risk`, min of the union
    and chain bounds; new plans are then asked for ``plan(..., path_risk=path_risk)``); the robot's
    own state and evasion keep the per-state ``p_max``.
    """

    p_max: float = 0.05
    rate: float | None = None
    variant: str = "ik"
    model: str = "auto"
    horizon: float = 1.0
    horizon_steps: int = 5
    spacetime: str = "max"
    stale_after: float | None = -1.0          # -1: 3 cycle periods
    replan_period: float = 1.0
    planner: str = "RRTConnect"
    plan_time: float | None = None            # s of planning per cycle (None: half the cycle period)
    plan_budget: str = "cycle"                # 'cycle': a cycle's attempts share plan_time; 'attempt': each has it
    budget_clock: str = "wall"                # plan_time counts 'wall' time or this thread's 'cpu' time
    speed: float = 1.0
    queue_size: int = 16
    allowance: int | None = None
    sigma: float | None = None
    exploration: float | None = None
    check_resolution: float = 0.01            # fraction of the joint box diagonal (as OMPL's)
    n_fit: int | None = None                  # labelled configurations per posterior fit (None: the scene's)
    prior_precision: float | None = 1.0       # weight prior precision a of the posterior (None: evidence)
    evade_time: float = 0.5                   # s of motion an evasive step may take (0: hold instead)
    evade_candidates: int = 64                # straight moves tried per evasion (one batched model call)
    escape: str = "evade"                     # robot above p_max: 'evade' first, or 'plan' (relaxed) first
    risk_rule: str = "state"                  # remaining-path check: 'state' (max P <= p_max) or 'path' (bound)
    path_risk: float = 0.05                   # 'path': the remaining path's risk bound must stay <= this

    def __post_init__(self):
        self.p_max = check_p_max(self.p_max)
        from fastron_ompl.path_risk import check_risk

        self.path_risk = check_risk(self.path_risk)
        for name, allowed in (("variant", VARIANTS), ("model", MODEL_KINDS), ("spacetime", SPACETIME),
                              ("escape", ESCAPES), ("plan_budget", ("cycle", "attempt")),
                              ("budget_clock", ("wall", "cpu")), ("risk_rule", RISK_RULES)):
            if getattr(self, name) not in allowed:
                raise InputError(f"{name}: expected one of {allowed}, got {getattr(self, name)!r}")
        if self.variant in FIELD_VARIANTS and self.model not in ("auto", "exact-balls"):
            raise InputError(f"model: variant {self.variant!r} publishes distance fields ('auto') or the exact ball "
                             f"checker ('exact-balls'); {self.model!r} is a C-space Fastron (variants ik, gaussian, frozen)")
        if int(self.evade_candidates) < 1:
            raise InputError(f"evade_candidates: expected an integer >= 1, got {self.evade_candidates!r}")
        for name in ("horizon", "replan_period", "evade_time"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{name}: expected a number of seconds >= 0, got {v!r}")
        for name in ("plan_time", "speed", "check_resolution"):
            v = getattr(self, name)
            if name == "plan_time" and v is None:
                continue
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: expected a number > 0, got {v!r}")
        if self.rate is not None and not (np.isfinite(self.rate) and self.rate > 0):
            raise InputError(f"rate: expected a rate in Hz > 0, got {self.rate!r}")
        if self.prior_precision is not None and not (np.isfinite(self.prior_precision) and self.prior_precision > 0):
            raise InputError(f"prior_precision: expected a number > 0 or None, got {self.prior_precision!r}")
        if self.n_fit is not None and int(self.n_fit) < 10:
            raise InputError(f"n_fit: expected an integer >= 10, got {self.n_fit!r}")
        if int(self.queue_size) < 1:
            raise InputError(f"queue_size: expected an integer >= 1, got {self.queue_size!r}")
        if int(self.horizon_steps) < 0:
            raise InputError(f"horizon_steps: expected an integer >= 0, got {self.horizon_steps!r}")


@dataclass
class CycleRecord:
    t: float
    ok: bool
    seconds: dict = field(default_factory=dict)
    error: str = ""
    version: int = -1                 # published model version (-1: none published)
    risk: float = float("nan")        # risk of the remaining path after the update
    stale: bool = False
    replanned: Replan | None = None   # the cycle's replanning call, if it made one


# ---------------------------------------------------------------------------- the loop

def freeze(model, robot):
    """A deep copy of ``model`` sharing the (read-only) robot: safe to publish while the working
    model keeps being updated."""
    return copy.deepcopy(model, memo={id(robot): robot})


class ReplanningLoop:
    """The replanning loop of one robot among the scene's moving obstacles (see the module notes).

    ``world``: a :class:`~fastron_ompl.tracking.worlds.TrackedWorld` (default, seeded from ``seed``) or
    :class:`~fastron_ompl.tracking.worlds.TruthWorld`; ``clock``: the time base of the stale rule (the
    simulation passes its simulated time).
    """

    def __init__(self, scene, robot, settings: LoopSettings | None = None, seed: int = 0, world=None,
                 clock=None, model=None, goal=None):
        from fastron_ompl.dynamic.updater import CycleSettings, make_world
        from fastron_ompl.geometry.collision import GroundTruthChecker
        from fastron_ompl.models.per_link import PerLinkFastron
        from fastron_ompl.planners.setup import check_config, max_extent

        self.scene, self.robot = scene, robot
        self.s = s = settings if settings is not None else LoopSettings()
        self.seed = int(seed)
        self.rng = np.random.default_rng([self.seed, 7])
        self.goal = check_config(robot, scene.goal if goal is None else goal, "goal")
        self.period = 1.0 / float(s.rate if s.rate is not None else scene.tracker.rate)
        # a planning attempt that fails holds the cycle for its whole limit: by default half a period
        self.plan_time = float(s.plan_time) if s.plan_time is not None else 0.5 * self.period
        # the clock of the planning budget and of the stage times: wall, or this thread's CPU time
        self._cost_clock = time.thread_time if s.budget_clock == "cpu" else time.perf_counter
        self.world = world if world is not None else make_world(scene, "tracker", np.random.default_rng([self.seed, 1]))
        # every label the loop learns from (initial training, cycle updates, posterior fits) calls
        # "collision" closer than the scene's label_margin: obstacles grown by it, as in training
        self.labeller = GroundTruthChecker.from_scene(scene, robot).with_margin(scene.model.label_margin)
        ms = scene.model
        self.cycle_settings = CycleSettings(
            allowance=ms.allowance if s.allowance is None else int(s.allowance),
            sigma=ms.sigma if s.sigma is None else float(s.sigma),
            exploration=ms.exploration if s.exploration is None else float(s.exploration))
        self.step_len = s.check_resolution * max_extent(robot)
        self._sim_now = 0.0
        self.clock = clock if clock is not None else (lambda: self._sim_now)
        stale = s.stale_after
        if s.variant == "frozen":
            stale = None                         # a frozen model never claims to be current
        elif stale is not None and stale < 0:
            stale = 3.0 * self.period
        self.handle = ModelHandle(clock=self.clock, stale_after=stale)
        self.plan_ref: PlanSnapshot | None = None
        self._plan_lock = threading.Lock()
        self._per_link_cls = PerLinkFastron
        self._initial_model = model
        self.model: LearnedModel | TrackedDistanceModel | None = None
        self.kind: str | None = None
        self.field: TrackedDistanceModel | None = None   # the field variants' distance model
        self.updater: DynamicUpdater | None = None
        self.nearest: NearestPairs | None = None
        self.records: collections.deque = collections.deque(maxlen=100_000)
        self.n_failures = 0
        self.n_cycles = 0
        self.n_replans = 0
        self.n_goal_rejected = 0                 # plans skipped because the model rejects the goal
        self.t_last_replan = -np.inf
        self._plan_deadline = 0.0                # _cost_clock time the current cycle's planning ends
        self._budget = 0.0                       # planning seconds of the current call
        self._cycle_end = np.inf                 # _cost_clock time by which a cycle's planning stops
        self.train_seconds = 0.0
        self._prior_precision = s.prior_precision   # None: estimated by the evidence on the first fit
        self._n_posterior_fits = 0
        self._last_posterior = None              # (support_, w_) of the last fit: the next one's warm start
        # threaded mode
        self._queue: queue.Queue = queue.Queue(maxsize=int(s.queue_size))
        self.n_dropped = 0
        self.n_overruns = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._tick_lock = threading.Lock()
        self.latest_state: RobotState | None = None

    # ------------------------------------------------------------------ set-up
    def initialise(self, t0: float, q0=None) -> ReplanningLoop:
        """Train the model at ``t0`` against the estimated world (or take the given one), publish
        it with its horizon, and plan from ``q0`` (default: the scene's start)."""
        from fastron_ompl.dynamic.exploitation import NearestPairs
        from fastron_ompl.dynamic.updater import DynamicUpdater, initial_model
        from fastron_ompl.planners.setup import check_config

        self._sim_now = float(t0)
        q0 = check_config(self.robot, self.scene.start if q0 is None else q0, "start")
        self.world.advance(t0)
        if self.s.variant in FIELD_VARIANTS:
            return self._initialise_field(t0, q0)
        self.world.state(t0).apply(self.labeller)
        t_start = time.perf_counter()
        model = self._initial_model if self._initial_model is not None else \
            initial_model(self.scene.model, self.robot, self.labeller, np.random.default_rng([self.seed, 2]))
        self.train_seconds = time.perf_counter() - t_start
        self.model = model
        kind = self.s.model
        if kind == "exact-balls":
            raise InputError("model: 'exact-balls' is a checker at the tracked poses; use it with variant "
                             "'workspace' or 'exact', not with the C-space Fastron's variants")
        is_single = not isinstance(model, self._per_link_cls)
        if kind == "auto":
            kind = "probabilistic" if is_single else "fastron"
        if kind == "probabilistic" and not is_single:
            raise InputError("model: 'probabilistic' needs a single Fastron; the scene's model.per_link is true "
                             "(use model 'fastron' or 'auto')")
        self.kind = kind
        if self.s.variant != "frozen":
            self.updater = DynamicUpdater(model, self.robot, self.labeller, self.world,
                                          "gaussian" if self.s.variant == "gaussian" else "ik",
                                          self.cycle_settings, self.rng)
        self.nearest = NearestPairs(self.robot, self.labeller.obstacles)
        sec = dict.fromkeys(STAGES, 0.0)
        # no horizon at t0: the trackers have only just started (their predicted spread is large);
        # the first cycle, 1/f_P later, publishes the first horizon and checks the plan against it
        self._publish(freeze(model, self.robot), t0, t0, 0.0, sec)
        # before the robot moves there is time: the first plan gets INITIAL_PLAN_TIME at least
        self.tick_replan(RobotState(t0, q0, q0[None, :]), reason=Trigger.NO_PLAN, sec=sec,
                         budget=max(self.plan_time, INITIAL_PLAN_TIME))
        return self

    def _initialise_field(self, t0: float, q0) -> ReplanningLoop:
        from fastron_ompl.probabilistic.distance_field import TrackedDistanceModel

        t_start = time.perf_counter()
        margin = self.scene.model.label_margin
        self.field = self._initial_model if self._initial_model is not None else \
            TrackedDistanceModel(self.robot, self.scene.obstacles, margin=margin)
        self.model, self.kind = self.field, "field"
        if self.s.model == "exact-balls":
            from fastron_ompl.geometry.exact_balls import ExactBallChecker

            # the exact ball check of the same cover at the tracked means (0/1), one per instant
            self._exact = ExactBallChecker(self.robot, self.scene.obstacles, margin=margin,
                                           cover=(self.field.ball_joints, self.field.ball_offsets,
                                                  self.field.ball_radii))
            self.kind = "exact-balls"
        self.train_seconds = time.perf_counter() - t_start
        sec = dict.fromkeys(STAGES, 0.0)
        self._publish_field(t0, sec)
        # before the robot moves there is time: the first plan gets INITIAL_PLAN_TIME at least
        self.tick_replan(RobotState(t0, q0, q0[None, :]), reason=Trigger.NO_PLAN, sec=sec,
                         budget=max(self.plan_time, INITIAL_PLAN_TIME))
        return self

    def _publish_field(self, t: float, sec: dict) -> ModelSnapshot:
        """One cycle of the field variants: the trackers' belief at ``t`` about ``t .. t + 1/f_P +
        horizon`` (``horizon_steps`` + 1 instants) becomes one instance per moving obstacle and
        instant, each valid for the half-steps around it; published for ``t + 1/f_P``."""
        from fastron_ompl.probabilistic.distance_field import Instance

        t0 = self._cost_clock()
        self.world.advance(t)
        t1 = self._cost_clock()
        sec["observe"] += t1 - t0
        n = max(1, int(self.s.horizon_steps))
        step = (self.period + self.s.horizon) / n
        times = t + step * np.arange(n + 1)
        states = self.world.states(t, times, step=step)
        if self.kind == "exact-balls":
            posed = HorizonModel(times, [self._exact.posed(st.poses) for st in states])
        else:
            assert self.field is not None         # set by _initialise_field
            uncertain = self.s.variant == "workspace"
            instances = [Instance(k, st.poses[k], st.covs[k] if uncertain else None,
                                  -np.inf if j == 0 else tau - step / 2, np.inf if j == n else tau + step / 2)
                         for j, (tau, st) in enumerate(zip(times, states)) for k in self.field.moving]
            posed = self.field.at(instances, t)
        t2 = self._cost_clock()
        sec["horizon"] += t2 - t1
        snap = self.handle.publish(posed, t + self.period)
        sec["publish"] += self._cost_clock() - t2
        return snap

    # ------------------------------------------------------------------ stages
    def _publish(self, frozen, t_obs: float, t_model: float, lead: float, sec: dict) -> ModelSnapshot:
        t0 = self._cost_clock()
        pm = frozen
        if self.kind == "probabilistic":
            pm = self._posterior(frozen)
        t1 = self._cost_clock()
        sec["posterior"] += t1 - t0
        if self.kind == "probabilistic" and self.s.variant != "frozen" and lead > 0:
            state = self.world.state(t_obs) if lead <= 0 else self.world.next_state(t_obs, lead)
            hz, _ = predict_horizon(pm, self.robot, state, lambda h: relative_motion(self.world, t_obs, lead, h),
                                    self.nearest, self.s.horizon, self.s.horizon_steps,
                                    damping=self.cycle_settings.damping, target=self.cycle_settings.target)
        else:
            hz = HorizonModel([t_model], [pm])
        t2 = self._cost_clock()
        sec["horizon"] += t2 - t1
        snap = self.handle.publish(hz, t_model)
        sec["publish"] += self._cost_clock() - t2
        return snap

    def _posterior(self, frozen):
        """Weight posterior of ``frozen`` fitted on ``n_fit`` fresh configurations (half around the
        support points, half uniform) labelled against the world the labeller is set to (the
        predicted world of the cycle). The first fit re-estimates the prior precision (evidence);
        later cycles keep it (a few Newton steps, no evidence loop)."""
        from fastron_ompl.models.training import active_samples
        from fastron_ompl.probabilistic.laplace import ProbabilisticFastron

        n_fit = self.scene.model.posterior_samples if self.s.n_fit is None else self.s.n_fit
        n = int(n_fit) * (5 if self._n_posterior_fits == 0 else 1)   # the first fit: 5x the data
        self._n_posterior_fits += 1
        Q = active_samples(self.robot, frozen.support_, n, self.cycle_settings.sigma, 0.5, self.rng)
        y = self.labeller.labels(Q)
        if self._prior_precision is None:
            pf = ProbabilisticFastron(frozen).fit(Q, y)
            self._prior_precision = float(pf.prior_precision_)
        else:
            pf = ProbabilisticFastron(frozen, prior_precision=self._prior_precision, evidence_iters=0,
                                      max_newton=20, init_weights=self._warm_start(frozen)).fit(Q, y)
        self._last_posterior = (pf.support_, pf.w_)
        return pf

    def _warm_start(self, frozen):
        """Newton's starting point for this cycle's posterior: the last posterior's weights on the
        support points that are still there (the Fastron update keeps most of them), 0 on new ones.
        The mode is unique (log-concave likelihood, Gaussian prior), so only the step count changes."""
        if self._last_posterior is None:
            return None
        S, w = self._last_posterior
        index = {row.tobytes(): j for j, row in enumerate(S)}
        w0 = np.zeros(len(frozen.support_) + 1)
        w0[0] = w[0]
        for i, row in enumerate(frozen.support_):
            j = index.get(row.tobytes())
            if j is not None:
                w0[i + 1] = w[j + 1]
        return w0

    def _update(self, t: float, sec: dict) -> ModelSnapshot:
        t0 = self._cost_clock()
        self.world.advance(t)
        sec["observe"] += self._cost_clock() - t0
        assert self.updater is not None           # _update runs for the updating variants only
        rep = self.updater.step(t, self.period)
        sec["shift"] += rep.seconds.get("targets", 0.0) + rep.seconds.get("jacobians", 0.0)
        sec["sample"] += rep.seconds.get("sampling", 0.0)
        sec["label"] += rep.seconds.get("labelling", 0.0)
        sec["update"] += rep.seconds.get("update", 0.0)
        t0 = self._cost_clock()
        frozen = freeze(self.model, self.robot)
        sec["publish"] += self._cost_clock() - t0
        return self._publish(frozen, t, t + self.period, self.period, sec)

    def path_risk(self, model, Q, t: float) -> tuple[float, np.ndarray, np.ndarray]:
        """``(risk, dense states, their probabilities)`` of the path ``Q`` started at ``t``: the
        largest P(collision) along it, or with ``risk_rule='path'`` its path-risk bound
        (:func:`fastron_ompl.path_risk.path_risk_bound`, judged as :meth:`_judge` does)."""
        D, times = timed_dense_path(self.robot, Q, self.step_len, t, self.s.speed)
        if self.s.risk_rule == "path" and len(D):
            from fastron_ompl.path_risk import path_bounds

            timed = self.s.spacetime == "timed" and hasattr(model, "probability_at")
            r, p = path_bounds(model, D, times if timed else None)
            return r.bound, D, p
        p = self._judge(model, D, times)
        return (float(p.max()) if len(p) else 0.0), D, p

    @property
    def risk_limit(self) -> float:
        """What :meth:`path_risk` of the remaining path is held to: ``p_max`` or ``path_risk``."""
        return self.s.path_risk if self.s.risk_rule == "path" else self.s.p_max

    def _judge(self, model, D, times, rank: bool = False) -> np.ndarray:
        """P(collision) of states ``D`` the robot reaches at ``times``: at those times
        (``spacetime='timed'``) or the maximum over the horizon. ``rank``: only to order candidates,
        so a model's cheap lower bound serves where it has one (``largest_ball_probability``: the
        likeliest ball, not the union over the balls)."""
        timed = self.s.spacetime == "timed" and hasattr(model, "probability_at")
        lower = getattr(model, "largest_ball_probability", None) if rank else None
        if lower is not None:
            return np.asarray(lower(D, times if timed else None), dtype=float)
        if timed:
            return np.asarray(model.probability_at(D, times), dtype=float)
        return np.asarray(model.collision_probability(D), dtype=float)

    def _plan(self, model, q, seed: int):
        return self._plan_relaxed(model, q, seed, self.s.p_max)

    def _plan_relaxed(self, model, q, seed: int, p_max: float):
        from ompl import util as ou

        from fastron_ompl.planners.setup import ompl_log_at_most, plan

        # the goal is a single state: when the model rejects it the planner cannot succeed and only
        # waits for its time limit (RRTConnect keeps sampling for a goal tree), so skip the call
        # (same answer, judged by the same model call the validity checker makes); likewise a
        # rejected start, which OMPL only reports as an error
        p_start, p_goal = np.asarray(model.collision_probability(np.vstack([q, self.goal])), dtype=float)
        if p_goal > p_max:
            self.n_goal_rejected += 1
            return None
        if p_start > p_max:
            return None
        # the attempts of one cycle share its planning budget (a failed attempt runs to its limit);
        # with plan_budget 'attempt' each gets all of it (lock-step: the same seed, the same run)
        left = self._budget if self.s.plan_budget == "attempt" else self._plan_deadline - self._cost_clock()
        if left < MIN_ATTEMPT:
            return None
        with ompl_log_at_most(ou.LOG_WARN):             # a planner call per cycle: no Info lines
            res = plan(self.robot, model, q, self.goal, planner=self.s.planner, p_max=p_max,
                       time_limit=left, seed=seed, resolution=self.s.check_resolution,
                       simplify_limit=None if self.s.plan_budget == "attempt" else SIMPLIFY_SHARE * self.period,
                       cpu_time=self.s.budget_clock == "cpu",
                       path_risk=self.s.path_risk if self.s.risk_rule == "path" and p_max <= self.s.p_max else None)
        return res.path if res.solved and len(res.path) >= 2 else None

    def tick_replan(self, state: RobotState, reason: Trigger | str, sec: dict, current_duration: float = np.inf,
                    budget: float | None = None) -> Replan:
        """Plan from ``state.q``; publish the new plan when it is needed (``reason``
        :attr:`Trigger.RISK` / :attr:`Trigger.NO_PLAN`) or, for :attr:`Trigger.PERIODIC`, when it
        reaches the goal sooner. ``budget``: planning seconds for this call (default ``plan_time``)."""
        reason = Trigger(reason)
        t0 = self._cost_clock()
        self._budget = self.plan_time if budget is None else float(budget)
        self._plan_deadline = self._cost_clock() + self._budget
        if budget is None and self.s.plan_budget == "cycle":
            # the whole cycle has a deadline: planning gets what the update and the check left of it
            self._plan_deadline = min(self._plan_deadline, self._cycle_end)
        try:
            snap, model = self.handle.view(self.clock())
            q = np.asarray(state.q, dtype=float)
            seed = self.seed * 100_003 + self.n_cycles
            P = None
            p_here = float(model.collision_probability(q[None, :])[0])
            if p_here <= self.s.p_max:
                P = self._plan(model, q, seed)
            elif self.s.escape == "evade" and (E := self.evasion(model, q, state.t, p_here)) is not None:
                # the robot's own state is already above p_max (the obstacle came to it): first get
                # out of the risk; a plan to the goal waits until the robot is below p_max again
                self._adopt(E, state.t, "evade")
                return Replan(reason, Outcome.EVADED)
            elif p_here < RELAX_CEILING and not isinstance(model, AllUnsafe):
                # escape when no move lowers the risk (or escape='plan'): standing still is no
                # refuge, so plan with the threshold relaxed to just above here
                P = self._plan_relaxed(model, q, seed, min(RELAX_CEILING, RELAX_FACTOR * p_here + 1e-6))
                now_model = model.current() if hasattr(model, "current") else None
                if P is None and now_model is not None:
                    # the max over the horizon may close every passage: plan on the current model and
                    # keep the path only if it passes the space-time check
                    P = self._plan(now_model, q, seed + 1)
                    if P is not None:
                        r, _, _ = self.path_risk(model if self.s.spacetime == "timed" else now_model, P, state.t)
                        if r > self.risk_limit:
                            P = None
            if P is not None and reason is Trigger.PERIODIC and \
                    path_times(self.robot, P, self.s.speed)[-1] >= current_duration - 1e-6:
                return Replan(reason, Outcome.NOT_FASTER)
            if P is None:
                if reason is Trigger.PERIODIC:
                    return Replan(reason, Outcome.KEPT)
                # no new plan: stop (hold) unless holding here is riskier than the current path
                rem = np.atleast_2d(np.asarray(state.remaining, dtype=float))
                if reason is Trigger.RISK and len(rem) >= 2 and self.path_risk(model, rem, state.t)[0] < p_here:
                    return Replan(reason, Outcome.KEPT)
                # (with escape='evade' a second draw of candidates, after the relaxed plan failed)
                E = self.evasion(model, q, state.t, p_here) if p_here > self.s.p_max else None
                if E is not None:
                    self._adopt(E, state.t, "evade")
                    return Replan(reason, Outcome.NO_PATH_EVADED)
                self._set_plan(np.zeros((0, self.robot.nq)), state.t, f"{reason.value} failed")
                return Replan(reason, Outcome.HELD)
            self._adopt(P, state.t, reason.value)
            return Replan(reason, Outcome.ADOPTED)
        finally:
            self.t_last_replan = state.t
            sec["replan"] += self._cost_clock() - t0

    def evasion(self, model, q, t: float, p_here: float) -> np.ndarray | None:
        """An evasive move ``[q, q_e]``: of ``evade_candidates`` straight moves to configurations
        within ``evade_time`` s at the joint speed limits (uniform in that box, inside the joint
        limits), the one whose largest P(collision) along it (judged as :meth:`path_risk` does) is
        lowest, then the one ending lowest. None when that move exceeds ``p_here`` somewhere or does
        not end below it (staying is then no worse), or when ``evade_time`` is 0."""
        s = self.s
        if s.evade_time <= 0 or isinstance(model, AllUnsafe):
            return None
        v = self.robot.speed_limits(s.speed)
        r = v * s.evade_time
        lo, hi = np.maximum(q - r, self.robot.lower), np.minimum(q + r, self.robot.upper)
        C = self.rng.uniform(lo, hi, (int(s.evade_candidates), len(q)))
        n = max(2, int(np.ceil(np.max(np.linalg.norm(C - q, axis=1)) / self.step_len)))
        n = min(n, max(2, EVADE_MAX_STATES // len(C)))      # bounded cost (the shipped scenes need <= 1600)
        # coarse to fine: rank every move on a few states, judge the best few at the full count
        risk, p_end = self._move_risks(model, q, C, min(n, EVADE_COARSE_STATES), t, v, rank=True)
        best = C[np.lexsort((p_end, risk))[:EVADE_REFINE]]
        risk, p_end = self._move_risks(model, q, best, n, t, v)
        k = int(np.lexsort((p_end, risk))[0])          # lowest risk along the move, then at its end
        return np.vstack([q, best[k]]) if risk[k] <= p_here and p_end[k] < p_here else None

    def _move_risks(self, model, q, C, n, t, v, rank=False):
        """Largest and final P(collision) of straight moves ``q -> C[k]`` judged on ``n`` states each
        (``rank``: by :meth:`_judge`'s ranking key; the refined moves, which decide, in full)."""
        frac = np.arange(1, n + 1) / n
        D = q[None, None, :] + frac[None, :, None] * (C - q)[:, None, :]                 # (K, n, nq)
        dur = np.max(np.abs(C - q) / v, axis=1)                                             # s per move
        p = self._judge(model, D.reshape(-1, len(q)), (t + frac[None, :] * dur[:, None]).reshape(-1),
                        rank).reshape(len(C), n)
        return p.max(axis=1), p[:, -1]

    def _adopt(self, path, t, reason):
        """Publish a new plan the robot is to follow (counted as a replan)."""
        self._set_plan(path, t, reason)
        self.n_replans += 1

    def _set_plan(self, path, t, reason):
        with self._plan_lock:
            v = 0 if self.plan_ref is None else self.plan_ref.version + 1
            self.plan_ref = PlanSnapshot(v, float(t), np.array(path, dtype=float), reason)

    def plan(self) -> PlanSnapshot | None:
        return self.plan_ref

    def tick(self, t: float, state: RobotState | None = None) -> CycleRecord:
        """One cycle at time ``t`` (lock-step use; the thread calls it too). Never raises for a
        failure inside the cycle: it is logged and recorded (``ok=False``)."""
        with self._tick_lock:
            self._sim_now = float(t)
            self._cycle_end = self._cost_clock() + CYCLE_SHARE * self.period   # planning stops by then
            sec = dict.fromkeys(STAGES, 0.0)
            rec = CycleRecord(t=float(t), ok=True, seconds=sec)
            self.n_cycles += 1
            try:
                if self.field is not None:
                    rec.version = self._publish_field(t, sec).version
                elif self.updater is not None:
                    rec.version = self._update(t, sec).version
            except Exception as e:              # survive the cycle; the stale rule takes over
                self.n_failures += 1
                rec.ok = False
                rec.error = f"{type(e).__name__}: {e}"
                log.warning("replanning cycle at t=%.3f failed: %s", t, rec.error, exc_info=log.isEnabledFor(logging.DEBUG))
            try:
                rec.stale = self.handle.is_stale(now=t)
                if state is not None and not self._at_goal(state.q):
                    self._check_and_replan(t, state, rec, sec)
            except Exception as e:
                self.n_failures += 1
                rec.ok = False
                rec.error = (rec.error + "; " if rec.error else "") + f"{type(e).__name__}: {e}"
                log.warning("replanning check at t=%.3f failed: %s", t, rec.error)
            self.records.append(rec)
            return rec

    def _at_goal(self, q, tol: float = 1e-3) -> bool:
        return bool(np.max(np.abs(np.asarray(q) - self.goal)) <= tol)

    def _check_and_replan(self, t, state: RobotState, rec: CycleRecord, sec: dict):
        t0 = self._cost_clock()
        _, model = self.handle.view(t)
        plan = self.plan_ref
        rem = np.atleast_2d(np.asarray(state.remaining, dtype=float))
        if plan is None or plan.hold or len(rem) < 2:
            sec["check"] += self._cost_clock() - t0
            rec.replanned = self.tick_replan(state, Trigger.NO_PLAN, sec)
            return
        risk, _, _ = self.path_risk(model, rem, t)
        rec.risk = risk
        sec["check"] += self._cost_clock() - t0
        if risk > self.risk_limit:
            rec.replanned = self.tick_replan(state, Trigger.RISK, sec)
        elif self.s.replan_period > 0 and t - self.t_last_replan >= self.s.replan_period - 1e-9:
            rec.replanned = self.tick_replan(state, Trigger.PERIODIC, sec,
                                             current_duration=path_times(self.robot, rem, self.s.speed)[-1])

    # ------------------------------------------------------------------ threaded mode
    def submit(self, state: RobotState) -> None:
        """Hand the loop the robot's latest state (bounded queue; when full the oldest is dropped)."""
        while True:
            try:
                self._queue.put_nowait(state)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.n_dropped += 1
                except queue.Empty:
                    pass

    def _drain(self) -> RobotState | None:
        st = None
        while True:
            try:
                st = self._queue.get_nowait()
            except queue.Empty:
                break
        if st is not None:
            self.latest_state = st
        return self.latest_state

    def start(self, clock=None) -> ReplanningLoop:
        """Run :meth:`tick` at ``f_P`` in a daemon thread, timed by ``clock`` (default: the
        handle's clock). Cycles that overrun their period are not made up (counted in
        ``n_overruns``)."""
        if self._thread is not None:
            raise InputError("loop: already started")
        if self.model is None:
            raise InputError("loop: call initialise(t0) before start()")
        clock = clock or self.clock
        self._stop.clear()

        def run():
            next_t = clock()
            while not self._stop.is_set():
                now = clock()
                if now < next_t:
                    self._stop.wait(min(next_t - now, 0.05))
                    continue
                try:
                    self.tick(now, self._drain())
                except Exception:               # tick() records its own failures; belt and braces
                    self.n_failures += 1
                    log.exception("replanning loop: unexpected error")
                next_t += self.period
                if clock() > next_t:
                    self.n_overruns += 1
                    next_t = clock()

        self._thread = threading.Thread(target=run, name="fastron-replanning", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 30.0) -> None:
        """Stop the thread after its current cycle and wait for it."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout)
        alive = self._thread.is_alive()
        self._thread = None
        if alive:
            raise RuntimeError(f"replanning loop did not stop within {timeout} s")

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    # ------------------------------------------------------------------ stats
    def stage_seconds(self) -> dict:
        """Total seconds per stage over the recorded cycles."""
        out = dict.fromkeys(STAGES, 0.0)
        for r in self.records:
            for k, v in r.seconds.items():
                out[k] += v
        return out
