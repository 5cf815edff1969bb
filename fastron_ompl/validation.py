"""The one input check of every model entry point: a finite float batch of the right width.

Every public query or fit of a model (Fastron, its feature maps, the per-link, workspace,
probabilistic and GP models, the handles of the replanning loop) passes its input through
:func:`as_batch` -- through :meth:`fastron_ompl.geometry.robot.Robot.check_q` when the width is a robot's
joint count -- before any compiled call, so the compiled kernels only ever see 2-D, C-contiguous
float64 arrays whose column count is the one they index.
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.errors import InputError

__all__ = ["as_batch", "check_width"]

LABEL_SOURCES = ("auto", "coal", "exact-balls")   # where a model's training labels come from


def as_batch(Q, ncols: int | None, name: str = "Q", what: str = "values", rows: str = "rows",
             item: str = "value") -> np.ndarray:
    """``Q`` as a (N, ncols) finite float64 C-contiguous array; one row (ncols,) is promoted.

    ``ncols=None``: any width (2-D input required, 1-D promoted). Scalars, 3-D and deeper arrays,
    strings, ragged lists, complex or object values, a wrong width and NaN / inf raise
    :class:`InputError` naming ``name`` (messages: "``name``: expected ``rows`` with ``ncols``
    ``what``, got ...", "``name``[i]: non-finite ``item``").
    """
    if type(Q) is np.ndarray and Q.dtype == np.float64 and Q.ndim == 2 and (ncols is None or Q.shape[1] == ncols):
        # the planners' hot path: one check, no copy
        if not np.isfinite(Q).all():
            _raise_nonfinite(Q, name, item)
        return Q if Q.flags.c_contiguous else np.ascontiguousarray(Q)
    want = f"{rows} with {ncols} {what}" if ncols is not None else f"{rows} of {what}"
    if isinstance(Q, (str, bytes)):
        raise InputError(f"{name}: expected {want}, got a string")
    try:
        A = np.asarray(Q)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected {want}, got a ragged or non-numeric {type(Q).__name__}") from None
    if A.dtype == object or A.dtype.kind not in "biuf":
        raise InputError(f"{name}: expected {want}, got {A.dtype} values")
    if A.dtype.kind == "b":
        raise InputError(f"{name}: expected {want}, got booleans")
    A = np.ascontiguousarray(A, dtype=np.float64)
    if A.ndim == 1 and (ncols is None or A.size == ncols) and A.size > 0:
        A = A[None, :]
    if A.ndim != 2 or (ncols is not None and A.shape[1] != ncols):
        raise InputError(f"{name}: expected {want} (shape (N, {ncols if ncols is not None else 'D'}) or one row), "
                         f"got shape {A.shape}")
    if not np.isfinite(A).all():
        _raise_nonfinite(A, name, item)
    return A


def _raise_nonfinite(A, name, item="value"):
    row = int(np.flatnonzero(~np.isfinite(A).all(axis=1))[0])
    raise InputError(f"{name}[{row}]: non-finite {item}")


def check_balls(P, radii) -> tuple[np.ndarray, np.ndarray]:
    """Ball centres ``P`` (N, K, 3) and radii (K,) > 0, all finite: the ball-label question of the
    ground-truth and exact ball checkers."""
    P = np.asarray(P, dtype=float)
    radii = np.asarray(radii, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3:
        raise InputError(f"P: expected ball centres of shape (N, K, 3), got {P.shape}")
    if radii.shape != (P.shape[1],) or not np.all(radii > 0):
        raise InputError(f"radii: expected {P.shape[1]} radii > 0, got shape {radii.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(radii))):
        raise InputError("P: non-finite ball centre or radius")
    return P, radii


def check_width(X, ncols: int | None, name: str = "X") -> np.ndarray:
    """Feature rows passed in directly (``X=`` of the models): the same check as :func:`as_batch`."""
    return as_batch(X, ncols, name, what="features", item="feature")


# ---------------------------------------------------------------------- physical bounds of settings
#
# name -> (low, high, kind): kind 'int' (an integer), 'num' (a finite number), 'open' (a number > low).
# One table for the scene loader (model / sensor / tracker sections, SceneError) and the model files
# (the same hyperparameters, InputError). The ranges are generous around every shipped scene; a
# value outside them cannot give a usable model or a run that ends in reasonable time.
SETTING_BOUNDS = {
    # model (fastron_ompl.world.scene.ModelSettings, Fastron / PerLinkFastron / WorkspaceFastron params)
    "gamma": (1e-4, 1e5, "num"),               # kernel width (joint units^-2, or 1/m^2)
    "beta": (1.0, 1e6, "num"),                 # conditional bias: the collision target
    "max_updates": (1, 10_000_000, "int"),
    "max_support_points": (1, 1_000_000, "int"),
    "conflict_kernel": (0.0, 1.0, "open"),
    "memory": (0, 100_000_000, "int"),
    "n_initial": (1, 2_000_000, "int"),
    "allowance": (0, 2_000_000, "int"),
    "rounds": (0, 10_000, "int"),
    "sigma": (0.0, 10.0, "open"),              # normalised joint units
    "exploration": (0.0, 1.0, "num"),
    "ball_spacing": (1e-3, 1.0, "num"),        # m
    "grid_spacing": (5e-3, 1.0, "num"),        # m
    "label_margin": (0.0, 1.0, "num"),         # m
    "recall": (0.0, 1.0, "num"),
    "n_calibration": (0, 2_000_000, "int"),
    "posterior_samples": (10, 1_000_000, "int"),
    "max_points": (1, 10_000_000, "int"),
    "random_state": (0, 2**32 - 1, "int"),
    "chunk": (1, 10_000_000, "int"),
    "cache_mb": (0.0, 1e6, "num"),
    # sensor (fastron_ompl.world.scene.SensorSettings)
    "sensor.rate": (1e-3, 1e4, "num"),         # Hz
    "sensor.position_noise": (0.0, 10.0, "num"),   # m
    "sensor.heading_noise": (0.0, 10.0, "num"),    # rad
    "sensor.dropout": (0.0, 1.0, "num"),
    "sensor.outlier": (0.0, 1.0, "num"),
    "sensor.outlier_scale": (0.0, 1e3, "num"),     # m
    # tracker (fastron_ompl.world.scene.TrackerSettings)
    "tracker.rate": (1e-3, 1e4, "num"),        # Hz
    "tracker.time_constant": (1e-3, 1e3, "num"),   # s
    "tracker.speed_noise": (0.0, 1e3, "num"),
    "tracker.heading_noise": (0.0, 1e3, "num"),
    "tracker.altitude_noise": (0.0, 1e3, "num"),
    "tracker.gate": (0.5, 1.0, "open_high"),   # a chi-square quantile < 1
    "tracker.max_rejections": (1, 10_000, "int"),
    "tracker.init_window": (1e-3, 100.0, "num"),   # s
    "tracker.cv_accel_noise": (1e-6, 1e3, "num"),  # m/s^2
}


def describe_bounds(name: str) -> str:
    lo, hi, kind = SETTING_BOUNDS[name]
    if kind == "int":
        return f"an integer >= {lo} and <= {hi}"
    if kind == "open":
        return f"a number in ({lo:g}, {hi:g}]"
    if kind == "open_high":
        return f"a number in [{lo:g}, {hi:g})"
    return f"a number in [{lo:g}, {hi:g}]"


def check_setting(name: str, value, where: str, error=InputError):
    """``value`` of setting ``name`` (a key of :data:`SETTING_BOUNDS`; other names must be plain
    strings, booleans or null) inside its physical range, else ``error`` naming ``where``."""
    b = SETTING_BOUNDS.get(name)
    if b is None:
        if value is not None and not isinstance(value, (str, bool)):
            raise error(f"{where}: expected a string, true/false or null, got {value!r}")
        return value
    lo, hi, kind = b
    if value is None:
        return value                       # optional settings (None: taken from elsewhere)
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    if ok and kind == "int":
        ok = float(value).is_integer() if isinstance(value, (float, np.floating)) and np.isfinite(value) else \
            isinstance(value, (int, np.integer))
    if ok:
        v = float(value)
        ok = np.isfinite(v) and (lo < v if kind == "open" else lo <= v) and (v < hi if kind == "open_high" else v <= hi)
    if not ok:
        raise error(f"{where}: expected {describe_bounds(name)}, got {value!r}")
    return value
