"""Dynamic Fastron, sigma sweep (issue 5 follow-up): each exploitation heuristic at its best sigma,
on a uniform and on a near-boundary test set, at equal labelling budgets.

``bench/bench_dynamic.py`` ran both heuristics at the scene's one sigma (0.05 / 0.1 normalised),
which is wider than the largest per-cycle obstacle motion; the IK shift's point is that the cloud
can be *concentrated* because its centre already moved with the obstacle. Here, per scene, speed,
budget and seed, from the same initial model (``initial_model`` with the seed, as in
``bench_dynamic``) and the same per-run rng seed (``[seed, budget, 7]``):

- ``gaussian``  samples ``N(theta, sigma^2 I)``, ``per_point`` = 2 nq (the reference choice);
- ``ik``        samples ``N(theta + J^+ dx, sigma^2 I)``, ``per_point`` = 2 nq, the first sample of each
  centre at the shifted support point itself (``label_means``: a 1 / (2 nq) share exact);
- ``ik_half``   as ``ik`` with ``per_point`` = 2: half the exploitation samples exactly at shifted
  support points, twice as many centres;
- ``ik_exact``  ``per_point`` = 1: every exploitation sample is a shifted support point (sigma unused);

for every sigma of ``--sigmas``. Budget = new labels per cycle (exploitation + exploration, share
``--exploration``), the support set re-labelled on top, exactly as ``bench_dynamic``.

Test sets, scored after every cycle against the true world at that cycle:

- ``uniform``: a fixed set of uniform configurations (as ``bench_dynamic``; 10 000 / 5 000 / 2 000);
- ``boundary``: *per cycle*, configurations whose ground-truth signed distance to the nearest
  obstacle (coal, the same answer as ``GroundTruthChecker.distances``; computed with
  ``exploitation.NearestPairs``, tested equal and cheaper) is within ``+-band`` (2 cm), drawn by
  rejection from uniform samples (fixed rng per cycle, the same set for every run).

Output: ``bench/results/dynamic_sigma_<scene>.json``; ``--table`` prints the markdown tables,
``--plot`` writes ``bench/results/dynamic_sigma.png``.

    .venv/bin/python bench/bench_dynamic_sigma.py --scenes planar_2dof_moving --seeds 4
    .venv/bin/python bench/bench_dynamic_sigma.py --table --plot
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

from fastron_ompl.dynamic.exploitation import GaussianExploitation, IKShiftExploitation, NearestPairs  # noqa: E402
from fastron_ompl.dynamic.updater import CycleSettings, DynamicUpdater, gt_check_seconds, initial_model  # noqa: E402
from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.tracking.worlds import TruthWorld  # noqa: E402

VARIANTS = ("gaussian", "ik", "ik_half", "ik_exact")
TESTS = ("uniform", "boundary")
NAMES = {"gaussian": "Gaussian", "ik": "IK", "ik_half": "IK, 50 % exact", "ik_exact": "IK, all exact"}


def boundary_test_set(robot, nearest, poses, n, band, rng, max_draw=400_000, chunk=5000):
    """``n`` configurations whose signed distance to the nearest obstacle at ``poses`` is within
    ``+-band`` (rejection from uniform samples in chunks). Returns ``(Q, d)``."""
    Qs, ds, drawn = [], [], 0
    while sum(len(q) for q in Qs) < n and drawn < max_draw:
        Q = robot.sample_uniform(chunk, rng)
        d = nearest.query(Q, poses).distance
        keep = np.abs(d) <= band
        Qs.append(Q[keep])
        ds.append(d[keep])
        drawn += chunk
    Q, d = np.vstack(Qs)[:n], np.concatenate(ds)[:n]
    return Q, d


def variant_settings(variant, budget, sigma, exploration, nq, damping=0.01):
    per_point = {"gaussian": None, "ik": None, "ik_half": 2, "ik_exact": 1}[variant]
    heur = GaussianExploitation() if variant == "gaussian" else IKShiftExploitation(damping=damping, label_means=True)
    return heur, CycleSettings(allowance=budget, sigma=sigma, exploration=exploration, per_point=per_point,
                               damping=damping)


def _scores(p, y):
    coll = y == 1
    return float(np.mean(p == y)), (float(np.mean(p[coll] == 1)) if coll.any() else float("nan"))


def run_case(name, speed, omega, budgets, seeds, cycles, dt, n_test, n_boundary, band, sigmas, variants, log):
    scene = scene_with_motion(name, speed, omega)
    robot = scene.build_robot()
    truth = GroundTruthChecker.from_scene(scene, robot)
    nearest = NearestPairs(robot, scene.obstacles)
    times = [0.0] + [(c + 1) * dt for c in range(cycles)]
    Qu = robot.sample_uniform(n_test, np.random.default_rng(12345))
    t0 = time.perf_counter()
    tests = {"uniform": [], "boundary": []}
    frac_moving = []
    for c, t in enumerate(times):
        poses = scene.obstacle_poses(t)
        truth.set_poses(poses)
        tests["uniform"].append((Qu, truth.labels(Qu)))
        Qb, _ = boundary_test_set(robot, nearest, poses, n_boundary, band, np.random.default_rng([54321, c]))
        tests["boundary"].append((Qb, truth.labels(Qb)))
        info = nearest.query(Qb, poses)
        frac_moving.append(float(np.mean([scene.obstacles[k].moving for k in info.obstacle])))
    test_s = time.perf_counter() - t0
    truth.set_poses(scene.obstacle_poses(0.0))
    gt = gt_check_seconds(truth, robot, np.random.default_rng(1))
    log(f"{name} v={speed} w={omega}: test sets in {test_s:.0f} s ({len(tests['boundary'][0][0])} boundary "
        f"configurations per cycle, {np.mean(frac_moving):.2f} nearest a moving obstacle)")
    grid = [(v, s) for v in variants for s in (sigmas if v != "ik_exact" else [0.0])]
    out = []
    for seed in seeds:
        checker = GroundTruthChecker.from_scene(scene, robot, t=0.0)
        base = initial_model(scene.model, robot, checker, np.random.default_rng(seed))
        acc0 = {k: _scores(base.predict(tests[k][0][0]), tests[k][0][1])[0] for k in TESTS}
        for budget in budgets:
            for variant, sigma in grid:
                model = copy.deepcopy(base)
                checker.set_poses(scene.obstacle_poses(0.0))
                heur, settings = variant_settings(variant, budget, sigma, scene.model.exploration, robot.nq)
                upd = DynamicUpdater(model, robot, checker, TruthWorld.from_scene(scene), heur, settings,
                                     np.random.default_rng([seed, budget, 7]))
                acc = {k: [] for k in TESTS}
                rec = {k: [] for k in TESTS}
                sec = labels = shift = 0.0
                for c in range(cycles):
                    rep = upd.step(c * dt, dt)
                    for k in TESTS:
                        Q, y = tests[k][c + 1]
                        a, r = _scores(model.predict(Q), y)
                        acc[k].append(a)
                        rec[k].append(r)
                    sec += rep.total_seconds / cycles
                    labels += rep.n_labels / cycles
                    shift += rep.mean_shift / cycles
                out.append(dict(scene=name, speed=speed, omega=omega, seed=seed, budget=budget, variant=variant,
                                sigma=sigma, acc0=acc0, accuracy=acc, recall=rec, seconds=sec, gt_seconds=gt,
                                labels_per_cycle=labels, mean_shift=shift))
                log(f"{name} v={speed} w={omega} seed={seed} budget={budget} {variant} sigma={sigma:g}: "
                    f"uniform {np.mean(acc['uniform']):.4f} (min {np.min(acc['uniform']):.4f}) "
                    f"boundary {np.mean(acc['boundary']):.4f} (min {np.min(acc['boundary']):.4f}) "
                    f"recall_b {np.nanmean(rec['boundary']):.4f} shift {shift:.4f}")
    meta = dict(frac_boundary_nearest_moving=float(np.mean(frac_moving)), n_boundary=len(tests["boundary"][0][0]))
    return out, meta


def diagnose(name, speed, omega=0.0, seed=0, cycles=20, dt=0.1, budget=100, sigma=0.02, near=0.05):
    """Does the shift put the centres on the moved boundary? For the support points near a moving
    obstacle at ``t`` (|signed distance| < ``near``, per-link parts restricted to their link), the
    signed distance at ``t + dt`` of the unshifted and of the IK-shifted support point (the
    Gaussian and the IK centre). Returns per-quantity medians of |d| (m) and the share within 2 cm."""
    from fastron_ompl.dynamic.updater import support_set
    scene = scene_with_motion(name, speed, omega)
    robot = scene.build_robot()
    checker = GroundTruthChecker.from_scene(scene, robot, t=0.0)
    nearest = NearestPairs(robot, scene.obstacles)
    model = initial_model(scene.model, robot, checker, np.random.default_rng(seed))
    heur, settings = variant_settings("ik", budget, sigma, scene.model.exploration, robot.nq)
    upd = DynamicUpdater(model, robot, checker, TruthWorld.from_scene(scene), heur, settings,
                         np.random.default_rng([seed, budget, 7]))
    d0, d_un, d_sh = [], [], []
    for c in range(cycles):
        t = c * dt
        S, allowed, _ = support_set(model)
        info = nearest.query(S, scene.obstacle_poses(t), allowed=allowed)
        upd.step(t, dt)
        keep = (np.abs(info.distance) < near) & np.array([scene.obstacles[k].moving for k in info.obstacle])
        if not keep.any():
            continue
        A = None if allowed is None else allowed[keep]
        d0.append(np.abs(info.distance[keep]))
        d_un.append(np.abs(nearest.query(S[keep], scene.obstacle_poses(t + dt), allowed=A).distance))
        d_sh.append(np.abs(nearest.query(upd.shifted_support_[keep], scene.obstacle_poses(t + dt), allowed=A).distance))
    out = {}
    for k, v in (("support at t", d0), ("unshifted at t+dt", d_un), ("IK-shifted at t+dt", d_sh)):
        v = np.concatenate(v)
        out[k] = dict(median=float(np.median(v)), p90=float(np.quantile(v, 0.9)), within_2cm=float(np.mean(v <= 0.02)),
                      n=int(len(v)))
    return out


# ------------------------------------------------------------------------------------- report

def _sel(runs, **kw):
    return [r for r in runs if all(r[k] == v for k, v in kw.items())]


def _stats(runs, test):
    """(seed-mean of the per-run mean accuracy, worst cycle of the seed-mean curve, mean recall)."""
    curve = np.mean([r["accuracy"][test] for r in runs], axis=0)
    return float(curve.mean()), float(curve.min()), float(np.nanmean([np.nanmean(r["recall"][test]) for r in runs]))


def best(runs, test, crit="mean", **kw):
    """The sigma of a variant with the best seed-mean accuracy (``crit`` 'mean' over cycles or 'worst'
    cycle) on ``test``; returns ``(sigma, (mean, worst, recall))`` or ``None``."""
    sigmas = sorted({r["sigma"] for r in _sel(runs, **kw)})
    if not sigmas:
        return None
    scored = [(s, _stats(_sel(runs, sigma=s, **kw), test)) for s in sigmas]
    i = 0 if crit == "mean" else 1
    return max(scored, key=lambda x: x[1][i])


def budget_needed(runs, test, target, variant, crit="worst", **kw):
    """Smallest budget at which the variant at its best sigma (per budget) holds ``target``
    (``crit`` 'worst': worst cycle of the seed-mean curve; 'mean': mean over cycles), log-linearly
    interpolated between grid budgets; ``(value, exact grid budget or None)``; value ``None`` when not
    reached, ``< b0`` reported by returning the first budget."""
    budgets = sorted({r["budget"] for r in _sel(runs, variant=variant, **kw)})
    i = 1 if crit == "worst" else 0
    ys = [best(runs, test, crit, variant=variant, budget=b, **kw)[1][i] for b in budgets]
    for j, (b, y) in enumerate(zip(budgets, ys)):
        if y >= target:
            if j == 0:
                return float(b), b, True
            b0, y0 = budgets[j - 1], ys[j - 1]
            f = (target - y0) / (y - y0)
            return float(np.exp(np.log(b0) + f * (np.log(b) - np.log(b0)))), b, False
    return None, None, False


def _paired_diff(rs, test, speed, budget, ikv):
    """Best IK variant minus best Gaussian (each at its best sigma), mean accuracy over cycles,
    paired by seed: ``mean +- standard error``."""
    bg = best(rs, test, variant="gaussian", speed=speed, budget=budget)
    cand = [(v, best(rs, test, variant=v, speed=speed, budget=budget)) for v in ikv]
    cand = [(v, b) for v, b in cand if b is not None]
    if bg is None or not cand:
        return ""
    v, bi = max(cand, key=lambda x: x[1][1][0])
    g = {r["seed"]: np.mean(r["accuracy"][test]) for r in _sel(rs, variant="gaussian", speed=speed, budget=budget, sigma=bg[0])}
    i = {r["seed"]: np.mean(r["accuracy"][test]) for r in _sel(rs, variant=v, speed=speed, budget=budget, sigma=bi[0])}
    d = np.array([i[k] - g[k] for k in g if k in i])
    se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.nan
    return f"{d.mean():+.4f} +- {se:.4f}"


def _ratio(need, variants, bmin, bmax):
    g = need["gaussian"][0]
    iks = [need[v][0] for v in variants if v != "gaussian" and need[v][0] is not None]
    if g is not None and iks:
        return ("<= " if min(iks) == bmin else "") + f"{min(iks) / g:.2f}"
    if g is None and iks:
        return f"< {min(iks) / bmax:.2f}"
    return "n/a"


def _motion(omega):
    return "translate" if omega == 0 else f"translate+rotate {omega:g} rad/s"


def tables(runs) -> str:
    L = []
    keys = sorted({(r["scene"], r["omega"]) for r in runs}, key=lambda k: (list(DEFAULTS).index(k[0]), k[1]))
    variants = [v for v in VARIANTS if any(r["variant"] == v for r in runs)]
    for test in TESTS:
        L.append(f"**{test} test set** - each heuristic at its best sigma (by mean accuracy over the cycles on "
                 f"this test set; sigma in brackets), mean / worst-cycle accuracy of the seed-mean curve, mean "
                 f"collision recall:")
        L.append("")
        L.append("| scene | motion | speed m/s | budget | " + " | ".join(NAMES[v] for v in variants) +
                 " | best IK - best Gaussian (mean acc, paired by seed, +- s.e.) | seeds |")
        L.append("|---|---|---|---|" + "---|" * len(variants) + "---|---|")
        for scene, omega in keys:
            rs = _sel(runs, scene=scene, omega=omega)
            for speed in sorted({r["speed"] for r in rs}):
                for budget in sorted({r["budget"] for r in rs}):
                    cells, bests = [], {}
                    for v in variants:
                        b = best(rs, test, variant=v, speed=speed, budget=budget)
                        if b is None:
                            cells.append("")
                            continue
                        s, (m, w, rc) = b
                        bests[v] = m
                        sig = "" if v == "ik_exact" else f" ({s:g})"
                        cells.append(f"{m:.4f} / {w:.4f} / {rc:.3f}{sig}")
                    diff = _paired_diff(rs, test, speed, budget, [v for v in variants if v != "gaussian"])
                    sigma0 = _sel(rs, variant=variants[0])[0]["sigma"]
                    n = len(_sel(rs, speed=speed, budget=budget, variant=variants[0], sigma=sigma0))
                    L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {budget} | " + " | ".join(cells) +
                             f" | {diff} | {n} |")
        L.append("")
    # curve over sigma
    L.append("Accuracy over sigma (mean over cycles and seeds; boundary test set accuracy / recall, then uniform "
             "accuracy), at the middle budget of the grid ('IK, all exact' does not use sigma: one entry):")
    L.append("")
    sig_all = sorted({r["sigma"] for r in runs if r["variant"] != "ik_exact"})
    L.append("| scene | motion | speed m/s | budget | heuristic | " + " | ".join(f"sigma {s:g}" for s in sig_all) + " |")
    L.append("|---|---|---|---|---|" + "---|" * len(sig_all))
    for scene, omega in keys:
        rs = _sel(runs, scene=scene, omega=omega)
        bs = sorted({r["budget"] for r in rs})
        b_mid = bs[(len(bs) - 1) // 2]
        for speed in sorted({r["speed"] for r in rs}):
            for v in variants:
                cells = []
                for s in sig_all:
                    sel = _sel(rs, speed=speed, budget=b_mid, variant=v, sigma=0.0 if v == "ik_exact" else s)
                    if v == "ik_exact" and s != sig_all[0]:
                        sel = []
                    if not sel:
                        cells.append("")
                        continue
                    mb, _, rb = _stats(sel, "boundary")
                    mu, _, _ = _stats(sel, "uniform")
                    cells.append(f"{mb:.3f} / {rb:.3f} / {mu:.4f}")
                L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {b_mid} | {NAMES[v]} | " + " | ".join(cells) + " |")
    L.append("")
    # budget needed, fixed targets
    L.append("Budget (new labels per cycle, support re-labelling on top) each heuristic needs at its best sigma "
             "(chosen per budget) to hold the target in every cycle (worst cycle of the seed-mean curve), "
             "log-linearly interpolated between grid budgets ('> b': not reached in the grid, '<= b': already at "
             "the smallest). Target: 0.97 for the planar arms, the t = 0 accuracy for Panda (uniform test set):")
    L.append("")
    L.append("| scene | motion | speed m/s | target | " + " | ".join(NAMES[v] for v in variants) +
             " | best IK / Gaussian |")
    L.append("|---|---|---|---|" + "---|" * len(variants) + "---|")
    for scene, omega in keys:
        rs = _sel(runs, scene=scene, omega=omega)
        acc0 = float(np.mean([r["acc0"]["uniform"] for r in rs]))
        target = DEFAULTS[scene][2] if DEFAULTS[scene][2] is not None else acc0
        bmax = max(r["budget"] for r in rs)
        bmin = min(r["budget"] for r in rs)
        for speed in sorted({r["speed"] for r in rs}):
            need = {v: budget_needed(rs, "uniform", target, v, speed=speed) for v in variants}
            cells = [f"> {bmax}" if need[v][0] is None else (f"<= {bmin}" if need[v][2] else f"{need[v][0]:.0f}")
                     for v in variants]
            L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {target:.4f} | " + " | ".join(cells) +
                     f" | {_ratio(need, variants, bmin, bmax)} |")
    L.append("")
    # budget needed to match the Gaussian heuristic
    L.append("Budget the IK variants need (best sigma per budget, interpolated) to match the *mean* accuracy over "
             "the cycles that the Gaussian heuristic reaches at its best sigma with budget B; ratio = IK budget / B "
             "(the issue's claim: <= 0.5 at the fastest speed). '<= b' = already matched at the smallest budget "
             "(ratio an upper bound), '> b' = not matched in the grid:")
    L.append("")
    ikv = [v for v in variants if v != "gaussian"]
    L.append("| scene | motion | speed m/s | test set | B | Gaussian mean acc at B | " +
             " | ".join(NAMES[v] for v in ikv) + " | best ratio |")
    L.append("|---|---|---|---|---|---|" + "---|" * len(ikv) + "---|")
    for scene, omega in keys:
        rs = _sel(runs, scene=scene, omega=omega)
        bs = sorted({r["budget"] for r in rs})
        for test in TESTS:
            for speed in sorted({r["speed"] for r in rs}):
                for B in bs[1:]:
                    target = best(rs, test, "mean", variant="gaussian", speed=speed, budget=B)[1][0]
                    need = {v: budget_needed(rs, test, target, v, crit="mean", speed=speed) for v in ikv}
                    cells = [f"> {bs[-1]}" if need[v][0] is None else (f"<= {bs[0]}" if need[v][2] else f"{need[v][0]:.0f}")
                             for v in ikv]
                    vals = [need[v][0] for v in ikv if need[v][0] is not None]
                    if vals:
                        m = min(vals)
                        ratio = ("<= " if m == bs[0] else "") + f"{m / B:.2f}"
                    else:
                        ratio = f"> {bs[-1] / B:.2f}"
                    L.append(f"| {scene} | {_motion(omega)} | {speed:g} | {test} | {B} | {target:.4f} | " +
                             " | ".join(cells) + f" | {ratio} |")
    return "\n".join(L)


def plot(runs, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = [s for s in DEFAULTS if any(r["scene"] == s for r in runs)]
    cols = {"gaussian": "tab:blue", "ik": "tab:red", "ik_half": "tab:orange", "ik_exact": "tab:green"}
    fig, axes = plt.subplots(3, len(scenes), figsize=(4.4 * len(scenes), 9.0), squeeze=False)
    for j, scene in enumerate(scenes):
        rs = _sel(runs, scene=scene, omega=0.0) or _sel(runs, scene=scene)
        vmax = max(r["speed"] for r in rs)
        bs = sorted({r["budget"] for r in rs})
        b_mid = bs[(len(bs) - 1) // 2]
        sig_all = sorted({r["sigma"] for r in rs if r["variant"] != "ik_exact"})
        for row, (test, what) in enumerate((("boundary", 0), ("boundary", 2))):
            ax = axes[row, j]
            for v in VARIANTS:
                sp = sorted({r["speed"] for r in rs})
                for speed, ls in zip(sorted({sp[0], sp[-1]}), (":", "-") if len(sp) > 1 else ("-",)):
                    if v == "ik_exact":
                        sel = _sel(rs, variant=v, speed=speed, budget=b_mid)
                        if sel:
                            ax.axhline(_stats(sel, test)[what], color=cols[v], ls=ls, lw=1)
                        continue
                    ys = [(_stats(_sel(rs, variant=v, speed=speed, budget=b_mid, sigma=s), test)[what]
                           if _sel(rs, variant=v, speed=speed, budget=b_mid, sigma=s) else np.nan) for s in sig_all]
                    ax.plot(sig_all, ys, ls, color=cols[v], marker="o", ms=3,
                            label=f"{NAMES[v]} {speed:g} m/s" if row == 0 else None)
            ax.set_xscale("log")
            ax.set_xticks(sig_all)
            ax.set_xticklabels([f"{x:g}" for x in sig_all])
            ax.minorticks_off()
            ax.set_xlabel("sigma (normalised joint units)")
            ax.set_ylabel(("mean accuracy" if what == 0 else "mean collision recall") + " (boundary set)")
            ax.set_title(f"{scene}, budget {b_mid}, dotted slowest / solid fastest speed" +
                         ("\n(IK all exact: horizontal lines)" if row == 0 else ""), fontsize=8)
            if row == 0:
                ax.legend(fontsize=5, ncol=2)
        ax = axes[2, j]
        for v in VARIANTS:
            for test, ls in (("uniform", "-"), ("boundary", "--")):
                ys = [best(rs, test, "worst", variant=v, speed=vmax, budget=b)[1][1]
                      if _sel(rs, variant=v, speed=vmax, budget=b) else np.nan for b in bs]
                ax.plot(bs, ys, ls, color=cols[v], marker="o", ms=3, label=f"{NAMES[v]} {test}")
        ax.set_xscale("log")
        ax.set_xticks(bs)
        ax.set_xticklabels([str(b) for b in bs])
        ax.minorticks_off()
        ax.set_xlabel("labels per cycle (allowance)")
        ax.set_ylabel(f"worst-cycle accuracy at best sigma, {vmax:g} m/s")
        ax.legend(fontsize=5)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="*", default=["planar_2dof_moving", "planar_4dof_moving"])
    p.add_argument("--speeds", nargs="*", type=float, default=[0.05, 0.2, 0.5])
    p.add_argument("--omega", nargs="*", type=float, default=[0.0], help="spin rates (0: translating only)")
    p.add_argument("--budgets", nargs="*", type=int, default=None, help="override every scene's budget grid")
    p.add_argument("--sigmas", nargs="*", type=float, default=[0.01, 0.02, 0.05, 0.1])
    p.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--cycles", type=int, default=50)
    p.add_argument("--dt", type=float, default=0.1)
    p.add_argument("--test", type=int, default=None, help="override the uniform test-set size")
    p.add_argument("--boundary", type=int, default=1000, help="boundary test configurations per cycle")
    p.add_argument("--band", type=float, default=0.02, help="boundary test set: |signed distance| <= band (m)")
    p.add_argument("--out", default=None, help="json file (default bench/results/dynamic_sigma_<scene>.json)")
    p.add_argument("--diagnose-table", action="store_true", dest="diagnose_table",
                   help="print the table of dynamic_sigma_diagnose.json (no run)")
    p.add_argument("--diagnose", action="store_true", help="signed distance of unshifted / shifted support "
                   "points at t + dt (seed 0, 20 cycles, per scene and speed); writes dynamic_sigma_diagnose.json")
    p.add_argument("--table", action="store_true")
    p.add_argument("--plot", action="store_true")
    args = p.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.diagnose_table:
        print("| scene | speed m/s | support point at t | unshifted at t + dt (Gaussian centre) | "
              "IK-shifted at t + dt (IK centre) | n |")
        print("|---|---|---|---|---|---|")
        for d in json.loads((RESULTS / "dynamic_sigma_diagnose.json").read_text()):
            cells = [f"{100 * d[k]['median']:.1f} cm / {d[k]['within_2cm']:.2f}"
                     for k in ("support at t", "unshifted at t+dt", "IK-shifted at t+dt")]
            print(f"| {d['scene']} | {d['speed']:g} | " + " | ".join(cells) + f" | {d['support at t']['n']} |")
        return 0
    if args.diagnose:
        res = []
        for name in args.scenes:
            for omega in args.omega:
                for speed in args.speeds:
                    d = diagnose(name, speed, omega)
                    res.append(dict(scene=name, speed=speed, omega=omega, **d))
                    print(name, speed, omega, json.dumps(d), flush=True)
        (RESULTS / "dynamic_sigma_diagnose.json").write_text(json.dumps(res, indent=1))
        return 0
    if args.table or args.plot:
        runs = []
        for f in sorted(RESULTS.glob("dynamic_sigma_planar*.json")) + sorted(RESULTS.glob("dynamic_sigma_panda*.json")):
            d = json.loads(f.read_text())
            runs += d["runs"]
            print({k: v for k, v in d.items() if k != "runs"})
        if args.table:
            print(tables(runs))
        if args.plot:
            plot(runs, RESULTS / "dynamic_sigma.png")
        return 0
    for name in args.scenes:
        budgets, n_test, _ = DEFAULTS[name]
        budgets = args.budgets or budgets
        n_test = args.test or n_test
        t0 = time.perf_counter()
        runs, cases = [], []
        for omega in args.omega:
            for speed in args.speeds:
                r, m = run_case(name, speed, omega, budgets, list(range(args.seeds)), args.cycles, args.dt, n_test,
                                args.boundary, args.band, args.sigmas, args.variants, lambda s: print(s, flush=True))
                runs += r
                cases.append(dict(speed=speed, omega=omega, **m))
        meta = dict(scene=name, date=time.strftime("%Y-%m-%d"), machine=f"{platform.machine()} {platform.node()}",
                    seeds=args.seeds, cycles=args.cycles, dt=args.dt, test=n_test, boundary=args.boundary,
                    band=args.band, budgets=budgets, speeds=args.speeds, omega=args.omega, sigmas=args.sigmas,
                    variants=args.variants, cases=cases, wall_s=time.perf_counter() - t0,
                    command="bench/bench_dynamic_sigma.py " + " ".join(sys.argv[1:]))
        out = Path(args.out) if args.out else RESULTS / f"dynamic_sigma_{name}.json"
        out.write_text(json.dumps({**meta, "runs": runs}))
        print(f"{name}: {len(runs)} runs in {meta['wall_s']:.0f} s -> {out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
