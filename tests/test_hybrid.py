import numpy as np
import pytest

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import GroundTruthChecker
from fastron_ompl.models.fastron import Fastron
from fastron_ompl.models.features import FKFeatures
from fastron_ompl.models.hybrid import HybridChecker, band_checker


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


def test_ball_checker_band_is_conservative_and_routes_the_same(planar4, panda, rng):
    """The band answered by the exact ball checker: the same band and routing as with coal, no
    collision coal sees is missed in it (its extra 'collisions' are the cover's tolerance: false
    alarms only). 'auto' takes the balls only where the cover is tight (the Panda's capsules, not
    the planar arm's boxes)."""
    scene, robot, checker = planar4
    assert type(band_checker(scene, robot)).__name__ == "GroundTruthChecker"      # 37 mm cover tolerance
    assert type(band_checker(*panda[:2])).__name__ == "ExactBallChecker"          # 2 mm
    Q = robot.sample_uniform(1500, rng)
    model = Fastron(gamma=30.0, features=FKFeatures(robot)).fit(Q, checker.labels(Q))
    Qc = robot.sample_uniform(4000, np.random.default_rng(1))
    yc = checker.labels(Qc)
    Qt = robot.sample_uniform(4000, np.random.default_rng(2))
    yt = checker.labels(Qt)
    hb = HybridChecker(model, band_checker(scene, robot, "exact-balls")).calibrate(Qc, yc, target=0.999)
    hc = HybridChecker(model, band_checker(scene, robot, "coal")).calibrate(Qc, yc, target=0.999)
    assert (hb.lo, hb.hi) == (hc.lo, hc.hi)
    pb, pc = hb.predict(Qt), hc.predict(Qt)
    assert hb.routed_share == hc.routed_share > 0
    F = hb._centred_margin(Qt)
    band = (F > hb.lo) & (F < hb.hi)
    assert np.all(pb[band & (yt == 1)] == 1)                 # conservative where it answers
    assert np.array_equal(pb[~band], pc[~band])              # the model answers outside
    assert np.sum(pb[band] != pc[band]) > 0                  # ...and the tolerance shows in the band
    with pytest.raises(InputError, match="band"):
        band_checker(scene, robot, "octree")


def test_exact_balls_band_on_a_mesh_arm_is_the_tight_cover_with_coal_for_the_base():
    """On a mesh arm the band's exact ball checker is the one the workspace model learns from
    (``ExactBallChecker.from_scene``): the scene's tight cover (``mesh_tolerance``), the fixed base's
    status from coal -- not the coarse cover, and not the base's own balls (which touch the table)."""
    from fastron_ompl.geometry.exact_balls import ExactBallChecker
    from fastron_ompl.world.scene import load_scene, scenes_dir

    scene = load_scene(scenes_dir() / "z1_bins.yaml")
    robot = scene.build_robot()
    band = band_checker(scene, robot, "exact-balls")
    ref = ExactBallChecker.from_scene(scene, robot)
    assert isinstance(band, ExactBallChecker) and scene.model.mesh_tolerance > 0
    assert band.mesh_tolerance == scene.model.mesh_tolerance and band.n_balls == ref.n_balls
    assert band._base_checker is not None and not band.base_collides()
    Q = robot.sample_uniform(300, np.random.default_rng(4))
    assert np.array_equal(band.collides(Q), ref.collides(Q))
    coal = GroundTruthChecker.from_scene(scene, robot).collides(Q)
    assert coal.any() and np.all(band.collides(Q)[coal])     # conservative against coal on the meshes


@pytest.mark.slow
def test_hybrid_stops_a_row_above_the_band_with_the_same_answers(panda, panda_workspace):
    """The workspace model's margin may stop a row at the first ball above the band (``stop_above``):
    the hybrid's answers and routing are those of the full margin, and a stopped row is above it."""
    scene, robot, _ = panda
    model = panda_workspace
    checker = band_checker(scene, robot, "exact-balls")
    Qc = robot.sample_uniform(2000, np.random.default_rng(5))
    h = HybridChecker(model, checker).calibrate(Qc, checker.labels(Qc), target=0.999)
    assert h._stops and h.hi + (model.threshold_ or 0.0) >= 0
    Q = robot.sample_uniform(2000, np.random.default_rng(6))
    full = HybridChecker(model, checker, h.lo, h.hi)
    full._stops = False
    assert np.array_equal(h.predict(Q), full.predict(Q)) and h.n_routed == full.n_routed > 0
    F, G = h._centred_margin(Q, stop_above=h.hi), h._centred_margin(Q)
    stopped = F != G
    assert stopped.any() and np.all(F[stopped] > h.hi) and np.all(G[stopped] >= F[stopped])
