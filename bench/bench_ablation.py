"""What each modelling choice buys on Panda (issue 2): accuracy, recall and query cost per variant.

    .venv/bin/python bench/bench_ablation.py [--variants shipped rbf ...] [--test 20000] [--out FILE]
    .venv/bin/python bench/bench_ablation.py --table bench/results/ablation.json   # the table of a results file

Every variant is the scene's own model settings (``panda_shelf``: the workspace model) with a few
overrides (the per-link variants start from :data:`PER_LINK`, the model shipped before), trained with
the same seed and scored on the same held-out uniform configurations against coal; query cost is
batched ``collides`` on 5 000 of them, with coal on the same configurations in the same run (the
ratio is what to compare; this machine is shared). Prints a markdown table and writes JSON.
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

from bench_model import per_config_us  # noqa: E402  (same timing as the model benchmark)

from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.models.training import train_model  # noqa: E402
from fastron_ompl.world.scene import load_scene, scenes_dir  # noqa: E402

# the per-link model panda_shelf shipped until 2026-12-17 (its rows in BENCHMARKS.md's ablation table)
PER_LINK = {"features": "fk", "per_link": True, "kernel": "rq", "gamma": 20.0, "beta": 100.0,
            "label_margin": 0.006, "max_updates": 5000, "max_support_points": 3000}

# name -> (ModelSettings overrides of the scene's own settings, what it shows)
VARIANTS = {
    "shipped": ({}, "workspace model: one 3-D RBF Fastron per ball radius, tabulated (the scene's settings)"),
    "ws_gamma600": ({"gamma": 600.0}, "workspace model, narrower kernel"),
    "ws_small": ({"n_initial": 5000, "rounds": 3}, "workspace model, 11 000 labelled configurations"),
    "per_link": (PER_LINK, "per URDF link, FK points, RQ kernel, gamma 20, 6 mm label margin"),
    "rbf": ({**PER_LINK, "kernel": "rbf"}, "per link, RBF instead of RQ"),
    "rbf_beta10": ({**PER_LINK, "kernel": "rbf", "beta": 10.0}, "per link, RBF, conditional bias 10 instead of 100"),
    "no_margin": ({**PER_LINK, "label_margin": 0.0}, "per link, labels without the safety margin"),
    "rbf_gamma60": ({**PER_LINK, "kernel": "rbf", "gamma": 60.0}, "per link, RBF, narrower"),
    "cap1500": ({**PER_LINK, "max_support_points": 1500}, "per link, at most 1 500 support points per link"),
    "split_joint": ({**PER_LINK, "split": "joint"}, "one model per moving joint instead of per link"),
    "one_model": ({**PER_LINK, "per_link": False, "kernel": "rbf"}, "one FK model over the whole arm (reference-like)"),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="panda_shelf")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--test", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench/results/ablation.json")
    ap.add_argument("--table", metavar="JSON", default=None, help="print the table of a results file (no run)")
    args = ap.parse_args(argv)
    if args.table:
        print_table(json.loads(Path(args.table).read_text()), args.table)
        return 0
    load0, date = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())

    scene = load_scene(scenes_dir() / f"{args.scene}.yaml")
    robot = scene.build_robot()
    coal = GroundTruthChecker.from_scene(scene, robot, backend="coal")
    Qt = robot.sample_uniform(args.test, np.random.default_rng(args.seed + 1))
    yt = coal.labels(Qt)
    coll = yt == 1
    Qs = Qt[:5000]
    rows = []
    print(f"# {args.scene}: {args.test} held-out, {coll.mean():.3f} colliding; {platform.node()}, "
          f"{time.strftime('%Y-%m-%d')}", flush=True)
    print("| variant | what | accuracy | recall | specificity | support pts | labels | train s "
          "| model us/q | coal us/q | coal/model |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.variants:
        over, what = VARIANTS[name]
        settings = dataclasses.replace(scene.model, **over)
        t = time.perf_counter()
        model = train_model(settings, robot, coal, np.random.default_rng(args.seed))
        train_s = time.perf_counter() - t
        p = model.predict(Qt)
        model.collides(Qs[:10])  # compile / pack outside the timing
        m_us = per_config_us(model.collides, Qs)
        c_us = per_config_us(coal.collides, Qs)
        row = dict(variant=name, what=what, accuracy=float(np.mean(p == yt)), recall=float(np.mean(p[coll] == 1)),
                   specificity=float(np.mean(p[~coll] == -1)), support=int(model.n_support_),
                   labels=int(model.n_labels_), train_s=train_s, model_us=m_us, coal_us=c_us)
        rows.append(row)
        print(f"| {name} | {what} | {row['accuracy']:.4f} | {row['recall']:.4f} | {row['specificity']:.4f} "
              f"| {row['support']} | {row['labels']} | {train_s:.0f} | {m_us:.1f} | {c_us:.1f} | "
              f"{c_us / m_us:.2f}x |", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    out = {"scene": args.scene, "test": args.test, "seed": args.seed, "date": date, "cpus": os.cpu_count(),
           "command": f"bench/bench_ablation.py --variants {' '.join(args.variants)} --test {args.test} "
                      f"--seed {args.seed} --out {args.out}",
           "load_average_start": load0, "load_average_end": os.getloadavg(), "rows": rows}
    Path(args.out).write_text(json.dumps(out, indent=1))
    print_table(out, args.out)
    return 0


def print_table(out, path) -> None:
    """The BENCHMARKS.md table of a results file."""
    if "command" in out:      # runs before 2026-12-17 recorded neither command nor load
        print(f"\nSource: `.venv/bin/python {out['command']}` -> `{path}`, {out['date']}, load "
              f"{out['load_average_start'][0]:.1f} -> {out['load_average_end'][0]:.1f} ({out['cpus']} cores); "
              f"{out['scene']}, {out['test']} held-out configurations, seed {out['seed']}.\n")
    print("| variant | what | accuracy | recall | specificity | support pts | labels | train s "
          "| model us/q | coal us/q | coal/model |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in out["rows"]:
        print(f"| {r['variant']} | {r['what']} | {r['accuracy']:.4f} | {r['recall']:.4f} | {r['specificity']:.4f} "
              f"| {r['support']} | {r['labels']} | {r['train_s']:.0f} | {r['model_us']:.1f} | {r['coal_us']:.1f} | "
              f"{r['coal_us'] / r['model_us']:.2f}x |")


if __name__ == "__main__":
    raise SystemExit(main())
