"""The one input check of every model entry point: a finite float batch of the right width.

Every public query or fit of a model (Fastron, its feature maps, the per-link, workspace,
probabilistic and GP models, the handles of the replanning loop) passes its input through
:func:`as_batch` -- through :meth:`fastron_ompl.robot.Robot.check_q` when the width is a robot's
joint count -- before any compiled call, so the compiled kernels only ever see 2-D, C-contiguous
float64 arrays whose column count is the one they index.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = ["as_batch", "check_width"]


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


def check_width(X, ncols: int, name: str = "X") -> np.ndarray:
    """Feature rows passed in directly (``X=`` of the models): the same check as :func:`as_batch`."""
    return as_batch(X, ncols, name, what="features", item="feature")
