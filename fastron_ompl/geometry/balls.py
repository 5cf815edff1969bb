"""Conservative ball covers of a robot's collision geometry, the common ground of the ball-based checks.

Every collision primitive of the arm is covered by a chain of balls on its long axis (spacing at most
``ball_spacing``; the radius grows by the chord half-gap, so the chain contains the primitive); a
mesh by its cached cover (:mod:`fastron_ompl.geometry.mesh_cover`). The workspace model
(:mod:`fastron_ompl.models.workspace`), the exact ball checker (:mod:`fastron_ompl.geometry.exact_balls`)
and the tracked distance field all check these same balls.
"""
from __future__ import annotations

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.mesh_cover import group_cover, mesh_cover, primitive_mesh, tight_cover
from fastron_ompl.geometry.robot import mesh_triangles

RADIUS_STEP = 5e-4   # ball radii are rounded up to this (m), so near-equal radii share a model
MESH_MAX_BALLS = 24       # balls per collision mesh at most (query cost grows with the ball count)
MESH_RADIUS_STEP = 0.005  # m: mesh balls' radii rounded up to this (fewer radii, fewer models)
# radii of a tight mesh cover, in units of its tolerance: one ladder for every link (one model per radius)
TIGHT_RADII = (1.0, 1.5, 2.25, 3.4, 5.0, 7.6, 11.4)


def ball_chain(robot, spacing: float):
    """Balls covering the robot's moving primitives: ``(joints, offsets, radii)`` (see
    :func:`cover_primitives`; the fixed base, joint 0, is left out)."""
    return cover_primitives([p for p in robot.primitives if p.joint != 0], spacing)


def cover_primitives(primitives, spacing: float):
    """Balls covering ``primitives`` (robot primitives): ``(joints, offsets, radii)``, each centre
    in its primitive's joint frame.

    Sphere: itself. Cylinder / capsule: balls on the axis from end to end, ``n >= 2`` at gap
    ``s <= spacing``, radius ``sqrt(r^2 + (s/2)^2)`` (covers the cylinder between two balls and its
    end discs). Box: the same along its longest edge, with the cross-section's half-diagonal as
    ``r``. Balls inside another ball of the same link are dropped (the end spheres of the Panda's
    capsules). Radii are rounded up to :data:`RADIUS_STEP`. Mesh: its cached conservative cover
    (:func:`mesh_ball_cover`).
    """
    joints, offsets, radii, _ = _ball_cover(primitives, spacing)
    return joints, offsets, radii


def mesh_ball_cover(p, spacing: float):
    """The :class:`~fastron_ompl.geometry.mesh_cover.MeshCover` of mesh primitive ``p`` used by the ball
    chains: pieces of at most ``spacing / 2``, slabs of ``1.5 * spacing``, at most
    :data:`MESH_MAX_BALLS` balls, radii in steps of :data:`MESH_RADIUS_STEP`."""
    return mesh_cover(p.dims["vertices"], lambda: mesh_triangles(p), tolerance=0.5 * spacing, slab=1.5 * spacing,
                      max_balls=MESH_MAX_BALLS, radius_step=MESH_RADIUS_STEP, path=p.dims.get("path"))


def mesh_tight_cover(p, tolerance: float):
    """The :func:`~fastron_ompl.mesh_cover.tight_cover` of primitive ``p`` (a mesh, or a box or
    cylinder as its enclosing triangle mesh): every ball within ``tolerance`` of the solid, radii
    from :data:`TIGHT_RADII` x ``tolerance``."""
    if p.shape == "mesh":
        V, T, path = p.dims["vertices"], (lambda: mesh_triangles(p)), p.dims.get("path")
    else:
        (V, T), path = primitive_mesh(p.shape, p.dims), None
    return tight_cover(V, T, tolerance, tolerance * np.array(TIGHT_RADII), max_edge=min(0.002, 0.5 * tolerance),
                       path=path)


def ball_tree(robot, spacing: float, mesh_tolerance: float, n_parents: int = MESH_MAX_BALLS):
    """A two-level ball cover of the robot's moving primitives: ``(joints, offsets, radii, parent)``
    (:func:`primitive_tree`; the fixed base, joint 0, is left out)."""
    return primitive_tree([p for p in robot.primitives if p.joint != 0], spacing, mesh_tolerance, n_parents)


def tight_leaves(primitives, spacing: float, mesh_tolerance: float):
    """The balls of :func:`primitive_tree` that decide, without its parents (which only prune):
    ``(joints, offsets, radii, tight)``, ``tight`` marking a tight cover's ball (within
    ``mesh_tolerance`` of its solid by construction; the rest are sphere and capsule chains).
    The exact ball checker's cover: grouping the parents is the costly part of the tree."""
    (j, o, r), parts = _tight_parts(primitives, spacing, mesh_tolerance)
    joints = np.concatenate([j] + [np.full(len(R), jt) for jt, _, R in parts]).astype(np.int64)
    offsets = np.vstack([o.reshape(-1, 3)] + [C for _, C, _ in parts])
    radii = np.concatenate([r] + [R for _, _, R in parts])
    return joints, offsets, radii, np.arange(len(radii)) >= len(r)


def _tight_parts(primitives, spacing: float, mesh_tolerance: float):
    """The chains of the spheres and capsules ``(joints, offsets, radii)``, and per mesh, box and
    cylinder its tight cover ``(joint, centres in the joint frame, radii)``."""
    if not (np.isfinite(mesh_tolerance) and mesh_tolerance > 0):
        raise InputError(f"mesh_tolerance: expected a distance > 0 in metres, got {mesh_tolerance}")
    # boxes and cylinders too (their chains' end balls reach a radius beyond the end faces):
    # tight covers of their triangle meshes; spheres and capsules keep their chains
    tight = [p for p in primitives if p.shape in ("mesh", "box", "cylinder")]
    j, o, r, _ = _ball_cover([p for p in primitives if p.shape not in ("mesh", "box", "cylinder")], spacing)
    parts = []
    for p in tight:
        cov = mesh_tight_cover(p, mesh_tolerance)
        parts.append((p.joint, cov.centres @ p.placement[:3, :3].T + p.placement[:3, 3], cov.radii))
    return (j, o, r), parts


def primitive_tree(primitives, spacing: float, mesh_tolerance: float, n_parents: int = MESH_MAX_BALLS):
    """A two-level ball cover of robot ``primitives``: ``(joints, offsets, radii, parent)``.

    Spheres and capsules: their chains (:func:`cover_primitives`), leaves. Meshes, boxes and
    cylinders: their tight cover (:func:`mesh_tight_cover`, every ball within ``mesh_tolerance`` of
    the solid) as children, grouped in at most ``n_parents`` parent balls each, each holding its children
    (:func:`~fastron_ompl.mesh_cover.group_cover`). Top balls (``parent == -1``) come first, then the
    children, grouped by parent. A query visits a parent's children only where the parent is
    predicted to collide, so the tight cover costs little more than the coarse one far from obstacles."""
    (j, o, r), parts = _tight_parts(primitives, spacing, mesh_tolerance)
    top = [(int(a), b, float(c)) for a, b, c in zip(j, o, r)]
    kids = []    # (joint, offset, radius, top index)
    for joint, C, radii in parts:
        pc, pr, grp = group_cover(C, radii, n_parents, MESH_RADIUS_STEP)
        base = len(top)
        top += [(joint, pc[k], float(pr[k])) for k in range(len(pr))]
        kids += [(joint, C[i], float(radii[i]), base + int(grp[i])) for i in range(len(C))]
    kids.sort(key=lambda b: b[3])
    balls = top + [b[:3] for b in kids]
    joints = np.array([b[0] for b in balls], dtype=np.int64)
    offsets = np.array([b[1] for b in balls], dtype=float).reshape(-1, 3)
    # children keep their ladder radii (shared by every mesh already; rounding up would break both
    # the tolerance and the parents' hold on them)
    radii = np.array([np.ceil(b[2] / RADIUS_STEP - 1e-6) * RADIUS_STEP for b in top] + [b[2] for b in kids])
    parent = np.array([-1] * len(top) + [b[3] for b in kids], dtype=np.int64)
    return joints, offsets, radii, parent


def _robot_cover(robot, spacing: float):
    """Every primitive of ``robot`` covered, the fixed base included, with each ball's primitive
    index into ``robot.primitives`` (for self-collision: a ball stays unless its own primitive's
    ball holds it)."""
    return _ball_cover(robot.primitives, spacing, per_primitive=True)


def _ball_cover(primitives, spacing: float, per_primitive: bool = False):
    """:func:`cover_primitives` plus the index into ``primitives`` of every ball's primitive
    (``per_primitive``: a ball is dropped only when a ball of its own primitive holds it)."""
    if not (np.isfinite(spacing) and spacing > 0):
        raise InputError(f"ball_spacing: expected a distance > 0 in metres, got {spacing}")
    balls = []   # (joint, centre in joint frame, radius, primitive)
    for gi, p in enumerate(primitives):
        c, R = p.placement[:3, 3], p.placement[:3, :3]
        if p.shape == "mesh":
            cover = mesh_ball_cover(p, spacing)
            for cc, rr in zip(cover.centres, cover.radii):
                balls.append((p.joint, c + R @ cc, float(rr), gi))
            continue
        if p.shape == "sphere":
            balls.append((p.joint, c, p.dims["radius"], gi))
            continue
        if p.shape in ("cylinder", "capsule"):
            axis, length, r = R[:, 2], p.dims["length"], p.dims["radius"]
        else:  # box
            size = np.asarray(p.dims["size"], dtype=float)
            k = int(np.argmax(size))
            axis, length = R[:, k], size[k]
            r = 0.5 * float(np.linalg.norm(np.delete(size, k)))
        n = max(2, int(np.ceil(length / spacing - 1e-9)) + 1)
        gap = length / (n - 1)
        rho = float(np.hypot(r, gap / 2))
        for t in np.linspace(-length / 2, length / 2, n):
            balls.append((p.joint, c + t * axis, rho, gi))
    keep = []
    for i, (ji, ci, ri, pi) in enumerate(balls):
        # for self-collision a ball stays unless a ball of its own primitive holds it
        inside = any(j != i and jj == ji and (not per_primitive or pj == pi)
                     and np.linalg.norm(ci - cj) + ri <= rj + 1e-9 and (ri < rj or j < i)
                     for j, (jj, cj, rj, pj) in enumerate(balls))
        if not inside:
            keep.append(i)
    joints = np.array([balls[i][0] for i in keep], dtype=np.int64)
    offsets = np.array([balls[i][1] for i in keep], dtype=float).reshape(-1, 3)
    radii = np.array([np.ceil(balls[i][2] / RADIUS_STEP - 1e-6) * RADIUS_STEP for i in keep])
    prims = np.array([balls[i][3] for i in keep], dtype=np.int64)
    return joints, offsets, radii, prims


def reach_box(robot, joint: int, offset) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box certain to contain the point ``offset`` (frame ``joint``) in every
    configuration: centred on the first moving joint's origin (fixed in the world), half-width the
    sum of the link translations below it plus prismatic travel plus ``|offset|``."""
    chain = robot.ancestors[joint]          # from the base's child (its placement is in the world) out
    centre = robot._M_t[chain[0]]
    rho = float(np.linalg.norm(offset))
    for i in chain[1:]:
        rho += float(np.linalg.norm(robot._M_t[i]))
    for i in chain:
        if robot._kind[i][0] == "P":
            k = robot._idx_q[i]
            rho += max(abs(robot.lower[k]), abs(robot.upper[k]))
    return centre - rho, centre + rho
