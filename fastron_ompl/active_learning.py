"""Active learning for Fastron (static baseline) and model persistence.

One round: exploitation samples ``N(s_j, sigma^2 I)`` around support points (in normalised joint
units), exploration samples uniform in the joint limits, labels from the ground-truth checker,
then a warm-start :meth:`Fastron.update`. Support points are re-labelled when the world changed.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import InputError
from .fastron import Fastron
from .features import FKFeatures, JointFeatures
from .per_link import PerLinkFastron
from .workspace import WorkspaceFastron


def reflect_into_limits(Q, lower, upper) -> np.ndarray:
    """Fold samples that fall outside the joint limits back inside (mirror at the limit)."""
    span = upper - lower
    X = np.mod(Q - lower, 2 * span)
    X = np.where(X > span, 2 * span - X, X)
    return lower + X


def gaussian_exploitation(robot, centres, n: int, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` samples ``N(c, sigma^2 I)`` (normalised joint units) around randomly chosen centres."""
    if n <= 0 or len(centres) == 0:
        return np.zeros((0, robot.nq))
    pick = rng.integers(0, len(centres), size=n)
    X = robot.normalize(centres[pick]) + sigma * rng.standard_normal((n, robot.nq))
    return reflect_into_limits(robot.denormalize(X), robot.lower, robot.upper)


def make_model(settings, robot, memory: int = 0) -> Fastron | PerLinkFastron | WorkspaceFastron:
    """Build an unfitted model from a scene's :class:`~fastron_ompl.scene.ModelSettings`."""
    kw = dict(gamma=settings.gamma, beta=settings.beta, kernel=settings.kernel, memory=memory,
              max_updates=settings.max_updates, max_support_points=settings.max_support_points,
              conflict_kernel=settings.conflict_kernel)
    if settings.features == "workspace":
        return WorkspaceFastron(robot, ball_spacing=settings.ball_spacing, grid_spacing=settings.grid_spacing, **kw)
    if settings.per_link:
        return PerLinkFastron(robot, features=settings.features, split=settings.split, **kw)
    features = FKFeatures(robot) if settings.features == "fk" else JointFeatures(robot)
    return Fastron(features=features, **kw)


def label_for(model, checker, Q):
    """Labels in the form the model trains on (per-link models need per-link labels, the workspace
    model per-ball labels)."""
    if isinstance(model, (PerLinkFastron, WorkspaceFastron)):
        return model.labels_from_checker(checker, Q)
    return checker.labels(Q)


LABEL_SOURCES = ("auto", "coal", "exact-balls")


def label_source(settings, checker, robot, source=None):
    """``(name, checker)``: where the training labels come from.

    ``source`` (else ``settings.labels`` if the settings have it, else ``"auto"``): ``"coal"`` -- the
    given ``checker`` (grown by ``settings.label_margin``); ``"exact-balls"`` -- an
    :class:`~fastron_ompl.exact_balls.ExactBallChecker` of the same obstacles and poses with margin
    ``label_margin``; ``"auto"`` -- exact balls for the workspace model, coal otherwise. The
    workspace model's labels are per-ball questions, which the exact check answers exactly (on
    panda_shelf: the same 1.66 M ball labels as coal, 19x faster); a configuration label from the
    ball cover is conservative by its tolerance, so the other models keep coal by default.
    """
    from .exact_balls import ExactBallChecker

    source = source if source is not None else getattr(settings, "labels", "auto")
    if source not in LABEL_SOURCES:
        raise InputError(f"labels: expected one of {LABEL_SOURCES}, got {source!r}")
    if source == "auto":
        source = "exact-balls" if settings.features == "workspace" else "coal"
    if source == "exact-balls" and settings.per_link and settings.features != "workspace":
        raise InputError("labels: a per-link model trains on primitive-obstacle pair labels, which only coal / fcl "
                         "give; use labels 'coal' (or the workspace model)")
    if source == "exact-balls" and not isinstance(checker, ExactBallChecker):
        return source, ExactBallChecker(robot, checker.obstacles, poses=checker.poses, margin=settings.label_margin,
                                        ball_spacing=settings.ball_spacing)
    if settings.label_margin > 0:
        return source, checker.with_margin(settings.label_margin)
    return source, checker


def support_configurations(model) -> np.ndarray:
    if isinstance(model, (PerLinkFastron, WorkspaceFastron)):
        return model.support_configurations()
    return model.support_


def train_model(settings, robot, checker, rng: np.random.Generator, progress=None, focus=None,
                n_focus: int = 100, labels: str | None = None):
    """Fit on ``n_initial`` uniform samples, then ``rounds`` of active learning.

    ``focus``: configurations the caller will query for sure (a planning problem's start and goal);
    each is labelled along with ``n_focus`` Gaussian samples (``sigma``) around it, so the model is
    right where a wrong answer would make the problem look unsolvable.
    ``progress(done, total)`` is called after each stage with labelled-sample counts.
    ``settings.label_margin > 0``: labels come from ``checker.with_margin(label_margin)``, so the
    model learns obstacles grown by that margin -- a conservative bias in metres (the recall it buys
    costs specificity only on configurations closer than the margin). The operating point, if any,
    is still set against true labels.
    ``labels``: the label source (:func:`label_source`; default ``settings.labels`` or ``"auto"``).
    Returns the fitted model; ``model.n_labels_`` counts the labelled configurations,
    ``model.label_source_`` names their source (a label from the exact ball checker is not counted
    as a check of ``checker``).
    """
    true_checker = checker
    source, checker = label_source(settings, true_checker, robot, labels)
    focus = np.zeros((0, robot.nq)) if focus is None else robot.check_q(focus, "focus")
    n_extra = len(focus) * (1 + n_focus)
    total = settings.n_initial + n_extra + settings.rounds * settings.allowance + \
        (settings.n_calibration if settings.recall > 0 else 0)
    # static training keeps every label it paid for (bounded by the budget itself)
    model = make_model(settings, robot, memory=total)
    Q = np.vstack([robot.sample_uniform(settings.n_initial, rng), focus,
                   gaussian_exploitation(robot, focus, len(focus) * n_focus, settings.sigma, rng)])
    model.fit(Q, label_for(model, checker, Q))
    done = len(Q)
    if progress:
        progress(done, total)
    for _ in range(settings.rounds):
        Qa = active_samples(robot, support_configurations(model), settings.allowance, settings.sigma,
                            settings.exploration, rng)
        model.update(Qa, label_for(model, checker, Qa))
        done += len(Qa)
        if progress:
            progress(done, total)
    if settings.recall > 0:
        Qc = robot.sample_uniform(settings.n_calibration, rng)
        yc = true_checker.labels(Qc)
        set_operating_point(model, Qc, yc, settings.recall)
        done += len(Qc)
        if progress:
            progress(done, total)
    if checker is not true_checker and type(checker) is type(true_checker):   # a grown copy of it
        true_checker.n_checks += checker.n_checks
    model.n_labels_ = done
    model.label_source_ = source
    return model


def set_operating_point(model, Q, y, recall: float) -> float:
    """Choose the margin threshold at which the model reaches collision ``recall`` on held-out
    labelled configurations (a conservative operating point: more false alarms, fewer misses)."""
    if not 0.0 < recall <= 1.0:
        raise InputError(f"recall: expected a value in (0, 1], got {recall}")
    y = np.asarray(y)
    if not (y == 1).any():
        raise InputError("operating point: the calibration set has no colliding configuration")
    u = model.margin(Q)
    thr = float(np.quantile(u[y == 1], 1.0 - recall, method="lower"))
    # strictly below the chosen quantile so that point counts as caught; never above the plain sign
    model.threshold_ = min(np.nextafter(thr, -np.inf), 0.0)
    return model.threshold_


def active_samples(robot, centres, allowance: int, sigma: float, exploration: float, rng) -> np.ndarray:
    n_explore = int(round(allowance * exploration))
    n_exploit = allowance - n_explore if len(centres) else 0
    n_explore = allowance - n_exploit
    return np.vstack([gaussian_exploitation(robot, centres, n_exploit, sigma, rng),
                      robot.sample_uniform(n_explore, rng)])


# ---------------------------------------------------------------------- persistence

def save_model(model, path, settings=None) -> None:
    """Write a fitted model to ``path`` (npz): support configurations, weights, labels, params."""
    path = Path(path)
    arrays = {}
    meta = {"type": type(model).__name__}
    parts = model.models_ if isinstance(model, (PerLinkFastron, WorkspaceFastron)) else {0: model}
    meta["parts"] = []
    for key, m in parts.items():
        arrays[f"support_{key}"] = m.support_
        if isinstance(model, WorkspaceFastron):   # ball centres: not a function of the configuration alone
            arrays[f"features_{key}"] = m.support_features_
        arrays[f"alpha_{key}"] = m.alpha_
        arrays[f"labels_{key}"] = m.support_labels_
        meta["parts"].append({"key": int(key), "params": m.get_params(),
                              "features": getattr(m.features, "name", "joint")})
    if isinstance(model, PerLinkFastron):
        meta["per_link"] = model.get_params()
    if isinstance(model, WorkspaceFastron):
        meta["workspace"] = model.get_params()
        arrays["ball_order"] = model.ball_order_
    if isinstance(model, (PerLinkFastron, WorkspaceFastron)):
        meta["base_collides"] = bool(model.base_collides_)
    meta["threshold"] = model.threshold_
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def load_model(path, robot):
    """Read a model written by :func:`save_model` for ``robot``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"model file: not found: {path}")
    with np.load(path) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        data = {k: z[k] for k in z.files if k != "meta"}
    if meta["type"] == "PerLinkFastron":
        model = PerLinkFastron(robot, **meta["per_link"])
        for part in meta["parts"]:
            m = model.models_[part["key"]]
            _restore(m, data, part["key"], robot)
        model.base_collides_ = meta.get("base_collides", False)
        model.threshold_ = meta.get("threshold")
        return model
    if meta["type"] == "WorkspaceFastron":
        model = WorkspaceFastron(robot, **meta["workspace"])
        if "ball_order" in data:            # files written before the order existed keep the default
            model.set_ball_order(data["ball_order"])
        for part in meta["parts"]:
            _restore(model.models_[part["key"]], data, part["key"], robot)
        model.base_collides_ = meta.get("base_collides", False)
        model.threshold_ = meta.get("threshold")
        model._tabulate()
        return model
    part = meta["parts"][0]
    features = FKFeatures(robot) if part["features"] == "fk" else JointFeatures(robot)
    m = Fastron(features=features, **part["params"])
    _restore(m, data, 0, robot)
    m.threshold_ = meta.get("threshold")
    return m


def _restore(m, data, key, robot):
    Q = data[f"support_{key}"]
    if Q.ndim != 2 or Q.shape[1] != robot.nq:
        raise InputError(f"model file: support configurations have shape {Q.shape}, robot has {robot.nq} joints")
    m.support_ = Q
    if f"features_{key}" in data:
        m.support_features_ = data[f"features_{key}"]
    else:
        m.support_features_ = m._phi(Q) if len(Q) else np.zeros((0, m.features.dim))
    m.alpha_ = data[f"alpha_{key}"]
    m.support_labels_ = data[f"labels_{key}"]
    m.n_updates_ = 0
    m._memory = (np.zeros((0, robot.nq)), np.zeros((0, m.support_features_.shape[1])), np.zeros(0))
    m._set_query_arrays()
    return m
