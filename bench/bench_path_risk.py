"""Path-level risk (issue 22): the bounds against a path-level Monte Carlo, the risk-aware objective
against plain length, the chance constraint of ``plan(..., path_risk=...)``.

1. ``bounds``: random short paths on ``panda_moving`` (``--paths``, default 500), each started at a
   time ``t`` of a tracked episode (sensor + UKF, seeded) and judged at the times the robot reaches
   its states (``timed_dense_path`` at full speed) against the horizon the replanning loop publishes
   at ``t`` (one instance per moving obstacle and horizon step, the trackers' covariances). Kept:
   paths whose largest per-state probability is in [0.005, 0.95] and that miss the static table.
   Per path: the union bound, the chain bound and ``--samples`` Monte-Carlo pose trajectories
   (:func:`fastron_ompl.path_risk.path_monte_carlo`: a constant standard-normal offset per sample
   and obstacle, scaled by each window's covariance; every ball checked exactly) with one-sided
   95 % Clopper-Pearson limits. A subset is re-judged at a 4x finer resolution.
2. ``objective``: ``--planners`` (BITstar, RRTstar; CPU-time limits) on ``panda_moving`` with tracked obstacles (the
trackers' prediction at
   ``t = 1.5 s`` for ``t + 0.5 s``, one instance per box with its covariance; the start turned
   ``START_SHIFT`` on joint 1, so start and goal have P = 0 and box_a blocks the straight way; the
   whole horizon's maximum blocks every way at p_max 0.1): plain path length (OMPL's objective;
   and ``RiskAwareObjective`` at weight 0: the same heuristics, every motion cost a Python call)
   against a few weights, ``--seeds`` seeds each,
   per-state p_max 0.1 and 0.3: path length, the bounds and the Monte-Carlo path risk (10 000
   samples).
3. ``chance``: ``plan(..., path_risk=Delta)`` with RRTConnect on the same model: solved, bound, rounds.
5. ``shelf`` (``--parts shelf``): the objective on ``panda_shelf`` with its shelf and cabinet tracked
   (stationary, observed and followed by the UKF): ``--shelf-planners`` (AORRTC, RRTConnect, BITstar),
   plain length against a few weights at equal CPU budgets (``--shelf-time`` to solve, then
   ``--shelf-optimise`` optimising the path under the objective; OMPL's length objective gets both
   to solve), ``--shelf-seeds`` seeds, bound and Monte-Carlo path risk.
4. ``loop`` (``--parts loop``, not by default: the machine is shared): real-time episodes on
   ``panda_moving`` with ``risk_rule`` 'state' and 'path', ``--loop-seeds`` seeds each.

    .venv/bin/python bench/bench_path_risk.py                # writes bench/results/path_risk.json
    .venv/bin/python bench/bench_path_risk.py --parts objective,loop    # re-runs those, keeps the rest
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ompl import util as ou  # noqa: E402

from fastron_ompl.dynamic.updater import make_world  # noqa: E402
from fastron_ompl.ompl_adapters import dense_path  # noqa: E402
from fastron_ompl.path_risk import confidence_limits, group_probabilities, path_monte_carlo, path_risk_bound  # noqa: E402
from fastron_ompl.planners.setup import max_extent, plan  # noqa: E402
from fastron_ompl.planners.spacetime import timed_dense_path  # noqa: E402
from fastron_ompl.probabilistic.distance_field import Instance, TrackedDistanceModel  # noqa: E402
from fastron_ompl.world.scene import load_scene, scenes_dir  # noqa: E402

PERIOD, HORIZON, STEPS = 0.1, 1.0, 5          # the loop's defaults on panda_moving (10 Hz, 1 s, 5 steps)
START_SHIFT = 0.3       # rad on joint 1: the start turned away from box_a (P = 0 there), the straight way blocked


def horizon_instances(field, world, t):
    """The instances ReplanningLoop._publish_field builds at ``t`` (variant 'workspace')."""
    step = (PERIOD + HORIZON) / STEPS
    times = t + step * np.arange(STEPS + 1)
    states = world.states(t, times, step=step)
    return [Instance(k, st.poses[k], st.covs[k], -np.inf if j == 0 else tau - step / 2,
                     np.inf if j == STEPS else tau + step / 2)
            for j, (tau, st) in enumerate(zip(times, states)) for k in field.moving]


def bench_bounds(scene, robot, field, n_paths, n_samples, rng):
    world = make_world(scene, "tracker", np.random.default_rng(11))
    step = 0.01 * max_extent(robot)
    rows, t_mc = [], 0.0
    starts = (1.5, 2.0, 2.5, 3.0, 3.5)
    for i, t in enumerate(starts):
        world.advance(t)
        ins = horizon_instances(field, world, t)
        pm = field.at(ins, t)
        target = n_paths * (i + 1) // len(starts)                        # an equal share per start time
        tries = 0
        while len(rows) < target and tries < 200_000:
            tries += 1
            qa = robot.sample_uniform(1, rng)[0]
            qb = np.clip(qa + rng.normal(0.0, 0.25, robot.nq), robot.lower, robot.upper)
            D, times = timed_dense_path(robot, np.vstack([qa, qb]), step, t)
            P, W = group_probabilities(pm, D, times)
            if P[0].max() > 0:                                          # the static table: risk 1
                continue
            p_state = 1 - np.prod(1 - P, axis=0)
            if not (0.005 <= p_state.max() <= 0.95):
                continue
            r = path_risk_bound(pm, D, times)
            t0 = time.perf_counter()
            k, n = path_monte_carlo(field, ins, D, times, n_samples, rng)
            t_mc += time.perf_counter() - t0
            lo, hi = confidence_limits(k, n, 0.95)
            if r.bound < lo:            # which assumption failed: the per-state model or the chain's?
                per = [path_monte_carlo(field, ins, D[j:j + 1], times[j:j + 1], n_samples, rng)[0] / n_samples
                       for j in range(len(D))]
                print(f"  below the MC lower limit: bound {r.bound:.4f}, MC {k / n:.4f}; per state model "
                      f"{np.round(p_state, 3).tolist()} MC {np.round(per, 3).tolist()}", flush=True)
            row = {"t": t, "n_states": len(D), "duration": float(times[-1] - times[0]), "max_state": r.max_state,
                   "union": r.union, "chain": r.chain, "bound": r.bound, "mc": k / n, "mc_lo95": lo, "mc_hi95": hi,
                   "mc_samples": n}
            if len(rows) % 5 == 0:                                      # a 4x finer resolution
                D4, times4 = timed_dense_path(robot, np.vstack([qa, qb]), step / 4, t)
                r4 = path_risk_bound(pm, D4, times4)
                row.update({"n_states_fine": len(D4), "union_fine": r4.union, "chain_fine": r4.chain})
            if r.bound < lo:
                row.update({"p_state": p_state.tolist(), "mc_state": per})
            rows.append(row)
            if len(rows) % 50 == 0:
                print(f"  bounds: {len(rows)} paths", flush=True)
    b = np.array([r["bound"] for r in rows])
    u = np.array([r["union"] for r in rows])
    c = np.array([r["chain"] for r in rows])
    mc, lo, hi = (np.array([r[k] for r in rows]) for k in ("mc", "mc_lo95", "mc_hi95"))
    fine = [r for r in rows if "union_fine" in r]
    pos = mc > 0
    return {
        "paths": len(rows), "samples_per_path": n_samples, "mc_seconds": t_mc,
        "bound_ge_mc_hi95": int(np.sum(b >= hi)), "bound_ge_mc": int(np.sum(b >= mc)),
        "bound_below_mc_lo95": int(np.sum(b < lo)), "union_below_mc_lo95": int(np.sum(u < lo)),
        "chain_below_mc_lo95": int(np.sum(c < lo)),
        "median_union_over_mc": float(np.median(u[pos] / mc[pos])),
        "median_chain_over_mc": float(np.median(c[pos] / mc[pos])),
        "median_max_state_over_mc": float(np.median(np.array([r["max_state"] for r in rows])[pos] / mc[pos])),
        "chain_tighter_share": float(np.mean(c < u - 1e-12)),
        "fine_paths": len(fine),
        "median_union_fine_over_union": float(np.median([r["union_fine"] / r["union"] for r in fine])) if fine else None,
        "median_chain_fine_over_chain": float(np.median([r["chain_fine"] / r["chain"] for r in fine])) if fine else None,
        "rows": rows,
    }


def predicted_model(scene, field, t=1.5, lead=0.5):
    """The trackers' prediction at ``t`` for ``t + lead`` (one instance per moving obstacle, its
    covariance): the world a plan started at ``t`` meets about halfway along a Panda path."""
    world = make_world(scene, "tracker", np.random.default_rng(12))
    world.advance(t)
    st = world.next_state(t, lead)
    ins = [Instance(k, st.poses[k], st.covs[k]) for k in field.moving]
    return ins, field.at(ins, t)


def problem(scene):
    start = np.array(scene.start, dtype=float)
    start[0] += START_SHIFT
    return start, np.array(scene.goal, dtype=float)


def bench_objective(scene, robot, field, weights, seeds, time_limit, n_samples, rng, p_max, planner="BITstar"):
    t = 1.5
    ins, pm = predicted_model(scene, field, t)
    start, goal = problem(scene)
    pm.collision_probability(np.vstack([scene.start, scene.goal]))
    step = 0.01 * max_extent(robot)
    out = []
    for w in weights:
        for seed in seeds:
            c0 = time.thread_time()
            res = plan(robot, pm, start, goal, planner=planner, p_max=p_max, time_limit=time_limit,
                       seed=seed, simplify=False, risk_weight=None if w is None else float(w), cpu_time=True)
            row = {"weight": w, "seed": seed, "p_max": p_max, "solved": res.solved, "status": res.status,
                   "cpu": time.thread_time() - c0}
            if res.solved:
                r = path_risk_bound(pm, res.path, step=step)
                k, n = path_monte_carlo(field, ins, res.path if len(res.path) < 2 else
                                        timed_dense_path(robot, res.path, step, t)[0], None, n_samples, rng)
                row.update({"length": res.path_length, "chain": r.chain, "union": r.union, "bound": r.bound,
                            "max_state": r.max_state, "mc": k / n})
            out.append(row)
            print(f"  objective {planner}: weight {w}, seed {seed}: {row}", flush=True)
    summary = []
    for w in weights:
        rs = [r for r in out if r["weight"] == w and r["solved"]]
        summary.append({"weight": w, "solved": len(rs), "of": len(seeds),
                        **{f"mean_{k}": float(np.mean([r[k] for r in rs])) if rs else None
                           for k in ("length", "bound", "max_state", "mc", "cpu")}})
    # the base: weight 0 (the same Python objective, length only: the planner's speed is the same)
    base = next((s for s in summary if s["weight"] == 0), summary[0])
    for s in summary:
        if s is not base and s["weight"] and s["solved"] and base["solved"]:
            s["risk_ratio_vs_weight0"] = base["mean_bound"] / s["mean_bound"] if s["mean_bound"] > 0 else None
            s["mc_ratio_vs_weight0"] = base["mean_mc"] / s["mean_mc"] if s["mean_mc"] > 0 else None
            s["length_ratio_vs_weight0"] = s["mean_length"] / base["mean_length"]
    return {"planner": planner, "t": t, "lead": 0.5, "start": start.tolist(), "p_max": p_max,
            "time_limit_cpu": time_limit, "simplify": False,
            "mc_samples": n_samples,
            "summary": summary, "rows": out}


def shelf_problem(t=2.0, lead=0.1):
    """``panda_shelf`` with its shelf and cabinet *tracked* (stationary, observed by the scene's sensor
    and followed by the UKF, seeded; the table stays known): the trackers' prediction at ``t`` for
    ``t + lead`` (the next cycle of a 10 Hz loop), one instance per tracked obstacle with its
    covariance (about 0.6-0.9 cm position std at t = 2 s)."""
    from fastron_ompl.world.motion import LinearMotion

    scene = load_scene(scenes_dir() / "panda_shelf.yaml")
    for o in scene.obstacles:
        if o.name != "table":
            o.motion = LinearMotion(o.pose0, [0.0, 0.0, 0.0])
    robot = scene.build_robot()
    field = TrackedDistanceModel(robot, scene.obstacles, margin=scene.model.label_margin)
    world = make_world(scene, "tracker", np.random.default_rng(12))
    world.advance(t)
    st = world.next_state(t, lead)
    ins = [Instance(k, st.poses[k], st.covs[k]) for k in field.moving]
    return scene, robot, field, ins, field.at(ins, t)


def bench_shelf(weights, seeds, time_limit, planner, p_max, n_samples, rng, optimise_time=0.0):
    """Plain length (OMPL's objective, and the Python objective at weight 0) against the risk-aware
    objective on the tracked shelf: per seed and weight one plan (CPU-time limits), its length,
    bounds and a Monte-Carlo path risk (every state judged against the one prediction, as the
    planner's model judges it). With ``optimise_time`` > 0 a weighted plan gets ``time_limit`` to
    solve and ``optimise_time`` for ``RiskAwareObjective.optimise`` (``plan``'s simplification with
    a ``risk_weight``), and OMPL's length objective gets the same CPU budget: ``time_limit +
    optimise_time`` to solve (an anytime planner shortens the path all that time), then OMPL's
    simplification (at most ``optimise_time`` more; it stops when it finds nothing to shorten)."""
    scene, robot, field, ins, pm = shelf_problem()
    start, goal = np.asarray(scene.start, dtype=float), np.asarray(scene.goal, dtype=float)
    p_ends = pm.collision_probability(np.vstack([start, goal]))
    step = 0.01 * max_extent(robot)
    out = []
    for w in weights:
        for seed in seeds:
            opt = float(optimise_time)
            c0 = time.thread_time()
            res = plan(robot, pm, start, goal, planner=planner, p_max=p_max, seed=seed, cpu_time=True,
                       time_limit=time_limit + (opt if w is None else 0.0), simplify=opt > 0, simplify_limit=opt or None,
                       risk_weight=None if w is None else float(w))
            row = {"weight": w, "seed": seed, "solved": res.solved, "cpu": time.thread_time() - c0}
            if res.solved:
                r = path_risk_bound(pm, res.path, step=step)
                k, n = path_monte_carlo(field, ins, dense_path(res.path, step), None, n_samples, rng)
                row.update({"length": res.path_length, "bound": r.bound, "chain": r.chain, "union": r.union,
                            "max_state": r.max_state, "mc": k / n, "mc_hi95": confidence_limits(k, n)[1]})
            out.append(row)
            print(f"  shelf {planner} p_max {p_max}: weight {w}, seed {seed}: "
                  f"{ {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()} }", flush=True)
    summary = []
    for w in weights:
        rs = [r for r in out if r["weight"] == w and r["solved"]]
        summary.append({"weight": w, "solved": len(rs), "of": len(seeds),
                        **{f"mean_{k}": float(np.mean([r[k] for r in rs])) if rs else None
                           for k in ("length", "bound", "max_state", "mc", "cpu")}})
    for base_w, tag in ((None, "vs_length"), (0.0, "vs_weight0")):
        base = next((s for s in summary if s["weight"] == base_w), None)
        if base is None or not base["solved"]:
            continue
        for s in summary:
            if s["weight"] and s["solved"]:
                s[f"bound_ratio_{tag}"] = base["mean_bound"] / s["mean_bound"] if s["mean_bound"] > 0 else None
                s[f"mc_ratio_{tag}"] = base["mean_mc"] / s["mean_mc"] if s["mean_mc"] > 0 else None
                s[f"length_ratio_{tag}"] = s["mean_length"] / base["mean_length"]
    return {"scene": "panda_shelf (shelf and cabinet tracked)", "planner": planner, "p_max": p_max,
            "time_limit_cpu": time_limit, "optimise_time_cpu": optimise_time, "simplify": optimise_time > 0,
            "mc_samples": n_samples,
            "start_goal_probability": p_ends.tolist(),
            "position_std_max": float(max(np.sqrt(np.diag(i.cov[:3, :3])).max() for i in ins)),
            "summary": summary, "rows": out}


def bench_chance(scene, robot, field, deltas, seeds, time_limit):
    t = 1.5
    _, pm = predicted_model(scene, field, t)
    start, goal = problem(scene)
    out = []
    for d in deltas:
        for seed in seeds:
            t0 = time.perf_counter()
            res = plan(robot, pm, start, goal, planner="RRTConnect", p_max=0.1, time_limit=time_limit,
                       seed=seed, path_risk=d)
            out.append({"delta": d, "seed": seed, "solved": res.solved, "status": res.status,
                        "bound": None if res.risk is None else res.risk.bound,
                        "length": res.path_length, "rounds": res.risk_rounds, "seconds": time.perf_counter() - t0})
            print(f"  chance: delta {d}, seed {seed}: {out[-1]['status']}, bound {out[-1]['bound']}", flush=True)
    return {"planner": "RRTConnect", "t": t, "lead": 0.5, "start": start.tolist(), "p_max": 0.1,
            "time_limit": time_limit, "rows": out}


def bench_loop(scene_path, seeds, seconds, p_max, path_risk):
    """Real-time episodes (compute charged, one at a time) with the per-state rule and the path rule."""
    from fastron_ompl.planners.execution import simulate_episode
    from fastron_ompl.planners.replanning import LoopSettings

    scene = load_scene(scene_path)
    robot = scene.build_robot()
    out = []
    for rule in ("state", "path"):
        for seed in seeds:
            res = simulate_episode(scene, robot, LoopSettings(p_max=p_max, variant="workspace", risk_rule=rule,
                                                              path_risk=path_risk), seed=seed, seconds=seconds,
                                   record=False)
            s = res.summary
            out.append({"rule": rule, "seed": seed, "success": s.success, "collision": s.collision,
                        "reached_goal": s.reached_goal, "time_to_goal": s.time_to_goal, "n_replans": s.n_replans,
                        "cycle_ms_p95": s.cycle_ms_p95, "deadline_misses": s.deadline_misses,
                        "hold_seconds": s.hold_seconds, "min_clearance": s.min_clearance})
            print(f"  loop: {scene.name} rule {rule} seed {seed}: {out[-1]}", flush=True)
    summary = {rule: {k: int(sum(r[k] for r in out if r["rule"] == rule)) for k in ("success", "collision")}
               for rule in ("state", "path")}
    return {"scene": scene.name, "p_max": p_max, "path_risk": path_risk, "seconds": seconds,
            "episodes_per_rule": len(seeds), "summary": summary, "rows": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--paths", type=int, default=500)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--time", type=float, default=3.0, help="CPU s per objective plan (default 3)")
    ap.add_argument("--planners", default="BITstar,RRTstar", help="objective part's planners")
    ap.add_argument("--objective-p-max", default="0.1,0.3")
    ap.add_argument("--weights", default="none,0,3,10,30",
                    help="'none' = OMPL's path-length objective, 0 = RiskAwareObjective with length only")
    ap.add_argument("--parts", default="bounds,objective,chance",
                    help="also: shelf (the objective on panda_shelf, tracked), loop (real-time episodes)")
    ap.add_argument("--shelf-seeds", type=int, default=10)
    ap.add_argument("--shelf-weights", default="none,0,1,3,10")
    ap.add_argument("--shelf-planners", default="BITstar")
    ap.add_argument("--shelf-p-max", default="0.3")
    ap.add_argument("--shelf-time", type=float, default=5.0, help="CPU s per shelf plan (default 5)")
    ap.add_argument("--shelf-optimise", type=float, default=0.0, dest="shelf_optimise",
                    help="CPU s of RiskAwareObjective.optimise after each weighted shelf plan (OMPL's length "
                         "objective gets them to solve; default 0: no simplification)")
    ap.add_argument("--loop-seeds", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "path_risk.json"))
    ap.add_argument("--table", metavar="JSON", default=None, help="print the tables of a results file (no run)")
    args = ap.parse_args(argv)
    if args.table:
        print_tables(json.loads(Path(args.table).read_text()), args.table)
        return 0
    ou.setLogLevel(ou.LOG_ERROR)
    scene = load_scene(scenes_dir() / "panda_moving.yaml")
    robot = scene.build_robot()
    field = TrackedDistanceModel(robot, scene.obstacles, margin=scene.model.label_margin)
    rng = np.random.default_rng(0)
    res = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "host": platform.node(),
           "load_before": os.getloadavg(), "scene": scene.name, "command": " ".join(sys.argv)}
    parts = args.parts.split(",")
    t0 = time.perf_counter()
    if "bounds" in parts:
        res["bounds"] = bench_bounds(scene, robot, field, args.paths, args.samples, rng)
    if "objective" in parts:
        weights = [None if w.strip().lower() == "none" else float(w) for w in args.weights.split(",")]
        res["objective"] = [bench_objective(scene, robot, field, weights, list(range(args.seeds)), args.time,
                                            10_000, rng, float(p), pl)
                            for pl in args.planners.split(",") for p in args.objective_p_max.split(",")]
    if "shelf" in parts:
        ws = [None if w.strip().lower() == "none" else float(w) for w in args.shelf_weights.split(",")]
        res["shelf"] = [bench_shelf(ws, list(range(args.shelf_seeds)), args.shelf_time, pl, float(p), 4000, rng,
                                    args.shelf_optimise)
                        for pl in args.shelf_planners.split(",") for p in args.shelf_p_max.split(",")]
    if "chance" in parts:
        res["chance"] = bench_chance(scene, robot, field, [0.1, 0.05, 0.02], list(range(args.seeds)), 2.0)
    if "loop" in parts:
        res["loop"] = bench_loop(scenes_dir() / "panda_moving.yaml", list(range(args.loop_seeds)), 10.0, 0.05, 0.05)
    res["seconds"] = time.perf_counter() - t0
    res["load_after"] = os.getloadavg()
    if Path(args.out).is_file() and set(parts) != {"bounds", "objective", "chance"}:
        old = json.loads(Path(args.out).read_text())      # a partial run keeps the other parts
        earlier = {e["part"]: e for e in old.get("kept_from_earlier_run", [])}
        for p in ("bounds", "objective", "chance", "loop", "shelf"):
            if p not in res and p in old:
                res[p] = old[p]
                res.setdefault("kept_from_earlier_run", []).append(earlier.get(p) or (
                    {"part": p, **{k: old.get(k) for k in ("date", "command", "load_before", "load_after", "seconds")}}))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    brief = {k: v for k, v in res.get("bounds", {}).items() if k != "rows"}
    print(json.dumps(brief, indent=1))
    for o in res.get("objective", []):
        print(f"{o['planner']} p_max {o['p_max']}:", json.dumps(o["summary"], indent=1))
    for o in res.get("shelf", []):
        print(f"shelf {o['planner']} p_max {o['p_max']}:", json.dumps(o["summary"], indent=1))
    print_tables(res, args.out)
    print(f"wrote {args.out}")
    return 0


def _part_source(res, part, path) -> str:
    """the command, date and load of one part of a results file (a partial run keeps the others)."""
    meta = {e["part"]: e for e in res.get("kept_from_earlier_run", [])}.get(part, res)
    cmd = meta["command"].split("bench/bench_path_risk.py", 1)[-1].strip()
    return (f"Source: `.venv/bin/python bench/bench_path_risk.py{' ' + cmd if cmd else ''}` -> `{path}` "
            f"(part `{part}`), {meta['date']}, load {meta['load_before'][0]:.1f} -> {meta['load_after'][0]:.1f}.")


def print_tables(res, path) -> None:
    """The BENCHMARKS.md tables of a results file: bounds against the Monte Carlo, the risk-aware
    objective (panda_moving; panda_shelf tracked), the chance constraint."""
    if "bounds" in res:
        b, rows = res["bounds"], res["bounds"]["rows"]
        n = len(rows)
        pos = [r for r in rows if r["mc"] > 0]
        print("\n" + _part_source(res, "bounds", path) + "\n")
        print("| | union (U) | chain (C) | reported min(U, C) |")
        print("|---|---|---|---|")
        print(f"| >= MC upper 95 % limit | {sum(r['union'] >= r['mc_hi95'] for r in rows)} / {n} | "
              f"{sum(r['chain'] >= r['mc_hi95'] for r in rows)} / {n} | {b['bound_ge_mc_hi95']} / {n} |")
        print(f"| >= MC estimate | | | {b['bound_ge_mc']} / {n} |")
        print(f"| below MC lower 95 % limit | {b['union_below_mc_lo95']} / {n} | {b['chain_below_mc_lo95']} / {n} | "
              f"{b['bound_below_mc_lo95']} / {n} |")
        print(f"| median ratio to MC ({len(pos)} paths with MC > 0) | {b['median_union_over_mc']:.2f} | "
              f"{b['median_chain_over_mc']:.2f} | {np.median([r['bound'] / r['mc'] for r in pos]):.2f} "
              f"(largest state alone: {b['median_max_state_over_mc']:.2f}) |")
        print(f"| 4x finer resolution, {b['fine_paths']} paths: median ratio fine / default | "
              f"{b['median_union_fine_over_union']:.2f} | {b['median_chain_fine_over_chain']:.2f} | |")
    for part in ("objective", "shelf"):        # the same table for panda_moving and the tracked shelf
        if part not in res:
            continue
        print("\n" + _part_source(res, part, path) + "\n")
        print("| planner | p_max | objective | solved | mean length | mean bound | mean MC risk |")
        print("|---|---|---|---|---|---|---|")
        for o in res[part]:
            for r in o["summary"]:
                name = "OMPL path length" if r["weight"] is None else f"RiskAware, lambda {r['weight']:g}"
                cells = ["-" if r[k] is None else f"{r[k]:.3f}" if k == "mean_length" else f"{r[k]:.2g}"
                         for k in ("mean_length", "mean_bound", "mean_mc")]
                print(f"| {o.get('planner', 'BITstar')} | {o['p_max']:g} | {name} | {r['solved']} / {r['of']} | "
                      + " | ".join(cells) + " |")
    if "chance" in res:
        print("\n" + _part_source(res, "chance", path) + "\n")
        print("| Delta | solved | bounds of the returned paths | rounds |")
        print("|---|---|---|---|")
        rows = res["chance"]["rows"]
        for d in dict.fromkeys(r["delta"] for r in rows):
            rs = [r for r in rows if r["delta"] == d]
            ok = [r for r in rs if r["solved"]]
            bounds = f"{min(r['bound'] for r in ok):.2g} .. {max(r['bound'] for r in ok):.2g}" if ok else "-"
            print(f"| {d:g} | {len(ok)} / {len(rs)} | {bounds} | "
                  f"{', '.join(str(len(r['rounds'])) for r in rs)} |")


if __name__ == "__main__":
    sys.exit(main())
