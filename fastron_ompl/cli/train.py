"""``fastron-ompl train SCENE``: active-learning training with a progress bar, held-out accuracy.

Trained as ``fastron-ompl plan`` trains a model it is not given (the scene's start and goal as focus),
so ``plan SCENE --model-file`` with the written file plans the scene's problem.
"""
from __future__ import annotations

import time

import numpy as np

from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.models.io import save_model
from fastron_ompl.models.training import held_out_scores, train_model
from fastron_ompl.world.scene import load_scene


def add_arguments(p) -> None:
    p.add_argument("scene", help="scene YAML file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--test", type=int, default=5000, help="held-out random configurations to score on")
    p.add_argument("--out", help="write the trained model (npz) here")


def progress_bar(total: int, desc: str = "training"):
    """A tqdm bar driven by ``progress(done, total)`` callbacks; returns (callback, bar)."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="label", leave=False)

    def update(done, _total):
        bar.update(done - bar.n)

    return update, bar


def run(args) -> int:
    scene = load_scene(args.scene)
    robot = scene.build_robot()
    checker = GroundTruthChecker.from_scene(scene, robot)
    rng = np.random.default_rng(args.seed)
    ms = scene.model
    # the scene's start and goal are queried for sure (as `plan` trains it): label them and their
    # neighbourhoods, so a model from here plans that problem (`plan --model-file`)
    focus = np.vstack([scene.start, scene.goal])
    cb, bar = progress_bar(ms.n_initial + len(focus) * 101 + ms.rounds * ms.allowance)
    t0 = time.perf_counter()
    model = train_model(ms, robot, checker, rng, progress=cb, focus=focus, n_focus=100)
    bar.close()
    dt = time.perf_counter() - t0
    ev = held_out_scores(model, checker, robot, args.test, np.random.default_rng(args.seed + 1))
    print(f"scene {scene.name}: {robot.nq} joints, {len(scene.obstacles)} obstacles")
    print(f"trained in {dt:.1f} s with {model.n_labels_} ground-truth labels; {model.n_support_} support points")
    print(f"held-out ({args.test}): accuracy {ev['accuracy']:.4f}, collision recall {ev['recall']:.4f}, "
          f"specificity {ev['specificity']:.4f} (colliding share {ev['colliding_share']:.3f})")
    if args.out:
        save_model(model, args.out, scene=scene)
        print(f"model written to {args.out}")
    return 0
