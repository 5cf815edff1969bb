"""2-D C-space figure (matplotlib) for planar scenes: probability field, decision boundary, support
points (old and IK-shifted), ground-truth C-obstacles and the path coloured by P(collision).

For robots with more than two joints the figure is a slice: joints ``joints`` vary over their
limits, the others are held at ``q_fixed`` (default: the path's first state); support points are
then projected onto the slice plane (the title says so).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.viz import colors
from fastron_ompl.viz.meshcat_view import densify


def _support(model):
    """``(configurations (N, nq), labels (N,) +1/-1)`` of a Fastron or per-link model (or None)."""
    if model is None:
        return None
    if hasattr(model, "models_"):
        parts = list(model.models_.values())
    else:
        parts = [model]
    S, y = [], []
    for m in parts:
        if not hasattr(m, "support_"):
            continue
        S.append(np.asarray(m.support_, dtype=float))
        lab = getattr(m, "support_labels_", None)
        y.append(np.asarray(lab if lab is not None else np.sign(m.alpha_), dtype=float))
    if not S:
        return None
    return np.vstack(S), np.concatenate(y)


def plot_cspace(robot, model=None, path=None, p_max: float = 0.05, checker=None, joints=(0, 1), q_fixed=None,
                shifted=None, probabilities=None, resolution: int = 140, ax=None, title: str | None = None,
                prob_label: str = "P(collision)"):
    """Draw the C-space figure on ``ax`` (created if None); returns the matplotlib ``Figure``.

    ``shifted``: ``(old (N, nq), new (N, nq))`` support configurations before and after an IK
    shift (drawn as arrows). ``probabilities``: P(collision) per densified path state (else taken
    from ``model``). ``checker``: a ground-truth checker (``collides(Q)``), drawn as a dashed contour.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    p_max = colors.check_p_max(p_max)
    i, j = (int(joints[0]), int(joints[1]))
    if robot.nq < 2 or not (0 <= i < robot.nq and 0 <= j < robot.nq and i != j):
        raise InputError(f"joints: expected two different joint indices of a robot with >= 2 joints, got {joints}")
    if path is not None:
        path = robot.check_q(path, "path")
    if q_fixed is None:
        q_fixed = path[0] if path is not None else 0.5 * (robot.lower + robot.upper)
    q_fixed = robot.check_q(q_fixed, "q_fixed")[0]
    a = np.linspace(robot.lower[i], robot.upper[i], resolution)
    b = np.linspace(robot.lower[j], robot.upper[j], resolution)
    A, B = np.meshgrid(a, b)
    Qg = np.tile(q_fixed, (A.size, 1))
    Qg[:, i], Qg[:, j] = A.ravel(), B.ravel()

    if ax is None:
        fig, ax = plt.subplots(figsize=(7.2, 6.0), dpi=110)
    else:
        fig = ax.figure
    extent = (a[0], a[-1], b[0], b[-1])
    legend = []
    cm, nm = colors.cmap(), colors.norm(p_max)
    if model is not None:
        P = np.clip(np.asarray(model.collision_probability(Qg), dtype=float), 0, 1).reshape(A.shape)
        im = ax.imshow(P, origin="lower", extent=extent, aspect="auto", cmap=cm, norm=nm, alpha=0.55,
                       interpolation="nearest")
        cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
        ticks = sorted({0.0, p_max / 2, p_max, 0.25, 0.5, 1.0})
        cb.set_ticks(ticks)
        cb.set_ticklabels([f"p_max={t:g}" if abs(t - p_max) < 1e-12 else f"{t:g}" for t in ticks])
        cb.ax.axhline(p_max, color="k", lw=2.5)
        cb.set_label(prob_label)
        F = np.asarray(model.decision_function(Qg), dtype=float)
        F = np.nan_to_num(F, posinf=1e6, neginf=-1e6).reshape(A.shape)
        if F.min() < 0 < F.max():
            ax.contour(A, B, F, levels=[0.0], colors="k", linewidths=1.6)
            legend.append(Line2D([], [], color="k", lw=1.6, label="model decision boundary F = 0"))
        sup = _support(model)
        if sup is not None:
            S, y = sup
            ok = (S.shape[1] == robot.nq)
            if ok:
                col = y > 0
                ax.scatter(S[col, i], S[col, j], s=9, marker="x", c="#b2182b", linewidths=0.8, zorder=3)
                ax.scatter(S[~col, i], S[~col, j], s=9, marker="o", facecolors="none", edgecolors="#2166ac",
                           linewidths=0.7, zorder=3)
                legend.append(Line2D([], [], ls="", marker="x", color="#b2182b", label=f"support, collision ({col.sum()})"))
                legend.append(Line2D([], [], ls="", marker="o", mfc="none", color="#2166ac",
                                     label=f"support, free ({(~col).sum()})"))
    if checker is not None:
        G = np.asarray(checker.collides(Qg), dtype=float).reshape(A.shape)
        if 0 < G.mean() < 1:
            ax.contour(A, B, G, levels=[0.5], colors="#444444", linewidths=1.0, linestyles="--")
            legend.append(Line2D([], [], color="#444444", lw=1.0, ls="--", label="true C-obstacle boundary"))
    if shifted is not None:
        old, new = (np.atleast_2d(np.asarray(x, dtype=float)) for x in shifted)
        if old.shape != new.shape:
            raise InputError(f"shifted: old and new support configurations differ in shape: {old.shape} vs {new.shape}")
        ax.quiver(old[:, i], old[:, j], new[:, i] - old[:, i], new[:, j] - old[:, j], angles="xy",
                  scale_units="xy", scale=1.0, width=0.003, color="#6a3d9a", zorder=4)
        ax.scatter(new[:, i], new[:, j], s=14, marker="D", facecolors="none", edgecolors="#6a3d9a", zorder=4)
        legend.append(Line2D([], [], ls="", marker="D", mfc="none", color="#6a3d9a",
                             label=f"IK-shifted support ({len(new)})"))
    if path is not None:
        Qd, _ = densify(path, max_step=0.02)
        if probabilities is None and model is not None:
            probabilities = np.clip(np.asarray(model.collision_probability(Qd), dtype=float), 0, 1)
        pts = Qd[:, [i, j]]
        segs = list(np.stack([pts[:-1], pts[1:]], axis=1))   # (2, 2) segments: LineCollection takes a list
        if probabilities is not None:
            pr = np.asarray(probabilities, dtype=float).reshape(-1)
            if pr.size != len(Qd):
                raise InputError(f"probabilities: expected {len(Qd)} values (path densified at 0.02), got {pr.size}")
            seg_c = colors.probability_rgb(np.maximum(pr[:-1], pr[1:]), p_max)
        else:
            seg_c = "#222222"
        ax.add_collection(LineCollection(segs, colors="white", linewidths=5.0, zorder=5))
        ax.add_collection(LineCollection(segs, colors=seg_c, linewidths=3.0, zorder=6))
        ax.plot(*path[:, [i, j]].T, ls="", marker=".", color="k", ms=5, zorder=7)
        ax.plot(*path[0, [i, j]], marker="o", ms=9, color="#1a9850", mec="k", zorder=8)
        ax.plot(*path[-1, [i, j]], marker="*", ms=14, color="#fee08b", mec="k", zorder=8)
        legend += [Line2D([], [], color="#1a9850", lw=3, label="path (colour = P(collision))"),
                   Line2D([], [], ls="", marker="o", color="#1a9850", mec="k", label="start"),
                   Line2D([], [], ls="", marker="*", ms=12, color="#fee08b", mec="k", label="goal")]
    ax.set_xlim(a[0], a[-1])
    ax.set_ylim(b[0], b[-1])
    names = robot.joint_names
    ax.set_xlabel(f"{names[i]} [rad]")
    ax.set_ylabel(f"{names[j]} [rad]")
    if title is None:
        title = f"C-space of {robot.name}"
    if robot.nq > 2:
        title += "\n(slice: other joints at the path's first state; support points projected)"
    ax.set_title(title, fontsize=11)
    if legend:
        ax.legend(handles=legend, loc="upper left", fontsize=7.5, framealpha=0.85)
    fig.tight_layout()
    return fig


def write_figure(out, *args, **kwargs) -> Path:
    """:func:`plot_cspace` saved to ``out`` (PNG/SVG/PDF by extension)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = plot_cspace(*args, **kwargs)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
