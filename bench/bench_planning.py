"""Planning benchmark on panda_shelf: Fastron checker + batched validator vs a Python checker on coal.

Same run, same seeded start/goal pairs, same planner, same interpolation resolution:

* ``fastron``       -- the scene's Fastron model behind ProbabilisticValidityChecker + BatchedMotionValidator;
* ``coal``          -- the baseline: a Python StateValidityChecker on coal (the ground-truth checker) with
                       OMPL's default DiscreteMotionValidator (one Python call per interpolated state);
* ``coal_batched``  -- coal behind the batched motion validator (separates batching from the model);
* ``exact_balls``   -- the exact check of the arm's ball cover (``fastron_ompl.geometry.exact_balls``, no training)
                       behind the batched motion validator (conservative by its cover tolerance).

Times: ``time`` is the solve (OMPL's planner only); ``end_to_end`` is the wall time of the whole
``plan`` call -- set-up, solve, simplify, coal verification at 5x the resolution and repair.

Every path returned with the Fastron model is verified by the ground truth at 5x the planning
resolution and repaired where needed; the repair rate and the verified rate are reported. The
baseline paths are verified the same way (they were checked at the planning resolution only).

    .venv/bin/python bench/bench_planning.py --pairs 50 --planners RRTConnect RRT PRM
    .venv/bin/python bench/bench_planning.py --planners RRTConnect --variants fastron exact_balls coal \
        --out bench/results/planning_exact_balls.json
    .venv/bin/python bench/bench_planning.py --table bench/results/planning_exact_balls.json   # tables only
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ompl import util as ou  # noqa: E402

from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.geometry.exact_balls import ExactBallChecker  # noqa: E402
from fastron_ompl.models.training import get_model, model_size  # noqa: E402
from fastron_ompl.ompl_adapters import GroundTruthModel, segment_states  # noqa: E402
from fastron_ompl.planners.setup import DEFAULT_RESOLUTION, max_extent, plan  # noqa: E402
from fastron_ompl.world.scene import load_scene, scenes_dir  # noqa: E402


def make_pairs(scene, robot, gt, models, p_max, n: int, rng: np.random.Generator):
    """Start/goal pairs free for the ground truth AND every model in ``models`` (a planner cannot
    start from a state its checker rejects), whose straight line collides: the scene's own problem
    first if it qualifies, then random ones. Returns ``(pairs, n_rejected_by_a_model)``."""
    def model_free(Q):
        return np.all([m.collision_probability(Q) <= p_max for m in models], axis=0)

    free = lambda Q: ~gt.collides(Q) & model_free(Q)  # noqa: E731
    pairs = []
    if free(np.array([scene.start, scene.goal])).all():
        pairs.append((scene.start.copy(), scene.goal.copy()))
    step = 0.002 * max_extent(robot)
    rejected = 0
    while len(pairs) < n:
        Q = robot.sample_uniform(64, rng)
        Q = Q[~gt.collides(Q)]
        ok = model_free(Q)
        rejected += int((~ok).sum())
        Q = Q[ok]
        for a, b in zip(Q[0::2], Q[1::2]):
            if len(pairs) >= n:
                break
            k = int(np.ceil(np.linalg.norm(b - a) / step))
            if gt.collides(segment_states(a, b, k)).any():
                pairs.append((a, b))
    return pairs, rejected


def plan_runs(robot, gt, pairs, variants, *, planner, time_limit, seed, resolution=DEFAULT_RESOLUTION,
              p_max=0.05, label=None):
    """Every pair planned with every variant (``{name: (model, batched motion validator)}``), the
    OMPL seed per pair shared by the variants. ``time`` is the solve (OMPL's planner only; an unsolved
    run counts as ``time_limit``), ``end_to_end`` the wall time of the whole ``plan`` call, what a
    user waits for: set-up, solve, simplify, coal verification at 5x the resolution, repair."""
    runs = []
    for i, (qa, qb) in enumerate(pairs):
        for v, (m, batched) in variants.items():
            t0 = time.perf_counter()
            r = plan(robot, m, qa, qb, planner=planner, p_max=p_max, time_limit=time_limit,
                     seed=seed * 100003 + i, resolution=resolution, gt_checker=gt, batched_motion=batched)
            end_to_end = time.perf_counter() - t0
            fv = r.first_verification
            runs.append({"planner": planner, "pair": i, "variant": v, "solved": r.solved,
                         "time": r.solve_time if r.solved else time_limit, "raw_time": r.solve_time,
                         "status": r.status, "verified_before_repair": bool(fv and fv.valid),
                         "repaired": r.repaired, "verified": r.verified, "model_checks": r.model_checks,
                         "model_calls": r.model_calls, "gt_checks": r.gt_checks, "length": r.path_length,
                         "repair_time": r.repair_time, "simplify_time": r.simplify_time,
                         "end_to_end": end_to_end})
        done = runs[-len(variants):]
        print(f"{label or planner:<10} pair {i:>2}: " + "  ".join(
            f"{x['variant']} {x['time'] * 1e3:7.1f} / {x['end_to_end'] * 1e3:7.1f} ms"
            f"{'' if x['solved'] else ' (unsolved)'}"
            f"{' R' if x['repaired'] else ''}{'' if x['verified'] or not x['solved'] else ' X'}" for x in done),
            flush=True)
    return runs


def summarize_runs(rs) -> dict:
    """One variant's runs (:func:`plan_runs`): solved, verified (before / after repair), repaired, and
    the median / p95 / mean of the solve, end-to-end, simplify and repair times and model checks."""
    solved = [x for x in rs if x["solved"]]
    return {"runs": len(rs), "solved": len(solved), "time": stats([x["time"] for x in rs]),
            "end_to_end": stats([x["end_to_end"] for x in rs]),
            "simplify_time": stats([x["simplify_time"] for x in rs]),
            "repair_time": stats([x["repair_time"] for x in rs]),
            "verified": sum(x["verified"] for x in solved),
            "verified_before_repair": sum(x["verified_before_repair"] for x in solved),
            "repaired": sum(x["repaired"] for x in solved),
            "repair_rate": (sum(x["repaired"] for x in solved) / len(solved)) if solved else None,
            "model_checks": stats([x["model_checks"] for x in rs]),
            "model_calls": stats([x["model_calls"] for x in rs])}


def stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "mean": float(np.mean(x))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(scenes_dir() / "panda_shelf.yaml"))
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--planners", nargs="+", default=["RRTConnect", "RRT", "PRM"])
    ap.add_argument("--variants", nargs="+", default=["fastron", "coal", "coal_batched"],
                    choices=["fastron", "coal", "coal_batched", "exact_balls"])
    ap.add_argument("--time", type=float, default=10.0, help="per-solve time limit, s (unsolved runs count as this)")
    ap.add_argument("--p-max", type=float, default=0.05, dest="p_max")
    ap.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model-file", default=str(ROOT / "bench" / ".cache" / "panda_shelf_model.npz"), dest="model_file")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "planning.json"))
    ap.add_argument("--table", metavar="JSON", default=None,
                    help="print the tables of a results file (no run)")
    args = ap.parse_args(argv)
    if args.table:
        print_tables(json.loads(Path(args.table).read_text()), args.table)
        return 0

    ou.setLogLevel(ou.LOG_ERROR)
    load0 = os.getloadavg()
    scene = load_scene(args.scene)
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    t0 = time.perf_counter()
    model, source, n_train = get_model(scene, robot, gt, args.model_file, args.seed, quiet=False)
    t_model = time.perf_counter() - t0
    print(f"model: {type(model).__name__}, {model_size(model)} support points, {source} ({t_model:.1f} s)", flush=True)
    exact = ExactBallChecker.from_scene(scene, robot, ball_spacing=scene.model.ball_spacing)
    # pairs free for every checker planned with (the ball cover is conservative, so it can reject a
    # start coal calls free); the default variants keep the pairs of earlier runs
    pair_models = [model] + ([exact] if "exact_balls" in args.variants else [])
    pairs, rejected = make_pairs(scene, robot, gt, pair_models, args.p_max, args.pairs,
                                 np.random.default_rng(args.seed))
    scene_pair = bool(np.array_equal(pairs[0][0], scene.start) and np.array_equal(pairs[0][1], scene.goal))
    print(f"pairs: {len(pairs)} (scene problem included: {scene_pair}); {rejected} ground-truth-free candidate "
          f"states rejected because a planned-with model predicts a collision", flush=True)
    models = {"fastron": (model, True), "coal": (GroundTruthModel(gt), False),
              "coal_batched": (GroundTruthModel(gt), True), "exact_balls": (exact, True)}

    # per-state model cost, same run (batch of 20 ~ one motion)
    Qp = robot.sample_uniform(200, np.random.default_rng(args.seed + 1))
    cost = {}
    for v in dict.fromkeys(("fastron", "coal") + tuple(args.variants)):
        m = models[v][0]
        m.collision_probability(Qp[:20])          # warm-up (JIT-compiled kernels compile on first call)
        t0 = time.perf_counter()
        for k in range(0, 200, 20):
            m.collision_probability(Qp[k:k + 20])
        cost[v] = (time.perf_counter() - t0) / 200
    print("per-state cost in batches of 20: " + ", ".join(f"{v} {c * 1e6:.1f} us" for v, c in cost.items()),
          flush=True)

    runs = []
    for planner in args.planners:
        runs += plan_runs(robot, gt, pairs, {v: models[v] for v in args.variants}, planner=planner,
                          time_limit=args.time, seed=args.seed, resolution=args.resolution, p_max=args.p_max)

    summary = {}
    for planner in args.planners:
        summary[planner] = {}
        for v in args.variants:
            summary[planner][v] = summarize_runs([x for x in runs if x["planner"] == planner and x["variant"] == v])
        if "fastron" in args.variants and "coal" in args.variants:
            f, c = summary[planner]["fastron"]["time"], summary[planner]["coal"]["time"]
            summary[planner]["speedup_median"] = c["median"] / f["median"]
            summary[planner]["speedup_p95"] = c["p95"] / f["p95"]
            both = [(a["time"], b["time"]) for a in runs for b in runs
                    if a["planner"] == b["planner"] == planner and a["pair"] == b["pair"]
                    and a["variant"] == "fastron" and b["variant"] == "coal"]
            summary[planner]["speedup_median_paired"] = float(np.median([b / a for a, b in both]))

    for planner in args.planners:
        for v in args.variants:
            if v != "coal" and "coal" in args.variants:
                def e2e(w):
                    return np.array([x["end_to_end"] for x in runs if x["planner"] == planner and x["variant"] == w])
                summary[planner][v]["coal_over_it_end_to_end_median_paired"] = float(np.median(e2e("coal") / e2e(v)))
    out = {"scene": scene.name, "pairs": args.pairs, "time_limit": args.time, "p_max": args.p_max,
           "resolution": args.resolution, "seed": args.seed, "machine": platform.platform(),
           "cpu_count": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
           "variants": args.variants,
           "command": "bench/bench_planning.py " + " ".join(sys.argv[1:] if argv is None else argv),
           "load_average_start": load0, "load_average_end": os.getloadavg(),
           "exact_balls": {"balls": exact.n_balls, "cover_tolerance_m": exact.cover_tolerance_},
           "model": {"type": type(model).__name__, "support_points": model_size(model), "source": source,
                     "train_seconds": t_model, "gt_labels": n_train},
           "per_state_cost_s": cost, "scene_pair_included": scene_pair, "model_rejected_free_states": rejected,
           "summary": summary, "runs": runs}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print_tables(out, args.out)
    print(f"wrote {args.out}")
    return 0


def paired_median(runs, planner, key, num, den):
    """median over pairs of ``num``'s ``key`` over ``den``'s (same pair, same planner)."""
    a = {x["pair"]: x[key] for x in runs if x["planner"] == planner and x["variant"] == num}
    b = {x["pair"]: x[key] for x in runs if x["planner"] == planner and x["variant"] == den}
    return float(np.median([a[k] / b[k] for k in a if k in b]))


def print_tables(out, path):
    """The BENCHMARKS.md table of a results file: solve time (OMPL's planner only) beside end-to-end
    time (the whole ``plan`` call a user makes: set-up, solve, simplify, ground-truth verification
    at the finer resolution, repair), with the paired coal / variant ratios of both."""
    runs = out["runs"]
    print(f"\nSource: `.venv/bin/python {out['command']}` -> `{path}`, {out['date']} UTC, load average "
          f"{out['load_average_start'][0]:.1f} at the start, {out['load_average_end'][0]:.1f} at the end "
          f"({out['cpu_count']} cores).\n")
    print("| planner | variant | solved | solve median / p95 ms | end-to-end median / p95 / mean ms | "
          "simplify / repair / rest median ms | repaired | verified before / after repair |")
    print("|---|---|---|---|---|---|---|---|")
    for planner, s in out["summary"].items():
        for v in out["variants"]:
            x = s[v]
            rs = [r for r in runs if r["planner"] == planner and r["variant"] == v]
            rest = [r["end_to_end"] - r["raw_time"] - r["simplify_time"] - r["repair_time"] for r in rs]
            t, e = x["time"], x["end_to_end"]
            print(f"| {planner} | {v} | {x['solved']}/{x['runs']} | {t['median'] * 1e3:.1f} / {t['p95'] * 1e3:.1f} | "
                  f"{e['median'] * 1e3:.1f} / {e['p95'] * 1e3:.1f} / {e['mean'] * 1e3:.1f} | "
                  f"{x['simplify_time']['median'] * 1e3:.1f} / {x['repair_time']['median'] * 1e3:.1f} / "
                  f"{np.median(rest) * 1e3:.1f} | {x['repaired']} | "
                  f"{x['verified_before_repair']} / {x['verified']} |")
    if "coal" in out["variants"]:
        print(f"\nPaired medians over the pairs, coal / variant. Source: `{path}` of the `bench/bench_planning.py` "
              f"run above ({out['date']} UTC, load {out['load_average_start'][0]:.1f} -> "
              f"{out['load_average_end'][0]:.1f}).\n")
        print("| planner | variant | solve | end to end |")
        print("|---|---|---|---|")
        for planner in out["summary"]:
            for v in out["variants"]:
                if v != "coal":
                    print(f"| {planner} | {v} | {paired_median(runs, planner, 'time', 'coal', v):.2f}x | "
                          f"{paired_median(runs, planner, 'end_to_end', 'coal', v):.2f}x |")
    print("\nPer-state cost in batches of 20 (same run): " + ", ".join(
        f"{v} {c * 1e6:.1f} µs" for v, c in out["per_state_cost_s"].items()) +
        f"; model: {out['model']['type']}, {out['model']['support_points']} support points.")


if __name__ == "__main__":
    raise SystemExit(main())
