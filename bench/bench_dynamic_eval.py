"""Dynamic Fastron, the issue's experiment at 10 seeds (issue 5): Gaussian vs IK-shift exploitation at
equal labelling budgets, sigma chosen on held-out seeds, translating and translating + rotating
obstacles, uniform and near-boundary test sets, budget to a target accuracy per speed, per-cycle
cost breakdown in ground-truth-check equivalents.

Two phases per scene (one process, one core):

1. **tune** on held-out seeds (``--tune-seeds``, default 100, 101; never test seeds): for every
   (motion, speed, heuristic, memory) each sigma of ``--sigmas`` is run at the tuning budget
   (``--tune-budget``, default the middle of the scene's grid); the sigma with the best mean
   uniform-test accuracy over the cycles (seed mean) is kept for every budget of that case;
2. **test** on seeds ``0 .. --seeds-1`` at the tuned sigma: every (motion, speed, budget, heuristic,
   memory), 50 cycles.

Set-up otherwise as ``bench_dynamic.py`` / ``bench_dynamic_sigma.py`` (same ``scene_with_motion``
orbit motions, same initial model per seed, per-run rng ``[seed, budget, 7]``, truth-driven world,
exploration share of the scene, support re-labelled on top of the budget). Heuristics: ``gaussian``
and ``ik`` (``N(theta + J^+ dx, sigma^2 I)``, 2 nq samples per support point, the first one at the
shifted point); ``oracle`` (a reference, not a heuristic: every exploitation label within +-2 cm of
the true boundary at t + dt, see :class:`OracleBoundary`). Memory specs (``--memory``): ``0`` (none, the
reference Fastron), ``stale:k`` (the last k
cycles' new labels trained on again, labels not refreshed, dropped after k cycles), ``relabel:k``
(the same, re-labelled against the new world every cycle: extra labels, counted).

Output ``bench/results/dynamic_eval_<scene>.json``; ``--summary`` / ``--table`` / ``--plot`` read every
``dynamic_eval_*.json`` (``--glob``) and print the one-row-per-case summary / all markdown tables /
write ``bench/results/dynamic_eval.png``.

    .venv/bin/python bench/bench_dynamic_eval.py --scenes planar_2dof_moving --seeds 10
    .venv/bin/python bench/bench_dynamic_eval.py --table --plot
"""
from __future__ import annotations

import argparse
import copy
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_dynamic import DEFAULTS, RESULTS, scene_with_motion  # noqa: E402
from bench_dynamic_sigma import boundary_test_set  # noqa: E402

from fastron_ompl.dynamic.exploitation import GaussianExploitation, IKShiftExploitation, NearestPairs  # noqa: E402
from fastron_ompl.dynamic.updater import COST_KEYS, CycleSettings, DynamicUpdater, gt_check_seconds, initial_model  # noqa: E402
from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.tracking.worlds import TruthWorld  # noqa: E402

TESTS = ("uniform", "boundary")
NAMES = {"gaussian": "Gaussian", "ik": "IK", "oracle": "oracle boundary"}


class OracleBoundary:
    """Not a heuristic: a reference for what *placement* of the exploitation labels can buy. Every
    exploitation sample is a configuration drawn (by rejection from uniform samples, the oracle's
    cost not counted) within +-``band`` of the *true* collision boundary at ``t + dt`` (signed distance
    to the nearest obstacle, ``NearestPairs``). Run with ``per_point = 1`` and ``label_means``: one
    such configuration per picked support point, the same number of exploitation labels as the
    heuristics."""

    name = "oracle"
    needs_motion = True
    label_means = True

    def __init__(self, robot, obstacles, rng, band=0.02):
        self.nearest = NearestPairs(robot, obstacles)
        self.rng, self.band = rng, band

    def centres(self, robot, support, allowed, world_state, motion, nearest):
        from fastron_ompl.dynamic.exploitation import Shift
        poses = [D @ T for D, T in zip(motion.transforms, world_state.poses)]      # T(t + dt)
        Q, _ = boundary_test_set(robot, self.nearest, poses, len(support), self.band, self.rng,
                                 chunk=max(1000, 20 * len(support)))
        if len(Q) < len(support):                                   # rare: pad with uniform samples
            Q = np.vstack([Q, robot.sample_uniform(len(support) - len(Q), self.rng)])
        return Shift(support=support, mean=Q, timings={})


def parse_memory(spec: str):
    """'0' -> (0, False); 'stale:k' -> (k, False); 'relabel:k' -> (k, True)."""
    if spec in ("0", "none"):
        return 0, False
    kind, _, k = spec.partition(":")
    if kind not in ("stale", "relabel") or not k.isdigit() or int(k) < 1:
        raise SystemExit(f"--memory: expected 0, stale:k or relabel:k, got {spec!r}")
    return int(k), kind == "relabel"


def make_tests(scene, robot, cycles, dt, n_test, n_boundary, band):
    truth = GroundTruthChecker.from_scene(scene, robot)
    nearest = NearestPairs(robot, scene.obstacles)
    Qu = robot.sample_uniform(n_test, np.random.default_rng(12345))
    tests = {"uniform": [], "boundary": []}
    for c in range(cycles + 1):
        poses = scene.obstacle_poses(c * dt)
        truth.set_poses(poses)
        tests["uniform"].append((Qu, truth.labels(Qu)))
        if n_boundary:
            Qb, _ = boundary_test_set(robot, nearest, poses, n_boundary, band, np.random.default_rng([54321, c]))
            tests["boundary"].append((Qb, truth.labels(Qb)))
    truth.set_poses(scene.obstacle_poses(0.0))
    return tests, gt_check_seconds(truth, robot, np.random.default_rng(1))


def one_run(scene, robot, base, tests, heuristic, budget, sigma, memory, seed, cycles, dt, shift="sampled"):
    model = copy.deepcopy(base)
    checker = GroundTruthChecker.from_scene(scene, robot, t=0.0)
    per_point = None
    if heuristic == "gaussian":
        heur = GaussianExploitation()
    elif heuristic == "ik":
        heur = IKShiftExploitation(label_means=True)
    else:
        heur, per_point = OracleBoundary(robot, scene.obstacles, np.random.default_rng([seed, budget, 11])), 1
    k, relabel = parse_memory(memory)
    # shift='sampled': targets and Jacobians only for the support points that get exploitation samples
    # (the same samples as 'all', which also shifts the rest for their Cov(dtheta); truth world: no cov)
    settings = CycleSettings(allowance=budget, sigma=sigma, exploration=scene.model.exploration,
                             memory_cycles=k, memory_relabel=relabel, shift=shift, per_point=per_point)
    upd = DynamicUpdater(model, robot, checker, TruthWorld.from_scene(scene), heur, settings,
                         np.random.default_rng([seed, budget, 7]))
    acc = {t: [] for t in tests}
    rec = {t: [] for t in tests}
    cost = dict.fromkeys(COST_KEYS, 0.0)
    n = dict(labels=0.0, support=0.0, targets=0.0, memory=0.0)
    for c in range(cycles):
        rep = upd.step(c * dt, dt)
        for t in tests:
            Q, y = tests[t][c + 1]
            p = model.predict(Q)
            acc[t].append(float(np.mean(p == y)))
            rec[t].append(float(np.mean(p[y == 1] == 1)) if np.any(y == 1) else float("nan"))
        for key in COST_KEYS:
            cost[key] += rep.seconds[key] / cycles
        n["labels"] += rep.n_labels / cycles
        n["support"] += rep.n_support / cycles
        n["targets"] += rep.n_targets / cycles
        n["memory"] += rep.n_memory / cycles
    return dict(accuracy=acc, recall=rec, cost=cost, labels_per_cycle=n["labels"], support=n["support"],
                targets_per_cycle=n["targets"], memory_per_cycle=n["memory"])


def run_scene(name, args, log):
    budgets = args.budgets or DEFAULTS[name][0]
    n_test = args.test or DEFAULTS[name][1]
    tune_budget = args.tune_budget or budgets[(len(budgets) - 1) // 2]
    n_boundary = args.boundary if args.boundary is not None else (500 if name.startswith("panda") else 1000)
    runs, tuning, cases = [], [], []
    for omega in args.omega:
        for speed in args.speeds:
            scene = scene_with_motion(name, speed, omega)
            robot = scene.build_robot()
            t0 = time.perf_counter()
            tests, gt = make_tests(scene, robot, args.cycles, args.dt, n_test, n_boundary, args.band)
            log(f"{name} v={speed} w={omega}: test sets {time.perf_counter() - t0:.0f} s, GT check {gt * 1e6:.1f} us")
            cases.append(dict(speed=speed, omega=omega, gt_seconds=gt))
            bases = {}

            def base_for(seed):
                if seed not in bases:
                    checker = GroundTruthChecker.from_scene(scene, robot, t=0.0)
                    t1 = time.perf_counter()
                    bases[seed] = (initial_model(scene.model, robot, checker, np.random.default_rng(seed)),
                                   time.perf_counter() - t1)
                return bases[seed]

            # phase 1: sigma on held-out seeds
            chosen = {}
            for h in args.heuristics:
                for mem in args.memory:
                    if len(args.sigmas) == 1:
                        chosen[h, mem] = args.sigmas[0]
                        continue
                    scores = {}
                    for sigma in args.sigmas:
                        accs = []
                        for seed in args.tune_seeds:
                            base, _ = base_for(seed)
                            r = one_run(scene, robot, base, {"uniform": tests["uniform"]}, h, tune_budget, sigma, mem,
                                        seed, args.tune_cycles or args.cycles, args.dt)
                            accs.append(np.mean(r["accuracy"]["uniform"]))
                        scores[sigma] = float(np.mean(accs))
                    chosen[h, mem] = max(scores, key=scores.get)
                    tuning.append(dict(scene=name, speed=speed, omega=omega, heuristic=h, memory=mem,
                                       budget=tune_budget, scores=scores, sigma=chosen[h, mem]))
                    log(f"  tune {h} memory={mem}: " + " ".join(f"{s:g}:{a:.4f}" for s, a in scores.items()) +
                        f" -> sigma {chosen[h, mem]:g}")
            for seed in list(bases):
                if seed not in args.test_seeds:
                    del bases[seed]
            # phase 2: test seeds
            for seed in args.test_seeds:
                base, train_s = base_for(seed)
                acc0 = {t: float(np.mean(base.predict(tests[t][0][0]) == tests[t][0][1])) for t in tests if tests[t]}
                for budget in budgets:
                    for h in args.heuristics:
                        for mem in args.memory:
                            r = one_run(scene, robot, base, {t: v for t, v in tests.items() if v}, h, budget,
                                        chosen[h, mem], mem, seed, args.cycles, args.dt)
                            runs.append(dict(scene=name, speed=speed, omega=omega, seed=seed, budget=budget,
                                             heuristic=h, memory=mem, sigma=chosen[h, mem], acc0=acc0,
                                             gt_seconds=gt, train_s=train_s, **r))
                            log(f"  seed={seed} budget={budget} {h} mem={mem} sigma={chosen[h, mem]:g}: "
                                f"uniform {np.mean(r['accuracy']['uniform']):.4f} (min {np.min(r['accuracy']['uniform']):.4f})"
                                + (f" boundary {np.mean(r['accuracy']['boundary']):.4f}" if 'boundary' in r['accuracy'] else "")
                                + f" {sum(r['cost'].values()) / gt:.0f} GT eq, {r['labels_per_cycle']:.0f} labels")
                del bases[seed]
    return runs, tuning, cases, budgets, n_test, n_boundary


# ------------------------------------------------------------------------------------- report

def _sel(runs, **kw):
    return [r for r in runs if all(r[k] == v for k, v in kw.items())]


def _motion(omega):
    return "translate" if omega == 0 else f"translate+rotate {omega:g} rad/s"


def _curve(rs, test):
    return np.mean([r["accuracy"][test] for r in rs], axis=0)


def _interp_budget(budgets, ys, target):
    """Smallest budget with y >= target, log-linearly interpolated; (value or None, '<=' flag)."""
    for j, (b, y) in enumerate(zip(budgets, ys)):
        if y >= target:
            if j == 0:
                return float(b), True
            b0, y0 = budgets[j - 1], ys[j - 1]
            f = (target - y0) / (y - y0)
            return float(np.exp(np.log(b0) + f * (np.log(b) - np.log(b0)))), False
    return None, False


def _fmt_need(v, flag, bmin, bmax):
    return f"> {bmax}" if v is None else (f"<= {bmin}" if flag else f"{v:.0f}")


def _match_ratio(rs_g, rs_i, budgets, test, B):
    """IK budget to reach the Gaussian's mean accuracy at B (mean over cycles and the given runs)."""
    target = float(np.mean([np.mean(r["accuracy"][test]) for r in rs_g if r["budget"] == B]))
    ys = [float(np.mean([np.mean(r["accuracy"][test]) for r in rs_i if r["budget"] == b])) for b in budgets]
    v, flag = _interp_budget(budgets, ys, target)
    return target, v, flag


def _boot_ratio(rs_g, rs_i, budgets, test, B, n_boot=1000, seed=0):
    """Bootstrap over seeds (resample seeds, same draw for both heuristics) of the match ratio; returns the
    2.5 / 97.5 % quantiles (unreached counted as > max budget / B)."""
    seeds = sorted({r["seed"] for r in rs_g})
    rng = np.random.default_rng(seed)
    g = {(r["seed"], r["budget"]): np.mean(r["accuracy"][test]) for r in rs_g}
    i = {(r["seed"], r["budget"]): np.mean(r["accuracy"][test]) for r in rs_i}
    out = []
    for _ in range(n_boot):
        pick = rng.choice(seeds, size=len(seeds), replace=True)
        target = np.mean([g[s, B] for s in pick])
        ys = [np.mean([i[s, b] for s in pick]) for b in budgets]
        v, _ = _interp_budget(budgets, ys, target)
        out.append(v / B if v is not None else np.inf)
    return np.quantile(out, [0.025, 0.975])


def tables(runs, tuning, memory_ref="0") -> str:
    L = []
    keys = sorted({(r["scene"], r["omega"]) for r in runs}, key=lambda k: (list(DEFAULTS).index(k[0]), k[1]))
    mems = sorted({r["memory"] for r in runs}, key=lambda m: (m != "0", m))
    # tuned sigmas
    L.append("Sigma chosen on the held-out seeds (best mean uniform accuracy at the tuning budget; score per sigma):")
    L.append("")
    L.append("| scene | motion | speed m/s | heuristic | memory | tuning budget | accuracy per sigma | chosen |")
    L.append("|---|---|---|---|---|---|---|---|")
    for t in tuning:
        L.append(f"| {t['scene']} | {_motion(t['omega'])} | {t['speed']:g} | {NAMES[t['heuristic']]} | {t['memory']} | "
                 f"{t['budget']} | " + ", ".join(f"{float(s):g}: {a:.4f}" for s, a in t["scores"].items()) +
                 f" | **{t['sigma']:g}** |")
    L.append("")
    for test in TESTS:
        if not any(test in r["accuracy"] for r in runs):
            continue
        L.append(f"**{test} test set**: mean / worst-cycle accuracy of the seed-mean curve, mean collision recall; "
                 f"paired difference IK - Gaussian of the per-seed mean accuracy +- s.e.:")
        L.append("")
        hs = [h for h in NAMES if any(r["heuristic"] == h for r in runs)]
        L.append("| scene | motion | speed m/s | budget | memory | " + " | ".join(NAMES[h] for h in hs) +
                 " | IK - Gaussian | seeds |")
        L.append("|---|---|---|---|---|" + "---|" * len(hs) + "---|---|")
        for scene, omega in keys:
            rs = _sel(runs, scene=scene, omega=omega)
            for speed in sorted({r["speed"] for r in rs}):
                for budget in sorted({r["budget"] for r in rs}):
                    for mem in mems:
                        cells, per = [], {}
                        for h in hs:
                            sel = _sel(rs, speed=speed, budget=budget, heuristic=h, memory=mem)
                            if not sel:
                                cells.append("")
                                continue
                            c = _curve(sel, test)
                            rc = np.nanmean([np.nanmean(r["recall"][test]) for r in sel])
                            cells.append(f"{c.mean():.4f} / {c.min():.4f} / {rc:.3f}")
                            per[h] = {r["seed"]: np.mean(r["accuracy"][test]) for r in sel}
                        if "gaussian" in per and "ik" in per:
                            d = np.array([per["ik"][s] - per["gaussian"][s] for s in per["gaussian"] if s in per["ik"]])
                            diff = f"{d.mean():+.4f} +- {d.std(ddof=1) / np.sqrt(len(d)):.4f}" if len(d) > 1 else ""
                            n = len(d)
                        else:
                            diff, n = "", len(next(iter(per.values()))) if per else 0
                        L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {budget} | {mem} | " + " | ".join(cells) +
                                 f" | {diff} | {n} |")
        L.append("")
    # budget to a fixed target
    L.append("Budget (new labels per cycle; support re-labelling on top) to hold the target accuracy in every cycle "
             "(worst cycle of the 10-seed mean curve, uniform test set), log-linearly interpolated between grid "
             "budgets. Target 0.97 planar, the t = 0 accuracy for Panda:")
    L.append("")
    hs = [h for h in NAMES if any(r["heuristic"] == h for r in runs)]
    L.append("| scene | motion | speed m/s | memory | target | " + " | ".join(NAMES[h] for h in hs) + " | IK / Gaussian |")
    L.append("|---|---|---|---|---|" + "---|" * len(hs) + "---|")
    for scene, omega in keys:
        rs = _sel(runs, scene=scene, omega=omega)
        bs = sorted({r["budget"] for r in rs})
        target = DEFAULTS[scene][2]
        if target is None:
            target = float(np.mean([r["acc0"]["uniform"] for r in rs]))
        for speed in sorted({r["speed"] for r in rs}):
            for mem in mems:
                need = {}
                for h in hs:
                    ys = [(_curve(_sel(rs, speed=speed, budget=b, heuristic=h, memory=mem), "uniform").min()
                           if _sel(rs, speed=speed, budget=b, heuristic=h, memory=mem) else -1) for b in bs]
                    need[h] = _interp_budget(bs, ys, target)
                g, i = need.get("gaussian", (None,))[0], need.get("ik", (None,))[0]
                ratio = f"{i / g:.2f}" if g and i else ("< %.2f" % (i / bs[-1]) if i and not g else "n/a")
                L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {mem} | {target:.4f} | " +
                         " | ".join(_fmt_need(*need[h], bs[0], bs[-1]) for h in hs) + f" | {ratio} |")
    L.append("")
    # budget ratio to match the Gaussian
    L.append("Budget IK needs (interpolated over the budget grid) to match the Gaussian heuristic's mean accuracy "
             "over the cycles at budget B (10-seed means); ratio = IK budget / B (the claim: <= 0.5 at the fastest "
             "speed), with a 95 % bootstrap interval over seeds; '<= b0' = matched already at the smallest budget "
             "(ratio an upper bound), '> bmax' = not matched in the grid:")
    L.append("")
    L.append("| scene | motion | speed m/s | test set | memory | B | Gaussian acc at B | heuristic | budget | ratio | 95 % CI |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for scene, omega in keys:
        rs = _sel(runs, scene=scene, omega=omega)
        bs = sorted({r["budget"] for r in rs})
        for test in TESTS:
            if not any(test in r["accuracy"] for r in rs):
                continue
            for speed in sorted({r["speed"] for r in rs}):
                for mem in mems:
                    rg = _sel(rs, speed=speed, heuristic="gaussian", memory=mem)
                    for h in ("ik", "oracle"):
                        ri = _sel(rs, speed=speed, heuristic=h, memory=mem)
                        if not rg or not ri:
                            continue
                        for B in bs[1:]:
                            target, v, flag = _match_ratio(rg, ri, bs, test, B)
                            lo, hi = _boot_ratio(rg, ri, bs, test, B)
                            ci = (f"[{lo:.2f}, {hi:.2f}]" if np.isfinite(hi) else f"[{lo:.2f}, > {bs[-1] / B:.2f}]"
                                  if np.isfinite(lo) else f"> {bs[-1] / B:.2f}")
                            ratio = (f"> {bs[-1] / B:.2f}" if v is None else ("<= " if flag else "") + f"{v / B:.2f}")
                            L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {test} | {mem} | {B} | {target:.4f} | "
                                     f"{NAMES[h]} | {_fmt_need(v, flag, bs[0], bs[-1])} | {ratio} | {ci} |")
    L.append("")
    # memory vs none at equal total labels
    if len(mems) > 1:
        L.append("Label memory against none (same heuristic, same budget; paired by seed, mean uniform / boundary "
                 "accuracy difference +- s.e.; labels = total per cycle incl. support and memory re-labelling):")
        L.append("")
        L.append("| scene | motion | speed m/s | budget | heuristic | memory | labels | uniform diff | boundary diff |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for scene, omega in keys:
            rs = _sel(runs, scene=scene, omega=omega)
            for speed in sorted({r["speed"] for r in rs}):
                for budget in sorted({r["budget"] for r in rs}):
                    for h in ("gaussian", "ik"):
                        ref = {r["seed"]: r for r in _sel(rs, speed=speed, budget=budget, heuristic=h, memory=memory_ref)}
                        for mem in mems:
                            if mem == memory_ref:
                                continue
                            sel = _sel(rs, speed=speed, budget=budget, heuristic=h, memory=mem)
                            if not sel or not ref:
                                continue
                            cells = []
                            for test in TESTS:
                                d = np.array([np.mean(r["accuracy"][test]) - np.mean(ref[r["seed"]]["accuracy"][test])
                                              for r in sel if r["seed"] in ref and test in r["accuracy"]])
                                cells.append(f"{d.mean():+.4f} +- {d.std(ddof=1) / np.sqrt(len(d)):.4f}" if len(d) > 1 else "")
                            lab = np.mean([r["labels_per_cycle"] for r in sel])
                            lab0 = np.mean([r["labels_per_cycle"] for r in ref.values()])
                            L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {budget} | {NAMES[h]} | {mem} | "
                                     f"{lab:.0f} (vs {lab0:.0f}) | " + " | ".join(cells) + " |")
        L.append("")
    # cost
    L.append("Cost per cycle (mean over cycles, seeds, speeds and motions) in ground-truth-check equivalents "
             "(seconds / seconds of one `checker.labels` configuration, measured in the same run):")
    L.append("")
    L.append("| scene | heuristic | memory | budget | support pts | labels | targets | jacobians | sampling | labelling | "
             "update | total GT eq. | ms | one GT check µs |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for scene in sorted({r["scene"] for r in runs}, key=list(DEFAULTS).index):
        for h in ("gaussian", "ik"):
            for mem in mems:
                for budget in sorted({r["budget"] for r in runs if r["scene"] == scene}):
                    sel = _sel(runs, scene=scene, heuristic=h, budget=budget, memory=mem)
                    if not sel:
                        continue
                    gt = np.mean([r["gt_seconds"] for r in sel])
                    c = {k: np.mean([r["cost"][k] for r in sel]) for k in COST_KEYS}
                    tot = sum(c.values())
                    L.append(f"| {scene} | {h} | {mem} | {budget} | {np.mean([r['support'] for r in sel]):.0f} | "
                             f"{np.mean([r['labels_per_cycle'] for r in sel]):.0f} | " +
                             " | ".join(f"{c[k] / gt:.0f}" for k in COST_KEYS) +
                             f" | **{tot / gt:.0f}** | {tot * 1e3:.1f} | {gt * 1e6:.1f} |")
    return "\n".join(L)


def middle(runs, memory="0") -> str:
    """Accuracy at the middle grid budget, one row per scene / motion / speed: mean accuracy over the
    cycles of the seed-mean curve per heuristic on both test sets, the paired IK - Gaussian difference
    of the per-seed means (accuracy points +- s.e.), and the uniform-set collision recall."""
    runs = [r for r in runs if r["memory"] == memory]
    keys = sorted({(r["scene"], r["omega"]) for r in runs}, key=lambda k: (list(DEFAULTS).index(k[0]), k[1]))
    L = ["| scene | motion | speed m/s | budget | uniform: Gaussian / IK / oracle | IK - Gaussian | "
         "boundary: Gaussian / IK / oracle | IK - Gaussian | recall (uniform) Gaussian / IK |",
         "|---|---|---|---|---|---|---|---|---|"]
    for scene, omega in keys:
        rs = _sel(runs, scene=scene, omega=omega)
        bs = sorted({r["budget"] for r in rs})
        budget = bs[(len(bs) - 1) // 2]
        for speed in sorted({r["speed"] for r in rs}):
            sel = {h: _sel(rs, speed=speed, budget=budget, heuristic=h) for h in ("gaussian", "ik", "oracle")}
            if not (sel["gaussian"] and sel["ik"]):
                continue
            cells = []
            for test in ("uniform", "boundary"):
                accs = [f"{_curve(sel[h], test).mean():.4f}" if sel[h] else "-" for h in ("gaussian", "ik", "oracle")]
                per = {h: {r["seed"]: np.mean(r["accuracy"][test]) for r in sel[h]} for h in ("gaussian", "ik")}
                d = 100 * np.array([per["ik"][k] - per["gaussian"][k] for k in per["gaussian"] if k in per["ik"]])
                cells += [" / ".join(accs), f"{d.mean():+.2f} ± {d.std(ddof=1) / np.sqrt(len(d)):.2f} pts"]
            rec = " / ".join(f"{np.nanmean([np.nanmean(r['recall']['uniform']) for r in sel[h]]):.3f}"
                             for h in ("gaussian", "ik"))
            L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {budget} | " + " | ".join(cells) + f" | {rec} |")
    return "\n".join(L)


def summary(runs, memory="0") -> str:
    """One row per scene / motion / speed: budget to the target accuracy, and the budget ratio at equal
    mean accuracy against the Gaussian heuristic at each grid budget B (IK, and the oracle if run)."""
    runs = [r for r in runs if r["memory"] == memory]
    keys = sorted({(r["scene"], r["omega"]) for r in runs}, key=lambda k: (list(DEFAULTS).index(k[0]), k[1]))
    has_oracle = any(r["heuristic"] == "oracle" for r in runs)
    L = ["| scene | motion | speed m/s | target | budget to target: Gaussian / IK (IK / Gaussian) | "
         "IK budget / B at equal mean accuracy, uniform set (B = 2nd ... last grid budget) | same, boundary set |" +
         (" oracle, uniform set | oracle, boundary set |" if has_oracle else ""),
         "|---|---|---|---|---|---|---|" + ("---|---|" if has_oracle else "")]
    for scene, omega in keys:
        rs = _sel(runs, scene=scene, omega=omega)
        bs = sorted({r["budget"] for r in rs})
        target = DEFAULTS[scene][2]
        if target is None:
            target = float(np.mean([r["acc0"]["uniform"] for r in rs]))
        for speed in sorted({r["speed"] for r in rs}):
            rg = _sel(rs, speed=speed, heuristic="gaussian")
            if not rg:
                continue
            need = {}
            for h in ("gaussian", "ik"):
                ys = [_curve(_sel(rs, speed=speed, budget=b, heuristic=h), "uniform").min() for b in bs]
                need[h] = _interp_budget(bs, ys, target)
            g, i = need["gaussian"][0], need["ik"][0]
            ratio = f"{i / g:.2f}" if g and i else "n/a"
            cells = []
            for h, test in (("ik", "uniform"), ("ik", "boundary"), ("oracle", "uniform"), ("oracle", "boundary")):
                if h == "oracle" and not has_oracle:
                    continue
                ri = _sel(rs, speed=speed, heuristic=h)
                if not ri or not all(test in r["accuracy"] for r in ri):
                    cells.append("")
                    continue
                out = []
                for B in bs[1:]:
                    _, v, flag = _match_ratio(rg, ri, bs, test, B)
                    out.append(f"> {bs[-1] / B:.2f}" if v is None else ("<=" if flag else "") + f"{v / B:.2f}")
                cells.append(" / ".join(out))
            L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {target:.3f} | "
                     f"{_fmt_need(*need['gaussian'], bs[0], bs[-1])} / {_fmt_need(*need['ik'], bs[0], bs[-1])} "
                     f"({ratio}) | " + " | ".join(cells) + " |")
    return "\n".join(L)


def plot(runs, path, memory="0"):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = [s for s in DEFAULTS if any(r["scene"] == s for r in runs)]
    omegas = sorted({r["omega"] for r in runs})
    cols = {h: c for h, c in (("gaussian", "tab:blue"), ("ik", "tab:red"), ("oracle", "tab:green"))
            if any(r["heuristic"] == h for r in runs)}
    fig, axes = plt.subplots(3, len(scenes), figsize=(4.6 * len(scenes), 10.5), squeeze=False)
    for j, scene in enumerate(scenes):
        rs = _sel(runs, scene=scene, memory=memory)
        speeds = sorted({r["speed"] for r in rs})
        bs = sorted({r["budget"] for r in rs})
        vmax, omax = speeds[-1], omegas[-1]
        b_mid = bs[(len(bs) - 1) // 2]
        ax = axes[0, j]
        n_seeds = len(_sel(rs, speed=vmax, omega=omax, budget=b_mid, heuristic="gaussian"))
        for h in cols:
            sel = _sel(rs, speed=vmax, omega=omax, budget=b_mid, heuristic=h)
            if sel:
                A = np.array([r["accuracy"]["uniform"] for r in sel])
                m, se = A.mean(0), A.std(0, ddof=1) / np.sqrt(len(A))
                x = np.arange(1, A.shape[1] + 1)
                ax.plot(x, m, color=cols[h], label=f"{NAMES[h]} (sigma {sel[0]['sigma']:g})")
                ax.fill_between(x, m - 2 * se, m + 2 * se, color=cols[h], alpha=0.2)
        ax.set_title(f"{scene}: {vmax:g} m/s, {_motion(omax)}, budget {b_mid}\nuniform test set, "
                     f"{n_seeds}-seed mean +- 2 s.e.", fontsize=8)
        ax.set_xlabel("cycle")
        ax.set_ylabel("accuracy")
        ax.legend(fontsize=7)
        for row, test in ((1, "uniform"), (2, "boundary")):
            ax = axes[row, j]
            for h in cols:
                for speed, ls in zip(sorted({speeds[0], speeds[-1]}), (":", "-") if len(speeds) > 1 else ("-",)):
                    for omega, mk in zip(omegas, ("o", "s")):
                        ys, es = [], []
                        for b in bs:
                            sel = _sel(rs, speed=speed, omega=omega, budget=b, heuristic=h)
                            if not sel or test not in sel[0]["accuracy"]:
                                ys.append(np.nan)
                                es.append(np.nan)
                                continue
                            a = np.array([np.mean(r["accuracy"][test]) for r in sel])
                            ys.append(a.mean())
                            es.append(a.std(ddof=1) / np.sqrt(len(a)))
                        ax.errorbar(bs, ys, yerr=es, fmt=ls, color=cols[h], marker=mk, ms=3, lw=1, capsize=2,
                                    label=f"{NAMES[h]} {speed:g} m/s" + (" rot" if omega else ""))
            ax.set_xscale("log")
            ax.set_xticks(bs)
            ax.set_xticklabels([str(b) for b in bs])
            ax.minorticks_off()
            ax.set_xlabel("new labels per cycle (budget)")
            ax.set_ylabel(f"mean accuracy over cycles ({test} set)")
            ax.set_title(f"{scene}: {test} test set, seed mean +- s.e.\n(dotted slowest, solid fastest speed; "
                         f"o translate, s +rotate)", fontsize=8)
            ax.legend(fontsize=5, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="*", default=list(DEFAULTS))
    p.add_argument("--speeds", nargs="*", type=float, default=[0.05, 0.2, 0.5])
    p.add_argument("--omega", nargs="*", type=float, default=[0.0, 1.0])
    p.add_argument("--budgets", nargs="*", type=int, default=None)
    p.add_argument("--heuristics", nargs="*", default=["gaussian", "ik"], choices=list(NAMES))
    p.add_argument("--memory", nargs="*", default=["0"], help="0 | stale:k | relabel:k (one or more)")
    p.add_argument("--sigmas", nargs="*", type=float, default=[0.02, 0.05, 0.1, 0.2])
    p.add_argument("--seeds", type=int, default=10, help="test seeds first-seed .. first-seed + n - 1")
    p.add_argument("--first-seed", type=int, default=0, help="first test seed (e.g. 200 for a design probe)")
    p.add_argument("--tune-seeds", nargs="*", type=int, default=[100, 101])
    p.add_argument("--tune-budget", type=int, default=None)
    p.add_argument("--tune-cycles", type=int, default=None, help="cycles of the tuning runs (default --cycles)")
    p.add_argument("--cycles", type=int, default=50)
    p.add_argument("--dt", type=float, default=0.1)
    p.add_argument("--test", type=int, default=None, help="uniform test-set size")
    p.add_argument("--boundary", type=int, default=None, help="boundary test configurations per cycle (0: none)")
    p.add_argument("--band", type=float, default=0.02)
    p.add_argument("--out", default=None)
    p.add_argument("--table", action="store_true")
    p.add_argument("--plot", action="store_true")
    p.add_argument("--summary", action="store_true", help="print the one-row-per-case summary table")
    p.add_argument("--middle", action="store_true", help="print the accuracy table at the middle grid budget")
    p.add_argument("--glob", default="dynamic_eval_*.json", help="results read by --table / --plot")
    p.add_argument("--png", default=None, help="--plot output (default bench/results/dynamic_eval.png)")
    args = p.parse_args(argv)
    for m in args.memory:
        parse_memory(m)
    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.table or args.plot or args.summary or args.middle:
        runs, tuning = [], []
        for f in sorted(RESULTS.glob(args.glob)):
            d = json.loads(f.read_text())
            runs += d["runs"]
            tuning += d["tuning"]
            print({k: v for k, v in d.items() if k not in ("runs", "tuning")})
        if args.table:
            print(tables(runs, tuning))
        if args.summary:
            print(summary(runs))
        if args.middle:
            print(middle(runs))
        if args.plot:
            plot(runs, Path(args.png) if args.png else RESULTS / "dynamic_eval.png")
        return 0
    args.test_seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    if set(args.tune_seeds) & set(args.test_seeds):
        raise SystemExit("--tune-seeds must not overlap the test seeds")
    for name in args.scenes:
        t0 = time.perf_counter()
        runs, tuning, cases, budgets, n_test, n_boundary = run_scene(name, args, lambda s: print(s, flush=True))
        meta = dict(scene=name, date=time.strftime("%Y-%m-%d"), machine=f"{platform.machine()} {platform.node()}",
                    seeds=args.test_seeds, tune_seeds=args.tune_seeds, cycles=args.cycles, dt=args.dt, test=n_test,
                    boundary=n_boundary, band=args.band, budgets=budgets, speeds=args.speeds, omega=args.omega,
                    sigmas=args.sigmas, memory=args.memory, heuristics=args.heuristics, cases=cases,
                    wall_s=time.perf_counter() - t0, command="bench/bench_dynamic_eval.py " + " ".join(sys.argv[1:]))
        out = Path(args.out) if args.out else RESULTS / f"dynamic_eval_{name}.json"
        out.write_text(json.dumps({**meta, "runs": runs, "tuning": tuning}))
        print(f"{name}: {len(runs)} runs in {meta['wall_s']:.0f} s -> {out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
