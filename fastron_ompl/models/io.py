"""Model persistence: a fitted model to a file and back, checked against what it was trained for."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError

# the model classes register their file type on import
from fastron_ompl.models import fastron, per_link, workspace  # noqa: F401
from fastron_ompl.models.base import MODEL_TYPES, RETRAIN, LearnedModel, digest, robot_fingerprint

# Format 2 (``meta["format"] == 2``): npz of plain arrays (no pickle) plus a JSON ``meta`` entry with
# the model type, per-part parameters and a *fingerprint* of what the model was trained for: the
# robot (name, joint names, limits), the ball cover of a workspace model, and the scene (name and a
# digest of its obstacles at t = 0). :func:`load_model` checks shapes and finiteness of every entry
# and compares the fingerprint with the robot (and scene) it is loaded for; a difference is an
# InputError saying what differs. Files without ``format`` (format 1, before 2026-12-17) still load:
# their robot is checked by joint count only.

MODEL_FORMAT = 2


def scene_fingerprint(scene) -> dict:
    """Scene name and a digest of its obstacles at t = 0 (names, shapes, sizes, poses)."""
    parts = []
    for o in scene.obstacles:
        dims = [np.asarray(v, dtype=float).reshape(-1) for _, v in sorted(o.dims.items())]
        parts.append(f"{o.name}:{o.shape}:{digest(*dims, o.pose0)}:{o.motion.kind}")
    return {"name": str(scene.name), "obstacles": [o.name for o in scene.obstacles],
            "moving": [o.name for o in scene.obstacles if o.moving],
            "obstacle_digest": digest(np.frombuffer("|".join(parts).encode(), dtype=np.uint8))}


def save_model(model, path, settings=None, scene=None) -> None:
    """Write a fitted model to ``path`` (npz, format 2): its :meth:`~LearnedModel.to_arrays`, its
    type and the fingerprint of what it was trained for (and of ``scene``, when given)."""
    if not isinstance(model, LearnedModel):
        raise InputError(f"model: a {type(model).__name__} is not a learned model; only "
                         f"{', '.join(sorted(MODEL_TYPES))} are saved")
    meta, arrays = model.to_arrays()
    meta = {"format": MODEL_FORMAT, "type": type(model).__name__, **model.fingerprint(), **meta}
    if scene is not None:
        meta["scene"] = scene_fingerprint(scene)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(Path(path), "wb") as fh:
        np.savez(fh, **arrays)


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
    cls = MODEL_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise InputError(f"{where}: type: expected one of {tuple(sorted(MODEL_TYPES))}, got {meta.get('type')!r}")
    if fmt >= 2:
        _check_fingerprint(meta, robot, scene, where)
    parts = meta.get("parts")
    if not isinstance(parts, list) or not parts or not all(isinstance(p, dict) for p in parts):
        raise InputError(f"{where}: parts: expected a non-empty list of part descriptions")
    threshold = meta.get("threshold")
    if threshold is not None and (isinstance(threshold, bool) or not isinstance(threshold, (int, float))
                                  or not -1.0 <= threshold <= 0.0):
        raise InputError(f"{where}: threshold: expected null or a margin in [-1, 0], got {threshold!r}")
    try:
        model = cls.from_arrays(robot, meta, data, where)
    except (TypeError, KeyError) as e:    # a parameter of the wrong kind or missing (the constructors' own)
        raise InputError(f"{where}: malformed parameters ({type(e).__name__}: {e})") from None
    model.threshold_ = None if threshold is None else float(threshold)
    if not getattr(model, "base_collides_", False) and \
            not any((m.alpha_ > 0).any() for m in model.fastron_parts().values()):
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


def _names(names, most=5) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


