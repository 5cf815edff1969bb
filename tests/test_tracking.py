"""Obstacle motion (setpoint, waypoints), simulated sensor, UKF / CV-KF trackers, ``track`` CLI."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from fastron_ompl.errors import InputError, SceneError
from fastron_ompl.tracking.ukf import (
    ConstantVelocityKF,
    ObstacleUKF,
    SceneTracker,
    TrackConfig,
    chi2_band,
    score_run,
    track_config,
)
from fastron_ompl.world.motion import wrap_angle
from fastron_ompl.world.scene import load_scene, scene_from_dict
from fastron_ompl.world.sensor import SimulatedSensor, sensor_rng

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"


def make_scene(motion, seed=0, sensor=None, tracker=None, position=(0.0, 0.0, 0.2), extra_obstacles=()):
    data = {"seed": seed, "robot": {"urdf": "planar_2dof.urdf"},
            "obstacles": [{"name": "obs", "shape": "sphere", "radius": 0.1, "position": list(position),
                           "motion": motion}, *extra_obstacles],
            "problem": {"start": [0.0, 0.0], "goal": [1.0, 1.0]}}
    if sensor is not None:
        data["sensor"] = sensor
    if tracker is not None:
        data["tracker"] = tracker
    return scene_from_dict(data, SCENES / "test_scene.yaml")


MANOEUVRE = {"type": "setpoint", "speed": 0.4, "heading": 0.3, "time_constant": 0.5, "speed_noise": 0.1,
             "heading_noise": 0.6, "altitude_noise": 0.02, "speed_limits": [0.0, 1.5]}


def run_track(scene, seconds, method="ukf", **kw):
    frames = SimulatedSensor.from_scene(scene, rng=sensor_rng(scene.seed)).frames(seconds)
    st = SceneTracker(scene, method=method, **kw).run(frames)
    return st.tracks["obs"], frames


# ----------------------------------------------------------------------------- motions

def test_setpoint_motion_is_deterministic_for_a_seed_whatever_the_query_order():
    a = make_scene(MANOEUVRE, seed=3).obstacles[0]
    b = make_scene(MANOEUVRE, seed=3).obstacles[0]
    c = make_scene(MANOEUVRE, seed=4).obstacles[0]
    late = b.pose(25.0)                       # b simulates far ahead first
    times = np.linspace(0, 25, 51)
    np.testing.assert_array_equal(a.motion.poses(times), b.motion.poses(times))
    np.testing.assert_array_equal(a.pose(25.0), late)
    assert np.linalg.norm(a.pose(10.0)[:3, 3] - c.pose(10.0)[:3, 3]) > 1e-3


def test_setpoint_motion_follows_the_first_order_lag_and_integrates_position():
    tau = 0.5
    m = make_scene({"type": "setpoint", "speed": 0.2, "heading": 0.0, "time_constant": tau,
                    "changes": [{"t": 1.0, "speed": 0.6}], "step": 0.001}).obstacles[0].motion
    s = m.state(1.0 + tau)
    assert s[0] == pytest.approx(0.6)                                         # setpoint stepped
    assert s[3] == pytest.approx(0.6 - 0.4 * np.exp(-1.0), abs=2e-3)          # y = r - (r - y0) e^-t/tau
    assert m.pose(1.0)[0, 3] == pytest.approx(0.2, abs=1e-3)                  # x = v t before the step
    assert m.pose(1.0)[1, 3] == pytest.approx(0.0, abs=1e-12)


def test_setpoint_heading_lag_takes_the_short_way_across_pi_and_yaw_follows():
    m = make_scene({"type": "setpoint", "speed": 0.3, "heading": 2.9, "time_constant": 0.3,
                    "changes": [{"t": 0.5, "heading": -2.9}], "yaw_follows_heading": True}).obstacles[0].motion
    psi = np.array([m.state(t)[4] for t in np.linspace(0, 4, 81)])
    assert np.all(np.abs(psi) > 2.85)                  # never swings through 0
    assert wrap_angle(psi[-1] + 2.9) == pytest.approx(0.0, abs=1e-3)
    T = m.pose(3.0)
    assert np.arctan2(T[1, 0], T[0, 0]) == pytest.approx(m.state(3.0)[4], abs=1e-9)


def test_waypoints_motion_and_scene_errors_name_the_field():
    o = make_scene({"type": "waypoints", "points": [[1.0, 0.0, 0.2], [1.0, 1.0, 0.2]], "speed": 0.5,
                    "loop": True}).obstacles[0]
    np.testing.assert_allclose(o.pose(1.0)[:3, 3], [0.5, 0.0, 0.2])
    np.testing.assert_allclose(o.pose(3.0)[:3, 3], [1.0, 0.5, 0.2])
    period = o.motion.times[-1]
    np.testing.assert_allclose(o.pose(1.0 + period)[:3, 3], o.pose(1.0)[:3, 3])
    with pytest.raises(SceneError, match=r"motion.points\[0\]"):
        make_scene({"type": "waypoints", "points": [[1.0, 0.0]], "speed": 0.5})
    with pytest.raises(SceneError, match=r"motion: unknown key 'sped'"):
        make_scene({"type": "setpoint", "sped": 1.0})
    with pytest.raises(SceneError, match=r"changes\[0\].speed"):
        make_scene({"type": "setpoint", "speed_limits": [0, 1], "changes": [{"t": 1, "speed": 2}]})
    with pytest.raises(SceneError, match=r"tracker: unknown key"):
        make_scene(MANOEUVRE, tracker={"rat": 3})


# ----------------------------------------------------------------------------- sensor

def test_sensor_rate_noise_dropouts_and_outliers_are_seeded():
    scene = make_scene(MANOEUVRE, sensor={"rate": 20, "position_noise": 0.05, "dropout": 0.2, "outlier": 0.1,
                                          "outlier_scale": 2.0})
    f1 = SimulatedSensor.from_scene(scene, rng=np.random.default_rng(1)).frames(30)
    f2 = SimulatedSensor.from_scene(scene, rng=np.random.default_rng(1)).frames(30)
    assert len(f1) == 601 and f1[1].t == pytest.approx(0.05)
    obs = [f.observations["obs"] for f in f1]
    assert [o is None for o in obs] == [f.observations["obs"] is None for f in f2]
    assert 0.15 < np.mean([o is None for o in obs]) < 0.25
    good = [o for o in obs if o is not None and not o.outlier]
    bad = [o for o in obs if o is not None and o.outlier]
    assert 0.06 < len(bad) / (len(good) + len(bad)) < 0.14
    err = np.array([o.position - scene.obstacles[0].pose(o.t)[:3, 3] for o in good])
    assert np.std(err) == pytest.approx(0.05, rel=0.1)
    assert np.median(np.linalg.norm([o.position - scene.obstacles[0].pose(o.t)[:3, 3] for o in bad], axis=1)) > 1.0


# ----------------------------------------------------------------------------- UKF behaviour

def test_ukf_converges_on_a_noise_free_straight_track():
    v, psi = 0.5, 0.7
    scene = make_scene({"type": "linear", "velocity": [v * np.cos(psi), v * np.sin(psi), 0.0]},
                       sensor={"rate": 10, "position_noise": 0.0},
                       tracker={"speed_noise": 0.02, "heading_noise": 0.02, "altitude_noise": 0.0})
    tr, _ = run_track(scene, 6.0)
    x = tr.x
    assert x[3] == pytest.approx(v, rel=1e-3) and x[0] == pytest.approx(v, rel=1e-3)
    assert wrap_angle(x[4] - psi) == pytest.approx(0.0, abs=1e-3)
    np.testing.assert_allclose(x[[6, 7, 5]], scene.obstacles[0].pose(6.0)[:3, 3], atol=1e-3)
    hz = tr.predict_horizon(1.0)
    np.testing.assert_allclose(hz.means[-1, :3], scene.obstacles[0].pose(7.0)[:3, 3], atol=5e-3)
    late = [(x[3], x[4]) for t, x in zip(tr.times, tr.means) if t > 3.0]
    assert max(abs(s - v) for s, _ in late) < 2e-3 and max(abs(wrap_angle(p - psi)) for _, p in late) < 2e-3


@pytest.mark.parametrize("heading", [np.pi - 0.02, -np.pi + 0.02])
def test_angle_wrap_at_pi_does_not_break_the_estimate(heading):
    # a noisy straight track along -x (heading at +-pi) and then a turn across +-pi
    scene = make_scene({"type": "setpoint", "speed": 0.4, "heading": heading, "time_constant": 0.4,
                        "heading_noise": 0.1, "changes": [{"t": 4.0, "heading": -heading}],
                        "yaw_follows_heading": True},
                       sensor={"rate": 10, "position_noise": 0.01, "heading_noise": 0.03}, seed=5)
    tr, _ = run_track(scene, 8.0)
    m = scene.obstacles[0].motion
    head_err = [wrap_angle(x[4] - m.state(t)[4]) for t, x in zip(tr.times, tr.means) if t > 1.5]
    pos_err = [np.hypot(*(x[6:8] - m.state(t)[6:8])) for t, x in zip(tr.times, tr.means)]
    assert np.max(np.abs(head_err)) < 0.1
    assert np.sqrt(np.mean(np.square(pos_err))) < 0.02
    assert all(-np.pi <= x[4] < np.pi and -np.pi <= x[1] < np.pi for x in tr.means)
    assert not tr.rejected and not tr.restarts


def test_dropouts_are_predict_only_and_keep_the_track():
    scene = make_scene(MANOEUVRE, sensor={"rate": 10, "position_noise": 0.02, "dropout": 0.3}, seed=2)
    tr, frames = run_track(scene, 10.0)
    started = [f for f in frames if f.t > tr.times[0] + 1e-9]
    assert tr.missing == sum(f.observations["obs"] is None for f in started) > 10
    assert tr.updates == sum(f.observations["obs"] is not None for f in started)
    # covariance grows over a missing frame and shrinks at the next observation
    t_miss = next(f.t for f in started[1:] if f.observations["obs"] is None)
    k = tr.times.index(t_miss)
    assert np.trace(tr.covs[k][6:, 6:]) > np.trace(tr.covs[k - 1][6:, 6:])
    errs = [np.linalg.norm(tr.estimate(t)[0][:3] - scene.obstacles[0].pose(t)[:3, 3])
            for t in np.arange(2.0, 10.0, 0.1)]
    assert np.sqrt(np.mean(np.square(errs))) < 0.04


def test_outliers_are_gated_by_nis_and_recorded():
    sensor = {"rate": 10, "position_noise": 0.02, "outlier": 0.1, "outlier_scale": 1.0}
    scene = make_scene(MANOEUVRE, sensor=sensor, seed=7)
    tr, frames = run_track(scene, 15.0)
    outliers = [f.observations["obs"] for f in frames
                if f.observations["obs"] is not None and f.observations["obs"].outlier]
    big = [o for o in outliers if np.linalg.norm(o.position - scene.obstacles[0].pose(o.t)[:3, 3]) > 0.3]
    rejected_t = {round(r.t, 6) for r in tr.rejected}
    assert len(big) > 5
    assert all(round(o.t, 6) in rejected_t for o in big)
    assert len(tr.rejected) <= len(outliers) + 2          # hardly any good observation rejected
    assert all(r.nis > r.threshold for r in tr.rejected)
    clean, _ = run_track(make_scene(MANOEUVRE, sensor=dict(sensor, outlier=0.0), seed=7), 15.0)

    def rmse(track):
        return np.sqrt(np.mean([np.sum((track.estimate(t)[0][:3] - scene.obstacles[0].pose(t)[:3, 3]) ** 2)
                                for t in np.arange(2.0, 15.0, 0.1)]))
    assert rmse(tr) < 1.3 * rmse(clean)


def test_bad_observation_raises_naming_the_field_and_leaves_the_filter_unchanged():
    scene = make_scene(MANOEUVRE, sensor={"rate": 10, "position_noise": 0.02}, seed=1)
    tr, frames = run_track(scene, 2.0)
    before = (tr.ukf.x.copy(), tr.ukf.P.copy(), tr.t, len(tr.times), tr.updates)
    t = tr.t + 0.1
    for z, field in (([0.1, np.nan, 0.2], r"observation\.y"), ([0.1, 0.2], r"observation: expected 3"),
                     ([[0.1, 0.2, 0.3]], r"observation: expected 3"), ("abc", r"observation")):
        with pytest.raises(InputError, match=field):
            tr.step(t, z)
    with pytest.raises(InputError, match=r"observation\.t"):
        tr.step(tr.t - 1.0, [0.0, 0.0, 0.2])
    with pytest.raises(InputError, match=r"observation\.t"):
        tr.step(float("inf"), [0.0, 0.0, 0.2])
    after = (tr.ukf.x, tr.ukf.P, tr.t, len(tr.times), tr.updates)
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    assert before[2:] == after[2:]
    assert tr.step(t, scene.obstacles[0].pose(t)[:3, 3]) is True      # still works


def test_rates_predict_between_observations_and_interpolate_otherwise():
    scene = make_scene(MANOEUVRE, sensor={"rate": 5, "position_noise": 0.02}, seed=4)
    fast, _ = run_track(scene, 4.0, rate=20.0)                    # f_P > f_O: predict steps at 1/f_P
    assert np.allclose(np.diff(fast.times), 0.05)
    slow, _ = run_track(scene, 4.0, rate=2.0)                     # f_P <= f_O: filter at observations
    assert np.allclose(np.diff(slow.times), 0.2)
    t0, t1 = slow.times[-3], slow.times[-2]
    m0, _ = slow.estimate(t0)
    m1, _ = slow.estimate(t1)
    mid, _ = slow.estimate(0.5 * (t0 + t1))
    np.testing.assert_allclose(mid[:3], 0.5 * (m0[:3] + m1[:3]))
    hz = fast.predict_horizon(1.0)
    assert hz.means.shape == (20, 4) and hz.covs.shape == (20, 4, 4)
    np.testing.assert_allclose(hz.times, fast.t + 0.05 * np.arange(1, 21))
    assert np.all(np.linalg.eigvalsh(hz.covs) > -1e-12)
    tr_xy = np.trace(hz.covs[:, :2, :2], axis1=1, axis2=2)
    assert np.all(np.diff(tr_xy) > 0)                              # uncertainty grows along the horizon
    x_before = fast.ukf.x.copy()
    fast.predict_horizon(1.0)
    np.testing.assert_array_equal(fast.ukf.x, x_before)
    assert slow.predict_horizon(1.0).means.shape == (2, 4)         # steps at 1/f_P = 0.5 s


def test_monte_carlo_consistency_nees_and_nis_inside_chi_square_bands():
    runs, by_t_nees, by_t_nis = 20, {}, {}
    for seed in range(runs):
        scene = make_scene(dict(MANOEUVRE, heading=float(np.random.default_rng(seed).uniform(-3, 3))), seed=seed,
                           sensor={"rate": 10, "position_noise": 0.02}, tracker={"rate": 10})
        frames = SimulatedSensor.from_scene(scene, rng=sensor_rng(seed)).frames(6.0)
        s = score_run(scene, frames, "ukf", horizons=(0.5,), query_every=100.0)["obs"]
        for t, v in s.nees.items():
            by_t_nees.setdefault(t, []).append(v)
        for t, v in s.nis.items():
            by_t_nis.setdefault(t, []).append(v)
    for by_t, dim in ((by_t_nees, 8), (by_t_nis, 3)):
        keys = [t for t in by_t if len(by_t[t]) == runs]
        avgs = np.array([np.mean(by_t[t]) for t in keys])
        lo, hi = chi2_band(dim, runs)
        # the time mean of the run-averaged values lies in the band of an average over `runs`
        # chi-square(dim) values, and most individual steps do too
        assert lo <= avgs.mean() <= hi, (dim, avgs.mean(), lo, hi)
        assert np.mean((avgs >= lo) & (avgs <= hi)) > 0.6   # eq. 16's step-wise noise is a bit conservative
        # and the time mean is within a tight band of its own (steps assumed independent)
        lo_t, hi_t = chi2_band(dim, runs * len(keys), p=0.999)
        assert avgs.mean() > 0.85 * lo_t and avgs.mean() < 1.15 * hi_t


def test_cv_kf_baseline_and_scene_tracker_with_static_obstacles():
    v = np.array([0.3, -0.2, 0.0])
    static = {"name": "wall", "shape": "box", "size": [0.1, 0.5, 0.2], "position": [0.8, 0.0, 0.0],
              "motion": {"type": "static"}}
    scene = make_scene({"type": "linear", "velocity": v.tolist()}, sensor={"rate": 10, "position_noise": 0.01},
                       tracker={"cv_accel_noise": 0.05}, extra_obstacles=[static])
    frames = SimulatedSensor.from_scene(scene, rng=sensor_rng(0)).frames(5.0)
    st = SceneTracker(scene, method="cv").run(frames)
    assert set(st.tracks) == {"obs"} and isinstance(st.tracks["obs"], ConstantVelocityKF)
    np.testing.assert_allclose(st.tracks["obs"].kf.x[[1, 3, 5]], v, atol=0.02)
    hz = st.predict_horizon(1.0)
    assert set(hz) == {"obs", "wall"}
    np.testing.assert_allclose(hz["wall"].means[:, :3], np.tile([0.8, 0.0, 0.0], (10, 1)))
    assert np.all(hz["wall"].covs == 0)
    np.testing.assert_allclose(hz["obs"].means[-1, :3], scene.obstacles[0].pose(6.0)[:3, 3], atol=0.02)
    assert hz["obs"].poses().shape == (10, 4, 4)


def test_track_config_reads_the_known_dynamics_and_checks_settings():
    scene = make_scene(MANOEUVRE, sensor={"rate": 8, "position_noise": 0.03}, tracker={"rate": 16})
    cfg = track_config(scene.obstacles[0], scene.sensor, scene.tracker)
    assert cfg.time_constant == 0.5 and cfg.noise == (0.1, 0.6, 0.02)
    assert cfg.rate == 16 and cfg.obs_rate == 8 and cfg.step == pytest.approx(1 / 16)
    with pytest.raises(InputError, match="tracker.gate"):
        TrackConfig(gate=1.5)
    with pytest.raises(InputError, match="tracker.rate"):
        ObstacleUKF(TrackConfig(rate=0.0))


def test_track_cli_runs_on_a_shipped_scene(tmp_path, capsys):
    from fastron_ompl.cli.main import main

    png = tmp_path / "track.png"
    rc = main(["track", str(SCENES / "tracking_demo.yaml"), "--seconds", "4", "--seed", "1", "--png", str(png)])
    out = capsys.readouterr().out
    assert rc == 0
    assert png.is_file() and png.stat().st_size > 10_000
    for word in ("manoeuvring", "patrol", "ukf", "cv", "NIS", "NEES"):
        assert word in out
    # every consistency flag printed is one the legend below the table explains
    table, legend = out.split("RMSE@f_P  error")
    flags = set(re.findall(r"\] (in|OUT low|OUT high)", table))
    assert flags and all(f'"{f}"' in legend for f in flags), (flags, legend)
    assert "rejected/injected" in legend and "all rejected" in legend
    assert main(["track", str(SCENES / "planar_2dof.yaml"), "--seconds", "1"]) == 2   # nothing moves
    assert "no moving obstacle" in capsys.readouterr().err


def test_tracking_demo_scene_loads():
    scene = load_scene(SCENES / "tracking_demo.yaml")
    kinds = {o.name: o.motion.kind for o in scene.obstacles}
    assert kinds == {"manoeuvring": "setpoint", "patrol": "waypoints"}
    assert scene.tracker.rate > scene.sensor.rate
