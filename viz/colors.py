"""Colours shared by the 3-D view, the HTML legend and the 2-D figure.

Collision probability uses one diverging scale (matplotlib ``RdYlGn_r``) whose centre is the safety
threshold ``p_max`` (``TwoSlopeNorm``): ``[0, p_max]`` fills the green half of the bar and
``[p_max, 1]`` the red half, so a threshold of 0.05 is as visible as one of 0.5 and every state the
planner accepts is green-to-yellow, every state it rejects orange-to-red.

The robot is drawn violet, a hue the probability scale, the obstacles and meshcat's background do
not use, so a screenshot can be searched for the robot's colour (the browser test does).
"""
from __future__ import annotations

import numpy as np

ROBOT_RGBA = (0.55, 0.25, 0.85, 1.0)          # violet
ROBOT_HUE = 275.0                              # degrees; what the browser test looks for
OBSTACLE_RGBA = (0.45, 0.47, 0.50, 1.0)        # static obstacles: slate grey
MOVING_RGBA = (0.10, 0.70, 0.80, 1.0)          # moving obstacles: teal
OBSERVATION_RGB = (0.95, 0.95, 0.95)           # sensor observations: white dots
ESTIMATE_RGB = (1.00, 0.80, 0.10)              # filtered estimates: gold
PREDICTION_RGBA = (0.80, 0.92, 1.00, 0.25)     # 2-sigma ellipsoids: translucent pale blue
CMAP = "RdYlGn_r"


def check_p_max(p_max: float) -> float:
    p = float(p_max)
    if not (0.0 < p < 1.0):
        from fastron_ompl.errors import InputError

        raise InputError(f"p_max: expected a probability in (0, 1), got {p_max!r}")
    return p


def norm(p_max: float):
    """``TwoSlopeNorm(vmin=0, vcenter=p_max, vmax=1)``: p_max sits in the middle of the scale."""
    from matplotlib.colors import TwoSlopeNorm

    return TwoSlopeNorm(vmin=0.0, vcenter=check_p_max(p_max), vmax=1.0)


def cmap():
    import matplotlib

    return matplotlib.colormaps[CMAP]


def probability_rgb(p, p_max: float) -> np.ndarray:
    """RGB in [0, 1], shape (N, 3), for collision probabilities ``p`` (N,) against ``p_max``."""
    p = np.clip(np.asarray(p, dtype=float).reshape(-1), 0.0, 1.0)
    return np.asarray(cmap()(norm(p_max)(p)))[:, :3]


def to_hex_int(rgb) -> int:
    r, g, b = (int(round(255 * float(np.clip(c, 0, 1)))) for c in rgb[:3])
    return (r << 16) | (g << 8) | b


def to_css(rgb) -> str:
    return f"#{to_hex_int(rgb):06x}"


def colorbar_stops(p_max: float, n: int = 11) -> list[tuple[float, str]]:
    """CSS gradient stops ``(fraction along the bar, colour)``: linear in the normalised scale."""
    out = []
    for f in np.linspace(0.0, 1.0, n):
        p = norm(p_max).inverse(f) if f > 0 else 0.0
        out.append((float(f), to_css(probability_rgb([p], p_max)[0])))
    return out


def bar_position(p, p_max: float) -> float:
    """Where probability ``p`` sits on the bar, in [0, 1] (0.5 is p_max)."""
    return float(norm(p_max)(float(p)))
