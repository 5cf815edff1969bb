"""``fastron-ompl dynamic SCENE``: train at t0, then run per-cycle model updates among the scene's
moving obstacles (IK-shift or Gaussian exploitation) and print per-cycle accuracy, recall and cost."""
from __future__ import annotations

import time

import numpy as np

from fastron_ompl.dynamic.exploitation import HEURISTICS, TARGET_MODES
from fastron_ompl.dynamic.updater import (
    COST_KEYS,
    CycleSettings,
    DynamicUpdater,
    gt_check_seconds,
    initial_model,
    make_world,
    score,
)
from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.world.scene import load_scene


def add_arguments(p) -> None:
    p.add_argument("scene", help="scene YAML file with moving obstacles")
    p.add_argument("--cycles", type=int, default=50, help="update cycles (default 50)")
    p.add_argument("--dt", type=float, default=0.1, help="cycle period, s (default 0.1: 10 Hz)")
    p.add_argument("--t0", type=float, default=1.0, help="start time, s (tracker warm-up; default 1.0)")
    p.add_argument("--heuristic", choices=sorted(HEURISTICS), default="ik")
    p.add_argument("--world", choices=("truth", "tracker"), default="truth",
                   help="obstacle motion from the scene's truth or from the UKF tracker (default truth)")
    p.add_argument("--allowance", type=int, default=None, help="new labels per cycle (default: the scene's)")
    p.add_argument("--per-point", type=int, default=None, help="exploitation samples per support point (2*DOF)")
    p.add_argument("--sigma", type=float, default=None, help="exploitation std-dev, normalised (scene's)")
    p.add_argument("--exploration", type=float, default=None, help="exploration share (scene's)")
    p.add_argument("--target", choices=TARGET_MODES, default="centroid")
    p.add_argument("--shift", choices=("all", "sampled"), default="all")
    p.add_argument("--memory-cycles", type=int, default=0,
                   help="train on the new labels of the last k cycles again (default 0: none)")
    p.add_argument("--memory-relabel", action="store_true", help="re-label the memory every cycle (spends labels)")
    p.add_argument("--relabel-all", action="store_true",
                   help="re-label every support point, also those no moving obstacle can have changed")
    p.add_argument("--test", type=int, default=5000, help="uniform test configurations per cycle (default 5000)")
    p.add_argument("--seed", type=int, default=0)


def run(args) -> int:
    if args.cycles < 1:
        raise InputError(f"--cycles: expected >= 1, got {args.cycles}")
    if not (np.isfinite(args.dt) and args.dt > 0):
        raise InputError(f"--dt: expected a number > 0, got {args.dt}")
    if args.test < 1:
        raise InputError(f"--test: expected >= 1, got {args.test}")
    scene = load_scene(args.scene)
    if not any(o.moving for o in scene.obstacles):
        raise InputError(f"scene: {scene.name} has no moving obstacle")
    robot = scene.build_robot()
    ms = scene.model
    settings = CycleSettings(
        allowance=ms.allowance if args.allowance is None else args.allowance, per_point=args.per_point,
        sigma=ms.sigma if args.sigma is None else args.sigma,
        exploration=ms.exploration if args.exploration is None else args.exploration,
        target=args.target, shift=args.shift, memory_cycles=args.memory_cycles,
        memory_relabel=args.memory_relabel, skip_unchanged=not args.relabel_all)
    rng = np.random.default_rng(args.seed)
    world = make_world(scene, args.world, rng=np.random.default_rng([args.seed, 1]))
    world.advance(args.t0)
    checker = GroundTruthChecker.from_scene(scene, robot, t=args.t0)
    truth = GroundTruthChecker.from_scene(scene, robot, t=args.t0)
    t_start = time.perf_counter()
    model = initial_model(ms, robot, checker, rng)
    train_s = time.perf_counter() - t_start
    Qt = robot.sample_uniform(args.test, np.random.default_rng([args.seed, 2]))
    gt = gt_check_seconds(truth, robot, np.random.default_rng([args.seed, 3]))
    s0 = score(model, Qt, truth.labels(Qt))
    print(f"scene {scene.name}: {robot.nq} joints, {len(scene.obstacles)} obstacles "
          f"({sum(o.moving for o in scene.obstacles)} moving); world from {args.world}; heuristic {args.heuristic}")
    print(f"t0 = {args.t0:.2f} s: trained in {train_s:.1f} s on {model.n_labels_} labels; "
          f"accuracy {s0['accuracy']:.4f}, recall {s0['recall']:.4f}; one ground-truth check {gt * 1e6:.1f} us")
    print(f"cycle: allowance {settings.allowance}, per point {settings.per_point or 2 * robot.nq}, "
          f"sigma {settings.sigma}, exploration {settings.exploration}; test {args.test} uniform configurations")
    upd = DynamicUpdater(model, robot, checker, world, args.heuristic, settings, rng)
    print(f"{'cycle':>5} {'t':>6} {'acc':>7} {'recall':>7} {'support':>7} {'labels':>6} {'cost ms':>8} {'GT eq.':>7}  "
          + " ".join(f"{k:>9}" for k in COST_KEYS))
    accs = []
    for c in range(args.cycles):
        t = args.t0 + c * args.dt
        rep = upd.step(t, args.dt)
        truth.set_poses(scene.obstacle_poses(rep.t))
        sc = score(model, Qt, truth.labels(Qt))
        rep.scores.update(sc)
        accs.append(sc["accuracy"])
        eq = rep.total_seconds / gt
        print(f"{c + 1:5d} {rep.t:6.2f} {sc['accuracy']:7.4f} {sc['recall']:7.4f} {rep.n_support:7d} {rep.n_labels:6d} "
              f"{rep.total_seconds * 1e3:8.2f} {eq:7.0f}  " + " ".join(f"{rep.seconds[k] / gt:9.0f}" for k in COST_KEYS))
    print(f"mean accuracy {np.mean(accs):.4f}, worst {np.min(accs):.4f} over {args.cycles} cycles "
          "(cost columns in ground-truth-check equivalents)")
    return 0
