"""Real-time replanning loop (issue 18): cycle times with compute charged, per stage, per variant.

Each episode runs with ``mode='realtime'`` (every cycle's compute time passes on the simulated
clock; the robot follows its last plan meanwhile), charged with the loop thread's CPU time (the
default; stage times on the same clock), so numbers hold on a busy machine; the wall time per
cycle is recorded beside it. Per (scene, variant): cycle time mean / p95 / max over all cycles of all
episodes, deadline misses (cycles longer than 1/f_P), per-stage p95, goal reached, collisions,
time held still. Then the model alone: cost per configuration of the published model (known poses,
with the trackers' covariances, with the whole horizon) against coal on the same configurations.

    .venv/bin/python bench/bench_realtime.py --seeds 5            # writes bench/results/realtime.json
    .venv/bin/python bench/bench_realtime.py --table A.json B.json  # the episodes of runs side by side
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

from fastron_ompl.planners.execution import simulate_episode  # noqa: E402
from fastron_ompl.planners.replanning import STAGES, LoopSettings  # noqa: E402
from fastron_ompl.world.scene import load_scene  # noqa: E402

PANDA_SCENES = ("panda_moving", "panda_conveyor", "panda_hand", "panda_multi")


def _pct(x, q):
    return float(np.percentile(x, q)) if len(x) else 0.0


def episodes(scene_path, variant, seeds, seconds, p_max):
    scene = load_scene(scene_path)
    robot = scene.build_robot()
    rows, cycles, stages = [], [], {k: [] for k in STAGES}
    for seed in seeds:
        kw = dict(variant="exact", model="exact-balls") if variant == "exact-balls" else dict(variant=variant)
        res = simulate_episode(scene, robot, LoopSettings(p_max=p_max, **kw), seed=seed, seconds=seconds,
                               record=False)
        s = res.summary
        rows.append(s.row())
        cycles += list(res.cycle_seconds * 1e3)                    # as charged (CPU time by default)
        for r in res.records:
            for k in STAGES:
                stages[k].append(r.seconds.get(k, 0.0) * 1e3)
        print(f"  {scene.name:16s} {variant:9s} seed {seed:3d}: goal {s.reached_goal!s:5s} collision "
              f"{s.collision!s:5s} cycle p95 {s.cycle_ms_p95:6.1f} ms, misses {s.deadline_misses:3d}/{s.n_cycles}",
              flush=True)
    n = len(rows)
    period_ms = 1e3 / scene.tracker.rate
    return {
        "scene": scene.name, "variant": variant, "episodes": n, "period_ms": period_ms,
        "cycle_ms": {"mean": float(np.mean(cycles)) if cycles else 0.0, "p95": _pct(cycles, 95),
                     "max": float(np.max(cycles)) if cycles else 0.0},
        "charged_cycle_ms_p95_median": float(np.median([r["cycle_ms_p95"] for r in rows])),
        "wall_cycle_ms_mean": float(np.mean([r["cycle_wall_ms_mean"] for r in rows])),
        "deadline_misses": int(sum(r["deadline_misses"] for r in rows)),
        "cycles": int(sum(r["n_cycles"] for r in rows)),
        "stage_ms_mean": {k: float(np.mean(v)) if v else 0.0 for k, v in stages.items()},
        "stage_ms_p95": {k: _pct(v, 95) for k, v in stages.items()},
        "reached_goal": int(sum(bool(r["reached_goal"]) for r in rows)),
        "collisions": int(sum(bool(r["collision"]) for r in rows)),
        "hold_seconds_mean": float(np.mean([r["hold_seconds"] for r in rows])),
        "time_to_goal_median": float(np.nanmedian([r["time_to_goal"] for r in rows])) if any(
            r["reached_goal"] for r in rows) else float("nan"),
        "rows": rows,
    }


def model_costs(scene_path, n=4000, seed=0, p_max=0.05):
    """Per-configuration cost of the published models against coal, same configurations, same run."""
    from fastron_ompl.geometry.collision import GroundTruthChecker
    from fastron_ompl.probabilistic.distance_field import Instance, TrackedDistanceModel

    scene = load_scene(scene_path)
    robot = scene.build_robot()
    rng = np.random.default_rng(seed)
    Q = robot.sample_uniform(n, rng)
    t0 = time.perf_counter()
    field = TrackedDistanceModel(robot, scene.obstacles, margin=scene.model.label_margin)
    build = time.perf_counter() - t0
    poses = scene.obstacle_poses(2.0)
    cov = np.diag([0.01 ** 2, 0.01 ** 2, 0.005 ** 2, 0.02 ** 2])
    models = {
        "field, known poses": field.exact_at(poses),
        "field, with covariance": field.at([Instance(k, poses[k], cov) for k in field.moving]),
        "field, 6-step horizon": field.at([Instance(k, scene.obstacle_poses(2.0 + 0.2 * j)[k], cov * (1 + j),
                                                    2.0 + 0.2 * j - 0.1, 2.0 + 0.2 * j + 0.1)
                                           for j in range(6) for k in field.moving]),
    }
    out = {"scene": scene.name, "n": n, "build_seconds": build, "us_per_config": {}, "us_per_single_call": {}}

    def best(fn, reps=3):
        fn()
        ts = []
        for _ in range(reps):
            w = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - w)
        return min(ts)

    out["exceeds_us_per_config"] = {}
    for name, m in models.items():
        out["us_per_config"][name] = best(lambda m=m: m.collision_probability(Q)) / n * 1e6
        if hasattr(m, "exceeds"):            # the validity decision (also compiled here, not in an episode)
            out["exceeds_us_per_config"][name] = best(lambda m=m: m.exceeds(Q, p_max)) / n * 1e6
        out["us_per_single_call"][name] = best(lambda m=m: [m.collision_probability(Q[i:i + 1]) for i in range(500)]) \
            / 500 * 1e6
    gt = GroundTruthChecker(robot, scene.obstacles, poses=poses)
    k = min(n, 2000)
    out["us_per_config"]["coal"] = best(lambda: gt.collides(Q[:k]), reps=2) / k * 1e6
    fcl = GroundTruthChecker(robot, scene.obstacles, backend="fcl", poses=poses)
    out["us_per_config"]["python-fcl"] = best(lambda: fcl.collides(Q[:500]), reps=1) / 500 * 1e6
    try:
        from fastron_ompl.geometry.exact_balls import ExactBallChecker
        eb = ExactBallChecker(robot, scene.obstacles, poses=poses)
        out["us_per_config"]["exact balls"] = best(lambda: eb.collides(Q)) / n * 1e6
    except ImportError:
        pass
    y = gt.collides(Q)
    p = models["field, known poses"].collision_probability(Q) > 0.5
    out["field_vs_coal"] = {"accuracy": float(np.mean(p == y)), "missed_collisions": int(np.sum(y & ~p)),
                            "collision_rate": float(y.mean())}
    return out


def table(files) -> str:
    """The episodes of results files side by side (per scene and variant, one row per file)."""
    runs = [(Path(f).name, json.loads(Path(f).read_text())) for f in files]
    out = ["| scene | variant | results | run (UTC) | load | episodes | cycle mean ms | p95 ms | max ms | "
           "replan p95 ms | deadline misses | reached goal | collisions |", "|---" * 13 + "|"]
    cells = sorted({(e["scene"], e["variant"]) for _, r in runs for e in r["episodes"]})
    for scene, variant in cells:
        for name, r in runs:
            for e in r["episodes"]:
                if (e["scene"], e["variant"]) != (scene, variant):
                    continue
                c = e["cycle_ms"]
                out.append(f"| {scene} | {variant} | `{name}` | {r['date']} | {r['load_before'][0]:.1f} -> "
                           f"{r['load_after'][0]:.1f} | {e['episodes']} | {c['mean']:.1f} | {c['p95']:.1f} | "
                           f"{c['max']:.1f} | {e['stage_ms_p95']['replan']:.1f} | {e['deadline_misses']}/{e['cycles']} | "
                           f"{e['reached_goal']} | {e['collisions']} |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", default=",".join(PANDA_SCENES),
                   help="comma-separated scene names or files (missing ones are skipped)")
    p.add_argument("--variants", default="workspace,exact",
                   help="comma-separated loop variants; 'exact-balls' = variant exact with model exact-balls")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--p-max", type=float, default=0.05)
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "realtime.json"))
    p.add_argument("--table", nargs="+", metavar="FILE", help="print the episodes of these results files and stop")
    a = p.parse_args(argv)
    if a.table:
        print(table(a.table))
        return 0
    scenes = []
    for name in a.scenes.split(","):
        path = Path(name) if Path(name).is_file() else ROOT / "scenes" / f"{name}.yaml"
        if path.is_file():
            scenes.append(path)
        else:
            print(f"skipping {name}: no scene file")
    res = {"date": time.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.machine()} python "
           f"{platform.python_version()}, {os.cpu_count()} cores", "load_before": os.getloadavg(),
           "command": "python bench/bench_realtime.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "mode": "realtime", "episodes": [], "models": []}
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    for sc in scenes:
        res["models"].append(model_costs(sc, p_max=a.p_max))
        for v in a.variants.split(","):
            res["episodes"].append(episodes(sc, v.strip(), seeds, a.seconds, a.p_max))
    res["load_after"] = os.getloadavg()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1, default=float))
    print(f"\n{'scene':16s} {'variant':9s} {'eps':>4s} {'cycle mean':>10s} {'p95':>7s} {'max':>7s} {'misses':>9s} "
          f"{'goal':>5s} {'coll':>5s}")
    for e in res["episodes"]:
        c = e["cycle_ms"]
        print(f"{e['scene']:16s} {e['variant']:9s} {e['episodes']:4d} {c['mean']:8.1f}ms {c['p95']:5.1f}ms "
              f"{c['max']:5.1f}ms {e['deadline_misses']:4d}/{e['cycles']:<4d} {e['reached_goal']:5d} {e['collisions']:5d}")
    for m in res["models"]:
        print(m["scene"], {k: round(v, 2) for k, v in m["us_per_config"].items()}, m["field_vs_coal"])
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
