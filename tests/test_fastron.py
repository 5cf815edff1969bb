import dataclasses

import numpy as np
import pytest

from fastron_ompl.errors import InputError
from fastron_ompl.models.fastron import Fastron, kernel_matrix
from fastron_ompl.models.features import FKFeatures, JointFeatures
from fastron_ompl.models.io import load_model, save_model
from fastron_ompl.models.per_link import PerLinkFastron
from fastron_ompl.models.training import train_model


def _accuracy(model, checker, robot, n=4000, seed=99):
    Q = robot.sample_uniform(n, np.random.default_rng(seed))
    y = checker.labels(Q)
    p = model.predict(Q)
    return np.mean(p == y), np.mean(p[y == 1] == 1)


def test_kernels_match_definitions(rng):
    A, B = rng.normal(size=(5, 3)), rng.normal(size=(4, 3))
    r2 = ((A[:, None] - B[None]) ** 2).sum(-1)
    np.testing.assert_allclose(kernel_matrix(A, B, 2.0, "rbf"), np.exp(-2.0 * r2), rtol=1e-10)
    np.testing.assert_allclose(kernel_matrix(A, B, 2.0, "rq"), 1.0 / (1.0 + r2) ** 2, rtol=1e-10)


@pytest.mark.parametrize("features", ["joint", "fk"])
@pytest.mark.parametrize("kernel", ["rbf", "rq"])
def test_fit_planar_2dof_is_accurate(planar2, rng, features, kernel):
    scene, robot, checker = planar2
    Q = robot.sample_uniform(3000, rng)
    f = JointFeatures(robot) if features == "joint" else FKFeatures(robot)
    model = Fastron(gamma=30.0, beta=100.0, kernel=kernel, features=f).fit(Q, checker.labels(Q))
    acc, rec = _accuracy(model, checker, robot)
    assert acc > 0.98 and rec > 0.95, (acc, rec)
    assert 0 < model.n_support_ < 1000
    assert model.support_.shape == (model.n_support_, 2)


def test_training_fits_its_data_and_beta_biases_towards_collision(planar4, rng):
    scene, robot, checker = planar4
    Q = robot.sample_uniform(4000, rng)
    y = checker.labels(Q)
    f = FKFeatures(robot)
    plain = Fastron(gamma=30.0, beta=1.0, features=f, max_updates=20000).fit(Q, y)
    biased = Fastron(gamma=30.0, beta=100.0, features=f, max_updates=20000).fit(Q, y)
    assert plain.train_accuracy_ == 1.0 and biased.train_accuracy_ == 1.0
    Qt = robot.sample_uniform(6000, np.random.default_rng(5))
    yt = checker.labels(Qt)
    rec = lambda m: np.mean(m.predict(Qt)[yt == 1] == 1)
    assert rec(biased) > rec(plain) + 0.01, (rec(biased), rec(plain))
    # the conditional bias puts collision support points at beta
    assert biased.alpha_[biased.support_labels_ == 1].max() > 10


def test_max_support_points_is_respected(planar4, rng):
    scene, robot, checker = planar4
    Q = robot.sample_uniform(3000, rng)
    model = Fastron(gamma=30.0, max_support_points=50, features=JointFeatures(robot)).fit(Q, checker.labels(Q))
    assert model.n_support_ <= 50


def test_decision_function_is_chunked_consistently(planar2, rng):
    scene, robot, checker = planar2
    Q = robot.sample_uniform(1500, rng)
    model = Fastron(gamma=30.0, features=JointFeatures(robot), chunk=64).fit(Q, checker.labels(Q))
    Qt = robot.sample_uniform(1000, rng)
    F_small = model.decision_function(Qt)
    model.chunk = 100000
    np.testing.assert_allclose(model.decision_function(Qt), F_small, rtol=1e-5, atol=1e-4)
    direct = kernel_matrix(robot.normalize(Qt), robot.normalize(model.support_), 30.0) @ model.alpha_
    np.testing.assert_allclose(F_small, direct, rtol=1e-3, atol=1e-2)


def test_update_follows_a_moved_obstacle(planar2, rng):
    scene, robot, checker = planar2
    from fastron_ompl.geometry.collision import GroundTruthChecker
    c = GroundTruthChecker.from_scene(scene, robot)
    Q = robot.sample_uniform(3000, rng)
    model = Fastron(gamma=30.0, features=JointFeatures(robot)).fit(Q, c.labels(Q))
    before = _accuracy(model, c, robot)[0]
    T = scene.obstacles[0].pose0.copy()
    T[:3, 3] += [0.0, -0.25, 0.0]
    c.set_poses([T])
    stale = _accuracy(model, c, robot)[0]
    old_support = model.support_.copy()
    Qn = robot.sample_uniform(1500, rng)
    model.update(Qn, c.labels(Qn), support_labels=c.labels(old_support))
    after = _accuracy(model, c, robot)[0]
    assert stale < before - 0.02
    assert after > stale + 0.02 and after > 0.97, (before, stale, after)


def test_bad_labels_and_unfitted(planar2):
    _, robot, _ = planar2
    m = Fastron(features=JointFeatures(robot))
    with pytest.raises(InputError, match="not fitted"):
        m.predict(np.zeros((1, 2)))
    with pytest.raises(InputError, match="labels must be"):
        m.fit(np.zeros((2, 2)), [0, 1])
    with pytest.raises(InputError, match="expected 2 labels"):
        m.fit(np.zeros((2, 2)), [1])
    with pytest.raises(InputError, match="kernel"):
        Fastron(kernel="linear")


def test_per_link_model_and_persistence(planar4, tmp_path, rng):
    scene, robot, checker = planar4
    settings = dataclasses.replace(scene.model, n_initial=3000, allowance=300, rounds=2, per_link=True,
                                   features="fk", gamma=30.0)
    model = train_model(settings, robot, checker, rng)
    assert isinstance(model, PerLinkFastron) and model.n_labels_ == 3600
    acc, rec = _accuracy(model, checker, robot)
    assert acc > 0.9 and rec > 0.9
    path = tmp_path / "m.npz"
    save_model(model, path)
    back = load_model(path, robot)
    Qt = robot.sample_uniform(500, rng)
    np.testing.assert_allclose(back.decision_function(Qt), model.decision_function(Qt), rtol=1e-6)
    # with FK features a link's model sees only points on that link
    assert all(m.features.dim <= 9 for m in model.models_.values())


def test_active_learning_improves_on_uniform(planar4):
    scene, robot, checker = planar4
    base = dataclasses.replace(scene.model, n_initial=2000, rounds=0, features="fk", gamma=30.0)
    active = dataclasses.replace(base, rounds=6, allowance=500)
    uniform = dataclasses.replace(base, n_initial=5000)
    acc_active = _accuracy(train_model(active, robot, checker, np.random.default_rng(1)), checker, robot)[0]
    acc_uniform = _accuracy(train_model(uniform, robot, checker, np.random.default_rng(1)), checker, robot)[0]
    assert acc_active > acc_uniform, (acc_active, acc_uniform)


def test_focus_configurations_are_learned(planar4):
    scene, robot, checker = planar4
    settings = dataclasses.replace(scene.model, n_initial=500, rounds=0, features="fk", gamma=30.0)
    Q = robot.sample_uniform(400, np.random.default_rng(3))
    focus = Q[:20]
    model = train_model(settings, robot, checker, np.random.default_rng(1), focus=focus, n_focus=30)
    assert model.n_labels_ == 500 + 20 * 31
    # every focus configuration is in the training set, which the model fits exactly
    assert np.array_equal(model.predict(focus), checker.labels(focus))


def test_operating_point_raises_recall_and_persists(planar4, tmp_path):
    from fastron_ompl.models.training import set_operating_point
    scene, robot, checker = planar4
    settings = dataclasses.replace(scene.model, n_initial=2000, rounds=1, allowance=300)
    model = train_model(settings, robot, checker, np.random.default_rng(2))
    acc0, rec0 = _accuracy(model, checker, robot)
    Qc = robot.sample_uniform(3000, np.random.default_rng(8))
    thr = set_operating_point(model, Qc, checker.labels(Qc), recall=0.995)
    acc1, rec1 = _accuracy(model, checker, robot)
    assert thr <= 0 and rec1 > rec0 and rec1 > 0.98, (rec0, rec1)
    path = tmp_path / "m.npz"
    save_model(model, path)
    back = load_model(path, robot)
    Qt = robot.sample_uniform(500, np.random.default_rng(9))
    assert back.threshold_ == model.threshold_
    assert np.array_equal(back.predict(Qt), model.predict(Qt))
    with pytest.raises(InputError, match="recall"):
        set_operating_point(model, Qc, checker.labels(Qc), recall=1.5)


@pytest.mark.parametrize("kernel", ["rbf", "rq"])
def test_per_link_fused_collides_matches_its_parts(planar4, kernel):
    scene, robot, checker = planar4
    settings = dataclasses.replace(scene.model, n_initial=2000, rounds=1, allowance=300, kernel=kernel)
    model = train_model(settings, robot, checker, np.random.default_rng(4))
    Qt = robot.sample_uniform(2000, np.random.default_rng(5))
    assert np.array_equal(model.collides(Qt), (model.link_decision_function(Qt) > 0).any(axis=1))
    model.threshold_ = -0.05
    assert np.array_equal(model.collides(Qt), model.margin(Qt) > -0.05)
    assert model.collides(Qt).mean() > (model.link_decision_function(Qt) > 0).any(axis=1).mean()


def test_label_margin_makes_the_model_conservative(planar4):
    scene, robot, checker = planar4
    base = dataclasses.replace(scene.model, n_initial=3000, rounds=1, allowance=300)
    plain = train_model(base, robot, checker, np.random.default_rng(6))
    n0 = checker.n_checks
    grown = train_model(dataclasses.replace(base, label_margin=0.01), robot, checker, np.random.default_rng(6))
    assert checker.n_checks - n0 == grown.n_labels_      # the margin checker's labels are counted
    acc_p, rec_p = _accuracy(plain, checker, robot)
    acc_g, rec_g = _accuracy(grown, checker, robot)
    assert rec_g > rec_p and rec_g > 0.99, (rec_p, rec_g)


def test_weights_beyond_float32_warn_instead_of_silently_overflowing():
    rng = np.random.default_rng(0)
    Q = rng.uniform(-1, 1, (200, 2))
    m = Fastron(gamma=1.0).fit(Q, np.where(Q[:, 0] > 0, 1, -1))
    m.alpha_ = m.alpha_ * 1e40          # what a diverged training run leaves behind
    with pytest.warns(RuntimeWarning, match="training diverged"):
        m._set_query_arrays()


def test_conflict_kernel_refuses_near_duplicates_with_opposite_labels():
    """Boundary points seen twice, 1 mm apart, with opposite labels (a stale label next to a fresh one):
    the reference perceptron fights them until its budget runs out, with huge weights; with
    ``conflict_kernel`` the second of each pair is left out and training converges."""
    rng = np.random.default_rng(0)
    inside = lambda Q: np.where((Q ** 2).sum(1) < 0.3, 1, -1)
    Q = rng.uniform(-1, 1, (400, 2))
    B = rng.uniform(-1, 1, (20, 2))
    B = 0.55 * B / np.linalg.norm(B, axis=1, keepdims=True)
    Qn = np.vstack([Q, B, B + 1e-3])
    yn = np.concatenate([inside(Q), np.ones(20), -np.ones(20)]).astype(int)
    Qt = rng.uniform(-1, 1, (4000, 2))
    plain = Fastron(gamma=10, max_updates=3000).fit(Qn, yn)
    guarded = Fastron(gamma=10, max_updates=3000, conflict_kernel=0.95).fit(Qn, yn)
    assert plain.n_updates_ == 3000
    assert guarded.n_updates_ < 3000
    assert np.abs(guarded.alpha_).max() * 10 < np.abs(plain.alpha_).max()
    assert guarded.n_support_ < plain.n_support_
    assert np.mean(guarded.predict(Qt) == inside(Qt)) >= 0.95
    S, ys = guarded.support_, guarded.support_labels_
    K = kernel_matrix(S, S, guarded.gamma)
    assert K[ys[:, None] != ys[None, :]].max() <= 0.95
    # off (the default) is the reference Fastron, bit for bit
    same = Fastron(gamma=10, max_updates=3000, conflict_kernel=1.0).fit(Qn, yn)
    np.testing.assert_array_equal(same.alpha_, plain.alpha_)
    with pytest.raises(InputError, match="conflict_kernel"):
        Fastron(conflict_kernel=0.0)
