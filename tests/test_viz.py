"""Visualisation: meshcat drawing, self-contained HTML, episode animation, 2-D figure, headless Chromium.

Real meshcat server (127.0.0.1), real pinocchio visualiser, real Chromium (skipped only when no
Chromium binary exists). Drawing commands are checked by decoding what the static HTML carries.
"""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import socket
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest
import umsgpack

from fastron_ompl.cli.main import main as cli_main
from fastron_ompl.errors import InputError
from fastron_ompl.viz import colors
from fastron_ompl.viz.browser import find_chromium, screenshot
from fastron_ompl.viz.episode import Episode, Replan, draw_episode, episode_from_path, write_episode_html
from fastron_ompl.viz.html import external_references, write_html
from fastron_ompl.viz.meshcat_view import MeshcatView, densify, ellipsoid_transform, tool_positions
from fastron_ompl.viz.server import MeshcatServer
from fastron_ompl.world.scene import scenes_dir

# Rendered figures stay in pytest's tmp_path (nothing is written into the checkout); set
# FASTRON_TEST_ARTIFACTS=DIR to get a copy of them in DIR to look at after the run.
ARTIFACTS = os.environ.get("FASTRON_TEST_ARTIFACTS")


def commands(page: str) -> list[dict]:
    """Decode the drawing commands a meshcat static page replays (base64 msgpack data URLs)."""
    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', page)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def object_color(cmd) -> int:
    return cmd["object"]["materials"][0]["color"]


def keep(path: Path) -> None:
    """Copy a test artifact to $FASTRON_TEST_ARTIFACTS, if set, to look at after the run."""
    if ARTIFACTS:
        Path(ARTIFACTS).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(ARTIFACTS) / path.name)


def panda_episode(scene, robot, gt):
    """A shipped Panda episode: start -> a waypoint -> goal, coloured by the ground-truth checker
    (one stretch of the straight line to the goal passes through the shelf: P = 1 there)."""
    mid = 0.5 * (scene.start + scene.goal) + np.array([0, -0.3, 0, 0.3, 0, 0, 0])
    path = np.vstack([scene.start, mid, scene.goal])
    Q, _ = densify(path)
    p = gt.collides(Q).astype(float)
    return episode_from_path(scene, robot, path, p, p_max=0.05, title="panda_shelf"), Q, p


@pytest.fixture(scope="module")
def panda_html(panda, tmp_path_factory):
    scene, robot, gt = panda
    ep, Q, p = panda_episode(scene, robot, gt)
    out = tmp_path_factory.mktemp("viz") / "panda_episode.html"
    write_episode_html(ep, scene.obstacles, robot, out)
    return out, Q, p


# ----------------------------------------------------------------------------- server

def test_server_is_local_and_shut_down():
    with MeshcatServer() as server:
        for url in (server.zmq_url, server.web_url):
            assert urlparse(url).hostname == "127.0.0.1"
        port = urlparse(server.web_url).port
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
        proc = server.proc
    assert proc.poll() is not None                      # the process is gone
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=2).close()


# ----------------------------------------------------------------------------- geometry helpers

def test_tool_point_is_the_planar_arm_tip(planar2):
    _, robot, _ = planar2
    X = tool_positions(robot, np.array([[0.0, 0.0], [np.pi / 2, 0.0], [0.0, np.pi / 2]]))
    np.testing.assert_allclose(X, [[0.9, 0, 0], [0, 0.9, 0], [0.5, 0.4, 0]], atol=1e-9)


def test_ellipsoid_is_two_sigma_along_the_principal_axes():
    R = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])
    cov = R @ np.diag([0.04, 0.01, 0.0025]) @ R.T
    radii, T = ellipsoid_transform([1, 2, 3], cov)
    np.testing.assert_allclose(sorted(radii), [0.1, 0.2, 0.4], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    # each axis (column) scaled by its radius maps the unit sphere onto the 2-sigma surface
    for k in range(3):
        v = T[:3, k] * radii[k]
        assert v @ np.linalg.solve(cov, v) == pytest.approx(4.0)


def test_probability_colours_split_at_p_max():
    p_max = 0.05
    c = colors.probability_rgb([0.0, 0.04, 0.06, 1.0], p_max)
    green = c[:, 1] - c[:, 0]
    assert green[0] > 0.3 and green[1] > 0 and green[2] < 0 and green[3] < -0.5
    assert colors.bar_position(p_max, p_max) == pytest.approx(0.5)
    with pytest.raises(InputError, match="p_max"):
        colors.probability_rgb([0.1], 1.5)


# ----------------------------------------------------------------------------- static HTML contents

def test_panda_html_is_self_contained_and_draws_everything(panda, panda_html):
    scene, robot, _ = panda
    out, Q, p = panda_html
    page = out.read_text()
    assert external_references(page) == []
    assert "MeshCat.Viewer" in page and len(page) > 500_000        # the JS bundle is inlined
    assert "<script src" not in page
    cmds = commands(page)
    objs = {c["path"]: c for c in cmds if c["type"] == "set_object"}
    for g in robot.geom_model.geometryObjects:                     # the robot, from pinocchio
        c = objs[f"/meshcat/robot/collisions/{g.name}"]
        assert object_color(c) == colors.to_hex_int(colors.ROBOT_RGBA)
    for o in scene.obstacles:
        assert f"/meshcat/obstacles/{o.name}/shape" in objs
    # one sphere per interpolated state, coloured by its probability
    states = [objs[f"/meshcat/paths/0/states/{i}"] for i in range(len(Q))]
    assert f"/meshcat/paths/0/states/{len(Q)}" not in objs
    expected = [colors.to_hex_int(c) for c in colors.probability_rgb(p, 0.05)]
    assert [object_color(c) for c in states] == expected
    assert 0 < p.sum() < len(p)                                    # both colours occur
    assert sum(k.startswith("/meshcat/paths/0/ghosts/") for k in objs) == 3 * len(robot.geom_model.geometryObjects)
    assert "/meshcat/paths/0/trace" in objs
    # the legend with the p_max mark
    assert "p_max = 0.05" in page and 'id="fastron-colorbar"' in page


def test_episode_animation_switches_paths_at_each_replan(planar2, tmp_path):
    scene, robot, gt = planar2
    times = np.linspace(0.0, 2.0, 21)
    q = np.stack([np.linspace(scene.start[j], scene.goal[j], len(times)) for j in range(2)], axis=1)
    poses = {o.name: np.stack([o.pose(t) for t in times]) for o in scene.obstacles}
    poses["rectangle"][:, 1, 3] += np.linspace(0, 0.2, len(times))          # make it move
    rp = [Replan(0.0, np.vstack([scene.start, scene.goal]), np.array([0.0, 0.5])),
          Replan(1.0, np.vstack([q[10], scene.goal]), None)]
    ep = Episode(times=times, q=q, obstacle_poses=poses, replans=rp, p_max=0.1, title="two plans")
    with MeshcatServer() as server:
        vis = server.visualizer()
        view = MeshcatView(vis, robot)
        draw_episode(view, ep, scene.obstacles, fps=10)
        page = write_html(vis, tmp_path / "ep.html")
        page = page.read_text()
    anim = [c for c in commands(page) if c["type"] == "set_animation"]
    assert len(anim) == 1
    clips = {a["path"]: a["clip"] for a in anim[0]["animations"]}
    link2 = clips["/meshcat/robot/collisions/link2_0"]
    pos = {t["name"]: t for t in link2["tracks"]}[".position"]["keys"]
    assert len(pos) == len(times) and link2["fps"] == 10
    np.testing.assert_allclose(pos[-1]["value"], robot.pin_primitive_poses(q[-1])[1][:3, 3], atol=1e-6)
    box = {t["name"]: t for t in clips["/meshcat/obstacles/rectangle"]["tracks"]}[".position"]["keys"]
    assert box[-1]["value"][1] - box[0]["value"][1] == pytest.approx(0.2)
    for k, on in ((0, lambda f: f < 10), (1, lambda f: f >= 10)):
        vis_keys = {t["name"]: t for t in clips[f"/meshcat/paths/{k}"]["tracks"]}[".visible"]["keys"]
        assert [kk["value"] for kk in vis_keys] == [on(kk["time"]) for kk in vis_keys]
    with pytest.raises(InputError, match="episode.q"):
        Episode(times=times, q=q[:-1]).check(robot)
    with pytest.raises(InputError, match="obstacle_poses"):
        Episode(times=times, q=q, obstacle_poses={"rectangle": poses["rectangle"][:3]}).check(robot)


def _in_view(page: str, points: np.ndarray, aspect: float = 1000 / 700) -> np.ndarray:
    """Where ``points`` (world) land in the written view: (N, 2) in units of the half-height of
    meshcat's 75 deg view (|y| <= 1 is on screen; |x| <= aspect for a window that wide)."""
    cmds = {c["path"]: c for c in commands(page) if c["type"] in ("set_transform", "set_property")
            and c["path"] in ("/meshcat", "/Cameras/default/rotated/<object>")}
    shift = np.asarray(cmds["/meshcat"]["matrix"], dtype=float).reshape(4, 4).T[:3, 3]
    p = np.asarray(cmds["/Cameras/default/rotated/<object>"]["value"], dtype=float)
    eye = np.array([p[0], -p[2], p[1]])               # meshcat's y-up camera frame back to z up
    fwd = -eye / np.linalg.norm(eye)                  # the orbit controls look at the viewer's origin
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    v = points + shift - eye
    depth = v @ fwd
    assert np.all(depth > 0)
    return np.stack([v @ right, v @ up], axis=1) / (depth[:, None] * np.tan(np.radians(37.5)))


@pytest.mark.parametrize("name", ["planar_2dof", "planar_2dof_crossing"])
def test_planar_view_frames_the_whole_path_and_the_legend_lists_the_obstacles_there_are(name, tmp_path):
    """Written HTML, read back: every state of the path (the tool tip) and the arm's base lie inside
    a 1000x700 view, shifted right (the legend sits at the top left); the legend names only the
    kinds of obstacle the scene has (planar_2dof: static only; the crossing: moving only)."""
    from fastron_ompl.world.scene import load_scene

    scene = load_scene(scenes_dir() / f"{name}.yaml")
    robot = scene.build_robot()
    path = np.vstack([scene.start, 0.5 * (scene.start + scene.goal) + [0.6, -0.4], scene.goal])
    ep = episode_from_path(scene, robot, path, None, p_max=0.05, title=name)
    out = write_episode_html(ep, scene.obstacles, robot, tmp_path / "v.html")
    page = out.read_text()
    Qd, _ = densify(path)
    xy = _in_view(page, np.vstack([tool_positions(robot, Qd), np.zeros((1, 3))]))
    aspect = 1000 / 700
    assert np.all(np.abs(xy[:, 1]) < 0.95) and np.all(np.abs(xy[:, 0]) < 0.95 * aspect), xy
    assert np.median(xy[:, 0]) > 0                    # shifted right, away from the legend
    legend = page[page.index('id="fastron-legend"'):]
    static = any(not o.moving for o in scene.obstacles)
    assert ("static obstacle" in legend) == static and ("moving obstacle" in legend) == (not static)


def test_tracks_draw_observations_estimates_and_ellipsoids(tmp_path):
    from fastron_ompl.viz.tracks import scene_tracks
    from fastron_ompl.world.scene import load_scene

    scene = load_scene(scenes_dir() / "tracking_demo.yaml")
    robot = scene.build_robot()
    tracks = scene_tracks(scene, track_time=2.0, horizon=1.0)
    assert {t.name for t in tracks} == {"manoeuvring", "patrol"}
    for t in tracks:
        assert len(t.observations) > 10 and len(t.estimates) > 10 and len(t.horizon_means) >= 10
        # the 2-sigma ellipsoids grow along the horizon
        r0 = ellipsoid_transform(t.horizon_means[0], t.horizon_covs[0])[0]
        r1 = ellipsoid_transform(t.horizon_means[-1], t.horizon_covs[-1])[0]
        assert r1[:2].max() > r0[:2].max()
    with MeshcatServer() as server:
        vis = server.visualizer()
        MeshcatView(vis, robot).draw_tracks(tracks)
        page = write_html(vis, tmp_path / "tracks.html").read_text()
    paths = {c["path"] for c in commands(page) if c["type"] == "set_object"}
    for name in ("manoeuvring", "patrol"):
        assert f"/meshcat/tracks/{name}/observations" in paths
        assert f"/meshcat/tracks/{name}/estimate" in paths
        assert sum(p.startswith(f"/meshcat/tracks/{name}/horizon/") for p in paths) >= 5


# ----------------------------------------------------------------------------- CLI and 2-D figure

def test_cli_writes_html_and_2d_figure(tmp_path, capsys):
    from PIL import Image

    model = tmp_path / "p2.npz"
    res = tmp_path / "p2_path.json"
    assert cli_main(["plan", "planar_2dof", "--model-file", str(model), "--out", str(res), "--quiet"]) == 0
    html, png = tmp_path / "planar_2dof.html", tmp_path / "planar_2dof_cspace.png"
    assert cli_main(["viz", str(res), "--model-file", str(model), "--html", str(html), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "self-contained" in out
    page = html.read_text()
    assert external_references(page) == []
    n_states = len(densify(np.array(json.loads(res.read_text())["path"]))[0])
    assert f"/meshcat/paths/0/states/{n_states - 1}" in {c["path"] for c in commands(page)}
    img = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    assert img.shape[0] > 400 and img.std() > 20
    keep(png)


def test_figure_has_boundary_support_shift_and_coloured_path(planar2):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.collections import LineCollection

    from fastron_ompl.models.training import train_model
    from fastron_ompl.viz.figure2d import plot_cspace

    scene, robot, gt = planar2
    model = train_model(scene.model, robot, gt, np.random.default_rng(3))
    S = model.support_configurations()[:10]
    shifted = (S, np.clip(S + 0.1, robot.lower, robot.upper))
    path = np.vstack([scene.start, [0.4, 1.0], scene.goal])
    fig = plot_cspace(robot, model, path, p_max=0.05, checker=gt, shifted=shifted, resolution=60)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("decision boundary" in s for s in labels)
    assert any("IK-shifted support (10)" in s for s in labels)
    assert any(s.startswith("support, collision") for s in labels)
    assert any("true C-obstacle" in s for s in labels)
    lc = [c for c in ax.collections if isinstance(c, LineCollection) and len(c.get_segments()) > 10]
    Qd, _ = densify(path, 0.02)
    p = model.collision_probability(Qd)
    want = colors.probability_rgb(np.maximum(p[:-1], p[1:]), 0.05)
    assert any(np.allclose(c.get_colors()[:, :3], want) for c in lc)
    matplotlib.pyplot.close(fig)


def test_cli_errors_name_the_problem(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"scene": "planar_2dof"}))
    assert cli_main(["viz", str(bad), "--html", str(tmp_path / "x.html")]) == 2
    assert "no 'path'" in capsys.readouterr().err
    assert cli_main(["viz", "planar_2dof"]) == 2
    assert "nothing to do" in capsys.readouterr().err


# ----------------------------------------------------------------------------- headless Chromium

def violet_pixels(png: Path) -> np.ndarray:
    """Mask of the pixels in the robot's colour."""
    from PIL import Image

    hsv = np.asarray(Image.open(png).convert("RGB").convert("HSV"), dtype=float)
    hue = hsv[..., 0] * 360.0 / 255.0
    return (np.abs(hue - colors.ROBOT_HUE) < 18) & (hsv[..., 1] > 90) & (hsv[..., 2] > 50)


@pytest.mark.slow
def test_browser_renders_panda_episode(panda, panda_html, tmp_path):
    from PIL import Image

    if find_chromium() is None:
        pytest.skip("chromium not installed (.ci/run installs Debian's chromium with apt)")
    scene, robot, gt = panda
    out, _, _ = panda_html
    png = screenshot(out, tmp_path / "panda_episode.png", size=(1000, 700))
    keep(png)
    img = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    assert img.shape[:2] == (700, 1000)
    assert img.std() > 20                                          # not blank
    with_robot = violet_pixels(png)
    # control: the same scene with the robot hidden shows (almost) no robot colour
    ep, _, _ = panda_episode(scene, robot, gt)
    with MeshcatServer() as server:
        vis = server.visualizer()
        draw_episode(MeshcatView(vis, robot), ep, scene.obstacles)
        vis["robot"].set_property("visible", False)
        write_html(vis, tmp_path / "no_robot.html")
    without = violet_pixels(screenshot(tmp_path / "no_robot.html", tmp_path / "no_robot.png", size=(1000, 700)))
    # the robot's pixels appear only when it is drawn (a few translucent red ghosts over the blue
    # background blend to violet in both: ~11 % of the robot's count at this framing)
    only_robot = int(np.sum(with_robot & ~without))
    assert only_robot > 3000, (only_robot, int(with_robot.sum()), int(without.sum()))
    assert without.sum() < 0.2 * with_robot.sum(), (int(with_robot.sum()), int(without.sum()))
