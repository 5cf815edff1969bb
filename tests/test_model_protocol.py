"""The one model protocol: every learned model answers the same questions, and a model file is its
``to_arrays`` read back by its registered class -- no caller branches on the model's type."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fastron_ompl.errors import InputError
from fastron_ompl.models.base import MODEL_TYPES, CollisionModel, LearnedModel
from fastron_ompl.models.io import load_model, save_model
from fastron_ompl.models.training import make_model

FORMS = {
    "Fastron": dict(features="joint", per_link=False),
    "PerLinkFastron": dict(features="joint", per_link=True),
    "WorkspaceFastron": dict(features="workspace", per_link=False),
}


@pytest.fixture(scope="module", params=sorted(FORMS))
def fitted(request, planar2):
    scene, robot, gt = planar2
    model = make_model(dataclasses.replace(scene.model, **FORMS[request.param]), robot)
    Q = robot.sample_uniform(1500, np.random.default_rng(3))
    model.fit(Q, model.labels_from_checker(gt, Q))
    return request.param, model, robot, gt


def test_every_learned_model_answers_the_protocol(fitted):
    name, model, robot, gt = fitted
    assert type(model).__name__ == name and MODEL_TYPES[name] is type(model)
    assert isinstance(model, LearnedModel) and isinstance(model, CollisionModel)
    S = model.support_configurations()
    assert S.shape == (model.n_support_, robot.nq) and model.n_support_ > 0
    assert sum(len(m.alpha_) for m in model.fastron_parts().values()) == model.n_support_
    assert model.fingerprint()["robot"]["joint_names"] == list(robot.joint_names)
    Q = robot.sample_uniform(400, np.random.default_rng(4))
    p = model.collision_probability(Q)
    assert set(np.unique(p)) <= {0.0, 1.0}
    assert np.array_equal(model.predict(Q) == 1, p == 1.0)
    assert np.mean(model.predict(Q) == gt.labels(Q)) > 0.8     # it learned something


def test_a_saved_model_reads_back_the_same(fitted, tmp_path):
    _, model, robot, _ = fitted
    path = tmp_path / "m.npz"
    save_model(model, path)
    back = load_model(path, robot)
    assert type(back) is type(model)
    Q = robot.sample_uniform(2000, np.random.default_rng(5))
    assert np.array_equal(back.predict(Q), model.predict(Q))
    assert np.array_equal(back.support_configurations(), model.support_configurations())


def test_an_exact_checker_is_a_collision_model_but_not_saved(planar2, tmp_path):
    from fastron_ompl.geometry.exact_balls import ExactBallChecker

    scene, robot, _ = planar2
    checker = ExactBallChecker.from_scene(scene, robot)
    assert isinstance(checker, CollisionModel) and not isinstance(checker, LearnedModel)
    with pytest.raises(InputError, match="not a learned model"):
        save_model(checker, tmp_path / "x.npz")
