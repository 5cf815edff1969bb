"""Support-set growth of the replanning loop's Fastron, with and without ``conflict_kernel``.

Runs ``--cycles`` lock-step cycles of :class:`fastron_ompl.planners.replanning.ReplanningLoop` with the 0/1
model (no posterior, so only the Fastron's own update is measured; robot held at the start, the
straight line to the goal as its path), once per ``--conflict`` value (the scene's other model
settings unchanged; 1 = off, what ships), and prints per run: support points at the end, the
largest |alpha|, how many cycles exhausted ``max_updates``, seconds per cycle, and accuracy and
collision recall on uniform configurations against the ground truth at the last cycle's time.

    .venv/bin/python bench/bench_support_growth.py --scene scenes/planar_4dof_crossing.yaml --seeds 3000 3001
    .venv/bin/python bench/bench_support_growth.py --table bench/results/support_growth.json

Writes the rows to ``--out`` (default bench/results/support_growth.json) and prints the table from it.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.planners.replanning import LoopSettings, ReplanningLoop, RobotState  # noqa: E402
from fastron_ompl.world.scene import load_scene  # noqa: E402


def run(scene, robot, conflict: float, seed: int, cycles: int, n_test: int) -> dict:
    scene = dataclasses.replace(scene, model=dataclasses.replace(scene.model, conflict_kernel=conflict))
    loop = ReplanningLoop(scene, robot, LoopSettings(model="fastron"), seed=seed).initialise(1.0)
    line = np.linspace(scene.start, scene.goal, 20)
    hits, wall, t = 0, 0.0, 1.0
    for k in range(1, cycles + 1):
        t = 1.0 + k * loop.period
        w = time.perf_counter()
        loop.tick(t, RobotState(t, scene.start, line))
        wall += time.perf_counter() - w
        hits += loop.model.n_updates_ >= loop.model.max_updates
    m = loop.model
    truth = GroundTruthChecker.from_scene(scene, robot, t=t)
    Q = robot.sample_uniform(n_test, np.random.default_rng([seed, 9]))
    y, p = truth.labels(Q), m.predict(Q)
    return {"conflict": conflict, "seed": seed, "support": m.n_support_, "alpha": float(np.abs(m.alpha_).max()),
            "hits": hits, "s_cycle": wall / cycles, "accuracy": float(np.mean(p == y)),
            "recall": float(np.mean(p[y > 0] == 1)) if (y > 0).any() else float("nan")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", default=str(ROOT / "scenes" / "planar_4dof_crossing.yaml"))
    p.add_argument("--conflict", type=float, nargs="+", default=[1.0, 0.99, 0.95, 0.9, 0.8])
    p.add_argument("--seeds", type=int, nargs="+", default=[3000, 3001])
    p.add_argument("--cycles", type=int, default=60)
    p.add_argument("--test", type=int, default=5000, help="uniform test configurations")
    p.add_argument("--out", default="bench/results/support_growth.json")
    p.add_argument("--table", metavar="JSON", default=None, help="print the table of a results file (no run)")
    a = p.parse_args(argv)
    if a.table:
        print_table(json.loads(Path(a.table).read_text()), a.table)
        return 0
    load0, date, t0 = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M", time.gmtime()), time.perf_counter()
    scene = load_scene(a.scene)
    robot = scene.build_robot()
    print(f"{scene.name}: {a.cycles} cycles of the 0/1 loop, max_updates {scene.model.max_updates}", flush=True)
    rows = []
    for c in a.conflict:
        for s in a.seeds:
            rows.append(run(scene, robot, c, s, a.cycles, a.test))
            print(rows[-1], flush=True)
    flags = " ".join(f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}"
                     for k, v in vars(a).items() if k not in ("table", "out"))
    out = dict(command=f"bench/bench_support_growth.py {flags} --out {a.out}", date=date, cpus=os.cpu_count(),
               load_average_start=load0, load_average_end=os.getloadavg(), wall_s=time.perf_counter() - t0,
               scene=scene.name, cycles=a.cycles, max_updates=scene.model.max_updates, test=a.test, rows=rows)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    print_table(out, a.out)
    return 0


def print_table(out, path):
    """The BENCHMARKS.md table of a results file."""
    print(f"\nSource: `.venv/bin/python {out['command']}` -> `{path}`, {out['date']} UTC, load average "
          f"{out['load_average_start'][0]:.1f} at the start, {out['load_average_end'][0]:.1f} at the end "
          f"({out['cpus']} cores, {out['wall_s']:.0f} s); {out['scene']}, {out['cycles']} cycles, "
          f"max_updates {out['max_updates']}, {out['test']} test configurations.\n")
    print("| conflict_kernel | seed | support pts | max abs alpha | cycles at max_updates | s per cycle | "
          "accuracy | recall |")
    print("|---|---|---|---|---|---|---|---|")
    for r in out["rows"]:
        print(f"| {r['conflict']:g} | {r['seed']} | {r['support']} | {r['alpha']:.3g} | "
              f"{r['hits']} / {out['cycles']} | "
              f"{r['s_cycle']:.3f} | {r['accuracy']:.4f} | {r['recall']:.4f} |")


if __name__ == "__main__":
    sys.exit(main())
