"""``fastron-ompl viz RESULT_OR_SCENE``: draw a planned path (or a scene) in meshcat.

Examples::

    fastron-ompl plan scenes/panda_shelf.yaml --model-file panda.npz --out panda_path.json
    fastron-ompl viz panda_path.json --model-file panda.npz --html panda.html   # one self-contained file
    fastron-ompl viz panda_path.json --open                                    # live viewer on 127.0.0.1
    fastron-ompl viz scenes/planar_2dof.yaml --png cspace.png --html planar.html
    fastron-ompl viz scenes/tracking_demo.yaml --html tracks.html              # observations, UKF, horizon

RESULT is the JSON written by ``plan --out`` (its ``scene`` names the scene; ``--scene`` overrides).
The path is animated at ``--speed`` times the joint velocity limits while the obstacles follow
their scene motion. Path states are coloured by P(collision) of the model given with
``--model-file`` (or trained from the scene's settings with ``--train``); without a model, by the
ground-truth checker (0 or 1). Scenes with moving obstacles also show tracks: ``--track-time``
seconds of simulated observations, the UKF estimates, and a ``--horizon`` second prediction with
2-sigma ellipsoids. ``--png`` writes the 2-D C-space figure (planar arms; a 2-joint slice otherwise).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="path JSON from `fastron-ompl plan --out`, or a scene YAML (or shipped scene name)")
    parser.add_argument("--scene", default=None, help="scene for a path JSON (default: the scene it names)")
    parser.add_argument("--html", default=None, help="write a self-contained HTML file here")
    parser.add_argument("--open", action="store_true", help="serve the live meshcat viewer on 127.0.0.1 until Enter")
    parser.add_argument("--png", default=None, help="write the 2-D C-space figure here (matplotlib)")
    parser.add_argument("--model-file", default=None, dest="model_file", help="model .npz (from plan/train) for colours")
    parser.add_argument("--train", action="store_true", help="train a model from the scene's settings if none is given")
    parser.add_argument("--p-max", type=float, default=None, dest="p_max",
                        help="safety threshold marked on the colour scale (default: the JSON's, else 0.05)")
    parser.add_argument("--ghosts", type=int, default=4, help="ghost configurations along the path (default 4)")
    parser.add_argument("--speed", type=float, default=0.5, help="animation speed, fraction of velocity limits")
    parser.add_argument("--track-time", type=float, default=2.0, dest="track_time",
                        help="seconds of simulated observations before the path starts (moving obstacles)")
    parser.add_argument("--horizon", type=float, default=1.0, help="prediction horizon drawn, seconds")
    parser.add_argument("--model", default="fastron", choices=("fastron", "probabilistic", "gp"),
                        help="colour by the Fastron's 0/1 answer, its Laplace weight posterior, or a GP over "
                             "signed distance (as `plan --model`; default fastron)")
    parser.add_argument("--seed", type=int, default=0, help="seed for training (with --train)")


def load_input(args):
    """``(scene, path or None, result dict or None)``."""
    from fastron_ompl.world.scene import load_scene

    src = Path(args.input)
    result = None
    if src.suffix.lower() == ".json":
        if not src.is_file():
            raise InputError(f"{src}: result file not found")
        try:
            result = json.loads(src.read_text())
        except json.JSONDecodeError as e:
            raise InputError(f"{src}: not valid JSON: {e}") from None
        if "path" not in result:
            raise InputError(f"{src}: no 'path' (expected the JSON written by `fastron-ompl plan --out`)")
        name = args.scene or result.get("scene_path") or result.get("scene")
        if not name:
            raise InputError(f"{src}: no 'scene' recorded; give --scene")
        scene = load_scene(str(name))
        path = np.asarray(result["path"], dtype=float)
        if path.size == 0:
            path = None
    else:
        scene = load_scene(args.input)
        path = None
    return scene, path, result


def run(args) -> int:
    from fastron_ompl.geometry.collision import GroundTruthChecker
    from fastron_ompl.viz import colors
    from fastron_ompl.viz.episode import Episode, Replan, episode_from_path, write_episode_html
    from fastron_ompl.viz.meshcat_view import densify

    if not (args.html or args.open or args.png):
        raise InputError("nothing to do: give --html FILE, --open and/or --png FILE")
    scene, path, result = load_input(args)
    robot = scene.build_robot()
    p_max = colors.check_p_max(args.p_max if args.p_max is not None else (result or {}).get("p_max", 0.05))
    if path is not None:
        path = robot.check_q(path, "path")
    gt = GroundTruthChecker.from_scene(scene, robot)
    model = None
    if args.model_file or args.train or args.png:
        if args.model_file and not Path(args.model_file).is_file() and not args.train:
            raise InputError(f"--model-file: {args.model_file} not found (add --train to train and save it)")
        from fastron_ompl.models.training import get_model

        model, source, _ = get_model(scene, robot, gt, args.model_file, args.seed, quiet=True)
        if getattr(args, "model", "fastron") != "fastron":
            from fastron_ompl.probabilistic.laplace import make_probability_model

            model = make_probability_model(args.model, model, robot, gt, np.random.default_rng(args.seed))
            source += f", wrapped as {args.model}"
        print(f"model      {type(model).__name__}, {source}")

    from fastron_ompl.viz.tracks import scene_tracks

    tracks = scene_tracks(scene, args.track_time, args.horizon)
    t0 = args.track_time if tracks else 0.0
    prob_label = f"P(collision), {getattr(args, 'model', 'fastron')} model"
    if path is not None:
        Qd, _ = densify(path)
        if model is not None:
            probs = np.clip(np.asarray(model.collision_probability(Qd), dtype=float), 0, 1)
        else:
            gt.set_poses(scene.obstacle_poses(t0))
            probs = np.asarray(gt.collides(Qd), dtype=float)
            prob_label = "collision (ground truth, no model given)"
        ep = episode_from_path(scene, robot, path, probs, p_max=p_max, speed=args.speed, tracks=tracks, t0=t0)
        n_bad = int(np.sum(probs > p_max))
        ep.lines = [f"{len(path)} waypoints, {len(Qd)} states drawn; {n_bad} above p_max"]
        if result is not None:
            ep.lines.insert(0, f"{result.get('planner', '?')}: solved {result.get('solved')}, "
                               f"verified {result.get('verified')}")
    else:
        poses = {o.name: o.pose(t0)[None] for o in scene.obstacles}
        ep = Episode(times=np.array([t0]), q=scene.start[None], obstacle_poses=poses, p_max=p_max,
                     replans=[Replan(t=t0, path=np.vstack([scene.goal]), tracks=tracks)] if tracks else [],
                     title=scene.name, lines=["scene: robot at the start configuration"], show_scale=False)
    ep.prob_label = prob_label
    if args.html or args.open:
        out = write_episode_html(ep, scene.obstacles, robot, args.html, open_live=args.open, n_ghosts=args.ghosts)
        if out is not None:
            print(f"wrote      {out} ({out.stat().st_size / 1e6:.1f} MB, self-contained)")
    if args.png:
        from fastron_ompl.viz.figure2d import write_figure

        out = write_figure(args.png, robot, model, path, p_max=p_max, checker=gt,
                           title=f"{scene.name}: C-space, model and path")
        print(f"wrote      {out}")
    return 0
