"""Collision probabilities under tracked obstacle poses (issue 17): the tracked distance field
against the Monte-Carlo oracle, same configurations, same poses and covariances, same run.

    .venv/bin/python bench/bench_probability.py [--scenes panda_moving panda_multi] [--configs 3000]
        [--samples 1000] [--out bench/results/probability.json]

Per scene: the tracker-driven world (``fastron_ompl.dynamic.updater.make_world(scene, "tracker", rng)``: the
simulated sensor and one UKF per moving obstacle) is advanced to a few times ``t``; at each, the
filtered estimate ``state(t)`` and the prediction ``next_state(t, dt)`` give the moving obstacles'
mean poses and 4x4 covariances of x, y, z, yaw -- the uncertainty the real-time loop plans with.

* model  -- :class:`fastron_ompl.probabilistic.distance_field.TrackedDistanceModel` (the loop's model: per-obstacle
  signed distance tables posed at the means, closed-form probabilities from the covariance), built
  once per scene; ``.at(instances)`` per state (its cost is recorded too). Two of them: the loop's
  (its default ``tolerance``, the table-interpolation bound ``h^2 / (8 r_min) + 0.5 mm`` added to the
  margin: conservative) and ``tolerance=0`` (the same tables without that pad), which separates the
  pad's bias from the closed form's error.
* oracle -- :class:`fastron_ompl.probabilistic.oracle.MonteCarloOracle` with ``--samples`` pose samples, exact
  checks of the same ball cover and margin. The 4x4 covariance becomes its 6x6 position +
  rotation-vector covariance: the position block, and the rotation vector's z variance = the yaw
  variance (yaw is a rotation about world z; x/y rotations are not tracked).

Scores over all configurations and over the "uncertain" ones (oracle ``0 < p < 1``): ECE (10
bins) and Brier (:mod:`fastron_ompl.probabilistic.calibration`, the oracle's frequency as the reference), mean
absolute difference. Speed: microseconds per configuration, model batched (best of 3) and oracle
(one call over the same configurations), and their ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from fastron_ompl.dynamic.updater import make_world
from fastron_ompl.geometry.exact_balls import ExactBallChecker
from fastron_ompl.probabilistic.calibration import brier, ece
from fastron_ompl.probabilistic.distance_field import Instance, TrackedDistanceModel
from fastron_ompl.probabilistic.oracle import MonteCarloOracle
from fastron_ompl.world.scene import load_scene, scenes_dir


def six_from_four(C4) -> np.ndarray:
    """The oracle's (6, 6) covariance of [position, rotation vector] from the tracker's (4, 4) of
    [x, y, z, yaw]: yaw is the rotation vector's z component; x/y rotations have no variance."""
    C6 = np.zeros((6, 6))
    idx = [0, 1, 2, 5]
    C6[np.ix_(idx, idx)] = C4
    return 0.5 * (C6 + C6.T)


def us_per_config(fn, Q, repeat):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(Q)
        best = min(best, time.perf_counter() - t)
    return best / len(Q) * 1e6, out


def scores(p, f) -> dict:
    return {"n": int(len(p)), "ece": ece(p, f) if len(p) else None, "brier": brier(p, f) if len(p) else None,
            "mean_abs_diff": float(np.mean(np.abs(p - f))) if len(p) else None,
            "mean_diff": float(np.mean(p - f)) if len(p) else None}        # > 0: the model is conservative


VARIANTS = {"loop": None, "unpadded": 0.0}       # TrackedDistanceModel tolerance (None: its default)


def bench_scene(name, times, dt, n_configs, n_samples, seed):
    scene = load_scene(scenes_dir() / f"{name}.yaml")
    robot = scene.build_robot()
    margin = scene.model.label_margin
    t0 = time.perf_counter()
    fields = {v: TrackedDistanceModel(robot, scene.obstacles, margin=margin, ball_spacing=scene.model.ball_spacing,
                                      tolerance=tol) for v, tol in VARIANTS.items()}
    build_s = (time.perf_counter() - t0) / len(fields)
    field = fields["loop"]
    cover = (field.ball_joints, field.ball_offsets, field.ball_radii)
    world = make_world(scene, "tracker", np.random.default_rng(seed))
    Q = robot.sample_uniform(n_configs, np.random.default_rng(seed + 1))
    rows, P, F = [], {v: [] for v in fields}, []
    for k, t in enumerate(times):
        for kind, st in (("estimate", world.state(t)), ("prediction", world.next_state(t, dt))):
            moving = field.moving
            covs4 = [st.covs[j] for j in moving]
            res = {}
            for v, fl in fields.items():
                ta = time.perf_counter()
                posed = fl.at([Instance(j, st.poses[j], st.covs[j]) for j in moving])
                at_us = (time.perf_counter() - ta) * 1e6
                posed.collision_probability(Q[:2])                 # compiled (cached) before timing
                res[v] = (at_us,) + us_per_config(posed.collision_probability, Q, repeat=3)
            at_us, model_us, p = res["loop"]
            exact = ExactBallChecker(robot, scene.obstacles, poses=st.poses, cover=cover, margin=margin)
            oracle = MonteCarloOracle(exact, n_samples=n_samples, rng=np.random.default_rng(seed + 10 + k))
            oracle.set_pose_distributions(st.poses, [six_from_four(st.covs[j]) if j in moving else None
                                                     for j in range(len(st.poses))])
            oracle.collision_probability(Q[:2])
            oracle_us, f = us_per_config(oracle.collision_probability, Q, repeat=1)
            unc = (f > 0) & (f < 1)
            rows.append(dict(t=float(st.t), kind=kind,
                             pos_sd_mm=[float(np.sqrt(np.trace(C[:3, :3]) / 3) * 1e3) for C in covs4],
                             yaw_sd_deg=[float(np.degrees(np.sqrt(C[3, 3]))) for C in covs4],
                             model_us=model_us, oracle_us=oracle_us, at_us=at_us, speedup=oracle_us / model_us,
                             all=scores(p, f), uncertain=scores(p[unc], f[unc]),
                             variants={v: dict(at_us=a, model_us=mu, all=scores(pv, f),
                                               uncertain=scores(pv[unc], f[unc]))
                                       for v, (a, mu, pv) in res.items()},
                             colliding_share=float(np.mean(f == 1)), uncertain_share=float(np.mean(unc))))
            for v in fields:
                P[v].append(res[v][2])
            F.append(f)
            r = rows[-1]
            print(f"{name} t={r['t']:.2f} {kind:<10} pos sd {np.round(r['pos_sd_mm'], 1)} mm, yaw sd "
                  f"{np.round(r['yaw_sd_deg'], 1)} deg: model {model_us:.1f} us/q, oracle {oracle_us:.0f} us/q "
                  f"({r['speedup']:.0f}x); ECE {r['all']['ece']:.4f} / uncertain ({unc.sum()}) "
                  f"{r['uncertain']['ece'] if unc.any() else float('nan'):.4f} (unpadded "
                  f"{r['variants']['unpadded']['uncertain']['ece'] if unc.any() else float('nan'):.4f})", flush=True)
    F = np.concatenate(F)
    P = {v: np.concatenate(x) for v, x in P.items()}
    unc = (F > 0) & (F < 1)
    variants = {v: dict(model_us=float(np.mean([r["variants"][v]["model_us"] for r in rows])),
                        all=scores(P[v], F), uncertain=scores(P[v][unc], F[unc])) for v in fields}
    model_us = float(np.mean([r["model_us"] for r in rows]))
    oracle_us = float(np.mean([r["oracle_us"] for r in rows]))
    return dict(scene=name, moving=len(field.moving), balls=len(field.ball_radii), margin=margin,
                tolerance=field.tolerance, build_s=build_s, configs_per_state=n_configs, states=rows,
                model_us=model_us, oracle_us=oracle_us, speedup=oracle_us / model_us,
                speedup_min=float(min(r["speedup"] for r in rows)),
                all=variants["loop"]["all"], uncertain=variants["loop"]["uncertain"], variants=variants)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["panda_moving", "panda_multi"])
    ap.add_argument("--times", nargs="+", type=float, default=[1.5, 2.5, 3.5],
                    help="times the world is advanced to (s); the tracker needs its init window first")
    ap.add_argument("--dt", type=float, default=0.5, help="prediction horizon of the 'prediction' states, s")
    ap.add_argument("--configs", type=int, default=3000, help="uniform random configurations per state")
    ap.add_argument("--samples", type=int, default=1000, help="pose samples of the Monte-Carlo oracle")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "probability.json"))
    args = ap.parse_args()
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    print(f"# bench_probability  {time.strftime('%Y-%m-%d %H:%M')}  load average {load0[0]:.2f}", flush=True)
    rows = [bench_scene(s, args.times, args.dt, args.configs, args.samples, args.seed) for s in args.scenes]
    print(f"\n| scene | model | states x configs | model µs/q | oracle ({args.samples} samples) µs/q | "
          "oracle / model (min over states) | ECE all | Brier all | uncertain | ECE uncertain | Brier uncertain | "
          "mean p - oracle, uncertain |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        for v, x in r["variants"].items():
            u = x["uncertain"]
            sp = r["oracle_us"] / x["model_us"]
            sp_min = min(s["oracle_us"] / s["variants"][v]["model_us"] for s in r["states"])
            print(f"| {r['scene']} ({r['moving']} moving) | {v} | {len(r['states'])} x {r['configs_per_state']} | "
                  f"{x['model_us']:.1f} | {r['oracle_us']:.0f} | {sp:.0f}x ({sp_min:.0f}x) | {x['all']['ece']:.4f} | "
                  f"{x['all']['brier']:.4f} | {u['n']} | {u['ece']:.4f} | {u['brier']:.4f} | {u['mean_diff']:+.4f} |")
    out = {"command": "bench/bench_probability.py " + " ".join(f"--{k} {v}" for k, v in vars(args).items()),
           "args": vars(args), "date": time.strftime("%Y-%m-%d %H:%M"), "machine": platform.machine(),
           "cpus": os.cpu_count(), "load_average_start": load0, "load_average_end": os.getloadavg(),
           "rows": rows, "wall_s": time.perf_counter() - t_start}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"\nwrote {args.out} ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
