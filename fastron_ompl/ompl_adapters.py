"""OMPL adapters: a probabilistic state-validity checker and a batched motion validator.

Both reach the collision model only through the protocol of :class:`CollisionModel`::

    collision_probability(Q) -> (N,) array in [0, 1]     # Q: (N, nq) raw joint values

and, optionally, ``clearance(Q)`` (a distance, > 0 when free) or ``decision_function(Q)`` (a
classifier margin, > 0 on the collision side) for :meth:`ProbabilisticValidityChecker.clearance`.
A state is valid when its collision probability is at most ``p_max``. A deterministic model (Fastron
without the weight posterior) answers 0.0 / 1.0, so any ``p_max`` in ``[0, 1)`` gives the classifier's
verdict; the probabilistic models plug in real probabilities with no change here.

Use in your own ``SimpleSetup``::

    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()
    ss.setStateValidityChecker(ProbabilisticValidityChecker(si, model, p_max=0.05))
    si.setMotionValidator(BatchedMotionValidator(si, model, p_max=0.05))

Notes on the ompl 2.0.1 nanobind bindings (measured):

* The adapters never store ``si``: a Python subclass holding its ``SpaceInformation`` forms a
  reference cycle through the C++ shared pointer, which nanobind reports as dozens of "leaked"
  objects at exit. The motion validator keeps the *state space* instead (the space does not point
  back at the validator, so there is no cycle) and asks it for the valid-segment count.
* A state is read once per call (``[s[i] for i in range(nq)]``); each read from Python costs
  about 1-3 microseconds.
* **Bounds.** Both adapters read the state space's bounds once, in ``__init__``, into plain
  arrays: a state outside them (or with a non-finite value) is invalid without asking the model,
  and so is a motion with such an end. A motion is discretised into at least
  ``ceil(|s2 - s1| / longest valid segment)`` states (OMPL's ``validSegmentCount`` returns 0 when
  that count overflows an int; it is never trusted below the length's need), and a motion needing
  more than :data:`MAX_MOTION_STATES` states is rejected rather than checked for minutes.
* **lastValid.** C++ callers of the three-argument ``checkMotion(s1, s2, lastValid)`` (KPIECE1,
  BKPIECE1, LBKPIECE1, SBL, ...) cannot reach a Python override in ompl 2.0.1: the binding's
  trampoline forwards that overload to the two-argument ``checkMotion(s1, s2)`` and leaves
  ``lastValid`` exactly as the caller initialised it. The verdict is therefore the same (never an
  unsafe acceptance); OMPL's planners initialise ``lastValid.second`` to 0, so they simply discard
  the valid prefix of a rejected motion instead of keeping it (all-or-nothing extension — safe,
  somewhat less efficient). Python callers who need the last valid state use
  :meth:`BatchedMotionValidator.check_motion_last_valid`, which returns
  ``(valid, last_valid_q, fraction)`` from the same single batched model call.
"""
from __future__ import annotations

import math

import numpy as np
from ompl import base as ob

from fastron_ompl.errors import InputError
from fastron_ompl.models.base import CollisionModel

__all__ = [
    "CollisionModel",
    "GroundTruthModel",
    "ProbabilisticValidityChecker",
    "BatchedMotionValidator",
    "check_p_max",
    "state_to_array",
    "array_to_state",
    "segment_states",
    "dense_path",
    "path_risk",
    "space_bounds",
    "MAX_MOTION_STATES",
]

MAX_MOTION_STATES = 1_000_000   # a longer motion (a tiny resolution) is rejected, not checked for minutes
_BOUNDS_TOL = 1e-9              # the tolerance of Robot.check_q


def _exceeds_fn(model, p_max: float):
    """``Q -> P(collision) > p_max`` row by row, through the model's ``exceeds`` when it has one."""
    own = getattr(model, "exceeds", None)
    if callable(own):
        return lambda Q: np.asarray(own(Q, p_max), dtype=bool)
    return lambda Q: np.asarray(model.collision_probability(Q), dtype=float) > p_max


class GroundTruthModel:
    """The collision-model protocol answered by the geometric checker (coal or fcl).

    ``collision_probability`` is 1.0 where the configuration collides and 0.0 elsewhere;
    ``clearance`` is the signed distance to the closest obstacle. Use it as the exact (slow)
    reference in benchmarks, or build it from a checker that omits obstacles to get a model that is
    deliberately wrong (see the tests of path verification and repair).
    """

    def __init__(self, checker):
        self.checker = checker

    def collision_probability(self, Q) -> np.ndarray:
        return self.checker.collides(Q).astype(float)

    def clearance(self, Q) -> np.ndarray:
        return self.checker.distances(Q).distance

    @property
    def n_checks(self) -> int:
        return self.checker.n_checks


def check_p_max(p_max) -> float:
    """Validate a safety threshold: a number in [0, 1]."""
    try:
        p = float(p_max)
    except (TypeError, ValueError):
        raise InputError(f"p_max: expected a probability in [0, 1], got {p_max!r}") from None
    if not (0.0 <= p <= 1.0):
        raise InputError(f"p_max: expected a probability in [0, 1], got {p_max!r}")
    return p


def _check_model(model):
    if not callable(getattr(model, "collision_probability", None)):
        raise InputError(f"model: expected an object with collision_probability(Q), got {type(model).__name__}")
    return model


def state_to_array(state, nq: int) -> np.ndarray:
    """Joint values (nq,) of a RealVector OMPL state."""
    return np.array([state[i] for i in range(nq)], dtype=float)


def array_to_state(space, q) -> ob.State:
    """A freshly allocated OMPL state holding ``q``."""
    s = space.allocState()
    for i, v in enumerate(np.asarray(q, dtype=float).reshape(-1)):
        s[i] = float(v)
    return s


def segment_states(qa: np.ndarray, qb: np.ndarray, n_segments: int) -> np.ndarray:
    """States j / n, j = 1..n, of the straight segment qa -> qb (qa itself excluded, qb included).

    That is the set OMPL's ``DiscreteMotionValidator`` checks (the start of a motion is known valid).
    """
    n = max(int(n_segments), 1)
    t = np.arange(1, n + 1, dtype=float) / n
    return qa[None, :] + t[:, None] * (qb - qa)[None, :]


def space_bounds(si_or_space, nq: int) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` (nq,) of a RealVector state space (or of ``si``'s), read once; a space without
    bounds (not RealVector) gives an error rather than an unchecked adapter."""
    space = si_or_space.getStateSpace() if hasattr(si_or_space, "getStateSpace") else si_or_space
    try:
        b = space.getBounds()
        low, high = np.array(b.low, dtype=float), np.array(b.high, dtype=float)
    except (AttributeError, TypeError):
        raise InputError(f"si: expected a RealVector state space with bounds, got {type(space).__name__}") from None
    if low.shape != (nq,) or high.shape != (nq,) or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))) \
            or np.any(low > high):
        raise InputError(f"si: state space bounds must be {nq} finite intervals, got {low.tolist()} .. {high.tolist()}")
    return low - _BOUNDS_TOL, high + _BOUNDS_TOL


def _inside(q, lh) -> bool:
    """Every value of ``q`` (a list) within its (low, high) pair; False for NaN (comparisons fail)."""
    for v, (lo, hi) in zip(q, lh):
        if not lo <= v <= hi:
            return False
    return True


class ProbabilisticValidityChecker(ob.StateValidityChecker):
    """Valid when ``model.collision_probability(q) <= p_max``.

    A state outside the space's bounds (read once here) or with a non-finite value is invalid; the
    model is not asked. Counters: ``n_calls`` (isValid calls; model calls = states evaluated, except
    for those out-of-bounds states). ``clearance(state)``
    returns, in order of preference: the model's ``clearance`` (a distance), minus its
    ``decision_function`` (classifier margin, positive on the free side), or ``p_max - p``.
    """

    def __init__(self, si, model, p_max: float = 0.05):
        super().__init__(si)
        self.model = _check_model(model)
        self.p_max = check_p_max(p_max)
        self._exceeds = _exceeds_fn(self.model, self.p_max)
        self.nq = int(si.getStateDimension())
        self.low, self.high = space_bounds(si, self.nq)
        self._lh = list(zip(self.low.tolist(), self.high.tolist()))
        self.n_calls = 0

    def probability(self, state) -> float:
        """P(collision) of ``state``; 1.0 outside the bounds."""
        q = [state[i] for i in range(self.nq)]
        if not _inside(q, self._lh):
            return 1.0
        return float(self.model.collision_probability(np.array([q]))[0])

    # *rest: the trampoline also forwards isValid(state, dist) / isValid(state, dist, validState, ...)
    # to this method; the by-reference outputs cannot be written from Python, so they are ignored.
    def isValid(self, state, *rest) -> bool:
        self.n_calls += 1
        q = [state[i] for i in range(self.nq)]
        if not _inside(q, self._lh):
            return False
        return not bool(self._exceeds(np.array([q]))[0])

    def clearance(self, state, *rest) -> float:
        q = [state[i] for i in range(self.nq)]
        if not _inside(q, self._lh):
            return -math.inf
        Q = np.array([q])
        f = getattr(self.model, "clearance", None)
        if callable(f):
            return float(np.asarray(f(Q)).reshape(-1)[0])
        f = getattr(self.model, "decision_function", None)
        if callable(f):
            return float(-np.asarray(f(Q)).reshape(-1)[0])
        return float(self.p_max - self.model.collision_probability(Q)[0])


class BatchedMotionValidator(ob.MotionValidator):
    """Checks a straight motion with ONE batched model call.

    The segment is discretised like OMPL's ``DiscreteMotionValidator``: ``n =
    space.validSegmentCount(s1, s2)`` pieces (the space's longest-valid-segment fraction times its
    maximum extent, i.e. the resolution set by ``si.setStateValidityCheckingResolution``); the states
    ``j / n``, ``j = 1..n`` (``s1`` is known valid) go to the model in one ``(n, nq)`` batch and the
    motion is rejected when any of them is above ``p_max`` (the first such state is the failure
    point reported by :meth:`check_motion_last_valid`).

    ``stride`` (default 8): coarse to fine in two batches, the way OMPL's validator checks the end
    state and bisects before it reaches neighbouring states: first every ``stride``-th state and the
    end state, then, only if they all pass, the rest. An obstacle that blocks the motion over
    ``stride`` or more states is found by the first, small batch (most rejected motions of a
    sampling planner), a valid motion costs one extra call. ``stride=1``: a single batch. The verdict
    is the same either way.

    A motion with an end outside the space's bounds or non-finite is invalid (no model call), and it
    is never checked on fewer than ``ceil(|s2 - s1| / longest valid segment)`` states.

    Counters: ``n_motions``, ``n_invalid``, ``n_states`` (states evaluated), ``n_model_calls``.
    """

    def __init__(self, si, model, p_max: float = 0.05, stride: int = 8):
        super().__init__(si)
        self.model = _check_model(model)
        self.p_max = check_p_max(p_max)
        self._exceeds = _exceeds_fn(self.model, self.p_max)
        if int(stride) < 1:
            raise InputError(f"stride: expected a positive integer, got {stride!r}")
        self.stride = int(stride)
        self._space = si.getStateSpace()  # not si: see the module notes (reference cycle)
        self.nq = int(si.getStateDimension())
        self.low, self.high = space_bounds(si, self.nq)
        self._lh = list(zip(self.low.tolist(), self.high.tolist()))
        self.n_motions = 0
        self.n_invalid = 0
        self.n_states = 0
        self.n_model_calls = 0
        self._pass_cache: dict[int, tuple] = {}

    def reset_counters(self) -> None:
        self.n_motions = self.n_invalid = self.n_states = self.n_model_calls = 0

    def _segment(self, s1, s2):
        """``(qa, qb, Q)``: the ends and the states to check, or ``Q = None`` when the motion is
        invalid without a model call (an end out of bounds or non-finite, or too long to check)."""
        nq = self.nq
        a = [s1[i] for i in range(nq)]
        b = [s2[i] for i in range(nq)]
        qa, qb = np.array(a), np.array(b)
        if not (_inside(a, self._lh) and _inside(b, self._lh)):
            return qa, qb, None
        n = int(self._space.validSegmentCount(s1, s2))
        # validSegmentCount counts on OMPL's distance; never fewer states than the Euclidean length
        # needs (it wraps to 0 on overflow), and never an unbounded batch
        need = math.ceil(float(np.linalg.norm(qb - qa)) / self._space.getLongestValidSegmentLength() - 1e-9)
        n = max(n, need, 1)
        if n > MAX_MOTION_STATES:
            return qa, qb, None
        return qa, qb, segment_states(qa, qb, n)

    def _probabilities(self, Q) -> np.ndarray:
        self.n_model_calls += 1
        self.n_states += len(Q)
        return np.asarray(self.model.collision_probability(Q), dtype=float)

    def _above(self, Q) -> np.ndarray:
        """Rows of ``Q`` above ``p_max`` (bool)."""
        self.n_model_calls += 1
        self.n_states += len(Q)
        return self._exceeds(Q)

    def _passes(self, n: int):
        """Coarse and fine state indices of an ``n``-state motion (cached per ``n``: most motions of a
        planner share a handful of lengths, and building the index arrays costs more than using them)."""
        got = self._pass_cache.get(n)
        if got is None:
            coarse = np.zeros(n, dtype=bool)
            coarse[self.stride - 1::self.stride] = True
            coarse[-1] = True
            got = self._pass_cache[n] = (np.flatnonzero(coarse), np.flatnonzero(~coarse))
        return got

    def _first_invalid(self, Q, exact_first: bool) -> int:
        """Index of a state of ``Q`` above ``p_max`` (the first one if ``exact_first``), -1 if none."""
        idx, fine = self._passes(len(Q))
        if len(fine) == 0:
            bad = np.flatnonzero(self._above(Q))
            return int(bad[0]) if bad.size else -1
        bad = np.flatnonzero(self._above(Q[idx]))
        k = -1
        if bad.size:
            k = int(idx[bad[0]])
            if not exact_first:
                return k
            fine = fine[fine < k]     # an earlier failure can only be a fine state
        if len(fine):
            bad = np.flatnonzero(self._above(Q[fine]))
            if bad.size:
                return int(fine[bad[0]])
        return k

    def checkMotion(self, s1, s2, *rest) -> bool:
        self.n_motions += 1
        _, _, Q = self._segment(s1, s2)
        ok = Q is not None and self._first_invalid(Q, exact_first=False) < 0
        if not ok:
            self.n_invalid += 1
        return ok

    def check_motion_last_valid(self, s1, s2):
        """``(valid, last_valid_q, fraction)``: the Python form of the 3-argument ``checkMotion``.

        ``last_valid_q`` is the last checked state before the first rejected one (``s1`` if the
        first is rejected) and ``fraction`` its position along the segment, in [0, 1].
        """
        self.n_motions += 1
        qa, qb, Q = self._segment(s1, s2)
        if Q is None:
            self.n_invalid += 1
            return False, qa, 0.0
        k = self._first_invalid(Q, exact_first=True)
        if k < 0:
            return True, qb, 1.0
        self.n_invalid += 1
        return False, (qa if k == 0 else Q[k - 1]), k / len(Q)

    def segment_risk(self, s1, s2) -> float:
        """Union bound on the probability that the motion collides: ``min(1, sum_j p_j)``."""
        _, _, Q = self._segment(s1, s2)
        if Q is None:
            return 1.0
        return float(min(1.0, self._probabilities(Q).sum()))


def path_risk(model, Q_path: np.ndarray, resolution: float, extent: float) -> float:
    """Union-bound collision risk of a piecewise-linear path of joint waypoints ``Q_path`` (M, nq).

    Each segment is discretised at ``resolution * extent`` like the motion validator; all states
    of the whole path go to the model in one call.
    """
    Q = dense_path(Q_path, resolution * extent)
    return float(min(1.0, np.asarray(model.collision_probability(Q), dtype=float).sum()))


def dense_path(Q_path, step: float) -> np.ndarray:
    """Waypoints (M, nq) interpolated so no two consecutive states are more than ``step`` apart."""
    from fastron_ompl.validation import as_batch

    Q_path = as_batch(Q_path, None, "Q_path")
    if not (math.isfinite(step) and step > 0):
        raise InputError(f"step: expected a positive interpolation step, got {step}")
    counts = np.maximum(1, np.ceil(np.linalg.norm(np.diff(Q_path, axis=0), axis=1) / step))
    if counts.sum() > MAX_MOTION_STATES:
        raise InputError(f"Q_path: {counts.sum():.3g} states at step {step}, more than {MAX_MOTION_STATES}")
    out = [Q_path[:1]]
    for a, b, n in zip(Q_path[:-1], Q_path[1:], counts.astype(int)):
        out.append(segment_states(a, b, n))
    return np.concatenate(out, axis=0)
