"""Replanning-loop rate (issue 7): cycles per second and the share of time per stage.

Lock-step: ``--cycles`` cycles of :class:`fastron_ompl.planners.replanning.ReplanningLoop` as fast as they run,
the robot at the scene's start with the straight line to the goal as its remaining path (checked
every cycle; replanning when it is unsafe, and every second). Threaded: the loop in its background
thread at the scene's f_P for ``--wall`` seconds of wall clock; achieved cycles per second.

    .venv/bin/python bench/bench_loop.py --scene scenes/panda_moving.yaml --cycles 30 --wall 20
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

# one BLAS thread (before numpy loads): the matrices here are small, where OpenBLAS' thread pool
# costs more than it gives on this 2-core machine (see BENCHMARKS.md, Replanning and sweeps)
for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.planners.replanning import STAGES, LoopSettings, ReplanningLoop, RobotState  # noqa: E402
from fastron_ompl.world.scene import load_scene  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", default=str(ROOT / "scenes" / "panda_moving.yaml"))
    p.add_argument("--cycles", type=int, default=30)
    p.add_argument("--wall", type=float, default=20.0)
    p.add_argument("--model", default="auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "loop.json"))
    p.add_argument("--table", nargs="+", metavar="JSON", default=None,
                   help="print the BENCHMARKS.md table of these results files (no run)")
    a = p.parse_args(argv)
    if a.table:
        print_table(a.table)
        return 0
    scene = load_scene(a.scene)
    robot = scene.build_robot()
    t0 = 1.0
    res = {"scene": scene.name, "machine": f"{platform.machine()} {platform.processor() or ''} "
           f"python {platform.python_version()}", "date": time.strftime("%Y-%m-%d")}
    s = LoopSettings(p_max=0.05, model=a.model)
    w = time.perf_counter()
    loop = ReplanningLoop(scene, robot, s, seed=a.seed).initialise(t0)
    res["init_seconds"] = time.perf_counter() - w
    res["n_support"] = int(loop.model.n_support_)
    res["model"] = loop.kind
    line = np.linspace(scene.start, scene.goal, 20)
    w = time.perf_counter()
    for k in range(1, a.cycles + 1):
        t = t0 + k * loop.period
        loop.tick(t, RobotState(t, scene.start, line))
    wall = time.perf_counter() - w
    st = loop.stage_seconds()
    total = sum(st.values())
    res["lockstep"] = {"cycles": a.cycles, "wall_seconds": wall, "cycles_per_second": a.cycles / wall,
                       "target_rate_hz": 1.0 / loop.period, "failed": loop.n_failures,
                       "stage_share": {k: st[k] / total for k in STAGES},
                       "stage_ms_per_cycle": {k: 1e3 * st[k] / a.cycles for k in STAGES}}
    print(f"{scene.name}: model {loop.kind}, {res['n_support']} support points, init {res['init_seconds']:.1f} s")
    print(f"lock-step: {a.cycles} cycles in {wall:.1f} s = {a.cycles / wall:.2f} cycles/s (target {1 / loop.period:g} Hz)")
    for k in STAGES:
        print(f"  {k:10s} {1e3 * st[k] / a.cycles:8.1f} ms/cycle  {100 * st[k] / total:5.1f} %")
    # threaded, wall clock
    w0 = time.monotonic()
    loop2 = ReplanningLoop(scene, robot, s, seed=a.seed, clock=lambda: t0 + time.monotonic() - w0,
                           model=loop.model).initialise(t0)
    w0 = time.monotonic()
    n0 = len(loop2.records)
    loop2.start()
    stop_at = time.monotonic() + a.wall
    while time.monotonic() < stop_at:
        tt = t0 + time.monotonic() - w0
        loop2.submit(RobotState(tt, scene.start, line))
        time.sleep(0.02)
    loop2.stop()
    el = time.monotonic() - w0
    n = len(loop2.records) - n0
    stale = sum(r.stale for r in loop2.records)
    res["threaded"] = {"wall_seconds": el, "cycles": n, "cycles_per_second": n / el, "overruns": loop2.n_overruns,
                       "stale_cycles": stale, "dropped_states": loop2.n_dropped}
    print(f"threaded: {n} cycles in {el:.1f} s = {n / el:.2f} cycles/s; {loop2.n_overruns} overruns, "
          f"{stale} stale cycles, {loop2.n_dropped} robot states dropped")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    print(f"wrote {a.out}")
    return 0


def print_table(paths) -> None:
    """one row per results file: lock-step and threaded rates, each stage's share and ms per cycle."""
    cols = ("shift", "label", "update", "posterior", "horizon", "replan")
    print("| model | date | cycles/s lock-step | threaded (target 10 Hz) | " + " | ".join(cols) + " | file |")
    print("|---" * (len(cols) + 5) + "|")
    for path in paths:
        r = json.loads(Path(path).read_text())
        ls = r["lockstep"]
        cells = [f"{100 * ls['stage_share'][k]:.1f} % ({ls['stage_ms_per_cycle'][k]:.0f} ms)"
                 if ls["stage_share"][k] >= 0.001 else f"{100 * ls['stage_share'][k]:.1f} %" for k in cols]
        print(f"| {r['model']} | {r['date']} | {ls['cycles_per_second']:.2f} | "
              f"{r['threaded']['cycles_per_second']:.2f} | "
              + " | ".join(cells) + f" | `{path}` |")


if __name__ == "__main__":
    sys.exit(main())
