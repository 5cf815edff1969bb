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
    p.add_argument("--table", metavar="JSON", default=None, help="print the tables of a results file (no run)")
    a = p.parse_args(argv)
    if a.table:
        print_tables(json.loads(Path(a.table).read_text()), a.table)
        return 0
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


def print_tables(res, path) -> None:
    """The BENCHMARKS.md tables of a results file: the three Panda scenes on coal and python-fcl, and
    the point cloud's representations against its exact balls."""
    src = (f"Source: `.venv/bin/python bench/bench_cloud_checker.py --n {res['n']} --seed {res['seed']} --out {path}` "
           f"-> `{path}`, {res['date']}, load {res['load_before']} -> {res['load_after']} (coal {res['coal']}).")
    sc = res["scenes"]
    shelf = sc["panda_shelf"]["coal"]["collides_us"]
    print(f"\n{src}\n")
    print("| scene | obstacles | coal `collides` | python-fcl `collides` | collide rate | coal = fcl |")
    print("|---|---|---|---|---|---|")
    for name, r in sc.items():
        rel = "" if name == "panda_shelf" else f" ({r['coal']['collides_us'] / shelf:.1f}x shelf)"
        print(f"| {name} | {r['obstacles']} | {r['coal']['collides_us']:.0f} us{rel} | "
              f"{r['fcl']['collides_us']:.0f} us | "
              f"{100 * r['coal']['collision_rate']:.1f} % | {'yes' if r['coal_fcl_agree'] else 'no'} |")
    cl, nv = sc["panda_cloud"]["coal"], res["naive_spheres"]
    print(f"\nRepresentations of panda_cloud (coal, the same configurations). {src}\n")
    print("| representation | per configuration | build | against the exact balls |")
    print("|---|---|---|---|")
    print(f"| balls in one DynamicAABBTree + KD-tree broad phase (shipped) | {cl['collides_us']:.0f} us | "
          f"{cl['build_s']:.1f} s | exact |")
    for resolution, o in res["octree"].items():
        print(f"| `coal.makeOctree` {1e3 * float(resolution):g} mm voxels, security margin = point radius, in "
              f"pinocchio | {o['collides_us']:.0f} us | {o['build_s']:.2f} s | {o['false_collisions']} false "
              f"collisions ({100 * o['false_collisions'] / res['n']:.2f} %), {o['missed_collisions']} missed |")
    print(f"| one pinocchio sphere per point ({nv['points']} sampled points, {nv['collision_pairs']} pairs) | "
          f"{nv['collides_us'] / 1e3:.1f} ms | {nv['build_s']:.0f} s | exact; "
          f"~{nv['extrapolated_full_cloud_us'] / 1e6:.2f} s extrapolated to the full cloud |")


if __name__ == "__main__":
    raise SystemExit(main())
