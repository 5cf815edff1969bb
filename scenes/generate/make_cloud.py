"""Generate ``scenes/panda_cloud.npz`` and ``scenes/panda_cloud.yaml``: panda_clutter as a depth camera
above the table sees it, the shelf, cabinet and objects given ONLY as points; the table stays a box.

    .venv/bin/python scenes/generate/make_cloud.py [--seed 0]

A pinhole camera (``WIDTH`` x ``HEIGHT`` pixels, ``HFOV``) at ``CAMERA`` looking at ``LOOK_AT`` casts
one ray per pixel against the box, sphere and cylinder obstacles of panda_clutter.yaml; each first
hit is a point on a visible surface. What a structured-light / stereo depth camera does to that,
with one seeded ``numpy.random.Generator``:

* depth noise along the ray, std-dev ``0.0012 + 0.0019 (z - 0.4)^2`` m at depth z (the usual
  Kinect-style model);
* shadows: a point the projector (``BASELINE`` to the camera's right) cannot see is missing;
* grazing surfaces drop out (probability rising to 0.8 as the incidence angle passes 75 deg);
* ``N_HOLES`` elliptical holes (specular / dark patches) and 3 % random pixel dropout.

The table's own points are removed as a plane fit would (within ``PLANE_BAND`` of its top), as is
anything outside the table's area. The points are written as float32 (world frame, which is the
cloud obstacle's frame).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fastron_ompl.world.scene import load_scene

HERE = Path(__file__).resolve().parent
SCENES = HERE.parent
CAMERA = np.array([-0.15, -0.35, 1.25])
LOOK_AT = np.array([0.6, 0.0, 0.3])
WIDTH, HEIGHT, HFOV = 360, 270, np.deg2rad(66.0)
BASELINE = 0.075         # m, projector offset along the image x axis
N_HOLES = 14
PLANE_BAND = 0.008       # m above the table top removed as "table"
POINT_RADIUS = 0.005     # m, about the pixel footprint at 1.2 m


def camera_rays():
    """Unit ray directions (H*W, 3) in the world and the camera axes (right, down, forward)."""
    fwd = LOOK_AT - CAMERA
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    f = 0.5 * WIDTH / np.tan(0.5 * HFOV)
    u, v = np.meshgrid(np.arange(WIDTH) + 0.5 - 0.5 * WIDTH, np.arange(HEIGHT) + 0.5 - 0.5 * HEIGHT)
    d = (u.reshape(-1, 1) * right + v.reshape(-1, 1) * down + f * fwd) / f
    return d / np.linalg.norm(d, axis=1, keepdims=True), (right, down, fwd)


def ray_hits(o, D, obstacles):
    """First hit along rays from ``o`` (3,) or (M, 3) with directions ``D`` (M, 3): range (M,) (inf: none)
    and the surface normal (M, 3) there."""
    M = len(D)
    O = np.broadcast_to(o, (M, 3))
    best = np.full(M, np.inf)
    normal = np.zeros((M, 3))
    eps = 1e-9
    for ob in obstacles:
        T = ob.pose0
        R, c = T[:3, :3], T[:3, 3]
        ol, dl = (O - c) @ R, D @ R
        t = np.full(M, np.inf)
        nl = np.zeros((M, 3))
        if ob.shape == "box":
            h = 0.5 * np.asarray(ob.dims["size"])
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (-h - ol) / dl, (h - ol) / dl
            lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
            lo = np.where(np.isnan(lo), -np.inf, lo)
            hi = np.where(np.isnan(hi), np.inf, hi)
            tmin, tmax = lo.max(axis=1), hi.min(axis=1)
            ok = (tmax >= np.maximum(tmin, 0)) & (tmin > eps)
            t[ok] = tmin[ok]
            ax = lo.argmax(axis=1)
            nl[np.arange(M), ax] = -np.sign(dl[np.arange(M), ax])
        elif ob.shape == "sphere":
            r = ob.dims["radius"]
            b = np.einsum("ij,ij->i", ol, dl)
            disc = b * b - (np.einsum("ij,ij->i", ol, ol) - r * r)
            ok = disc >= 0
            tt = -b - np.sqrt(np.where(ok, disc, 0))
            ok &= tt > eps
            t[ok] = tt[ok]
            nl = (ol + t[:, None] * dl) / r
        elif ob.shape == "cylinder":
            r, hl = ob.dims["radius"], 0.5 * ob.dims["length"]
            a = dl[:, 0] ** 2 + dl[:, 1] ** 2
            b = ol[:, 0] * dl[:, 0] + ol[:, 1] * dl[:, 1]
            cc = ol[:, 0] ** 2 + ol[:, 1] ** 2 - r * r
            disc = b * b - a * cc
            with np.errstate(divide="ignore", invalid="ignore"):
                ts = (-b - np.sqrt(np.where(disc >= 0, disc, 0))) / a
            zs = ol[:, 2] + ts * dl[:, 2]
            side = (disc >= 0) & (a > 1e-12) & (ts > eps) & (np.abs(zs) <= hl)
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (np.sign(ol[:, 2]) * hl - ol[:, 2]) / dl[:, 2]
            pc = ol + tc[:, None] * dl
            cap = (np.abs(ol[:, 2]) > hl) & (tc > eps) & (pc[:, 0] ** 2 + pc[:, 1] ** 2 <= r * r)
            t[side] = ts[side]
            sel = cap & (~side | (tc < t))
            t[sel] = tc[sel]
            p = ol + np.where(np.isfinite(t), t, 0)[:, None] * dl
            nl = np.column_stack([p[:, 0] / r, p[:, 1] / r, np.zeros(M)])
            nl[sel] = np.column_stack([np.zeros(sel.sum()), np.zeros(sel.sum()), np.sign(ol[sel, 2])])
        else:
            raise ValueError(f"make_cloud: cannot ray-cast shape {ob.shape!r}")
        closer = t < best
        best[closer] = t[closer]
        normal[closer] = nl[closer] @ R.T
    return best, normal


def render(scene, rng):
    D, (right, down, fwd) = camera_rays()
    t, n = ray_hits(CAMERA, D, scene.obstacles)
    hit = np.isfinite(t)
    P = CAMERA + t[:, None] * D
    names = [o.name for o in scene.obstacles]
    table = scene.obstacles[names.index("table")]
    top = table.pose0[2, 3] + 0.5 * table.dims["size"][2]
    # shadows: the projector must see the point too (a ray back from it stops short of the point)
    proj = CAMERA + BASELINE * right
    to_p = P[hit] - proj
    dist = np.linalg.norm(to_p, axis=1)
    lit = np.zeros(len(D), dtype=bool)
    lit[hit] = ray_hits(proj, to_p / dist[:, None], scene.obstacles)[0] >= dist - 2e-3
    # grazing incidence drops out
    cos = np.abs(np.einsum("ij,ij->i", n, D))
    graze = rng.random(len(D)) < np.clip((0.26 - cos) / 0.26, 0, 1) * 0.8
    # holes in the image and random pixel dropout
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    u, v = u.reshape(-1), v.reshape(-1)
    holes = np.zeros(len(D), dtype=bool)
    for _ in range(N_HOLES):
        cu, cv = rng.uniform(0, WIDTH), rng.uniform(0, HEIGHT)
        a, b = rng.uniform(5, 22, 2)
        ang = rng.uniform(0, np.pi)
        du, dv = u - cu, v - cv
        x, y = du * np.cos(ang) + dv * np.sin(ang), -du * np.sin(ang) + dv * np.cos(ang)
        holes |= (x / a) ** 2 + (y / b) ** 2 <= 1
    drop = rng.random(len(D)) < 0.03
    # depth noise along the ray (z = depth along the optical axis)
    z = t * (D @ fwd)
    sigma = 0.0012 + 0.0019 * (np.where(hit, z, 0) - 0.4) ** 2
    P = CAMERA + (t + sigma * rng.standard_normal(len(D)))[:, None] * D
    keep = hit & lit & ~graze & ~holes & ~drop
    # the table plane and anything off the table's area go, as a plane fit and a crop box would
    h = 0.5 * table.dims["size"]
    c = table.pose0[:3, 3]
    keep &= (P[:, 2] > top + PLANE_BAND) & (np.abs(P[:, 0] - c[0]) <= h[0]) & (np.abs(P[:, 1] - c[1]) <= h[1])
    stats = {"rays": len(D), "hits": int(hit.sum()), "shadowed": int((hit & ~lit).sum()),
             "grazing": int((hit & graze).sum()), "holes": int((hit & holes).sum()), "kept": int(keep.sum())}
    return P[keep].astype(np.float32), stats


def write_yaml(base_path: Path, out: Path, npz_name: str, n: int, seed: int):
    import yaml

    base = yaml.safe_load(base_path.read_text())
    table = next(o for o in base["obstacles"] if o["name"] == "table")
    flow = lambda d: yaml.safe_dump(d, default_flow_style=True, sort_keys=False, width=1000).strip()  # noqa: E731
    lines = [
        f"# GENERATED by scenes/generate/make_cloud.py --seed {seed}; edit the script, not this file.",
        "# panda_clutter as a depth camera above the table sees it: the shelf, cabinet and objects are ONLY a",
        f"# point cloud ({n} points in {npz_name}, world frame, each a ball of point_radius), with depth",
        "# noise, projector shadows, grazing-angle dropout and holes; the table stays a box. Start and goal",
        "# are panda_shelf's.",
        "name: panda_cloud",
        f"seed: {base.get('seed', 0)}",
        "robot:",
        "  name: panda",
        "obstacles:",
        f"  - {flow(table)}",
        f"  - {flow({'name': 'cloud', 'shape': 'points', 'file': npz_name, 'point_radius': POINT_RADIUS})}",
        "problem:",
        f"  start: {flow(base['problem']['start'])}",
        f"  goal: {flow(base['problem']['goal'])}",
        "model:",
    ]
    lines += [f"  {k}: {v}" for k, v in base["model"].items()]
    out.write_text("\n".join(lines) + "\n")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene", default=str(SCENES / "panda_clutter.yaml"))
    p.add_argument("--out", default=str(SCENES / "panda_cloud.yaml"))
    args = p.parse_args(argv)
    scene = load_scene(args.scene)
    points, stats = render(scene, np.random.default_rng(args.seed))
    out = Path(args.out)
    npz = out.with_suffix(".npz")
    np.savez_compressed(npz, points=points, camera=CAMERA.astype(np.float32), look_at=LOOK_AT.astype(np.float32))
    write_yaml(Path(args.scene), out, npz.name, len(points), args.seed)
    print(f"{len(points)} points ({npz.stat().st_size / 1e3:.0f} kB) -> {npz}, {out}; {stats}")


if __name__ == "__main__":
    main()
