"""Regression tests of issue 19 (fuzz findings on 706fb63): every bad input gets a clear error.

One section per numbered finding; each test fails on 706fb63 (a wrong answer, a crash with another
exception type, or a hang) and passes when the input is refused with InputError / SceneError or the
answer is the safe one.
"""
import dataclasses

import numpy as np
import pytest
from ompl import base as ob
from ompl import util as ou

from fastron_ompl.active_learning import train_model
from fastron_ompl.errors import InputError
from fastron_ompl.fastron import Fastron
from fastron_ompl.features import FKFeatures
from fastron_ompl.ompl_adapters import (BatchedMotionValidator, GroundTruthModel, ProbabilisticValidityChecker,
                                        array_to_state)
from fastron_ompl.per_link import PerLinkFastron
from fastron_ompl.probabilistic import ProbabilisticFastron
from planners.setup import make_space

ou.setLogLevel(ou.LOG_WARN)


@pytest.fixture(scope="module")
def planar2_models(planar2):
    """Small real models of planar_2dof: FK Fastron, per-link, probabilistic, GP."""
    from fastron_ompl.gp import SignedDistanceGP

    scene, robot, gt = planar2
    rng = np.random.default_rng(0)
    Q = robot.sample_uniform(600, rng)
    y = gt.labels(Q)
    fk = Fastron(gamma=30.0, beta=100.0, features=FKFeatures(robot)).fit(Q, y)
    pl = PerLinkFastron(robot, features="fk", gamma=30.0)
    pl.fit(Q, pl.labels_from_checker(gt, Q))
    pf = ProbabilisticFastron(fk).fit(Q[:300], y[:300])
    gp = SignedDistanceGP(FKFeatures(robot), rng=np.random.default_rng(1), max_active=300, n_inducing=50).fit(
        Q[:300], gt.distances(Q[:300]).distance)
    return {"fk": fk, "per_link": pl, "probabilistic": pf, "gp": gp}


# ---------------------------------------------------------------- finding 1: out-of-bounds reads

@pytest.mark.parametrize("kind", ["fk", "per_link", "probabilistic", "gp"])
@pytest.mark.parametrize("bad", [np.array([[0.6, 0.1]])[:, :1], np.zeros(0), np.zeros((3, 1)), np.zeros((2, 3))],
                         ids=["one-column", "shape-(0,)", "3x1", "3-columns"])
def test_wrong_width_is_refused(planar2_models, kind, bad):
    m = planar2_models[kind]
    with pytest.raises(InputError, match="Q"):
        m.collision_probability(bad)


def test_model_file_with_short_alpha_is_refused(planar2, planar2_models, tmp_path):
    from fastron_ompl.active_learning import load_model, save_model

    scene, robot, gt = planar2
    path = tmp_path / "m.npz"
    save_model(planar2_models["fk"], path)
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["alpha_0"] = data["alpha_0"][: len(data["alpha_0"]) // 2]
    np.savez(path, **data)
    with pytest.raises(InputError, match="alpha_0"):
        load_model(path, robot)


# ---------------------------------------------------------------- finding 2: unsafe validity answers

def _si(robot):
    space = make_space(robot)
    si = ob.SpaceInformation(space)
    si.setStateValidityCheckingResolution(0.01)
    return space, si


class _AllFree:
    """A model that calls everything free: whatever the adapters accept is their own doing."""

    def __init__(self):
        self.batches = []

    def collision_probability(self, Q):
        self.batches.append(len(Q))
        return np.zeros(len(Q))


@pytest.mark.parametrize("q", [[10.0, 10.0], [1e308, 0.0], [-1e308, 0.0], [np.nan, 0.0], [np.inf, 0.0]])
def test_state_outside_bounds_is_invalid(planar2, q):
    scene, robot, gt = planar2
    space, si = _si(robot)
    model = _AllFree()
    chk = ProbabilisticValidityChecker(si, model, p_max=0.05)
    si.setStateValidityChecker(chk)
    si.setup()
    assert chk.isValid(array_to_state(space, q)) is False
    assert chk.probability(array_to_state(space, q)) == 1.0
    assert model.batches == []                      # decided without the model
    assert chk.isValid(array_to_state(space, [-0.2, 0.1])) is True     # in bounds: the model's answer


@pytest.mark.parametrize("q", [[1e308, 0.0], [10.0, 10.0], [np.nan, 0.0]])
def test_motion_to_outside_bounds_is_invalid(planar2, q):
    scene, robot, gt = planar2
    space, si = _si(robot)
    model = _AllFree()
    si.setStateValidityChecker(ProbabilisticValidityChecker(si, model))
    mv = BatchedMotionValidator(si, model, p_max=0.05)
    si.setMotionValidator(mv)
    si.setup()
    a, b = array_to_state(space, [-0.2, 0.1]), array_to_state(space, q)
    assert mv.checkMotion(a, b) is False
    assert mv.checkMotion(b, a) is False
    ok, last, frac = mv.check_motion_last_valid(a, b)
    assert ok is False and frac == 0.0
    assert mv.segment_risk(a, b) == 1.0


def test_motion_is_judged_on_enough_states(planar2):
    """The longest in-bounds motion is split like OMPL's DiscreteMotionValidator: at least
    ceil(length / longest valid segment) states, never one."""
    scene, robot, gt = planar2
    space, si = _si(robot)
    model = _AllFree()
    si.setStateValidityChecker(ProbabilisticValidityChecker(si, model))
    mv = BatchedMotionValidator(si, model, p_max=0.05, stride=1)
    si.setMotionValidator(mv)
    si.setup()
    a, b = array_to_state(space, robot.lower), array_to_state(space, robot.upper)
    assert mv.checkMotion(a, b) is True
    need = int(np.ceil(np.linalg.norm(robot.upper - robot.lower) / space.getLongestValidSegmentLength() - 1e-9))
    assert model.batches == [need] and need > 50


def test_motion_through_obstacle_with_real_model_is_invalid(planar2):
    scene, robot, gt = planar2
    space, si = _si(robot)
    model = GroundTruthModel(gt)
    si.setStateValidityChecker(ProbabilisticValidityChecker(si, model))
    mv = BatchedMotionValidator(si, model, p_max=0.05)
    si.setMotionValidator(mv)
    si.setup()
    # from the start to far outside, through the joint box: rejected (before: one state checked, accepted)
    assert mv.checkMotion(array_to_state(space, scene.start), array_to_state(space, [1e308, 0.0])) is False


# ---------------------------------------------------------------- finding 7: odd inputs

@pytest.mark.parametrize("kind", ["fk", "per_link", "probabilistic", "gp"])
@pytest.mark.parametrize("bad", [np.zeros((2, 2, 2)), 0.5, "abc", [[0.1, 0.2], [0.3]], [["a", "b"]],
                                 [[0.1, np.nan]], np.array([[1 + 1j, 0]]), None],
                         ids=["3-D", "scalar", "string", "ragged", "strings", "nan", "complex", "None"])
def test_odd_inputs_raise_input_error(planar2_models, kind, bad):
    m = planar2_models[kind]
    with pytest.raises(InputError):
        m.collision_probability(bad)


def test_one_row_is_promoted(planar2_models):
    for m in planar2_models.values():
        assert np.asarray(m.collision_probability([-0.2, 0.1])).shape == (1,)
        assert np.asarray(m.collision_probability(np.array([[-0.2, 0.1]], dtype=np.float32))).shape == (1,)


def test_workspace_and_handle_paths(panda_workspace_small):
    robot, model = panda_workspace_small
    for bad in (np.zeros((1, robot.nq - 1)), np.zeros(0), "x", np.zeros((1, 1, robot.nq)), [[0.0] * (robot.nq - 1)]):
        with pytest.raises(InputError):
            model.collision_probability(bad)


@pytest.fixture(scope="module")
def panda_workspace_small(panda):
    scene, robot, gt = panda
    settings = dataclasses.replace(scene.model, n_initial=300, rounds=0, max_updates=300)
    return robot, train_model(settings, robot, gt, np.random.default_rng(0))


def test_horizon_and_handle_validate(planar2_models):
    from planners.replanning import AllUnsafe, ModelHandle
    from planners.spacetime import HorizonModel

    h = HorizonModel([0.0], [planar2_models["probabilistic"]])
    handle = ModelHandle(clock=lambda: 0.0)
    handle.publish(h, 0.0)
    for bad in (np.zeros((1, 1)), "abc", np.zeros((2, 2, 2)), [[np.nan, 0.0]]):
        with pytest.raises(InputError):
            handle.collision_probability(bad)
        with pytest.raises(InputError):
            h.probability_at(bad, [0.0])
    with pytest.raises(InputError):
        AllUnsafe().collision_probability("abc")
