"""World over time and the per-cycle dynamic update S_{t+1} = kernel_perceptron(S_t, exploit(S_t), explore())."""
import numpy as np
import pytest

from fastron_ompl.cli import main as cli
from fastron_ompl.dynamic.updater import CycleSettings, DynamicUpdater, initial_model, make_world, score, support_set
from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.geometry.transforms import inverse
from fastron_ompl.tracking.worlds import CrossingMotion, TrackedWorld, TruthWorld
from fastron_ompl.world.scene import load_scene, scenes_dir

SCENE2 = scenes_dir() / "planar_2dof_moving.yaml"


def _scene(speed, omega=0.0, name=SCENE2, t_mid=1.0):
    scene = load_scene(name)
    for o in scene.obstacles:
        if o.moving:
            o.motion = CrossingMotion(o.pose0, (0.0, speed, 0.0), (0.0, 0.0, omega), t_mid=t_mid)
            o.pose0 = o.motion.pose(0.0)
    return scene


def _run(scene, heuristic, cycles, seed=0, allowance=100, dt=0.1, t0=0.0, world="truth"):
    robot = scene.build_robot()
    checker = GroundTruthChecker.from_scene(scene, robot, t=t0)
    truth = GroundTruthChecker.from_scene(scene, robot, t=t0)
    rng = np.random.default_rng(seed)
    w = make_world(scene, world, rng=np.random.default_rng(seed + 100))
    w.advance(t0)
    model = initial_model(scene.model, robot, checker, rng)
    Qt = robot.sample_uniform(3000, np.random.default_rng(7))
    acc0 = score(model, Qt, truth.labels(Qt))["accuracy"]
    upd = DynamicUpdater(model, robot, checker, w, heuristic, CycleSettings(allowance=allowance), rng)
    accs, reps = [], []
    for c in range(cycles):
        rep = upd.step(t0 + c * dt, dt)
        truth.set_poses(scene.obstacle_poses(rep.t))
        accs.append(score(model, Qt, truth.labels(Qt))["accuracy"])
        reps.append(rep)
    stale = initial_model(scene.model, robot, GroundTruthChecker.from_scene(scene, robot, t=t0),
                          np.random.default_rng(seed))
    return acc0, np.array(accs), score(stale, Qt, truth.labels(Qt))["accuracy"], upd, reps


def test_truth_world_motion_is_the_relative_transform():
    scene = _scene(0.2, omega=0.5)
    w = TruthWorld.from_scene(scene)
    o = scene.obstacles[0]
    mo = w.motion(0.3, 0.1)
    np.testing.assert_allclose(mo.transforms[0], o.pose(0.4) @ inverse(o.pose(0.3)), atol=1e-12)
    # a point fixed on the obstacle at 0.3 is carried to the same body point at 0.4
    p_body = np.array([0.05, -0.02, 0.0])
    p0 = (o.pose(0.3) @ np.append(p_body, 1))[:3]
    dx, cov = mo.displacement(p0[None], [0])
    np.testing.assert_allclose(p0 + dx[0], (o.pose(0.4) @ np.append(p_body, 1))[:3], atol=1e-12)
    assert cov is None
    assert w.next_state(0.3, 0.1).t == pytest.approx(0.4)
    with pytest.raises(InputError, match="dt"):
        w.motion(0.0, 0.0)
    with pytest.raises(InputError, match="obstacles"):
        mo.displacement(p0[None], [3])


def test_crossing_motion_passes_its_centre_at_t_mid():
    scene = load_scene(SCENE2)
    c = scene.obstacles[0].pose0
    m = CrossingMotion(c, (0.0, 0.3, 0.0), (0.0, 0.0, 1.0), t_mid=2.0)
    np.testing.assert_allclose(m.pose(2.0), c, atol=1e-12)
    np.testing.assert_allclose(m.pose(3.0)[:3, 3], c[:3, 3] + [0.0, 0.3, 0.0], atol=1e-12)


def test_cycle_update_keeps_accuracy_on_a_slowly_moving_obstacle():
    """2 mm per cycle: after every one of 10 cycles the updated model stays above the 98 % the
    issue asks of the planar arms (97 %) with margin, and does not drift down. (The first update
    costs ~0.5-1 % against the 3000-label initial model: from then on it is trained on the support
    set plus 100 labels a cycle.)"""
    acc0, accs, _, upd, reps = _run(_scene(0.02, omega=0.1), "ik", 10)
    assert acc0 > 0.98
    assert np.all(accs >= 0.98), (acc0, accs)
    assert accs[-3:].mean() >= accs[:3].mean() - 0.005, accs
    for r in reps:           # equal budget bookkeeping: exploitation + exploration = allowance
        assert r.n_exploit + r.n_explore == 100
        assert r.n_relabel + r.n_kept == r.n_support == r.n_targets
    assert upd.shifted_support_.shape == upd.support_.shape
    assert upd.shift_covariance_ is None          # truth-driven: dx is exact


def test_cycle_update_beats_a_stale_model_on_a_fast_obstacle():
    """3 cm per cycle, 12 cycles: the obstacle has moved 36 cm; the updated model tracks it, the
    model trained at t0 does not."""
    acc0, accs, stale, *_ = _run(_scene(0.3), "ik", 12, t0=0.4)
    assert accs[-1] > stale + 0.02, (accs[-1], stale)
    assert accs[-1] > 0.95


def test_same_seed_same_run():
    a = _run(_scene(0.2), "gaussian", 3, seed=3)[1]
    b = _run(_scene(0.2), "gaussian", 3, seed=3)[1]
    np.testing.assert_array_equal(a, b)


def test_per_link_model_cycle():
    scene = _scene(0.1, name=scenes_dir() / "planar_4dof_moving.yaml")
    robot = scene.build_robot()
    checker = GroundTruthChecker.from_scene(scene, robot)
    rng = np.random.default_rng(0)
    model = initial_model(scene.model, robot, checker, rng)
    S, allowed, parts = support_set(model)
    assert allowed is not None and allowed.shape == (len(S), len(robot.primitives))
    upd = DynamicUpdater(model, robot, checker, TruthWorld.from_scene(scene), "ik",
                         CycleSettings(allowance=200, shift="sampled"), rng)
    rep = upd.step(0.0, 0.1)
    assert rep.n_exploit + rep.n_explore == 200
    assert rep.n_targets == len(upd.shift_index_) < rep.n_support
    assert rep.n_relabel <= rep.n_support
    assert set(rep.seconds) == {"targets", "jacobians", "sampling", "labelling", "update"}


def test_tracker_driven_cycle_carries_cov_dtheta():
    scene = _scene(0.2, t_mid=2.0)
    robot = scene.build_robot()
    w = TrackedWorld(scene, np.random.default_rng(5))
    w.advance(1.5)
    truth = TruthWorld.from_scene(scene)
    est, tru = w.state(1.5), truth.state(1.5)
    assert np.linalg.norm(est.poses[0][:3, 3] - tru.poses[0][:3, 3]) < 0.03
    mo, mt = w.motion(1.5, 0.1), truth.motion(1.5, 0.1)
    p = tru.poses[0][:3, 3][None] + [[0.1, 0.0, 0.0]]
    dx, cov = mo.displacement(p, [0])
    dxt, _ = mt.displacement(p, [0])
    assert np.linalg.norm(dx - dxt) < 0.01                 # 2 cm true step, predicted within 1 cm
    assert cov.shape == (1, 3, 3) and np.all(np.linalg.eigvalsh(cov[0]) > -1e-12) and np.trace(cov[0]) > 0
    checker = GroundTruthChecker.from_scene(scene, robot, t=1.5)
    rng = np.random.default_rng(0)
    model = initial_model(scene.model, robot, checker, rng)
    upd = DynamicUpdater(model, robot, checker, w, "ik", CycleSettings(allowance=100), rng)
    upd.step(1.5, 0.1)
    M = len(upd.shift_index_)
    assert upd.shift_covariance_.shape == (M, robot.nq, robot.nq)
    assert np.all(np.linalg.eigvalsh(upd.shift_covariance_) > -1e-12)
    assert np.any(np.trace(upd.shift_covariance_, axis1=1, axis2=2) > 0)


def test_bad_settings_name_the_field():
    for kw, field in [(dict(allowance=-1), "allowance"), (dict(per_point=0), "per_point"),
                      (dict(sigma=np.nan), "sigma"), (dict(exploration=1.5), "exploration"),
                      (dict(shift="some"), "shift"), (dict(damping=0.0), "damping")]:
        with pytest.raises(InputError, match=field):
            CycleSettings(**kw)
    with pytest.raises(InputError, match="world"):
        make_world(load_scene(SCENE2), "oracle")


def test_cli_dynamic(capsys):
    assert cli.main(["dynamic", str(SCENE2), "--cycles", "2", "--test", "300", "--heuristic", "gaussian"]) == 0
    out = capsys.readouterr().out
    assert "mean accuracy" in out and "heuristic gaussian" in out
    assert cli.main(["dynamic", str(SCENE2), "--cycles", "2", "--test", "300", "--memory-cycles", "2",
                     "--memory-relabel", "--relabel-all"]) == 0
    assert cli.main(["dynamic", str(SCENE2), "--cycles", "1", "--memory-cycles", "-1"]) == 2
    assert cli.main(["dynamic", str(SCENE2), "--cycles", "0"]) == 2
    assert cli.main(["dynamic", str(scenes_dir() / "planar_2dof.yaml"), "--cycles", "1"]) == 2


def test_orbit_motion_keeps_radius_and_speed():
    from fastron_ompl.geometry.transforms import make_pose
    from fastron_ompl.tracking.worlds import OrbitMotion

    m = OrbitMotion(make_pose((0.6, 0.0, 0.2)), (0.0, 0.0, 0.0), speed=0.3, spin=0.0)
    P = np.array([m.pose(t)[:3, 3] for t in np.linspace(0, 2, 21)])
    np.testing.assert_allclose(np.hypot(P[:, 0], P[:, 1]), 0.6, atol=1e-12)
    np.testing.assert_allclose(P[:, 2], 0.2)
    np.testing.assert_allclose(np.linalg.norm(np.diff(P, axis=0), axis=1), 0.3 * 0.1, rtol=1e-3)
    np.testing.assert_allclose(m.pose(1.0)[:3, :3], np.eye(3), atol=1e-12)      # no spin: pure translation
    spun = OrbitMotion(make_pose((0.6, 0.0, 0.2)), speed=0.3, spin=1.0)
    assert spun.pose(np.pi / 2)[0, 1] == pytest.approx(-1.0)
    with pytest.raises(InputError, match="axis_point"):
        OrbitMotion(make_pose((0.0, 0.0, 0.2)))


def _memory_run(relabel, k=2, cycles=4, allowance=40):
    """Planar 2-DOF, 0.3 m/s: record what every update is trained on."""
    scene = _scene(0.3, t_mid=0.3)
    robot = scene.build_robot()
    checker = GroundTruthChecker.from_scene(scene, robot, t=0.0)
    rng = np.random.default_rng(4)
    model = initial_model(scene.model, robot, checker, rng)
    seen = []
    update = model.update

    def spy(Q, y, support_labels=None):
        seen.append((np.array(Q), np.array(y)))
        return update(Q, y, support_labels=support_labels)

    model.update = spy
    upd = DynamicUpdater(model, robot, checker, TruthWorld.from_scene(scene), "gaussian",
                         CycleSettings(allowance=allowance, memory_cycles=k, memory_relabel=relabel), rng)
    reps = [upd.step(0.1 * c, 0.1) for c in range(cycles)]
    return scene, robot, seen, reps


@pytest.mark.parametrize("relabel", [False, True])
def test_label_memory_keeps_the_last_k_cycles(relabel):
    """memory_cycles = 2: each update trains on this cycle's new labels plus the previous two cycles'
    (same configurations, minus those that are support points now); re-labelled memory carries the
    labels of the new world and is counted as labels spent, stale memory keeps the labels it was given."""
    k, A = 2, 40
    scene, robot, seen, reps = _memory_run(relabel, k=k, allowance=A)
    truth = GroundTruthChecker.from_scene(scene, robot)
    for c, ((Q, y), rep) in enumerate(zip(seen, reps)):
        truth.set_poses(scene.obstacle_poses(rep.t))
        old = np.vstack([seen[c - j][0][:A] for j in range(min(c, k), 0, -1)] or [np.zeros((0, 2))])
        old_y = np.concatenate([seen[c - j][1][:A] for j in range(min(c, k), 0, -1)] or [np.zeros(0)])
        Qm, ym = Q[A:], y[A:]
        assert len(Qm) == rep.n_memory <= len(old)
        assert len(old) - rep.n_memory <= rep.n_support       # only current support points left out
        pos = [int(np.flatnonzero(np.all(old == q, axis=1))[0]) for q in Qm]   # each one was remembered
        assert pos == sorted(pos)                              # oldest first
        np.testing.assert_array_equal(ym, truth.labels(Qm) if relabel else old_y[pos])
        assert rep.n_relabel == rep.n_support - rep.n_kept + (rep.n_memory if relabel else 0)
        assert rep.n_kept == 0 or relabel                     # stale memory: every support point re-labelled
    assert reps[-1].n_memory > A              # two cycles' worth, less the few that became support
    if not relabel:                           # the stale labels really are stale somewhere
        assert np.any(seen[-1][1][A:] != truth.labels(seen[-1][0][A:]))


def test_no_memory_by_default():
    _, _, seen, reps = _memory_run(False, k=0, allowance=30)
    assert all(len(Q) == 30 for Q, _ in seen) and all(r.n_memory == 0 for r in reps)
    with pytest.raises(InputError, match="memory_cycles"):
        CycleSettings(memory_cycles=-1)


def test_skipping_unchanged_support_labels_changes_nothing_but_the_labels_spent():
    """Support points far from the moving box keep their labels without a check: the model after 6
    cycles is the same as with every support point re-labelled, for fewer labels."""
    out = {}
    for skip in (False, True):
        scene = _scene(0.3, omega=0.5, name=scenes_dir() / "planar_4dof_moving.yaml")
        robot = scene.build_robot()
        checker = GroundTruthChecker.from_scene(scene, robot, t=0.0)
        rng = np.random.default_rng(2)
        model = initial_model(scene.model, robot, checker, rng)
        upd = DynamicUpdater(model, robot, checker, TruthWorld.from_scene(scene), "ik",
                             CycleSettings(allowance=100, skip_unchanged=skip), rng)
        reps = [upd.step(0.1 * c, 0.1) for c in range(6)]
        S, _, _ = support_set(model)
        out[skip] = (S, model.decision_function(robot.sample_uniform(500, np.random.default_rng(1))), reps)
    np.testing.assert_array_equal(out[True][0], out[False][0])
    np.testing.assert_array_equal(out[True][1], out[False][1])
    kept = sum(r.n_kept for r in out[True][2])
    assert kept > 0 and all(r.n_kept == 0 for r in out[False][2])
    assert sum(r.n_labels for r in out[True][2]) == sum(r.n_labels for r in out[False][2]) - kept


@pytest.mark.parametrize("name", ["planar_2dof_moving.yaml", "panda_moving.yaml"])
def test_may_change_is_conservative(name):
    """Every configuration whose ground-truth label differs between two obstacle poses is flagged."""
    scene = _scene(0.5, omega=1.0, name=scenes_dir() / name, t_mid=0.5)
    robot = scene.build_robot()
    checker = GroundTruthChecker.from_scene(scene, robot)
    upd = DynamicUpdater(None, robot, checker, TruthWorld.from_scene(scene), "gaussian", CycleSettings(),
                         np.random.default_rng(0))
    Q = robot.sample_uniform(1500, np.random.default_rng(9))
    a, b = scene.obstacle_poses(0.0), scene.obstacle_poses(0.3)
    checker.set_poses(a)
    ya = checker.labels(Q)
    checker.set_poses(b)
    yb = checker.labels(Q)
    flag = upd._may_change(Q, a, b)
    assert np.any(ya != yb) and np.all(flag[ya != yb])
    assert not flag.all()                                   # and it does leave some out
    assert not upd._may_change(Q, a, a).any()        # nothing moved: nothing can change
