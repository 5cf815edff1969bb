"""Speed of the probabilistic replanning pieces (issue 7), for before/after comparisons across commits.

Measures, with the code of ``--src`` (default: this tree; for an older commit export it first:
``git archive COMMIT | tar -x -C /tmp/old`` and pass ``--src /tmp/old``):

1. Panda (``panda_moving``): the weight-posterior fit of one replanning cycle (the loop's own call:
   300 fresh labelled configurations, the support set of the trained model, the prior precision of
   the first fit), best of ``--repeat``;
2. Panda: one cycle's horizon model (current + predicted models), P(collision) of 1, 8 and 300
   states (8: the planner's typical motion check), best of ``--repeat``;
3. planar 2-DOF (``planar_2dof_crossing``): process CPU seconds of whole episodes (``--seeds`` x
   variants ik, gaussian x p_max 0.01, 0.05, 0.1; a CPU time, so less sensitive to other load than
   wall time, and it counts every BLAS thread).

BLAS threads are whatever the environment says (``OPENBLAS_NUM_THREADS``; the sweep workers use 1).

    .venv/bin/python bench/bench_speed.py --src /tmp/old --out bench/results/speed_old.json
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def best(f, repeat):
    t_best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        t_best = min(t_best, time.perf_counter() - t)
    return t_best, out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--src", default=str(ROOT))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--seeds", default="7")
    p.add_argument("--skip-panda", action="store_true")
    p.add_argument("--skip-episodes", action="store_true")
    p.add_argument("--out", default=None)
    p.add_argument("--table", nargs="+", metavar="JSON", default=None,
                   help="BEFORE AFTER [AFTER2]: print the before / after table of results files (no run)")
    a = p.parse_args(argv)
    if a.table:
        print_table(*[json.loads(Path(f).read_text()) for f in a.table])
        return 0
    sys.path.insert(0, str(Path(a.src).resolve()))
    import numpy as np

    from fastron_ompl.models.training import active_samples
    from fastron_ompl.planners.replanning import LoopSettings, ReplanningLoop, RobotState, freeze
    from fastron_ompl.probabilistic.laplace import ProbabilisticFastron
    from fastron_ompl.world.scene import load_scene

    res = {"src": a.src, "date": time.strftime("%Y-%m-%d %H:%M"),
           "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
           "load_before": os.getloadavg()[0]}
    scenes = ROOT / "scenes"
    if not a.skip_panda:
        scene = load_scene(scenes / "panda_moving.yaml")
        robot = scene.build_robot()
        loop = ReplanningLoop(scene, robot, LoopSettings(p_max=0.05), seed=0).initialise(1.0)
        line = np.linspace(scene.start, scene.goal, 20)
        t = 1.0 + loop.period
        loop.tick(t, RobotState(t, scene.start, line))
        frozen = freeze(loop.model, robot)
        rng = np.random.default_rng(11)
        Q = active_samples(robot, frozen.support_, 300, loop.cycle_settings.sigma, 0.5, rng)
        y = loop.labeller.labels(Q)
        sec, pf = best(lambda: ProbabilisticFastron(frozen, prior_precision=loop._prior_precision, evidence_iters=0,
                                                    max_newton=20).fit(Q, y), a.repeat)
        res["panda_fit_ms"] = 1e3 * sec
        res["panda_support"] = int(frozen.n_support_)
        hz = loop.handle.snapshot().model
        res["panda_horizon_models"] = len(hz.models)
        Qs = rng.uniform(robot.lower, robot.upper, (300, robot.nq))
        for n in (1, 8, 300):
            reps = 3 if n == 300 else 10
            sec, _ = best(lambda: [hz.collision_probability(Qs[k:k + n]) for k in range(reps)], a.repeat)
            res[f"panda_horizon_{n}_states_ms"] = 1e3 * sec / reps
        print(f"panda: {res['panda_support']} support points; cycle fit {res['panda_fit_ms']:.1f} ms; horizon of "
              f"{len(hz.models)} models: 1 state {res['panda_horizon_1_states_ms']:.2f} ms, 8 states "
              f"{res['panda_horizon_8_states_ms']:.2f} ms, 300 states {res['panda_horizon_300_states_ms']:.1f} ms", flush=True)
    if not a.skip_episodes:
        from fastron_ompl.planners.execution import simulate_episode

        scene = load_scene(scenes / "planar_2dof_crossing.yaml")
        eps, total = [], 0.0
        for seed in [int(s) for s in a.seeds.split(",")]:
            for v in ("ik", "gaussian"):
                for pm in (0.01, 0.05, 0.1):
                    c = time.process_time()
                    r = simulate_episode(scene, settings=LoopSettings(p_max=pm, variant=v), seed=seed, seconds=6.0,
                                         record=False)
                    c = time.process_time() - c
                    total += c
                    s = r.summary
                    eps.append({"variant": v, "p_max": pm, "seed": seed, "cpu_seconds": c, "success": s.success,
                                "collision": s.collision, "replans": s.n_replans})
                    print(f"planar {v} p_max {pm} seed {seed}: {c:.2f} s CPU, success {s.success}, "
                          f"collision {s.collision}, {s.n_replans} replans", flush=True)
        res["planar_episodes"] = eps
        res["planar_cpu_seconds_total"] = total
        print(f"planar: {len(eps)} episodes, {total:.1f} s CPU")
    res["load_after"] = os.getloadavg()[0]
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(res, indent=1))
        print(f"wrote {a.out}")
    return 0


def print_table(before, after, *more) -> None:
    """before / after of the Panda measurements and the planar episodes' CPU; each further file adds
    a row of the episodes' CPU (the same measurement on another tree)."""
    def fmt(ms):
        return f"{ms:.0f} ms" if ms >= 100 else f"{ms:.2g} ms"
    print("| measurement (best of 3) | before | after | ratio |")
    print("|---|---|---|---|")
    rows = [("panda_fit_ms", f"Panda: weight-posterior fit of one cycle ({after.get('panda_support')} support points, "
                             f"300 labels)"),
            ("panda_horizon_1_states_ms", f"Panda: P(collision) from the horizon ({after.get('panda_horizon_models')} "
                                          f"models), 1 state"),
            ("panda_horizon_8_states_ms", "Panda: the same, 8 states (a typical motion check)"),
            ("panda_horizon_300_states_ms", "Panda: the same, 300 states")]
    for key, what in rows:
        if key in before and key in after:
            print(f"| {what} | {fmt(before[key])} | {fmt(after[key])} | {before[key] / after[key]:.0f}x |")
    for r in (after, *more):
        if "planar_cpu_seconds_total" in r and "planar_cpu_seconds_total" in before:
            b, c = before["planar_cpu_seconds_total"], r["planar_cpu_seconds_total"]
            print(f"| planar 2-DOF: CPU of {len(r['planar_episodes'])} whole episodes, tree `{r['src']}` "
                  f"({r['date']}) | {b:.1f} s | {c:.1f} s | {b / c:.1f}x |")


if __name__ == "__main__":
    sys.exit(main())
