"""The validity decision of the tracked distance field (``PosedDistanceModel.exceeds``) on the
replanning loop's own queries: this build against a reference build, same queries, same process.

1. Records real-time loop episodes (``simulate_episode``, workspace variant, CPU time charged) on
   ``--scenes`` x ``--seeds``: every model the loop publishes (its instances) and every
   ``exceeds`` / ``collision_probability`` call made on it (the configurations, ``p_max``).
2. Builds each recorded model with this build and with the reference (the
   ``fastron_ompl/probabilistic/distance_field.py`` of ``--reference``, a git revision, imported
   from a temporary file beside the rest of this build) and replays every call through both:
   CPU time per call and per state (best of ``--repeats``), for ``exceeds`` and for
   ``collision_probability``, after a warm-up (compilation is not timed).
3. Checks the decisions: this build's ``exceeds`` against its own ``collision_probability >
   p_max`` (never within where that is above; above where it is within only in the slack band),
   against the reference's ``exceeds``; the largest probability difference between the builds;
   which step of :func:`fastron_ompl.probabilistic.distance_field.field_exceeds` decided each row.

    .venv/bin/python bench/bench_exceeds.py --reference db6c45b     # writes bench/results/exceeds.json
    .venv/bin/python bench/bench_exceeds.py --table bench/results/exceeds.json
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.probabilistic import distance_field as df  # noqa: E402

STEPS = ("largest balls: above", "sum: within", "chain: within", "chain: above")


def record(scene, robot, seeds, seconds, p_max):
    """``(models, calls)``: the instances of every model the loop publishes (``(instances, t)``) and
    every call made on them (``(kind, model index, Q, p_max)``, kind 'e' exceeds / 'c' probability)."""
    from fastron_ompl.planners.execution import simulate_episode
    from fastron_ompl.planners.replanning import LoopSettings

    models: list = []
    calls: list = []
    index: dict[int, int] = {}
    keep: list = []                     # the posed models, so no id is reused while recording
    at, ex, cp = df.TrackedDistanceModel.at, df.PosedDistanceModel.exceeds, df.PosedDistanceModel.collision_probability

    def at_(self, instances, t=0.0):
        posed = at(self, instances, t)
        index[id(posed)] = len(models)
        models.append((list(instances), float(t)))
        keep.append(posed)
        return posed

    def ex_(self, Q, p_max):
        if id(self) in index:
            calls.append(("e", index[id(self)], np.array(Q, dtype=float), float(p_max)))
        return ex(self, Q, p_max)

    def cp_(self, Q):
        if id(self) in index:
            calls.append(("c", index[id(self)], np.array(Q, dtype=float), 0.0))
        return cp(self, Q)

    df.TrackedDistanceModel.at, df.PosedDistanceModel.exceeds = at_, ex_       # type: ignore[method-assign]
    df.PosedDistanceModel.collision_probability = cp_                          # type: ignore[method-assign]
    episodes = []
    try:
        for seed in seeds:
            res = simulate_episode(scene, robot, LoopSettings(p_max=p_max, variant="workspace"), seed=seed,
                                   seconds=seconds, record=False)
            episodes.append(res.summary.row())
            print(f"  {scene.name} seed {seed}: {res.summary.n_cycles} cycles, goal {res.summary.reached_goal}",
                  flush=True)
    finally:
        df.TrackedDistanceModel.at, df.PosedDistanceModel.exceeds = at, ex            # type: ignore[method-assign]
        df.PosedDistanceModel.collision_probability = cp                               # type: ignore[method-assign]
    return models, calls, episodes


def reference_module(rev: str, module: str = "fastron_ompl/probabilistic/distance_field.py"):
    """The module at path ``module`` (default the distance field's) of git revision ``rev``,
    imported under another name."""
    src = subprocess.run(["git", "show", f"{rev}:{module}"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    name = f"{Path(module).stem}_{rev}"
    path = Path(tempfile.mkdtemp(prefix="fastron_ref_")) / f"{name}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def cpu(fn, repeats):
    fn()                                    # warm-up: compilation and caches are not timed
    best = np.inf
    for _ in range(repeats):
        t = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t)
    return best


def replay(scene, robot, models, calls, ref, repeats):
    out = {"scene": scene.name, "models": len(models)}
    builds = {}
    for name, mod in (("this", df), ("reference", ref)):
        field = mod.TrackedDistanceModel(robot, scene.obstacles, margin=scene.model.label_margin)
        builds[name] = [field.at([mod.Instance(i.obstacle, i.pose, i.cov, i.t0, i.t1) for i in ins], t)
                        for ins, t in models]
    E = [(k, np.ascontiguousarray(Q), p) for kind, k, Q, p in calls if kind == "e"]
    C = [(k, np.ascontiguousarray(Q)) for kind, k, Q, _ in calls if kind == "c"]
    for what, rows in (("exceeds", E), ("collision_probability", C)):
        out[what] = {"calls": len(rows), "states": int(sum(len(r[1]) for r in rows))}
    nE, nC = out["exceeds"]["states"], out["collision_probability"]["states"]
    for name, M in builds.items():
        t_e = cpu(lambda M=M: [M[k].exceeds(Q, p) for k, Q, p in E], repeats)
        t_c = cpu(lambda M=M: [M[k].collision_probability(Q) for k, Q in C], repeats) if C else 0.0
        out["exceeds"][name] = {"us_per_call": t_e / max(len(E), 1) * 1e6, "us_per_state": t_e / max(nE, 1) * 1e6}
        out["collision_probability"][name] = {"us_per_call": t_c / max(len(C), 1) * 1e6,
                                              "us_per_state": t_c / max(nC, 1) * 1e6}
    new, old = builds["this"], builds["reference"]
    p_new = np.concatenate([new[k].collision_probability(Q) for k, Q, _ in E] + [np.zeros(0)])
    p_old = np.concatenate([old[k].collision_probability(Q) for k, Q, _ in E] + [np.zeros(0)])
    p_max = np.concatenate([np.full(len(Q), p) for _, Q, p in E] + [np.zeros(0)])
    e_new = np.concatenate([new[k].exceeds(Q, p) for k, Q, p in E] + [np.zeros(0, bool)])
    e_old = np.concatenate([old[k].exceeds(Q, p) for k, Q, p in E] + [np.zeros(0, bool)])
    how = np.concatenate([new[k].exceeds_steps(Q, p)[1] for k, Q, p in E] + [np.zeros(0, np.int8)])
    pc_new = np.concatenate([new[k].collision_probability(Q) for k, Q in C] + [np.zeros(0)])
    pc_old = np.concatenate([old[k].collision_probability(Q) for k, Q in C] + [np.zeros(0)])
    out["decisions"] = {
        "rows": len(e_new),
        "within_where_above": int(np.sum(~e_new & (p_new > p_max))),
        "above_where_within": int(np.sum(e_new & (p_new <= p_max))),
        "above_where_within_below_slack": int(np.sum(e_new & (p_new <= p_max - df.EXCEEDS_SLACK))),
        "reference_within_where_above": int(np.sum(~e_old & (p_old > p_max))),
        "differ_from_reference": int(np.sum(e_new != e_old)),
        "max_probability_difference": float(max(np.abs(p_new - p_old).max(initial=0.0),
                                                np.abs(pc_new - pc_old).max(initial=0.0))),
        "steps": {s: int(np.sum(how == j + 1)) for j, s in enumerate(STEPS)},
    }
    return out


def table(path) -> str:
    res = json.loads(Path(path).read_text())
    lines = [f"Source: `python {res['command']}` -> `bench/results/{Path(path).name}`, {res['date']} UTC, load "
             f"{res['load_before'][0]:.1f} -> {res['load_after'][0]:.1f} on 2 cores; reference build "
             f"{res['reference']}; CPU time, best of {res['repeats']} replays; table: `.venv/bin/python "
             f"bench/bench_exceeds.py --table bench/results/{Path(path).name}`.", "",
             "| scene | call | calls | states | reference us/call | this us/call | speed-up | reference us/state "
             "| this us/state |", "|---|---|---|---|---|---|---|---|---|"]
    for r in res["replays"]:
        for what in ("exceeds", "collision_probability"):
            c = r[what]
            if not c["calls"]:
                continue
            a, b = c["reference"], c["this"]
            lines.append(f"| {r['scene']} | `{what}` | {c['calls']} | {c['states']} | {a['us_per_call']:.1f} | "
                         f"{b['us_per_call']:.1f} | {a['us_per_call'] / b['us_per_call']:.2f}x | "
                         f"{a['us_per_state']:.1f} | {b['us_per_state']:.1f} |")
    lines += ["", "| scene | rows | " + " | ".join(STEPS) + " | within where the bound is above | above where "
              "within (below the slack band) | differ from the reference | reference within where above | "
              "largest probability difference |", "|---" * (7 + len(STEPS)) + "|"]
    for r in res["replays"]:
        d = r["decisions"]
        lines.append(f"| {r['scene']} | {d['rows']} | " + " | ".join(str(d["steps"][s]) for s in STEPS)
                     + f" | {d['within_where_above']} | {d['above_where_within']} "
                     f"({d['above_where_within_below_slack']}) | {d['differ_from_reference']} | "
                     f"{d['reference_within_where_above']} | {d['max_probability_difference']:.1e} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", default="panda_moving,panda_multi")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--p-max", type=float, default=0.05)
    p.add_argument("--reference", default="db6c45b", help="git revision of the reference distance_field.py")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "exceeds.json"))
    p.add_argument("--table", metavar="FILE", help="print the tables of a results file and stop")
    a = p.parse_args(argv)
    if a.table:
        print(table(a.table))
        return 0
    from fastron_ompl.world.scene import load_scene

    ref = reference_module(a.reference)
    res = {"date": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "machine": f"{platform.machine()} python "
           f"{platform.python_version()}, {os.cpu_count()} cores", "load_before": os.getloadavg(),
           "command": "bench/bench_exceeds.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "reference": a.reference, "repeats": a.repeats, "replays": []}
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    for name in a.scenes.split(","):
        scene = load_scene(ROOT / "scenes" / f"{name.strip()}.yaml")
        robot = scene.build_robot()
        models, calls, episodes = record(scene, robot, seeds, a.seconds, a.p_max)
        r = replay(scene, robot, models, calls, ref, a.repeats)
        r["episodes"] = episodes
        res["replays"].append(r)
        print(json.dumps({k: v for k, v in r.items() if k != "episodes"}, default=float), flush=True)
    res["load_after"] = os.getloadavg()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1, default=float))
    print(table(a.out))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
