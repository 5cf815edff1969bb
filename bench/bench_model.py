"""Fastron model benchmark (issue 2): accuracy, hybrid exact mode, query speed vs coal and fcl.

    .venv/bin/python bench/bench_model.py [--scenes planar_2dof planar_4dof panda_shelf] [--test 20000]

Trains each scene's model with its own settings (seeded), scores it on held-out uniform random
configurations against the coal checker, calibrates the hybrid band on a separate held-out set,
and times batched model queries against coal and python-fcl on the same configurations in the
same run. Prints markdown tables.
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from fastron_ompl.active_learning import train_model
from fastron_ompl.collision import GroundTruthChecker
from fastron_ompl.fastron import Fastron
from fastron_ompl.hybrid import HybridChecker
from fastron_ompl.scene import load_scene, scenes_dir


def per_config_us(fn, Q, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn(Q)
        best = min(best, time.perf_counter() - t)
    return best / len(Q) * 1e6


TARGETS = (0.999, 0.9995, 0.9998)


def bench_scene(name, n_test, seed, n_calibration):
    scene = load_scene(scenes_dir() / f"{name}.yaml")
    robot = scene.build_robot()
    coal = GroundTruthChecker.from_scene(scene, robot, backend="coal")
    fcl = GroundTruthChecker.from_scene(scene, robot, backend="fcl")
    t = time.perf_counter()
    model = train_model(scene.model, robot, coal, np.random.default_rng(seed))
    train_s = time.perf_counter() - t
    Qt = robot.sample_uniform(n_test, np.random.default_rng(seed + 1))
    yt = coal.labels(Qt)
    p = model.predict(Qt)
    coll = yt == 1
    row = dict(scene=name, dof=robot.nq, colliding=coll.mean(), accuracy=np.mean(p == yt),
               recall=np.mean(p[coll] == 1), specificity=np.mean(p[~coll] == -1), support=model.n_support_,
               train_s=train_s, labels=model.n_labels_)
    # hybrid exact mode: band from a separate held-out set
    Qc = robot.sample_uniform(n_calibration, np.random.default_rng(seed + 2))
    yc = coal.labels(Qc)
    hybrids = {}
    for target in TARGETS:
        h = HybridChecker(model, GroundTruthChecker.from_scene(scene, robot)).calibrate(Qc, yc, target=target)
        row[f"hybrid_{target}"] = (np.mean(h.predict(Qt) == yt), h.routed_share)
        hybrids[target] = h
    # speed, same configurations, same run
    Qs = Qt[:5000]
    row["model_us"] = per_config_us(model.collides, Qs)
    row["model_single_us"] = per_config_us(lambda Z: [model.collides(z[None]) for z in Z], Qs[:500])
    row["coal_single_us"] = per_config_us(lambda Z: [coal.collides(z[None]) for z in Z], Qs[:500])
    for target, h in hybrids.items():
        row[f"hybrid_us_{target}"] = per_config_us(h.collides, Qs)
    row["coal_us"] = per_config_us(coal.collides, Qs, repeat=2)
    row["fcl_us"] = per_config_us(fcl.collides, Qs[:1000], repeat=1)
    if hasattr(model, "radii_"):
        row["support_by_part"] = ("ball radius", {f"{r * 1e3:.1f} mm": model.models_[g].n_support_
                                                  for g, r in enumerate(model.radii_)})
    elif hasattr(model, "models_"):
        row["support_by_part"] = ("link (joint index)", {j: m.n_support_ for j, m in model.models_.items()})
    return row


def cost_growth():
    """ns per configuration of the fused kernel versus support-point count and feature dimension."""
    rng = np.random.default_rng(0)
    rows = []
    for d in (2, 4, 7, 9):
        for m in (100, 300, 1000, 3000):
            f = Fastron(gamma=10.0)
            f.support_features_ = rng.uniform(-1, 1, size=(m, d))
            f.alpha_ = rng.normal(size=m)
            f._set_query_arrays()
            X = rng.uniform(-1, 1, size=(20000, d))
            rows.append((d, m, per_config_us(lambda Z: f._decision_features(Z), X) * 1e3))
    return rows


def workspace_cost_growth(n_fit: int = 3000):
    """µs per Panda configuration of the workspace model against the number of balls (ball_spacing),
    each fitted on ``n_fit`` uniform labelled configurations (query cost does not depend on the
    support set, so a small fit shows it), with coal on the same configurations."""
    from fastron_ompl.workspace import WorkspaceFastron

    scene = load_scene(scenes_dir() / "panda_shelf.yaml")
    robot = scene.build_robot()
    coal = GroundTruthChecker.from_scene(scene, robot)
    Q = robot.sample_uniform(n_fit, np.random.default_rng(5))
    Qs = robot.sample_uniform(5000, np.random.default_rng(6))
    rows = []
    for spacing in (0.06, 0.04, 0.02, 0.01):
        m = WorkspaceFastron(robot, gamma=scene.model.gamma, ball_spacing=spacing)
        m.fit(Q, m.labels_from_checker(coal, Q))
        m.collides(Qs[:10])
        rows.append((spacing, m.n_balls, per_config_us(m.collides, Qs), per_config_us(coal.collides, Qs, repeat=2)))
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["planar_2dof", "planar_4dof", "panda_shelf"])
    ap.add_argument("--test", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calibration", type=int, default=20000, help="held-out configurations for the hybrid band")
    args = ap.parse_args()
    print(f"# bench_model  {time.strftime('%Y-%m-%d')}  {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}")
    rows = [bench_scene(s, args.test, args.seed, args.calibration) for s in args.scenes]
    print("\n| scene | DOF | colliding | accuracy | recall | specificity | support pts | labels | train s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['dof']} | {r['colliding']:.3f} | {r['accuracy']:.4f} | {r['recall']:.4f} | "
              f"{r['specificity']:.4f} | {r['support']} | {r['labels']} | {r['train_s']:.1f} |")
    print("\n| scene | model µs/q | coal µs/q | fcl µs/q | coal/model | fcl/model |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['model_us']:.2f} | {r['coal_us']:.2f} | {r['fcl_us']:.1f} | "
              f"{r['coal_us'] / r['model_us']:.1f}x | {r['fcl_us'] / r['model_us']:.1f}x |")
    print(f"\nHybrid exact mode, band calibrated on {args.calibration} other held-out configurations per target:")
    print("\n| scene | band target | agreement | routed to coal | hybrid µs/q | coal/hybrid |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        for target in TARGETS:
            agree, routed = r[f"hybrid_{target}"]
            us = r[f"hybrid_us_{target}"]
            print(f"| {r['scene']} | {target} | {agree:.4f} | {routed:.3f} | {us:.2f} | {r['coal_us'] / us:.1f}x |")
    for r in rows:
        if "support_by_part" in r:
            print(f"\n{r['scene']}: support points by {r['support_by_part'][0]}: {r['support_by_part'][1]}")
    print("\n| scene | model µs, one state per call | coal µs, one state per call | ratio |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['model_single_us']:.1f} | {r['coal_single_us']:.1f} | "
              f"{r['coal_single_us'] / r['model_single_us']:.2f}x |")
    print("\nWorkspace model (panda_shelf), cost against the number of balls:")
    print("\n| ball_spacing m | balls | model µs/q | coal µs/q | coal/model |")
    print("|---|---|---|---|---|")
    for spacing, nb, mu, cu in workspace_cost_growth():
        print(f"| {spacing} | {nb} | {mu:.2f} | {cu:.2f} | {cu / mu:.1f}x |")
    print("\nDense kernel (per-link and single models), cost against support points and feature dimension:")
    print("\n| feature dim | support pts | ns per query |")
    print("|---|---|---|")
    for d, m, ns in cost_growth():
        print(f"| {d} | {m} | {ns:.0f} |")


if __name__ == "__main__":
    main()
