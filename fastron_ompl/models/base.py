"""The one model protocol: what the OMPL adapters ask of any collision model, and what training,
persistence and the dynamic update ask of a learned one.

- :class:`CollisionModel` (a ``typing.Protocol``): ``collision_probability(Q) -> (N,)`` in [0, 1].
  Everything the adapters check against answers it: the learned models, their probabilistic
  forms, the exact ball checker, the tracked distance field, coal through ``GroundTruthModel``.
- :class:`LearnedModel` (a base class): the classifiers trained by active learning --
  :class:`~fastron_ompl.models.fastron.Fastron` and its per-link and workspace compositions.
  Each is built from :class:`~fastron_ompl.models.fastron.Fastron` parts and says itself how it is
  labelled (``labels_from_checker``), where its support points are (``support_configurations``),
  what it was trained for (``fingerprint``) and how it is written (``to_arrays`` /
  ``from_arrays``), so callers never branch on the model's type.
"""
from __future__ import annotations

import hashlib
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.validation import check_setting

MODEL_TYPES: dict[str, type] = {}   # a model file's "type" -> its class (filled by subclassing)


@runtime_checkable
class CollisionModel(Protocol):
    """What the OMPL adapters need from a collision model. A model may also offer
    ``exceeds(Q, p_max) -> (N,) bool`` (P(collision) > p_max): the validity decision alone, which it
    can reach with early exits; the adapters use it when present."""

    def collision_probability(self, Q) -> np.ndarray:  # (N, nq) -> (N,) in [0, 1]
        ...


class LearnedModel:
    """Base of the learned classifiers. Subclasses implement ``collides``, ``fit``/``update``,
    :meth:`fastron_parts`, :meth:`labels_from_checker`, :meth:`support_configurations` and
    :meth:`from_arrays`; the answers and the arrays a model is saved as follow from them."""

    threshold_: float | None = None      # operating point on the margin (None: F > 0)
    # set by training.train_model: the ground-truth labels used, and where they came from
    n_labels_: int
    label_source_: str
    # whether a part's support features are stored (not a function of the configuration alone)
    stores_features: ClassVar[bool] = False

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        MODEL_TYPES[cls.__name__] = cls

    # ------------------------------------------------------------------ answers
    def predict(self, Q) -> np.ndarray:
        """Labels (N,) int8: +1 collision, -1 free."""
        return np.where(self.collides(Q), 1, -1).astype(np.int8)

    def predict_proba(self, Q) -> np.ndarray:
        """(N, 2) [P(free), P(collision)]; a deterministic model answers 0 or 1."""
        p = self.collision_probability(Q)
        return np.stack([1.0 - p, p], axis=1)

    def collision_probability(self, Q) -> np.ndarray:
        """The OMPL adapters' protocol: P(collision) per configuration."""
        return self.collides(Q).astype(float)

    def collides(self, Q) -> np.ndarray:  # pragma: no cover - every subclass has its own
        raise NotImplementedError

    # ------------------------------------------------------------------ the protocol
    def fastron_parts(self) -> dict:
        """``key -> Fastron``: the kernel perceptrons the model is made of (itself for a Fastron)."""
        raise NotImplementedError  # pragma: no cover

    def labels_from_checker(self, checker, Q) -> np.ndarray:
        """Labels of ``Q`` in the form the model trains on, from a ground-truth checker."""
        raise NotImplementedError  # pragma: no cover

    def cspace_parts(self) -> list:
        """The parts the dynamic update shifts in configuration space, as ``(key, fastron, primitive
        indices or None)``: one per link model of a per-link model, else ``(None, model, None)``."""
        return [(None, self, None)]

    def support_configurations(self) -> np.ndarray:
        """Every part's support configurations, stacked (M, nq)."""
        return np.vstack([m.support_ for m in self.fastron_parts().values()])

    @property
    def n_support_(self) -> int:
        """Support points, summed over parts."""
        return int(sum(len(m.alpha_) for m in self.fastron_parts().values()))

    def fingerprint(self) -> dict:
        """What the model was trained for, as saved with it: the robot (and, for a workspace model,
        its ball cover); :func:`fastron_ompl.models.io.load_model` compares it on loading."""
        robot = self.fingerprint_robot()
        return {} if robot is None else {"robot": robot_fingerprint(robot)}

    def fingerprint_robot(self):
        return getattr(self, "robot", None)

    def to_arrays(self) -> tuple[dict, dict]:
        """``(meta, arrays)``: JSON-able description and plain arrays (no pickle) of a fitted model."""
        meta: dict = {"parts": []}
        arrays: dict = {}
        for key, m in self.fastron_parts().items():
            m._check_fitted()
            arrays[f"support_{key}"] = m.support_
            if self.stores_features:
                arrays[f"features_{key}"] = m.support_features_
            arrays[f"alpha_{key}"] = m.alpha_
            arrays[f"labels_{key}"] = m.support_labels_
            meta["parts"].append({"key": int(key), "params": m.get_params(),
                                  "features": getattr(m.features, "name", "joint")})
        meta["threshold"] = self.threshold_
        return meta, arrays

    @classmethod
    def from_arrays(cls, robot, meta: dict, data: dict, where: str):
        """The model :meth:`to_arrays` described, for ``robot``; malformed content raises
        :class:`InputError` naming ``where`` and the field."""
        raise NotImplementedError  # pragma: no cover

    def restore_parts(self, parts: list, data: dict, robot, where: str) -> None:
        """Give every part in ``parts`` (file descriptions) its support set from ``data``; the keys
        must be exactly this model's."""
        mine = self.fastron_parts()
        keys = []
        for j, part in enumerate(parts):
            k = part.get("key")
            if isinstance(k, bool) or not isinstance(k, int) or k not in mine:
                raise InputError(f"{where}: parts[{j}].key: expected one of {sorted(mine)}, got {k!r}")
            if k in keys:
                raise InputError(f"{where}: parts[{j}].key: duplicate part {k}")
            keys.append(k)
        if set(keys) != set(mine):
            raise InputError(f"{where}: parts: expected the {len(mine)} parts of this model, got {len(keys)}")
        for k in keys:
            Q, alpha, labels, X = _support_arrays(data, k, robot.nq, where, self.stores_features)
            mine[k].set_support(Q, alpha, labels, X)


# the end of every "trained for something else" error: what to do about it
RETRAIN = "train a model for this robot and scene (`fastron-ompl train SCENE --out MODEL.npz`) or load this one " \
          "with the scene it was trained for"

def check_params(params, where: str) -> dict:
    """Hyperparameters from a file: a mapping of finite numbers within the scene loader's bounds."""
    if not isinstance(params, dict):
        raise InputError(f"{where}: expected a mapping of parameters, got {type(params).__name__}")
    for k, v in params.items():
        check_setting(k, v, f"{where}.{k}", InputError)
    return params


def restore_flag(meta: dict, key: str, where: str) -> bool:
    """A true/false entry of a model file (absent: false)."""
    value = meta.get(key, False)
    if not isinstance(value, bool):
        raise InputError(f"{where}: {key}: expected true/false, got {value!r}")
    return value


def _entry(data, name, where):
    if name not in data:
        raise InputError(f"{where}: {name}: missing entry")
    a = data[name]
    if a.dtype.kind not in "biuf":
        raise InputError(f"{where}: {name}: expected numbers, got {a.dtype}")
    return a


def _support_arrays(data, key, nq: int, where: str, with_features: bool):
    """Part ``key``'s support configurations, weights, labels (and ball centres), checked."""
    Q = _entry(data, f"support_{key}", where)
    if Q.ndim != 2 or Q.shape[1] != nq:
        raise InputError(f"{where}: support_{key}: support configurations have shape {Q.shape}, robot has {nq} joints")
    if not np.all(np.isfinite(Q)):
        raise InputError(f"{where}: support_{key}: non-finite support configuration")
    n = len(Q)
    alpha = _entry(data, f"alpha_{key}", where)
    labels = _entry(data, f"labels_{key}", where)
    if alpha.shape != (n,):
        raise InputError(f"{where}: alpha_{key}: expected {n} weights (one per support point), got shape {alpha.shape}")
    if not np.all(np.isfinite(alpha)):
        raise InputError(f"{where}: alpha_{key}: non-finite weight")
    if labels.shape != (n,) or not np.all((labels == 1) | (labels == -1)):
        raise InputError(f"{where}: labels_{key}: expected {n} labels +1/-1")
    X = None
    if with_features:
        X = _entry(data, f"features_{key}", where)
        if X.ndim != 2 or len(X) != n or X.shape[1] != 3 or not np.all(np.isfinite(X)):
            raise InputError(f"{where}: features_{key}: expected {n} finite ball centres (n, 3), got shape {X.shape}")
        X = X.astype(float)
    return Q.astype(float), alpha.astype(float), labels.astype(np.int8), X


def digest(*arrays) -> str:
    """A short hash of arrays (rounded to 1e-9), for fingerprints."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=float))
        h.update(str(a.shape).encode())
        h.update(np.round(a, 9).tobytes())
    return h.hexdigest()[:16]


def robot_fingerprint(robot) -> dict:
    return {"name": str(robot.name), "joint_names": list(robot.joint_names),
            "lower": [float(v) for v in robot.lower], "upper": [float(v) for v in robot.upper]}
