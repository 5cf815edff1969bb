"""Weight-posterior fit of the replanning loop (issue 7): warm against cold Newton starts.

Runs ``--cycles`` lock-step cycles of :class:`fastron_ompl.planners.replanning.ReplanningLoop` (robot held at
the start, the straight line to the goal as its path). Every cycle's fit starts Newton from the last
cycle's weights (the loop's warm start); the same fit is then repeated from zero on the same data
in the same process, and the two are compared: Newton steps, seconds, and the largest difference in
the posterior mean, so that the speed-up is measured on identical problems in the same run.

    .venv/bin/python bench/bench_posterior_fit.py --scene scenes/planar_4dof_crossing.yaml --cycles 40
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.planners.replanning import LoopSettings, ReplanningLoop, RobotState  # noqa: E402
from fastron_ompl.probabilistic.laplace import ProbabilisticFastron  # noqa: E402
from fastron_ompl.world.scene import load_scene  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", default=str(ROOT / "scenes" / "planar_4dof_crossing.yaml"))
    p.add_argument("--cycles", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    scene = load_scene(a.scene)
    robot = scene.build_robot()
    fits = []
    fit = ProbabilisticFastron.fit

    def timed_fit(self, Q=None, targets=None, **kw):
        w = time.perf_counter()
        out = fit(self, Q, targets, **kw)
        fits.append((self, Q, targets, time.perf_counter() - w))
        return out

    ProbabilisticFastron.fit = timed_fit
    try:
        loop = ReplanningLoop(scene, robot, LoopSettings(model="probabilistic"), seed=a.seed).initialise(1.0)
        line = np.linspace(scene.start, scene.goal, 20)
        for k in range(1, a.cycles + 1):
            t = 1.0 + k * loop.period
            loop.tick(t, RobotState(t, scene.start, line))
    finally:
        ProbabilisticFastron.fit = fit
    rows = []
    for pf, Q, y, warm_s in fits[1:]:                      # the first fit has no warm start
        w = time.perf_counter()
        cold = fit(ProbabilisticFastron(pf.model, prior_precision=pf.prior_precision, evidence_iters=0,
                                        max_newton=pf.max_newton), Q, y)
        cold_s = time.perf_counter() - w
        dw = float(np.abs(pf.w_ - cold.w_).max() / max(np.abs(cold.w_).max(), 1e-300))
        rows.append((pf.n_support_, len(Q), pf.n_newton_, cold.n_newton_, warm_s, cold_s, dw))
    R = np.array(rows)
    print(f"{scene.name}: {len(R)} cycle fits, {int(R[0, 1])} labelled configurations each, "
          f"support points {int(R[:, 0].min())}-{int(R[:, 0].max())}")
    print(f"Newton steps per fit: warm {R[:, 2].mean():.2f}, cold {R[:, 3].mean():.2f}")
    print(f"seconds per fit: warm {R[:, 4].mean():.3f}, cold {R[:, 5].mean():.3f}; "
          f"cold / warm = {R[:, 5].sum() / R[:, 4].sum():.2f}x")
    print(f"largest relative difference of the posterior mean: {R[:, 6].max():.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
