"""Any-arm benchmark (issue 20): mesh robots from example-robot-data in bin scenes.

    .venv/bin/python bench/bench_arms.py [--scenes ur5_bins xarm7_bins z1_bins] [--test 5000] [--pairs 10]
        [--n-initial N --rounds R --allowance A]   # a smaller training budget than the scenes'
        [--mesh-tolerance M] [--gamma G]           # the meshes' tight cover (0: the coarse one), the kernel
        [--hybrid [TARGET ...]]                    # also the hybrid exact mode, band answered by the exact balls

Per scene, in one run: the robot's ball cover (balls, radii, the largest per-ball bound and the
measured over-approximation of its mesh covers, and the cover's own labels against coal on the
meshes, which are the labels of the exact ball checker on that cover, the strongest baseline); the
scene's workspace model trained with its own settings (seeded) and scored on held-out uniform
configurations against coal on the meshes (accuracy, collision recall); batched and single-state
query cost of the model, the exact ball checker and coal on the same configurations, in interleaved
passes (the ratio is what counts; the machine is shared); RRTConnect on seeded start/goal pairs with
the model and with the exact ball checker behind the OMPL adapters and on coal, solve and end-to-end
times (``bench_planning.plan_runs``), every returned path verified on the meshes (and repaired where
needed). Writes bench/results/arms.json (``--out``). ``--inflation``: the ceiling of any
cover that reaches ``delta`` beyond the meshes (coal distances), ``--self-collision``: the covers'
self-collision check against coal. ``--hybrid``: also the model in its hybrid exact mode
(:class:`~fastron_ompl.models.hybrid.HybridChecker`, the band answered by ``band_checker(...,
"exact-balls")``, calibrated on separate held-out configurations against the exact ball checker's
labels, not coal's: where the cover disagrees with coal the band cannot help), scored and timed
beside the others.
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

from bench_model import per_config_us  # noqa: E402
from bench_planning import make_pairs, paired_median, plan_runs, summarize_runs  # noqa: E402
from ompl import util as ou  # noqa: E402

from fastron_ompl.geometry.balls import ball_chain, ball_tree, mesh_ball_cover, mesh_tight_cover  # noqa: E402
from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.geometry.exact_balls import ExactBallChecker  # noqa: E402
from fastron_ompl.models.hybrid import HybridChecker, band_checker  # noqa: E402
from fastron_ompl.models.training import train_model  # noqa: E402
from fastron_ompl.ompl_adapters import GroundTruthModel  # noqa: E402
from fastron_ompl.world.scene import load_scene, scenes_dir  # noqa: E402


def cover_report(robot, exact, settings, Q, y):
    """Balls of the robot's cover and the cover's own labels against coal (``y``) on ``Q``: the exact
    ball checker ``exact`` of the workspace model's cover (the base's status from coal). With
    ``settings.mesh_tolerance > 0`` the cover is the two-level tree (:func:`ball_tree`): its leaves
    (primitive chains and the meshes' tight covers) decide, the parents only prune."""
    spacing, tol = settings.ball_spacing, settings.mesh_tolerance
    meshes = [p for p in robot.primitives if p.shape == "mesh" and p.joint > 0]
    if tol > 0:
        r, par = ball_tree(robot, spacing, tol)[2:]
        covers = [mesh_tight_cover(p, tol) for p in meshes]
    else:
        r, par = ball_chain(robot, spacing)[2], np.full(len(exact.cover_[2]), -1)
        covers = [mesh_ball_cover(p, spacing) for p in meshes]
    leaf = ~np.isin(np.arange(len(r)), par)
    assert exact.n_balls == int(leaf.sum()), "the exact checker's cover is the model's leaves"
    hit = exact.collides(Q)
    coll = y == 1
    return {"balls": int(len(r)), "leaf_balls": int(leaf.sum()), "parents": int(np.sum(np.isin(np.arange(len(r)), par))),
            "radii": int(len(np.unique(r))), "mesh_links": len(meshes), "mesh_tolerance_mm": 1e3 * tol,
            "max_bound_mm": 1e3 * max((c.bound for c in covers), default=0.0),
            "max_overapprox_mm": 1e3 * max((c.overapprox for c in covers), default=0.0),
            "per_mesh": [{"name": p.name, "balls": int(len(c.radii)), "bound_mm": 1e3 * c.bound,
                          "overapprox_mm": 1e3 * c.overapprox} for p, c in zip(meshes, covers)],
            "accuracy": float(np.mean(hit == coll)), "recall": float(np.mean(hit[coll])) if coll.any() else None,
            "false_positive_rate": float(np.mean(hit[~coll])) if (~coll).any() else None}


def inflation_report(name, n, seed, deltas_mm=(0, 1, 2, 3, 5, 8, 10, 15, 20, 30)):
    """What a cover's over-approximation costs at best: the labels of the arm's meshes grown
    uniformly by ``delta`` (coal's distance of the moving links to the obstacles below ``delta``)
    against coal's labels on ``n`` uniform configurations -- the ceiling of any cover that reaches
    ``delta`` beyond the meshes everywhere."""
    import pinocchio as pin

    scene = load_scene(scenes_dir() / f"{name}.yaml")
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    Q = robot.sample_uniform(n, np.random.default_rng(seed + 1))
    y = gt.labels(Q) == 1
    moving = np.repeat(gt.prim_joint > 0, gt.n_obs)
    D = np.empty(n)
    for i, q in enumerate(Q):
        pin.computeDistances(gt._model, gt._data, gt._gm, gt._gd, q)
        D[i] = min(r.min_distance for r, m in zip(gt._gd.distanceResults[:gt.n_prim * gt.n_obs], moving) if m)
    rows = [{"delta_mm": d, "accuracy": float(np.mean((D < 1e-3 * d) == y)),
             "false_positive_rate": float(np.mean((D < 1e-3 * d) & ~y))} for d in deltas_mm]
    print(f"{name} inflation: " + ", ".join(f"{r['delta_mm']} mm {r['accuracy']:.4f}" for r in rows), flush=True)
    return {"scene": name, "n": n, "colliding": float(y.mean()), "rows": rows}


def self_collision_report(names, n, seed, spacing=0.02):
    """Per robot: share of uniform configurations that self-collide on coal (meshes), and the
    ball-cover check's recall, agreement and cost on the same configurations."""
    from fastron_ompl.geometry.robot import Robot
    from fastron_ompl.models.workspace import SelfCheck
    from fastron_ompl.world.scene import scene_from_dict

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


def hybrid_report(scene, robot, model, exact, Qt, yt, seed, targets, n_calibration=3000):
    """The model in hybrid exact mode, the band answered by ``band_checker(..., "exact-balls")``: the
    same tight cover as ``exact`` (the scene's ``mesh_tolerance``, the base from coal), checked here.
    The band is calibrated on ``n_calibration`` held-out configurations (not the test set) against the
    band checker's own labels -- the ones the model learns: where the cover itself disagrees with coal
    (its false alarms within the tolerance) routing cannot help, so coal's labels would only widen
    the band there. Scored against coal on the meshes on the test set ``Qt``, ``yt``; one band per target."""
    checker = band_checker(scene, robot, "exact-balls")
    same = (isinstance(checker, ExactBallChecker) and checker.n_balls == exact.n_balls
            and checker.mesh_tolerance == exact.mesh_tolerance and checker.cover_tolerance_ == exact.cover_tolerance_
            and (checker._base_checker is None) == (exact._base_checker is None))
    if not same:
        raise AssertionError("band_checker(..., 'exact-balls') is not the exact ball checker of the model's cover")
    Qc = robot.sample_uniform(n_calibration, np.random.default_rng(seed + 2))
    yc, coll, pe = checker.labels(Qc), yt == 1, np.where(exact.collides(Qt), 1, -1)
    hybrids, outs = [], []
    for target in targets:
        hybrid = HybridChecker(model, checker).calibrate(Qc, yc, target=target)
        p = hybrid.predict(Qt)
        outs.append({"target": target, "n_calibration": n_calibration, "lo": hybrid.lo, "hi": hybrid.hi,
                     "routed_share": hybrid.routed_share, "accuracy": float(np.mean(p == yt)),
                     "recall": float(np.mean(p[coll] == 1)), "specificity": float(np.mean(p[~coll] == -1)),
                     "agreement_with_exact": float(np.mean(p == pe))})
        hybrid.n_queries = hybrid.n_routed = 0      # the timing passes count again
        hybrids.append(hybrid)
    return hybrids, outs


def bench_scene(name, n_test, n_pairs, time_limit, seed, budget=None, hybrid_targets=None):
    scene = load_scene(scenes_dir() / f"{name}.yaml")
    if budget:
        scene.model = dataclasses.replace(scene.model, **budget)
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    Qt = robot.sample_uniform(n_test, np.random.default_rng(seed + 1))
    yt = gt.labels(Qt)
    t = time.perf_counter()
    # the strongest baseline: the exact check of the model's own cover, the base's status from coal
    exact = ExactBallChecker.from_scene(scene, robot, base=gt)
    exact_build_s = time.perf_counter() - t
    cover = cover_report(robot, exact, scene.model, Qt, yt)
    cover["seconds"] = time.perf_counter() - t
    cover["exact_build_s"] = exact_build_s
    print(f"{name}: cover {cover['balls']} balls ({cover['leaf_balls']} leaves, {cover['radii']} radii), "
          f"bound {cover['max_bound_mm']:.1f} mm, "
          f"measured {cover['max_overapprox_mm']:.1f} mm; exact ball checker acc {cover['accuracy']:.4f} "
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
           "train_s": train_s, "labels": int(model.n_labels_), "label_source": model.label_source_,
           "n_balls": int(model.n_balls), "cover": cover,
           "model_settings": dataclasses.asdict(scene.model),     # the scene's, overrides applied
           "saturated_radii_mm": [1e3 * r for r in model.saturation()]}
    checkers = [("model", model.collides), ("exact", exact.collides), ("coal", gt.collides)]
    if hybrid_targets:
        hybrids, row["hybrid"] = hybrid_report(scene, robot, model, exact, Qt, yt, seed, hybrid_targets)
        for i, (hybrid, h) in enumerate(zip(hybrids, row["hybrid"])):
            checkers.insert(1 + i, (f"hybrid{i}", hybrid.collides))
            print(f"{name}: hybrid (target {h['target']}) acc {h['accuracy']:.4f} recall {h['recall']:.4f}, "
                  f"routed {100 * h['routed_share']:.2f} %", flush=True)
    # query cost, same configurations, same run: the model, the exact ball checker, coal
    Qs = Qt[:2000]
    model.collides(Qs[:10])
    exact.collides(Qs[:10])
    # passes interleaved, the best of each kept: a burst of load on the shared machine then hits
    # every checker alike instead of one of them
    for key, _ in checkers:
        row[f"{key}_us"] = row[f"{key}_single_us"] = np.inf
    for _ in range(3):
        for key, f in checkers:
            row[f"{key}_us"] = min(row[f"{key}_us"], per_config_us(f, Qs, repeat=1))
            row[f"{key}_single_us"] = min(row[f"{key}_single_us"],
                                          per_config_us(lambda Z, f=f: [f(z[None]) for z in Z], Qs[:300], repeat=1))
    for key in ("", "_single"):
        row[f"speedup{key}"] = row[f"coal{key}_us"] / row[f"model{key}_us"]
        row[f"exact_speedup{key}"] = row[f"coal{key}_us"] / row[f"exact{key}_us"]
        for i, h in enumerate(row.get("hybrid", [])):
            h[f"us{key}"] = row.pop(f"hybrid{i}{key}_us")
            h[f"speedup{key}"] = row[f"coal{key}_us"] / h[f"us{key}"]
    for h, hybrid in zip(row.get("hybrid", []), hybrids if hybrid_targets else []):
        h["routed_share_timed"] = hybrid.routed_share     # over the timing passes (batched and single-state)
    print(f"{name}: model acc {row['accuracy']:.4f} recall {row['recall']:.4f} ({row['support']} support, "
          f"{train_s:.0f} s); batched model {row['model_us']:.1f}, exact balls {row['exact_us']:.1f}, coal "
          f"{row['coal_us']:.1f} us ({row['speedup']:.1f}x, {row['exact_speedup']:.1f}x); single "
          f"{row['model_single_us']:.1f}, {row['exact_single_us']:.1f}, {row['coal_single_us']:.1f} us "
          f"({row['speedup_single']:.1f}x, {row['exact_speedup_single']:.1f}x)", flush=True)
    # RRTConnect with the model and with the exact ball checker (batched motion validator; every path
    # verified on the meshes, repaired where needed) and on coal (OMPL's discrete motion validator)
    p_max = 0.05
    pairs, rejected = make_pairs(scene, robot, gt, [model, exact], p_max, n_pairs, np.random.default_rng(seed))
    variants = {"fastron": (model, True), "exact_balls": (exact, True), "coal": (GroundTruthModel(gt), False)}
    runs = plan_runs(robot, gt, pairs, variants, planner="RRTConnect", time_limit=time_limit, seed=seed,
                     p_max=p_max, label=name)
    plan_summary = {v: summarize_runs([x for x in runs if x["variant"] == v]) for v in variants}
    for v in ("fastron", "exact_balls"):
        plan_summary[v]["coal_over_it_solve_median_paired"] = paired_median(runs, "RRTConnect", "time", "coal", v)
        plan_summary[v]["coal_over_it_end_to_end_median_paired"] = paired_median(runs, "RRTConnect", "end_to_end",
                                                                                 "coal", v)
    f, c = plan_summary["fastron"]["time"], plan_summary["coal"]["time"]
    plan_summary["speedup_median"] = c["median"] / f["median"]
    plan_summary["speedup_end_to_end_median"] = (plan_summary["coal"]["end_to_end"]["median"]
                                                 / plan_summary["fastron"]["end_to_end"]["median"])
    plan_summary["model_rejected_free_states"] = rejected
    row["planning"] = plan_summary
    print(f"{name}: RRTConnect " + "; ".join(
        f"{v} {plan_summary[v]['solved']}/{len(pairs)} solved, {plan_summary[v]['verified']} verified "
        f"({plan_summary[v]['verified_before_repair']} before repair), median solve "
        f"{plan_summary[v]['time']['median'] * 1e3:.0f} ms, end to end {plan_summary[v]['end_to_end']['median'] * 1e3:.0f} ms"
        for v in variants), flush=True)
    row["runs"] = runs
    return row


def _source(out, path, paths) -> str:
    return (f"Source: `{path}`, {out['date']}, load {out['load_before'][0]:.1f} -> {out['load_after'][0]:.1f}; "
            f"table by `.venv/bin/python bench/bench_arms.py --table {' '.join(paths)}`.")


def print_tight_table(outs, paths) -> None:
    """The tables of the scenes' runs with tight covers (``mesh_tolerance > 0``), one file or several:
    the checkers (cover, accuracy and cost of the model and of the exact ball checker against coal),
    then RRTConnect with each (solve and end to end)."""
    print()
    for out, path in zip(outs, paths):
        print(_source(out, path, paths))
    print()
    print("| scene | DOF | colliding | balls: leaves + parents (radii) | tolerance / measured over-approx. | "
          "exact balls acc / recall | model acc / recall | batched us: model / exact balls / coal | "
          "coal / model, coal / exact balls | one state per call us: model / exact balls / coal | "
          "coal / model, coal / exact balls |")
    print("|---" * 11 + "|")
    def label(out, r):          # a kernel or tolerance override, another seed name themselves beside the scene
        over, seed = out.get("budget_override", {}), out.get("seed", 0)
        g, tol = over.get("gamma"), over.get("mesh_tolerance")
        notes = ([f"gamma {g:g}"] if g is not None else []) + ([f"{1e3 * tol:g} mm"] if tol is not None else []) \
            + ([f"seed {seed}"] if seed else [])
        return f"`{r['scene']}`" + (f" ({', '.join(notes)})" if notes else "")

    rows = [(label(out, r), r) for out in outs for r in out["scenes"]]
    for name, r in rows:
        c = r["cover"]
        timing = []
        for key in ("", "_single"):
            if f"exact{key}_us" in r:
                timing += [f"{r[f'model{key}_us']:.1f} / {r[f'exact{key}_us']:.1f} / {r[f'coal{key}_us']:.1f}",
                           f"{r[f'speedup{key}']:.1f}x, {r[f'exact_speedup{key}']:.1f}x"]
            else:                                   # runs before the exact checker was timed
                timing += [f"{r[f'model{key}_us']:.1f} / not recorded / {r[f'coal{key}_us']:.1f}"
                           if f"model{key}_us" in r else "not recorded", f"{r[f'speedup{key}']:.1f}x, not recorded"]
        print(f"| {name} | {r['dof']} | {100 * r['colliding']:.1f} % | {c['leaf_balls']} + {c['parents']} "
              f"({c['radii']}) | {c['mesh_tolerance_mm']:.0f} / {c['max_overapprox_mm']:.1f} mm | "
              f"{100 * c['accuracy']:.2f} % / {100 * c['recall']:.0f} % | {100 * r['accuracy']:.2f} % / "
              f"{100 * r['recall']:.2f} % | " + " | ".join(timing) + " |")
    if any("hybrid" in r for _, r in rows):
        print_hybrid_table(rows)
    print()
    print(f"RRTConnect on {outs[0]['pairs']} seeded start/goal pairs per scene ({outs[0]['time_limit']:.0f} s per solve; "
          f"an unsolved run counts as that): solve is OMPL's planner only, end to end the whole `plan` call "
          f"(set-up, solve, simplify, verification on the meshes at 5x the resolution, repair); coal / variant "
          f"are medians over the pairs of the paired ratios. Same runs: " + "; ".join(
              f"`{path}` ({out['date']}, load {out['load_before'][0]:.1f} -> {out['load_after'][0]:.1f})"
              for out, path in zip(outs, paths)) + f"; table by `.venv/bin/python bench/bench_arms.py --table "
          f"{' '.join(paths)}`.")
    print()
    print("| scene | variant | solved | verified before / after repair | solve median ms | end to end median ms | "
          "coal / variant, solve | coal / variant, end to end |")
    print("|---" * 8 + "|")
    for name, r in rows:
        pl = r["planning"]
        for v in ("fastron", "exact_balls", "coal"):
            if v not in pl:
                continue
            x = pl[v]
            e2e = f"{x['end_to_end']['median'] * 1e3:.0f}" if "end_to_end" in x else "not recorded"
            ratios = (f"{x['coal_over_it_solve_median_paired']:.1f}x | {x['coal_over_it_end_to_end_median_paired']:.1f}x"
                      if "coal_over_it_solve_median_paired" in x else ("- | -" if v == "coal" else
                                                                      f"{pl['speedup_median']:.1f}x (medians) | not recorded"))
            print(f"| {name} | {v.replace('_', ' ')} | {x['solved']}/{x['runs']} | "
                  f"{x['verified_before_repair']} / {x['verified']} | {x['time']['median'] * 1e3:.0f} | {e2e} | {ratios} |")


def print_hybrid_table(rows) -> None:
    """The model in hybrid exact mode (``--hybrid``) beside the model alone and the exact ball checker,
    all against coal on the meshes on the same test set, timed in the same interleaved passes."""
    print()
    print("| scene | band target | routed to the band: test / timed | hybrid acc / recall | model acc / recall | "
          "exact balls acc / recall | batched us: hybrid / model / coal | coal / hybrid | "
          "one state per call us: hybrid / model / coal | coal / hybrid, one state per call |")
    print("|---" * 10 + "|")
    for name, r in rows:
        if "hybrid" not in r:
            continue
        c = r["cover"]
        for h in ([r["hybrid"]] if isinstance(r["hybrid"], dict) else r["hybrid"]):
            hus, hsingle = h.get("us", r.get("hybrid_us")), h.get("us_single", r.get("hybrid_single_us"))
            print(f"| {name} | {h['target']:g} | {100 * h['routed_share']:.2f} % / {100 * h['routed_share_timed']:.2f} % | "
                  f"{100 * h['accuracy']:.2f} % / {100 * h['recall']:.2f} % | {100 * r['accuracy']:.2f} % / "
                  f"{100 * r['recall']:.2f} % | {100 * c['accuracy']:.2f} % / {100 * c['recall']:.2f} % | "
                  f"{hus:.1f} / {r['model_us']:.1f} / {r['coal_us']:.1f} | {h['speedup']:.1f}x | "
                  f"{hsingle:.1f} / {r['model_single_us']:.1f} / {r['coal_single_us']:.1f} | "
                  f"{h['speedup_single']:.1f}x |")


def print_tables(out, path) -> None:
    """The BENCHMARKS.md table of a results file (the scenes' run, the self-collision report, or the
    uniform-inflation ceiling)."""
    src = (f"Source: `{path}`, {out['date']}, load {out['load_before'][0]:.1f} -> {out['load_after'][0]:.1f}; "
           f"table by `.venv/bin/python bench/bench_arms.py --table {path}`.")
    print(f"\n{src}\n")
    if out.get("scenes") and "rows" in out["scenes"][0]:
        deltas = [r["delta_mm"] for r in out["scenes"][0]["rows"]]
        print("| scene | colliding | " + " | ".join(f"{d} mm" for d in deltas) + " |")
        print("|---" * (2 + len(deltas)) + "|")
        for sc in out["scenes"]:
            print(f"| `{sc['scene']}` | {100 * sc['colliding']:.1f} % | "
                  + " | ".join(f"{100 * r['accuracy']:.2f} %" for r in sc["rows"]) + " |")
        return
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
    ap.add_argument("--gamma", type=float, help="override the scenes' model.gamma (1/m^2)")
    ap.add_argument("--mesh-tolerance", type=float, dest="mesh_tolerance",
                    help="override the scenes' model.mesh_tolerance (m; 0: the coarse cover of 24 balls per mesh)")
    ap.add_argument("--hybrid", nargs="*", type=float, default=None, metavar="TARGET",
                    help="also the model in hybrid exact mode, its band answered by the exact ball checker "
                         "and calibrated to each TARGET agreement with that checker outside it (default 0.999)")
    ap.add_argument("--self-collision", nargs="*", dest="self_robots",
                    help="only the self-collision report for these robots (default ur5 xarm7 z1), to "
                         "bench/results/arms_self.json")
    ap.add_argument("--inflation", nargs="*", dest="inflation",
                    help="only the uniform-inflation ceiling for these scenes (default the three), to "
                         "bench/results/arms_inflation.json")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "arms.json"))
    ap.add_argument("--table", nargs="+", metavar="JSON", default=None,
                    help="print the tables of results files (arms.json, arms_self.json; no run)")
    args = ap.parse_args(argv)
    if args.table:
        outs = [json.loads(Path(path).read_text()) for path in args.table]
        tight = [i for i, o in enumerate(outs) if o.get("scenes") and "leaf_balls" in o["scenes"][0].get("cover", {})]
        if tight:                                   # the tight-cover runs: one table over their files
            print_tight_table([outs[i] for i in tight], [args.table[i] for i in tight])
        for i, (out, path) in enumerate(zip(outs, args.table)):
            if i not in tight:
                print_tables(out, path)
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
    if args.inflation is not None:
        load0 = os.getloadavg()
        rows = [inflation_report(s, min(args.test, 2000), args.seed) for s in (args.inflation or args.scenes)]
        out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": platform.platform(),
               "load_before": load0, "load_after": os.getloadavg(), "scenes": rows}
        f = Path(args.out).with_name("arms_inflation.json")
        f.write_text(json.dumps(out, indent=1))
        print(f"wrote {f}")
        return 0
    budget = {k: getattr(args, k) for k in ("n_initial", "rounds", "allowance", "mesh_tolerance", "gamma")
              if getattr(args, k) is not None}
    t0 = time.time()
    load0 = os.getloadavg()
    rows = []
    for s in args.scenes:
        targets = None if args.hybrid is None else (args.hybrid or [0.999])
        rows.append(bench_scene(s, args.test, args.pairs, args.time, args.seed, budget, targets))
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
