"""OMPL benchmarks of several planners on a scene through the Fastron adapters.

Writes two files:

* the standard OMPL benchmark log (``ompl.tools.Benchmark.saveResultsToFile``), so
  ``ompl_benchmark_statistics LOG -d results.db`` builds a Planner Arena database (or pass ``db=``);
* a tidy CSV, one row per run, with OMPL's run properties (time, solved, lengths, ...) plus this
  project's own metrics, which cannot reach the OMPL log from Python (the post-run event receives a
  copy of the run properties): ground-truth verification before and after repair, repairs, model
  checks and calls, motions, ground-truth checks, model size.

Usage::

    python -m fastron_ompl.planners.benchmark planar_4dof --planners RRT RRTConnect PRM --runs 20 --time 2 \\
        --model-file planar_4dof.npz --log bench.log --csv bench.csv --db bench.db
"""
from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np
from ompl import tools as ot
from ompl import util as ou

from fastron_ompl.errors import InputError
from fastron_ompl.planners.setup import (
    DEFAULT_RESOLUTION,
    DEFAULT_VERIFY_FACTOR,
    make_planner,
    make_setup,
    max_extent,
    path_length,
    path_to_array,
    planner_name,
    repair_path,
    seed_ompl,
    verify_path,
)

CSV_FIELDS = ["experiment", "scene", "planner", "run", "solved", "exact", "time", "status", "length",
              "simplified_length", "waypoints", "model_checks", "model_calls", "motions", "invalid_motions",
              "verified_before_repair", "invalid_stretches", "repairs", "repairs_failed", "verified",
              "repaired_length", "gt_checks", "repair_time", "model_type", "model_size", "p_max", "resolution",
              "seed"]


def run_benchmark(scene, robot, model, gt, planners=("RRT", "RRTConnect", "PRM"), *, runs: int = 10,
                  time_limit: float = 5.0, p_max: float = 0.05, resolution: float = DEFAULT_RESOLUTION,
                  seed: int = 0, log_path=None, csv_path=None, db_path=None, name: str | None = None,
                  repair: bool = True, verify_factor: int = DEFAULT_VERIFY_FACTOR, model_size: int | None = None,
                  simplify: bool = True, display_progress: bool = False) -> list[dict]:
    """Run ``ompl.tools.Benchmark`` and return the tidy rows (also written to ``csv_path``)."""
    if int(runs) < 1:
        raise InputError(f"runs: expected a positive number of runs, got {runs!r}")
    if not (float(time_limit) > 0):
        raise InputError(f"time: expected a positive time limit, got {time_limit!r}")
    names = [planner_name(p) for p in planners]
    if not names:
        raise InputError("planners: give at least one planner")
    experiment = name or f"{scene.name}-fastron"
    if model_size is None:
        from fastron_ompl.models.training import model_size as _size
        model_size = _size(model)
    rows: list[dict] = []

    def body():
        # every OMPL object stays local to this function (clean exit, see fastron_ompl.ompl_adapters)
        ss, checker, validator = make_setup(robot, model, scene.start, scene.goal, p_max=p_max,
                                            resolution=resolution, planner=names[0])
        si = ss.getSpaceInformation()
        bench = ot.Benchmark(ss, experiment)
        bench.addExperimentParameter("p_max", "REAL", str(p_max))
        bench.addExperimentParameter("model_size", "INTEGER", str(model_size))
        bench.addExperimentParameter("model_type", "VARCHAR(64)", type(model).__name__)
        for n in names:
            bench.addPlanner(make_planner(n, si))
        counter = {}
        step = float(resolution) * max_extent(robot) / int(verify_factor)

        def pre_run(planner):
            checker.n_calls = 0
            validator.reset_counters()

        def post_run(planner, run):
            pname = planner.getName()
            k = counter.get(pname, 0)
            counter[pname] = k + 1
            props = run.to_dict() if hasattr(run, "to_dict") else {}
            exact = bool(ss.haveExactSolutionPath())
            row = {"experiment": experiment, "scene": scene.name, "planner": pname, "run": k,
                   "solved": bool(int(float(props.get("solved BOOLEAN", 0) or 0))), "exact": exact,
                   "time": float(props.get("time REAL", "nan")), "status": props.get("status ENUM", ""),
                   "length": props.get("solution length REAL", ""),
                   "simplified_length": props.get("simplified solution length REAL", ""),
                   "model_checks": checker.n_calls + validator.n_states,
                   "model_calls": checker.n_calls + validator.n_model_calls, "motions": validator.n_motions,
                   "invalid_motions": validator.n_invalid, "model_type": type(model).__name__,
                   "model_size": model_size, "p_max": p_max, "resolution": resolution, "seed": seed,
                   "verified_before_repair": "", "invalid_stretches": "", "repairs": 0, "repairs_failed": 0,
                   "verified": "", "repaired_length": "", "gt_checks": 0, "repair_time": 0.0, "waypoints": 0}
            if exact:
                Q = path_to_array(ss.getSolutionPath(), robot.nq)
                n0 = gt.n_checks
                ver = verify_path(gt, Q, step)
                row["verified_before_repair"] = ver.valid
                row["invalid_stretches"] = len(ver.invalid_stretches)
                t0 = time.perf_counter()
                rounds = 0
                while repair and not ver.valid and rounds < 3:
                    rounds += 1
                    Q, reps = repair_path(robot, gt, Q, ver, step, resolution=resolution, time_limit=time_limit,
                                          seed=seed * 7919 + k * 31 + rounds)
                    row["repairs"] += len(reps)
                    row["repairs_failed"] += sum(not r.solved for r in reps)
                    ver = verify_path(gt, Q, step)
                    if any(not r.solved for r in reps):
                        break
                row["repair_time"] = time.perf_counter() - t0
                row["verified"] = ver.valid
                row["repaired_length"] = path_length(Q)
                row["waypoints"] = len(Q)
                row["gt_checks"] = gt.n_checks - n0
            rows.append(row)

        bench.setPreRunEvent(pre_run)
        bench.setPostRunEvent(post_run)
        # saveConsoleOutput=False: otherwise OMPL drops a "<host>_<date>.console" file in the working directory
        req = ot.Request(float(time_limit), 4096.0, int(runs), 0.05, bool(display_progress), False, bool(simplify))
        seed_ompl(seed)
        bench.benchmark(req)
        if log_path is not None:
            Path(log_path).parent.mkdir(parents=True, exist_ok=True)
            bench.saveResultsToFile(str(log_path))

    body()
    if csv_path is not None:
        write_csv(rows, csv_path)
    if db_path is not None:
        if log_path is None:
            raise InputError("db: a Planner Arena database needs the OMPL log (give log_path)")
        make_database(log_path, db_path)
    return rows


def write_csv(rows, path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in CSV_FIELDS})


def make_database(log_path, db_path) -> None:
    """Planner Arena (sqlite) database from OMPL logs, as ``ompl_benchmark_statistics`` does."""
    from ompl.tools import readBenchmarkLog

    db_path = Path(db_path)
    if db_path.exists():
        db_path.unlink()
    readBenchmarkLog(str(db_path), [str(log_path)], False)


def summarize(rows) -> dict:
    """Per planner: runs, solved rate, median / 95th percentile solve time, verified rate, repair rate."""
    out = {}
    for p in dict.fromkeys(r["planner"] for r in rows):
        rs = [r for r in rows if r["planner"] == p]
        t = np.array([r["time"] for r in rs], dtype=float)
        solved = [r for r in rs if r["exact"]]
        out[p] = {"runs": len(rs), "solved": len(solved), "median_time": float(np.median(t)),
                  "p95_time": float(np.percentile(t, 95)),
                  "verified": sum(r["verified"] is True for r in solved),
                  "repaired": sum(r["repairs"] > 0 for r in solved)}
    return out


# ---------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="scene YAML file or shipped scene name")
    parser.add_argument("--planners", nargs="+", default=["RRT", "RRTConnect", "PRM"])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--time", type=float, default=5.0)
    parser.add_argument("--p-max", type=float, default=0.05, dest="p_max")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION)
    parser.add_argument("--model-file", default=None, dest="model_file")
    parser.add_argument("--log", default="benchmark.log", help="OMPL benchmark log")
    parser.add_argument("--csv", default="benchmark.csv", help="tidy CSV with this project's metrics")
    parser.add_argument("--db", default=None, help="also build a Planner Arena sqlite database")
    parser.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from fastron_ompl.geometry.collision import GroundTruthChecker
    from fastron_ompl.models.training import get_model
    from fastron_ompl.world.scene import load_scene


    ou.setLogLevel(ou.LOG_WARN)
    for p in args.planners:
        planner_name(p)
    scene = load_scene(args.scene)
    robot = scene.build_robot()
    gt = GroundTruthChecker.from_scene(scene, robot)
    model, source, _ = get_model(scene, robot, gt, args.model_file, args.seed, quiet=args.quiet)
    rows = run_benchmark(scene, robot, model, gt, args.planners, runs=args.runs, time_limit=args.time,
                         p_max=args.p_max, resolution=args.resolution, seed=args.seed, log_path=args.log,
                         csv_path=args.csv, db_path=args.db)
    print(f"model: {type(model).__name__} ({source})")
    print(f"{'planner':<12} {'solved':>8} {'median ms':>10} {'p95 ms':>9} {'verified':>9} {'repaired':>9}")
    for p, s in summarize(rows).items():
        print(f"{p:<12} {s['solved']:>3}/{s['runs']:<4} {s['median_time'] * 1e3:>10.1f} {s['p95_time'] * 1e3:>9.1f} "
              f"{s['verified']:>9} {s['repaired']:>9}")
    print(f"wrote {args.log}, {args.csv}" + (f", {args.db}" if args.db else ""))
    return 0


def main(argv=None) -> int:
    import sys

    from fastron_ompl.errors import SceneError

    parser = argparse.ArgumentParser(prog="python -m fastron_ompl.planners.benchmark", description=__doc__.split("\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except (InputError, SceneError) as e:
        print(f"benchmark: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
