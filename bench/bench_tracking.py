"""Tracking benchmark (issue 4): UKF on the report's setpoint + G(z) model vs a constant-velocity KF.

Seeded Monte-Carlo runs of one obstacle observed by the simulated sensor:

- motions: ``manoeuvring`` (setpoint random walks in speed, heading and altitude through a
  first-order lag, eq. 16-20; the UKF's model with the true noise levels) and ``straight``
  (constant velocity; both filters keep the tuning they use for manoeuvres);
- rates: ``f_P <= f_O`` (f_O = 20 Hz, f_P = 10 Hz: filter at the observations, estimates at f_P
  interpolated) and ``f_P > f_O`` (f_O = 5 Hz, f_P = 20 Hz: predict steps between observations);
- sensor: 0.02 m position noise, 5 % dropouts, 2 % outliers (0.5 m), heading not observed.

Reports per case: position RMSE of h-ahead predictions (h = 0.1, 0.5, 1.0 s; queried every
0.25 s once a track is 1 s old; horizon steps at 1/f_P), RMSE of the f_P-rate estimates, and the
filter consistency: at each filter step the NEES (NIS) is averaged over the runs; the table gives
the time-mean of that average, the 95 % chi-square band for an average over N runs, and the share
of steps whose average lies in the band. The CV-KF's white-noise acceleration is tuned first on
separate seeds (lowest 0.5 s RMSE on manoeuvring motion) and then held fixed.

    .venv/bin/python bench/bench_tracking.py            # 100 runs per case (~5 min on 2 cores)
    .venv/bin/python bench/bench_tracking.py --runs 20  # quicker
    .venv/bin/python bench/bench_tracking.py --table bench/results/tracking.json   # the table of a results file

Writes the summary (one row per motion, rate case and filter) to ``--out`` (default
bench/results/tracking.json) and prints the BENCHMARKS.md table from it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.tracking.ukf import chi2_band, score_run  # noqa: E402
from fastron_ompl.world.scene import scene_from_dict  # noqa: E402
from fastron_ompl.world.sensor import SimulatedSensor, sensor_rng  # noqa: E402

HORIZONS = (0.1, 0.5, 1.0)
RATES = {"f_P<=f_O": (20.0, 10.0), "f_P>f_O": (5.0, 20.0)}     # case -> (f_O, f_P)
MANOEUVRE = dict(speed=0.4, time_constant=0.5, speed_noise=0.1, heading_noise=0.6, altitude_noise=0.02)
SENSOR = dict(position_noise=0.02, dropout=0.05, outlier=0.02, outlier_scale=0.5)
CV_GRID = (0.25, 0.5, 0.75, 1.0, 1.5)


def make_scene(seed: int, motion: str, f_o: float, f_p: float, cv_q: float = 0.5):
    rng = np.random.default_rng([seed, 77])
    heading = float(rng.uniform(-np.pi, np.pi))
    if motion == "manoeuvring":
        m = dict(type="setpoint", heading=heading, speed_limits=[0.0, 1.5], **MANOEUVRE)
    else:
        v = MANOEUVRE["speed"]
        m = dict(type="linear", velocity=[v * np.cos(heading), v * np.sin(heading), 0.0])
    data = {"seed": seed, "robot": {"urdf": "planar_2dof.urdf"},
            "obstacles": [{"name": "obstacle", "shape": "sphere", "radius": 0.1,
                           "position": [0.0, 0.0, 0.5], "motion": m}],
            "problem": {"start": [0.0, 0.0], "goal": [1.0, 1.0]},
            "sensor": dict(rate=f_o, **SENSOR),
            # the tracker is tuned for manoeuvres whatever the motion (it is not told it is straight)
            "tracker": {"rate": f_p, "time_constant": MANOEUVRE["time_constant"],
                        "speed_noise": MANOEUVRE["speed_noise"], "heading_noise": MANOEUVRE["heading_noise"],
                        "altitude_noise": MANOEUVRE["altitude_noise"], "cv_accel_noise": cv_q}}
    return scene_from_dict(data, ROOT / "scenes" / "bench_tracking.yaml")


def one_run(job):
    seed, motion, case, seconds, cv_q, methods = job
    f_o, f_p = RATES[case]
    scene = make_scene(seed, motion, f_o, f_p, cv_q)
    frames = SimulatedSensor.from_scene(scene, rng=sensor_rng(seed)).frames(seconds)
    out = {}
    for method in methods:
        s = score_run(scene, frames, method=method, horizons=HORIZONS, warmup=1.0, query_every=0.25)["obstacle"]
        out[method] = dict(h={h: s.horizon_sq_err[h] for h in HORIZONS}, tick=s.tick_sq_err, nees=s.nees,
                           nis=s.nis, dim_x=s.dim_x, dim_z=s.dim_z, outliers=s.outliers,
                           rejected_outliers=s.rejected_outliers, rejected=s.rejected,
                           restarts=len(s.track.restarts))
    return out


def consistency(dicts, dim):
    """Time-mean of the across-run average, the band for N runs, share of steps inside their band."""
    by_t = defaultdict(list)
    for d in dicts:
        for t, v in d.items():
            by_t[t].append(v)
    n_runs = len(dicts)
    keys = [t for t in sorted(by_t) if len(by_t[t]) >= 0.8 * n_runs]
    if not keys:
        return float("nan"), (float("nan"), float("nan")), float("nan")
    avgs = np.array([np.mean(by_t[t]) for t in keys])
    inside = np.mean([chi2_band(dim, len(by_t[t]))[0] <= np.mean(by_t[t]) <= chi2_band(dim, len(by_t[t]))[1]
                      for t in keys])
    return float(avgs.mean()), chi2_band(dim, n_runs), float(inside)


def rmse(arrays):
    a = np.concatenate([np.asarray(x) for x in arrays])
    return float(np.sqrt(np.mean(a))) if a.size else float("nan")


def tune_cv(runs, seconds, jobs, pool):
    """CV-KF acceleration noise with the lowest 0.5 s RMSE on manoeuvring motion (separate seeds)."""
    best = {}
    for case in RATES:
        scores = {}
        for q in CV_GRID:
            res = pool.map(one_run, [(10_000 + s, "manoeuvring", case, seconds, q, ("cv",)) for s in range(runs)])
            scores[q] = rmse([r["cv"]["h"][0.5] for r in res])
        best[case] = min(scores, key=scores.get)
        print(f"  CV-KF tuning ({case}): 0.5 s RMSE by accel noise "
              + ", ".join(f"{q:g}: {v:.4f}" for q, v in scores.items()) + f"  -> {best[case]:g} m/s^2")
    return best


def summarise(results, cv_q) -> list[dict]:
    """one row per (motion, rate case, filter): RMSEs, consistency, outliers -- what the JSON keeps."""
    rows = []
    for (motion, case), res in results.items():
        for method in ("ukf", "cv"):
            rs = [r[method] for r in res]
            row = dict(motion=motion, case=case, filter="UKF" if method == "ukf" else "CV-KF",
                       rmse={f"{h:g}": rmse([r["h"][h] for r in rs]) for h in HORIZONS},
                       rmse_at_f_P=rmse([r["tick"] for r in rs]), runs=len(rs),
                       outliers=sum(r["outliers"] for r in rs),
                       rejected_outliers=sum(r["rejected_outliers"] for r in rs),
                       restarts=sum(r["restarts"] for r in rs), cv_accel_noise=cv_q[case] if method == "cv" else None)
            if motion == "manoeuvring":     # NEES needs the model's state: only the setpoint motion has one
                a, band, f = consistency([r["nees"] for r in rs], rs[0]["dim_x"])
                row["anees"] = dict(value=a, n=rs[0]["dim_x"], band=list(band), steps_in_band=f)
            a, band, f = consistency([r["nis"] for r in rs], rs[0]["dim_z"])
            row["anis"] = dict(value=a, m=rs[0]["dim_z"], band=list(band), steps_in_band=f)
            rows.append(row)
    return rows


def print_tables(out, path):
    """The BENCHMARKS.md table of a results file."""
    print(f"\nSource: `.venv/bin/python {out['command']}` -> `{path}`, {out['date']} UTC, load average "
          f"{out['load_average_start'][0]:.1f} at the start, {out['load_average_end'][0]:.1f} at the end "
          f"({out['cpus']} cores, {out['jobs']} processes, {out['wall_s']:.0f} s); {out['runs']} runs per case, "
          f"CV-KF accel noise {out['cv_accel_noise']} m/s^2 (tuned on {out['tune_runs']} other seeds).\n")
    hs = list(out["rows"][0]["rmse"])
    print("| motion | case | filter | " + " | ".join(f"RMSE {h} s" for h in hs)
          + " | ANEES [95 % band] | steps in band | ANIS [95 % band] | steps in band | outliers rejected |")
    print("|---" * (len(hs) + 8) + "|")
    for r in out["rows"]:
        ne = r.get("anees")
        nees = (f"{ne['value']:.2f} (n={ne['n']}) [{ne['band'][0]:.2f}, {ne['band'][1]:.2f}] | "
                f"{100 * ne['steps_in_band']:.0f} %") if ne else "n/a | "
        ni = r["anis"]
        print(f"| {r['motion']} | {r['case']} | {r['filter']} | " + " | ".join(f"{r['rmse'][h]:.4f}" for h in hs)
              + f" | {nees} | {ni['value']:.2f} (m={ni['m']}) [{ni['band'][0]:.2f}, {ni['band'][1]:.2f}] | "
              f"{100 * ni['steps_in_band']:.0f} % | {r['rejected_outliers']}/{r['outliers']} |")
    by = {(r["motion"], r["case"], r["filter"]): r for r in out["rows"]}
    print("\nUKF / CV-KF RMSE ratio at " + " / ".join(f"{h} s" for h in hs) + ": " + "; ".join(
        f"{m} {c} " + " / ".join(f"{by[m, c, 'UKF']['rmse'][h] / by[m, c, 'CV-KF']['rmse'][h]:.2f}" for h in hs)
        for (m, c, f) in by if f == "UKF") + ". UKF track restarts: "
        + str(sum(r["restarts"] for r in out["rows"] if r["filter"] == "UKF")) + ".")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--tune-runs", type=int, default=20)
    p.add_argument("--seconds", type=float, default=12.0)
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--out", default="bench/results/tracking.json")
    p.add_argument("--table", metavar="JSON", default=None, help="print the table of a results file (no run)")
    args = p.parse_args(argv)
    if args.table:
        print_tables(json.loads(Path(args.table).read_text()), args.table)
        return 0
    t0 = time.time()
    load0 = os.getloadavg()
    print(f"tracking benchmark: {args.runs} seeded runs per case, {args.seconds:g} s each, "
          f"sensor {SENSOR}, manoeuvre {MANOEUVRE}")
    with Pool(args.jobs) as pool:
        cv_q = tune_cv(args.tune_runs, args.seconds, args.jobs, pool)
        results = {}
        for motion in ("manoeuvring", "straight"):
            for case in RATES:
                jobs = [(s, motion, case, args.seconds, cv_q[case], ("ukf", "cv")) for s in range(args.runs)]
                results[motion, case] = pool.map(one_run, jobs)
    hdr = (f"{'motion':<12}{'case':<10}{'filter':<7}" + "".join(f"{'RMSE ' + format(h, 'g') + 's':>11}" for h in HORIZONS)
           + f"{'RMSE@f_P':>10}   {'ANEES (n) [95% band] in-band':<34}{'ANIS (m) [95% band] in-band':<34}"
           + "outl. rej/inj")
    print("\n" + hdr)
    print("-" * len(hdr))
    for (motion, case), res in results.items():
        for method in ("ukf", "cv"):
            rs = [r[method] for r in res]
            hs = "".join(f"{rmse([r['h'][h] for r in rs]):11.4f}" for h in HORIZONS)
            tick = rmse([r["tick"] for r in rs])
            if motion == "manoeuvring":
                a, (lo, hi), f = consistency([r["nees"] for r in rs], rs[0]["dim_x"])
                nees_s = f"{a:6.2f} ({rs[0]['dim_x']}) [{lo:.2f}, {hi:.2f}] {100 * f:3.0f}%"
            else:
                nees_s = "n/a (no model state)"
            a, (lo, hi), f = consistency([r["nis"] for r in rs], rs[0]["dim_z"])
            nis_s = f"{a:6.2f} ({rs[0]['dim_z']}) [{lo:.2f}, {hi:.2f}] {100 * f:3.0f}%"
            outl = f"{sum(r['rejected_outliers'] for r in rs)}/{sum(r['outliers'] for r in rs)}"
            print(f"{motion:<12}{case:<10}{method:<7}{hs}{tick:10.4f}   {nees_s:<34}{nis_s:<34}{outl}")
        ukf = [r["ukf"] for r in res]
        cv = [r["cv"] for r in res]
        ratios = "  ".join(f"{h:g}s: {rmse([r['h'][h] for r in ukf]) / rmse([r['h'][h] for r in cv]):.3f}"
                           for h in HORIZONS)
        restarts = sum(r["restarts"] for r in ukf)
        print(f"{'':<22}UKF/CV RMSE ratio  {ratios}   (UKF track restarts: {restarts})")
    print(f"\nCV-KF accel noise (m/s^2): {cv_q}.  Wall time {time.time() - t0:.0f} s with {args.jobs} processes.")
    flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if k not in ("table", "out"))
    out = dict(command=f"bench/bench_tracking.py {flags} --out {args.out}",
               date=time.strftime("%Y-%m-%d %H:%M", time.gmtime()), cpus=os.cpu_count(), jobs=args.jobs,
               load_average_start=load0, load_average_end=os.getloadavg(), wall_s=time.time() - t0,
               runs=args.runs, tune_runs=args.tune_runs, seconds=args.seconds, sensor=SENSOR, manoeuvre=MANOEUVRE,
               cv_accel_noise=cv_q, rows=summarise(results, cv_q))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print_tables(out, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
