"""Path-level risk (fastron_ompl.path_risk): the bounds against a path-level Monte-Carlo reference,
the chance constraint of plan(..., path_risk=...), the risk-aware objective inside OMPL, the
replanning loop's path rule, bad input."""
import numpy as np
import pytest
from ompl import util as ou

from fastron_ompl.errors import InputError
from fastron_ompl.ompl_adapters import dense_path
from fastron_ompl.path_risk import (
    RiskAwareObjective,
    chain_bound,
    confidence_limits,
    path_monte_carlo,
    path_risk_bound,
    union_bound,
)
from fastron_ompl.planners.setup import make_setup, max_extent, path_length, plan, seed_ompl, solve_setup
from fastron_ompl.probabilistic.distance_field import EXCEEDS_SLACK, Instance, TrackedDistanceModel
from fastron_ompl.world.scene import load_scene, scenes_dir

COV = np.diag([0.03 ** 2, 0.03 ** 2, 0.01 ** 2, 0.05 ** 2])


@pytest.fixture(scope="module")
def planar():
    ou.setLogLevel(ou.LOG_WARN)
    scene = load_scene(scenes_dir() / "planar_2dof_moving.yaml")
    robot = scene.build_robot()
    field = TrackedDistanceModel(robot, scene.obstacles)
    poses = scene.obstacle_poses(7.0)                    # the box has crossed: start -> goal is open
    ins = [Instance(k, poses[k], COV) for k in field.moving]
    pm = field.at(ins)
    pm.collision_probability(np.vstack([scene.start, scene.goal]))   # compile before a planner's clock runs
    return scene, robot, field, ins, pm


def test_bounds_by_hand():
    P = np.array([[0.1, 0.3, 0.2, 0.4, 0.0]])
    assert union_bound(P) == pytest.approx(1.0)
    assert chain_bound(P) == pytest.approx(0.1 + 0.2 + 0.2)          # first + every rise
    W = np.array([[0, 0, 1, 1, 1]])                                   # a new window counts in full
    assert chain_bound(P, W) == pytest.approx(0.1 + 0.2 + 0.2 + 0.2)
    two = np.array([[0.2, 0.2], [0.0, 0.5]])                          # independent obstacles
    assert chain_bound(two) == pytest.approx(1 - 0.8 * 0.5)


def test_bivariate_normal_against_scipy():
    from scipy.stats import multivariate_normal, norm

    from fastron_ompl.probabilistic.distance_field import bvn_upper

    rng = np.random.default_rng(0)
    for _ in range(200):
        h, k = rng.uniform(-4, 4, 2)
        r = rng.choice([rng.uniform(-0.99, 0.99), 1 - 10 ** rng.uniform(-6, -1)])
        ref = multivariate_normal([0, 0], [[1, r], [r, 1]]).cdf([-h, -k])      # P(X > h, Y > k)
        assert bvn_upper(h, k, r) == pytest.approx(ref, abs=1e-6)
    assert bvn_upper(0.3, 0.5, 1.0) == pytest.approx(norm.sf(0.5))        # nested: the smaller event


def test_state_probability_is_a_union_over_the_balls(planar):
    """Eq. (ii): per state the chain over the balls, an upper bound on the Monte-Carlo rate of any
    ball colliding (its one-sided 99.9 % lower limit stays below), never below the largest ball."""
    scene, robot, field, ins, pm = planar
    rng = np.random.default_rng(7)
    Q = robot.sample_uniform(3000, rng)
    p = pm.collision_probability(Q)
    largest = pm._run(Q, None, np.inf, union=False)
    assert np.all(p >= largest - 1e-12) and np.any(p > largest + 0.01)
    near = np.flatnonzero((p > 0.02) & (p < 0.9))[:30]
    assert len(near) >= 20
    for j in near:
        k, n = path_monte_carlo(field, ins, Q[j:j + 1], None, 800, rng)
        assert p[j] >= confidence_limits(k, n, 0.999)[0], (p[j], largest[j], k, n)
    for p_max in (0.02, 0.1, 0.5):                          # the validity decision: the full answer's
        e, how = pm.exceeds_steps(Q, p_max)                  # (above only in the slack band below p_max)
        assert not np.any(~e & (p > p_max)) and not np.any(e & (p <= p_max - EXCEEDS_SLACK))
        assert np.any(how == 3)                              # some decided by the chain's terms


def test_bounds_are_above_the_path_monte_carlo(planar):
    """On seeded random short paths near the box (time-indexed instances), the union and chain
    bounds are never significantly below the path-level Monte-Carlo rate (its one-sided 99.9 % lower
    limit stays below them), and the chain bound is the tighter one."""
    scene, robot, field, _, _ = planar
    rng = np.random.default_rng(5)
    poses = [scene.obstacle_poses(7.0 + 0.2 * j) for j in range(4)]
    ins = [Instance(k, poses[j][k], COV * (1 + j), -np.inf if j == 0 else 7.0 + 0.2 * j - 0.1,
                    np.inf if j == 3 else 7.0 + 0.2 * j + 0.1) for j in range(4) for k in field.moving]
    pm = field.at(ins, 7.0)
    step = 0.005 * max_extent(robot)
    checked, tighter = 0, 0
    while checked < 25:
        qa = robot.sample_uniform(1, rng)[0]
        qb = np.clip(qa + rng.normal(0.0, 0.3, robot.nq), robot.lower, robot.upper)
        D = dense_path(np.vstack([qa, qb]), step)
        times = 7.0 + np.linspace(0.0, 0.6, len(D))
        r = path_risk_bound(pm, D, times)
        if not (0.02 < r.max_state < 0.8):
            continue
        checked += 1
        k, n = path_monte_carlo(field, ins, D, times, 600, rng)
        lo, _ = confidence_limits(k, n, 0.999)
        assert r.chain >= lo and r.union >= lo, (r, k, n)
        assert r.bound <= r.union + 1e-12 and r.max_state <= r.bound + 1e-12
        tighter += r.chain < r.union - 1e-9
    assert tighter >= 10                      # the chain bound pays off on most of them


def test_a_path_under_path_risk_satisfies_it(planar):
    scene, robot, field, _, pm = planar
    step = 0.01 * max_extent(robot)
    free = plan(robot, pm, scene.start, scene.goal, planner="RRTConnect", p_max=0.4, time_limit=2.0, seed=0)
    assert free.solved
    loose = path_risk_bound(pm, free.path, step=step).bound
    for delta in (0.2, 0.02):
        res = plan(robot, pm, scene.start, scene.goal, planner="RRTConnect", p_max=0.4, time_limit=3.0, seed=0,
                   path_risk=delta)
        if res.solved:
            assert res.risk.bound <= delta
            assert path_risk_bound(pm, res.path, step=step).bound <= delta       # recomputed independently
            assert res.risk_p_max <= delta
        else:
            assert "no path with risk bound" in res.status and len(res.path) == 0
    assert loose > 0.02 or res.solved          # the budget is not vacuous on this problem
    tiny = plan(robot, pm, scene.start, scene.goal, planner="RRTConnect", p_max=0.4, time_limit=1.0, seed=0,
                path_risk=1e-12, risk_rounds=2)
    assert tiny.solved or "no path with risk bound <= 1e-12" in tiny.status


class _TwoBoxes:
    """The planar box at two places, independent (a model without per-obstacle parts: one group)."""

    def __init__(self, a, b):
        self.a, self.b = a, b

    def collision_probability(self, Q):
        return 1.0 - (1.0 - self.a.collision_probability(Q)) * (1.0 - self.b.collision_probability(Q))


def test_the_risk_allocation_tightens_and_never_returns_a_path_above_the_budget(planar):
    """Round 1 plans at the per-state threshold Delta; a path passing both boxes can carry a bound
    above Delta, and the next round plans at a strictly lower threshold (RRTConnect's first
    solution, no simplification: a seed is a run)."""
    scene, robot, field, _, pm = planar
    far = field.at([Instance(k, scene.obstacle_poses(9.0)[k], COV) for k in field.moving])
    model = _TwoBoxes(pm, far)
    step = 0.01 * max_extent(robot)
    rounds = []
    for seed in range(4):
        res = plan(robot, model, scene.start, scene.goal, planner="RRTConnect", p_max=0.4, time_limit=2.0,
                   seed=seed, path_risk=0.2, simplify=False)
        ps = [p for p, _ in res.risk_rounds]
        assert ps[0] == 0.2 and all(b < a for a, b in zip(ps, ps[1:]))
        assert all(b is None or b > 0.2 for _, b in res.risk_rounds[:-1])     # only a failed round goes on
        if res.solved:
            assert path_risk_bound(model, res.path, step=step).bound <= 0.2
        else:
            assert res.status.startswith("no path with risk bound <= 0.2")
        rounds.append(len(ps))
    assert max(rounds) >= 2


def _solve_with_weight(robot, pm, scene, planner, weight, seed=0, time_limit=1.0):
    seed_ompl(seed)
    ss, _, _ = make_setup(robot, pm, scene.start, scene.goal, p_max=0.4, planner=planner, risk_weight=weight)
    _, exact, _, _ = solve_setup(ss, time_limit, simplify=False, cpu_time=True)   # a busy machine: CPU time
    obj = ss.getProblemDefinition().getOptimizationObjective()
    assert isinstance(obj, RiskAwareObjective)
    path = ss.getSolutionPath()
    Q = np.array([[path.getState(k)[i] for i in range(robot.nq)] for k in range(path.getStateCount())])
    cost = path.cost(obj).value()                  # summed by OMPL (C++) through the Python motionCost
    return exact, Q, cost, obj


@pytest.mark.parametrize("planner", ["RRTstar", "BITstar"])
def test_objective_costs_are_positive_additive_and_reach_ompl(planar, planner):
    scene, robot, field, _, pm = planar
    exact, Q, cost, obj = _solve_with_weight(robot, pm, scene, planner, 50.0)
    assert exact and obj.n_calls > 10
    risks = [obj.motion_risk(a, b) for a, b in zip(Q[:-1], Q[1:])]
    assert cost == pytest.approx(path_length(Q) + 50.0 * sum(risks), rel=1e-9)   # additive over motions
    assert np.all(np.linalg.norm(np.diff(Q, axis=0), axis=1) > 0) and min(risks) >= 0   # costs > 0
    exact0, Q0, cost0, _ = _solve_with_weight(robot, pm, scene, planner, 0.0)
    assert exact0 and cost0 == pytest.approx(path_length(Q0), rel=1e-9)        # lambda = 0: plain length
    assert max(risks) > 0 and cost > path_length(Q)         # lambda changes the cost OMPL optimises
    assert obj.hasCostToGoHeuristic()                       # the informed planners' heuristic reaches OMPL
    k = int(np.argmax(risks))                               # the riskiest motion, split and reversed
    a, b = Q[k], Q[k + 1]
    assert obj.motion_risk(b, a) == pytest.approx(risks[k], rel=1e-12)
    m = a + 0.37 * (b - a)
    assert obj.motion_risk(a, m) + obj.motion_risk(m, b) == pytest.approx(risks[k], rel=0.1)


def test_prm_with_a_python_objective_is_refused(planar):
    scene, robot, _, _, pm = planar
    with pytest.raises(InputError, match="risk_weight.*PRMstar"):
        plan(robot, pm, scene.start, scene.goal, planner="PRMstar", risk_weight=1.0, time_limit=0.5)


def test_loop_path_rule_settings():
    from fastron_ompl.planners.replanning import LoopSettings

    s = LoopSettings(risk_rule="path", path_risk=0.02)
    assert s.risk_rule == "path" and s.path_risk == 0.02
    with pytest.raises(InputError, match="risk_rule"):
        LoopSettings(risk_rule="segment")
    with pytest.raises(InputError, match="path_risk"):
        LoopSettings(path_risk=0.0)


@pytest.mark.slow
def test_loop_path_rule_checks_the_bound():
    """The loop's remaining-path check under risk_rule='path' is the path bound of the field model,
    at least the largest state's probability, and the cycle's decision uses it."""
    from fastron_ompl.planners.replanning import LoopSettings, ReplanningLoop

    scene = load_scene(scenes_dir() / "planar_2dof_moving.yaml")
    robot = scene.build_robot()
    loops = {rule: ReplanningLoop(scene, robot, LoopSettings(variant="workspace", risk_rule=rule, path_risk=0.05,
                                                             p_max=0.05, plan_time=0.3), seed=0).initialise(0.0)
             for rule in ("state", "path")}
    Q = np.vstack([scene.start, scene.goal])
    _, model = loops["path"].handle.view(0.0)
    r_path, D, p = loops["path"].path_risk(model, Q, 0.0)
    r_state, _, _ = loops["state"].path_risk(model, Q, 0.0)
    assert r_state == pytest.approx(p.max()) and r_path >= r_state - 1e-12
    assert r_path == pytest.approx(path_risk_bound(model, D).bound)
    assert loops["path"].risk_limit == 0.05


def test_bad_input(planar):
    scene, robot, field, ins, pm = planar
    with pytest.raises(InputError, match="path_risk"):
        plan(robot, pm, scene.start, scene.goal, path_risk=1.5)
    with pytest.raises(InputError, match="times"):
        path_risk_bound(pm, np.zeros((3, robot.nq)), [0.0, np.nan, 1.0])
    with pytest.raises(InputError, match="Q"):
        path_risk_bound(pm, np.zeros((0, robot.nq)))
    with pytest.raises(InputError, match="rng"):
        path_monte_carlo(field, ins, np.zeros((2, robot.nq)), None, 10, rng=0)
    with pytest.raises(InputError, match="k, n"):
        confidence_limits(5, 3)
    with pytest.raises(InputError, match="risk_weight"):
        make_setup(robot, pm, scene.start, scene.goal, planner="RRTstar", risk_weight=-1.0)


def test_plan_with_a_risk_weight_optimises_the_objective_and_keeps_the_path_valid(planar):
    """With ``risk_weight`` plan's simplification is RiskAwareObjective.optimise: OMPL's cost-aware
    perturbations and partial shortcuts, so the returned path's cost (length + weight x risk) is at
    most the raw path's, its ends stay, and every state the validator checks stays under p_max.
    RRTConnect ignores the objective while solving: a seed gives the same raw path both times."""
    scene, robot, _, _, pm = planar                     # the box has just crossed: a raw path grazes it
    weight, p_max = 20.0, 0.3
    runs = {simp: plan(robot, pm, scene.start, scene.goal, planner="RRTConnect", p_max=p_max, time_limit=2.0,
                       seed=3, risk_weight=weight, simplify=simp, simplify_limit=0.3, cpu_time=True)
            for simp in (False, True)}
    assert all(r.solved for r in runs.values()) and runs[True].simplify_time > 0
    step = 0.01 * max_extent(robot)

    ss, _, _ = make_setup(robot, pm, scene.start, scene.goal, p_max=p_max, risk_weight=weight)
    obj = ss.getProblemDefinition().getOptimizationObjective()

    def cost(Q):
        return path_length(Q) + weight * sum(obj.motion_risk(a, b) for a, b in zip(Q[:-1], Q[1:]))

    raw, opt = runs[False].path, runs[True].path
    assert path_risk_bound(pm, raw, step=step).bound > 0.01          # precondition: the raw path carries risk
    assert cost(opt) <= cost(raw) + 1e-9
    assert np.allclose(opt[0], raw[0]) and np.allclose(opt[-1], raw[-1])
    assert pm.collision_probability(dense_path(opt, step)).max() <= p_max


@pytest.mark.parametrize("planner", ["RRTConnect", "AORRTC", "BITstar"])
def test_a_solved_path_passes_the_motion_validator(planar, planner):
    """plan checks the returned path with the adapters after solving and after simplifying (ompl
    2.0.1's AORRTC smooths internally and can return motions the validator rejects): every state the
    validator checks on a solved path is under p_max."""
    scene, robot, _, _, pm = planar
    step = 0.01 * max_extent(robot)
    for seed in range(3):
        res = plan(robot, pm, scene.start, scene.goal, planner=planner, p_max=0.2, time_limit=0.5, seed=seed,
                   cpu_time=True)
        if res.solved:
            assert pm.collision_probability(dense_path(res.path, step)).max() <= 0.2
        else:
            assert "Exact" not in res.status or "fails the motion validator" in res.status
