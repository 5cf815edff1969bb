"""Space-time validity: predicted models over a short horizon, judged at the time the robot is there.

The model published by a replanning cycle stands for one time ``t``. Obstacles keep moving, so a
path state the robot reaches ``tau`` seconds later should be judged against the world at
``t + tau``. :func:`predict_horizon` builds predicted models for ``t + h_k`` (``k = 1..H``) the way
the report moves the model between cycles, without new labels: every support configuration is
shifted to its equivalent configuration by the IK shift over ``h_k`` (``dtheta = J^+ dx``, with
``Cov(dtheta)`` from the tracker's predicted motion) and the weight posterior is kept, so the
predicted model is :meth:`ProbabilisticFastron.set_support_distribution` on a copy (report eq. 37,
the uncertain support points; their spread grows with ``h`` as the tracker's prediction does).

A :class:`HorizonModel` answers the OMPL adapters' protocol ``collision_probability(Q)`` with the
**maximum over the horizon** (the conservative default: valid only if valid at every predicted time
— a state the planner cannot attach a time to is treated that way), and
:meth:`HorizonModel.probability_at` judges states at given times: ``tau`` between two horizon steps
takes the larger of the two, beyond the horizon the maximum over all of it.

Models without a weight posterior (plain or per-link Fastron: 0/1 answers) get a horizon of their
current model only (``HorizonModel([t], [model])``): no prediction.
"""
from __future__ import annotations

import copy
import time

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.validation import as_batch

__all__ = ["HorizonModel", "predict_horizon", "relative_motion", "path_times", "timed_dense_path"]


class HorizonModel:
    """Models ``models[k]`` standing for times ``times[k]`` (increasing; ``times[0]``: the current one)."""

    def __init__(self, times, models):
        times = np.asarray(times, dtype=float).reshape(-1)
        if len(times) == 0 or len(times) != len(models):
            raise InputError(f"horizon: expected one model per time, got {len(models)} models for {len(times)} times")
        if np.any(np.diff(times) <= 0) or not np.all(np.isfinite(times)):
            raise InputError("horizon.times: expected finite, increasing times")
        self.times = times
        self.models = list(models)
        # the predicted models share one posterior: answer them together (one product per block)
        from fastron_ompl.probabilistic.laplace import SharedPosteriorStack

        self._stack = SharedPosteriorStack(self.models[1:]) if SharedPosteriorStack.applies(self.models[1:]) else None

    @property
    def t(self) -> float:
        return float(self.times[0])

    @property
    def span(self) -> float:
        return float(self.times[-1] - self.times[0])

    def current(self):
        """The model of the current time alone (None when the horizon holds nothing else)."""
        return self.models[0] if len(self.models) > 1 else None

    def all_probabilities(self, Q) -> np.ndarray:
        """(H + 1, N): every model's answer. Predicted models made by :func:`predict_horizon` share
        their Fastron, so the features of ``Q`` (forward kinematics) are computed once for all."""
        Q = as_batch(Q, None, "Q")   # width: each model checks its own
        models = self.models
        if self._stack is not None:
            m0, m1 = models[0], models[1]
            X = (m0 if _feature_model(m0) is not None else m1).features_of(Q)
            if _feature_model(m0) is not None and _feature_model(m0) is _feature_model(m1):
                first = np.asarray(m0.collision_probability(Q, X=X), dtype=float)
            else:
                first = np.asarray(m0.collision_probability(Q), dtype=float)
            return np.vstack([first[None, :], self._stack.collision_probability(X)])
        feats: dict = {}
        out = []
        for m in models:
            base = _feature_model(m)
            if base is None:
                out.append(np.asarray(m.collision_probability(Q), dtype=float))
                continue
            if id(base) not in feats:
                feats[id(base)] = m.features_of(Q)
            out.append(np.asarray(m.collision_probability(Q, X=feats[id(base)]), dtype=float))
        return np.stack(out)

    def collision_probability(self, Q) -> np.ndarray:
        """Maximum over the horizon (conservative: the adapters' protocol)."""
        return self.all_probabilities(Q).max(axis=0)

    def probability_at(self, Q, times) -> np.ndarray:
        """P(collision) of ``Q[i]`` at absolute time ``times[i]``: the larger of the two horizon
        steps around it; before ``times[0]`` the current model; after the horizon the maximum."""
        Q = as_batch(Q, None, "Q")   # width: each model checks its own
        tau = np.asarray(times, dtype=float).reshape(-1)
        if tau.size != len(Q):
            raise InputError(f"times: expected {len(Q)} times (one per state), got {tau.size}")
        P = self.all_probabilities(Q)                                   # (H+1, N)
        if len(self.times) == 1:
            return P[0]
        hi = np.clip(np.searchsorted(self.times, tau, side="left"), 0, len(self.times) - 1)
        lo = np.clip(hi - 1, 0, len(self.times) - 1)
        cols = np.arange(len(Q))
        out = np.maximum(P[lo, cols], P[hi, cols])
        out = np.where(tau <= self.times[0], P[0], out)
        return np.where(tau > self.times[-1], P.max(axis=0), out)


def _feature_model(m):
    """The model whose features ``m`` answers from (a ProbabilisticFastron's Fastron), or None."""
    return getattr(m, "feature_model", None)


def predict_horizon(pmodel, robot, state, motion_fn, nearest, horizon: float, steps: int, damping: float = 0.01,
                    target: str = "centroid") -> tuple[HorizonModel, dict]:
    """Predicted models at ``state.t + k * horizon / steps``, ``k = 0..steps``, from a fitted
    :class:`~fastron_ompl.probabilistic.laplace.ProbabilisticFastron` ``pmodel`` standing for ``state.t``.

    ``state``: the (estimated or predicted) :class:`~fastron_ompl.tracking.worlds.WorldState` at the model's
    time; ``motion_fn(h)``: the :class:`~fastron_ompl.tracking.worlds.ObstacleMotion` from that time to
    ``state.t + h`` (see :func:`relative_motion`); ``nearest``: a
    :class:`~fastron_ompl.dynamic.exploitation.NearestPairs`. The equivalent targets are found once; each
    step shifts the support set by ``J^+ dx(h_k)`` with ``Cov(dtheta)`` (zero when the motion is
    exact). Returns the horizon and the seconds spent (``targets``, ``shift``).
    """
    from fastron_ompl.dynamic.exploitation import equivalent_targets, ik_shift

    steps = int(steps)
    if steps < 0:
        raise InputError(f"horizon_steps: expected an integer >= 0, got {steps}")
    t = float(state.t)
    if not hasattr(pmodel, "set_support_distribution") or steps == 0 or not (horizon > 0):
        # only a model with a distribution over its support set (a ProbabilisticFastron) shifts
        return HorizonModel([t], [pmodel]), {"targets": 0.0, "shift": 0.0}
    sec = {"targets": 0.0, "shift": 0.0}
    t0 = time.perf_counter()
    S = pmodel.support_
    info = nearest.query(S, state.poses)
    tg = equivalent_targets(robot, info, S, target)
    sec["targets"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    times, models = [t], [pmodel]
    nq = robot.nq
    for k in range(1, steps + 1):
        h = horizon * k / steps
        sh = ik_shift(robot, S, tg, motion_fn(h), damping)
        cov = sh.cov if sh.cov is not None else np.zeros((len(S), nq, nq))
        cov = cov + 1e-10 * np.eye(nq)[None]                            # keep every covariance PD
        m = copy.copy(pmodel)                                           # shares the (read-only) posterior
        m.set_support_distribution(sh.mean, cov)
        times.append(t + h)
        models.append(m)
    sec["shift"] = time.perf_counter() - t0
    return HorizonModel(times, models), sec


def relative_motion(world, t_obs: float, lead: float, h: float):
    """The obstacle motion from ``t_obs + lead`` to ``t_obs + lead + h`` as known at ``t_obs``
    (no observation after ``t_obs`` is used): ``D = D(t_obs -> +lead+h) D(t_obs -> +lead)^-1``,
    sigma point by sigma point (both sets come from the same filter state)."""
    from fastron_ompl.tracking.worlds import ObstacleMotion

    far = world.motion(t_obs, lead + h)
    if lead <= 0:
        return far
    near = world.motion(t_obs, lead)
    inv = np.linalg.inv
    D = np.einsum("kab,kbc->kac", far.transforms, inv(near.transforms))
    if far.sigma is None or near.sigma is None:
        return ObstacleMotion(t_obs + lead, h, D)
    S = np.einsum("ksab,ksbc->ksac", far.sigma, inv(near.sigma))
    return ObstacleMotion(t_obs + lead, h, D, S, far.wm, far.wc)


def path_times(robot, Q, speed: float = 1.0) -> np.ndarray:
    """Arrival times (from 0) at the waypoints of ``Q`` (M, nq) when every segment is run with all
    joints synchronised and the slowest at ``speed`` times its velocity limit."""
    Q = robot.check_q(Q, "Q", check_limits=False)
    vmax = robot.speed_limits(speed)
    if len(Q) < 2:
        return np.zeros(len(Q))
    seg = np.max(np.abs(np.diff(Q, axis=0)) / vmax, axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def timed_dense_path(robot, Q, step: float, t0: float, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Dense states of the path ``Q`` (no two more than ``step`` apart) and the absolute time the
    robot is at each, starting at ``Q[0]`` at ``t0``."""
    from fastron_ompl.ompl_adapters import dense_path

    Q = robot.check_q(Q, "Q", check_limits=False)
    if len(Q) < 2:
        return Q.copy(), np.full(len(Q), float(t0))
    D = dense_path(Q, step)
    return D, t0 + path_times(robot, D, speed)
