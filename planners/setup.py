"""Planning with OMPL from a scene: problem set-up, planner by name, solve, simplify, verify, repair.

Data flow: robot (joint limits) + collision model -> OMPL ``SimpleSetup`` with the adapters of
:mod:`fastron_ompl.ompl_adapters` -> solve (a termination condition, not ``solve(t)``) -> simplify
-> the returned path is re-checked by the ground-truth checker at a fine resolution -> every
invalid stretch is re-planned with the ground-truth checker between the last valid state before it
and the first valid state after it (as the reference Fastron test nodes do) -> the result reports
what was repaired.

OMPL objects live only inside the functions here (no ``SpaceInformation`` stored on a Python
object), so a script exits without nanobind leak warnings. Results are plain numpy / dataclasses.
"""
from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from fastron_ompl.errors import InputError
from fastron_ompl.ompl_adapters import (
    BatchedMotionValidator,
    GroundTruthModel,
    ProbabilisticValidityChecker,
    array_to_state,
    check_p_max,
    segment_states,
)

if TYPE_CHECKING:                    # path_risk is imported where it is used
    from fastron_ompl.path_risk import PathRisk

# name -> (class name in ompl.geometric, anytime/optimising: uses its whole time budget)
PLANNERS = {
    "RRT": ("RRT", False),
    "RRTConnect": ("RRTConnect", False),
    "PRM": ("PRM", False),
    "RRTstar": ("RRTstar", True),
    "PRMstar": ("PRMstar", True),
    "BITstar": ("BITstar", True),
    "InformedRRTstar": ("InformedRRTstar", True),
    "SORRTstar": ("SORRTstar", True),
    "FMT": ("FMT", False),
    "BFMT": ("BFMT", False),
    "AORRTC": ("AORRTC", True),
    "KPIECE1": ("KPIECE1", False),
    "BKPIECE1": ("BKPIECE1", False),
    "LBKPIECE1": ("LBKPIECE1", False),
}

# measured, ompl 2.0.1: AORRTC shortens by path length whatever the objective (a risk weight left its
# paths unchanged) while a Python objective slows its search; it solves with OMPL's length objective
LENGTH_ONLY = ("AORRTC",)

DEFAULT_RESOLUTION = 0.01      # fraction of the space's maximum extent (OMPL's default too)
DEFAULT_VERIFY_FACTOR = 5      # ground-truth verification is this many times finer


def available_planners() -> list[str]:
    """Planner names known here that the installed OMPL bindings provide."""
    return [n for n, (cls, _) in PLANNERS.items() if hasattr(og, cls)]


def planner_name(name: str) -> str:
    """Canonical planner name (case-insensitive); an unknown one is an error naming ``planner``."""
    for n in available_planners():
        if n.lower() == str(name).lower():
            return n
    raise InputError(f"planner: unknown planner {name!r} (available: {', '.join(available_planners())})")


def make_planner(name: str, si):
    return getattr(og, PLANNERS[planner_name(name)][0])(si)


@contextlib.contextmanager
def ompl_log_at_most(level):
    """OMPL's (global) log level raised to at least ``level`` for the block, then restored: the
    caller's choice stands outside it."""
    before = ou.getLogLevel()
    if before.value < level.value:
        ou.setLogLevel(level)
    try:
        yield
    finally:
        ou.setLogLevel(before)


def seed_ompl(seed: int) -> None:
    """Seed OMPL's global RNG (seeds every RNG created afterwards). OMPL logs an error when seeds
    were already handed out; the re-seed still takes effect, so the message is silenced."""
    with ompl_log_at_most(ou.LOG_NONE):
        ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)


def check_config(robot, q, name: str) -> np.ndarray:
    """One configuration: nq finite values inside the joint limits, else an error naming ``name``."""
    try:
        q = np.asarray(q, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected {robot.nq} joint values, got {q!r}") from None
    if q.size != robot.nq:
        raise InputError(f"{name}: expected {robot.nq} joint values ({', '.join(robot.joint_names)}), got {q.size}")
    bad = np.flatnonzero(~np.isfinite(q))
    if bad.size:
        raise InputError(f"{name}[{bad[0]}] ({robot.joint_names[bad[0]]}): non-finite joint value")
    bad = np.flatnonzero((q < robot.lower) | (q > robot.upper))
    if bad.size:
        j = int(bad[0])
        raise InputError(f"{name}[{j}] ({robot.joint_names[j]}) = {q[j]} is outside the joint limits "
                         f"[{robot.lower[j]}, {robot.upper[j]}]")
    return q


def make_space(robot) -> ob.RealVectorStateSpace:
    """A RealVector state space with the robot's joint names and limits."""
    space = ob.RealVectorStateSpace(robot.nq)
    bounds = ob.RealVectorBounds(robot.nq)
    for i in range(robot.nq):
        bounds.setLow(i, float(robot.lower[i]))
        bounds.setHigh(i, float(robot.upper[i]))
        space.setDimensionName(i, robot.joint_names[i])
    space.setBounds(bounds)
    return space


def path_to_array(path, nq: int) -> np.ndarray:
    return np.array([[path.getState(k)[i] for i in range(nq)] for k in range(path.getStateCount())])


def path_length(Q) -> float:
    Q = np.asarray(Q, dtype=float)
    return float(np.linalg.norm(np.diff(Q, axis=0), axis=1).sum()) if len(Q) > 1 else 0.0


def max_extent(robot) -> float:
    """OMPL's maximum extent of the joint box (its diagonal)."""
    return float(np.linalg.norm(robot.upper - robot.lower))


# ---------------------------------------------------------------------- results

@dataclass
class Verification:
    """Ground-truth check of a path at a fine resolution."""

    valid: bool
    n_states: int                       # dense states checked
    step: float                         # interpolation step (rad / m)
    invalid_stretches: list             # [(first, last)] dense indices of colliding runs
    colliding: np.ndarray               # colliding dense configurations (for model updates)


@dataclass
class Repair:
    """One re-planned stretch."""

    q_from: np.ndarray                  # last valid state before the stretch
    q_to: np.ndarray                    # first valid state after it
    n_colliding: int                    # dense states of the stretch found in collision
    solved: bool
    time: float


@dataclass
class PlanResult:
    planner: str
    status: str
    solved: bool                        # an exact solution was found
    solve_time: float                   # s, planner only
    simplify_time: float
    path: np.ndarray                    # (M, nq) waypoints after simplification and repair
    path_length: float
    model_checks: int                   # states the model evaluated (checker + validator)
    model_calls: int                    # model invocations (one per isValid, one per motion)
    motions: int                        # motions checked by the validator
    gt_checks: int                      # ground-truth checks: verification + repair
    verification: Verification | None   # final verification (after repair)
    first_verification: Verification | None  # before repair
    repairs: list = field(default_factory=list)
    repair_time: float = 0.0
    risk: PathRisk | None = None        # the path's risk bounds (with path_risk)
    risk_p_max: float | None = None     # the per-state threshold that gave it
    risk_rounds: list = field(default_factory=list)   # [(per-state threshold, bound or None)] tried

    @property
    def repaired(self) -> bool:
        return len(self.repairs) > 0

    @property
    def verified(self) -> bool:
        return self.verification is not None and self.verification.valid

    def to_json(self, robot=None, scene=None) -> dict:
        out = {
            "planner": self.planner,
            "status": self.status,
            "solved": self.solved,
            "solve_time": self.solve_time,
            "simplify_time": self.simplify_time,
            "path_length": self.path_length,
            "model_checks": self.model_checks,
            "model_calls": self.model_calls,
            "gt_checks": self.gt_checks,
            "verified": self.verified,
            "repairs": [{"from": r.q_from.tolist(), "to": r.q_to.tolist(), "n_colliding": r.n_colliding,
                         "solved": r.solved, "time": r.time} for r in self.repairs],
            "path": self.path.tolist(),
        }
        if self.risk is not None or self.risk_rounds:
            out["path_risk"] = None if self.risk is None else {
                "bound": self.risk.bound, "union": self.risk.union, "chain": self.risk.chain,
                "max_state": self.risk.max_state, "n_states": self.risk.n_states, "p_max": self.risk_p_max}
            out["risk_rounds"] = [{"p_max": p, "bound": b} for p, b in self.risk_rounds]
        if robot is not None:
            out["joint_names"] = list(robot.joint_names)
        if scene is not None:
            out["scene"] = scene.name
            if scene.path is not None:  # lets `fastron-ompl viz` find a scene that is not shipped
                out["scene_path"] = str(Path(scene.path).resolve())
        return out


# ---------------------------------------------------------------------- set-up and solve

def make_setup(robot, model, start, goal, p_max: float = 0.05, resolution: float = DEFAULT_RESOLUTION,
               planner: str = "RRTConnect", planner_range: float | None = None, batched_motion: bool = True,
               risk_weight: float | None = None):
    """``(SimpleSetup, checker, validator)`` for ``model`` with the adapters plugged in.

    With ``batched_motion=False`` OMPL's own ``DiscreteMotionValidator`` checks motions state by
    state through the Python checker (the baseline of the benchmarks); ``validator`` is then None.
    With ``risk_weight`` the optimisation objective is
    :class:`~fastron_ompl.path_risk.RiskAwareObjective` (length + weight x motion risk; optimising
    planners use it, the others ignore it). Call it inside a function and drop the objects when
    done (see the module notes on leaks).
    """
    p_max = check_p_max(p_max)
    start = check_config(robot, start, "start")
    goal = check_config(robot, goal, "goal")
    if not (0.0 < float(resolution) < 1.0):
        raise InputError(f"resolution: expected a fraction of the maximum extent in (0, 1), got {resolution!r}")
    space = make_space(robot)
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()
    checker = ProbabilisticValidityChecker(si, model, p_max=p_max)
    ss.setStateValidityChecker(checker)
    validator = None
    if batched_motion:
        validator = BatchedMotionValidator(si, model, p_max=p_max)
        si.setMotionValidator(validator)
    si.setStateValidityCheckingResolution(float(resolution))
    if risk_weight is not None:
        from fastron_ompl.path_risk import RiskAwareObjective

        ss.setOptimizationObjective(RiskAwareObjective(si, model, weight=risk_weight, resolution=resolution))
    ss.setStartAndGoalStates(array_to_state(space, start), array_to_state(space, goal))
    pl = make_planner(planner, si)
    if planner_range is not None and hasattr(pl, "setRange"):
        pl.setRange(float(planner_range))
    ss.setPlanner(pl)
    ss.setup()
    return ss, checker, validator


def _status_str(status) -> str:
    return status.asString() if hasattr(status, "asString") else str(status)


def termination(limit: float, cpu: bool = False):
    """A planner termination condition ``limit`` s from now: wall-clock (OMPL's timed condition), or
    with ``cpu`` on this thread's CPU time (the real-time loop charged with CPU time budgets its
    planner the same way; OMPL polls it once per planner iteration)."""
    if not cpu:
        return ob.timedPlannerTerminationCondition(float(limit))
    end = time.thread_time() + float(limit)
    return ob.PlannerTerminationCondition(lambda: time.thread_time() > end)


def solve_setup(ss, time_limit: float, simplify: bool = True, simplify_limit: float | None = None,
                cpu_time: bool = False, objective=None) -> tuple[str, bool, float, float]:
    """Solve with a timed termination condition (``solve(t)`` costs ~0.9 ms extra per call in ompl 2.0.1
    for t >= 1 s); non-anytime planners stop at the first exact solution. Simplification gets
    ``simplify_limit`` s (default: the solve limit, clipped to [0.05, 1]); with a risk-aware objective
    (``objective``, else the problem's) that time goes to its cost-aware
    :meth:`~fastron_ompl.path_risk.RiskAwareObjective.optimise`. The
    path is checked with the adapters (every state and motion) after solving -- a failing one is not
    exact -- and after simplifying -- a failing one is replaced by the path as solved. Returns
    ``(status, exact, solve_time, simplify_time)``."""
    ptc = termination(time_limit, cpu_time)
    t0 = time.perf_counter()
    status = _status_str(ss.solve(ptc))
    t_solve = time.perf_counter() - t0
    exact = bool(ss.haveExactSolutionPath())
    if exact and not ss.getSolutionPath().check():
        # measured, ompl 2.0.1: AORRTC's internal B-spline smoothing can return motions the validator
        # rejects (P = 1 on the shelf); a path the adapters refuse is no solution
        exact, status = False, f"{status}, but the path fails the motion validator"
    t_simp = 0.0
    if exact and simplify:
        t0 = time.perf_counter()
        lim = max(0.05, min(1.0, float(time_limit))) if simplify_limit is None else float(simplify_limit)
        pdef, path = ss.getProblemDefinition(), ss.getSolutionPath()
        raw = og.PathGeometric(path)
        optimise = getattr(objective if objective is not None else pdef.getOptimizationObjective(), "optimise", None)
        if optimise is None:
            ss.simplifySolution(termination(lim, cpu_time))
        else:                        # a risk-aware objective: OMPL's length-only smoothing would raise the risk
            optimise(ss.getSpaceInformation(), pdef.getGoal(), path, termination(lim, cpu_time))
        if not path.check():         # OMPL warns that a smoothed path "may slightly touch" invalid states
            path.assign(raw)
        t_simp = time.perf_counter() - t0
    return status, exact, t_solve, t_simp


def plan(robot, model, start, goal, *, planner: str = "RRTConnect", p_max: float = 0.05, time_limit: float = 5.0,
         seed: int = 0, resolution: float = DEFAULT_RESOLUTION, simplify: bool = True, gt_checker=None,
         verify_factor: int = DEFAULT_VERIFY_FACTOR, repair: bool = True, repair_time: float | None = None,
         max_repair_rounds: int = 3, batched_motion: bool = True, simplify_limit: float | None = None,
         cpu_time: bool = False, path_risk: float | None = None, risk_weight: float | None = None,
         risk_rounds: int = 5) -> PlanResult:
    """Plan from ``start`` to ``goal`` with ``model`` behind the OMPL adapters.

    **Path risk** (:mod:`fastron_ompl.path_risk`). With ``path_risk`` (a probability Delta) the
    returned path's bound on P(any collision along it) -- ``min`` of the union and chain bounds over
    the states the motion validator checks, judged by ``model.collision_probability`` -- is at most
    Delta, or the result is unsolved and its status says none was found. Risk allocation: uniform
    per state and tightened on failure -- round 1 plans with the per-state threshold
    ``min(p_max, Delta)`` (necessary: the bound is at least the largest state's probability); a path
    whose bound B exceeds Delta sends the next round to ``p * min(0.5, 0.8 Delta / B)``; up to
    ``risk_rounds`` rounds share ``time_limit`` (an optimising planner gets an equal share of what is
    left per round). ``risk_weight`` (lambda): optimise length + lambda x risk per motion
    (:class:`~fastron_ompl.path_risk.RiskAwareObjective`): an optimising planner (RRTstar, BITstar,
    ...) searches with it (the others, and AORRTC, which shortens by length whatever the objective,
    solve for length), and with ``simplify`` the found path of any planner is optimised under it for
    the simplification time (``simplify_limit``) in place of OMPL's length-only simplification. The
    PRM family hangs on a Python objective in ompl 2.0.1 and is refused.

    With ``gt_checker`` (a :class:`~fastron_ompl.geometry.collision.GroundTruthChecker`) the returned path is
    verified at ``resolution / verify_factor`` and, if ``repair``, its invalid stretches are
    re-planned with the ground-truth checker (up to ``max_repair_rounds`` verify-repair rounds). If a
    stretch cannot be re-planned locally (its end states can sit in a narrow passage), the whole path
    start -> goal is re-planned with the ground truth at ``resolution`` -- the last resort, reported as
    one more repair -- and what the finer verification finds on it is repaired locally again.
    ``cpu_time``: the solve and simplification limits count this thread's CPU time, not the wall.
    """
    name = planner_name(planner)
    if not (float(time_limit) > 0):
        raise InputError(f"time: expected a positive planning time in seconds, got {time_limit!r}")
    if int(verify_factor) < 1:
        raise InputError(f"verify_factor: expected an integer >= 1, got {verify_factor!r}")
    check_risk_options(name, path_risk, risk_weight)
    if path_risk is None:
        result = _solve(robot, model, start, goal, name, p_max, time_limit, seed, resolution, simplify,
                        batched_motion, simplify_limit, risk_weight, cpu_time)
    else:
        result = _solve_within_risk(robot, model, start, goal, name, p_max, time_limit, seed, resolution, simplify,
                                    batched_motion, simplify_limit, risk_weight, path_risk, risk_rounds, cpu_time)
    exact = result.solved
    Q = result.path
    if gt_checker is None or not exact:
        return result
    n0 = gt_checker.n_checks
    step = float(resolution) * max_extent(robot) / int(verify_factor)
    ver = verify_path(gt_checker, Q, step)
    result.first_verification = ver
    t0 = time.perf_counter()
    limit = repair_time if repair_time is not None else time_limit

    def local_repairs(Q, ver, seed0):
        for rounds in range(1, max_repair_rounds + 1):
            if ver.valid:
                break
            Q, reps = repair_path(robot, gt_checker, Q, ver, step, resolution=resolution, time_limit=limit,
                                  seed=seed0 + rounds)
            result.repairs.extend(reps)
            ver = verify_path(gt_checker, Q, step)
            if any(not r.solved for r in reps):
                break
        return Q, ver

    if repair:
        Q, ver = local_repairs(Q, ver, seed)
    if not ver.valid and repair:
        # the last resort: the whole path on the ground truth at the planning resolution (as a planner
        # on coal would), then local repairs of what the finer verification still finds
        n_col = sum(b - a + 1 for a, b in ver.invalid_stretches)
        piece, t = plan_between(robot, GroundTruthModel(gt_checker), Q[0], Q[-1], time_limit=limit,
                                seed=seed + 1000, resolution=resolution)
        result.repairs.append(Repair(Q[0].copy(), Q[-1].copy(), n_col, piece is not None, t))
        if piece is not None:
            Q, ver = local_repairs(piece, verify_path(gt_checker, piece, step), seed + 2000)
    result.repair_time = time.perf_counter() - t0
    result.verification = ver
    if path_risk is not None and result.repairs:   # repaired stretches come from the ground truth: re-judge
        result.risk = _risk_of(model, Q, resolution, robot)
    result.path = Q
    result.path_length = path_length(Q)
    result.gt_checks = gt_checker.n_checks - n0
    return result


PYTHON_OBJECTIVE_HANGS = ("PRM", "PRMstar")   # measured in ompl 2.0.1: solve() never returns


def check_risk_options(planner: str, path_risk=None, risk_weight=None, prefix: str = "") -> None:
    """``path_risk`` a probability in (0, 1] or None; ``risk_weight`` >= 0 or None, and not with a
    planner that hangs on a Python objective (``prefix``: '--' to name CLI flags)."""
    from fastron_ompl.path_risk import check_risk

    if path_risk is not None:
        check_risk(path_risk, "--path-risk" if prefix else "path_risk")
    if risk_weight is not None:
        name = "--risk-weight" if prefix else "risk_weight"
        try:
            w = float(risk_weight)
        except (TypeError, ValueError):
            raise InputError(f"{name}: expected a number >= 0, got {risk_weight!r}") from None
        if not (math.isfinite(w) and w >= 0):
            raise InputError(f"{name}: expected a number >= 0, got {risk_weight!r}")
        if planner in PYTHON_OBJECTIVE_HANGS:
            raise InputError(f"{name}: {planner} hangs with a Python optimisation objective in ompl 2.0.1; "
                             f"use RRTstar or BITstar")


def _solve(robot, model, start, goal, name, p_max, time_limit, seed, resolution, simplify, batched_motion,
           simplify_limit, risk_weight, cpu_time=False) -> PlanResult:
    """One set-up and solve (no verification)."""
    seed_ompl(seed)
    searches = risk_weight is not None and PLANNERS[name][1] and name not in LENGTH_ONLY
    ss, checker, validator = make_setup(robot, model, start, goal, p_max=p_max, resolution=resolution, planner=name,
                                        batched_motion=batched_motion, risk_weight=risk_weight if searches else None)
    objective = None
    if risk_weight is not None and not searches:    # it solves for length; the found path is optimised for risk
        from fastron_ompl.path_risk import RiskAwareObjective

        objective = RiskAwareObjective(ss.getSpaceInformation(), model, weight=risk_weight, resolution=resolution)
    status, exact, t_solve, t_simp = solve_setup(ss, time_limit, simplify=simplify, simplify_limit=simplify_limit,
                                                 cpu_time=cpu_time, objective=objective)
    Q = path_to_array(ss.getSolutionPath(), robot.nq) if exact else np.zeros((0, robot.nq))
    if validator is None:  # DiscreteMotionValidator: every state went through isValid
        checks, calls = checker.n_calls, checker.n_calls
        motions = int(ss.getSpaceInformation().getMotionValidator().getCheckedMotionCount())
    else:
        checks, calls = checker.n_calls + validator.n_states, checker.n_calls + validator.n_model_calls
        motions = validator.n_motions
    del ss, checker, validator, objective
    return PlanResult(planner=name, status=status, solved=exact, solve_time=t_solve, simplify_time=t_simp,
                      path=Q, path_length=path_length(Q), model_checks=checks, model_calls=calls,
                      motions=motions, gt_checks=0, verification=None, first_verification=None)


def _risk_of(model, Q, resolution, robot):
    from fastron_ompl.path_risk import path_risk_bound

    return path_risk_bound(model, Q, step=float(resolution) * max_extent(robot))


def _solve_within_risk(robot, model, start, goal, name, p_max, time_limit, seed, resolution, simplify,
                       batched_motion, simplify_limit, risk_weight, path_risk, risk_rounds,
                       cpu_time=False) -> PlanResult:
    """Rounds of :func:`_solve` with a tightening per-state threshold until a path's risk bound is
    at most ``path_risk`` (see :func:`plan`)."""
    from fastron_ompl.path_risk import check_risk

    delta = check_risk(path_risk)
    if int(risk_rounds) < 1:
        raise InputError(f"risk_rounds: expected an integer >= 1, got {risk_rounds!r}")
    p = min(check_p_max(p_max), delta)
    anytime = PLANNERS[name][1]
    deadline = time.perf_counter() + float(time_limit)
    best: tuple[PlanResult, PathRisk, float] | None = None
    tried: list[tuple[float, float | None]] = []
    total: PlanResult | None = None
    for r in range(int(risk_rounds)):
        left = deadline - time.perf_counter()
        if r and left <= 1e-3:      # round 0 always runs: the result is built from it
            break
        res = _solve(robot, model, start, goal, name, p, left / (int(risk_rounds) - r) if anytime else left,
                     seed + r, resolution, simplify, batched_motion, simplify_limit, risk_weight, cpu_time)
        if total is None:
            total = res
        else:
            for f in ("solve_time", "simplify_time", "model_checks", "model_calls", "motions"):
                setattr(total, f, getattr(total, f) + getattr(res, f))
        if not res.solved:
            tried.append((p, None))
            break                   # a tighter threshold cannot make an unsolved problem solvable
        risk = _risk_of(model, res.path, resolution, robot)
        tried.append((p, risk.bound))
        if risk.bound <= delta:
            best = (res, risk, p)
            break
        p *= min(0.5, 0.8 * delta / risk.bound)
    assert total is not None        # round 0 ran (risk_rounds >= 1)
    total.risk_rounds = tried
    if best is None:
        bounds = [b for _, b in tried if b is not None]
        total.solved = False
        total.status = (f"no path with risk bound <= {delta:g} in {len(tried)} round(s)"
                        + (f" (best {min(bounds):.3g})" if bounds else " (no solution)"))
        total.path, total.path_length = np.zeros((0, robot.nq)), 0.0
        return total
    res, risk, p = best
    total.status, total.solved, total.path, total.path_length = res.status, True, res.path, res.path_length
    total.risk, total.risk_p_max = risk, p
    return total


# ---------------------------------------------------------------------- verification and repair

def _dense_with_segments(Q, step):
    """Dense states of the path and, per dense state, the index of the waypoint segment it lies on."""
    dense, seg = [Q[:1]], [np.zeros(1, dtype=int)]
    for s, (a, b) in enumerate(zip(Q[:-1], Q[1:])):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
        dense.append(segment_states(a, b, n))
        seg.append(np.full(n, s, dtype=int))
    return np.concatenate(dense), np.concatenate(seg)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


def verify_path(gt_checker, Q, step: float) -> Verification:
    """Check every state of the path interpolated at ``step`` with the ground-truth checker."""
    Q = np.asarray(Q, dtype=float)
    if len(Q) == 0:
        return Verification(False, 0, step, [], np.zeros((0, gt_checker.robot.nq)))
    dense, _ = _dense_with_segments(Q, step)
    hit = gt_checker.collides(dense)
    return Verification(valid=not hit.any(), n_states=len(dense), step=step, invalid_stretches=_runs(hit),
                        colliding=dense[hit])


def plan_between(robot, model, qa, qb, *, planner="RRTConnect", time_limit=5.0, seed=0, resolution=DEFAULT_RESOLUTION,
                 simplify=True):
    """Plan qa -> qb; returns ``(waypoints or None, solve_time)``. Used by repair with the ground truth."""
    seed_ompl(seed)
    ss, _, _ = make_setup(robot, model, qa, qb, p_max=0.5, resolution=resolution, planner=planner)
    _, exact, t, t_simp = solve_setup(ss, time_limit, simplify=simplify)
    Q = path_to_array(ss.getSolutionPath(), robot.nq) if exact else None
    return Q, t + t_simp


def repair_path(robot, gt_checker, Q, ver: Verification, step: float, *, resolution=DEFAULT_RESOLUTION,
                time_limit=5.0, seed=0) -> tuple[np.ndarray, list[Repair]]:
    """Re-plan each invalid stretch of ``Q`` with the ground-truth checker and splice it in.

    A stretch is re-planned from the last valid dense state before it to the first valid one after
    it, with the batched validator on the ground truth at the verification step (so the repaired
    piece passes verification). A stretch touching the start or the goal cannot be repaired.
    """
    Q = np.asarray(Q, dtype=float)
    dense, seg = _dense_with_segments(Q, step)
    gt_model = GroundTruthModel(gt_checker)
    fine = min(float(resolution), step / max_extent(robot))
    out = [Q[0]]
    emitted = 0                      # waypoints Q[0..emitted] are in `out`
    repairs = []
    for k, (i0, i1) in enumerate(ver.invalid_stretches):
        n_col = i1 - i0 + 1
        if i0 == 0 or i1 == len(dense) - 1:
            repairs.append(Repair(dense[max(i0 - 1, 0)], dense[min(i1 + 1, len(dense) - 1)], n_col, False, 0.0))
            continue
        ka, kb = i0 - 1, i1 + 1
        qa, qb = dense[ka], dense[kb]
        sa, sb = int(seg[ka]), int(seg[kb])
        piece, t = plan_between(robot, gt_model, qa, qb, time_limit=time_limit, seed=seed * 1000 + k,
                                resolution=fine)
        repairs.append(Repair(qa, qb, n_col, piece is not None, t))
        if piece is None:
            continue                 # keep the original (invalid) stretch; verification reports it
        out.extend(Q[emitted + 1:sa + 1])
        out.extend(piece)
        emitted = sb
    out.extend(Q[emitted + 1:])
    P = np.array(out)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-12])
    return P[keep], repairs
