"""``fastron-ompl track SCENE``: simulated sensor + one UKF per moving obstacle (vs a CV-KF baseline).

Prints, per obstacle and filter: RMSE of the f_P-rate estimates, RMSE of horizon predictions,
average NIS (and NEES where the true model state is known) with their 95 % chi-square bands, and
the outliers injected / rejected. ``--png`` draws true vs estimated trajectories with 2-sigma
ellipses and the final horizon prediction (the report's Figure 3).
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.errors import InputError, SceneError
from fastron_ompl.tracking.ukf import chi2_band, score_run
from fastron_ompl.world.scene import load_scene, read_yaml, resolve_scene, scene_from_dict
from fastron_ompl.world.sensor import SimulatedSensor, sensor_rng


def add_arguments(p) -> None:
    p.add_argument("scene", help="scene YAML file with moving obstacles")
    p.add_argument("--seconds", type=float, default=20.0, help="simulated duration (s)")
    p.add_argument("--seed", type=int, default=None,
                   help="override the scene seed (obstacle random walks and sensor noise)")
    p.add_argument("--f-p", dest="f_p", type=float, default=None, help="prediction rate f_P (Hz)")
    p.add_argument("--f-o", dest="f_o", type=float, default=None, help="observation rate f_O (Hz)")
    p.add_argument("--horizons", default="0.1,0.5,1.0", help="comma-separated prediction horizons (s)")
    p.add_argument("--warmup", type=float, default=1.0, help="seconds after a track starts before scoring")
    p.add_argument("--png", help="write a plot of true vs estimated trajectories here")


def load_scene_seeded(path, seed=None):
    """Load a scene, optionally overriding its ``seed`` (which seeds the obstacle random walks)."""
    if seed is None:
        return load_scene(path)
    path = resolve_scene(path)
    if not path.is_file():
        raise SceneError(f"{path}: scene file not found")
    data = read_yaml(path)           # the scene loader's bounded reading
    if isinstance(data, dict):
        data = dict(data, seed=int(seed))
    return scene_from_dict(data, path)


def _band_text(values: list, dim: int) -> str:
    if not values:
        return "n/a"
    lo, hi = chi2_band(dim, len(values))
    avg = float(np.mean(values))
    # below the band: the filter's covariance is larger than its errors (cautious); above: smaller
    # (over-confident, the dangerous side for collision probabilities)
    ok = "in" if lo <= avg <= hi else "OUT low" if avg < lo else "OUT high"
    return f"{avg:.2f} [{lo:.2f}, {hi:.2f}] {ok}"


LEGEND = """\
RMSE@f_P  error (m, 3-D position) of the estimate at every prediction tick (rate f_P)
h=Ns      error (m) of the prediction N seconds ahead, against where the obstacle really was
NIS       normalised innovation squared: each observation's surprise under the filter's predicted
          observation covariance; a consistent filter averages the observation's dimension (3, or
          4 with a heading: the band sits around it)
NEES      normalised estimation error squared: the true error under the filter's state covariance;
          a consistent filter averages the state's dimension (needs the true state)
[band]    95 % chi-square band of the average of that many independent values (the values are
          time-correlated here, so the band is indicative); "in": consistent, "OUT low": the
          covariance is larger than the errors (cautious), "OUT high": smaller (over-confident)
outliers  rejected/injected: of the outliers the simulated sensor injected (sensor.outlier), how
          many the NIS gate rejected; all rejected: every observation the gate rejected, outliers
          and genuine ones (the difference: genuine observations gated, e.g. in a sharp turn)"""


def run(args) -> int:
    horizons = tuple(float(h) for h in str(args.horizons).split(",") if h.strip())
    if not horizons or any(not np.isfinite(h) or h <= 0 for h in horizons):
        raise InputError(f"--horizons: expected positive numbers, got {args.horizons!r}")
    if not np.isfinite(args.seconds) or args.seconds <= 0:
        raise InputError(f"--seconds: expected a number > 0, got {args.seconds}")
    for flag, v in (("--f-p", args.f_p), ("--f-o", args.f_o)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise InputError(f"{flag}: expected a rate > 0 Hz, got {v}")
    scene = load_scene_seeded(args.scene, args.seed)
    if not any(o.moving for o in scene.obstacles):
        raise SceneError(f"{args.scene}: no moving obstacle to track")
    sensor = SimulatedSensor.from_scene(scene, rng=sensor_rng(scene.seed), rate=args.f_o)
    frames = sensor.frames(args.seconds)
    f_p = args.f_p if args.f_p is not None else scene.tracker.rate
    f_o = sensor.rate
    case = "f_P <= f_O: interpolate filtered estimates" if f_p <= f_o else "f_P > f_O: predict between observations"
    print(f"scene {scene.name}  seed {scene.seed}  {args.seconds:g} s  f_O {f_o:g} Hz  f_P {f_p:g} Hz ({case})")
    print(f"sensor: position noise {scene.sensor.position_noise:g} m, heading noise "
          f"{scene.sensor.heading_noise}, dropout {scene.sensor.dropout:g}, outliers {scene.sensor.outlier:g}")
    scores = {m: score_run(scene, frames, method=m, horizons=horizons, warmup=args.warmup,
                           rate=args.f_p, obs_rate=args.f_o) for m in ("ukf", "cv")}
    hdr = "  ".join(f"{'h=' + format(h, 'g') + 's':>8}" for h in horizons)
    print(f"\n{'obstacle':<14}{'filter':<7}{'RMSE@f_P':>9}  {hdr}  {'NIS avg [95% band]':<28}"
          f"{'NEES avg [95% band]':<28}outliers rejected/injected, all rejected")
    for name in scores["ukf"]:
        for m in ("ukf", "cv"):
            s = scores[m][name]
            hs = "  ".join(f"{s.horizon_rmse(h):8.4f}" for h in horizons)
            nis = _band_text(list(s.nis.values()), s.dim_z)
            nees = _band_text(list(s.nees.values()), s.dim_x) if s.nees else "n/a (no true state)"
            print(f"{name:<14}{m:<7}{s.tick_rmse:9.4f}  {hs}  {nis:<28}{nees:<28}"
                  f"{s.rejected_outliers}/{s.outliers}, {s.rejected}")
        tr = scores["ukf"][name].track
        if tr.restarts:
            print(f"  {name}: UKF track restarted at t = {', '.join(f'{t:.2f}' for t in tr.restarts)}")
    print("\n" + LEGEND)
    if args.png:
        from fastron_ompl.viz.tracks import plot_tracks

        plot_tracks(scene, frames, scores, args.png, horizon=max(horizons))
        print(f"wrote {args.png}")
    return 0
