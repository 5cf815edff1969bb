"""OMPL adapters against real OMPL, with models answered by the real coal checker (and a trained Fastron)."""
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from fastron_ompl.errors import InputError
from fastron_ompl.ompl_adapters import (
    BatchedMotionValidator,
    GroundTruthModel,
    ProbabilisticValidityChecker,
    array_to_state,
    dense_path,
    path_risk,
    segment_states,
    state_to_array,
)
from fastron_ompl.planners.setup import make_space, seed_ompl

ou.setLogLevel(ou.LOG_WARN)


class DistanceProbabilityModel:
    """A genuinely probabilistic model from the real signed distance: p = exp(-max(d, 0) / scale)."""

    def __init__(self, checker, scale=0.05):
        self.checker, self.scale = checker, scale
        self.calls = 0

    def collision_probability(self, Q):
        self.calls += 1
        d = self.checker.distances(Q).distance
        return np.exp(-np.maximum(d, 0.0) / self.scale)


class CountingModel:
    """Ground truth (coal) that records each batch it was asked about."""

    def __init__(self, checker):
        self.inner = GroundTruthModel(checker)
        self.batches = []

    def collision_probability(self, Q):
        self.batches.append(np.array(Q))
        return self.inner.collision_probability(Q)


@pytest.fixture(scope="module")
def planar4_fastron(planar4):
    import dataclasses

    from fastron_ompl.models.training import train_model
    scene, robot, gt = planar4
    settings = dataclasses.replace(scene.model, n_initial=2000, rounds=2)
    return scene, robot, gt, train_model(settings, robot, gt, np.random.default_rng(0))


def _si(robot, resolution=0.01):
    """A SpaceInformation for the robot; kept only for the duration of a test."""
    space = make_space(robot)
    si = ob.SpaceInformation(space)
    si.setStateValidityCheckingResolution(resolution)
    return space, si


def test_is_valid_matches_ground_truth(planar4, rng):
    scene, robot, gt = planar4
    space, si = _si(robot)
    chk = ProbabilisticValidityChecker(si, GroundTruthModel(gt), p_max=0.05)
    si.setStateValidityChecker(chk)
    si.setup()
    Q = robot.sample_uniform(300, rng)
    truth = gt.collides(Q)
    got = np.array([chk.isValid(array_to_state(space, q)) for q in Q])
    assert truth.any() and (~truth).any()
    np.testing.assert_array_equal(got, ~truth)
    # through OMPL's own SpaceInformation (C++ -> Python trampoline)
    got_si = np.array([si.isValid(array_to_state(space, q)) for q in Q[:50]])
    np.testing.assert_array_equal(got_si, ~truth[:50])
    assert chk.n_calls == 300 + 50


def test_p_max_threshold_on_probabilistic_model(planar4, rng):
    scene, robot, gt = planar4
    space, si = _si(robot)
    model = DistanceProbabilityModel(gt)
    Q = robot.sample_uniform(200, rng)
    p = model.collision_probability(Q)
    for p_max in (0.0, 0.1, 0.5, 0.9):
        chk = ProbabilisticValidityChecker(si, model, p_max=p_max)
        got = np.array([chk.isValid(array_to_state(space, q)) for q in Q])
        np.testing.assert_array_equal(got, p <= p_max)
    # a higher threshold accepts a superset
    lo = ProbabilisticValidityChecker(si, model, p_max=0.1)
    hi = ProbabilisticValidityChecker(si, model, p_max=0.5)
    a = np.array([lo.isValid(array_to_state(space, q)) for q in Q])
    b = np.array([hi.isValid(array_to_state(space, q)) for q in Q])
    assert np.all(b[a]) and b.sum() > a.sum()


def test_bad_threshold_and_model_are_named(planar4):
    scene, robot, gt = planar4
    space, si = _si(robot)
    for bad in (-0.1, 1.5, float("nan"), "high"):
        with pytest.raises(InputError, match="p_max"):
            ProbabilisticValidityChecker(si, GroundTruthModel(gt), p_max=bad)
        with pytest.raises(InputError, match="p_max"):
            BatchedMotionValidator(si, GroundTruthModel(gt), p_max=bad)
    with pytest.raises(InputError, match="model"):
        ProbabilisticValidityChecker(si, gt, p_max=0.1)   # a checker is not a model: no collision_probability


def test_check_motion_is_one_batched_call_at_space_resolution(planar4, rng):
    scene, robot, gt = planar4
    space, si = _si(robot, resolution=0.005)
    model = CountingModel(gt)
    mv = BatchedMotionValidator(si, model, p_max=0.05, stride=1)
    si.setMotionValidator(mv)
    si.setStateValidityChecker(ProbabilisticValidityChecker(si, GroundTruthModel(gt)))
    si.setup()
    step = 0.005 * space.getMaximumExtent()
    n_ok = n_bad = 0
    for _ in range(40):
        qa, qb = robot.sample_uniform(2, rng)
        a, b = array_to_state(space, qa), array_to_state(space, qb)
        before = len(model.batches)
        ok = mv.checkMotion(a, b)
        assert len(model.batches) == before + 1              # ONE model call per motion
        Qb = model.batches[-1]
        n = space.validSegmentCount(a, b)
        assert len(Qb) == n == int(np.ceil(np.linalg.norm(qb - qa) / step))
        np.testing.assert_allclose(Qb[-1], qb)               # the end state is checked
        assert np.all(np.linalg.norm(np.diff(np.vstack([qa, Qb]), axis=0), axis=1) <= step + 1e-9)
        assert ok == (not gt.collides(segment_states(qa, qb, n)).any())
        # OMPL's SpaceInformation routes to the Python validator
        assert si.checkMotion(a, b) == ok
        n_ok += ok
        n_bad += not ok
    assert n_ok and n_bad
    assert mv.n_motions == 80 and mv.n_invalid == 2 * n_bad


def test_coarse_to_fine_motion_check_same_verdict_fewer_states(planar4, rng):
    """stride 8: every 8th state and the end first, the rest only if they pass; same verdicts and the
    same first invalid state as one batch, at most two model calls, and fewer states on rejections."""
    scene, robot, gt = planar4
    space, si = _si(robot, resolution=0.002)
    one, two = CountingModel(gt), CountingModel(gt)
    mv1 = BatchedMotionValidator(si, one, p_max=0.05, stride=1)
    mv8 = BatchedMotionValidator(si, two, p_max=0.05, stride=8)
    si.setMotionValidator(mv8)
    si.setup()
    n_bad = 0
    for _ in range(60):
        qa, qb = robot.sample_uniform(2, rng)
        a, b = array_to_state(space, qa), array_to_state(space, qb)
        calls = len(two.batches)
        ok = mv8.checkMotion(a, b)
        assert ok == mv1.checkMotion(a, b)
        assert len(two.batches) - calls in (1, 2)
        assert mv8.check_motion_last_valid(a, b)[2] == mv1.check_motion_last_valid(a, b)[2]
        n_bad += not ok
    assert n_bad >= 10
    states = lambda m: sum(len(q) for q in m.batches)  # noqa: E731
    assert states(two) < 0.8 * states(one)
    with pytest.raises(InputError, match="stride"):
        BatchedMotionValidator(si, one, stride=0)


def test_last_valid_and_segment_risk(planar4):
    scene, robot, gt = planar4
    space, si = _si(robot, resolution=0.002)
    mv = BatchedMotionValidator(si, GroundTruthModel(gt), p_max=0.05)
    si.setMotionValidator(mv)
    si.setup()
    qa, qb = scene.start, scene.goal                  # the straight line between them hits a block
    a, b = array_to_state(space, qa), array_to_state(space, qb)
    ok, q_last, frac = mv.check_motion_last_valid(a, b)
    assert not ok and not mv.checkMotion(a, b)
    assert 0.0 < frac < 1.0
    n = space.validSegmentCount(a, b)
    Q = segment_states(qa, qb, n)
    first_bad = int(np.flatnonzero(gt.collides(Q))[0])
    np.testing.assert_allclose(q_last, Q[first_bad - 1])
    assert frac == pytest.approx(first_bad / n)
    assert not gt.collides(q_last)[0]
    # a free motion: last valid is the end state
    q2 = qa + 0.01 * (qb - qa)
    ok, q_last, frac = mv.check_motion_last_valid(a, array_to_state(space, q2))
    assert ok and frac == 1.0 and np.allclose(q_last, q2)
    # union bound
    pm = DistanceProbabilityModel(gt, scale=0.2)
    mvp = BatchedMotionValidator(si, pm, p_max=0.5)
    q3 = qa + 0.1 * (qb - qa)
    s3 = array_to_state(space, q3)
    risk = mvp.segment_risk(a, s3)
    expect = pm.collision_probability(segment_states(qa, q3, space.validSegmentCount(a, s3))).sum()
    assert risk == pytest.approx(min(1.0, expect))
    assert mvp.segment_risk(a, b) == 1.0
    # path risk over a 2-segment path equals the union bound over its dense states
    P = np.array([qa, q3, qa + 0.12 * (qb - qa)])
    r = path_risk(pm, P, 0.002, space.getMaximumExtent())
    D = dense_path(P, 0.002 * space.getMaximumExtent())
    assert r == pytest.approx(min(1.0, pm.collision_probability(D).sum()))


def test_clearance(planar4, rng):
    scene, robot, gt = planar4
    space, si = _si(robot)
    Q = robot.sample_uniform(50, rng)
    chk = ProbabilisticValidityChecker(si, GroundTruthModel(gt))
    c = np.array([chk.clearance(array_to_state(space, q)) for q in Q])
    np.testing.assert_allclose(c, gt.distances(Q).distance, atol=1e-6)  # GJK warm starts differ slightly
    assert np.all((c > 0) == ~gt.collides(Q))
    # a model with only collision_probability: p_max - p
    chk2 = ProbabilisticValidityChecker(si, DistanceProbabilityModel(gt), p_max=0.3)
    q = Q[0]
    assert chk2.clearance(array_to_state(space, q)) == pytest.approx(
        0.3 - DistanceProbabilityModel(gt).collision_probability(q[None])[0])


def test_clearance_from_fastron_margin(planar4_fastron, rng):
    scene, robot, gt, model = planar4_fastron
    space, si = _si(robot)
    chk = ProbabilisticValidityChecker(si, model, p_max=0.05)
    Q = robot.sample_uniform(100, rng)
    c = np.array([chk.clearance(array_to_state(space, q)) for q in Q])
    np.testing.assert_allclose(c, -model.decision_function(Q), rtol=1e-4, atol=1e-3)  # float32 model
    valid = np.array([chk.isValid(array_to_state(space, q)) for q in Q])
    np.testing.assert_array_equal(valid, c >= 0)


def test_state_round_trip(planar4, rng):
    scene, robot, gt = planar4
    space = make_space(robot)
    q = robot.sample_uniform(1, rng)[0]
    np.testing.assert_array_equal(state_to_array(array_to_state(space, q), robot.nq), q)


@pytest.mark.parametrize("planner", ["KPIECE1", "LBKPIECE1"])
def test_three_argument_check_motion_callers_stay_safe(planar4, planner):
    """KPIECE-family planners call checkMotion(s1, s2, lastValid); the binding forwards it to our
    two-argument override. Their paths must still be valid at the planning resolution."""
    scene, robot, gt = planar4
    seed_ompl(3)
    space = make_space(robot)
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()
    model = CountingModel(gt)
    ss.setStateValidityChecker(ProbabilisticValidityChecker(si, model))
    mv = BatchedMotionValidator(si, model)
    si.setMotionValidator(mv)
    ss.setStartAndGoalStates(array_to_state(space, scene.start), array_to_state(space, scene.goal))
    ss.setPlanner(getattr(og, planner)(si))
    ss.solve(ob.timedPlannerTerminationCondition(10.0))
    assert ss.haveExactSolutionPath()
    assert mv.n_motions > 0
    path = ss.getSolutionPath()
    P = np.array([[path.getState(k)[i] for i in range(robot.nq)] for k in range(path.getStateCount())])
    step = si.getStateValidityCheckingResolution() * space.getMaximumExtent()
    for a, b in zip(P[:-1], P[1:]):
        n = int(np.ceil(np.linalg.norm(b - a) / step))
        assert not gt.collides(segment_states(a, b, n)).any()


def test_clean_exit_without_nanobind_leaks(tmp_path):
    """Planning through the adapters and exiting must not print nanobind leak warnings."""
    script = tmp_path / "plan.py"
    script.write_text(textwrap.dedent("""
        from fastron_ompl.world.scene import load_scene, scenes_dir
        from fastron_ompl.geometry.collision import GroundTruthChecker
        from fastron_ompl.ompl_adapters import GroundTruthModel
        from fastron_ompl.planners.setup import plan
        scene = load_scene(scenes_dir() / "planar_4dof.yaml")
        robot = scene.build_robot()
        gt = GroundTruthChecker.from_scene(scene, robot)
        r = plan(robot, GroundTruthModel(gt), scene.start, scene.goal, planner="RRTConnect", time_limit=5.0,
                 gt_checker=gt, seed=1)
        print("SOLVED", r.solved, r.verified)
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                         cwd=str(__import__("pathlib").Path(__file__).resolve().parent.parent))
    assert out.returncode == 0, out.stderr
    assert "SOLVED True True" in out.stdout
    assert "leak" not in out.stderr.lower(), out.stderr
