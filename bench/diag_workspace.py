"""Where the workspace model's false alarms come from (issue 20): train once, score per ball.

    .venv/bin/python bench/diag_workspace.py --scene ur10_bins [--n-initial 10000 --rounds 5 --allowance 1500]
        [--beta B] [--max-points M] [--grid G ...] [--model-file F] [--val-seed 100] [--n-val 3000]

Trains the scene's workspace model once (seeded, or loads ``--model-file``), then on ``--n-val``
held-out configurations drawn with ``--val-seed`` (not the benchmark's test seed) scores it against
the exact ball checker on the same cover (its label source) and coal on the meshes; splits the
disagreements with the exact checker into false alarms and misses; for each false alarm finds the
balls that raise it (their radius, link, and the ball's clearance to the obstacles, exact signed
distance minus radius); per radius, the share of free ball queries the model calls colliding; the
same with the models' dense (untabulated) margins and with finer grids; and the accuracy at margin
thresholds above 0. Writes ``bench/results/diag_<scene>.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.geometry.collision import GroundTruthChecker  # noqa: E402
from fastron_ompl.geometry.exact_balls import ExactBallChecker, points_signed_distance  # noqa: E402
from fastron_ompl.models.io import load_model, save_model  # noqa: E402
from fastron_ompl.models.training import label_source, train_model  # noqa: E402
from fastron_ompl.models.workspace import WorkspaceFastron  # noqa: E402
from fastron_ompl.world.scene import load_scene, scenes_dir  # noqa: E402


def ball_values(model, Q):
    """Per-ball tabulated margins (N, n_balls) at the configurations ``Q``."""
    P = model.ball_centres(Q)
    V = np.empty(P.shape[:2])
    for k in range(model.n_balls):
        V[:, k] = model._group_margin(int(model.ball_group[k]), P[:, k])
    return P, V


def dense_values(model, P, V, band=-0.5):
    """``V`` with the models' dense (untabulated) margins wherever the tabulated one is above ``band``
    (far below 0 the grid cannot flip a sign)."""
    Vd = V.copy()
    for g, m in model.models_.items():
        sel = (V > band) & (model.ball_group == g)[None]
        if sel.any():
            Vd[sel] = m.margin(None, X=P[sel])
    return Vd


def effective(model, V, descend=0.0):
    """Which balls' values count per configuration (the query's tree rule): a top ball without children,
    or with children and value <= ``descend``; a child where its parent's value > ``descend``."""
    par = model.ball_parent
    has_kids = np.isin(np.arange(model.n_balls), par)
    E = np.zeros(V.shape, dtype=bool)
    top = par < 0
    E[:, top & ~has_kids] = True
    E[:, top & has_kids] = V[:, top & has_kids] <= descend
    kid = ~top
    E[:, kid] = V[:, par[kid]] > descend
    return E


def tree_margin(model, V, descend=0.0):
    E = effective(model, V, descend)
    return np.where(E, V, -np.inf).max(axis=1), E


def clearance(model, exact_labels, P):
    """Signed distance of each ball centre to the obstacles minus its radius (N, n_balls)."""
    n, b = P.shape[:2]
    d = np.empty(n * b)
    points_signed_distance(np.ascontiguousarray(P.reshape(-1, 3)), exact_labels._kind, exact_labels._prm,
                           exact_labels._oR, exact_labels._ot, d)
    return d.reshape(n, b) - model.ball_radii[None]


def scores(pred, y_coal, y_exact):
    c = y_coal == 1
    return {"acc_coal": float(np.mean(pred == c)), "recall_coal": float(np.mean(pred[c])),
            "acc_exact": float(np.mean(pred == y_exact)), "recall_exact": float(np.mean(pred[y_exact])),
            "false_alarms_vs_exact": int(np.sum(pred & ~y_exact)), "misses_vs_exact": int(np.sum(~pred & y_exact))}


def regrid(model, spacing):
    """The same trained models tabulated on a grid of ``spacing``."""
    m2 = WorkspaceFastron(model.robot, **{**model.get_params(), "grid_spacing": spacing})
    m2.models_ = model.models_
    m2.base_collides_ = model.base_collides_
    m2.set_ball_order(model.ball_order_)
    m2._tabulate()
    return m2


def print_table(paths) -> None:
    """BENCHMARKS.md's table of diagnosis files: per file the per-radius budget, the model against
    the exact ball checker and coal on the validation set, the false alarms' culprit balls, the
    per-ball false-alarm rate of the busiest radii, and the recall left at a margin threshold of 0.05."""
    outs = [json.loads(Path(p).read_text()) for p in paths]
    for out, path in zip(outs, paths):
        print(f"Source: `{path}`, {out['date']}, load {out['load'][0]:.1f}; table by "
              f"`.venv/bin/python bench/diag_workspace.py --table {' '.join(paths)}`.")
    print()
    print("| scene | support points / updates per radius, at most | support points | model vs coal: acc / recall | "
          "exact balls vs coal: acc | model vs exact balls: acc / false alarms / misses | radii at their cap | "
          "false alarms: culprit balls' clearance, median mm / max abs(alpha) within 30 mm, median | "
          "beta | per-ball false alarms, 8 / 12 / 18 mm balls | recall vs exact balls at threshold 0.05 | "
          "untabulated margins: acc vs coal / false alarms vs exact balls |")
    print("|---" * 12 + "|")
    for out in outs:
        m, e, fa = out["model"], out["exact_vs_coal"], out["false_alarms"]
        rows = {f"{r['radius_mm']:.0f}": r for r in out["per_radius"]}
        capped = sum(1 for r in out["per_radius"] if r["support"] >= out["max_support_points"]
                     or r.get("n_updates", 0) >= out["max_updates"])
        t05 = next(t for t in out["thresholds"] if t["threshold"] == 0.05)
        clear = fa["culprit_clearance_mm_quantiles"]
        print(f"| `{out['scene']}` | {out['max_support_points']} / {out['max_updates']} | {out['support']} | "
              f"{100 * m['acc_coal']:.2f} % / {100 * m['recall_coal']:.2f} % | {100 * e['acc_coal']:.2f} % | "
              f"{100 * m['acc_exact']:.2f} % / {m['false_alarms_vs_exact']} / {m['misses_vs_exact']} | {capped} | "
              f"{clear['0.5']:.0f} / {fa['culprit_max_abs_alpha_within_30mm_q10_q50_q90'][1]:.0f} | "
              + f"{out['beta']:g} | " + " / ".join(f"{100 * rows[k]['fa_rate']:.2f} %" for k in ("8", "12", "18"))
              + f" | {100 * t05['recall_exact']:.1f} % | "
              + (f"{100 * out['dense']['acc_coal']:.2f} % / {out['dense']['false_alarms_vs_exact']} |" if "dense" in out
                 else "not run |"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="ur10_bins")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-initial", type=int, default=10000, dest="n_initial")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--allowance", type=int, default=1500)
    ap.add_argument("--beta", type=float)
    ap.add_argument("--gamma", type=float)
    ap.add_argument("--max-points", type=int, dest="max_points")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="other model settings (numbers)")
    ap.add_argument("--grid", type=float, nargs="*", default=[], help="also tabulate on these grid spacings (m)")
    ap.add_argument("--dense", action="store_true", help="also the dense margins (slow)")
    ap.add_argument("--val-seed", type=int, default=100, dest="val_seed")
    ap.add_argument("--n-val", type=int, default=3000, dest="n_val")
    ap.add_argument("--model-file")
    ap.add_argument("--out")
    ap.add_argument("--table", nargs="+", metavar="JSON", help="print the table of diagnosis files (no run)")
    args = ap.parse_args(argv)
    if args.table:
        print_table(args.table)
        return 0

    scene = load_scene(scenes_dir() / f"{args.scene}.yaml")
    budget = {"n_initial": args.n_initial, "rounds": args.rounds, "allowance": args.allowance}
    for k in ("beta", "gamma"):
        if getattr(args, k) is not None:
            budget[k] = getattr(args, k)
    for kv in args.set:
        k, v = kv.split("=")
        budget[k] = type(getattr(scene.model, k))(float(v))
    scene.model = dataclasses.replace(scene.model, **budget)
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    t = time.perf_counter()
    if args.model_file and Path(args.model_file).is_file():
        model = load_model(args.model_file, robot)
    else:
        if args.max_points is not None:
            import fastron_ompl.models.training as tr
            orig = tr.make_model

            def make(settings, robot, memory=0):
                m = orig(settings, robot, memory)
                m.max_points = args.max_points
                return m
            tr.make_model = make
        model = train_model(scene.model, robot, gt, np.random.default_rng(args.seed),
                            focus=np.vstack([scene.start, scene.goal]), n_focus=100)
        if args.model_file:
            Path(args.model_file).parent.mkdir(parents=True, exist_ok=True)
            save_model(model, args.model_file, scene.model)
    train_s = time.perf_counter() - t
    print(f"model: {model.n_support_} support, {train_s:.0f} s", flush=True)
    _, lab = label_source(scene.model, gt, robot)          # per-ball labels, the model's source
    exact = ExactBallChecker.from_scene(scene, robot, base=gt)
    Qv = robot.sample_uniform(args.n_val, np.random.default_rng(args.val_seed))
    y_coal = gt.labels(Qv)
    y_exact = exact.collides(Qv)
    u = model.margin(Qv)
    pred = u > 0
    m0 = model.models_[0]
    out = {"scene": args.scene, "budget": budget, "max_points": model.max_points, "support": int(model.n_support_),
           "max_support_points": m0.max_support_points, "max_updates": m0.max_updates, "beta": m0.beta,
           "gamma": m0.gamma, "model_file": args.model_file,
           "train_s": train_s, "n_val": args.n_val, "val_seed": args.val_seed,
           "exact_vs_coal": scores(y_exact, y_coal, y_exact), "model": scores(pred, y_coal, y_exact)}
    print("exact vs coal", out["exact_vs_coal"], "\nmodel", out["model"], flush=True)

    # per ball
    P, V = ball_values(model, Qv)
    um, E = tree_margin(model, V)
    assert np.allclose(um, u, atol=1e-5), "the per-ball reconstruction is the model's margin"
    Y = lab.ball_collisions(P, model.ball_radii)          # exact per-ball labels (parents too)
    C = clearance(model, lab, P)
    fa = pred & ~y_exact
    culprits = E & (V > 0) & ~Y                           # counted balls that raise a false alarm
    cl = C[fa][culprits[fa]]
    rad = np.broadcast_to(model.ball_radii, V.shape)[fa][culprits[fa]]
    is_kid = np.broadcast_to(model.ball_parent >= 0, V.shape)[fa][culprits[fa]]
    joint = np.broadcast_to(model.ball_joints, V.shape)[fa][culprits[fa]]
    n_culprits = culprits[fa].sum(axis=1)
    out["false_alarms"] = {
        "count": int(fa.sum()), "culprit_balls_per_config_median": float(np.median(n_culprits)) if fa.any() else None,
        "culprit_balls_per_config_max": int(n_culprits.max()) if fa.any() else None,
        "culprit_clearance_mm_quantiles": {q: 1e3 * float(np.quantile(cl, q)) for q in (0.1, 0.5, 0.9, 0.99)}
        if cl.size else None,
        # the clearance of the closest culprit per false alarm: how far outside its grown obstacle
        # the nearest wrong ball is
        "min_culprit_clearance_mm_per_config": (1e3 * np.array([C[i][culprits[i]].min()
                                                                for i in np.flatnonzero(fa)])).round(1).tolist(),
        "culprit_child_share": float(is_kid.mean()) if cl.size else None,
        "culprits_by_radius_mm": {f"{1e3 * r:.1f}": int(np.sum(rad == r)) for r in np.unique(rad)},
        "culprits_by_joint": {int(j): int(np.sum(joint == j)) for j in np.unique(joint)},
    }
    # per radius: false-alarm rate of counted free balls, and misses of counted colliding balls
    per_r = []
    for g, r in enumerate(model.radii_):
        cols = model.ball_group == g
        e, v, y, c = E[:, cols], V[:, cols], Y[:, cols], C[:, cols]
        free = e & ~y
        near = free & (c < 0.02)
        per_r.append({"radius_mm": 1e3 * r, "balls": int(cols.sum()), "children": int(np.sum(model.ball_parent[cols] >= 0)),
                      "counted_free": int(free.sum()), "fa": int(np.sum(free & (v > 0))),
                      "fa_rate": float(np.mean(v[free] > 0)) if free.any() else None,
                      "fa_rate_within_20mm": float(np.mean(v[near] > 0)) if near.any() else None,
                      "counted_coll": int(np.sum(e & y)), "miss": int(np.sum(e & y & (v <= 0))),
                      "support": int(len(model.models_[g].alpha_))})
    out["per_radius"] = per_r
    # the children are trained only on rows whose parent's label collides, queried where the parent's
    # model says so: is the culprit's parent free on the exact labels?
    par_k = np.broadcast_to(model.ball_parent, V.shape)[fa][culprits[fa]]
    rows_fa = np.repeat(np.flatnonzero(fa), culprits[fa].sum(axis=1))
    out["false_alarms"]["culprit_parent_free_share"] = float(np.mean(~Y[rows_fa, par_k])) if par_k.size else None
    # per false alarm: does every culprit have a parent free on the exact labels?
    out["false_alarms"]["configs_all_culprits_parent_free"] = int(sum(
        np.all(~Y[i, model.ball_parent[culprits[i]]]) for i in np.flatnonzero(fa)))
    # oracle descent: children count only where the parent's exact label collides
    Eo = effective(model, np.where(Y, 1.0, -1.0))
    uo = np.where(Eo, V, -np.inf).max(axis=1)
    out["oracle_parent_descent"] = scores(uo > 0, y_coal, y_exact)
    print("oracle parent descent", out["oracle_parent_descent"], flush=True)
    # parents' own false alarms: counted-or-not, parent model > 0 where its exact label is free
    tops = np.flatnonzero(np.isin(np.arange(model.n_balls), model.ball_parent))
    pv, py = V[:, tops], Y[:, tops]
    out["parents"] = {"n": int(len(tops)), "fa_rate": float(np.mean(pv[~py] > 0)), "miss_rate": float(np.mean(pv[py] <= 0)),
                      "collide_share": float(py.mean())}
    print("parents", out["parents"], flush=True)
    # the weights: near-duplicate rows of opposite labels need huge ones (a pair at kernel value k
    # with targets beta, -1 gets weights ~ (beta + k) / (1 - k^2))
    from scipy.spatial import cKDTree
    for g, r in zip(range(len(model.radii_)), per_r):
        m = model.models_[g]
        a, y, S = m.alpha_, m.support_labels_, m.support_features_
        r["n_updates"] = int(getattr(m, "n_updates_", -1))
        r["abs_alpha_q50_q99_max"] = ([float(np.quantile(np.abs(a), q)) for q in (0.5, 0.99)]
                                      + [float(np.abs(a).max())]) if len(a) else None
        if (y > 0).any() and (y < 0).any():
            d, _ = cKDTree(S[y < 0]).query(S[y > 0])
            r["opposite_pair_mm_q01_q10_q50"] = [1e3 * float(np.quantile(d, q)) for q in (0.01, 0.1, 0.5)]
    # the weights near each culprit ball: the largest |alpha| of its radius's support within 3 cm
    near_alpha = []
    for i in np.flatnonzero(fa):
        for k in np.flatnonzero(culprits[i]):
            m = model.models_[int(model.ball_group[k])]
            dd = np.linalg.norm(m.support_features_ - P[i, k], axis=1)
            near_alpha.append(float(np.abs(m.alpha_[dd < 0.03]).max()) if (dd < 0.03).any() else 0.0)
    out["false_alarms"]["culprit_max_abs_alpha_within_30mm_q10_q50_q90"] = \
        [float(np.quantile(near_alpha, q)) for q in (0.1, 0.5, 0.9)] if near_alpha else None
    print(json.dumps(out["false_alarms"], indent=None)[:2000], flush=True)
    for r in per_r:
        print(r, flush=True)

    # operating point: accuracy at thresholds above 0 (the query's descent rule is min(0, thr))
    out["thresholds"] = []
    for thr in (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6):
        um_t, _ = tree_margin(model, V, min(0.0, thr))
        s = scores(um_t > thr, y_coal, y_exact)
        s["threshold"] = thr
        out["thresholds"].append(s)
        print("threshold", thr, s, flush=True)

    for h in args.grid:
        try:
            m2 = regrid(model, h)
        except Exception as e:      # the cell cap
            print("grid", h, e, flush=True)
            continue
        s = scores(m2.margin(Qv) > 0, y_coal, y_exact)
        s["grid_spacing"] = h
        out.setdefault("grids", []).append(s)
        print("grid", h, s, flush=True)
    if args.dense:
        Vd = dense_values(model, P, V)
        ud, Ed = tree_margin(model, Vd)
        out["dense"] = scores(ud > 0, y_coal, y_exact)
        cul_d = Ed & (Vd > 0) & ~Y
        out["dense"]["fa_ball_queries"] = int(cul_d.sum())
        out["dense"]["fa_ball_queries_grid"] = int((E & (V > 0) & ~Y).sum())
        print("dense", out["dense"], flush=True)
    path = Path(args.out) if args.out else ROOT / "bench" / "results" / f"diag_{args.scene}.json"
    out["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    out["load"] = os.getloadavg()
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
