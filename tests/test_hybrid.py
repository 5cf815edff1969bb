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


def _by_definition(hybrid, Q):
    """The hybrid's answers from its definition: the model's full margin centred on its operating
    point, 'collision' above 0 outside the band ``lo < u < hi``, the exact checker's answer inside."""
    t = getattr(hybrid.model, "threshold_", None) or 0.0
    u = hybrid.model.margin(Q) - t
    band = (u > hybrid.lo) & (u < hybrid.hi)
    out = u > 0
    out[band] = hybrid.checker.collides(Q[band])
    return out, band


@pytest.fixture(scope="module")
def planar_models(planar4):
    """A Fastron on FK features (no early stop) and a workspace model (its margin stops a row above
    the band), both deliberately small so that they err and the band has work."""
    from fastron_ompl.models.workspace import WorkspaceFastron

    scene, robot, checker = planar4
    Q = robot.sample_uniform(1500, np.random.default_rng(11))
    fastron = Fastron(gamma=30.0, features=FKFeatures(robot)).fit(Q, checker.labels(Q))
    ws = WorkspaceFastron(robot, max_updates=300, max_support_points=300, max_points=3000)
    ws.fit(Q, ws.labels_from_checker(checker, Q))
    return fastron, ws


@pytest.mark.parametrize("kind", ["fastron", "workspace"])
@pytest.mark.parametrize("threshold", [None, -0.05])
def test_one_state_path_answers_as_the_definition(planar4, planar_models, kind, threshold):
    """One state per call (the OMPL callbacks' (1, nq) arrays), batched, lists and the adapters'
    ``exceeds``: the same answers and routing as the definition, with rows inside the band, on both
    sides of it and with an operating point."""
    scene, robot, _ = planar4
    model = planar_models[kind == "workspace"]
    saved = model.__dict__.get("threshold_", "unset")
    model.threshold_ = threshold
    try:
        checker = GroundTruthChecker.from_scene(scene, robot)
        Q = robot.sample_uniform(600, np.random.default_rng(12))
        u = model.margin(Q) - (threshold or 0.0)
        # a band across 0 holding part of either side
        h = HybridChecker(model, checker, np.quantile(u[u <= 0], 0.6), np.quantile(u[u > 0], 0.4))
        assert h._stops == (kind == "workspace")
        ref, band = _by_definition(h, Q)
        assert 60 < band.sum() < 400 and ref[band].any() and not ref[band].all() and ref[~band].any()
        one = np.array([h.collides(q[None])[0] for q in Q])
        assert np.array_equal(one, ref) and h.n_routed == band.sum() and h.n_queries == len(Q)
        assert np.array_equal(h.collides(Q), ref) and h.n_routed == 2 * band.sum()
        assert np.array_equal(h.collides(Q[:5].tolist()), ref[:5])
        assert np.array_equal(h.collides(Q[0]), ref[:1])                   # one (nq,) row
        assert np.array_equal(h.collides(np.asfortranarray(Q[:50])), ref[:50])
        wide = np.zeros((len(Q), 2 * robot.nq))
        wide[:, ::2] = Q
        assert np.array_equal([h.collides(w[None, ::2])[0] for w in wide[:40]], ref[:40])   # strided rows
        for p in (0.0, 0.5):
            assert np.array_equal([h.exceeds(q[None], p)[0] for q in Q[:100]], ref[:100])
        assert not h.exceeds(Q[:100], 1.0).any()
        assert np.array_equal(h.collision_probability(Q[:1]), ref[:1].astype(float))
        # an empty band: the model alone
        empty = HybridChecker(model, checker)
        assert np.array_equal([empty.collides(q[None])[0] for q in Q[:200]], u[:200] > 0)
        assert np.array_equal(empty.collides(Q), u > 0) and empty.n_routed == 0
    finally:
        if saved == "unset":
            del model.threshold_
        else:
            model.threshold_ = saved


def test_one_state_path_refuses_bad_input(planar4, planar_models):
    """NaN, inf, wrong shapes and bad ``p_max`` raise the InputError naming the field, one state or
    many -- also with a workspace model whose base collides (its margin answers 1 without reading Q)."""
    scene, robot, _ = planar4
    model = planar_models[1]
    h = HybridChecker(model, GroundTruthChecker.from_scene(scene, robot), -0.1, 0.1)
    q = robot.sample_uniform(3, np.random.default_rng(13))
    for base in (False, True):
        model.base_collides_ = base
        try:
            for v in (np.nan, np.inf, -np.inf):
                bad = q.copy()
                bad[0, 1] = v
                with pytest.raises(InputError, match=r"Q\[0\]: non-finite"):
                    h.collides(bad[:1])
                with pytest.raises(InputError, match=r"Q\[0\]: non-finite"):
                    h.exceeds(bad[:1], 0.05)
                bad = q.copy()
                bad[2, 0] = v
                with pytest.raises(InputError, match=r"Q\[2\]: non-finite"):
                    h.collides(bad)
            for shape in [(1, robot.nq + 1), (1, robot.nq - 1), (1, 1, robot.nq), (robot.nq + 1,)]:
                with pytest.raises(InputError, match=r"^Q: expected"):
                    h.collides(np.zeros(shape))
            with pytest.raises(InputError, match=r"^Q: expected"):
                h.collides("0 0 0 0")
            for p in (1.5, -0.1, np.nan, "high", None):
                with pytest.raises(InputError, match="p_max"):
                    h.exceeds(q[:1], p)
        finally:
            model.base_collides_ = False
    assert h.n_queries == 0                          # nothing was answered


def test_hybrid_behind_the_ompl_validity_checker(planar4, planar_models):
    """The OMPL state validity checker asks the hybrid one state at a time (through ``exceeds``):
    its verdicts are the definition's."""
    from ompl import base as ob

    from fastron_ompl.ompl_adapters import ProbabilisticValidityChecker, array_to_state
    from fastron_ompl.planners.setup import make_space

    scene, robot, _ = planar4
    model = planar_models[1]
    h = HybridChecker(model, GroundTruthChecker.from_scene(scene, robot))
    Q = robot.sample_uniform(300, np.random.default_rng(14))
    u = model.margin(Q) - (model.threshold_ or 0.0)
    h.lo, h.hi = np.quantile(u[u <= 0], 0.6), np.quantile(u[u > 0], 0.4)
    ref, band = _by_definition(h, Q)
    space = make_space(robot)
    si = ob.SpaceInformation(space)
    chk = ProbabilisticValidityChecker(si, h, p_max=0.05)
    assert [chk.isValid(array_to_state(space, q)) for q in Q] == (~ref).tolist()
    assert h.n_routed == band.sum() > 0
