"""Calibration of the collision probabilities (issue 6): reliability, ECE, Brier, missed collisions, cost.

    .venv/bin/python bench/bench_calibration.py [--scenes planar_2dof_moving panda_moving] [--seed 0]

Per scene: the moving obstacles are observed through the scene's noisy sensor for ``--t-now`` seconds
and tracked (UKF, ``SceneTracker``); the tracker predicts their poses ``--horizon`` seconds ahead
(mean and covariance of ``[x, y, z, yaw]``). Ground truth of a test configuration = its collision
frequency over ``--gt-poses`` poses drawn from that predictive distribution (coal checker). Test
configurations are uniform in the joint limits.

Models (all at the same predicted time, all trained with the same seeded budget):

- ``fastron``: the scene's Fastron (active learning) trained at the tracker's mean poses; 0/1 answers.
- ``probabilistic``: its support set with the Laplace weight posterior fitted on Monte-Carlo soft
  targets (``--k-mc`` sampled poses per fitting configuration; probit link).
- ``prob-usp``: the report's route instead: weight posterior on hard labels at the mean poses, and
  each support point an uncertain ``N(s_j, J^+ S_x J^+T)`` (closest point's Jacobian, damped
  pseudo-inverse, the obstacle's predicted position covariance ``S_x``; linearised here — issue 5's
  IK shift computes the same), combined by the expected RBF kernel and moment matching.
- ``gp``: sparse GP over the signed distance observed under one sampled pose per configuration.

Reported: reliability table (10 equal-width bins of the predicted probability; mean prediction vs
mean ground-truth frequency), ECE = sum_b n_b / N |mean p_b - mean f_b| over all test configurations
and over the uncertain band (0 < f < 1), Brier = mean((p - f)^2 + f (1 - f)) (the expected Brier
score against a Bernoulli(f) outcome; ``f (1 - f)`` is its irreducible part), the share of truly
colliding configurations (f > 0.5) with p <= p_max, and query cost per configuration (batched, best
of 3) next to the deterministic Fastron in the same run. Results also go to bench/results/calibration.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.models.training import active_samples, train_model
from fastron_ompl.probabilistic.calibration import brier, ece, reliability
from fastron_ompl.probabilistic.gp import SignedDistanceGP
from fastron_ompl.probabilistic.laplace import ProbabilisticFastron
from fastron_ompl.probabilistic.mc_labels import PoseDistribution, collision_frequencies, distances_under_poses
from fastron_ompl.tracking.ukf import SceneTracker
from fastron_ompl.world.scene import load_scene, scenes_dir
from fastron_ompl.world.sensor import SimulatedSensor, sensor_rng

P_MAX = (0.01, 0.05, 0.1)


def per_config_us(fn, Q, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn(Q)
        best = min(best, time.perf_counter() - t)
    return best / len(Q) * 1e6


def support_covariances(robot, checker, support, pdist, damping=0.03):
    """``Cov(dtheta_j) = J^+ S_x J^+T`` per support point (linearised IK of the closest obstacle's
    predicted position covariance); zero where the closest obstacle is static."""
    info = checker.distances(support)
    M, nq = support.shape
    R, t = robot.joint_transforms(support)
    covs = np.zeros((M, nq, nq))
    for j in range(M):
        name = pdist.names[info.obstacle[j]]
        if name not in pdist.gaussians:
            continue
        S = pdist.gaussians[name][1][:3, :3]
        jt = robot.primitives[info.primitive[j]].joint
        off = R[j, jt].T @ (info.robot_point[j] - t[j, jt])
        J = robot.point_jacobians(support[j:j + 1], [jt], off[None])[0]       # (3, nq)
        Jp = J.T @ np.linalg.inv(J @ J.T + damping ** 2 * np.eye(3))          # damped pseudo-inverse
        covs[j] = Jp @ S @ Jp.T
    return covs


def bench_scene(name, args):
    rng = np.random.default_rng(args.seed)
    scene = load_scene(scenes_dir() / f"{name}.yaml")
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    # observe, track, predict
    sensor = SimulatedSensor.from_scene(scene, rng=sensor_rng(args.seed))
    tracker = SceneTracker(scene).run(sensor.frames(args.t_now))
    horizon = tracker.predict_horizon(args.horizon)
    t_pred = args.t_now + args.horizon
    pdist = PoseDistribution.from_horizon(scene, horizon, t_pred)
    pos_std = {n: np.sqrt(np.diag(C)[:3]).round(4).tolist() for n, (m, C) in pdist.gaussians.items()}
    pos_err = {o.name: float(np.linalg.norm(pdist.gaussians[o.name][0][:3] - o.pose(t_pred)[:3, 3]))
               for o in scene.obstacles if o.name in pdist.gaussians}
    # ground truth
    Qt = robot.sample_uniform(args.n_test, rng)
    t0 = time.perf_counter()
    f_true = collision_frequencies(gt, Qt, pdist.sample(args.gt_poses, rng))
    gt_s = time.perf_counter() - t0
    # deterministic Fastron at the mean poses
    gt.set_poses(pdist.mean_poses())
    t0 = time.perf_counter()
    fastron = train_model(scene.model, robot, gt, rng)
    train_s = time.perf_counter() - t0
    fit_poses = pdist.sample(args.k_mc, rng)
    # fitting set: half around the support points, half uniform (the model's own active-learning mix)
    Qf = active_samples(robot, fastron.support_, args.n_fit, scene.model.sigma, 0.5, rng)
    t0 = time.perf_counter()
    t_fit = collision_frequencies(gt, Qf, fit_poses)
    mc_s = time.perf_counter() - t0
    models = {"fastron": fastron}
    fit_s = {"fastron": train_s}
    t0 = time.perf_counter()
    models["probabilistic"] = ProbabilisticFastron(fastron, evidence_iters=args.evidence_iters).fit(Qf, t_fit)
    fit_s["probabilistic"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    gt.set_poses(pdist.mean_poses())
    usp = ProbabilisticFastron(fastron, evidence_iters=args.evidence_iters).fit(Qf, gt.labels(Qf))
    usp.set_support_distribution(fastron.support_, support_covariances(robot, gt, fastron.support_, pdist))
    models["prob-usp"] = usp
    fit_s["prob-usp"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    Qg = np.vstack([Qf, robot.sample_uniform(args.n_gp, rng)])[-args.gp_active:]
    gp = SignedDistanceGP(fastron.features, rng=np.random.default_rng(args.seed + 1), max_active=args.gp_active,
                          n_inducing=args.gp_inducing).fit(Qg, distances_under_poses(gt, Qg, fit_poses, rng))
    models["gp"] = gp
    fit_s["gp"] = time.perf_counter() - t0
    gt.set_poses(pdist.mean_poses())
    band = (f_true > 0) & (f_true < 1)
    coll = f_true > 0.5
    Qs = Qt[:args.n_speed]
    base_us = None
    rows = {}
    for key, m in models.items():
        p = np.asarray(m.collision_probability(Qt), dtype=float)
        us = per_config_us(m.collision_probability, Qs)
        if key == "fastron":
            base_us = us
        rows[key] = dict(ece=ece(p, f_true), ece_band=ece(p[band], f_true[band]) if band.any() else float("nan"),
                         brier=brier(p, f_true), brier_band=brier(p[band], f_true[band]) if band.any() else float("nan"),
                         missed={str(pm): float(np.mean(p[coll] <= pm)) if coll.any() else float("nan") for pm in P_MAX},
                         flagged={str(pm): float(np.mean(p > pm)) for pm in P_MAX},
                         us=us, fit_s=fit_s[key], reliability=reliability(p, f_true))
    for r in rows.values():
        r["cost_x"] = r["us"] / base_us
    extra = dict(gp_hyper=[gp.lengthscale_, gp.signal_std_, gp.noise_std_],
                 prior_precision={"probabilistic": models["probabilistic"].prior_precision_,
                                  "prob-usp": usp.prior_precision_})
    return dict(scene=name, dof=robot.nq, n_test=len(Qt), band_share=float(band.mean()),
                colliding_share=float(coll.mean()), irreducible_brier=float(np.mean(f_true * (1 - f_true))),
                support=int(fastron.n_support_), labels=int(fastron.n_labels_), n_fit=len(Qf), gt_s=gt_s, mc_s=mc_s,
                pos_std=pos_std, pos_err=pos_err, rows=rows, extra=extra)


def print_scene(res, ref=""):
    print(f"\n**{res['scene']} ({res['dof']} DOF).** {ref}\n")
    print(f"test configs {res['n_test']}, in the uncertain band (0 < f < 1) {res['band_share']:.3f}, "
          f"truly colliding (f > 0.5) {res['colliding_share']:.3f}; Fastron {res['support']} support points, "
          f"{res['labels']} labels; {res['n_fit']} fitting configs; predicted position std {res['pos_std']}, "
          f"mean error {res['pos_err']}; irreducible Brier {res['irreducible_brier']:.4f}; extra {res['extra']}\n")
    print("| model | ECE | ECE band | Brier | Brier band | missed @0.01 | @0.05 | @0.1 | flagged @0.05 "
          "| µs/q | x Fastron | fit s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for k, r in res["rows"].items():
        m = r["missed"]
        print(f"| {k} | {r['ece']:.4f} | {r['ece_band']:.4f} | {r['brier']:.4f} | {r['brier_band']:.4f} | "
              f"{m['0.01']:.4f} | {m['0.05']:.4f} | {m['0.1']:.4f} | {r['flagged']['0.05']:.3f} | "
              f"{r['us']:.2f} | {r['cost_x']:.1f} | {r['fit_s']:.1f} |")
    print(f"\nReliability (bin: count, mean p / mean f). {ref}\n")
    keys = list(res["rows"])
    print("| bin | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for b in range(10):
        cells = []
        for k in keys:
            lo, hi, c, mp, mf = res["rows"][k]["reliability"][b]
            cells.append(f"{c}: {mp:.3f} / {mf:.3f}" if c else "0")
        lo, hi = res["rows"][keys[0]]["reliability"][b][:2]
        print(f"| [{lo:.1f}, {hi:.1f}) | " + " | ".join(cells) + " |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["planar_2dof_moving", "panda_moving"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-now", type=float, default=3.0, dest="t_now")
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--n-test", type=int, default=3000, dest="n_test")
    ap.add_argument("--gt-poses", type=int, default=200, dest="gt_poses")
    ap.add_argument("--n-fit", type=int, default=3000, dest="n_fit")
    ap.add_argument("--k-mc", type=int, default=16, dest="k_mc")
    ap.add_argument("--evidence-iters", type=int, default=5, dest="evidence_iters")
    ap.add_argument("--n-gp", type=int, default=1000, dest="n_gp")
    ap.add_argument("--gp-active", type=int, default=3000, dest="gp_active")
    ap.add_argument("--gp-inducing", type=int, default=400, dest="gp_inducing")
    ap.add_argument("--n-speed", type=int, default=2000, dest="n_speed")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "calibration.json"))
    ap.add_argument("--table", metavar="JSON", default=None, help="print the tables of a results file (no run)")
    args = ap.parse_args(argv)
    if args.table:
        print_tables(json.loads(Path(args.table).read_text()), args.table)
        return
    print(f"machine: {platform.machine()}, {platform.processor() or platform.platform()}; args {vars(args)}")
    load0, date = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    results = []
    for name in args.scenes:
        t0 = time.perf_counter()
        res = bench_scene(name, args)
        res["wall_s"] = time.perf_counter() - t0
        print_scene(res)
        print(f"\n(scene wall time {res['wall_s']:.0f} s)")
        results.append(res)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    flags = " ".join(f"--{k.replace('_', '-')} {' '.join(v) if isinstance(v, list) else v}"
                     for k, v in vars(args).items() if k not in ("table", "out"))
    out = {"command": f"bench/bench_calibration.py {flags} --out {args.out}", "date": date, "cpus": os.cpu_count(),
           "load_average_start": load0, "load_average_end": os.getloadavg(), "args": vars(args), "results": results}
    Path(args.out).write_text(json.dumps(out, indent=1))
    print_tables(out, args.out)


def print_tables(out, path):
    """The BENCHMARKS.md tables of a results file: per scene the scores and the reliability bins."""
    print(f"\nSource: `.venv/bin/python {out['command']}` -> `{path}`, {out['date']} UTC, load average "
          f"{out['load_average_start'][0]:.1f} at the start, {out['load_average_end'][0]:.1f} at the end "
          f"({out['cpus']} cores).")
    ref = (f"Source: `{path}` of the `bench/bench_calibration.py` run above ({out['date']} UTC, load "
           f"{out['load_average_start'][0]:.1f} -> {out['load_average_end'][0]:.1f}).")
    for res in out["results"]:
        print_scene(res, ref)


if __name__ == "__main__":
    main()
