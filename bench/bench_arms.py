"""Any-arm benchmark (issue 20): mesh robots from example-robot-data in bin scenes.

    .venv/bin/python bench/bench_arms.py [--scenes ur5_bins xarm7_bins z1_bins] [--test 5000] [--pairs 10]
        [--n-initial N --rounds R --allowance A]   # a smaller training budget than the scenes'

Per scene, in one run: the robot's ball cover (balls, radii, the largest per-ball bound and the
measured over-approximation of its mesh covers, and the cover's own labels against coal on the
meshes); the scene's workspace model trained with its own settings (seeded) and scored on held-out
uniform configurations against coal on the meshes (accuracy, collision recall); batched and
single-state query cost of the model and of coal on the same configurations (the ratio is what
counts; the machine is shared); RRTConnect on seeded start/goal pairs with the model behind the
OMPL adapters, every returned path verified on the meshes (and repaired where needed), against
RRTConnect on coal. Writes bench/results/arms.json.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from ompl import util as ou  # noqa: E402

from bench_model import per_config_us  # noqa: E402
from bench_planning import make_pairs, stats  # noqa: E402
from fastron_ompl.models.training import train_model  # noqa: E402
from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.ompl_adapters import GroundTruthModel  # noqa: E402
from fastron_ompl.world.scene import load_scene, scenes_dir  # noqa: E402
from fastron_ompl.geometry.balls import ball_chain, mesh_ball_cover  # noqa: E402
from fastron_ompl.planners.setup import plan  # noqa: E402




def cover_report(robot, gt, spacing, Q, y):
    """Balls of the robot's cover and the cover's own labels against coal (``y``) on ``Q``."""
    j, o, r = ball_chain(robot, spacing)
    meshes = [p for p in robot.primitives if p.shape == "mesh" and p.joint > 0]
    covers = [mesh_ball_cover(p, spacing) for p in meshes]
    base = gt.prim_joint == 0
    base_hit = bool(gt.pair_collisions(Q[:1])[:, base].any()) if base.any() else False
    hit = gt.ball_collisions(robot.points(Q, j, o), r).any(axis=1) | base_hit
    coll = y == 1
    return {"balls": int(len(r)), "radii": int(len(np.unique(r))), "mesh_links": len(meshes),
            "max_bound_mm": 1e3 * max((c.bound for c in covers), default=0.0),
            "max_overapprox_mm": 1e3 * max((c.overapprox for c in covers), default=0.0),
            "per_mesh": [{"name": p.name, "balls": int(len(c.radii)), "bound_mm": 1e3 * c.bound,
                          "overapprox_mm": 1e3 * c.overapprox} for p, c in zip(meshes, covers)],
            "accuracy": float(np.mean(hit == coll)), "recall": float(np.mean(hit[coll])) if coll.any() else None,
            "false_positive_rate": float(np.mean(hit[~coll])) if (~coll).any() else None}


def self_collision_report(names, n, seed, spacing=0.02):
    """Per robot: share of uniform configurations that self-collide on coal (meshes), and the
    ball-cover check's recall, agreement and cost on the same configurations."""
    from fastron_ompl.geometry.robot import Robot
    from fastron_ompl.world.scene import scene_from_dict
    from fastron_ompl.models.workspace import SelfCheck

    rows = []
    for name in names:
        s = scene_from_dict({"robot": {"name": name, "self_collision": True},
                             "problem": {"start": [0.0], "goal": [0.0]}}).robot
        robot = Robot.from_urdf(s.urdf, s.locked_joints, s.package_dirs, s.srdf, True, name)
        Q = robot.sample_uniform(n, np.random.default_rng(seed))
        gt = GroundTruthChecker(robot, [])
        y = gt.self_collides(Q)
        chk = SelfCheck(robot, spacing)
        b = chk.collides(Q)
        rows.append({"robot": name, "pairs": int(len(robot.self_pairs)), "unchecked_pairs": [
                         [robot.primitives[a].link, robot.primitives[b].link] for a, b in chk.unchecked_pairs],
                     "colliding": float(y.mean()),
                     "recall": float(b[y].mean()) if y.any() else None, "agreement": float(np.mean(b == y)),
                     "balls_us": per_config_us(chk.collides, Q), "coal_us": per_config_us(gt.self_collides, Q, 1)})
        print(f"self-collision {name}: {rows[-1]}", flush=True)
    return rows


def bench_scene(name, n_test, n_pairs, time_limit, seed, budget=None):
    scene = load_scene(scenes_dir() / f"{name}.yaml")
    if budget:
        scene.model = dataclasses.replace(scene.model, **budget)
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    Qt = robot.sample_uniform(n_test, np.random.default_rng(seed + 1))
    yt = gt.labels(Qt)
    t = time.perf_counter()
    cover = cover_report(robot, gt, scene.model.ball_spacing, Qt, yt)
    cover["seconds"] = time.perf_counter() - t
    print(f"{name}: cover {cover['balls']} balls ({cover['radii']} radii), bound {cover['max_bound_mm']:.1f} mm, "
          f"measured {cover['max_overapprox_mm']:.1f} mm; cover labels acc {cover['accuracy']:.4f} "
          f"recall {cover['recall']:.4f}", flush=True)
    t = time.perf_counter()
    model = train_model(scene.model, robot, gt, np.random.default_rng(seed),
                        focus=np.vstack([scene.start, scene.goal]), n_focus=100)
    train_s = time.perf_counter() - t
    p = model.predict(Qt)
    coll = yt == 1
    row = {"scene": name, "robot": scene.robot.name, "dof": robot.nq, "colliding": float(coll.mean()),
           "accuracy": float(np.mean(p == yt)), "recall": float(np.mean(p[coll] == 1)),
           "specificity": float(np.mean(p[~coll] == -1)), "support": int(model.n_support_),
           "train_s": train_s, "labels": int(model.n_labels_), "cover": cover}
    Qs = Qt[:2000]
    model.collides(Qs[:10])
    row["model_us"] = per_config_us(model.collides, Qs)
    row["coal_us"] = per_config_us(gt.collides, Qs, repeat=2)
    row["model_single_us"] = per_config_us(lambda Z: [model.collides(z[None]) for z in Z], Qs[:300])
    row["coal_single_us"] = per_config_us(lambda Z: [gt.collides(z[None]) for z in Z], Qs[:300])
    row["speedup"] = row["coal_us"] / row["model_us"]
    row["speedup_single"] = row["coal_single_us"] / row["model_single_us"]
    print(f"{name}: model acc {row['accuracy']:.4f} recall {row['recall']:.4f} ({row['support']} support, "
          f"{train_s:.0f} s); batched {row['model_us']:.1f} vs coal {row['coal_us']:.1f} us ({row['speedup']:.1f}x), "
          f"single {row['model_single_us']:.1f} vs {row['coal_single_us']:.1f} us ({row['speedup_single']:.1f}x)",
          flush=True)
    # RRTConnect with the model (verified on the meshes, repaired where needed) and on coal
    p_max = 0.05
    pairs, rejected = make_pairs(scene, robot, gt, model, p_max, n_pairs, np.random.default_rng(seed))
    runs = []
    for i, (qa, qb) in enumerate(pairs):
        for variant, m, batched in (("fastron", model, True), ("coal", GroundTruthModel(gt), False)):
            t0 = time.perf_counter()
            r = plan(robot, m, qa, qb, planner="RRTConnect", p_max=p_max, time_limit=time_limit,
                     seed=seed * 100003 + i, gt_checker=gt, batched_motion=batched)
            end_to_end = time.perf_counter() - t0      # what a user waits for: solve, simplify, verify, repair
            fv = r.first_verification
            runs.append({"pair": i, "variant": variant, "solved": r.solved,
                         "time": r.solve_time if r.solved else time_limit, "verified": r.verified,
                         "verified_before_repair": bool(fv and fv.valid), "repaired": r.repaired,
                         "end_to_end": end_to_end})
    plan_summary = {}
    for v in ("fastron", "coal"):
        rs = [x for x in runs if x["variant"] == v]
        solved = [x for x in rs if x["solved"]]
        plan_summary[v] = {"runs": len(rs), "solved": len(solved), "verified": sum(x["verified"] for x in solved),
                           "verified_before_repair": sum(x["verified_before_repair"] for x in solved),
                           "repaired": sum(x["repaired"] for x in solved), "time": stats([x["time"] for x in rs]),
                           "end_to_end": stats([x["end_to_end"] for x in rs])}
    f, c = plan_summary["fastron"]["time"], plan_summary["coal"]["time"]
    plan_summary["speedup_median"] = c["median"] / f["median"]
    plan_summary["speedup_end_to_end_median"] = (plan_summary["coal"]["end_to_end"]["median"]
                                                 / plan_summary["fastron"]["end_to_end"]["median"])
    plan_summary["model_rejected_free_states"] = rejected
    row["planning"] = plan_summary
    print(f"{name}: RRTConnect fastron {plan_summary['fastron']['solved']}/{len(pairs)} solved, "
          f"{plan_summary['fastron']['verified']} verified ({plan_summary['fastron']['verified_before_repair']} "
          f"before repair), median {f['median'] * 1e3:.0f} ms; coal {plan_summary['coal']['solved']} solved, "
          f"median {c['median'] * 1e3:.0f} ms ({plan_summary['speedup_median']:.1f}x)", flush=True)
    row["runs"] = runs
    return row


def print_tables(out, path) -> None:
    """The BENCHMARKS.md table of a results file (the scenes' run, or the self-collision report)."""
    src = (f"Source: `{path}`, {out['date']}, load {out['load_before'][0]:.1f} -> {out['load_after'][0]:.1f}; "
           f"table by `.venv/bin/python bench/bench_arms.py --table {path}`.")
    print(f"\n{src}\n")
    if "robots" in out:
        print("| robot | pairs checked | coal: self-colliding | ball covers: recall / agreement | "
              "cost, covers vs coal |")
        print("|---|---|---|---|---|")
        for r in out["robots"]:
            left = f" ({len(r['unchecked_pairs'])} left out)" if r.get("unchecked_pairs") else ""
            print(f"| {r['robot']} | {r['pairs']}{left} | {100 * r['colliding']:.2f} % | {100 * r['recall']:.1f} % / "
                  f"{100 * r['agreement']:.1f} % | {r['balls_us']:.2f} vs {r['coal_us']:.1f} us |")
        return
    print(f"| scene | DOF | colliding | balls (radii) | max bound / measured over-approx. | "
          f"cover labels acc / recall | "
          f"model acc / recall | batched model vs coal | single | RRTConnect ({out['pairs']} pairs): solved, verified "
          f"before repair | coal / model, solve | coal / model, end to end |")
    print("|---" * 12 + "|")
    for r in out["scenes"]:
        c, pl = r["cover"], r["planning"]
        e2e = f"{pl['speedup_end_to_end_median']:.1f}x" if "speedup_end_to_end_median" in pl else "not recorded"
        print(f"| `{r['scene']}` | {r['dof']} | {100 * r['colliding']:.1f} % | {c['balls']} ({c['radii']}) | "
              f"{c['max_bound_mm']:.0f} / {c['max_overapprox_mm']:.0f} mm | {100 * c['accuracy']:.2f} % / "
              f"{100 * c['recall']:.0f} % | {100 * r['accuracy']:.2f} % / {100 * r['recall']:.0f} % | "
              f"{r['model_us']:.1f} vs {r['coal_us']:.1f} us ({r['speedup']:.1f}x) | {r['speedup_single']:.1f}x | "
              f"{pl['fastron']['solved']}/{pl['fastron']['runs']}, {pl['fastron']['verified_before_repair']} | "
              f"{pl['speedup_median']:.1f}x | {e2e} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["ur5_bins", "xarm7_bins", "z1_bins"])
    ap.add_argument("--test", type=int, default=5000)
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--time", type=float, default=10.0, help="per-solve time limit, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-initial", type=int, dest="n_initial", help="override the scenes' model.n_initial")
    ap.add_argument("--rounds", type=int, help="override the scenes' model.rounds")
    ap.add_argument("--allowance", type=int, help="override the scenes' model.allowance")
    ap.add_argument("--self-collision", nargs="*", dest="self_robots",
                    help="only the self-collision report for these robots (default ur5 xarm7 z1), to "
                         "bench/results/arms_self.json")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "arms.json"))
    ap.add_argument("--table", nargs="+", metavar="JSON", default=None,
                    help="print the tables of results files (arms.json, arms_self.json; no run)")
    args = ap.parse_args(argv)
    if args.table:
        for path in args.table:
            print_tables(json.loads(Path(path).read_text()), path)
        return 0
    ou.setLogLevel(ou.LOG_ERROR)
    if args.self_robots is not None:
        load0 = os.getloadavg()
        rows = self_collision_report(args.self_robots or ["ur5", "xarm7", "z1"], 2000, args.seed)
        out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": platform.platform(),
               "load_before": load0, "load_after": os.getloadavg(), "n": 2000, "robots": rows}
        f = Path(args.out).with_name("arms_self.json")
        f.write_text(json.dumps(out, indent=1))
        print(f"wrote {f}")
        return 0
    budget = {k: getattr(args, k) for k in ("n_initial", "rounds", "allowance") if getattr(args, k) is not None}
    t0 = time.time()
    load0 = os.getloadavg()
    rows = []
    for s in args.scenes:
        rows.append(bench_scene(s, args.test, args.pairs, args.time, args.seed, budget))
        # written after every scene, so a long run leaves what it finished
        out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t0)), "machine": platform.platform(),
               "cpu_count": os.cpu_count(), "load_before": load0, "load_after": os.getloadavg(),
               "test": args.test, "pairs": args.pairs, "time_limit": args.time, "seed": args.seed,
               "budget_override": budget, "scenes": rows}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1))
        print(f"wrote {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
