"""Generate ``scenes/panda_clutter.yaml``: panda_shelf with >= 100 small objects in and on the shelf,
on the table around the arm and on the cabinet.

    .venv/bin/python scenes/generate/make_clutter.py [--seed 0] [--out scenes/panda_clutter.yaml]

Objects (boxes, upright cylinders, spheres) rest on five surfaces, sampled with one seeded
``numpy.random.Generator``, their footprints at least ``GAP`` apart. So that panda_shelf's start and
goal stay free and the problem stays solvable, a reference path start -> goal is planned once on
panda_shelf with coal (RRTConnect through the project's adapters, OMPL seeded), and every object that
comes within ``CLEARANCE`` of the arm anywhere on that path (densely interpolated) is rejected and
sampled again. The reference path therefore stays valid in the cluttered scene, with that clearance
from every object.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml

from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.ompl_adapters import GroundTruthModel, dense_path
from fastron_ompl.planners.setup import plan_between, verify_path
from fastron_ompl.world.scene import load_scene, scene_from_dict

HERE = Path(__file__).resolve().parent
SCENES = HERE.parent
GAP = 0.01          # m between object footprints on one surface
CLEARANCE = 0.03    # m between any object and the arm on the reference path (and at start, goal)

# surface: (height of the support's top, x range, y range, tallest object, number of objects)
SURFACES = {
    "lower": (-0.100, (0.37, 0.83), (-0.375, 0.375), 0.20, 28),   # shelf's lower compartment (on the table)
    "board": (0.365, (0.37, 0.83), (-0.375, 0.375), 0.22, 28),    # shelf board: the goal's compartment
    "top": (0.765, (0.36, 0.84), (-0.41, 0.41), 0.18, 18),        # on top of the shelf
    "table": (-0.100, (-0.45, 1.05), (-0.75, 0.75), 0.15, 40),    # the table around the arm
    "cabinet": (0.600, (-0.41, -0.09), (0.39, 0.71), 0.15, 6),    # on the cabinet
}


def on_table_area(x, y, rf):
    """Table objects: within the arm's reach (0.3-0.85 m from the base), off the shelf and cabinet."""
    r = np.hypot(x, y)
    if not 0.30 + rf <= r <= 0.85 - rf:
        return False
    if 0.35 - rf - GAP <= x <= 0.85 + rf + GAP and abs(y) <= 0.42 + rf + GAP:      # shelf footprint
        return False
    if -0.425 - rf - GAP <= x <= -0.075 + rf + GAP and 0.375 - rf - GAP <= y:     # cabinet footprint
        return False
    return True


def sample_object(rng, surface):
    """One object on ``surface``: (obstacle dict, footprint centre, footprint radius)."""
    z0, (x0, x1), (y0, y1), hmax, _ = SURFACES[surface]
    kind = rng.choice(["box", "cylinder", "sphere"], p=[0.45, 0.35, 0.20])
    if kind == "box":
        sx, sy = rng.uniform(0.03, 0.08, 2)
        sz = rng.uniform(0.03, min(0.12, hmax))
        rf, half_h = 0.5 * np.hypot(sx, sy), 0.5 * sz
        dims = {"size": [round(float(sx), 4), round(float(sy), 4), round(float(sz), 4)]}
    elif kind == "cylinder":
        r = rng.uniform(0.015, 0.04)
        length = rng.uniform(0.04, min(0.15, hmax))
        rf, half_h = r, 0.5 * length
        dims = {"radius": round(float(r), 4), "length": round(float(length), 4)}
    else:
        r = rng.uniform(0.015, 0.035)
        rf, half_h = r, r
        dims = {"radius": round(float(r), 4)}
    while True:
        x, y = rng.uniform(x0 + rf, x1 - rf), rng.uniform(y0 + rf, y1 - rf)
        if surface != "table" or on_table_area(x, y, rf):
            break
    yaw = float(rng.uniform(-np.pi, np.pi)) if kind == "box" else 0.0
    ob = {"shape": str(kind), **dims, "position": [round(float(x), 4), round(float(y), 4), round(z0 + half_h + 5e-4, 4)]}
    if yaw:
        ob["rpy"] = [0.0, 0.0, round(yaw, 4)]
    return ob, np.array([x, y]), rf


def reference_path(scene, robot, seed):
    """A coal-valid path start -> goal on the uncluttered scene, densely interpolated."""
    gt = GroundTruthChecker.from_scene(scene, robot)
    Q, _ = plan_between(robot, GroundTruthModel(gt), scene.start, scene.goal, time_limit=20.0, seed=seed,
                        resolution=0.005)
    if Q is None:
        raise SystemExit("no reference path on panda_shelf")
    dense = dense_path(Q, 0.01)
    ver = verify_path(gt, Q, 0.005)
    if not ver.valid:
        raise SystemExit("the reference path is not valid on panda_shelf at 0.005 rad")
    return Q, dense


def generate(seed: int):
    base_path = SCENES / "panda_shelf.yaml"
    base = yaml.safe_load(base_path.read_text())
    scene = load_scene(base_path)
    robot = scene.build_robot()
    rng = np.random.default_rng(seed)
    _, dense = reference_path(scene, robot, seed)
    Qcheck = np.vstack([scene.start, scene.goal, dense])
    accepted = {s: [] for s in SURFACES}          # surface -> [(obstacle, centre, radius)]
    for _round in range(50):
        want = {s: SURFACES[s][4] - len(accepted[s]) for s in SURFACES}
        if not any(want.values()):
            break
        cands = []
        for s, n in want.items():
            placed = [(c, r) for _, c, r in accepted[s]]
            tries = 0
            while n > 0 and tries < 2000:
                tries += 1
                ob, c, r = sample_object(rng, s)
                if all(np.linalg.norm(c - c2) >= r + r2 + GAP for c2, r2 in placed):
                    placed.append((c, r))
                    cands.append((s, ob, c, r))
                    n -= 1
        if not cands:
            break
        obs = scene_from_dict({**base, "obstacles": [{"name": f"c{i}", **ob} for i, (_, ob, _, _) in enumerate(cands)]},
                              base_path).obstacles
        gt = GroundTruthChecker(robot, obs, margin=CLEARANCE)
        hit = gt.pair_collisions(Qcheck).any(axis=(0, 1))
        for (s, ob, c, r), h in zip(cands, hit):
            if not h:
                accepted[s].append((ob, c, r))
    out = []
    for s in SURFACES:
        for j, (ob, _, _) in enumerate(accepted[s]):
            out.append({"name": f"{s}_{j:02d}", **ob})
    return base, out


def flow(d: dict) -> str:
    return yaml.safe_dump(d, default_flow_style=True, sort_keys=False, width=1000).strip()


def write(base, objects, seed, out: Path):
    counts = {}
    for o in objects:
        counts[o["name"].rsplit("_", 1)[0]] = counts.get(o["name"].rsplit("_", 1)[0], 0) + 1
    lines = [
        f"# GENERATED by scenes/generate/make_clutter.py --seed {seed}; edit the script, not this file.",
        f"# panda_shelf (same table, shelf, cabinet, start and goal) with {len(objects)} small objects (boxes, cylinders,",
        "# spheres): {}.".format(", ".join(f"{n} {s}" for s, n in counts.items())),
        f"# Every object keeps >= {100 * CLEARANCE:.0f} cm from the arm along a coal-planned reference path start -> goal,",
        "# so start and goal are free and the problem is solvable.",
        "name: panda_clutter",
        f"seed: {base.get('seed', 0)}",
        "robot:",
        "  name: panda",
        "obstacles:",
    ]
    for o in base["obstacles"] + objects:
        lines.append(f"  - {flow(o)}")
    lines += ["problem:", f"  start: {flow(base['problem']['start'])}", f"  goal: {flow(base['problem']['goal'])}",
              "model:"]
    lines += [f"  {k}: {v}" for k, v in base["model"].items()]
    out.write_text("\n".join(lines) + "\n")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(SCENES / "panda_clutter.yaml"))
    args = p.parse_args(argv)
    base, objects = generate(args.seed)
    write(base, objects, args.seed, Path(args.out))
    print(f"{len(objects)} objects -> {args.out}")


if __name__ == "__main__":
    main()
