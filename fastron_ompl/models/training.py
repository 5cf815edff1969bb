"""Active learning for Fastron (static baseline): building, labelling and training a model.

One round: exploitation samples ``N(s_j, sigma^2 I)`` around support points (in normalised joint
units), exploration samples uniform in the joint limits, labels from the ground-truth checker,
then a warm-start :meth:`Fastron.update`. Support points are re-labelled when the world changed.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.models.fastron import Fastron
from fastron_ompl.models.features import FKFeatures, JointFeatures
from fastron_ompl.models.per_link import PerLinkFastron
from fastron_ompl.models.workspace import WorkspaceFastron
from fastron_ompl.validation import LABEL_SOURCES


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
    """Build an unfitted model from a scene's :class:`~fastron_ompl.world.scene.ModelSettings`."""
    kw = dict(gamma=settings.gamma, beta=settings.beta, kernel=settings.kernel, memory=memory,
              max_updates=settings.max_updates, max_support_points=settings.max_support_points,
              conflict_kernel=settings.conflict_kernel)
    if settings.features == "workspace":
        return WorkspaceFastron(robot, ball_spacing=settings.ball_spacing, grid_spacing=settings.grid_spacing,
                                mesh_tolerance=settings.mesh_tolerance, **kw)
    if settings.per_link:
        return PerLinkFastron(robot, features=settings.features, split=settings.split, **kw)
    features = FKFeatures(robot) if settings.features == "fk" else JointFeatures(robot)
    return Fastron(features=features, **kw)


def label_source(settings, checker, robot, source=None):
    """``(name, checker)``: where the training labels come from.

    ``source`` (else ``settings.labels`` if the settings have it, else ``"auto"``): ``"coal"`` -- the
    given ``checker`` (grown by ``settings.label_margin``); ``"exact-balls"`` -- an
    :class:`~fastron_ompl.geometry.exact_balls.ExactBallChecker` of the same obstacles and poses with margin
    ``label_margin``; ``"auto"`` -- exact balls for the workspace model of an arm without collision
    meshes or with a tight mesh cover (``mesh_tolerance > 0``; the base's status from coal), coal otherwise. The
    workspace model's labels are per-ball questions, which the exact check answers exactly (on
    panda_shelf: the same 1.66 M ball labels as coal, 19x faster); a configuration label from the
    ball cover is conservative by its tolerance, so the other models keep coal by default.
    """
    from fastron_ompl.geometry.exact_balls import ExactBallChecker

    source = source if source is not None else getattr(settings, "labels", "auto")
    if source not in LABEL_SOURCES:
        raise InputError(f"labels: expected one of {LABEL_SOURCES}, got {source!r}")
    meshes = any(p.shape == "mesh" for p in robot.primitives)
    if source == "auto":
        # exact balls for the workspace model: its labels are ball questions, answered exactly
        # (a mesh arm's tight cover has thousands of balls, too many for coal one by one). Without
        # a tight cover (mesh_tolerance 0) a mesh arm keeps coal, as before.
        tight = getattr(settings, "mesh_tolerance", 0.0) > 0
        source = "exact-balls" if settings.features == "workspace" and (not meshes or tight) else "coal"
    if source == "exact-balls" and settings.per_link and settings.features != "workspace":
        raise InputError("labels: a per-link model trains on primitive-obstacle pair labels, which only coal / fcl "
                         "give; use labels 'coal' (or the workspace model)")
    if source == "exact-balls" and not isinstance(checker, ExactBallChecker):
        # the model's own cover (a mesh arm's tight one with mesh_tolerance > 0). A mesh arm's fixed
        # base: its status from coal (the Z1's base cylinder and the UR5's base mesh stand on the
        # table: their ball covers touch it, the solids do not)
        base = checker if meshes and any(p.joint == 0 for p in robot.primitives) else None
        exact = ExactBallChecker(robot, checker.obstacles, poses=checker.poses, margin=settings.label_margin,
                                 ball_spacing=settings.ball_spacing,
                                 mesh_tolerance=getattr(settings, "mesh_tolerance", 0.0), base=base)
        return source, exact
    if settings.label_margin > 0:
        return source, checker.with_margin(settings.label_margin)
    return source, checker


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
    Y0 = model.labels_from_checker(checker, Q)
    model.fit(Q, Y0)
    done = len(Q)
    if progress:
        progress(done, total)
    for _ in range(settings.rounds):
        Qa = active_samples(robot, model.support_configurations(), settings.allowance, settings.sigma,
                            settings.exploration, rng)
        model.update(Qa, model.labels_from_checker(checker, Qa))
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
    check_training_recall(model, Q, Y0, settings)
    model.n_labels_ = done
    model.label_source_ = source
    return model


def check_training_recall(model, Q, Y, settings=None) -> float:
    """Collision recall of the fitted ``model`` on its own first training set ``(Q, Y)`` (labels per
    configuration, or per part: a row collides when any part does). Zero recall -- a model that
    never predicts the collisions it was shown (a degenerate gamma or beta) -- raises InputError
    instead of returning a model that plans through obstacles."""
    Y = np.asarray(Y)
    hit = (Y > 0).any(axis=1) if Y.ndim == 2 else Y > 0
    if not hit.any():
        return float("nan")
    recall = float(np.mean(model.collides(Q[hit])))
    if recall == 0.0:
        what = "" if settings is None else f" (model.gamma={settings.gamma:g}, model.beta={settings.beta:g}, " \
                                           f"kernel {settings.kernel}, features {settings.features})"
        raise InputError(f"model: the fit predicts none of its {int(hit.sum())} colliding training configurations "
                         f"(collision recall 0){what}; choose other model settings")
    return recall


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


def held_out_scores(model, checker, robot, n: int, rng: np.random.Generator) -> dict:
    """Accuracy, collision recall and specificity on ``n`` uniform configurations."""
    Q = robot.sample_uniform(n, rng)
    y = checker.labels(Q)
    p = model.predict(Q)
    coll = y == 1
    return {"accuracy": float(np.mean(p == y)),
            "recall": float(np.mean(p[coll] == 1)) if coll.any() else float("nan"),
            "specificity": float(np.mean(p[~coll] == -1)) if (~coll).any() else float("nan"),
            "colliding_share": float(coll.mean())}


def get_model(scene, robot, gt, model_file, seed: int, quiet: bool = False, stream=None):
    """``(model, source, gt_checks_for_training)``: load from ``model_file`` or train (tqdm bar)."""
    from fastron_ompl.models.io import load_model, save_model

    if model_file is not None and Path(model_file).is_file():
        return load_model(model_file, robot, scene=scene), f"loaded {model_file}", 0
    settings = scene.model
    total = settings.n_initial + 2 * 101 + settings.rounds * settings.allowance
    n0 = gt.n_checks
    bar = None
    if not quiet:
        from tqdm import tqdm
        bar = tqdm(total=total, desc="training Fastron", unit="label", file=stream or sys.stderr, leave=False)

    def progress(done, _total):
        if bar is not None:
            bar.update(done - bar.n)

    try:
        # the start and goal are queried for sure: label them and their neighbourhoods
        model = train_model(settings, robot, gt, np.random.default_rng(seed), progress=progress,
                            focus=np.vstack([scene.start, scene.goal]), n_focus=100)
    finally:
        if bar is not None:
            bar.close()
    source = "trained"
    if model_file is not None:
        Path(model_file).parent.mkdir(parents=True, exist_ok=True)
        save_model(model, model_file, settings, scene=scene)
        source = f"trained, saved to {model_file}"
    return model, source, gt.n_checks - n0


def model_size(model) -> int:
    """Support points of a model (summed over parts); 0 for a model without any (the exact checkers)."""
    return int(getattr(model, "n_support_", 0))
