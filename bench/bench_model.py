"""Fastron model benchmark (issues 2, 17): accuracy, hybrid exact mode, query speed vs the exact ball
checker, coal and fcl; the Monte-Carlo oracle's cost.

    .venv/bin/python bench/bench_model.py [--scenes planar_2dof planar_4dof panda_shelf] [--test 20000] [--quick]
        [--no-growth] [--out bench/results/model.json]
    .venv/bin/python bench/bench_model.py --table bench/results/model.json    # the tables of a results file

Trains each scene's model with its own settings (seeded), scores it and the exact ball checker
(``fastron_ompl.geometry.exact_balls``, the arm's ``ball_spacing`` cover) on held-out uniform random
configurations against the coal checker, calibrates the hybrid band on a separate held-out set,
and times batched and one-state-per-call queries of the model, the exact ball checker, coal and
python-fcl on the same configurations in the same run (the protocol is ``N_TIME`` ... ``REPEAT`` below,
recorded in the JSON's ``timing``: batched on 5000, python-fcl on the first 1000 of them, one state
per call on 500, each the best of 3); then the Monte-Carlo oracle (1000 pose
samples) with every obstacle, or only the last one, uncertain (2 cm position std-dev). Prints
markdown tables and writes everything to ``--out`` (default bench/results/model.json).
``--quick``: 5000 test and calibration configurations, the scene's training budget quartered, no
cost-growth tables (a reduced run; the JSON says so).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.geometry.exact_balls import ExactBallChecker
from fastron_ompl.models.fastron import Fastron
from fastron_ompl.models.hybrid import HybridChecker, band_checker
from fastron_ompl.models.training import train_model
from fastron_ompl.probabilistic.oracle import MonteCarloOracle
from fastron_ompl.world.scene import load_scene, scenes_dir

# Timing protocol, the same for every scene and recorded in the JSON (``timing``): batched queries of
# the model, the exact ball checker, the hybrids and coal on the first N_TIME test configurations,
# python-fcl (10x slower than coal) on the first N_FCL of them, one state per call on the first
# N_SINGLE; every timing the best of REPEAT passes; the Monte-Carlo oracle one pass on N_ORACLE.
N_TIME, N_FCL, N_SINGLE, N_ORACLE, REPEAT = 5000, 1000, 500, 500, 3


def per_config_us(fn, Q, repeat=REPEAT):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn(Q)
        best = min(best, time.perf_counter() - t)
    return best / len(Q) * 1e6


TARGETS = (0.999, 0.9995, 0.9998)


def scores(p, yt):
    """accuracy, collision recall, specificity of labels ``p`` against ``yt`` (+1 / -1)."""
    coll = yt == 1
    return float(np.mean(p == yt)), float(np.mean(p[coll] == 1)), float(np.mean(p[~coll] == -1))


def bench_scene(name, n_test, seed, n_calibration, quick=False):
    scene = load_scene(scenes_dir() / f"{name}.yaml")
    robot = scene.build_robot()
    coal = GroundTruthChecker.from_scene(scene, robot, backend="coal")
    fcl = GroundTruthChecker.from_scene(scene, robot, backend="fcl")
    settings = scene.model
    if quick:
        settings = dataclasses.replace(settings, n_initial=max(1000, settings.n_initial // 4),
                                       allowance=max(100, settings.allowance // 4))
    t = time.perf_counter()
    model = train_model(settings, robot, coal, np.random.default_rng(seed))
    train_s = time.perf_counter() - t
    Qt = robot.sample_uniform(n_test, np.random.default_rng(seed + 1))
    yt = coal.labels(Qt)
    p = model.predict(Qt)
    coll = yt == 1
    row = dict(scene=name, dof=robot.nq, model_type=type(model).__name__, colliding=coll.mean(),
               accuracy=np.mean(p == yt),
               recall=np.mean(p[coll] == 1), specificity=np.mean(p[~coll] == -1), support=model.n_support_,
               train_s=train_s, labels=model.n_labels_, label_source=getattr(model, "label_source_", "coal"),
               n_initial=settings.n_initial, allowance=settings.allowance, rounds=settings.rounds)
    # the exact check of the arm's ball cover, on the same test configurations
    exact = ExactBallChecker.from_scene(scene, robot, ball_spacing=settings.ball_spacing)
    exact.collides(Qt[:2])                          # compiled (cached) before timing
    pe = exact.labels(Qt)
    row.update(exact_balls=exact.n_balls, exact_tolerance_m=exact.cover_tolerance_,
               exact_missed=int(np.sum(coll & (pe == -1))))
    row["exact_accuracy"], row["exact_recall"], row["exact_specificity"] = scores(pe, yt)
    # hybrid exact mode: band from a separate held-out set
    Qc = robot.sample_uniform(n_calibration, np.random.default_rng(seed + 2))
    yc = coal.labels(Qc)
    # the band answered by coal, and by the checker "auto" picks (the exact balls where the cover is
    # tight: conservative by its tolerance in the band)
    hybrids = {}
    auto = band_checker(scene, robot, "auto", ball_spacing=settings.ball_spacing)
    row["hybrid_auto_band"] = type(auto).__name__
    for band, checker in (("coal", GroundTruthChecker.from_scene(scene, robot)), ("auto", auto)):
        for target in TARGETS:
            h = HybridChecker(model, checker).calibrate(Qc, yc, target=target)
            key = f"{target}" if band == "coal" else f"{band}_{target}"
            row[f"hybrid_{key}"] = (np.mean(h.predict(Qt) == yt), h.routed_share)
            hybrids[key] = h
    # speed, same configurations, same run
    Qs = Qt[:N_TIME]
    row["model_us"] = per_config_us(model.collides, Qs)
    row["exact_us"] = per_config_us(exact.collides, Qs)
    row["model_single_us"] = per_config_us(lambda Z: [model.collides(z[None]) for z in Z], Qs[:N_SINGLE])
    row["exact_single_us"] = per_config_us(lambda Z: [exact.collides(z[None]) for z in Z], Qs[:N_SINGLE])
    row["coal_single_us"] = per_config_us(lambda Z: [coal.collides(z[None]) for z in Z], Qs[:N_SINGLE])
    for key, h in hybrids.items():
        row[f"hybrid_us_{key}"] = per_config_us(h.collides, Qs)
    row["coal_us"] = per_config_us(coal.collides, Qs)
    row["fcl_us"] = per_config_us(fcl.collides, Qs[:N_FCL])
    # Monte-Carlo oracle: 1000 pose samples (2 cm position std-dev), every obstacle or only the last uncertain
    # (a point cloud is sensed in the world frame, so it has no pose to be uncertain about: only the
    # primitives get a pose distribution)
    prim = [k for k, o in enumerate(scene.obstacles) if o.shape != "points"]
    cov = 0.02 ** 2 * np.eye(3)
    every = [cov if k in prim else None for k in range(len(scene.obstacles))]
    last = [cov if k == prim[-1] else None for k in range(len(scene.obstacles))]
    row["oracle_uncertain"] = dict(all=len(prim), one=1)
    for key, covs in (("all", every), ("one", last)):
        oracle = MonteCarloOracle(exact, n_samples=1000, rng=np.random.default_rng(seed + 3))
        oracle.set_pose_distributions(scene.obstacle_poses(0.0), covs)
        oracle.collision_probability(Qs[:2])
        row[f"oracle_{key}_us"] = per_config_us(oracle.collision_probability, Qs[:200 if quick else N_ORACLE],
                                                repeat=1)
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
    from fastron_ompl.models.workspace import WorkspaceFastron

    scene = load_scene(scenes_dir() / "panda_shelf.yaml")
    robot = scene.build_robot()
    coal = GroundTruthChecker.from_scene(scene, robot)
    Q = robot.sample_uniform(n_fit, np.random.default_rng(5))
    Qs = robot.sample_uniform(N_TIME, np.random.default_rng(6))
    rows = []
    for spacing in (0.06, 0.04, 0.02, 0.01):
        m = WorkspaceFastron(robot, gamma=scene.model.gamma, ball_spacing=spacing)
        m.fit(Q, m.labels_from_checker(coal, Q))
        m.collides(Qs[:10])
        rows.append((spacing, m.n_balls, per_config_us(m.collides, Qs), per_config_us(coal.collides, Qs)))
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["planar_2dof", "planar_4dof", "panda_shelf"])
    ap.add_argument("--test", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calibration", type=int, default=20000, help="held-out configurations for the hybrid band")
    ap.add_argument("--quick", action="store_true",
                    help="reduced run: 5000 test / calibration configurations, training budget / 4, no cost growth")
    ap.add_argument("--no-growth", action="store_true", help="skip the cost-growth tables (panda_shelf, synthetic)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "model.json"))
    ap.add_argument("--table", metavar="JSON", default=None, help="print the tables of a results file (no run)")
    args = ap.parse_args()
    if args.table:
        print_tables(json.loads(Path(args.table).read_text()), args.table)
        return
    if args.quick:
        args.test, args.calibration = min(args.test, 5000), min(args.calibration, 5000)
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    print(f"# bench_model  {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC  "
          f"{platform.processor() or platform.machine()}, python {platform.python_version()}, "
          f"load average {load0[0]:.2f}", flush=True)
    rows = []
    for s in args.scenes:
        rows.append(bench_scene(s, args.test, args.seed, args.calibration, quick=args.quick))
        r = rows[-1]
        print(f"{s}: trained in {r['train_s']:.0f} s, accuracy {r['accuracy']:.4f}, recall {r['recall']:.4f}; "
              f"model {r['model_us']:.2f} / exact balls {r['exact_us']:.2f} / coal {r['coal_us']:.1f} µs/q "
              f"(load {os.getloadavg()[0]:.1f})", flush=True)
    out = {"command": _command(vars(args)), "args": vars(args),
           "date": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "machine": platform.machine(),
           "cpus": os.cpu_count(), "load_average_start": load0,
           "timing": dict(batched_configs=N_TIME, fcl_configs=N_FCL, single_configs=N_SINGLE,
                          oracle_configs=200 if args.quick else N_ORACLE, best_of=REPEAT, oracle_passes=1),
           "reduced_run": bool(args.quick), "rows": rows}
    if not (args.quick or args.no_growth):
        out.update(workspace_cost_growth=workspace_cost_growth(), dense_cost_growth=cost_growth())
    out["load_average_end"] = os.getloadavg()
    out["wall_s"] = time.perf_counter() - t_start
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1, default=_jsonable))
    print_tables(json.loads(json.dumps(out, default=_jsonable)), args.out)
    print(f"\nwrote {args.out} ({out['wall_s']:.0f} s)")


def _x(ratio: float) -> str:
    return f"{ratio:.1f}x" if ratio >= 10 else f"{ratio:.2f}x"


def _command(args: dict) -> str:
    """the command line of a run, from its parsed arguments (defaults included)."""
    return "bench/bench_model.py " + " ".join(
        f"--{k.replace('_', '-')}" + ("" if v is True else f" {' '.join(v) if isinstance(v, list) else v}")
        for k, v in args.items() if v is not False and v is not None and k not in ("table", "out")
    ) + f" --out {args['out']}"


# issue 2's targets: scene -> least accuracy (and, for the Panda, recall) and the speed-up over coal
TARGET_ACCURACY = {"planar_2dof": 0.995, "planar_4dof": 0.98, "panda_shelf": 0.96}
TARGET_RECALL, TARGET_SPEEDUP, TARGET_AGREEMENT, TARGET_HYBRID_SPEEDUP = 0.99, 10.0, 0.999, 3.0


def print_targets(out, path):
    """issue 2's targets against a results file's rows (the scenes it has)."""
    rows = {r["scene"]: r for r in out["rows"]}
    print(f"\nAgainst issue 2's targets. Source: `{path}` of the `bench/bench_model.py` run above ({out['date']} "
          f"UTC, load {out['load_average_start'][0]:.1f} -> {out['load_average_end'][0]:.1f}).\n")
    print("| target | result | met? |")
    print("|---|---|---|")
    for scene, acc in TARGET_ACCURACY.items():
        if scene not in rows:
            continue
        r = rows[scene]
        if scene == "panda_shelf":
            ok = r["accuracy"] >= acc and r["recall"] >= TARGET_RECALL
            print(f"| {scene} accuracy >= {100 * acc:g} % with recall >= {100 * TARGET_RECALL:g} % | "
                  f"{100 * r['accuracy']:.2f} % with {100 * r['recall']:.2f} % recall | {'yes' if ok else 'no'} |")
            sp, single = r["coal_us"] / r["model_us"], r["coal_single_us"] / r["model_single_us"]
            print(f"| {scene} >= {TARGET_SPEEDUP:g}x faster than coal at that accuracy | {sp:.1f}x batched, "
                  f"{single:.1f}x one state per call | {'yes' if sp >= TARGET_SPEEDUP else 'no'} (batched) |")
        else:
            print(f"| {scene} accuracy >= {100 * acc:g} % | {100 * r['accuracy']:.2f} % | "
                  f"{'yes' if r['accuracy'] >= acc else 'no'} |")
        cells, met = [], []
        for target in TARGETS:
            agree, routed = r[f"hybrid_{target}"]
            sp = r["coal_us"] / r[f"hybrid_us_{target}"]
            cells.append(f"{100 * agree:.2f} % at {sp:.1f}x ({100 * routed:.0f} % routed)")
            met.append(agree >= TARGET_AGREEMENT and (scene != "panda_shelf" or sp >= TARGET_HYBRID_SPEEDUP))
        need = f", >= {TARGET_HYBRID_SPEEDUP:g}x faster" if scene == "panda_shelf" else ""
        bands = [str(t) for t, m in zip(TARGETS, met) if m]
        print(f"| {scene} hybrid agreement >= {100 * TARGET_AGREEMENT:g} %{need} (bands for "
              f"{' / '.join(map(str, TARGETS))}) | " + "; ".join(cells) + " | "
              + (f"yes, with the {' / '.join(bands)} band" if bands else "no") + " |")


def print_tables(out, path):
    """The BENCHMARKS.md tables of a results file (a run's own, or ``--table FILE``)."""
    rows = out["rows"]
    tm = out.get("timing") or dict(batched_configs=5000, fcl_configs=1000, single_configs=500, best_of=None)
    best = (f"best of {tm['best_of']}" if tm.get("best_of")
            else "model, exact balls, hybrids best of 3, coal best of 2, python-fcl one pass (the code of that run)")
    print(f"\nSource: `.venv/bin/python {_command(dict(out['args'], out=path))}` -> `{path}`, {out['date']} UTC, "
          f"load average "
          f"{out['load_average_start'][0]:.1f} at the start, {out['load_average_end'][0]:.1f} at the end "
          f"({out['cpus']} cores). Timing: batched on {tm['batched_configs']} held-out configurations "
          f"(python-fcl on the first {tm['fcl_configs']}), one state per call on {tm['single_configs']}; {best}.")
    ref = (f"Source: `{path}` of the `bench/bench_model.py` run above ({out['date']} UTC, load "
           f"{out['load_average_start'][0]:.1f} -> {out['load_average_end'][0]:.1f}).")
    print("\n| scene | DOF | colliding | model | support pts | labels | train s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['dof']} | {r['colliding']:.3f} | {r.get('model_type') or 'not recorded'} | "
              f"{r['support']} | "
              f"{r['labels']} ({r['label_source']} labels) | {r['train_s']:.1f} |")
    print("\nCheckers side by side, scored against coal on the same held-out configurations and timed on the "
          f"same configurations in the same run. {ref}")
    print("\n| scene | checker | accuracy | recall | specificity | batched µs/q | one state per call µs | "
          "coal / it, batched | exact balls / it, batched |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        exact = f"exact balls ({r['exact_balls']}, tolerance {r['exact_tolerance_m'] * 1e3:.1f} mm)"
        checkers = (("model", r["accuracy"], r["recall"], r["specificity"], r["model_us"], r["model_single_us"]),
                    (exact, r["exact_accuracy"], r["exact_recall"], r["exact_specificity"], r["exact_us"],
                     r["exact_single_us"]),
                    ("coal", 1, 1, 1, r["coal_us"], r["coal_single_us"]),
                    ("python-fcl", 1, 1, 1, r["fcl_us"], None))
        for name, acc, rec, spec, us, single in checkers:
            missed = f" ({r['exact_missed']} missed)" if name == exact else ""
            print(f"| {r['scene']} | {name} | {acc:.4f} | {rec:.4f}{missed} | {spec:.4f} | {us:.2f} | "
                  f"{'' if single is None else format(single, '.1f')} | {_x(r['coal_us'] / us)} | "
                  f"{_x(r['exact_us'] / us)} |")
    print(f"\nHybrid exact mode, band calibrated on {out['args']['calibration']} other held-out configurations "
          f"per target (agreement with coal on the test configurations). {ref}")
    print("\n| scene | band checker | band target | agreement with coal | routed to the band | hybrid µs/q | "
          "coal/hybrid |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        for band in ("coal", "auto"):
            for target in TARGETS:
                key = f"{target}" if band == "coal" else f"{band}_{target}"
                if f"hybrid_{key}" not in r:      # results of runs before the "auto" band
                    continue
                agree, routed = r[f"hybrid_{key}"]
                us = r[f"hybrid_us_{key}"]
                name = "coal" if band == "coal" else f"auto: {r['hybrid_auto_band']}"
                print(f"| {r['scene']} | {name} | {target} | {agree:.4f} | {routed:.3f} | {us:.2f} | "
                      f"{r['coal_us'] / us:.1f}x |")
    for r in rows:
        if "support_by_part" in r:
            print(f"\n{r['scene']}: support points by {r['support_by_part'][0]}: {r['support_by_part'][1]}")
    print(f"\nMonte-Carlo oracle (exact balls, 1000 pose samples, 2 cm position std-dev, one pass). {ref}")
    print("\n| scene | every obstacle uncertain µs/q | only the last one µs/q | exact balls µs/q (one pose) |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['oracle_all_us']:.0f} | {r['oracle_one_us']:.0f} | {r['exact_us']:.2f} |")
    if any(r["scene"] in TARGET_ACCURACY for r in rows):
        print_targets(out, path)
    if "workspace_cost_growth" in out:
        print("\nWorkspace model (panda_shelf), cost against the number of balls (each fitted on 3000 labelled "
              f"configurations; coal on the same configurations). {ref}")
        print("\n| ball_spacing m | balls | model µs/q | coal µs/q | coal/model |")
        print("|---|---|---|---|---|")
        for spacing, nb, mu, cu in out["workspace_cost_growth"]:
            print(f"| {spacing} | {nb} | {mu:.2f} | {cu:.2f} | {cu / mu:.1f}x |")
    if "dense_cost_growth" in out:
        print("\nDense kernel (per-link and single models), ns per query against support points (columns) and "
              f"feature dimension (rows); uniform random support sets, gamma 10. {ref}")
        dense = out["dense_cost_growth"]
        ms = sorted({m for _, m, _ in dense})
        print("\n| feature dim | " + " | ".join(str(m) for m in ms) + " |")
        print("|---" * (len(ms) + 1) + "|")
        for d in sorted({d for d, _, _ in dense}):
            print(f"| {d} | " + " | ".join(f"{ns:.0f}" for dd, m, ns in dense if dd == d) + " |")


def _jsonable(v):
    if isinstance(v, (np.integer, np.bool_)):
        return v.item()
    if isinstance(v, np.floating):
        return float(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    raise TypeError(type(v).__name__)


if __name__ == "__main__":
    main()
