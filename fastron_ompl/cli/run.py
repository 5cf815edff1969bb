"""``fastron-ompl run SCENE``: one replanning episode among the scene's moving obstacles.

Trains the model at the start (against the tracker's estimate), then runs the replanning loop at
``f_P`` while the robot executes the current plan at its joint speed limits among the true moving
obstacles, and prints the episode summary (goal reached, collision, time to goal, path length,
replans, time per cycle and stage, minimum clearance). ``--html`` writes the animated episode.

Times in the summary are simulated seconds (the episode's clock), except where a line says wall
clock; progress goes to stderr (one line rewritten in place on a terminal, a line per simulated
second otherwise; ``--no-progress`` turns it off).
"""
from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.planners.replanning import MODEL_KINDS, SPACETIME, STAGES, VARIANTS, LoopSettings


def add_arguments(p) -> None:
    p.add_argument("scene", help="scene YAML file with moving obstacles (e.g. scenes/planar_2dof_moving.yaml)")
    p.add_argument("--p-max", type=float, default=0.05, help="safety threshold on P(collision) (default 0.05)")
    p.add_argument("--seconds", type=float, default=10.0, help="episode time limit after the start, s (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--html", default=None, help="write the animated episode as one self-contained HTML file")
    p.add_argument("--json", default=None, help="write the summary (and per-cycle records) as JSON")
    p.add_argument("--variant", choices=VARIANTS, default="workspace",
                   help="workspace (default): distance fields moved with the tracked obstacles, probabilities from "
                        "the trackers' covariances; exact: the same at the tracked means; ik / gaussian / frozen: "
                        "the report's C-space Fastron updated by IK-shift or Gaussian exploitation, or frozen")
    p.add_argument("--model", choices=MODEL_KINDS, default="auto",
                   help="probabilistic (weight posterior) or fastron (0/1); auto: probabilistic when possible")
    p.add_argument("--spacetime", choices=SPACETIME, default="max",
                   help="judge path states by the max over the horizon (default) or at their time")
    p.add_argument("--horizon", type=float, default=1.0, help="prediction horizon, s (default 1.0)")
    p.add_argument("--rate", type=float, default=None, help="f_P, Hz (default: the scene's tracker.rate)")
    p.add_argument("--planner", default="RRTConnect")
    p.add_argument("--plan-time", type=float, default=None,
                   help="planning time per attempt, s (default: half a cycle period, so a failed attempt "
                        "does not hold up the loop)")
    p.add_argument("--speed", type=float, default=1.0, help="fraction of the joint velocity limits (default 1)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_const", const="lockstep", dest="mode", default="realtime",
                       help="compute takes no simulated time (a seed is a run; for debugging only). Default: "
                            "real time, each cycle's compute time passes on the simulated clock")
    clock.add_argument("--wall", action="store_const", const="wall", dest="mode",
                       help="run the loop in its background thread against the wall clock")
    p.add_argument("--charge", choices=("cpu", "wall"), default="cpu",
                   help="real time: charge a cycle its thread's CPU time (default; the same on a busy machine) "
                        "or its wall-clock time on this machine as it is")
    p.add_argument("--risk-rule", choices=("state", "path"), default="state", dest="risk_rule",
                   help="remaining-path check: 'state' (largest P <= --p-max, default) or 'path' "
                        "(path-risk bound <= --path-risk)")
    p.add_argument("--path-risk", type=float, default=0.05, dest="path_risk",
                   help="path-risk budget of --risk-rule path (default 0.05)")
    p.add_argument("-v", "--verbose", action="store_true", help="log failed cycles")
    p.add_argument("--no-progress", action="store_true", dest="no_progress", help="no progress on stderr")


class Progress:
    """The episode's progress on ``stream``: simulated seconds and replans so far. On a terminal
    one line is rewritten in place (at most every 0.1 s of wall clock); otherwise (a pipe, a log)
    a line is written per simulated second, so a log stays short."""

    def __init__(self, stream=None, enabled: bool = True):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.wall0 = time.perf_counter()
        self._shown = -1.0           # the last simulated second (pipe) or wall time (terminal) shown
        self._open = False           # a terminal line is waiting for its newline

    def _write(self, text: str, final: bool = False) -> None:
        if self.tty:
            self.stream.write("\r\033[K" + text + ("\n" if final else ""))
            self._open = not final
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def phase(self, text: str) -> None:
        """A step before or after the simulation (set-up, writing the HTML)."""
        if self.enabled:
            self._write(f"run: {text}", final=True)

    def __call__(self, sim_seconds: float, seconds: float, n_replans: int) -> None:
        if not self.enabled:
            return
        wall = time.perf_counter() - self.wall0
        if self.tty:
            if wall - self._shown < 0.1:
                return
            self._shown = wall
        else:
            if int(sim_seconds) <= self._shown:
                return
            self._shown = int(sim_seconds)
        self._write(f"run: simulated {sim_seconds:4.1f} s of at most {seconds:g} s, {n_replans} replans "
                    f"({wall:.0f} s wall clock)")

    def close(self) -> None:
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False


def settings_from_args(args) -> LoopSettings:
    return LoopSettings(p_max=args.p_max, rate=args.rate, variant=args.variant, model=args.model,
                        horizon=args.horizon, spacetime=args.spacetime, planner=args.planner,
                        plan_time=args.plan_time, speed=args.speed,
                        risk_rule=getattr(args, "risk_rule", "state"), path_risk=getattr(args, "path_risk", 0.05))


def print_summary(res) -> None:
    s = res.summary
    print(f"scene {s.scene}, seed {s.seed}, p_max {s.p_max}, variant {s.variant}, model {s.model}, "
          f"clock {s.mode}" + (f" (compute charged: {s.charge} time)" if s.mode == "realtime" else
                               " (compute free: debugging only)" if s.mode == "lockstep" else ""))
    print("  (times are simulated seconds of the episode unless marked wall clock; each cycle's compute is "
          "measured and charged to that clock)" if s.mode == "realtime" else "  (times are simulated seconds)")
    print(f"  goal reached   {s.reached_goal}" + (f" in {s.time_to_goal:.2f} s" if s.reached_goal else ""))
    print(f"  collision      {s.collision}" + (f" at t = {s.collision_time:.2f} s" if s.collision else ""))
    print(f"  success        {s.success}")
    print(f"  path length    {s.path_length:.3f} (joint space)")
    print(f"  min clearance  {s.min_clearance:.4f} m (ground truth, true obstacles, every control tick)")
    print(f"  replans        {s.n_replans} over {s.n_cycles} cycles ({s.failed_cycles} failed, "
          f"{s.stale_cycles} stale); held still {s.hold_seconds:.2f} s")
    print(f"  per cycle      {s.cycle_ms_mean:.1f} ms mean, {s.cycle_ms_p95:.1f} ms p95, {s.cycle_ms_max:.1f} ms max "
          f"(charged); {s.deadline_misses} deadline misses; real-time factor {s.realtime_factor:.2f}")
    if s.mode == "realtime":
        print(f"  wall clock     {s.cycle_wall_ms_mean:.1f} ms per cycle on this machine as it was (other "
              f"processes' load included); model update {s.update_ms_mean:.1f} ms per cycle ({s.charge} time)")
    print(f"  planning       {s.plan_ms_mean:.1f} ms mean, {s.plan_ms_max:.1f} ms max; initial training "
          f"{s.train_seconds:.2f} s")
    total = sum(res.stage_seconds.values()) or 1.0
    print("  stages         " + ", ".join(f"{k} {100 * res.stage_seconds[k] / total:.0f}%" for k in STAGES))


def run(args) -> int:
    from fastron_ompl.planners.execution import simulate_episode
    from fastron_ompl.world.scene import load_scene

    if args.verbose:
        logging.basicConfig(level=logging.INFO)
    if not (np.isfinite(args.seconds) and args.seconds > 0):
        raise InputError(f"--seconds: expected a positive number, got {args.seconds}")
    settings = settings_from_args(args)
    progress = Progress(enabled=not getattr(args, "no_progress", False))
    scene = load_scene(args.scene)
    progress.phase(f"{scene.name}: setting up the trackers and the initial model, then simulating up to "
                   f"{args.seconds:g} s of the episode")
    try:
        res = simulate_episode(scene, settings=settings, seed=args.seed, seconds=args.seconds,
                               mode=getattr(args, "mode", "realtime"), record=args.html is not None,
                               charge=getattr(args, "charge", "cpu"), progress=progress)
    finally:
        progress.close()
    print_summary(res)
    if args.json:
        with open(args.json, "w") as f:
            sm = res.summary.to_dict()
            json.dump({"mode": sm["mode"], "cycle_ms": sm["cycle_ms"], "deadline_misses": sm["deadline_misses"],
                       "collision": sm["collision"], "reached_goal": sm["reached_goal"],
                       "summary": sm, "stage_seconds": res.stage_seconds,
                       "cycles": [{"t": r.t, "ok": r.ok, "error": r.error, "risk": r.risk, "stale": r.stale,
                                   "replanned": str(r.replanned or ""), "seconds": r.seconds} for r in res.records]},
                      f, indent=1, default=float)
        print(f"wrote {args.json}")
    if args.html:
        from fastron_ompl.viz.episode import write_episode_html

        progress.phase(f"writing {args.html}")
        robot = scene.build_robot()
        out = write_episode_html(res.to_episode(settings.p_max, f"{scene.name}, seed {args.seed}"),
                                 scene.obstacles, robot, args.html)
        print(f"wrote {out} (self-contained: no server needed)")
        print(f"open it in a browser: {Path(out).resolve().as_uri()}  (or: xdg-open {out}, on macOS: open {out})")
    return 0
