"""Planning from scenes through the adapters, ground-truth verification and repair, CLI, benchmark logs."""
import csv
import dataclasses
import json
import sqlite3
import types

import numpy as np
import pytest
from ompl import util as ou

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.models.io import save_model
from fastron_ompl.models.training import train_model
from fastron_ompl.ompl_adapters import GroundTruthModel
from fastron_ompl.planners.setup import available_planners, max_extent, plan, planner_name, repair_path, verify_path

ou.setLogLevel(ou.LOG_WARN)

# A small block at 45 deg, 0.3 m from the base, is hit by link 1 for every joint2 when joint1 is
# near pi/4; the joints do not wrap at +-pi, so these two states cannot be connected.
DISCONNECTED_2DOF = (np.array([-0.5, 0.3]), np.array([2.2, -0.4]))
GOAL_2DOF = np.array([-2.6, -0.4])


@pytest.fixture(scope="module")
def fastron2(planar2):
    scene, robot, gt = planar2
    return train_model(scene.model, robot, gt, np.random.default_rng(0))


@pytest.fixture(scope="module")
def fastron4(planar4):
    scene, robot, gt = planar4
    return train_model(scene.model, robot, gt, np.random.default_rng(0))


def _assert_good_path(res, robot, gt, start, goal):
    assert res.solved, res.status
    assert res.verified, res.verification
    np.testing.assert_allclose(res.path[0], start, atol=1e-9)
    np.testing.assert_allclose(res.path[-1], goal, atol=1e-9)
    assert np.all(res.path >= robot.lower - 1e-9) and np.all(res.path <= robot.upper + 1e-9)
    # independent re-check at an even finer step
    step = 0.002 * max_extent(robot)
    assert verify_path(gt, res.path, step).valid


@pytest.mark.parametrize("planner", ["RRT", "RRTConnect", "PRM"])
def test_planners_solve_planar_4dof_with_fastron(planar4, fastron4, planner):
    scene, robot, gt = planar4
    res = plan(robot, fastron4, scene.start, scene.goal, planner=planner, time_limit=10.0, seed=1, gt_checker=gt)
    _assert_good_path(res, robot, gt, scene.start, scene.goal)
    assert res.model_checks > 0 and res.model_calls > 0 and res.motions > 0
    assert res.gt_checks >= res.first_verification.n_states


@pytest.mark.parametrize("planner", ["RRT", "RRTConnect", "PRM"])
def test_planners_solve_planar_2dof_with_fastron(planar2, fastron2, planner):
    scene, robot, gt = planar2
    res = plan(robot, fastron2, scene.start, GOAL_2DOF, planner=planner, time_limit=10.0, seed=2, gt_checker=gt)
    _assert_good_path(res, robot, gt, scene.start, GOAL_2DOF)


@pytest.mark.slow
@pytest.mark.parametrize("planner", ["RRT", "RRTConnect", "PRM"])
def test_planners_solve_panda_shelf_with_the_workspace_model(panda, panda_workspace, planner):
    """A seeded problem like the planning benchmark's (both ends free, the straight line collides);
    the scene's own problem (the hand into the upper compartment) needs longer than 5 s with RRT/PRM."""
    scene, robot, gt = panda
    rng = np.random.default_rng(3)
    for _ in range(1000):            # ~42 % of configurations collide: a pair is found in a few draws
        qa, qb = robot.sample_uniform(2, rng)
        ends_free = not gt.collides([qa, qb]).any() and not panda_workspace.collides([qa, qb]).any()
        if ends_free and gt.collides(np.linspace(qa, qb, 200)).any():
            break
    else:
        pytest.fail("no free start/goal pair with a colliding straight line in 1000 draws")
    res = plan(robot, panda_workspace, qa, qb, planner=planner, time_limit=5.0, seed=0, gt_checker=gt)
    _assert_good_path(res, robot, gt, qa, qb)


@pytest.mark.parametrize("planner", ["RRT", "RRTConnect", "PRM"])
def test_planners_solve_with_ground_truth_model(planar4, planner):
    scene, robot, gt = planar4
    res = plan(robot, GroundTruthModel(gt), scene.start, scene.goal, planner=planner, time_limit=10.0, seed=3,
               gt_checker=gt)
    _assert_good_path(res, robot, gt, scene.start, scene.goal)


@pytest.mark.parametrize("planner", ["RRTstar", "BITstar"])
def test_optimizing_planners(planar4, fastron4, planner):
    if planner not in available_planners():
        pytest.skip(f"{planner} not bound in this OMPL build")
    scene, robot, gt = planar4
    res = plan(robot, fastron4, scene.start, scene.goal, planner=planner, time_limit=1.0, seed=4, gt_checker=gt)
    _assert_good_path(res, robot, gt, scene.start, scene.goal)
    # anytime: the planner goes on after its first solution. With the same seed (one sampling
    # sequence) and budgets on this thread's CPU clock, five times the budget checks more states and
    # never returns a longer raw path (the best cost only falls as iterations go on).
    short, long = (plan(robot, fastron4, scene.start, scene.goal, planner=planner, time_limit=t, seed=4,
                        simplify=False, cpu_time=True) for t in (0.2, 1.0))
    assert short.solved and long.solved, (short.status, long.status)
    assert long.model_checks > short.model_checks
    assert long.path_length <= short.path_length + 1e-9


def test_unreachable_goal_is_reported_not_verified(planar2, fastron2):
    from fastron_ompl.geometry.transforms import make_pose

    scene, robot, _ = planar2
    block = dataclasses.replace(scene.obstacles[0], dims={"size": np.array([0.1, 0.1, 0.2])})
    gt = GroundTruthChecker(robot, [block], poses=[make_pose([0.3, 0.3, 0.0], [0, 0, 0])])
    model = GroundTruthModel(gt)
    start, goal = DISCONNECTED_2DOF
    assert not gt.collides(np.array([start, goal])).any()
    res = plan(robot, model, start, goal, planner="RRTConnect", time_limit=0.3, seed=0, gt_checker=gt)
    assert not res.solved and not res.verified and len(res.path) == 0


def test_same_seed_same_path(planar4, fastron4):
    scene, robot, gt = planar4
    a = plan(robot, fastron4, scene.start, scene.goal, planner="RRTConnect", time_limit=5.0, seed=7, simplify=False)
    b = plan(robot, fastron4, scene.start, scene.goal, planner="RRTConnect", time_limit=5.0, seed=7, simplify=False)
    c = plan(robot, fastron4, scene.start, scene.goal, planner="RRTConnect", time_limit=5.0, seed=8, simplify=False)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.path.shape != c.path.shape or not np.array_equal(a.path, c.path)


def test_wrong_model_is_caught_and_repaired(planar4):
    """A model that omits an obstacle plans through it; verification finds the stretch, repair fixes it."""
    scene, robot, gt = planar4
    kept = [o for o in scene.obstacles if o.name != "block_a"]
    wrong = GroundTruthModel(GroundTruthChecker(robot, kept))
    # the straight line start -> goal crosses block_a only; without it, RRTConnect connects directly
    res = plan(robot, wrong, scene.start, scene.goal, planner="RRTConnect", time_limit=5.0, seed=0, gt_checker=gt)
    assert res.solved
    first = res.first_verification
    assert not first.valid and len(first.invalid_stretches) >= 1 and len(first.colliding) > 0
    assert res.repaired and all(r.solved for r in res.repairs)
    for r in res.repairs:            # re-planned between valid states
        assert not gt.collides(np.array([r.q_from, r.q_to])).any()
    _assert_good_path(res, robot, gt, scene.start, scene.goal)
    # the colliding states all touch the omitted obstacle
    only_a = GroundTruthChecker(robot, [o for o in scene.obstacles if o.name == "block_a"])
    assert only_a.collides(first.colliding).all()
    # when no stretch can be re-planned locally (here: no local rounds at all), the whole path is
    # re-planned on the ground truth
    res3 = plan(robot, wrong, scene.start, scene.goal, planner="RRTConnect", time_limit=5.0, seed=0, gt_checker=gt,
                max_repair_rounds=0)
    assert len(res3.repairs) == 1 and res3.repairs[0].solved
    np.testing.assert_array_equal(res3.repairs[0].q_from, scene.start)
    np.testing.assert_array_equal(res3.repairs[0].q_to, scene.goal)
    _assert_good_path(res3, robot, gt, scene.start, scene.goal)
    # with repair disabled the result says the path collides
    res2 = plan(robot, wrong, scene.start, scene.goal, planner="RRTConnect", time_limit=5.0, seed=0, gt_checker=gt,
                repair=False)
    assert res2.solved and not res2.verified and not res2.repaired


def test_repair_splices_between_valid_states(planar4):
    scene, robot, gt = planar4
    Q = np.array([scene.start, 0.5 * (scene.start + scene.goal), scene.goal])  # straight, through block_a
    step = 0.002 * max_extent(robot)
    ver = verify_path(gt, Q, step)
    assert not ver.valid and ver.invalid_stretches
    P, reps = repair_path(robot, gt, Q, ver, step, time_limit=5.0, seed=0)
    assert reps and all(r.solved for r in reps)
    np.testing.assert_allclose(P[0], Q[0])
    np.testing.assert_allclose(P[-1], Q[-1])
    assert verify_path(gt, P, step).valid
    # every repair endpoint lies on the original straight path (the splice keeps the valid parts)
    d = (Q[-1] - Q[0]) / np.linalg.norm(Q[-1] - Q[0])
    for r in reps:
        for q in (r.q_from, r.q_to):
            v = q - Q[0]
            assert np.linalg.norm(v - (v @ d) * d) < 1e-9


def test_unrepairable_when_goal_collides(planar4):
    scene, robot, gt = planar4
    # a goal inside block_a (found by search on the real checker)
    rng = np.random.default_rng(0)
    Qs = robot.sample_uniform(2000, rng)
    bad_goal = Qs[gt.collides(Qs)][0]
    Q = np.array([scene.start, bad_goal])
    step = 0.002 * max_extent(robot)
    ver = verify_path(gt, Q, step)
    P, reps = repair_path(robot, gt, Q, ver, step, time_limit=1.0)
    assert any(not r.solved for r in reps)
    assert not verify_path(gt, P, step).valid


@pytest.mark.parametrize("field,kwargs", [
    ("start", {"start": [0.0, 0.0, 0.0]}),
    ("goal[1]", {"goal": [0.0, float("nan"), 0.0, 0.0]}),
    ("start[2]", {"start": [0.0, 0.0, 9.0, 0.0]}),
    ("planner", {"planner": "NoSuchPlanner"}),
    ("p_max", {"p_max": 2.0}),
    ("time", {"time_limit": 0.0}),
])
def test_bad_input_names_the_field(planar4, field, kwargs):
    scene, robot, gt = planar4
    args = dict(start=scene.start, goal=scene.goal)
    args.update({k: v for k, v in kwargs.items() if k in ("start", "goal")})
    rest = {k: v for k, v in kwargs.items() if k not in ("start", "goal")}
    with pytest.raises(InputError, match=field.replace("[", r"\[").replace("]", r"\]")):
        plan(robot, GroundTruthModel(gt), args["start"], args["goal"], **rest)


def test_planner_names_case_insensitive():
    assert planner_name("rrtconnect") == "RRTConnect"
    assert {"RRT", "RRTConnect", "PRM", "RRTstar"} <= set(available_planners())


# ---------------------------------------------------------------------- CLI

def _cli_args(**kw):
    base = dict(scene="planar_4dof", planner="RRTConnect", p_max=0.05, time=5.0, seed=0, resolution=None, out=None,
                model_file=None, no_repair=False, quiet=True)
    base.update(kw)
    return types.SimpleNamespace(**base)


def test_plan_cli_trains_saves_loads_and_writes_json(tmp_path, capsys, planar2):
    from fastron_ompl.cli import plan as plan_cli

    scene_file = planar2[0].path
    mf, out = tmp_path / "m.npz", tmp_path / "path.json"
    rc = plan_cli.run(_cli_args(scene=str(scene_file), model_file=str(mf), out=str(out), quiet=False))
    captured = capsys.readouterr()
    assert rc == 0, captured.out
    assert mf.is_file() and "trained, saved" in captured.out
    assert "training Fastron" in captured.err            # tqdm progress bar
    data = json.loads(out.read_text())
    assert data["solved"] and data["verified"] and data["joint_names"] == ["joint1", "joint2"]
    P = np.array(data["path"])
    np.testing.assert_allclose(P[0], planar2[0].start)
    np.testing.assert_allclose(P[-1], planar2[0].goal)
    for key in ("solved", "time", "path", "model", "ground truth", "verified"):
        assert key in captured.out
    # second run loads the cached model
    rc = plan_cli.run(_cli_args(scene=str(scene_file), model_file=str(mf), planner="PRM"))
    assert rc == 0 and f"loaded {mf}" in capsys.readouterr().out


def test_plan_cli_via_dispatcher_reports_bad_planner(capsys):
    from fastron_ompl.cli.main import main

    rc = main(["plan", "planar_4dof", "--planner", "Nope", "--quiet"])
    assert rc == 2 and "planner" in capsys.readouterr().err


def test_plan_cli_uses_cached_model_file(tmp_path, capsys, planar4, fastron4):
    from fastron_ompl.cli import plan as plan_cli

    mf = tmp_path / "m4.npz"
    save_model(fastron4, mf)
    rc = plan_cli.run(_cli_args(model_file=str(mf), out=str(tmp_path / "o.json")))
    text = capsys.readouterr().out
    assert rc == 0 and "loaded" in text and "collision-free" in text


# ---------------------------------------------------------------------- benchmark

def test_benchmark_writes_ompl_log_csv_and_database(tmp_path, planar4, fastron4):
    from fastron_ompl.models.training import model_size
    from fastron_ompl.planners.benchmark import CSV_FIELDS, run_benchmark, summarize

    scene, robot, gt = planar4
    log, csvp, db = tmp_path / "b.log", tmp_path / "b.csv", tmp_path / "b.db"
    rows = run_benchmark(scene, robot, fastron4, gt, ["RRTConnect", "PRM"], runs=2, time_limit=5.0, seed=0,
                         log_path=log, csv_path=csvp, db_path=db)
    assert len(rows) == 4
    text = log.read_text()
    assert text.startswith("OMPL version") and "RRTConnect" in text and "PRM" in text
    with open(csvp) as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0].keys()) == CSV_FIELDS and len(table) == 4
    for r in table:
        assert r["solved"] == "True" and r["verified"] == "True"
        assert int(r["model_checks"]) > 0 and int(r["model_size"]) == model_size(fastron4) > 0
    con = sqlite3.connect(db)
    try:
        assert con.execute("select count(*) from runs").fetchone()[0] == 4
        names = {n for (n,) in con.execute("select name from plannerConfigs")}
    finally:
        con.close()
    assert any("RRTConnect" in n for n in names) and any("PRM" in n for n in names)
    s = summarize(rows)
    assert s["RRTConnect"]["runs"] == 2 and s["PRM"]["verified"] == 2
