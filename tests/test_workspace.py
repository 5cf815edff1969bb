"""Workspace decomposition: ball cover, ball labels, tabulated 3-D models, training on the Panda."""
import dataclasses
import time

import numpy as np
import pytest

from fastron_ompl.errors import InputError, SceneError
from fastron_ompl.geometry.balls import ball_chain
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.models.io import load_model, save_model
from fastron_ompl.models.training import train_model
from fastron_ompl.models.workspace import WorkspaceFastron, collision_first_order
from fastron_ompl.world.scene import scene_from_dict, scenes_dir


def _inside_primitive(p, n, rng):
    """``n`` points uniformly inside primitive ``p``, in its joint frame."""
    if p.shape == "box":
        local = (rng.uniform(-0.5, 0.5, (n, 3)) * p.dims["size"])
    else:
        r = p.dims["radius"]
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        local = d * r * rng.uniform(0, 1, (n, 1)) ** (1 / 3)
        if p.shape in ("cylinder", "capsule"):
            local[:, 2] = rng.uniform(-0.5, 0.5, n) * p.dims["length"]
    return local @ p.placement[:3, :3].T + p.placement[:3, 3]


@pytest.mark.parametrize("fixture", ["panda", "planar4"])
def test_ball_chain_covers_every_moving_primitive(fixture, request, rng):
    _, robot, _ = request.getfixturevalue(fixture)
    joints, offsets, radii = ball_chain(robot, 0.02)
    for p in robot.primitives:
        if p.joint == 0:
            continue
        X = _inside_primitive(p, 2000, rng)
        mine = joints == p.joint
        d = np.linalg.norm(X[:, None] - offsets[mine][None], axis=2)
        assert np.all((d <= radii[mine][None] + 1e-9).any(axis=1)), p.name
    if fixture == "panda":
        # the 26 end spheres of the 13 capsules lie inside their cylinders' end balls and are dropped
        n_cyl = sum(max(2, int(np.ceil(p.dims["length"] / 0.02 - 1e-9)) + 1)
                    for p in robot.primitives if p.shape == "cylinder" and p.joint > 0)
        assert len(radii) == n_cyl
        # tight: a 2 cm gap grows a 9 cm capsule's radius by 0.6 mm (rounded up to 0.5 mm steps)
        assert radii.max() <= 0.09 + 1.5e-3


def test_ball_chain_rejects_a_bad_spacing(panda):
    with pytest.raises(InputError, match="ball_spacing"):
        ball_chain(panda[1], 0.0)
    with pytest.raises(InputError, match="ball_spacing"):
        ball_chain(panda[1], float("nan"))


def test_ball_collisions_agree_across_backends_and_with_box_distances(panda, rng):
    scene, robot, coal = panda
    fcl = GroundTruthChecker.from_scene(scene, robot, backend="fcl")
    P = rng.uniform([-0.6, -0.8, -0.3], [1.0, 0.8, 1.2], size=(400, 5, 3))
    radii = np.array([0.015, 0.045, 0.05, 0.07, 0.09])
    a, b = coal.ball_collisions(P, radii), fcl.ball_collisions(P, radii)
    assert np.array_equal(a, b) and 0.05 < a.mean() < 0.95
    # every obstacle is a box: the ball touches one iff its centre is within r of it
    d = np.full(P.shape[:2], np.inf)
    for o, T in zip(scene.obstacles, coal.poses):
        loc = (P - T[:3, 3]) @ T[:3, :3]
        q = np.abs(loc) - np.asarray(o.dims["size"]) / 2
        d = np.minimum(d, np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0))
    clear = np.abs(d - radii) > 1e-6
    assert np.array_equal(a[clear], (d < radii)[clear])
    grown = coal.with_margin(0.01).ball_collisions(P, radii)
    assert np.all(grown >= a) and np.array_equal(grown[np.abs(d - radii - 0.01) > 1e-6],
                                                 (d < radii + 0.01)[np.abs(d - radii - 0.01) > 1e-6])
    with pytest.raises(InputError, match="radii"):
        coal.ball_collisions(P, radii[:3])
    P[3, 1, 2] = np.nan
    with pytest.raises(InputError, match="P: non-finite"):
        coal.ball_collisions(P, radii)


def test_ball_labels_are_conservative_and_tight_on_2000_panda_configurations(panda):
    scene, robot, coal = panda
    model = WorkspaceFastron(robot)
    Q = robot.sample_uniform(2000, np.random.default_rng(7))
    truth = coal.collides(Q)
    chain = (model.labels_from_checker(coal, Q) > 0).any(axis=1)
    assert np.all(chain[truth])                    # every colliding configuration has a colliding ball
    assert np.mean(chain & ~truth) < 0.02          # and few free ones do (balls bulge past flat ends)


def _planar_workspace_settings(scene, **kw):
    return dataclasses.replace(scene.model, features="workspace", kernel="rbf", per_link=False, gamma=1000.0,
                               **{"max_updates": 5000, **kw})


def test_tabulated_margin_matches_the_dense_models(planar2):
    scene, robot, coal = planar2
    model = train_model(_planar_workspace_settings(scene), robot, coal, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for g, m in model.models_.items():
        lo, shape, h = model._grid_lo[g], model._grid_shape[g], model.grid_spacing
        def dense(X, m=m):   # (F - eps) / (M + eps) summed over every support point
            K = np.exp(-model.gamma * ((X[:, None] - m.support_features_[None]) ** 2).sum(-1))
            return (K @ m.alpha_ - 1e-3) / (K @ np.abs(m.alpha_) + 1e-3)
        # at grid nodes the table is the dense margin
        nodes = lo + rng.integers(0, shape, size=(300, 3)) * h
        assert np.allclose(model._group_margin(g, nodes), dense(nodes), atol=2e-3)
        # between nodes, near the support points (where the boundary is), the sign rarely differs
        X = m.support_features_[rng.integers(0, m.n_support_, 2000)] + rng.normal(0, 0.02, (2000, 3))
        agree = np.mean((model._group_margin(g, X) > 0) == (dense(X) > 0))
        assert agree > 0.97, (g, agree)
        # and far from every support point the answer is confidently free
        far = lo + h * (shape - 1) * rng.uniform(0, 1, (2000, 3))
        dmin = np.sqrt(((far[:, None] - m.support_features_[None]) ** 2).sum(-1).min(1))
        assert (dmin > 0.5).sum() > 10 and np.all(model._group_margin(g, far[dmin > 0.5]) < -0.99)


def test_workspace_model_on_planar_2dof_accuracy_save_load_and_errors(planar2, tmp_path):
    scene, robot, coal = planar2
    model = train_model(_planar_workspace_settings(scene), robot, coal, np.random.default_rng(0))
    Q = robot.sample_uniform(5000, np.random.default_rng(3))
    y = coal.collides(Q)
    p = model.collides(Q)
    chain = (model.labels_from_checker(coal, Q) > 0).any(axis=1)
    # it learns the ball cover (conservative: the box links' balls reach past their edges)
    assert np.mean(p == chain) > 0.995
    assert np.mean(p == y) > 0.985 and np.mean(p[y]) > 0.99
    assert np.array_equal(model.predict(Q) > 0, p) and np.array_equal(model.margin(Q) > 0, p)
    # the query order is a speed matter only
    order = model.ball_order_.copy()
    u = model.margin(Q)
    model.set_ball_order(order[::-1])
    assert np.array_equal(model.margin(Q), u) and np.array_equal(model.collides(Q), p)
    model.set_ball_order(order)
    with pytest.raises(InputError, match="ball_order"):
        model.set_ball_order([0, 0])
    path = tmp_path / "ws.npz"
    save_model(model, path)
    again = load_model(path, robot)
    assert isinstance(again, WorkspaceFastron) and again.n_support_ == model.n_support_
    assert np.array_equal(again.ball_order_, order)
    assert np.array_equal(again.collides(Q), p)
    with pytest.raises(InputError, match="per-ball labels"):
        model.update(Q[:3], np.ones((3, 2)))
    with pytest.raises(InputError, match="Q"):
        model.collides(np.zeros((2, robot.nq + 1)))
    bad = Q[:4].copy()
    bad[2, 1] = np.nan
    with pytest.raises(InputError, match=r"Q\[2\]: non-finite"):
        model.collides(bad)
    with pytest.raises(InputError, match="not fitted"):
        WorkspaceFastron(robot).collides(Q[:2])


def test_collision_first_order_ends_colliding_rows_soonest():
    # ball 2 collides in the most rows (0-2); of the rest, row 3, balls 0 and 1 both end it (first wins)
    Y = np.array([[1, 0, 1], [0, 1, 1], [0, 0, 1], [1, 1, 0], [0, 0, 0]], dtype=bool)
    assert collision_first_order(Y).tolist() == [2, 0, 1]


def test_scene_rejects_inconsistent_workspace_settings(tmp_path):
    import yaml

    data = yaml.safe_load((scenes_dir() / "planar_2dof.yaml").read_text())
    base = dict(data["model"], features="workspace", kernel="rbf", per_link=False)
    for bad, field in (({"kernel": "rq"}, "model.kernel"), ({"per_link": True}, "model.per_link"),
                       ({"grid_spacing": 0.0}, "model.grid_spacing"), ({"ball_spacing": 0}, "model.ball_spacing")):
        d = dict(data, model=dict(base, **bad))
        with pytest.raises(SceneError, match=field):
            scene_from_dict(d, scenes_dir() / "planar_2dof.yaml")


@pytest.mark.slow
def test_panda_workspace_model_is_accurate_and_faster_than_coal(panda, panda_workspace):
    """A reduced budget (11 000 labelled configurations) already beats the issue's Panda targets."""
    scene, robot, coal = panda
    assert scene.model.features == "workspace"
    model = panda_workspace
    Q = robot.sample_uniform(5000, np.random.default_rng(11))
    y = coal.collides(Q)
    p = model.collides(Q)
    assert np.mean(p == y) > 0.96 and np.mean(p[y]) > 0.99
    # speed as a ratio in the same run, best of 3 each
    def best(fn):
        out = np.inf
        for _ in range(3):
            t = time.perf_counter()
            fn(Q)
            out = min(out, time.perf_counter() - t)
        return out
    assert best(coal.collides) / best(model.collides) > 3.0


def test_workspace_model_reports_the_radii_that_ran_out_of_training_budget(planar2):
    # a radius's model at its support cap only re-weights its support points: more labels cannot
    # help it (the UR10's tight cover at 5 000 per radius); saturation() names those radii
    scene, robot, coal = planar2
    free = train_model(_planar_workspace_settings(scene), robot, coal, np.random.default_rng(0))
    assert free.saturation() == []
    capped = train_model(_planar_workspace_settings(scene, max_support_points=15), robot, coal,
                         np.random.default_rng(0))
    sat = capped.saturation()
    assert sat and set(sat) <= set(capped.radii_.tolist())
    assert all(len(capped.models_[g].alpha_) == 15 for g in capped.saturated_)
    Q = robot.sample_uniform(3000, np.random.default_rng(3))
    y = coal.collides(Q)
    assert np.mean(capped.collides(Q) == y) < np.mean(free.collides(Q) == y)
    short = train_model(_planar_workspace_settings(scene, max_updates=10), robot, coal, np.random.default_rng(0))
    assert short.saturation() == short.radii_.tolist()      # every model stopped at 10 updates
