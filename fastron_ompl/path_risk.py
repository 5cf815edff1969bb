"""Path-level collision risk: upper bounds on P(any collision along a path), a Monte-Carlo check, and
a risk-aware OMPL objective.

A state is valid when its P(collision) is at most ``p_max``; a path of ``N`` states, each just under
``p_max``, can carry a far larger risk. With ``A_s`` the event "state ``s`` collides" (the states the
motion validator checks, at the times the robot reaches them), the path risk is ``P(U_s A_s)``.

**Union bound** (valid for any joint distribution of the events)::

    P(U_s A_s) <= sum_s P(A_s)                                                        (U)

It grows with the number of states: halve the resolution and it doubles on the same path.

**Chain bound.** Cover the union by a chain ``A_1, A_2 \\ A_1, ..., A_N \\ A_{N-1}`` (exact set
algebra: ``U_s A_s`` is contained in it), so ``P(U_s A_s) <= P(A_1) + sum_s P(A_s \\ A_{s-1})`` for any
distribution (Hunter's bound on a path-shaped tree; any tree works, each element hung on any earlier
one).

*Tracked distance field* (a model with ``path_chain``; :mod:`fastron_ompl.probabilistic.distance_field`). Per
obstacle and time window of its prediction (one
:class:`~fastron_ompl.probabilistic.distance_field.Instance`: one pose random variable) every (state, ball) pair
the instance judges is a half-space of the same Gaussian pose error (eq. ii there), so the chain
runs over all of them in path order, each pair's parent the earlier one (the previous pair, the
likeliest so far, the same ball at its last state) whose event overlaps it most, the overlaps from
the bivariate normal. No assumption about how the states' events nest: the bound holds wherever the
per-ball events (i) hold (a convex obstacle under translation; the yaw term is linearised).
Across windows nothing is assumed (their chains add: a union bound); obstacles are independent
(one tracker each, eq. iii)::

    B_k = sum_{windows i of k}  chain_i(every (state, ball) pair of the path in window i)
    P(path collides) <= 1 - prod_k (1 - min(1, B_k))                                  (C)

reported as ``max(C, largest state)`` (both upper bounds; the path risk is at least any state's).
Untimed (every instance judging every state) ``B_k`` is the largest instance's chain: the horizon's
worst pose, as ``collision_probability`` takes it.

*Any other model* (a Fastron posterior, a ``HorizonModel``: one group, one window, per-state
probabilities only). **Stated assumption:** the events of two consecutive states are nested, so
``P(A_s \\ A_{s-1}) = max(0, P_s - P_{s-1})`` and ``B = P_1 + sum_s max(0, P_s - P_{s-1})``
(:func:`chain_bound`, per group and window, a new window counted in full). Until 2026-12-17 the
field used this too: it failed where two states touch an obstacle on different faces (a path bound
of 0.849 against a Monte-Carlo rate of 0.880).

Along a motion that approaches an obstacle and leaves it, (C) is about the peak probability once per
approach (per window) instead of the sum over every state near the peak: it hardly grows with the
resolution. :func:`path_risk_bound` reports ``min(U, C)``; whether the per-ball model holds is what
:func:`path_monte_carlo` checks (sampled poses, every ball checked exactly).

**Monte-Carlo check** (:func:`path_monte_carlo`). Per sample and moving obstacle one standard
normal ``z`` (4,) is drawn; the obstacle's pose in window ``i`` is ``mean_i + L_i z`` (``L_i`` the
Cholesky factor of that window's x, y, z, yaw covariance): a *constant offset in standard units*,
fully correlated over time -- a tracker's error drifts slowly against a path that takes a second.
Every ball of every path state is checked exactly (the shapes' signed distances, no table, the
model's margin without its tolerance) against the sampled pose of the state's window; a sample
collides when any state does. :func:`confidence_limits` gives Clopper-Pearson or Wilson limits of
the rate.

**Objective** (:class:`RiskAwareObjective`): motion cost = length + ``weight`` * (C) of the motion's
states (``s1`` excluded, as the validator excludes it): positive, additive along a path, admissible
length heuristic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og

from fastron_ompl.errors import InputError
from fastron_ompl.ompl_adapters import _check_model, dense_path, segment_states

__all__ = ["PathRisk", "group_probabilities", "union_bound", "chain_bound", "model_chain_bound", "path_bounds",
           "path_risk_bound",
           "path_monte_carlo", "confidence_limits", "RiskAwareObjective", "check_risk"]

MC_REACH_SIGMAS = 7.0   # a sampled pose further than this from its mean: P(chi2_4 > 49) < 1e-9


def check_risk(value, name: str = "path_risk") -> float:
    """A path-risk budget: a probability in (0, 1]."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a probability in (0, 1], got {value!r}") from None
    if not (0.0 < v <= 1.0):
        raise InputError(f"{name}: expected a probability in (0, 1], got {value!r}")
    return v


@dataclass(frozen=True)
class PathRisk:
    """Bounds on the collision risk of ``n_states`` path states: ``union`` (U), ``chain`` (C),
    ``bound = min(union, chain)``, and ``max_state`` (the largest per-state probability, a lower
    bound on the path risk under the model)."""

    bound: float
    union: float
    chain: float
    max_state: float
    n_states: int


# ---------------------------------------------------------------------------- per-obstacle parts

def group_probabilities(model, Q, times=None) -> tuple[np.ndarray, np.ndarray]:
    """``(P, W)``, each (G, N): ``P[g, s]`` the probability that state ``Q[s]`` (at ``times[s]`` if
    given, else the model's ``collision_probability``: the maximum over its horizon) collides with
    obstacle group ``g``; ``W[g, s]`` the id of the time window (instance) that judged it (-1: none).
    Per obstacle for the tracked distance field, one group for any other model."""
    _check_model(model)
    parts = model.parts() if callable(getattr(model, "parts", None)) else None
    timed = times is not None
    if timed:
        times = np.asarray(times, dtype=float).reshape(-1)
        if times.size != len(Q) or not np.all(np.isfinite(times)):
            raise InputError(f"times: expected {len(Q)} finite times (one per state)")
    if parts is None:
        if timed and hasattr(model, "probability_at"):
            p = np.asarray(model.probability_at(Q, times), dtype=float)
        else:
            p = np.asarray(model.collision_probability(Q), dtype=float)
        return p[None, :], np.zeros((1, len(p)), dtype=np.int64)
    P = np.zeros((len(parts), len(Q)))
    W = np.full((len(parts), len(Q)), -1, dtype=np.int64)
    for j, (_, sub, win) in enumerate(parts):
        if timed:
            P[j] = sub.probability_at(Q, times)
            inside = (times[None, :] >= win[:, :1]) & (times[None, :] < win[:, 1:])       # (instances, N)
            W[j] = np.where(inside.any(axis=0), np.argmax(inside, axis=0), -1)
        else:
            P[j] = sub.collision_probability(Q)
            W[j] = 0          # the maximum over the horizon: one (union) event per state
    return P, W


def union_bound(P: np.ndarray) -> float:
    """(U) from group probabilities ``P`` (G, N): ``min(1, sum_s (1 - prod_g (1 - P[g, s])))``."""
    p_state = 1.0 - np.prod(1.0 - np.asarray(P, dtype=float), axis=0)
    return float(min(1.0, p_state.sum()))


def chain_bound(P: np.ndarray, W: np.ndarray | None = None) -> float:
    """(C) from group probabilities ``P`` (G, N) and window ids ``W`` (G, N; default one window per
    group): per group the first state of each window counts in full, every other state its rise over
    its predecessor; groups combined as independent."""
    P = np.atleast_2d(np.asarray(P, dtype=float))
    if P.shape[1] == 0:
        return 0.0
    W = np.zeros(P.shape, dtype=np.int64) if W is None else np.atleast_2d(W)
    rise = np.empty_like(P)
    rise[:, 0] = P[:, 0]
    rise[:, 1:] = np.where(W[:, 1:] == W[:, :-1], np.maximum(0.0, P[:, 1:] - P[:, :-1]), P[:, 1:])
    B = np.minimum(1.0, rise.sum(axis=1))
    return float(min(1.0, 1.0 - np.prod(1.0 - B)))


def model_chain_bound(model, Q, times=None, P=None, W=None) -> float:
    """(C) of the states ``Q`` (at ``times``): for a model with ``path_chain`` (the tracked distance
    field) the ball-level chain -- per instance (one pose variable) the chain over every (state,
    ball) pair it judges, no nesting assumption; per obstacle the sum over its windows (timed; a
    union bound) or the largest instance (untimed: the horizon's worst pose, as
    ``collision_probability``); obstacles independent. Any other model: :func:`chain_bound` of its
    group probabilities ``P``, ``W`` (the stated nesting assumption)."""
    if callable(getattr(model, "path_chain", None)):
        groups, b = model.path_chain(Q, times)
        B: dict[int, float] = {}
        for g, v in zip(groups.tolist(), b.tolist()):
            B[g] = B.get(g, 0.0) + v if times is not None else max(B.get(g, 0.0), v)
        free = float(np.prod([1.0 - min(1.0, v) for v in B.values()])) if B else 1.0
        return min(1.0, 1.0 - free)
    if P is None:
        P, W = group_probabilities(model, Q, times)
    return chain_bound(P, W)


def path_bounds(model, Q, times=None) -> tuple[PathRisk, np.ndarray]:
    """``(PathRisk, per-state probabilities)`` of the dense states ``Q`` (at ``times``)."""
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or len(Q) == 0:
        raise InputError(f"Q: expected a non-empty (N, nq) array of path states, got shape {Q.shape}")
    P, W = group_probabilities(model, Q, times)
    p_state = 1.0 - np.prod(1.0 - P, axis=0)
    # the ball-level chain can dip below a state's own (its balls get more parents on a path); the
    # larger of two upper bounds is one, and the path risk is at least any state's
    u = union_bound(P)
    c = max(model_chain_bound(model, Q, times, P, W), float(p_state.max()))
    return PathRisk(bound=min(u, c), union=u, chain=c, max_state=float(p_state.max()), n_states=len(Q)), p_state


def path_risk_bound(model, Q, times=None, *, step: float | None = None) -> PathRisk:
    """Bounds on the risk of the states ``Q`` (N, nq), judged at ``times`` (N,) if given (see
    :func:`group_probabilities`). With ``step``, ``Q`` are waypoints and the states are those the
    motion validator checks at that interpolation step (``times`` must then be None: use
    :func:`fastron_ompl.planners.spacetime.timed_dense_path` for timed states)."""
    if step is not None:
        if times is not None:
            raise InputError("times: give dense states with their times, or waypoints with step, not both")
        Q = dense_path(Q, step)
    return path_bounds(model, Q, times)[0]


# ---------------------------------------------------------------------------- Monte Carlo

def confidence_limits(k: int, n: int, level: float = 0.95, method: str = "clopper-pearson") -> tuple[float, float]:
    """One-sided ``(lower, upper)`` confidence limits at ``level`` each for a rate of ``k`` in ``n``:
    Clopper-Pearson (exact, conservative) or Wilson (score interval)."""
    from scipy import stats

    k, n = int(k), int(n)
    if n < 1 or not (0 <= k <= n):
        raise InputError(f"k, n: expected 0 <= k <= n and n >= 1, got k={k}, n={n}")
    if not (0.5 < level < 1.0):
        raise InputError(f"level: expected a confidence level in (0.5, 1), got {level!r}")
    a = 1.0 - level
    if method == "clopper-pearson":
        lo = 0.0 if k == 0 else float(stats.beta.ppf(a, k, n - k + 1))
        hi = 1.0 if k == n else float(stats.beta.ppf(1.0 - a, k + 1, n - k))
        return lo, hi
    if method == "wilson":
        z = float(stats.norm.ppf(level))
        ph = k / n
        den = 1.0 + z * z / n
        mid = (ph + z * z / (2 * n)) / den
        half = z * math.sqrt(ph * (1 - ph) / n + z * z / (4 * n * n)) / den
        return max(0.0, mid - half), min(1.0, mid + half)
    raise InputError(f"method: expected 'clopper-pearson' or 'wilson', got {method!r}")


def path_monte_carlo(field, instances, Q, times=None, n_samples: int = 1000, rng=None,
                     batch: int = 250) -> tuple[int, int]:
    """``(collisions, n_samples)``: how many sampled obstacle-pose trajectories make any state of
    ``Q`` (N, nq) collide (see the module notes for the correlation model). ``field``: the
    :class:`~fastron_ompl.probabilistic.distance_field.TrackedDistanceModel`, ``instances``: the
    :class:`~fastron_ompl.probabilistic.distance_field.Instance` list its posed model was built from; ``times``
    (N,): when each state is reached (None: every instance judges every state, as
    ``collision_probability`` does). Exact signed distances of the shapes at the sampled poses,
    margin ``field.margin`` (the model's interpolation tolerance is left out: this is the reference)."""
    from fastron_ompl.geometry.transforms import yaw_of
    from fastron_ompl.probabilistic.distance_field import shape_sdf

    if not isinstance(rng, np.random.Generator):
        raise InputError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    n_samples = int(n_samples)
    if n_samples < 1:
        raise InputError(f"n_samples: expected an integer >= 1, got {n_samples}")
    Q = field.robot.check_q(Q, "Q", check_limits=False)
    if times is not None:
        times = np.asarray(times, dtype=float).reshape(-1)
        if times.size != len(Q) or not np.all(np.isfinite(times)):
            raise InputError(f"times: expected {len(Q)} finite times (one per state)")
    C = field.robot.points(Q, field.ball_joints, field.ball_offsets)            # (N, B, 3)
    reach = field.ball_radii[None, :] + field.margin                            # (1, B)
    for o in field.obstacles:                                                   # the static map, known
        if not o.moving:
            T = o.pose0
            d = shape_sdf(o.shape, o.dims, (C.reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]).reshape(C.shape[:2])
            if np.any(d <= reach):
                return n_samples, n_samples
    # per instance: the (state, ball) pairs it judges that a pose within MC_REACH_SIGMAS can reach
    work = []
    for ins in instances:
        o = field.obstacles[ins.obstacle]
        T = np.asarray(ins.pose, dtype=float)
        cov = np.zeros((4, 4)) if ins.cov is None else np.asarray(ins.cov, dtype=float)
        rows = np.arange(len(Q)) if times is None else np.flatnonzero((times >= ins.t0) & (times < ins.t1))
        if rows.size == 0:
            continue
        X = C[rows].reshape(-1, 3)
        d = shape_sdf(o.shape, o.dims, (X - T[:3, 3]) @ T[:3, :3])
        # the surface point that could reach a ball is within d of it: its yaw lever arm <= lever + d
        lever = np.linalg.norm(X[:, :2] - T[:2, 3], axis=1) + np.maximum(d, 0.0)
        spread = MC_REACH_SIGMAS * (math.sqrt(max(np.trace(cov[:3, :3]), 0.0))
                                    + math.sqrt(max(cov[3, 3], 0.0)) * lever)
        r = np.broadcast_to(reach, (len(rows), reach.shape[1])).reshape(-1)
        near = d - r <= spread + 1e-9
        if not near.any():
            continue
        pair_state = np.repeat(rows, C.shape[1])[near]
        L = np.linalg.cholesky(cov + 1e-18 * np.eye(4)) if ins.cov is not None else np.zeros((4, 4))
        m = np.r_[T[:3, 3], yaw_of(T)]
        work.append((ins.obstacle, o, T, m, L, X[near], r[near], pair_state))
    if not work:
        return 0, n_samples
    moving = sorted({w[0] for w in work})
    hits = 0
    batch = max(1, min(int(batch), 1_000_000 // max(len(w[5]) for w in work)))   # bounded memory
    for b0 in range(0, n_samples, batch):
        nb = min(batch, n_samples - b0)
        Z = {k: rng.standard_normal((nb, 4)) for k in moving}       # one offset per sample and obstacle
        hit = np.zeros(nb, dtype=bool)
        for k, o, T, m, L, X, r, _ in work:
            M = m[None, :] + Z[k] @ L.T                              # (nb, 4) sampled x, y, z, yaw
            dy = M[:, 3] - m[3]                                      # pose_from_mean, batched
            c, s = np.cos(dy), np.sin(dy)
            Rz = np.zeros((nb, 3, 3))
            Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
            R = Rz @ T[:3, :3]                                       # (nb, 3, 3) world <- obstacle
            local = np.einsum("npa,nab->npb", X[None, :, :] - M[:, None, :3], R)
            d = shape_sdf(o.shape, o.dims, local.reshape(-1, 3)).reshape(nb, len(X))
            hit |= np.any(d <= r[None, :], axis=1)
        hits += int(hit.sum())
    return hits, n_samples


# ---------------------------------------------------------------------------- OMPL objective

class RiskAwareObjective(ob.PathLengthOptimizationObjective):
    """Motion cost = length + ``weight`` * risk of the motion; state cost zero.

    The motion's risk is the integral of P(collision) along it, in units of the validator's step
    (``step = resolution`` times the space's maximum extent), by the trapezoid rule over the
    validator's states (``j / n``, ``j = 0..n``, ``n = ceil(length / step)``, the two ends
    half-weighted), from one batched ``model.collision_probability``. It is >= 0, the same both
    ways, and adds up when a motion is split -- OMPL's path simplifier and RRT*'s rewiring compare
    sums of motion costs over different splits, and a per-motion bound (the chain of a motion's
    states counts its first state in full) would make splitting alone look costly. Summed along a
    path it is the union bound (U) over the path's states less half its two ends' probabilities: a
    measure to optimise; the path's certified bound is :func:`path_risk_bound`.
    ``motionCostHeuristic`` is the length (admissible: the risk term is >= 0).

    It subclasses OMPL's ``PathLengthOptimizationObjective`` (measured, ompl 2.0.1: C++ reaches the
    Python ``motionCost`` override): the bindings reach no Python ``costToGo`` and convert no Python
    callable for ``setCostToGoHeuristic``, so the base class supplies both heuristics the
    informed planners need, and both stay admissible because the risk term is >= 0: the cost to go
    is the joint distance to the goal region, and BIT*'s informed sampler keeps the states whose
    start-to-goal distance through them is at most the current cost.

    Not a ``StateCostIntegralObjective`` (ompl 2.0.1 ignores those Python subclasses). Like the
    adapters it stores the state space, not ``si``. Counters: ``n_calls`` (motionCost calls),
    ``n_states`` (states evaluated).

    :meth:`optimise` lowers a found path's cost with OMPL's cost-aware path steps; ``plan`` uses it
    in place of OMPL's simplification when a ``risk_weight`` is given, so the planners that do not
    search with this objective (RRTConnect, AORRTC) return risk-aware paths too. ``perturb_step``:
    the step of its perturbations, a fraction of the space's maximum extent.
    """

    def __init__(self, si, model, weight: float = 1.0, resolution: float = 0.01, perturb_step: float = 0.05):
        super().__init__(si)
        self.model = _check_model(model)
        w = float(weight)
        if not (math.isfinite(w) and w >= 0):
            raise InputError(f"risk_weight: expected a number >= 0, got {weight!r}")
        if not (0.0 < float(resolution) < 1.0):
            raise InputError(f"resolution: expected a fraction of the maximum extent in (0, 1), got {resolution!r}")
        if not (0.0 < float(perturb_step) < 1.0):
            raise InputError(f"perturb_step: expected a fraction of the maximum extent in (0, 1), got {perturb_step!r}")
        self.weight = w
        self._space = si.getStateSpace()
        self.nq = int(si.getStateDimension())
        self.step = float(resolution) * float(self._space.getMaximumExtent())
        self.perturb_step = float(perturb_step) * float(self._space.getMaximumExtent())
        self.n_calls = 0
        self.n_states = 0

    def _ends(self, s1, s2):
        nq = self.nq
        return np.array([s1[i] for i in range(nq)]), np.array([s2[i] for i in range(nq)])

    def motion_risk(self, qa, qb) -> float:
        """The risk term of the motion ``qa -> qb`` (joint arrays): the trapezoid integral above."""
        length = float(np.linalg.norm(qb - qa))
        if length == 0.0:
            return 0.0
        n = max(1, math.ceil(length / self.step - 1e-9))
        Q = np.vstack([qa, segment_states(qa, qb, n)])
        self.n_states += len(Q)
        P = np.asarray(self.model.collision_probability(Q), dtype=float)
        return (length / n / self.step) * float(0.5 * (P[0] + P[-1]) + P[1:-1].sum())

    def stateCost(self, s):
        return ob.Cost(0.0)

    def motionCost(self, s1, s2):
        self.n_calls += 1
        qa, qb = self._ends(s1, s2)
        length = float(np.linalg.norm(qb - qa))
        if self.weight == 0.0:
            return ob.Cost(length)
        return ob.Cost(length + self.weight * self.motion_risk(qa, qb))

    def motionCostHeuristic(self, s1, s2):
        qa, qb = self._ends(s1, s2)
        return ob.Cost(float(np.linalg.norm(qb - qa)))

    def optimise(self, si, goal, path, ptc) -> int:
        """Lower this objective's cost of the OMPL ``path`` in place until ``ptc``; returns the rounds.

        A round is OMPL's ``PathSimplifier.perturbPath`` (moves a point of the costliest motions by
        up to ``perturb_step``, at most 20 tries) then ``partialShortcutPath`` (at most 10); each
        keeps a change only when its motions are valid and the path's cost falls. Not OMPL's
        ``simplify``: its B-spline smoothing and vertex reduction look at validity only, so they
        pull a path back against the obstacles and raise its risk. Not ``ropeShortcutPath``: it
        ignores the termination condition and restarts after every shortcut, and with a cost that
        adds up only to within its discretization it can cycle (measured: it hung on the shelf at
        weight 10). ``si`` and ``goal`` are passed in, not stored (leaks at exit).
        """
        ps = og.PathSimplifier(si, goal, self)
        rounds = 0
        while not ptc.eval():
            ps.perturbPath(path, self.perturb_step, 20, 10)
            ps.partialShortcutPath(path, 10, 5)
            rounds += 1
        return rounds
