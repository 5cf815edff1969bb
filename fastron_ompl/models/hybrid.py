"""Hybrid exact mode: the model answers where it is confident, the ground-truth checker elsewhere.

Confidence is a band ``lo < u(q) < hi`` of the model's normalised margin ``u = F / sum|alpha| k``
(``model.margin``), learned on held-out labelled configurations: the band is the one that routes
the fewest queries while leaving at most ``(1 - target)`` of the held-out set misclassified outside
it. Queries inside the band go to the geometric checker. (A band on ``F`` itself is much wider: with
the conditional bias, false alarms reach ``F`` values close to ``beta``.)

Which geometric checker answers the band (:func:`band_checker`): where the arm's ball cover is
tight, the exact check of that cover (:class:`~fastron_ompl.geometry.exact_balls.ExactBallChecker`), which
is faster than coal on every shipped scene (panda_shelf 1.65 vs 44 us per configuration batched,
BENCHMARKS.md "Model") and answers the very question the workspace model learns (its labels come
from it). What it gives up: the cover reaches up to its ``cover_tolerance_`` beyond the arm, so in
the band a configuration closer than that to an obstacle is called colliding where coal says free --
false alarms only, never a missed collision. On the Panda (capsules) that is 2.0 mm at 2 cm ball
spacing; the planar arms' box links need balls of their half-diagonal (37-44 mm: the ball checker
agrees with coal on only 97.2 % of planar_4dof's configurations), so ``"auto"`` takes the balls only
when the tolerance is at most ``max_tolerance`` (5 mm) and coal otherwise. Coal remains the path
verifier (``fastron_ompl.planners.setup.plan`` verifies every returned path on coal).
"""
from __future__ import annotations

import inspect
import math

import numpy as np

from fastron_ompl.errors import InputError

BANDS = ("auto", "exact-balls", "coal")


def band_checker(scene, robot, band: str = "auto", ball_spacing: float | None = None,
                 max_tolerance: float = 0.005):
    """The checker for the hybrid's band: ``"exact-balls"`` -- the exact ball check of the arm's
    cover at ``ball_spacing`` (default the scene's ``model.ball_spacing``), conservative by its
    tolerance; ``"coal"`` -- the ground-truth checker; ``"auto"`` -- the ball checker if its cover
    tolerance is at most ``max_tolerance`` (m), else coal."""
    from fastron_ompl.geometry.collision import GroundTruthChecker
    from fastron_ompl.geometry.exact_balls import ExactBallChecker

    if band not in BANDS:
        raise InputError(f"band: expected one of {BANDS}, got {band!r}")
    if band == "coal":
        return GroundTruthChecker.from_scene(scene, robot)
    spacing = scene.model.ball_spacing if ball_spacing is None else ball_spacing
    balls = ExactBallChecker.from_scene(scene, robot, ball_spacing=spacing)
    if band == "auto" and balls.cover_tolerance_ > max_tolerance:
        return GroundTruthChecker.from_scene(scene, robot)
    return balls


class HybridChecker:
    """``collision_probability(Q)`` protocol: 0/1 from the model outside the band, exact inside."""

    def __init__(self, model, checker, lo: float = 0.0, hi: float = 0.0):
        self.model = model
        self.checker = checker
        self.lo, self.hi = float(lo), float(hi)
        self.n_queries = 0
        self.n_routed = 0
        # a model whose margin can stop a row once above the band (the workspace model) is asked to:
        # above ``hi`` the answer is 'collision' whatever the exact max
        self._stops = "stop_above" in inspect.signature(model.margin).parameters
        self._one = (1, int(checker.robot.nq))     # the shape of an OMPL callback's query

    def calibrate(self, Q, y, target: float = 0.999) -> HybridChecker:
        """Learn the band from held-out configurations ``Q`` with true labels ``y``."""
        F = self._centred_margin(Q)
        y = np.asarray(y)
        allowed = int(np.floor((1.0 - target) * len(y)))
        fn = np.sort(F[(F <= 0) & (y == 1)])          # missed collisions, most negative first
        fp = np.sort(F[(F > 0) & (y == -1)])[::-1]    # false alarms, largest first
        # leave the `allowed` most extreme errors outside, split between the two sides
        # so that the band grows least
        best: tuple[float, float, float] | None = None      # (width, lo, hi)
        for k_fn in range(min(allowed, len(fn)) + 1):
            k_fp = min(allowed - k_fn, len(fp))
            lo = fn[k_fn] - 1e-9 if k_fn < len(fn) else 0.0
            hi = fp[k_fp] + 1e-9 if k_fp < len(fp) else 0.0
            width = np.mean((F > lo) & (F < hi))      # share of queries it would route
            if best is None or width < best[0]:
                best = (width, lo, hi)
        assert best is not None                   # k_fn = 0 always runs
        self.lo, self.hi = float(best[1]), float(best[2])
        return self

    def collides(self, Q) -> np.ndarray:
        """Boolean (N,): the model's 'collision' (centred margin > 0) outside the band, the exact
        checker's answer inside it. One state (an OMPL callback's ``(1, nq)`` float64 array) takes
        :meth:`_collides_one`: the same answers with scalar tests instead of masks over one row."""
        if (type(Q) is np.ndarray and Q.shape == self._one and Q.dtype == np.float64 and Q.flags.c_contiguous
                and math.isfinite(sum(Q.tolist()[0]))):
            # what check_q would return (it checks no more without limits); an overflowing sum of
            # finite values only sends the row the long way
            return self._collides_one(Q)
        Q = self.checker.robot.check_q(Q, "Q", check_limits=False)
        F = self._centred_margin(Q, stop_above=self.hi)
        out = F > 0
        self.n_queries += len(Q)
        if not self.lo < self.hi:                 # an empty band: no mask to build
            return out
        band = (F > self.lo) & (F < self.hi)
        n = int(np.count_nonzero(band))
        if n:
            out[band] = self.checker.collides(Q[band])
            self.n_routed += n
        return out

    def _collides_one(self, Q) -> np.ndarray:
        """:meth:`collides` of one validated state: the centred margin and the band test on a scalar
        (the same float operations as the batched path, so the same answers)."""
        t = self._threshold()
        lo, hi = self.lo, self.hi
        u = self._margin(Q, hi, t)[0] - t
        self.n_queries += 1
        if lo < u < hi:
            self.n_routed += 1
            return np.asarray(self.checker.collides(Q), dtype=bool)
        return np.array([u > 0])

    def _threshold(self) -> float:
        """The model's operating point on its margin (0 without one); read at every query, since a
        model's ``threshold_`` may be set after the hybrid is built (an attribute read: 0.1 us)."""
        t = getattr(self.model, "threshold_", None)
        return 0.0 if t is None else float(t)

    def _centred_margin(self, Q, stop_above: float = np.inf):
        """The model's margin minus its operating point: > 0 is the model's 'collision'; a row may stop
        once above ``stop_above`` (centred) where the model can."""
        t = self._threshold()
        return self._margin(Q, stop_above, t) - t

    def _margin(self, Q, stop_above: float, t: float) -> np.ndarray:
        """The model's margin, not centred (operating point ``t``); a row may stop once above
        ``stop_above`` (centred) where the model can."""
        # (only at or above 0: below it the workspace model's parents would answer differently)
        if self._stops and math.isfinite(stop_above) and stop_above + t >= 0:
            return self.model.margin(Q, stop_above=stop_above + t)
        return self.model.margin(Q)

    def predict(self, Q) -> np.ndarray:
        return np.where(self.collides(Q), 1, -1).astype(np.int8)

    def collision_probability(self, Q) -> np.ndarray:
        return self.collides(Q).astype(float)

    def exceeds(self, Q, p_max: float) -> np.ndarray:
        """Boolean (N,): ``collision_probability(Q) > p_max``, the OMPL adapters' validity decision,
        without the float copy: the answers are 0 / 1, so it is :meth:`collides` for ``p_max < 1``
        and nothing for ``p_max = 1``."""
        try:
            p = float(p_max)
        except (TypeError, ValueError):
            p = math.nan
        if not 0.0 <= p <= 1.0:
            raise InputError(f"p_max: expected a probability in [0, 1], got {p_max!r}")
        out = self.collides(Q)
        return out if p < 1.0 else np.zeros(len(out), dtype=bool)

    @property
    def routed_share(self) -> float:
        return self.n_routed / self.n_queries if self.n_queries else float("nan")
