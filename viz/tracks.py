"""Obstacle tracks for the views: a simulated tracking run as the viewer's tracks, and the report's
Figure 3 (true vs estimated trajectories with 2-sigma ellipses and the horizon prediction)."""
from __future__ import annotations

import numpy as np

from fastron_ompl.tracking.ukf import SceneTracker
from fastron_ompl.viz.meshcat_view import TrackData
from fastron_ompl.world.sensor import SimulatedSensor


def scene_tracks(scene, track_time: float, horizon: float):
    """Simulated observations, UKF estimates and the predicted horizon of the moving obstacles."""
    if not any(o.moving for o in scene.obstacles) or track_time <= 0:
        return []
    sensor = SimulatedSensor.from_scene(scene)
    frames = sensor.frames(track_time)
    tracker = SceneTracker(scene).run(frames)
    hz = tracker.predict_horizon(horizon) if horizon > 0 else {}
    return [TrackData.from_tracker(name, tr, hz.get(name), [f.observations.get(name) for f in frames])
            for name, tr in tracker.tracks.items()]


def _ellipse(ax, mean, cov, color, n_sigma=2.0, **kw):
    from matplotlib.patches import Ellipse

    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 0, None)
    ang = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    ax.add_patch(Ellipse(mean, 2 * n_sigma * np.sqrt(vals[1]), 2 * n_sigma * np.sqrt(vals[0]), angle=ang,
                         fill=False, color=color, **kw))


def plot_tracks(scene, frames, scores, path, horizon=1.0, ellipse_every=1.0) -> None:
    """True vs estimated (UKF, CV-KF) trajectories with 2-sigma ellipses; final horizon prediction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 7))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    t_end = frames[-1].t
    tt = np.linspace(0, t_end, max(2, int(t_end * 50)))
    for i, name in enumerate(scores["ukf"]):
        c = colors[i % len(colors)]
        o = next(o for o in scene.obstacles if o.name == name)
        true = np.array([o.pose(t)[:3, 3] for t in tt])
        ax.plot(true[:, 0], true[:, 1], color=c, lw=2, alpha=0.35, label=f"{name}: true")
        obs = np.array([ob.position for f in frames if (ob := f.observations.get(name)) is not None])
        if len(obs):
            ax.plot(obs[:, 0], obs[:, 1], ".", color="k", ms=2, alpha=0.5)
        for m, ls in (("ukf", "-"), ("cv", ":")):
            tr = scores[m][name].track
            if not tr.times:
                continue
            ts = np.arange(tr.times[0], tr.t, 1.0 / tr.config.rate)
            est = np.array([tr.estimate(t)[0] for t in ts])
            if len(est):
                ax.plot(est[:, 0], est[:, 1], ls, color=c, lw=1, label=f"{name}: {m.upper()} estimate")
            if m == "ukf":
                for t in np.arange(tr.times[0], tr.t, ellipse_every):
                    mu, C = tr.estimate(t)
                    _ellipse(ax, mu[:2], C[:2, :2], c, lw=0.8)
                hz = tr.predict_horizon(horizon)
                ax.plot(hz.means[:, 0], hz.means[:, 1], "--", color=c, lw=1.2)
                for mu, C in zip(hz.means[::max(1, len(hz.means) // 5)], hz.covs[::max(1, len(hz.means) // 5)]):
                    _ellipse(ax, mu[:2], C[:2, :2], "r", lw=0.8)
        rej = np.array([r.observation[:2] for r in scores["ukf"][name].track.rejected])
        if len(rej):
            ax.plot(rej[:, 0], rej[:, 1], "x", color="r", ms=6, label=f"{name}: rejected (NIS gate)")
    for o in scene.obstacles:
        if not o.moving:
            ax.plot(*o.pose0[:2, 3], "s", color="gray")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{scene.name}: true vs estimated obstacle tracks (2-sigma ellipses), "
                 f"red: {horizon:g} s horizon prediction", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
