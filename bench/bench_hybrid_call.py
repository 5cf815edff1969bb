"""The hybrid exact mode one state per call, as OMPL's validity callbacks ask: this build against a
reference build (``--before``, a git revision), same model, same bands, same process.

    .venv/bin/python bench/bench_hybrid_call.py [--scene ur10_bins] [--targets 0.998 0.995]
        [--n-initial N --rounds R --allowance A] [--before REV] [--out bench/results/hybrid_call.json]
    .venv/bin/python bench/bench_hybrid_call.py --table bench/results/hybrid_call.json

The scene's workspace model is trained as ``bench_arms.py`` trains it (seeded; by default the budget
of its standard command, ``--n-initial 10000 --rounds 5 --allowance 1500``), scored against coal on
``--test`` held-out configurations, and its band calibrated per target by ``bench_arms.hybrid_report``
(3000 other held-out configurations, the exact ball checker's labels). Each band is built twice on
the same model and checker: :class:`~fastron_ompl.models.hybrid.HybridChecker` of this build
("after") and of ``fastron_ompl/models/hybrid.py`` at ``--before`` ("before", imported from ``git
show``). Checked: both give the same answers and route the same rows, batched and one state per call,
on the test configurations. Timed in interleaved passes, best of ``--passes`` (the ratio in one run is
what counts; the machine is shared): the model alone, each hybrid, the exact ball checker and coal,
batched on ``--batched`` configurations and one state per call on ``--single`` (``(1, nq)`` float64
arrays, what the adapters send), and per state through the OMPL validity checker (``ProbabilisticValidityChecker.
isValid`` on OMPL states, ``p_max`` 0.05); and the fixed cost of a call with no rows.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_arms import hybrid_report  # noqa: E402
from bench_exceeds import reference_module  # noqa: E402
from bench_model import per_config_us  # noqa: E402
from ompl import base as ob  # noqa: E402
from ompl import util as ou  # noqa: E402

from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.geometry.exact_balls import ExactBallChecker  # noqa: E402
from fastron_ompl.models.training import train_model  # noqa: E402
from fastron_ompl.ompl_adapters import GroundTruthModel, ProbabilisticValidityChecker, array_to_state  # noqa: E402
from fastron_ompl.planners.setup import make_space  # noqa: E402
from fastron_ompl.world.scene import load_scene, scenes_dir  # noqa: E402

P_MAX = 0.05


def _git(*args) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def single(f):
    """One state per call: each row as the ``(1, nq)`` array an OMPL callback hands the model."""
    return lambda Z: [f(z[None]) for z in Z]


def run(a) -> dict:
    before_mod = reference_module(a.before, "fastron_ompl/models/hybrid.py")
    scene = load_scene(scenes_dir() / f"{a.scene}.yaml")
    budget = {"n_initial": a.n_initial, "rounds": a.rounds, "allowance": a.allowance}
    scene.model = dataclasses.replace(scene.model, **budget)
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    Qt = robot.sample_uniform(a.test, np.random.default_rng(a.seed + 1))
    yt = gt.labels(Qt)
    exact = ExactBallChecker.from_scene(scene, robot, base=gt)
    t = time.perf_counter()
    model = train_model(scene.model, robot, gt, np.random.default_rng(a.seed),
                        focus=np.vstack([scene.start, scene.goal]), n_focus=100)
    train_s = time.perf_counter() - t
    p = model.predict(Qt)
    coll = yt == 1
    out = {"scene": a.scene, "dof": robot.nq, "seed": a.seed, "budget": budget, "test": a.test,
           "train_s": train_s, "accuracy": float(np.mean(p == yt)), "recall": float(np.mean(p[coll] == 1)),
           "before": a.before, "before_commit": _git("rev-parse", a.before),
           "after_commit": _git("rev-parse", "HEAD"),
           "after_dirty": bool(_git("status", "--porcelain", "--", "fastron_ompl", "bench/*.py")),
           "passes": a.passes, "batched": a.batched, "single": a.single, "p_max": P_MAX}
    print(f"{a.scene}: model acc {out['accuracy']:.4f} recall {out['recall']:.4f} ({train_s:.0f} s)", flush=True)
    hybrids, rows = hybrid_report(scene, robot, model, exact, Qt, yt, a.seed, a.targets)
    # hybrid_report's calibration set, for the reference build's own calibration
    Qc = robot.sample_uniform(rows[0]["n_calibration"], np.random.default_rng(a.seed + 2))
    yc = hybrids[0].checker.labels(Qc)
    befores = []
    for h, r in zip(hybrids, rows):
        b = before_mod.HybridChecker(h.model, h.checker).calibrate(Qc, yc, target=r["target"])
        r["same_band"] = bool(b.lo == h.lo and b.hi == h.hi)
        Z = Qt[:1000]
        r["same_answers_batched"] = bool(np.array_equal(b.collides(Qt), h.collides(Qt)))
        r["same_answers_single"] = bool(np.array_equal(np.concatenate(single(b.collides)(Z)),
                                                       np.concatenate(single(h.collides)(Z))))
        r["same_routing"] = bool(b.n_routed == h.n_routed and b.n_queries == h.n_queries)
        print(f"{a.scene}: target {r['target']}: routed {100 * r['routed_share']:.2f} %, same answers "
              f"batched {r['same_answers_batched']}, one state {r['same_answers_single']}, routing "
              f"{r['same_routing']}", flush=True)
        if not (r["same_band"] and r["same_answers_batched"] and r["same_answers_single"] and r["same_routing"]):
            raise AssertionError(f"target {r['target']}: the builds answer differently")
        h.n_queries = h.n_routed = b.n_queries = b.n_routed = 0      # the timing passes count again
        befores.append(b)
    # the checkers behind OMPL's validity checker, on OMPL states (the space's bounds are the limits)
    space = make_space(robot)
    si = ob.SpaceInformation(space)
    Qs, Q1 = Qt[:a.batched], Qt[:a.single]
    states = [array_to_state(space, q) for q in Q1]
    checkers = {"model": model, "exact": exact, "coal": GroundTruthModel(gt)}
    for i, (h, b) in enumerate(zip(hybrids, befores)):
        checkers[f"after{i}"], checkers[f"before{i}"] = h, b
    validity = {k: ProbabilisticValidityChecker(si, m, p_max=P_MAX) for k, m in checkers.items()}

    def collides(m):
        return m.checker.collides if isinstance(m, GroundTruthModel) else m.collides

    for m in checkers.values():                   # compiled and warm before timing
        collides(m)(Qs[:10])
        single(collides(m))(Qs[:10])
    times = {k: {"us": np.inf, "single_us": np.inf, "is_valid_us": np.inf, "empty_call_us": np.inf} for k in checkers}
    for _ in range(a.passes):
        for k, m in checkers.items():
            f, chk = collides(m), validity[k]
            # the fixed cost of a call (no rows: validation, allocation, the compiled call's dispatch)
            times[k]["empty_call_us"] = min(times[k]["empty_call_us"], per_config_us(
                lambda Z, f=f: [f(Qs[:0]) for _ in Z], Q1, repeat=1))
            times[k]["us"] = min(times[k]["us"], per_config_us(f, Qs, repeat=1))
            times[k]["single_us"] = min(times[k]["single_us"], per_config_us(single(f), Q1, repeat=1))
            times[k]["is_valid_us"] = min(times[k]["is_valid_us"],
                                          per_config_us(lambda S, chk=chk: [chk.isValid(s) for s in S], states, 1))
    for k in ("model", "exact", "coal"):
        out[k] = times[k]
    for i, r in enumerate(rows):
        r["after"], r["before"] = times[f"after{i}"], times[f"before{i}"]
        r["routed_share_timed"] = hybrids[i].routed_share
        assert hybrids[i].n_routed == befores[i].n_routed        # same rows routed in the timing passes too
    out["hybrid"] = rows
    return out


def table(path) -> str:
    res = json.loads(Path(path).read_text())
    source = (f"Source: `{path}`, {res['date']}, load {res['load_before'][0]:.1f} -> {res['load_after'][0]:.1f}; "
              f"table by `.venv/bin/python bench/bench_hybrid_call.py --table {path}`.")
    lines = [source, "",
             "| scene | band target | routed (test) | same band and answers before / after | batched us: before / after "
             "| one state per call us: before / after | before / after, one state | isValid us: before / after "
             "| coal / hybrid after: batched, one state, isValid |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in res["scenes"]:
        c = s["coal"]
        for h in s["hybrid"]:
            b, a = h["before"], h["after"]
            same = "yes" if all(h[k] for k in ("same_band", "same_answers_batched", "same_answers_single",
                                               "same_routing")) else "NO"
            lines.append(f"| `{s['scene']}` | {h['target']} | {100 * h['routed_share']:.2f} % | {same} | "
                         f"{b['us']:.1f} / {a['us']:.1f} | {b['single_us']:.1f} / {a['single_us']:.1f} | "
                         f"{b['single_us'] / a['single_us']:.2f}x | {b['is_valid_us']:.1f} / {a['is_valid_us']:.1f} | "
                         f"{c['us'] / a['us']:.1f}x, {c['single_us'] / a['single_us']:.1f}x, "
                         f"{c['is_valid_us'] / a['is_valid_us']:.1f}x |")
    lines += ["", "The checkers alone, same run. " + source, "",
              "| scene | checker | batched us | one state per call us | isValid us | a call with no rows us |",
              "|---|---|---|---|---|---|"]
    for s in res["scenes"]:
        for k, name in (("model", "model alone"), ("exact", "exact balls"), ("coal", "coal")):
            lines.append(f"| `{s['scene']}` | {name} | {s[k]['us']:.1f} | {s[k]['single_us']:.1f} | "
                         f"{s[k]['is_valid_us']:.1f} | {s[k]['empty_call_us']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="ur10_bins")
    ap.add_argument("--targets", nargs="+", type=float, default=[0.998, 0.995])
    ap.add_argument("--test", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-initial", type=int, dest="n_initial", default=10000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--allowance", type=int, default=1500)
    ap.add_argument("--before", default="4af9298", help="git revision of the reference hybrid.py")
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--batched", type=int, default=2000, help="configurations of a batched call")
    ap.add_argument("--single", type=int, default=1000, help="configurations asked one state per call")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "hybrid_call.json"))
    ap.add_argument("--table", metavar="JSON", help="print the tables of a results file (no run)")
    a = ap.parse_args(argv)
    if a.table:
        print(table(a.table))
        return 0
    ou.setLogLevel(ou.LOG_ERROR)
    t0, load0 = time.time(), os.getloadavg()
    row = run(a)
    res = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t0)), "machine": platform.platform(),
           "cpu_count": os.cpu_count(), "load_before": load0, "load_after": os.getloadavg(),
           "command": "bench/bench_hybrid_call.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "scenes": [row]}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1, default=float))
    print(table(a.out))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
