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
        _, self.lo, self.hi = best
        return self

    def collides(self, Q) -> np.ndarray:
        Q = self.checker.robot.check_q(Q, "Q", check_limits=False)
        F = self._centred_margin(Q, stop_above=self.hi)
        out = F > 0
        band = (F > self.lo) & (F < self.hi)
        if band.any():
            out[band] = self.checker.collides(Q[band])
        self.n_queries += len(Q)
        self.n_routed += int(band.sum())
        return out

    def _centred_margin(self, Q, stop_above: float = np.inf):
        """The model's margin minus its operating point: > 0 is the model's 'collision'; a row may stop
        once above ``stop_above`` (centred) where the model can."""
        t = getattr(self.model, "threshold_", None)
        t = 0.0 if t is None else float(t)
        # (only at or above 0: below it the workspace model's parents would answer differently)
        if self._stops and np.isfinite(stop_above) and stop_above + t >= 0:
            return self.model.margin(Q, stop_above=stop_above + t) - t
        return self.model.margin(Q) - t

    def predict(self, Q) -> np.ndarray:
        return np.where(self.collides(Q), 1, -1).astype(np.int8)

    def collision_probability(self, Q) -> np.ndarray:
        return self.collides(Q).astype(float)

    @property
    def routed_share(self) -> float:
        return self.n_routed / self.n_queries if self.n_queries else float("nan")
