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

from fastron_ompl.errors import InputError
from fastron_ompl.models.fastron import Fastron
from fastron_ompl.models.features import FKFeatures
from fastron_ompl.models.per_link import PerLinkFastron
from fastron_ompl.models.training import train_model
from fastron_ompl.ompl_adapters import BatchedMotionValidator, GroundTruthModel, ProbabilisticValidityChecker, array_to_state
from fastron_ompl.planners.setup import make_space
from fastron_ompl.probabilistic.laplace import ProbabilisticFastron

ou.setLogLevel(ou.LOG_WARN)


@pytest.fixture(scope="module")
def planar2_models(planar2):
    """Small real models of planar_2dof: FK Fastron, per-link, probabilistic, GP."""
    from fastron_ompl.probabilistic.gp import SignedDistanceGP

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
    from fastron_ompl.models.io import load_model, save_model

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
    from fastron_ompl.planners.replanning import AllUnsafe, ModelHandle
    from fastron_ompl.planners.spacetime import HorizonModel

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


# ---------------------------------------------------------------- finding 3: models that never predict a collision

def _saved(model, tmp_path, name="m.npz", **kw):
    from fastron_ompl.models.io import save_model

    path = tmp_path / name
    save_model(model, path, **kw)
    with np.load(path) as z:
        return path, {k: z[k] for k in z.files}


def _rewrite(path, data, meta=None):
    import json

    if meta is not None:
        data = dict(data, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
    with open(path, "wb") as fh:
        np.savez(fh, **data)


def _meta(data):
    import json

    return json.loads(bytes(data["meta"]).decode())


@pytest.mark.parametrize("field,value", [("alpha", np.nan), ("gamma", float("nan")), ("threshold", float("nan")),
                                         ("gamma", 1e30), ("beta", 0.0), ("empty", None), ("all_free", None)])
def test_degenerate_model_file_is_refused(planar2, planar2_models, tmp_path, field, value):
    from fastron_ompl.models.io import load_model

    scene, robot, gt = planar2
    path, data = _saved(planar2_models["fk"], tmp_path)
    meta = _meta(data)
    if field == "alpha":
        data["alpha_0"] = data["alpha_0"].copy()
        data["alpha_0"][3] = value
    elif field == "threshold":
        meta["threshold"] = value
    elif field == "empty":
        for k in ("support_0", "alpha_0", "labels_0"):
            data[k] = data[k][:0]
    elif field == "all_free":
        data["alpha_0"] = -np.abs(data["alpha_0"])
    else:
        meta["parts"][0]["params"][field] = value
    _rewrite(path, data, meta)
    with pytest.raises(InputError, match=str(path)):
        load_model(path, robot)


def test_model_for_another_scene_is_refused(planar4, tmp_path):
    from fastron_ompl.models.io import load_model
    from fastron_ompl.world.scene import load_scene, scenes_dir

    scene, robot, gt = planar4
    crossing = load_scene(scenes_dir() / "planar_4dof_crossing.yaml")
    Q = robot.sample_uniform(400, np.random.default_rng(0))
    m = Fastron(gamma=10.0, features=FKFeatures(robot)).fit(Q, gt.labels(Q))
    path, _ = _saved(m, tmp_path, scene=crossing)
    assert load_model(path, robot, scene=crossing).n_support_ == m.n_support_
    with pytest.raises(InputError, match=r"model trained for another scene: planar_4dof_crossing .*"
                                          r"this scene is planar_4dof .*train a model for this robot and scene"):
        load_model(path, robot, scene=scene)


def test_model_for_another_robot_is_refused(planar2, planar4, planar2_models, tmp_path):
    from fastron_ompl.models.io import load_model

    path, data = _saved(planar2_models["fk"], tmp_path)
    with pytest.raises(InputError, match="joints"):
        load_model(path, planar4[1])
    meta = _meta(data)
    meta["robot"]["upper"][0] += 0.5
    _rewrite(path, data, meta)
    with pytest.raises(InputError, match="joint limits"):
        load_model(path, planar2[1])


@pytest.mark.parametrize("fmt", [1, 2])
def test_workspace_model_for_another_ball_cover_says_so(planar2, tmp_path, fmt):
    """A workspace model whose ball cover is not this robot's (another ball_spacing, another arm):
    the message says it was trained for another robot or cover and how to get a right one, in
    format 2 (the ball fingerprint) and in format 1 (no fingerprint: the ball order's size)."""
    from fastron_ompl.models.io import load_model
    from fastron_ompl.models.workspace import WorkspaceFastron

    scene, robot, gt = planar2
    Q = robot.sample_uniform(400, np.random.default_rng(0))
    fine = WorkspaceFastron(robot, ball_spacing=0.02, gamma=1000.0, max_updates=500)
    fine.fit(Q, fine.labels_from_checker(gt, Q))
    path, data = _saved(fine, tmp_path)
    meta = _meta(data)
    meta["workspace"]["ball_spacing"] = 0.04            # what the loader rebuilds: a coarser cover
    if fmt == 1:
        del meta["format"], meta["balls"]
    _rewrite(path, data, meta)
    with pytest.raises(InputError, match="balls") as e:
        load_model(path, robot)
    msg = str(e.value)
    assert ("another robot or ball_spacing" in msg if fmt == 1 else "another robot or ball cover" in msg), msg
    assert "train a model for this robot and scene" in msg and "permutation" not in msg


@pytest.mark.parametrize("gamma,beta", [(1e30, 100.0), (30.0, 1e300)])
def test_fit_with_zero_training_recall_raises(planar2, gamma, beta):
    """Settings the scene loader allows are checked by the fit itself: here the constructor bounds
    refuse gamma 1e30 / beta 1e300 (train reported recall 0 and went on)."""
    scene, robot, gt = planar2
    settings = dataclasses.replace(scene.model, gamma=gamma, beta=beta, n_initial=300, rounds=0)
    with pytest.raises(InputError, match="gamma|beta"):
        train_model(settings, robot, gt, np.random.default_rng(0))


def test_zero_recall_check(planar2, planar2_models):
    from fastron_ompl.models.training import check_training_recall

    scene, robot, gt = planar2
    Q = robot.sample_uniform(500, np.random.default_rng(3))
    y = gt.labels(Q)
    assert check_training_recall(planar2_models["fk"], Q, y) > 0.5
    never = Fastron(gamma=30.0, features=FKFeatures(robot)).fit(Q[y < 0][:50], y[y < 0][:50])   # no collision seen
    with pytest.raises(InputError, match="recall 0"):
        check_training_recall(never, Q, y)


@pytest.mark.parametrize("case", ["not-npz", "npy", "truncated", "no-meta", "bad-json", "meta-list", "no-alpha",
                                  "pickle", "bad-type", "labels", "bad-key"])
def test_malformed_model_files(planar2, planar2_models, tmp_path, case):
    from fastron_ompl.models.io import load_model

    scene, robot, gt = planar2
    path, data = _saved(planar2_models["fk"], tmp_path)
    meta = _meta(data)
    if case == "not-npz":
        path.write_bytes(b"\x00\xffnot a zip" * 10)
    elif case == "npy":
        np.save(open(path, "wb"), np.zeros(3))
    elif case == "truncated":
        path.write_bytes(path.read_bytes()[:200])
    elif case == "no-meta":
        del data["meta"]
        _rewrite(path, data)
    elif case == "bad-json":
        _rewrite(path, dict(data, meta=np.frombuffer(b"{not json", dtype=np.uint8)))
    elif case == "meta-list":
        _rewrite(path, data, [1, 2])
    elif case == "no-alpha":
        del data["alpha_0"]
        _rewrite(path, data)
    elif case == "pickle":
        _rewrite(path, dict(data, alpha_0=np.array([object()] * len(data["alpha_0"]))))
    elif case == "bad-type":
        meta["type"] = ["Fastron"]
        _rewrite(path, data, meta)
    elif case == "labels":
        data["labels_0"] = np.zeros_like(data["labels_0"])
        _rewrite(path, data)
    elif case == "bad-key":
        meta["parts"][0]["params"]["gamma"] = "wide"
        _rewrite(path, data, meta)
    with pytest.raises(InputError, match=str(path)):
        load_model(path, robot)


def test_model_files_round_trip(planar2, planar2_models, panda_workspace_small, tmp_path):
    """What the repo writes still loads (every model kind), with and without a scene."""
    from fastron_ompl.models.io import load_model

    scene, robot, gt = planar2
    Q = robot.sample_uniform(200, np.random.default_rng(5))
    for kind in ("fk", "per_link"):
        path, _ = _saved(planar2_models[kind], tmp_path, f"{kind}.npz", scene=scene)
        back = load_model(path, robot, scene=scene)
        assert np.array_equal(back.collides(Q), planar2_models[kind].collides(Q))
    probot, wmodel = panda_workspace_small
    path, _ = _saved(wmodel, tmp_path, "ws.npz")
    Qp = probot.sample_uniform(100, np.random.default_rng(6))
    assert np.array_equal(load_model(path, probot).collides(Qp), wmodel.collides(Qp))


def test_format_1_files_still_load(planar2, planar2_models, tmp_path):
    from fastron_ompl.models.io import load_model

    scene, robot, gt = planar2
    path, data = _saved(planar2_models["fk"], tmp_path)
    meta = _meta(data)
    for k in ("format", "robot", "scene"):
        meta.pop(k, None)
    _rewrite(path, data, meta)
    Q = robot.sample_uniform(100, np.random.default_rng(7))
    assert np.array_equal(load_model(path, robot, scene=scene).collides(Q), planar2_models["fk"].collides(Q))


# ---------------------------------------------------------------- finding 4: the tracker (UKF, CV-KF)

MANOEUVRE = {"type": "setpoint", "speed": 0.4, "heading": 0.3, "time_constant": 0.5, "speed_noise": 0.1,
             "heading_noise": 0.6, "altitude_noise": 0.02, "speed_limits": [0.0, 1.5]}


def _tracker(method="ukf", heading=False, seconds=2.0):
    from fastron_ompl.tracking.ukf import SceneTracker
    from fastron_ompl.world.scene import scene_from_dict, scenes_dir
    from fastron_ompl.world.sensor import SimulatedSensor, sensor_rng

    sensor = {"rate": 10, "position_noise": 0.02}
    if heading:
        sensor["heading_noise"] = 0.05
    scene = scene_from_dict({"seed": 1, "robot": {"urdf": "planar_2dof.urdf"},
                             "obstacles": [{"name": "obs", "shape": "sphere", "radius": 0.1, "position": [0, 0, 0.2],
                                            "motion": dict(MANOEUVRE, yaw_follows_heading=heading)}],
                             "problem": {"start": [0.0, 0.0], "goal": [1.0, 1.0]}, "sensor": sensor},
                            scenes_dir() / "test_scene.yaml")
    frames = SimulatedSensor.from_scene(scene, rng=sensor_rng(1)).frames(seconds)
    return scene, SceneTracker(scene, method=method).run(frames).tracks["obs"]


def _pd(P):
    return np.allclose(P, P.T) and np.linalg.eigvalsh(0.5 * (P + P.T)).min() > 0


def _truth(scene, t):
    return scene.obstacles[0].pose(t)[:3, 3]


@pytest.mark.parametrize("method", ["ukf", "cv"])
def test_long_missing_stretch_keeps_covariance_pd_and_recovers(method):
    scene, tr = _tracker(method)
    t = tr.t
    for _ in range(250):                 # 25 s of missing frames
        t += 0.1
        tr.step(t, None)
    for _ in range(30):
        t += 0.1
        tr.step(t, _truth(scene, t))
        if tr.initialized:
            assert _pd(tr.P)
    assert tr.initialized and tr.restarts
    assert np.linalg.norm(tr.estimate(t)[0][:3] - _truth(scene, t)) < 0.2


@pytest.mark.parametrize("method", ["ukf", "cv"])
def test_one_long_gap_reinitialises_with_inflated_covariance(method):
    scene, tr = _tracker(method)
    t0 = tr.t
    P0 = tr.estimate(t0)[1]
    t = t0 + 100.0
    assert tr.step(t, _truth(scene, t)) is None          # not fused into a 100 s prediction: a restart
    m, C = tr.estimate(t)
    assert np.trace(C[:3, :3]) > 100 * np.trace(P0[:3, :3])   # inflated
    for _ in range(20):
        t += 0.1
        tr.step(t, _truth(scene, t))
    assert tr.initialized and _pd(tr.P)
    assert np.linalg.norm(tr.estimate(t)[0][:3] - _truth(scene, t)) < 0.2


def test_restart_is_not_initialised_from_the_gated_outliers():
    scene, tr = _tracker()
    t = tr.t
    for _ in range(tr.config.max_rejections):
        t += 0.1
        assert tr.step(t, [1e5, 1e5, 0.0]) is False
    assert tr.restarts and not tr.initialized
    # the gated outliers are not part of the new track: it starts from what follows
    for _ in range(12):
        t += 0.1
        tr.step(t, _truth(scene, t))
    assert tr.initialized and _pd(tr.P)
    assert np.linalg.norm(tr.estimate(t)[0][:3] - _truth(scene, t)) < 0.2


def test_twelve_far_outliers_never_raise():
    scene, tr = _tracker()
    t = tr.t
    for _ in range(12):
        t += 0.1
        tr.step(t, [1e6, 1e6, 0.0])
    for _ in range(40):
        t += 0.1
        tr.step(t, _truth(scene, t))
        if tr.initialized:
            assert _pd(tr.P)
    assert np.linalg.norm(tr.estimate(t)[0][:3] - _truth(scene, t)) < 0.2


@pytest.mark.parametrize("heading", [False, True])
def test_huge_or_nan_nis_observation_is_not_fused(heading):
    scene, tr = _tracker(heading=heading)
    x, P = tr.x.copy(), tr.P.copy()
    with pytest.raises(InputError, match="observation"):
        tr.step(tr.t + 0.1, [1e308] * (4 if heading else 3))
    np.testing.assert_array_equal(tr.x, x)
    np.testing.assert_array_equal(tr.P, P)


def test_nan_nis_is_a_rejection(monkeypatch):
    scene, tr = _tracker()
    monkeypatch.setattr(tr, "_update", lambda z: float("nan"))
    assert tr.step(tr.t + 0.1, _truth(scene, tr.t + 0.1)) is False
    assert tr.rejected and np.isnan(tr.rejected[-1].nis)


@pytest.mark.parametrize("method", ["ukf", "cv"])
@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), float("inf")])
def test_horizon_step_must_be_positive(method, dt):
    scene, tr = _tracker(method)
    with pytest.raises(InputError, match="dt"):
        tr.predict_horizon(1.0, dt=dt)


def test_covariance_repair():
    from fastron_ompl.tracking.ukf import repair_covariance

    P = np.diag([1.0, 2.0, 3.0])
    assert repair_covariance(P) is P                      # a valid covariance is left as it is
    bad = np.array([[1.0, 2.0], [2.0, 1.0]])              # eigenvalues 3, -1
    fixed = repair_covariance(bad)
    assert _pd(fixed) and np.allclose(fixed, fixed.T)


# ---------------------------------------------------------------- finding 5: hangs (tracker part)

def test_step_far_in_the_future_does_not_loop(monkeypatch):
    """A jump of 1e4 s loses the track at O(1) cost instead of predicting through it one filter step
    T_s at a time (1e5 steps): the predict steps are counted on the real filter."""
    scene, tr = _tracker()
    steps = []
    predict = tr._predict
    monkeypatch.setattr(tr, "_predict", lambda h: (steps.append(h), predict(h))[1])
    assert tr.initialized
    assert tr.step(tr.t + 1e4, None) is None
    assert not tr.initialized and len(tr.restarts) == 1 and steps == []
    assert tr.step(tr.t + 2e4, [0.0, 0.0, 0.2]) is None          # buffered for the new track
    assert len(steps) < 100
    with pytest.raises(InputError, match="observation.t"):
        tr.step(1e300, None)


def test_far_estimates_and_horizons_are_refused():
    scene, tr = _tracker()
    with pytest.raises(InputError, match="t"):
        tr.estimate(tr.t + 1e9)
    with pytest.raises(InputError, match="T"):
        tr.predict_horizon(1e9)
    with pytest.raises(InputError, match="dt"):
        tr.predict_horizon(500.0, dt=1e-6)


@pytest.mark.parametrize("key,value", [("rate", 1e300), ("time_constant", 1e-300)])
def test_tracker_rates_are_bounded(key, value):
    from fastron_ompl.tracking.ukf import TrackConfig

    with pytest.raises(InputError, match=key):
        TrackConfig(**{key: value})


# ---------------------------------------------------------------- findings 5, 6, 8: the scene loader and the CLI

def _scene_file(tmp_path, data=None, text=None, name="s.yaml"):
    import yaml

    from fastron_ompl.world.scene import scenes_dir

    p = tmp_path / name
    if text is not None:
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
    else:
        p.write_text(yaml.safe_dump(data))
    (tmp_path / "planar_2dof.urdf").write_text((scenes_dir() / "planar_2dof.urdf").read_text())
    return p


def _base_scene():
    import yaml

    from fastron_ompl.world.scene import scenes_dir

    return yaml.safe_load((scenes_dir() / "tracking_demo.yaml").read_text())


def _expect_scene_error(path, *fragments):
    from fastron_ompl.errors import SceneError
    from fastron_ompl.world.scene import load_scene

    with pytest.raises(SceneError) as e:
        load_scene(path).build_robot()       # the message names the bound that stopped it (below)
    for f in (str(path),) + fragments:
        assert f in str(e.value), str(e.value)


def _set(d, dotted, value):
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d.setdefault(k, {})
    if isinstance(d, list):
        d[int(keys[-1])] = value
    else:
        d[keys[-1]] = value


# field, value, fragments the message must contain (field and allowed range)
BAD_SETTINGS = [
    ("model.gamma", 0, ("model.gamma", "[0.0001, 100000]")),
    ("model.gamma", 1e30, ("model.gamma",)),
    ("model.beta", 0, ("model.beta", "[1, 1e+06]")),
    ("model.beta", 1e300, ("model.beta",)),
    ("model.rounds", 10**30, ("model.rounds", "<= 10000")),
    ("model.n_initial", 0, ("model.n_initial", ">= 1")),
    ("model.max_updates", 10**12, ("model.max_updates",)),
    ("model.grid_spacing", 1e-6, ("model.grid_spacing",)),
    ("sensor.rate", 1e300, ("sensor.rate", "[0.001, 10000]")),
    ("sensor.position_noise", 1e30, ("sensor.position_noise",)),
    ("sensor.dropout", 1.5, ("sensor.dropout",)),
    ("tracker.rate", 1e300, ("tracker.rate",)),
    ("tracker.gate", 1.0, ("tracker.gate",)),
    ("tracker.max_rejections", 10**9, ("tracker.max_rejections",)),
    ("obstacles.0.motion.step", 1e-7, ("motion.step", "[0.0001, 1]")),
    ("obstacles.0.motion.speed_noise", 1e30, ("motion.speed_noise",)),
    ("obstacles.0.position", [1e30, 0.0, 0.0], ("obstacles[0].position", "[-1000, 1000]")),
    ("obstacles.0.size", [1e30, 0.1, 0.2], ("obstacles[0].size",)),
    ("obstacles.1.motion.points", [[1e300, 0.6, 0.0], [1.0, 0.6, 0.0]], ("motion.points",)),
    ("obstacles.1.radius", 1e30, ("obstacles[1].radius",)),
    ("seed", 10**30, ("seed",)),
]


@pytest.mark.parametrize("field,value,fragments", BAD_SETTINGS, ids=[f"{f}={v!r}"[:40] for f, v, _ in BAD_SETTINGS])
def test_settings_outside_physical_bounds(tmp_path, field, value, fragments):
    data = _base_scene()
    _set(data, field, value)
    _expect_scene_error(_scene_file(tmp_path, data), *fragments)


def test_linear_velocity_bound(tmp_path):
    data = _base_scene()
    data["obstacles"][0]["motion"] = {"type": "linear", "velocity": [1e300, 0.0, 0.0]}
    _expect_scene_error(_scene_file(tmp_path, data), "motion.velocity", "[-100, 100]")


LAUGHS = "".join([
    "a: &a [x, x, x, x, x, x, x, x, x]\n",
    "b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n",
    "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\n",
    "d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]\n",
    "e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d]\n",
    "f: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e]\n",
    "g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f]\n",
    "h: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g]\n",
    "name: [*h, *h, *h, *h, *h, *h, *h, *h, *h]\n",
])


@pytest.mark.parametrize("content,fragment", [
    (LAUGHS, "aliases"),
    ("a: " + "[" * 5000 + "]" * 5000, "nested"),
    ("a: &x [1, *x]\n", "alias"),
    (b"\xff\xfe\x00\x01binary\x00", "UTF-8"),
    ("name: x\n".encode("utf-16"), "UTF-8"),
    (b"name: caf\xe9\n", "UTF-8"),
    ("name: a\x00b\n", "NUL"),
    ("name: a\nname: b\n", "duplicate key 'name'"),
    ("robot: {urdf: planar_2dof.urdf, urdf: other.urdf}\n", "duplicate key 'urdf'"),
    ("{[1]: 2}\n", "mapping key"),
    ("x" * (2 << 20), "bytes"),
])
def test_malformed_files_fail_fast(tmp_path, content, fragment):
    _expect_scene_error(_scene_file(tmp_path, text=content), fragment)


@pytest.mark.parametrize("field,value,fragment", [
    ("obstacles.0.shape", ["box"], "obstacles[0].shape"),
    ("obstacles.0.shape", {"box": 1}, "obstacles[0].shape"),
    ("model.kernel", ["rbf"], "model.kernel"),
    ("model.features", {"a": 1}, "model.features"),
    ("obstacles.0.motion.type", ["setpoint"], "motion.type"),
    ("robot", {"name": ["panda"]}, "robot.name"),
    ("robot", {"urdf": ["planar_2dof.urdf"]}, "robot.urdf"),
    ("name", ["x"], "name"),
    ("name", 12, "name"),
    ("obstacles.0.name", 3, "obstacles[0].name"),
    ("obstacles.0.position", [True, 0.0, 0.0], "obstacles[0].position"),
    ("obstacles.0.position", ["0.5", 0.0, 0.0], "obstacles[0].position"),
    ("obstacles.0.size", [[0.2, 0.1, 0.2]], "obstacles[0].size"),
    ("obstacles.0.motion.speed", "0.25", "motion.speed"),
    ("obstacles.0.motion.speed", True, "motion.speed"),
    ("problem.start", [True, 0.0], "problem.start"),
    ("problem.goal", ["1.0", "1.0"], "problem.goal"),
    ("model.gamma", "10", "model.gamma"),
    ("model.gamma", True, "model.gamma"),
])
def test_wrong_types(tmp_path, field, value, fragment):
    data = _base_scene()
    _set(data, field, value)
    _expect_scene_error(_scene_file(tmp_path, data), fragment)


def test_urdf_that_is_not_a_urdf(tmp_path):
    data = _base_scene()
    (tmp_path / "junk.urdf").write_text("this is not xml\n")
    data["robot"] = {"urdf": "junk.urdf"}
    _expect_scene_error(_scene_file(tmp_path, data), "robot.urdf")
    (tmp_path / "other.urdf").write_text("<robot name='r'><link name='a'/><joint/></robot>")
    data["robot"] = {"urdf": "other.urdf"}
    _expect_scene_error(_scene_file(tmp_path, data), "urdf")


def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys):
    from fastron_ompl.cli.main import main

    p = _scene_file(tmp_path, text=LAUGHS)
    assert main(["train", str(p)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and str(p) in err
    p = _scene_file(tmp_path, text=b"\xff\xfe binary", name="b.yaml")
    assert main(["plan", str(p)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_bad_model_file_is_one_line(tmp_path, capsys):
    from fastron_ompl.cli.main import main
    from fastron_ompl.world.scene import scenes_dir

    mf = tmp_path / "m.npz"
    mf.write_bytes(b"PK\x03\x04 not really a zip")
    assert main(["plan", str(scenes_dir() / "planar_2dof.yaml"), "--model-file", str(mf), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and str(mf) in err and len(err.strip().splitlines()) == 1


def test_cli_bug_shows_traceback_and_asks_for_a_report(capsys, monkeypatch):
    import fastron_ompl.cli.train as train_cli
    from fastron_ompl.cli.main import main
    from fastron_ompl.world.scene import scenes_dir

    def boom(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(train_cli, "run", boom)
    assert main(["train", str(scenes_dir() / "planar_2dof.yaml")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError" in err and "please report" in err
