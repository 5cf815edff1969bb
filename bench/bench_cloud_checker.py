"""Cost of the ground truth per Panda configuration on the cluttered and point-cloud scenes (issue 17
item 3), and the representations a cloud could have in coal.

On the same ``--n`` seeded uniform configurations, in one run:

1. ``GroundTruthChecker.collides`` (coal and python-fcl) on panda_shelf, panda_clutter, panda_cloud;
   for panda_cloud also ``pair_collisions`` and ``distances`` (on ``--n-dist`` configurations), the
   share of the KD-tree broad phase, and the build time of the checker;
2. panda_cloud as a coal ``OcTree`` (``coal.makeOctree``; our coal build has octomap) in pinocchio's
   GeometryModel, checked with pinocchio's ``computeCollisions`` at a security margin of the point
   radius (a point's ball lies inside its voxel grown by that radius, so the octree is conservative
   by up to a voxel diagonal): time and disagreement with the exact balls, for two resolutions;
3. the naive representation, one pinocchio sphere GeometryObject per point, on ``--naive-points``
   sub-sampled points (all 44 k would be 1.7 M collision pairs), with its per-point cost.

    .venv/bin/python bench/bench_cloud_checker.py --out bench/results/cloud_checker.json
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.world.scene import load_scene, scenes_dir


def timed(f, *args):
    t = time.perf_counter()
    out = f(*args)
    return time.perf_counter() - t, out


def per_config_us(seconds, n):
    return round(1e6 * seconds / n, 1)


def pin_checker(robot, geoms, margin):
    """A pinocchio GeometryModel of the robot plus the given (name, coal geometry, SE3) on the universe."""
    gm = pin.GeometryModel(robot.geom_model)
    gm.removeAllCollisionPairs()
    ids = [gm.addGeometryObject(pin.GeometryObject(name, 0, M, g)) for name, g, M in geoms]
    for i in range(len(robot.primitives)):
        for j in ids:
            gm.addCollisionPair(pin.CollisionPair(i, j))
    gd = gm.createData()
    for req in gd.collisionRequests:
        req.security_margin = margin
        req.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
    data = robot.model.createData()
    return lambda Q: np.array([pin.computeCollisions(robot.model, data, gm, gd, q, True) for q in Q])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=2000, help="configurations (default 2000)")
    p.add_argument("--n-dist", type=int, default=200, help="configurations for distances (default 200)")
    p.add_argument("--naive-points", type=int, default=2000, help="points of the naive sphere-per-point model")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    res = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "n": a.n, "seed": a.seed,
           "load_before": round(os.getloadavg()[0], 2), "coal": coal.__version__, "scenes": {}}
    scenes = {n: load_scene(scenes_dir() / f"{n}.yaml") for n in ("panda_shelf", "panda_clutter", "panda_cloud")}
    robot = scenes["panda_shelf"].build_robot()
    Q = robot.sample_uniform(a.n, rng)
    labels = {}
    for name, scene in scenes.items():
        row = {"obstacles": len(scene.obstacles)}
        for backend in ("coal", "fcl"):
            t_build, gt = timed(GroundTruthChecker.from_scene, scene, robot, backend)
            gt.collides(Q[:5])                                  # first-call costs out of the way
            t, y = timed(gt.collides, Q)
            row[backend] = {"collides_us": per_config_us(t, len(Q)), "build_s": round(t_build, 3),
                            "collision_rate": round(float(y.mean()), 4)}
            labels[name, backend] = y
            if name == "panda_cloud":
                t, pc = timed(gt.pair_collisions, Q)
                row[backend]["pair_collisions_us"] = per_config_us(t, len(Q))
                row[backend]["pairs_agree_with_collides"] = bool((pc.any(axis=(1, 2)) == y).all())
                t, _ = timed(gt.distances, Q[:a.n_dist])
                row[backend]["distances_us"] = per_config_us(t, a.n_dist)
                # the KD-tree broad phase alone (FK of the primitives + one bounded query per primitive)
                t, _ = timed(lambda: list(gt._cloud_frames(Q)))
                row[backend]["kd_broad_phase_us"] = per_config_us(t, len(Q))
        row["coal_fcl_agree"] = bool((labels[name, "coal"] == labels[name, "fcl"]).all())
        res["scenes"][name] = row
        print(name, json.dumps(row))

    # panda_cloud: octree and naive representations against the exact balls (coal)
    cloud_scene = scenes["panda_cloud"]
    table, cloud = cloud_scene.obstacles
    P, r = cloud.dims["points"], cloud.dims["radius"]
    exact = labels["panda_cloud", "coal"]
    table_geom = ("table", coal.Box(*table.dims["size"]), pin.SE3(table.pose0[:3, :3], table.pose0[:3, 3]))
    octrees = {}
    for resolution in (0.005, 0.0025):
        t_build, tree = timed(coal.makeOctree, P, resolution)
        check = pin_checker(robot, [table_geom, ("cloud", tree, pin.SE3.Identity())], margin=r)
        check(Q[:5])
        t, y = timed(check, Q)
        octrees[str(resolution)] = {
            "collides_us": per_config_us(t, len(Q)), "build_s": round(t_build, 3), "leaves": int(tree.size()),
            "false_collisions": int((y & ~exact).sum()), "missed_collisions": int((~y & exact).sum()),
            "agreement": round(float((y == exact).mean()), 4)}
        print("octree", resolution, octrees[str(resolution)])
    res["octree"] = octrees
    sub = P[rng.choice(len(P), size=min(a.naive_points, len(P)), replace=False)]
    t_build, check = timed(pin_checker, robot, [table_geom] + [(f"p{i}", coal.Sphere(r), pin.SE3(np.eye(3), x))
                                                              for i, x in enumerate(sub)], 0.0)
    n_naive = min(200, a.n)
    check(Q[:2])
    t, _ = timed(check, Q[:n_naive])
    res["naive_spheres"] = {"points": len(sub), "collision_pairs": len(sub) * len(robot.primitives),
                            "collides_us": per_config_us(t, n_naive), "build_s": round(t_build, 3),
                            "us_per_1000_points": round(per_config_us(t, n_naive) / len(sub) * 1000, 1),
                            "extrapolated_full_cloud_us": round(per_config_us(t, n_naive) / len(sub) * len(P), 0)}
    print("naive", res["naive_spheres"])
    res["load_after"] = round(os.getloadavg()[0], 2)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
        print("wrote", a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
