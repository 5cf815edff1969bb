import numpy as np

from fastron_ompl.collision import GroundTruthChecker
from fastron_ompl.fastron import Fastron
from fastron_ompl.features import FKFeatures
from fastron_ompl.hybrid import HybridChecker


def test_hybrid_band_restores_exact_answers(planar4, rng):
    scene, robot, checker = planar4
    Q = robot.sample_uniform(1500, rng)  # a deliberately small training set: the model errs
    model = Fastron(gamma=30.0, features=FKFeatures(robot)).fit(Q, checker.labels(Q))
    Qc = robot.sample_uniform(4000, np.random.default_rng(1))
    Qt = robot.sample_uniform(4000, np.random.default_rng(2))
    yt = checker.labels(Qt)
    model_acc = np.mean(model.predict(Qt) == yt)
    hybrid = HybridChecker(model, GroundTruthChecker.from_scene(scene, robot)).calibrate(
        Qc, checker.labels(Qc), target=0.999)
    assert hybrid.lo < 0 < hybrid.hi
    agreement = np.mean(hybrid.predict(Qt) == yt)
    assert model_acc < 0.97
    assert agreement > 0.995 and agreement > model_acc
    # it routed only part of the queries to the exact checker
    assert 0.0 < hybrid.routed_share < 0.7
