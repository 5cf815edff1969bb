"""Calibration scores of collision probabilities against reference frequencies (issue 6, issue 17).

``p``: predicted probabilities (N,); ``f``: reference collision frequencies (N,) in [0, 1] (0/1
labels, or a Monte-Carlo oracle's ``p_hat``). Equal-width bins of ``p``:

    ECE   = sum_b (n_b / N) |mean_b p - mean_b f|
    Brier = mean((p - f)^2 + f (1 - f))

(the expected Brier score against a Bernoulli(f) outcome; ``f (1 - f)`` is its irreducible part).
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.errors import InputError


def _check(p, f):
    p, f = np.asarray(p, dtype=float).reshape(-1), np.asarray(f, dtype=float).reshape(-1)
    if p.shape != f.shape:
        raise InputError(f"f: expected {p.shape[0]} reference frequencies, got {f.shape[0]}")
    for name, v in (("p", p), ("f", f)):
        if not (np.all(np.isfinite(v)) and np.all((v >= 0) & (v <= 1))):
            raise InputError(f"{name}: expected probabilities in [0, 1]")
    return p, f


def reliability(p, f, bins: int = 10) -> list[tuple[float, float, int, float, float]]:
    """Reliability table: per equal-width bin of ``p``, ``(lo, hi, count, mean p, mean f)`` (NaN when empty)."""
    p, f = _check(p, f)
    edges = np.linspace(0, 1, bins + 1)
    b = np.clip(np.digitize(p, edges[1:-1]), 0, bins - 1)
    rows = []
    for k in range(bins):
        m = b == k
        rows.append((float(edges[k]), float(edges[k + 1]), int(m.sum()),
                     float(p[m].mean()) if m.any() else float("nan"),
                     float(f[m].mean()) if m.any() else float("nan")))
    return rows


def ece(p, f, bins: int = 10) -> float:
    """Expected calibration error over ``bins`` equal-width bins (see the module notes)."""
    rows = reliability(p, f, bins)
    n = sum(c for _, _, c, _, _ in rows)
    return float(sum(c / n * abs(mp - mf) for _, _, c, mp, mf in rows if c)) if n else float("nan")


def brier(p, f) -> float:
    """Expected Brier score against Bernoulli(f) outcomes (see the module notes)."""
    p, f = _check(p, f)
    return float(np.mean((p - f) ** 2 + f * (1 - f)))
