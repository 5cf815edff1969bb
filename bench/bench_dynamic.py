"""Dynamic Fastron benchmark (issue 5): Gaussian vs IK-shift exploitation at equal labelling budgets.

For each scene, obstacle motion (translating, translating + rotating), speed, labelling budget
(allowance per cycle), heuristic and seed: train the model at t = 0 (static active learning, memory
dropped), then run ``--cycles`` update cycles at ``--dt`` and score the model after every cycle
against ground truth on a fixed uniform test set (the same configurations for every run; labels at
every cycle time computed once per scene/motion/speed). The moving obstacles get an
:class:`~fastron_ompl.tracking.worlds.OrbitMotion`: a circle about the robot's base through their scene
position at the given tangential speed (so they stay within reach at every speed; without spin a
pure translation), spinning about their own vertical axis at ``--omega`` rad/s in the rotating case.
Truth-driven world (the tracker-driven switch is exercised in the tests).

Output: ``bench/results/dynamic.json`` (per-run curves and cost breakdowns) and, with ``--plot``,
``bench/results/dynamic.png``; ``--table`` prints the markdown tables from the json.

    .venv/bin/python bench/bench_dynamic.py --scenes planar_2dof_moving --seeds 5
    .venv/bin/python bench/bench_dynamic.py --table --plot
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

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.dynamic.updater import COST_KEYS, CycleSettings, DynamicUpdater, gt_check_seconds, initial_model  # noqa: E402
from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.tracking.worlds import OrbitMotion, TruthWorld  # noqa: E402
from fastron_ompl.world.scene import load_scene, scenes_dir  # noqa: E402

RESULTS = ROOT / "bench" / "results"
DEFAULTS = {   # scene -> (budgets, test-set size, target accuracy or None = accuracy at t0)
    "planar_2dof_moving": ([25, 50, 100, 200], 10000, 0.97),
    "planar_4dof_moving": ([50, 100, 200, 400], 5000, 0.97),
    "panda_moving": ([100, 200, 400], 2000, None),
}
def scene_with_motion(name, speed, omega, t_mid=None):
    """The scene with every moving obstacle on an orbit about the robot's base (vertical axis through
    the origin) from its scene position at ``speed`` m/s (alternating directions), spinning at
    ``omega`` rad/s: it stays within reach at every speed."""
    scene = load_scene(scenes_dir() / f"{name}.yaml")
    k = 0
    for o in scene.obstacles:
        if not o.moving:
            continue
        o.motion = OrbitMotion(o.pose0, (0.0, 0.0, 0.0), speed * (1 if k % 2 == 0 else -1), omega)
        k += 1
    return scene


def run_case(name, speed, omega, budgets, seeds, cycles, dt, n_test, heuristics, log):
    t_mid = 0.5 * cycles * dt
    scene = scene_with_motion(name, speed, omega, t_mid)
    robot = scene.build_robot()
    truth = GroundTruthChecker.from_scene(scene, robot)
    Qt = robot.sample_uniform(n_test, np.random.default_rng(12345))
    times = [0.0] + [(c + 1) * dt for c in range(cycles)]
    labels = []
    for t in times:
        truth.set_poses(scene.obstacle_poses(t))
        labels.append(truth.labels(Qt))
    truth.set_poses(scene.obstacle_poses(0.0))
    gt = gt_check_seconds(truth, robot, np.random.default_rng(1))
    out = []
    for seed in seeds:
        checker = GroundTruthChecker.from_scene(scene, robot, t=0.0)
        t0 = time.perf_counter()
        base = initial_model(scene.model, robot, checker, np.random.default_rng(seed))
        train_s = time.perf_counter() - t0
        acc0 = float(np.mean(base.predict(Qt) == labels[0]))
        for budget in budgets:
            for h in heuristics:
                model = copy.deepcopy(base)
                checker.set_poses(scene.obstacle_poses(0.0))
                rng = np.random.default_rng([seed, budget, 7])
                upd = DynamicUpdater(model, robot, checker, TruthWorld.from_scene(scene), h,
                                     CycleSettings(allowance=budget, sigma=scene.model.sigma,
                                                   exploration=scene.model.exploration), rng)
                acc, rec, cost = [acc0], [], {k: 0.0 for k in COST_KEYS}
                n_labels = n_support = n_targets = 0
                for c in range(cycles):
                    rep = upd.step(c * dt, dt)
                    p = model.predict(Qt)
                    y = labels[c + 1]
                    acc.append(float(np.mean(p == y)))
                    rec.append(float(np.mean(p[y == 1] == 1)) if np.any(y == 1) else float("nan"))
                    for k in COST_KEYS:
                        cost[k] += rep.seconds[k] / cycles
                    n_labels += rep.n_labels / cycles
                    n_support += rep.n_support / cycles
                    n_targets += rep.n_targets / cycles
                out.append(dict(scene=name, speed=speed, omega=omega, seed=seed, budget=budget, heuristic=h,
                                acc0=acc0, accuracy=acc, recall=rec, cost=cost, gt_seconds=gt, train_s=train_s,
                                labels_per_cycle=n_labels, support=n_support, targets_per_cycle=n_targets))
                log(f"{name} v={speed} w={omega} seed={seed} budget={budget} {h}: acc0 {acc0:.4f} "
                    f"mean {np.mean(acc[1:]):.4f} min {np.min(acc[1:]):.4f} "
                    f"cost {sum(cost.values()) / gt:.0f} GT eq. ({n_labels:.0f} labels, {n_support:.0f} SV)")
    return out


# ------------------------------------------------------------------------------------- report

def _curve(runs):
    return np.mean([r["accuracy"][1:] for r in runs], axis=0)


def tables(results) -> str:
    runs = results["runs"]
    lines = []
    keys = sorted({(r["scene"], r["omega"]) for r in runs}, key=lambda k: (list(DEFAULTS).index(k[0]), k[1]))
    lines.append("| scene | motion | speed m/s | budget | Gaussian acc mean / worst cycle | IK acc mean / worst cycle | "
                 "Gaussian recall | IK recall | seeds |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for scene, omega in keys:
        for speed in sorted({r["speed"] for r in runs if r["scene"] == scene}):
            for budget in sorted({r["budget"] for r in runs if r["scene"] == scene}):
                sel = {h: [r for r in runs if (r["scene"], r["omega"], r["speed"], r["budget"], r["heuristic"]) ==
                           (scene, omega, speed, budget, h)] for h in ("gaussian", "ik")}
                if not sel["gaussian"] or not sel["ik"]:
                    continue
                cg, ci = _curve(sel["gaussian"]), _curve(sel["ik"])
                rg = np.nanmean([np.nanmean(r["recall"]) for r in sel["gaussian"]])
                ri = np.nanmean([np.nanmean(r["recall"]) for r in sel["ik"]])
                motion = "translate" if omega == 0 else f"translate+rotate {omega:g} rad/s"
                lines.append(f"| {scene} | {motion} | {speed:g} | {budget} | {cg.mean():.4f} / {cg.min():.4f} | "
                             f"**{ci.mean():.4f}** / {ci.min():.4f} | {rg:.4f} | {ri:.4f} | {len(sel['ik'])} |")
    # budget needed to hold the target
    lines.append("")
    lines.append("Smallest budget (labels per cycle on top of the support re-labelling, from the grid) whose "
                 "seed-mean accuracy stays at or above the target in every cycle ('>' = none in the grid):")
    lines.append("")
    lines.append("| scene | motion | speed m/s | target | Gaussian budget | IK budget | IK / Gaussian |")
    lines.append("|---|---|---|---|---|---|---|")
    for scene, omega in keys:
        target = DEFAULTS[scene][2]
        if target is None:
            target = float(np.mean([r["acc0"] for r in runs if r["scene"] == scene and r["omega"] == omega]))
        budgets = sorted({r["budget"] for r in runs if r["scene"] == scene})
        for speed in sorted({r["speed"] for r in runs if r["scene"] == scene}):
            need = {}
            for h in ("gaussian", "ik"):
                need[h] = None
                for b in budgets:
                    sel = [r for r in runs if (r["scene"], r["omega"], r["speed"], r["budget"], r["heuristic"]) ==
                           (scene, omega, speed, b, h)]
                    if sel and _curve(sel).min() >= target:
                        need[h] = b
                        break
            fmt = {h: (str(need[h]) if need[h] is not None else f"> {budgets[-1]}") for h in need}
            ratio = f"{need['ik'] / need['gaussian']:.2f}" if need["ik"] and need["gaussian"] else "n/a"
            motion = "translate" if omega == 0 else f"translate+rotate {omega:g} rad/s"
            lines.append(f"| {scene} | {motion} | {speed:g} | {target:.4f} | {fmt['gaussian']} | {fmt['ik']} | {ratio} |")
    # cost
    lines.append("")
    lines.append("Cost per cycle (mean over cycles, seeds, speeds and motions), in ground-truth-check equivalents "
                 "(one `checker.labels` call per configuration, timed in the same run):")
    lines.append("")
    lines.append("| scene | heuristic | budget | support pts | labels | targets | jacobians | sampling | labelling | update | "
                 "total GT eq. | ms | one GT check µs |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for scene in sorted({r["scene"] for r in runs}, key=list(DEFAULTS).index):
        for h in ("gaussian", "ik"):
            for budget in sorted({r["budget"] for r in runs if r["scene"] == scene}):
                sel = [r for r in runs if r["scene"] == scene and r["heuristic"] == h and r["budget"] == budget]
                if not sel:
                    continue
                gt = np.mean([r["gt_seconds"] for r in sel])
                c = {k: np.mean([r["cost"][k] for r in sel]) for k in COST_KEYS}
                tot = sum(c.values())
                lines.append(f"| {scene} | {h} | {budget} | {np.mean([r['support'] for r in sel]):.0f} | "
                             f"{np.mean([r['labels_per_cycle'] for r in sel]):.0f} | " +
                             " | ".join(f"{c[k] / gt:.0f}" for k in COST_KEYS) +
                             f" | **{tot / gt:.0f}** | {tot * 1e3:.1f} | {gt * 1e6:.1f} |")
    return "\n".join(lines)


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = results["runs"]
    scenes = [s for s in DEFAULTS if any(r["scene"] == s for r in runs)]
    fig, axes = plt.subplots(2, len(scenes), figsize=(4.2 * len(scenes), 6.4), squeeze=False)
    for j, scene in enumerate(scenes):
        rs = [r for r in runs if r["scene"] == scene]
        vmax = max(r["speed"] for r in rs)
        omega = max(r["omega"] for r in rs)
        b_mid = sorted({r["budget"] for r in rs})[len({r["budget"] for r in rs}) // 2]
        ax = axes[0, j]
        for h, col in (("gaussian", "tab:blue"), ("ik", "tab:red")):
            sel = [r for r in rs if r["speed"] == vmax and r["omega"] == omega and r["budget"] == b_mid and r["heuristic"] == h]
            if sel:
                ax.plot(np.arange(1, len(sel[0]["accuracy"])), _curve(sel), color=col, label=h)
        ax.set_title(f"{scene}\n{vmax:g} m/s, rotate {omega:g} rad/s, budget {b_mid}", fontsize=9)
        ax.set_xlabel("cycle")
        ax.set_ylabel("accuracy (uniform test set)")
        ax.legend(fontsize=8)
        ax = axes[1, j]
        for h, col in (("gaussian", "tab:blue"), ("ik", "tab:red")):
            for speed, ls in zip(sorted({r["speed"] for r in rs}), (":", "--", "-")):
                bs = sorted({r["budget"] for r in rs})
                ys = []
                for b in bs:
                    sel = [r for r in rs if r["speed"] == speed and r["omega"] == omega and r["budget"] == b
                           and r["heuristic"] == h]
                    ys.append(_curve(sel).min() if sel else np.nan)
                ax.plot(bs, ys, ls, color=col, marker="o", ms=3, label=f"{h} {speed:g} m/s")
        ax.set_xscale("log")
        ax.set_xlabel("labels per cycle (allowance)")
        ax.set_ylabel("worst-cycle accuracy")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="*", default=list(DEFAULTS))
    p.add_argument("--speeds", nargs="*", type=float, default=[0.05, 0.2, 0.5])
    p.add_argument("--omega", nargs="*", type=float, default=[0.0, 1.0], help="spin rates (0: translating only)")
    p.add_argument("--budgets", nargs="*", type=int, default=None, help="override every scene's budget grid")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--cycles", type=int, default=50)
    p.add_argument("--dt", type=float, default=0.1)
    p.add_argument("--test", type=int, default=None, help="override the test-set size")
    p.add_argument("--out", default=None, help="json file (default bench/results/dynamic_<scene>.json per scene)")
    p.add_argument("--table", action="store_true", help="print the tables from the results json files")
    p.add_argument("--plot", action="store_true", help="write bench/results/dynamic.png from the json files")
    args = p.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    if args.table or args.plot:
        runs, meta = [], []
        for f in sorted(RESULTS.glob("dynamic_*.json")):
            d = json.loads(f.read_text())
            runs += d["runs"]
            meta.append({k: v for k, v in d.items() if k != "runs"})
        res = {"runs": runs}
        if args.table:
            for m in meta:
                print(m)
            print(tables(res))
        if args.plot:
            plot(res, RESULTS / "dynamic.png")
        return 0
    for name in args.scenes:
        budgets, n_test, _ = DEFAULTS[name]
        budgets = args.budgets or budgets
        n_test = args.test or n_test
        t0 = time.perf_counter()
        runs = []
        for omega in args.omega:
            for speed in args.speeds:
                runs += run_case(name, speed, omega, budgets, list(range(args.seeds)), args.cycles, args.dt, n_test,
                                 ("gaussian", "ik"), lambda s: print(s, flush=True))
        meta = dict(scene=name, date=time.strftime("%Y-%m-%d"), machine=f"{platform.machine()} {platform.node()}",
                    seeds=args.seeds, cycles=args.cycles, dt=args.dt, test=n_test, budgets=budgets,
                    speeds=args.speeds, omega=args.omega, wall_s=time.perf_counter() - t0,
                    command="bench/bench_dynamic.py " + " ".join(sys.argv[1:]))
        out = Path(args.out) if args.out else RESULTS / f"dynamic_{name}.json"
        out.write_text(json.dumps({**meta, "runs": runs}))
        print(f"{name}: {len(runs)} runs in {meta['wall_s']:.0f} s -> {out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
