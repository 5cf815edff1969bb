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
from .scene import LABEL_SOURCES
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


def label_source(settings, checker, robot, source=None):
    """``(name, checker)``: where the training labels come from.

    ``source`` (else ``settings.labels`` if the settings have it, else ``"auto"``): ``"coal"`` -- the
    given ``checker`` (grown by ``settings.label_margin``); ``"exact-balls"`` -- an
    :class:`~fastron_ompl.exact_balls.ExactBallChecker` of the same obstacles and poses with margin
    ``label_margin``; ``"auto"`` -- exact balls for the workspace model of an arm without collision
    meshes, coal otherwise. The
    workspace model's labels are per-ball questions, which the exact check answers exactly (on
    panda_shelf: the same 1.66 M ball labels as coal, 19x faster); a configuration label from the
    ball cover is conservative by its tolerance, so the other models keep coal by default.
    """
    from .exact_balls import ExactBallChecker

    source = source if source is not None else getattr(settings, "labels", "auto")
    if source not in LABEL_SOURCES:
        raise InputError(f"labels: expected one of {LABEL_SOURCES}, got {source!r}")
    if source == "auto":
        # exact balls for the workspace model of an arm made of primitives; a mesh arm's cover
        # reaches centimetres beyond its meshes, and its fixed base's cover may touch what the base
        # stands on, so coal labels it
        meshes = any(p.shape == "mesh" for p in robot.primitives)
        source = "exact-balls" if settings.features == "workspace" and not meshes else "coal"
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
    Y0 = label_for(model, checker, Q)
    model.fit(Q, Y0)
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


# ---------------------------------------------------------------------- persistence
#
# Format 2 (``meta["format"] == 2``): npz of plain arrays (no pickle) plus a JSON ``meta`` entry with
# the model type, per-part parameters and a *fingerprint* of what the model was trained for: the
# robot (name, joint names, limits), the ball cover of a workspace model, and the scene (name and a
# digest of its obstacles at t = 0). :func:`load_model` checks shapes and finiteness of every entry
# and compares the fingerprint with the robot (and scene) it is loaded for; a difference is an
# InputError saying what differs. Files without ``format`` (format 1, before 2026-12-17) still load:
# their robot is checked by joint count only.

MODEL_FORMAT = 2
MODEL_TYPES = ("Fastron", "PerLinkFastron", "WorkspaceFastron")


def _digest(*arrays) -> str:
    import hashlib

    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=float))
        h.update(str(a.shape).encode())
        h.update(np.round(a, 9).tobytes())
    return h.hexdigest()[:16]


def robot_fingerprint(robot) -> dict:
    return {"name": str(robot.name), "joint_names": list(robot.joint_names),
            "lower": [float(v) for v in robot.lower], "upper": [float(v) for v in robot.upper]}


def scene_fingerprint(scene) -> dict:
    """Scene name and a digest of its obstacles at t = 0 (names, shapes, sizes, poses)."""
    parts = []
    for o in scene.obstacles:
        dims = [np.asarray(v, dtype=float).reshape(-1) for _, v in sorted(o.dims.items())]
        parts.append(f"{o.name}:{o.shape}:{_digest(*dims, o.pose0)}:{o.motion.kind}")
    return {"name": str(scene.name), "obstacles": [o.name for o in scene.obstacles],
            "moving": [o.name for o in scene.obstacles if o.moving],
            "obstacle_digest": _digest(np.frombuffer("|".join(parts).encode(), dtype=np.uint8))}


def ball_fingerprint(model) -> dict:
    return {"n_balls": int(model.n_balls),
            "digest": _digest(model.ball_joints, model.ball_offsets, model.ball_radii)}


def save_model(model, path, settings=None, scene=None) -> None:
    """Write a fitted model to ``path`` (npz, format 2): support configurations, weights, labels,
    params, and the fingerprint of its robot (and ``scene``, when given)."""
    path = Path(path)
    arrays = {}
    meta = {"format": MODEL_FORMAT, "type": type(model).__name__}
    robot = getattr(model, "robot", None)
    if robot is None:
        robot = _features_robot(model)
    if robot is not None:
        meta["robot"] = robot_fingerprint(robot)
    if scene is not None:
        meta["scene"] = scene_fingerprint(scene)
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
        meta["balls"] = ball_fingerprint(model)
        arrays["ball_order"] = model.ball_order_
    if isinstance(model, (PerLinkFastron, WorkspaceFastron)):
        meta["base_collides"] = bool(model.base_collides_)
    meta["threshold"] = model.threshold_
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _features_robot(model):
    from .features import feature_robot

    return feature_robot(getattr(model, "features", None))


def load_model(path, robot, scene=None):
    """Read a model written by :func:`save_model` for ``robot`` (and ``scene``: its fingerprint
    must match). Every malformed, inconsistent or mismatched file raises :class:`InputError`
    naming the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"model file: not found: {path}")
    where = f"model file {path}"
    meta, data = _read_npz(path, where)
    fmt = meta.get("format", 1)
    if fmt not in (1, MODEL_FORMAT):
        raise InputError(f"{where}: format {fmt!r} is not supported (this version reads 1 and {MODEL_FORMAT})")
    kind = meta.get("type")
    if kind not in MODEL_TYPES:
        raise InputError(f"{where}: type: expected one of {MODEL_TYPES}, got {kind!r}")
    if fmt >= 2:
        _check_fingerprint(meta, robot, scene, where)
    parts = meta.get("parts")
    if not isinstance(parts, list) or not parts or not all(isinstance(p, dict) for p in parts):
        raise InputError(f"{where}: parts: expected a non-empty list of part descriptions")
    threshold = meta.get("threshold")
    if threshold is not None and (isinstance(threshold, bool) or not isinstance(threshold, (int, float))
                                  or not -1.0 <= threshold <= 0.0):
        raise InputError(f"{where}: threshold: expected null or a margin in [-1, 0], got {threshold!r}")
    base = meta.get("base_collides", False)
    if not isinstance(base, bool):
        raise InputError(f"{where}: base_collides: expected true/false, got {base!r}")
    try:
        if kind == "PerLinkFastron":
            model = PerLinkFastron(robot, **_params(meta, "per_link", where))
            keys = _part_keys(parts, model.models_, where)
            for part in parts:
                _restore(model.models_[part["key"]], data, part["key"], robot, where)
            if set(keys) != set(model.models_):
                raise InputError(f"{where}: parts: expected the {len(model.models_)} links of this robot, got {len(keys)}")
        elif kind == "WorkspaceFastron":
            model = WorkspaceFastron(robot, **_params(meta, "workspace", where))
            if fmt >= 2:
                balls = meta.get("balls")
                mine = ball_fingerprint(model)
                if balls != mine:
                    raise InputError(f"{where}: balls: trained for a ball cover of "
                                     f"{balls.get('n_balls') if isinstance(balls, dict) else balls!r} balls "
                                     f"(digest {balls.get('digest') if isinstance(balls, dict) else '?'}), this robot "
                                     f"and ball_spacing give {mine['n_balls']} balls (digest {mine['digest']}); "
                                     f"{RETRAIN}")
            if "ball_order" in data:            # files written before the order existed keep the default
                order = data["ball_order"]
                if order.ndim == 1 and order.size != model.n_balls:
                    # format 1 has no ball fingerprint: a cover of another size is the first sign
                    raise InputError(f"{where}: ball_order: the model's ball cover ({order.size} balls) is not this "
                                     f"robot's ({model.n_balls} balls): trained for another robot or ball_spacing; "
                                     f"{RETRAIN}")
                if order.shape != (model.n_balls,) or order.dtype.kind not in "iu" or \
                        sorted(order.tolist()) != list(range(model.n_balls)):
                    raise InputError(f"{where}: ball_order: expected a permutation of the {model.n_balls} ball "
                                     f"indices, got {order.shape} {order.dtype} (a damaged file)")
                model.set_ball_order(order)
            keys = _part_keys(parts, model.models_, where)
            if set(keys) != set(model.models_):
                raise InputError(f"{where}: parts: expected the {len(model.models_)} ball radii of this cover, got {len(keys)}")
            for part in parts:
                _restore(model.models_[part["key"]], data, part["key"], robot, where)
        else:
            part = parts[0]
            if part.get("key") != 0 or len(parts) != 1:
                raise InputError(f"{where}: parts: a Fastron has one part with key 0")
            features = part.get("features")
            if features not in ("joint", "fk"):
                raise InputError(f"{where}: parts[0].features: expected 'joint' or 'fk', got {features!r}")
            features = FKFeatures(robot) if features == "fk" else JointFeatures(robot)
            model = Fastron(features=features, **_check_params(part.get("params"), f"{where}: parts[0].params"))
            _restore(model, data, 0, robot, where)
    except (TypeError, KeyError) as e:    # a parameter of the wrong kind or missing (the constructors' own)
        raise InputError(f"{where}: malformed parameters ({type(e).__name__}: {e})") from None
    if kind != "Fastron":
        model.base_collides_ = base
    model.threshold_ = None if threshold is None else float(threshold)
    if kind == "WorkspaceFastron":
        model._tabulate()
    ms = list(model.models_.values()) if kind != "Fastron" else [model]
    if not base and not any((m.alpha_ > 0).any() for m in ms):
        raise InputError(f"{where}: alpha: no support point with a positive weight (empty or all-free support set): "
                         "the model would never predict a collision")
    return model


def _read_npz(path, where):
    import zipfile
    import zlib

    try:
        z = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, zlib.error, MemoryError) as e:
        raise InputError(f"{where}: not a readable npz model file ({type(e).__name__}: {e})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise InputError(f"{where}: not an npz archive (a single .npy array)")
    try:
        with z:
            if "meta" not in z.files:
                raise InputError(f"{where}: meta: missing entry (not a model file)")
            raw = z["meta"]
            data = {k: z[k] for k in z.files if k != "meta"}
    except InputError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError, zlib.error, MemoryError) as e:
        raise InputError(f"{where}: an entry is unreadable ({type(e).__name__}: {e})") from None
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise InputError(f"{where}: meta: expected JSON bytes, got {raw.dtype} {raw.shape}")
    try:
        meta = json.loads(bytes(raw).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise InputError(f"{where}: meta: not valid JSON ({type(e).__name__})") from None
    if not isinstance(meta, dict):
        raise InputError(f"{where}: meta: expected a JSON object, got {type(meta).__name__}")
    return meta, data


def _check_fingerprint(meta, robot, scene, where):
    fp = meta.get("robot")
    mine = robot_fingerprint(robot)
    if not isinstance(fp, dict):
        raise InputError(f"{where}: robot: missing fingerprint of the robot the model was trained for")
    if fp.get("joint_names") != mine["joint_names"]:
        raise InputError(f"{where}: model trained for another robot: {fp.get('name')!r} with joints "
                         f"{fp.get('joint_names')}, this robot {mine['name']!r} has joints {mine['joint_names']}; "
                         f"{RETRAIN}")
    for key in ("lower", "upper"):
        theirs = fp.get(key)
        if not isinstance(theirs, list) or len(theirs) != len(mine[key]) or \
                not np.allclose(np.asarray(theirs, dtype=float), mine[key], rtol=0, atol=1e-9):
            raise InputError(f"{where}: model trained for joint limits {key} {theirs}, this robot's are {mine[key]}; "
                             f"{RETRAIN}")
    if scene is None:
        return
    sfp = meta.get("scene")
    if sfp is None:
        return                         # saved without a scene (a library call): robot checked only
    now = scene_fingerprint(scene)
    if not isinstance(sfp, dict):
        raise InputError(f"{where}: scene: malformed fingerprint {sfp!r}")
    if sfp.get("obstacle_digest") != now["obstacle_digest"]:
        theirs = sfp.get("obstacles") if isinstance(sfp.get("obstacles"), list) else []
        if theirs == now["obstacles"]:
            what = "the same obstacle names, other shapes, sizes, poses or motions"
        else:
            extra = [n for n in now["obstacles"] if n not in theirs]
            missing = [n for n in theirs if n not in now["obstacles"]]
            what = f"{len(theirs)} obstacles against this scene's {len(now['obstacles'])}" + \
                (f"; not in the model's scene: {_names(extra)}" if extra else "") + \
                (f"; missing here: {_names(missing)}" if missing else "")
        raise InputError(f"{where}: model trained for another scene: {sfp.get('name')} (scene fingerprint "
                         f"{sfp.get('obstacle_digest')}), this scene is {now['name']} (fingerprint "
                         f"{now['obstacle_digest']}): {what}; {RETRAIN}")


RETRAIN = "train a model for this robot and scene (`fastron-ompl train SCENE --out MODEL.npz`) or load this one " \
          "with the scene it was trained for"


def _names(names, most=5) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def _params(meta, key, where):
    return _check_params(meta.get(key), f"{where}: {key}")


def _check_params(params, where):
    """Hyperparameters from a file: a mapping of finite numbers within the scene loader's bounds."""
    from .validation import check_setting

    if not isinstance(params, dict):
        raise InputError(f"{where}: expected a mapping of parameters, got {type(params).__name__}")
    for k, v in params.items():
        check_setting(k, v, f"{where}.{k}", InputError)
    return params


def _part_keys(parts, models, where):
    keys = []
    for j, part in enumerate(parts):
        k = part.get("key")
        if isinstance(k, bool) or not isinstance(k, int) or k not in models:
            raise InputError(f"{where}: parts[{j}].key: expected one of {sorted(models)}, got {k!r}")
        if k in keys:
            raise InputError(f"{where}: parts[{j}].key: duplicate part {k}")
        keys.append(k)
    return keys


def _entry(data, name, where):
    if name not in data:
        raise InputError(f"{where}: {name}: missing entry")
    a = data[name]
    if a.dtype.kind not in "biuf":
        raise InputError(f"{where}: {name}: expected numbers, got {a.dtype}")
    return a


def _restore(m, data, key, robot, where="model file"):
    Q = _entry(data, f"support_{key}", where)
    if Q.ndim != 2 or Q.shape[1] != robot.nq:
        raise InputError(f"{where}: support_{key}: support configurations have shape {Q.shape}, robot has {robot.nq} joints")
    if not np.all(np.isfinite(Q)):
        raise InputError(f"{where}: support_{key}: non-finite support configuration")
    Q = Q.astype(float)
    n = len(Q)
    alpha = _entry(data, f"alpha_{key}", where)
    labels = _entry(data, f"labels_{key}", where)
    if alpha.shape != (n,):
        raise InputError(f"{where}: alpha_{key}: expected {n} weights (one per support point), got shape {alpha.shape}")
    if not np.all(np.isfinite(alpha)):
        raise InputError(f"{where}: alpha_{key}: non-finite weight")
    if labels.shape != (n,) or not np.all((labels == 1) | (labels == -1)):
        raise InputError(f"{where}: labels_{key}: expected {n} labels +1/-1")
    m.support_ = Q
    if f"features_{key}" in data:
        X = _entry(data, f"features_{key}", where)
        if X.ndim != 2 or len(X) != n or X.shape[1] != 3 or not np.all(np.isfinite(X)):
            raise InputError(f"{where}: features_{key}: expected {n} finite ball centres (n, 3), got shape {X.shape}")
        m.support_features_ = X.astype(float)
    elif isinstance(m.features, type(None)) or getattr(m.features, "name", None) == "workspace":
        raise InputError(f"{where}: features_{key}: missing entry")
    else:
        m.support_features_ = m._phi(Q) if len(Q) else np.zeros((0, m.features.dim))
    m.alpha_ = alpha.astype(float)
    m.support_labels_ = labels.astype(np.int8)
    m.n_updates_ = 0
    m._memory = (np.zeros((0, robot.nq)), np.zeros((0, m.support_features_.shape[1])), np.zeros(0))
    m._set_query_arrays()
    return m
