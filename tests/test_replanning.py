"""Replanning loop: atomic model swap under concurrent queries, failing cycles, stale-model rule,
bounded queue, clean start/stop, space-time validity. Real Fastron models, coal, OMPL."""
import threading
import time

import numpy as np
import pytest

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.models.fastron import Fastron
from fastron_ompl.models.features import JointFeatures
from fastron_ompl.ompl_adapters import GroundTruthModel
from fastron_ompl.planners.replanning import (
    STAGES,
    AllUnsafe,
    LoopSettings,
    ModelHandle,
    Outcome,
    Replan,
    ReplanningLoop,
    RobotState,
    Trigger,
    freeze,
)
from fastron_ompl.planners.spacetime import HorizonModel, path_times
from fastron_ompl.tracking.worlds import TruthWorld
from fastron_ompl.world.scene import load_scene, scenes_dir


@pytest.fixture(scope="module")
def crossing():
    scene = load_scene(scenes_dir() / "planar_2dof_crossing.yaml")
    return scene, scene.build_robot()


def _models(scene, robot, n=4):
    """n real Fastron models trained against the box at n different times (different answers)."""
    rng = np.random.default_rng(0)
    Q = robot.sample_uniform(600, rng)
    out = []
    for k in range(n):
        gt = GroundTruthChecker.from_scene(scene, robot, t=1.5 * k)
        out.append(Fastron(gamma=10.0, features=JointFeatures(robot)).fit(Q, gt.labels(Q)))
    return out


def test_atomic_swap_10000_swaps_no_torn_read(crossing):
    scene, robot = crossing
    models = _models(scene, robot)
    Q = robot.sample_uniform(256, np.random.default_rng(1))
    answers = [m.collision_probability(Q) for m in models]
    assert len({a.tobytes() for a in answers}) == len(answers)          # the models disagree somewhere
    # a snapshot is a horizon of two models: a torn read would pair rows of different versions
    pair = lambda v: (v % 4, (v + 1) % 4)                               # noqa: E731
    handle = ModelHandle(clock=lambda: 0.0)
    handle.publish(HorizonModel([0.0, 1.0], [models[0], models[1]]), 0.0)
    n_swaps = 10_000
    done = threading.Event()
    bad, reads = [], [0]

    def reader():
        while not done.is_set():
            snap = handle.snapshot()
            P = snap.model.all_probabilities(Q)
            a, b = pair(snap.version)
            if not (np.array_equal(P[0], answers[a]) and np.array_equal(P[1], answers[b])):
                bad.append(snap.version)
            v, p = handle.query(Q)                                      # the protocol path: max over the pair
            a, b = pair(v)
            if not np.array_equal(p, np.maximum(answers[a], answers[b])):
                bad.append(v)
            reads[0] += 1

    threads = [threading.Thread(target=reader) for _ in range(3)]
    for th in threads:
        th.start()
    for v in range(1, n_swaps + 1):
        a, b = pair(v)
        snap = handle.publish(HorizonModel([float(v), v + 1.0], [models[a], models[b]]), float(v))
        assert snap.version == v
    done.set()
    for th in threads:
        th.join()
    assert handle.n_published == n_swaps + 1
    assert reads[0] > 0 and bad == []


def test_published_model_is_not_touched_by_later_updates(crossing):
    scene, robot = crossing
    loop = ReplanningLoop(scene, robot, LoopSettings(model="fastron", replan_period=0), seed=3,
                          world=TruthWorld.from_scene(scene)).initialise(1.0)
    Q = robot.sample_uniform(500, np.random.default_rng(2))
    first = loop.handle.snapshot()
    p0 = first.model.collision_probability(Q).copy()
    for k in range(1, 6):
        loop.tick(1.0 + 0.1 * k)
    assert loop.handle.snapshot().version == 5
    assert np.array_equal(first.model.collision_probability(Q), p0)      # the old snapshot is intact
    assert not np.array_equal(loop.handle.snapshot().model.collision_probability(Q), p0)  # the model moved on
    # freeze shares the robot but not the model's arrays
    f = freeze(loop.model, robot)
    assert f.features.robot is robot and f.alpha_ is not loop.model.alpha_


class FailingWorld(TruthWorld):
    """The true world, except that fusing observations raises at the chosen calls."""

    def __init__(self, scene, fail_at):
        super().__init__(scene.obstacles)
        self.fail_at, self.calls = set(fail_at), 0

    def advance(self, t):
        self.calls += 1
        if self.calls in self.fail_at:
            raise RuntimeError(f"sensor dropout at call {self.calls}")


def test_failing_cycle_is_logged_and_survived(crossing, caplog):
    scene, robot = crossing
    world = FailingWorld(scene, fail_at={3})                 # call 1: initialise; call 3: the second cycle
    loop = ReplanningLoop(scene, robot, LoopSettings(model="fastron", replan_period=0), seed=0,
                          world=world).initialise(1.0)
    recs = [loop.tick(1.0 + 0.1 * k, RobotState(1.0, scene.start, scene.start[None, :])) for k in range(1, 5)]
    assert [r.ok for r in recs] == [True, False, True, True]
    assert "sensor dropout" in recs[1].error and "sensor dropout" in caplog.text
    assert [r.version for r in recs] == [1, -1, 2, 3]         # the loop kept publishing after the failure
    assert loop.n_failures == 1


def test_stale_model_rule_everything_unsafe(crossing):
    scene, robot = crossing
    now = [0.0]
    handle = ModelHandle(clock=lambda: now[0], stale_after=0.3)
    handle.publish(GroundTruthModel(GroundTruthChecker.from_scene(scene, robot)), t=0.0)
    q = np.array([scene.start])
    v, p = handle.query(q)
    assert v == 0 and p[0] == 0.0
    now[0] = 0.31
    v, p = handle.query(q)
    assert v == -1 and p[0] == 1.0 and isinstance(handle.view()[1], AllUnsafe)
    # in the loop: every cycle fails -> after the limit the plan's risk is 1, no plan is possible, hold
    world = FailingWorld(scene, fail_at=range(2, 100))
    loop = ReplanningLoop(scene, robot, LoopSettings(model="fastron", replan_period=0, stale_after=0.25), seed=0,
                          world=world).initialise(1.0)
    assert not loop.plan().hold
    state = RobotState(1.0, scene.start, loop.plan().path)
    recs = [loop.tick(1.0 + 0.1 * k, state) for k in range(1, 5)]
    assert [r.stale for r in recs] == [False, False, True, True]
    assert recs[2].risk == 1.0 and recs[2].replanned == Replan(Trigger.RISK, Outcome.HELD)
    assert loop.plan().hold


def test_bounded_queue_and_clean_start_stop(crossing):
    scene, robot = crossing
    now = [1.0]
    loop = ReplanningLoop(scene, robot, LoopSettings(model="fastron", queue_size=4, replan_period=0), seed=0,
                          world=FailingWorld(scene, fail_at={4}), clock=lambda: now[0]).initialise(1.0)
    with pytest.raises(InputError, match="already started"):
        loop.start().start()
    try:
        for _ in range(100):
            loop.submit(RobotState(1.0, scene.start, scene.start[None, :]))
        assert loop.n_dropped >= 96 - 4                       # bounded: the oldest states were dropped
        for k in range(1, 6):                                 # advance the clock: one cycle per period
            now[0] = 1.0 + 0.1 * k
            deadline = time.monotonic() + 60
            while len(loop.records) < k and time.monotonic() < deadline:
                time.sleep(0.01)
        assert loop.running
    finally:
        loop.stop()
    assert not loop.running
    recs = list(loop.records)
    assert len(recs) >= 5 and loop.n_failures >= 1
    assert any(not r.ok for r in recs) and recs[-1].ok         # a failure, then the loop went on
    assert loop.latest_state is not None


def test_space_time_validity_judges_the_time_the_robot_is_there(crossing):
    scene, robot = crossing
    times = [1.0, 2.0, 3.0]
    models = [GroundTruthModel(GroundTruthChecker.from_scene(scene, robot, t=t)) for t in times]
    hz = HorizonModel(times, models)
    Q = robot.sample_uniform(3000, np.random.default_rng(5))
    P = hz.all_probabilities(Q)
    k = np.flatnonzero((P[0] == 0) & (P[2] == 1) & (P[1] == 0))[0]    # free at 1 s and 2 s, hit at 3 s
    q = Q[k:k + 1]
    assert hz.collision_probability(q)[0] == 1.0                     # conservative default: max over horizon
    assert hz.probability_at(q, [1.0])[0] == 0.0
    assert hz.probability_at(q, [2.0])[0] == 0.0
    assert hz.probability_at(q, [2.5])[0] == 1.0                     # between steps: the larger of the two
    assert hz.probability_at(q, [9.0])[0] == 1.0                     # beyond the horizon: the max
    with pytest.raises(InputError, match="times"):
        hz.probability_at(q, [1.0, 2.0])
    with pytest.raises(InputError, match="horizon.times"):
        HorizonModel([2.0, 1.0], models[:2])


def test_predicted_horizon_moves_with_the_obstacle(crossing):
    scene, robot = crossing
    loop = ReplanningLoop(scene, robot, LoopSettings(model="probabilistic", horizon=1.0, horizon_steps=4),
                          seed=0, world=TruthWorld.from_scene(scene)).initialise(1.0)
    loop.tick(1.1)
    hz = loop.handle.snapshot().model
    assert len(hz.models) == 5 and np.allclose(hz.times, [1.2, 1.45, 1.7, 1.95, 2.2])
    # where the truth changes between the model's time and +1 s, the prediction for +1 s is nearer
    # the truth at +1 s than the current model is
    Q = robot.sample_uniform(6000, np.random.default_rng(6))
    y_now = GroundTruthChecker.from_scene(scene, robot, t=1.2).collides(Q)
    y_later = GroundTruthChecker.from_scene(scene, robot, t=2.2).collides(Q)
    changed = y_now != y_later
    assert changed.sum() > 50
    p_now = hz.models[0].collision_probability(Q[changed])
    p_pred = hz.models[-1].collision_probability(Q[changed])
    err_now = np.mean(np.abs(p_now - y_later[changed]))
    err_pred = np.mean(np.abs(p_pred - y_later[changed]))
    assert err_pred < err_now


def test_fixed_weight_prior_flags_less_free_space_and_misses_no_collision(crossing):
    """The evidence prior runs to its floor on these separable labels (a = 0.01); the weights keep a
    prior variance of ~100 and the predicted models flag clearly free configurations at p_max 0.01
    (16 % of those with 5 cm clearance over the horizon; 5.5 % with a = 1). Neither misses a
    collision."""
    from fastron_ompl.geometry.collision import GroundTruthChecker

    scene, robot = crossing
    Q = robot.sample_uniform(3000, np.random.default_rng(6))
    flagged = {}
    for a in (None, 1.0):
        loop = ReplanningLoop(scene, robot, LoopSettings(model="probabilistic", prior_precision=a), seed=0,
                              world=TruthWorld.from_scene(scene)).initialise(1.0)
        for k in range(1, 11):
            loop.tick(1.0 + 0.1 * k)
        hz = loop.handle.snapshot().model
        assert len(hz.models) > 1
        if a is not None:
            assert loop._prior_precision == a
        d = np.min([GroundTruthChecker.from_scene(scene, robot, t=t).distances(Q).distance for t in hz.times], axis=0)
        p = hz.collision_probability(Q)
        flagged[a] = np.mean(p[d > 0.05] > 0.01)
        assert np.mean(p[d <= 0] <= 0.01) <= 0.01
    assert flagged[1.0] < 0.6 * flagged[None]


def test_posterior_warm_start_same_mode_fewer_newton_steps(crossing):
    """Each cycle's weight posterior starts Newton from the last cycle's weights on the support
    points that survived the update; the mode is unique, so a cold fit on the same data lands on
    the same weights and covariance, only in more steps. (The fit size is the scene's
    ``model.posterior_samples`` unless ``LoopSettings.n_fit`` is given.)"""
    import dataclasses

    from fastron_ompl.probabilistic.laplace import ProbabilisticFastron

    scene, robot = crossing
    scene = dataclasses.replace(scene, model=dataclasses.replace(scene.model, posterior_samples=400))
    loop = ReplanningLoop(scene, robot, LoopSettings(model="probabilistic"), seed=0,
                          world=TruthWorld.from_scene(scene)).initialise(1.0)
    seen = []
    fit = ProbabilisticFastron.fit

    def spy(self, Q=None, targets=None, **kw):
        out = fit(self, Q, targets, **kw)
        seen.append((self, Q, targets))
        return out

    ProbabilisticFastron.fit = spy
    try:
        for k in range(1, 6):
            loop.tick(1.0 + 0.1 * k)
    finally:
        ProbabilisticFastron.fit = fit
    assert len(seen) == 5 and all(len(Q) == 400 for _, Q, _ in seen)
    warm_steps = cold_steps = 0
    for pf, Q, y in seen[1:]:
        assert pf.init_weights is not None and np.count_nonzero(pf.init_weights[1:]) > 0.5 * pf.n_support_
        cold = fit(ProbabilisticFastron(pf.model, prior_precision=pf.prior_precision, evidence_iters=0,
                                        max_newton=20), Q, y)
        np.testing.assert_allclose(pf.w_, cold.w_, rtol=1e-4, atol=1e-4 * np.abs(cold.w_).max())
        np.testing.assert_allclose(pf.Sigma_, cold.Sigma_, atol=1e-4 * np.abs(cold.Sigma_).max())
        warm_steps += pf.n_newton_
        cold_steps += cold.n_newton_
    assert warm_steps < cold_steps


def test_evasion_leaves_a_collision_by_a_free_reachable_move(crossing):
    """The robot's state collides (the obstacle came to it): the evasive move is a straight move
    within evade_time at the speed limits, inside the joint limits, ending free by the ground truth;
    from a free state (nothing beats P = 0), or with evade_time 0, there is none."""
    scene, robot = crossing
    t = 2.0
    gt = GroundTruthChecker.from_scene(scene, robot, t=t)
    Q = robot.sample_uniform(4000, np.random.default_rng(3))
    q = Q[gt.collides(Q)][0]
    loop = ReplanningLoop(scene, robot, LoopSettings(evade_time=0.3), seed=0, world=TruthWorld.from_scene(scene))
    E = loop.evasion(GroundTruthModel(gt), q, t, p_here=1.0)
    assert E is not None and E.shape == (2, robot.nq) and np.allclose(E[0], q)
    v = robot.velocity_limit
    assert np.all(np.abs(E[1] - q) <= v * 0.3 + 1e-12)
    assert np.all(E[1] >= robot.lower) and np.all(E[1] <= robot.upper)
    assert not gt.collides(E[1:])[0]
    assert loop.evasion(GroundTruthModel(gt), q, t, p_here=0.0) is None       # nothing beats P = 0
    hold = ReplanningLoop(scene, robot, LoopSettings(evade_time=0.0), seed=0, world=TruthWorld.from_scene(scene))
    assert hold.evasion(GroundTruthModel(gt), q, t, p_here=1.0) is None


def test_evasion_ranks_by_the_largest_ball_and_decides_by_the_union(crossing):
    """With a tracked distance field the evasion ranks its candidates by the cheap lower bound
    (the likeliest ball) but accepts a move only on the full union: the move returned stays at or
    below ``p_here`` along its states and ends below it, judged by ``collision_probability``."""
    from fastron_ompl.probabilistic.distance_field import Instance, TrackedDistanceModel

    scene, robot = crossing
    t = 2.0
    field = TrackedDistanceModel(robot, scene.obstacles)
    cov = np.diag([0.05 ** 2, 0.05 ** 2, 0.01 ** 2, 0.1 ** 2])
    model = field.at([Instance(k, scene.obstacle_poses(t)[k], cov) for k in field.moving])
    Q = robot.sample_uniform(4000, np.random.default_rng(8))
    p = model.collision_probability(Q)
    loop = ReplanningLoop(scene, robot, LoopSettings(evade_time=0.3), seed=0, world=TruthWorld.from_scene(scene))
    found = 0
    for q, p_here in zip(Q[(p > 0.2) & (p < 0.9)][:10], p[(p > 0.2) & (p < 0.9)][:10]):
        E = loop.evasion(model, q, t, p_here=float(p_here))
        if E is None:
            continue
        found += 1
        n = 64
        D = E[0] + np.linspace(0, 1, n + 1)[1:, None] * (E[1] - E[0])
        P = model.collision_probability(D)
        assert P[-1] < p_here and P.max() <= p_here + 0.05      # the refined count is finer than the ranking's
    assert found >= 3


class GreyModel:
    """P = ``p`` on the ground truth's colliding states, 0 elsewhere: a soft model."""

    def __init__(self, gt, p):
        self.gt, self.p = gt, p

    def collision_probability(self, Q):
        return np.where(self.gt.collides(np.atleast_2d(Q)), self.p, 0.0)


def test_escape_evades_first_or_plans_relaxed(crossing):
    """The robot's state is above p_max but below 0.5 (a soft model on a colliding state):
    escape='evade' takes a move out of the risk and plans to the goal only later; escape='plan'
    plans to the goal at once with the threshold relaxed to just above its state, which a soft
    model lets run through colliding states."""
    scene, robot = crossing
    t = 2.0
    gt = GroundTruthChecker.from_scene(scene, robot, t=t)
    Q = robot.sample_uniform(4000, np.random.default_rng(3))
    q = Q[gt.collides(Q)][0]
    paths = {}
    for escape in ("evade", "plan"):
        loop = ReplanningLoop(scene, robot, LoopSettings(p_max=0.05, escape=escape), seed=0,
                              world=TruthWorld.from_scene(scene), clock=lambda: t)
        loop.handle.publish(GreyModel(gt, 0.3), t)
        paths[escape] = (loop.tick_replan(RobotState(t, q, q[None, :]), "risk", dict.fromkeys(STAGES, 0.0)),
                         loop.plan().path, loop.goal)
    out, P, goal = paths["evade"]
    assert out == Replan(Trigger.RISK, Outcome.EVADED) and P.shape == (2, robot.nq) and np.allclose(P[0], q)
    assert not gt.collides(P[1:])[0] and not np.allclose(P[-1], goal)
    out, P, goal = paths["plan"]
    assert out == Replan(Trigger.RISK, Outcome.ADOPTED) and np.allclose(P[0], q) and np.allclose(P[-1], goal)


def test_settings_errors_name_the_field():
    with pytest.raises(InputError, match="p_max"):
        LoopSettings(p_max=1.5)
    with pytest.raises(InputError, match="variant"):
        LoopSettings(variant="magic")
    with pytest.raises(InputError, match="queue_size"):
        LoopSettings(queue_size=0)
    with pytest.raises(InputError, match="prior_precision"):
        LoopSettings(prior_precision=0.0)
    with pytest.raises(InputError, match="evade_time"):
        LoopSettings(evade_time=float("nan"))
    with pytest.raises(InputError, match="evade_candidates"):
        LoopSettings(evade_candidates=0)
    with pytest.raises(InputError, match="escape"):
        LoopSettings(escape="run")
    with pytest.raises(InputError, match="stale_after"):
        ModelHandle(stale_after=-1)


def test_path_times_respect_velocity_limits(crossing):
    _, robot = crossing
    P = np.array([[0.0, 0.0], [1.0, -0.5], [1.0, 1.5]])
    t = path_times(robot, P, speed=0.5)
    assert np.allclose(t, [0.0, 1.0, 3.0])                           # v_max = 2 rad/s, half speed: 1 rad/s


def test_field_variants_publish_tracked_models_and_exact_balls_at_the_tracked_means():
    """The field variants need no training or labels: each cycle publishes the trackers' horizon;
    with model 'exact-balls' every instant is the exact ball checker at the tracked mean poses."""
    from fastron_ompl.geometry.exact_balls import ExactBallChecker
    from fastron_ompl.planners.spacetime import HorizonModel

    scene = load_scene(scenes_dir() / "planar_2dof_crossing.yaml")
    robot = scene.build_robot()
    loop = ReplanningLoop(scene, robot, LoopSettings(variant="exact", model="exact-balls"), seed=0).initialise(1.0)
    assert loop.kind == "exact-balls" and loop.plan() is not None
    rec = loop.tick(1.1, RobotState(1.1, np.array(scene.start), np.array([scene.start, scene.goal])))
    assert rec.ok and rec.version == 1
    hz = loop.handle.snapshot().model
    assert isinstance(hz, HorizonModel) and len(hz.models) == loop.s.horizon_steps + 1
    states = loop.world.states(1.1, hz.times, step=hz.times[1] - hz.times[0])
    Q = robot.sample_uniform(500, np.random.default_rng(0))
    for m, st in zip(hz.models, states):
        ref = ExactBallChecker(robot, scene.obstacles, poses=st.poses, margin=scene.model.label_margin,
                               cover=(loop.field.ball_joints, loop.field.ball_offsets, loop.field.ball_radii))
        assert np.array_equal(m.collision_probability(Q), ref.collision_probability(Q))
    ws = ReplanningLoop(scene, robot, LoopSettings(variant="workspace"), seed=0).initialise(1.0)
    assert ws.kind == "field" and ws.updater is None
    with pytest.raises(InputError, match="exact-balls"):
        ReplanningLoop(scene, robot, LoopSettings(variant="ik", model="exact-balls"), seed=0).initialise(1.0)
