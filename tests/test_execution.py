"""Executed-motion simulation: joint speed limits, ground-truth collisions against the true obstacles,
episode summary, the run CLI (with --html and --json)."""
import json
import time

import numpy as np
import pytest

from fastron_ompl.cli.main import main
from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.planners.execution import PathFollower, simulate_episode
from fastron_ompl.planners.replanning import LoopSettings
from fastron_ompl.world.scene import load_scene, scenes_dir

SCENE = scenes_dir() / "planar_2dof_crossing.yaml"


@pytest.fixture(scope="module")
def crossing():
    scene = load_scene(SCENE)
    return scene, scene.build_robot()


def test_path_follower_keeps_joint_speed_limits(crossing):
    _, robot = crossing
    f = PathFollower(robot, speed=0.5)
    q = np.array([-1.5, 0.3])
    P = np.array([[-1.5, 0.3], [0.0, 1.0], [1.5, -0.3]])
    f.set_path(q, P)
    dt, out = 0.02, [q]
    for _ in range(500):
        q = f.advance(q, dt)
        out.append(q)
    out = np.array(out)
    step = np.abs(np.diff(out, axis=0))
    assert np.all(step <= 0.5 * robot.velocity_limit * dt + 1e-12)
    assert np.allclose(out[-1], P[-1])
    # the slowest joint runs at the limit: segment 1 needs 1.5 rad at 1 rad/s = 1.5 s = 75 ticks
    assert np.allclose(out[75], P[1])
    f.set_path(q, np.zeros((0, 2)))                    # hold
    assert np.array_equal(f.advance(q, dt), q)


def test_episode_judged_by_the_ground_truth(crossing):
    scene, robot = crossing
    s = LoopSettings(p_max=0.05, model="fastron")
    a = simulate_episode(scene, robot, s, seed=1, seconds=4.0, mode="lockstep")
    b = simulate_episode(scene, robot, s, seed=1, seconds=4.0, mode="lockstep")
    sa = a.summary
    timing = {k: 0 for k in sa.row() if (k.endswith(("_ms_mean", "_ms_max", "_ms_p95", "_seconds"))
                                        or k in ("deadline_misses", "realtime_factor")) and k != "hold_seconds"}
    assert str(sa.row() | timing) == str(b.summary.row() | timing)      # str: nan equals nan
    assert np.array_equal(a.q, b.q)                     # a seed is a run
    # re-judge the executed trajectory with a fresh checker against the true obstacles
    gt = GroundTruthChecker.from_scene(scene, robot)
    hit, clear = [], []
    for t, q in zip(a.times, a.q):
        gt.set_poses(scene.obstacle_poses(t))
        hit.append(bool(gt.collides(q[None])[0]))
        clear.append(float(gt.distances(q[None]).distance[0]))
    assert sa.collision == any(hit)
    assert np.isclose(sa.min_clearance, min(clear))
    assert sa.success == (sa.reached_goal and not sa.collision)
    assert sa.reached_goal            # seed 1 arrives at ~3 s of the 4: the goal checks below always run
    assert np.allclose(a.q[-1], scene.goal)
    assert np.isclose(sa.time_to_goal, a.times[-1] - a.times[0])
    assert sa.n_cycles >= 1 and sa.path_length > 0
    vmax = robot.velocity_limit
    assert np.all(np.abs(np.diff(a.q, axis=0)) <= vmax * np.diff(a.times)[:, None] + 1e-9)
    for name, P in a.obstacle_poses.items():            # obstacles moved by their true motion
        o = next(o for o in scene.obstacles if o.name == name)
        assert np.allclose(P[-1], o.pose(a.times[-1]))
    ep = a.to_episode(0.05)
    ep.check(robot)
    assert len(ep.replans) == sa.n_replans + 1


class SlowModel:
    """A real model made slow: every answer burns ``delay`` seconds of CPU first."""

    def __init__(self, model, delay):
        self.model, self.delay = model, delay

    def __getattr__(self, name):                       # (deepcopy asks before __init__ has run)
        if name.startswith("__") or name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    def collision_probability(self, Q):
        end = time.thread_time() + self.delay          # compute, not a sleep: CPU time is what is charged
        while time.thread_time() < end:
            pass
        return self.model.collision_probability(Q)

    def collides(self, Q):
        return self.collision_probability(Q) > 0.5


class SlowField:
    """A real tracked distance field whose published models answer slowly."""

    def __init__(self, field, delay):
        self.field, self.delay = field, delay

    def __getattr__(self, name):
        if name.startswith("__") or name == "field":
            raise AttributeError(name)
        return getattr(self.field, name)

    def at(self, *a, **k):
        return SlowModel(self.field.at(*a, **k), self.delay)


def test_realtime_charges_compute_to_the_robot(crossing):
    """With compute charged, a slow cycle's plan takes effect only when the cycle ends: the robot
    executes the older plan meanwhile; in lock-step the same plans take effect at once."""
    scene, robot = crossing
    from fastron_ompl.probabilistic.distance_field import TrackedDistanceModel
    field = TrackedDistanceModel(robot, scene.obstacles, margin=scene.model.label_margin)
    s = LoopSettings(variant="workspace", replan_period=0.2, plan_time=0.3)
    slow = simulate_episode(scene, robot, s, seed=0, seconds=2.0, model=SlowField(field, 0.05))
    assert slow.summary.mode == "realtime" and slow.summary.n_cycles >= 2
    # a cycle asks its model at least twice (path check, start and goal): it overruns the period
    assert slow.summary.deadline_misses >= 1 and slow.summary.cycle_ms_max >= 100
    later = [(made, took) for made, took, _ in slow.adoptions]
    assert len(later) >= 1 and all(took - made >= 0.1 for made, took in later)
    for made, took in later:                           # meanwhile the robot kept moving on the old plan
        i, j = np.searchsorted(slow.times, [made, took])
        assert j > i
    lock = simulate_episode(scene, robot, s, seed=0, seconds=2.0, model=field, mode="lockstep")
    assert len(lock.adoptions) >= 1 and all(took == made for made, took, _ in lock.adoptions)


def test_frozen_model_without_the_obstacle_collides(crossing):
    """A model that never saw the box (trained without obstacles in reach) and is never updated
    drives straight through it; the simulation must report that collision."""
    scene, robot = crossing
    from fastron_ompl.dynamic.updater import initial_model
    far = GroundTruthChecker.from_scene(scene, robot)
    far.set_poses([np.array([[1, 0, 0, 5.0], [0, 1, 0, 5.0], [0, 0, 1, 0], [0, 0, 0, 1]])])
    blind = initial_model(scene.model, robot, far, np.random.default_rng(0))
    res = simulate_episode(scene, robot, LoopSettings(variant="frozen", model="fastron", replan_period=0), seed=0,
                           seconds=4.0, model=blind, mode="lockstep")
    assert res.summary.collision and not res.summary.success and res.summary.min_clearance <= 0


def test_run_cli_html_and_json(tmp_path, capsys):
    out, js = tmp_path / "ep.html", tmp_path / "ep.json"
    rc = main(["run", str(SCENE), "--seconds", "3", "--seed", "2", "--html", str(out), "--json", str(js)])
    assert rc == 0
    cap = capsys.readouterr()
    text = cap.out
    assert "goal reached" in text and "min clearance" in text and "replans" in text
    assert "simulated seconds" in text                           # the summary says which clock it reports
    assert out.resolve().as_uri() in text and "open it in a browser" in text
    # progress on stderr (not a terminal here: a line per simulated second, each with the replans so far)
    lines = [ln for ln in cap.err.splitlines() if ln.startswith("run: simulated")]
    assert 2 <= len(lines) <= 4 and all("replans" in ln for ln in lines), cap.err
    assert "writing" in cap.err and str(out) in cap.err
    assert out.stat().st_size > 10_000 and "<html" in out.read_text()[:2000].lower()
    data = json.loads(js.read_text())
    assert data["summary"]["model"] == "field" and len(data["cycles"]) == data["summary"]["n_cycles"]
    # real time by default, and the keys a user reads first at the top level
    assert data["mode"] == "realtime" and set(data["cycle_ms"]) == {"mean", "p95", "max"}
    assert max(data["cycle_ms"]["mean"], data["cycle_ms"]["p95"]) <= data["cycle_ms"]["max"] + 1e-9
    assert isinstance(data["deadline_misses"], int) and {"collision", "reached_goal"} <= set(data)


def test_bad_input_names_the_field(crossing, capsys):
    scene, robot = crossing
    with pytest.raises(InputError, match="seconds"):
        simulate_episode(scene, robot, seconds=0)
    assert main(["run", str(SCENE), "--p-max", "2"]) == 2
    assert "p_max" in capsys.readouterr().err
    assert main(["run", str(scenes_dir() / "planar_2dof.yaml")]) == 2      # no moving obstacle
