"""Label efficiency of the shift (issue 18, item 5): labels per cycle for 99 % accuracy, the dynamic
workspace model (rigid per-obstacle distance tables) against the report's C-space Fastron with
Gaussian exploitation.

What is compared:

- **Distance field** (:class:`~fastron_ompl.probabilistic.distance_field.TrackedDistanceModel`): one signed
  distance table per moving obstacle in its own frame, posed every cycle at the obstacle's pose (the
  report's IK shift with ``J = I``). It spends **0 labels per cycle**: nothing is relabelled while an
  obstacle keeps its shape. Scored posed at the true poses, and at the UKF-tracked poses of
  :class:`~fastron_ompl.tracking.worlds.TrackedWorld` (the mean pose; and with the tracker's covariance,
  ``P > 0.5``), one tracker seed per C-space seed.
- **C-space Fastron, Gaussian exploitation** (:class:`~fastron_ompl.dynamic.updater.DynamicUpdater`, the
  report's baseline heuristic): trained at t = 0 by the scene's static active learning
  (:func:`~fastron_ompl.dynamic.updater.initial_model`, one model per seed shared by every speed and
  budget: the world at t = 0 is the same at every speed), then one cycle per ``dt`` against the
  true world, on a ladder of budgets (new labels per cycle; the support set is re-labelled on top,
  counted in the labels spent).

Obstacles orbit the robot's base as in ``bench_dynamic.py`` (its ``scene_with_motion``), at each
speed. After every cycle both models are scored against coal at the true poses of that time on one
fixed uniform test set (accuracy and collision recall). Per speed the answer is the smallest budget
whose seed-mean accuracy, averaged over the cycles, reaches the target (else "not reached", with
the best accuracy on the ladder), next to the field's accuracy at 0 labels.

Output: ``bench/results/label_efficiency.json``; ``--table`` prints the markdown table from it.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_label_efficiency.py
    .venv/bin/python bench/bench_label_efficiency.py --table
"""
from __future__ import annotations

import argparse
import copy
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

from bench_dynamic import scene_with_motion  # noqa: E402

from fastron_ompl.dynamic.updater import CycleSettings, DynamicUpdater, initial_model, make_world, score  # noqa: E402
from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.probabilistic.distance_field import Instance, TrackedDistanceModel  # noqa: E402
from fastron_ompl.tracking.worlds import TruthWorld  # noqa: E402

RESULTS = ROOT / "bench" / "results"
DEFAULTS = {   # scene -> (budget ladder, test-set size); sized for <= 25 min on the shared 2-core machine
    "panda_moving": ([100, 400, 1600, 6400], 2000),
    "planar_2dof_moving": ([100, 400, 1600, 3200], 5000),
}


class _Decisions:
    """A posed distance field as a classifier (``predict`` in the labels' +1 / -1), for ``score``."""

    def __init__(self, collides):
        self.collides = collides

    def predict(self, Q):
        return np.where(self.collides(Q), 1, -1)


def field_runs(scene, robot, Qt, labels, times, seeds, log):
    """Accuracy / recall per cycle of the distance field at 0 labels: at t = 0 (``labels[0]``: the
    cover's own slack, no motion yet), then per cycle at the true poses, at the tracked mean poses
    and at the tracked poses with covariance (``P > 0.5``), one tracker seed each. ``started``
    marks the cycles at which every track has started (before, the tracker answers the last
    observation with a covariance growing at ``UNKNOWN_SPEED``)."""
    t0 = time.perf_counter()
    field = TrackedDistanceModel(robot, scene.obstacles, margin=scene.model.label_margin)
    build_s = time.perf_counter() - t0
    static = score(_Decisions(field.exact_at(scene.obstacle_poses(0.0)).collides), Qt, labels[0])
    curves = {"true": [[score(_Decisions(field.exact_at(scene.obstacle_poses(t)).collides), Qt, y)
                        for t, y in zip(times[1:], labels[1:])]],
              "tracked": [], "tracked_cov": [], "started": []}
    for seed in seeds:
        world = make_world(scene, "tracker", np.random.default_rng([seed, 18]))
        mean, cov, started = [], [], []
        for t, y in zip(times[1:], labels[1:]):
            world.advance(t)
            st = world.state(t)
            mean.append(score(_Decisions(field.exact_at(st.poses).collides), Qt, y))
            cov.append(score(_Decisions(field.at([Instance(k, st.poses[k], st.covs[k]) for k in field.moving]).collides),
                             Qt, y))
            started.append(all(tr.initialized for tr in world.tracker.tracks.values()))
        curves["tracked"].append(mean)
        curves["tracked_cov"].append(cov)
        curves["started"].append(started)
    out = {"build_s": build_s, "labels_per_cycle": 0, "static": static, "curves": curves}
    for key in ("true", "tracked", "tracked_cov"):
        A = np.array([[c["accuracy"] for c in r] for r in curves[key]])
        R = np.array([[c["recall"] for c in r] for r in curves[key]])
        out[key] = {"accuracy": float(A.mean()), "recall": float(np.nanmean(R)),
                    "worst_cycle_accuracy": float(A.mean(axis=0).min())}
        if key != "true":
            on = np.array(curves["started"])
            out[key]["started_share"] = float(on.mean())
            out[key]["accuracy_started"] = float(A[on].mean()) if on.any() else float("nan")
            out[key]["recall_started"] = float(np.nanmean(R[on])) if on.any() else float("nan")
    log(f"  field: build {build_s:.1f} s; accuracy at t = 0 {static['accuracy']:.4f}, true {out['true']['accuracy']:.4f} "
        f"tracked {out['tracked']['accuracy']:.4f} ({out['tracked']['accuracy_started']:.4f} once started) "
        f"tracked+cov {out['tracked_cov']['accuracy']:.4f} ({out['tracked_cov']['accuracy_started']:.4f}); "
        f"recall true {out['true']['recall']:.4f} tracked {out['tracked']['recall']:.4f}")
    return out


def gaussian_runs(scene, robot, bases, Qt, labels, budgets, cycles, dt, sigma, log):
    out = []
    for seed, base in bases.items():
        for budget in budgets:
            model = copy.deepcopy(base)
            checker = GroundTruthChecker.from_scene(scene, robot, t=0.0)
            upd = DynamicUpdater(model, robot, checker, TruthWorld.from_scene(scene), "gaussian",
                                 CycleSettings(allowance=budget, sigma=sigma, exploration=scene.model.exploration),
                                 np.random.default_rng([seed, budget, 7]))
            acc, rec, spent, secs = [], [], [], []
            for c in range(cycles):
                rep = upd.step(c * dt, dt)
                s = score(model, Qt, labels[c + 1])
                acc.append(s["accuracy"])
                rec.append(s["recall"])
                spent.append(rep.n_labels)
                secs.append(rep.total_seconds)
            out.append(dict(seed=seed, budget=budget, accuracy=acc, recall=rec, labels=spent, cycle_s=secs,
                            support=rep.n_support))
            log(f"  gaussian seed {seed} budget {budget}: accuracy {np.mean(acc):.4f} (worst {np.min(acc):.4f}) "
                f"recall {np.nanmean(rec):.4f}, {np.mean(spent):.0f} labels/cycle, {np.mean(secs) * 1e3:.0f} ms/cycle")
    return out


def run_scene(name, speeds, omega, budgets, seeds, cycles, dt, n_test, sigma, log, max_support=None):
    times = [0.0] + [(c + 1) * dt for c in range(cycles)]
    scene0 = scene_with_motion(name, speeds[0], omega)
    if max_support is not None:         # the C-space model's capacity (the scene's by default)
        scene0.model.max_support_points = max_support
    robot = scene0.build_robot()
    Qt = robot.sample_uniform(n_test, np.random.default_rng(12345))
    bases, train = {}, {}
    for seed in seeds:                 # the world at t = 0 does not depend on the speed
        checker = GroundTruthChecker.from_scene(scene0, robot, t=0.0)
        truth0 = checker.labels(Qt)
        t0 = time.perf_counter()
        bases[seed] = initial_model(scene0.model, robot, checker, np.random.default_rng(seed))
        train[seed] = dict(seconds=time.perf_counter() - t0, labels=int(bases[seed].n_labels_),
                           **score(bases[seed], Qt, truth0))
        log(f"{name} seed {seed}: trained in {train[seed]['seconds']:.1f} s, accuracy at t = 0 "
            f"{train[seed]['accuracy']:.4f}")
    cases = []
    for speed in speeds:
        log(f"{name} v = {speed} m/s")
        scene = scene_with_motion(name, speed, omega)
        truth = GroundTruthChecker.from_scene(scene, robot)
        labels = []
        for t in times:
            truth.set_poses(scene.obstacle_poses(t))
            labels.append(truth.labels(Qt))
        cases.append(dict(speed=speed, colliding=float(np.mean(np.concatenate(labels) == 1)),
                          field=field_runs(scene, robot, Qt, labels, times, seeds, log),
                          gaussian=gaussian_runs(scene, robot, bases, Qt, labels, budgets, cycles, dt, sigma, log)))
    return dict(scene=name, budgets=budgets, test=n_test, max_support_points=scene0.model.max_support_points,
                train=train, cases=cases)


# ------------------------------------------------------------------------------------- report

def summary(res, target):
    """Rows: per scene and speed, the smallest budget reaching ``target`` (seed-mean accuracy,
    averaged over the cycles) and the field's accuracy at 0 labels."""
    rows = []
    for sc in res["scenes"]:
        for case in sc["cases"]:
            g = {}
            for b in sc["budgets"]:
                runs = [r for r in case["gaussian"] if r["budget"] == b]
                g[b] = dict(accuracy=float(np.mean([r["accuracy"] for r in runs])),
                            worst=float(np.min(np.mean([r["accuracy"] for r in runs], axis=0))),
                            recall=float(np.nanmean([r["recall"] for r in runs])),
                            labels=float(np.mean([r["labels"] for r in runs])),
                            ms=float(np.mean([r["cycle_s"] for r in runs]) * 1e3))
            reached = next((b for b in sc["budgets"] if g[b]["accuracy"] >= target), None)
            best = max(sc["budgets"], key=lambda b: g[b]["accuracy"])
            f = case["field"]
            rows.append(dict(scene=sc["scene"], speed=case["speed"], gaussian=g, reached=reached, best=best,
                             acc0=float(np.mean([v["accuracy"] for v in sc["train"].values()])),
                             field=f, field_reaches=f["true"]["accuracy"] >= target,
                             field_tracked_reaches=f["tracked"]["accuracy"] >= target))
    return rows


def tables(res, target) -> str:
    rows = summary(res, target)
    L = [f"Target: mean accuracy over the cycles >= {target:g} (uniform test set, coal at the true poses).",
         "",
         "| scene | speed m/s | Gaussian: smallest budget reaching the target (labels spent per cycle) | "
         "Gaussian best on the ladder: accuracy / recall (budget) | Gaussian at t = 0 | "
         "field, 0 labels, true poses: accuracy / recall (at t = 0) | field, tracked mean poses: accuracy / recall "
         "(once tracks started) | field, tracked with covariance, P > 0.5: accuracy (once started) | "
         "labels per cycle to the target, field : Gaussian |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        g, f = r["gaussian"], r["field"]
        top = max(g)
        if r["reached"] is not None:
            spent = f"{g[r['reached']]['labels']:.0f}"
            need = f"{r['reached']} ({spent})"
        else:
            spent = f"> {g[top]['labels']:.0f}"
            need = f"not reached at {top} ({g[top]['labels']:.0f})"
        ratio = f"**0 : {spent}**" if r["field_reaches"] else f"field below target at 0 labels : {spent}"
        b, tr, tc = r["best"], f["tracked"], f["tracked_cov"]
        L.append(f"| {r['scene']} | {r['speed']:g} | {need} | {g[b]['accuracy']:.4f} / {g[b]['recall']:.4f} ({b}) | "
                 f"{r['acc0']:.4f} | {f['true']['accuracy']:.4f} / {f['true']['recall']:.4f} "
                 f"({f['static']['accuracy']:.4f}) | {tr['accuracy']:.4f} / {tr['recall']:.4f} "
                 f"({tr['accuracy_started']:.4f} / {tr['recall_started']:.4f}) | "
                 f"{tc['accuracy']:.4f} ({tc['accuracy_started']:.4f}) | {ratio} |")
    L += ["", "Gaussian ladder (seed mean over cycles): accuracy / worst cycle / recall, labels spent per cycle, ms per cycle:",
          "", "| scene | speed m/s | budget | accuracy | worst cycle | recall | labels per cycle | ms per cycle |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for b, g in r["gaussian"].items():
            L.append(f"| {r['scene']} | {r['speed']:g} | {b} | {g['accuracy']:.4f} | {g['worst']:.4f} | "
                     f"{g['recall']:.4f} | {g['labels']:.0f} | {g['ms']:.0f} |")
    return "\n".join(L)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="*", default=list(DEFAULTS))
    p.add_argument("--speeds", nargs="*", type=float, default=[0.2, 0.5, 1.0])
    p.add_argument("--omega", type=float, default=0.0, help="spin rate of the orbiting obstacles (rad/s)")
    p.add_argument("--budgets", nargs="*", type=int, default=None, help="override every scene's budget ladder")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--cycles", type=int, default=30)
    p.add_argument("--dt", type=float, default=0.1)
    p.add_argument("--test", type=int, default=None, help="override the test-set size")
    p.add_argument("--sigma", type=float, default=0.1,
                   help="Gaussian exploitation std-dev (0.1: the tuned choice for Gaussian in bench_dynamic_eval)")
    p.add_argument("--max-support", type=int, default=None,
                   help="override the C-space model's max_support_points (default: the scene's)")
    p.add_argument("--target", type=float, default=0.99)
    p.add_argument("--out", default=str(RESULTS / "label_efficiency.json"))
    p.add_argument("--table", action="store_true", help="print the tables from --out")
    args = p.parse_args(argv)
    out = Path(args.out)
    if args.table:
        res = json.loads(out.read_text())
        print({k: v for k, v in res.items() if k != "scenes"})
        print(tables(res, args.target))
        return 0
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    scenes = []
    for name in args.scenes:
        budgets, n_test = DEFAULTS[name]
        scenes.append(run_scene(name, args.speeds, args.omega, args.budgets or budgets, list(range(args.seeds)),
                                args.cycles, args.dt, args.test or n_test, args.sigma,
                                lambda s: print(s, flush=True), args.max_support))
    res = dict(date=time.strftime("%Y-%m-%d"), machine=f"{platform.machine()} {platform.node()} {os.cpu_count()} cpus",
               load_before=load0, load_after=os.getloadavg(), wall_s=time.perf_counter() - t0,
               seeds=args.seeds, cycles=args.cycles, dt=args.dt, omega=args.omega, speeds=args.speeds,
               sigma=args.sigma, target=args.target,
               command="bench/bench_label_efficiency.py " + " ".join(sys.argv[1:] if argv is None else argv),
               scenes=scenes)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res))
    print(f"{len(scenes)} scenes in {res['wall_s']:.0f} s -> {out}", flush=True)
    print(tables(res, args.target))
    return 0


if __name__ == "__main__":
    sys.exit(main())
