"""Safety-threshold sweep benchmark (issue 7): executed collision rate and success rate versus p_max
for the replanning loop with IK-shift updates, against the same loop with Gaussian exploitation and
with the model frozen at t = 0 (no updates), on the moving-obstacle scenes.

The issue's target is >= 200 episodes per threshold (``--seeds 200``); showing a zero collision rate
below 0.01 takes >= 381 (Wilson bound). 1 to 5 s per probabilistic episode: the 2200 episodes of
BENCHMARKS.md took about 30 min with two workers. Seeds start at 1000: seeds 0-29 tuned the loop.
The CSV is append-only: an interrupted run resumes, more seeds extend it.

    .venv/bin/python bench/bench_sweep.py --seeds 200 --first-seed 1400 --p-max 0.01,0.05,0.1     # 1800 episodes
    .venv/bin/python bench/bench_sweep.py --seeds 200 --first-seed 1600 --p-max 0.01 --variants ik,gaussian
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# one BLAS thread (before numpy loads): the matrices here are small, where OpenBLAS' thread pool
# costs more than it gives on this 2-core machine (see BENCHMARKS.md, Replanning and sweeps)
for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.cli.main import main  # noqa: E402


def cli(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", nargs="+", default=[str(ROOT / "scenes" / "planar_2dof_crossing.yaml")])
    p.add_argument("--p-max", default="0.01,0.05,0.1,0.2")
    p.add_argument("--seeds", type=int, default=200)
    p.add_argument("--first-seed", type=int, default=1000, help="seeds S..S+N-1 (0-29 were used for tuning)")
    p.add_argument("--variants", default="ik,gaussian,frozen")
    p.add_argument("--seconds", type=float, default=6.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--dask", default=None)
    p.add_argument("--csv", default=str(ROOT / "bench" / "results" / "sweep.csv"))
    p.add_argument("--plot", default=str(ROOT / "bench" / "results" / "sweep.png"))
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    args = ["sweep", *a.scenes, "--p-max", a.p_max, "--seeds", str(a.seeds), "--first-seed", str(a.first_seed),
            "--variants", a.variants,
            "--seconds", str(a.seconds), "--workers", str(a.workers), "--csv", a.csv, "--plot", a.plot,
            "--markdown"] + (["--no-progress"] if a.no_progress else [])
    if a.dask:
        args += ["--dask", a.dask]
    return main(args)


if __name__ == "__main__":
    sys.exit(cli())
