"""Batched forward kinematics, compiled: joint frames of a 1-DOF-joint tree and points fixed on links.

The loops are shared by every compiled check that starts from configurations (the robot's own FK,
the exact ball checker, the workspace model, the tracked distance field), so each fuses FK with its
test in one call. Without fastmath: a non-finite joint value must stay visible to the callers' checks.
"""
from __future__ import annotations

import numpy as np

try:
    import numba as _nb
except ImportError:  # pragma: no cover - numba is a declared dependency
    _nb = None  # type: ignore[assignment]  # the pure-Python fallback, never taken in an install


def joint_transforms(Q, parents, revolute, axes, M_R, M_t, idx_q, R, t):
    """Forward kinematics of a 1-DOF-joint tree for a batch: fills R (N, J, 3, 3) and t (N, J, 3).

    Joint i: oMi = oMparent * M_i * exp(q a_i); Rodrigues for revolute joints, a translation along
    a_i for prismatic ones. Joint 0 is the fixed base (identity).
    """
    n = Q.shape[0]
    nj = parents.shape[0]
    B = np.empty((3, 3))
    E = np.empty((3, 3))
    for s in range(n):
        for a in range(3):
            t[s, 0, a] = 0.0
            for b in range(3):
                R[s, 0, a, b] = 1.0 if a == b else 0.0
        for i in range(1, nj):
            p = parents[i]
            q = Q[s, idx_q[i]]
            for a in range(3):
                acc = t[s, p, a]
                for b in range(3):
                    acc += R[s, p, a, b] * M_t[i, b]
                t[s, i, a] = acc
                for b in range(3):
                    v = 0.0
                    for c in range(3):
                        v += R[s, p, a, c] * M_R[i, c, b]
                    B[a, b] = v
            x, y, z = axes[i, 0], axes[i, 1], axes[i, 2]
            if revolute[i]:
                c_, s_ = np.cos(q), np.sin(q)
                C = 1.0 - c_
                E[0, 0] = c_ + x * x * C
                E[0, 1] = x * y * C - z * s_
                E[0, 2] = x * z * C + y * s_
                E[1, 0] = y * x * C + z * s_
                E[1, 1] = c_ + y * y * C
                E[1, 2] = y * z * C - x * s_
                E[2, 0] = z * x * C - y * s_
                E[2, 1] = z * y * C + x * s_
                E[2, 2] = c_ + z * z * C
                for a in range(3):
                    for b in range(3):
                        R[s, i, a, b] = B[a, 0] * E[0, b] + B[a, 1] * E[1, b] + B[a, 2] * E[2, b]
            else:
                for a in range(3):
                    t[s, i, a] += (B[a, 0] * x + B[a, 1] * y + B[a, 2] * z) * q
                    for b in range(3):
                        R[s, i, a, b] = B[a, b]
    return R, t


def link_points(R, t, joints, offsets, out):
    """out[s, k] = R[s, joints[k]] @ offsets[k] + t[s, joints[k]]  (world positions of link points)."""
    for s in range(R.shape[0]):
        for k in range(joints.shape[0]):
            j = joints[k]
            for a in range(3):
                out[s, k, a] = (t[s, j, a] + R[s, j, a, 0] * offsets[k, 0] + R[s, j, a, 1] * offsets[k, 1]
                                + R[s, j, a, 2] * offsets[k, 2])
    return out


def _row_finite(Q, s):
    """Every value of row ``s`` finite (compiled without fastmath, which would assume it)."""
    for a in range(Q.shape[1]):
        if not np.isfinite(Q[s, a]):
            return False
    return True



if _nb is not None:
    joint_transforms = _nb.njit(fastmath=False, cache=True, nogil=True)(joint_transforms)
    link_points = _nb.njit(cache=True, nogil=True)(link_points)
    _row_finite = _nb.njit(fastmath=False, cache=True, nogil=True)(_row_finite)
    COMPILED = True
else:  # pragma: no cover
    COMPILED = False
