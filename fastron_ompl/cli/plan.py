"""``fastron-ompl plan SCENE``: train (or load) a model, plan with OMPL through the adapters, verify, write the path.

Example::

    fastron-ompl plan scenes/planar_4dof.yaml --planner RRTConnect --p-max 0.05 --time 5 --seed 0 \\
        --model-file planar_4dof.npz --out path.json

With ``--model-file`` naming an existing file the model is loaded from it; otherwise it is trained
from the scene's ``model:`` settings (with a progress bar) and, if ``--model-file`` was given, saved
there for the next run.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.models.training import get_model, model_size
from fastron_ompl.world.scene import load_scene


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene YAML file (or the name of a shipped scene, e.g. planar_4dof)")
    parser.add_argument("--planner", default="RRTConnect",
                        help="OMPL planner: RRT, RRTConnect, PRM, RRTstar, BITstar, ... (default RRTConnect)")
    parser.add_argument("--p-max", type=float, default=0.05, dest="p_max",
                        help="safety threshold: a state is valid when P(collision) <= p_max (default 0.05)")
    parser.add_argument("--time", type=float, default=5.0, help="planning time limit in seconds (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed for training and OMPL (default 0)")
    parser.add_argument("--resolution", type=float, default=None,
                        help="motion-check resolution as a fraction of the space extent (default 0.01)")
    parser.add_argument("--out", default=None, help="write the path and summary as JSON here")
    parser.add_argument("--model-file", default=None, dest="model_file",
                        help="load the model from this .npz if it exists, else train and save it there")
    parser.add_argument("--no-repair", action="store_true", help="verify the path but do not repair it")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--path-risk", type=float, default=None, dest="path_risk",
                        help="chance constraint: return a path whose bound on P(any collision along it) is <= "
                             "this, or report that none was found (fastron_ompl.path_risk)")
    parser.add_argument("--risk-weight", type=float, default=None, dest="risk_weight",
                        help="optimise length + this x motion risk (RRTstar, BITstar, ...; not the PRM family)")
    parser.add_argument("--model", default="fastron", choices=("fastron", "probabilistic", "gp", "exact-balls"),
                        help="collision model behind the checker: the Fastron's 0/1 answer, its Laplace weight "
                             "posterior, a GP over signed distance, or the exact check of the arm's ball cover "
                             "(no training; fastron_ompl.geometry.exact_balls) (default fastron)")


def _blocked_ends(model, gt, scene, p_max: float) -> str:
    """Why a start or goal is invalid, when the model (not the ground truth) says so: a
    conservative model (a ball cover wider than the arm) can refuse a state the ground truth has
    clear by millimetres."""
    Q = np.vstack([scene.start, scene.goal])
    p = np.asarray(model.collision_probability(Q), dtype=float)
    gt.set_poses(scene.obstacle_poses(0.0))
    d = gt.distances(Q).distance
    out = []
    for k, name in enumerate(("start", "goal")):
        if p[k] > p_max:
            out.append(f"the model gives the {name} P(collision) {p[k]:.2f} > p_max {p_max:g}; the ground truth has it "
                       + (f"{d[k] * 1e3:.1f} mm clear" if d[k] > 0 else "in collision"))
    if out and all(v > 0 for v in d):
        tol = getattr(model, "cover_tolerance_", None)
        out.append("a conservative model refuses states this close to an obstacle" +
                   (f" (its ball cover reaches {tol * 1e3:.0f} mm beyond the arm)" if tol else "") +
                   ": pick a start and goal further from the obstacles")
    return "; ".join(out)


def run(args) -> int:
    from ompl import util as ou

    from fastron_ompl.geometry.collision import GroundTruthChecker
    from fastron_ompl.planners.setup import DEFAULT_RESOLUTION, check_risk_options, plan, planner_name

    ou.setLogLevel(ou.LOG_WARN)
    name = planner_name(args.planner)           # fail fast on a bad name, before training
    check_risk_options(name, getattr(args, "path_risk", None), getattr(args, "risk_weight", None), prefix="--")
    if not (args.time > 0):
        raise InputError(f"--time: expected a positive number of seconds, got {args.time}")
    scene = load_scene(args.scene)
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    t0 = time.perf_counter()
    kind = getattr(args, "model", "fastron")    # callers building args by hand may omit it
    if kind == "exact-balls":
        # the checker is the model: nothing to train; coal still verifies the path
        from fastron_ompl.geometry.exact_balls import ExactBallChecker
        model, n_train = ExactBallChecker.from_scene(scene, robot, ball_spacing=scene.model.ball_spacing), 0
        source = f"{model.n_balls} balls, cover tolerance {model.cover_tolerance_ * 1e3:.1f} mm"
    else:
        model, source, n_train = get_model(scene, robot, gt, args.model_file, args.seed, quiet=args.quiet)
    if kind not in ("fastron", "exact-balls"):
        from fastron_ompl.probabilistic.laplace import make_probability_model
        model = make_probability_model(kind, model, robot, gt, np.random.default_rng(args.seed))
        source += f", wrapped as {kind}"
    t_model = time.perf_counter() - t0
    res = plan(robot, model, scene.start, scene.goal, planner=name, p_max=args.p_max, time_limit=args.time,
               seed=args.seed, resolution=args.resolution or DEFAULT_RESOLUTION, gt_checker=gt,
               repair=not args.no_repair, path_risk=getattr(args, "path_risk", None),
               risk_weight=getattr(args, "risk_weight", None))
    first = res.first_verification
    blocked = _blocked_ends(model, gt, scene, args.p_max) if not res.solved else ""
    if not res.solved:
        verdict = "not verified (no exact solution)"
    elif res.verified and not res.repaired:
        verdict = "collision-free (ground truth)"
    elif res.verified:
        verdict = f"collision-free after repairing {len(res.repairs)} stretch(es)"
    else:
        verdict = "IN COLLISION" + (" (repair failed)" if res.repairs else " (repair disabled)")
    print(f"scene      {scene.name} ({robot.nq} joints, {len(scene.obstacles)} obstacles)")
    print(f"model      {type(model).__name__}, {model_size(model)} support points, {source} in {t_model:.2f} s")
    print(f"planner    {res.planner}, p_max {args.p_max:g}, seed {args.seed}")
    print(f"solved     {res.solved} ({res.status})")
    if blocked:
        print(f"           {blocked}")
    print(f"time       solve {res.solve_time * 1e3:.1f} ms, simplify {res.simplify_time * 1e3:.1f} ms, "
          f"repair {res.repair_time * 1e3:.1f} ms")
    if res.solved:
        print(f"path       {len(res.path)} waypoints, length {res.path_length:.3f}")
    if res.risk is not None:
        print(f"path risk  bound {res.risk.bound:.4g} (union {res.risk.union:.4g}, chain {res.risk.chain:.4g}, "
              f"largest state {res.risk.max_state:.4g}) over {res.risk.n_states} states, per-state threshold "
              f"{res.risk_p_max:.4g}")
    elif getattr(args, "path_risk", None) is not None:
        print(f"path risk  {res.status}")
    print(f"checks     model {res.model_checks} states in {res.model_calls} calls; ground truth {res.gt_checks} "
          f"(verification + repair)" + (f", {n_train} for training" if n_train else ""))
    if first is not None:
        print(f"verified   {verdict}; {first.n_states} states at step {first.step:.4f}, "
              f"{len(first.invalid_stretches)} invalid stretch(es) before repair")
    else:
        print(f"verified   {verdict}")
    if args.out:
        out = res.to_json(robot=robot, scene=scene)
        out.update({"p_max": args.p_max, "seed": args.seed, "path_risk_budget": getattr(args, "path_risk", None),
                    "risk_weight": getattr(args, "risk_weight", None), "model": {"type": type(model).__name__,
                    "support_points": model_size(model), "source": source}})
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1))
        print(f"wrote      {args.out}")
    risk_ok = res.risk is None or res.risk.bound <= args.path_risk   # repairs can add risk
    return 0 if (res.solved and res.verified and risk_ok) else 1
