"""Conservative sphere covers of collision meshes, for the workspace model and the exact ball checker.

Every face of the mesh lies inside some ball of the cover (so every vertex does), which makes a
ball-based check conservative against coal on the mesh. How far the balls stick out is bounded per
ball: for a centre inside the solid at depth ``d`` (distance to the surface) the inscribed ball
``B(c, d)`` lies in the solid, so any point of ``B(c, r)`` is within ``r - d`` of the solid; for a
centre outside, within ``r + d``. ``bound`` is the largest of these over the balls, ``overapprox``
the largest distance from the union's boundary to the surface measured on sample points.

Construction (per mesh, in its geometry frame; DESIGN.md "Any arm"):

1. the triangles are bisected on their longest edge until no edge exceeds ``tolerance`` (the
   pieces tile the faces, so a ball holding a piece's three corners holds the piece: balls are convex);
2. the pieces are grouped in slabs of thickness ``slab`` along the mesh's principal axis (a chain of
   balls along the link, as for the primitives' ball chains); each group gets the smallest ball we
   find around its corners (Badoiu-Clarkson on their convex hull);
3. while some ball's bound exceeds ``tolerance`` and the mesh has fewer than ``max_balls`` balls,
   the worst ball's group is cut at the median plane of the principal axis that helps most, when
   that lowers the bound;
4. radii are rounded up to ``radius_step`` so that balls of many links share a radius (the
   workspace model trains one model per radius).

The depth ``d`` comes from a voxel inside test (surface voxels from dense samples, enclosed voxels
filled) and the distance to the nearest surface sample less the sampling bound. Covers are cached
under :func:`cache_dir`, keyed by a hash of the mesh file, its loaded vertices and the settings.

:func:`tight_cover` is the other construction, with the over-approximation bounded by a chosen
``tolerance`` ``e`` instead of a ball budget: a greedy set cover of dense surface samples by
candidate balls ``B(c, rho)`` whose radius is at most the centre's depth plus ``e`` (centres: the
enclosed voxels, and the samples themselves with ``rho <= e``), so every ball lies within ``e`` of
the solid. It takes hundreds of balls per link at ``e`` = 8 mm (flat faces with sharp rims need
small balls); the workspace model queries such a cover through a two-level tree
(:func:`group_cover`: a few parent balls per link, each holding its children).
Bulky links with sharp rims (the UR joint housings) get bounds of several centimetres at 24 balls;
the numbers per robot are in BENCHMARKS.md.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError

VERSION = 3
TIGHT_VERSION = 6    # of tight_cover's construction (part of its cache key)
VOXEL = 0.004        # m: largest voxel of the inside test (thinner walls need a finer one)


@dataclass
class MeshCover:
    """Balls ``(centres (K, 3), radii (K,))`` covering one mesh, in the mesh's frame, and how well."""

    centres: np.ndarray
    radii: np.ndarray
    tolerance: float          # target of the per-ball bound (m)
    bound: float              # largest per-ball bound r - d (centre inside, d: depth) or r + d (m)
    overapprox: float         # measured: largest distance from the union's boundary to the mesh (m)
    n_triangles: int


def cache_dir() -> Path:
    """Where covers are kept: ``$FASTRON_OMPL_CACHE/covers``, else ``~/.cache/fastron_ompl/covers``."""
    base = os.environ.get("FASTRON_OMPL_CACHE")
    root = Path(base) if base else Path.home() / ".cache" / "fastron_ompl"
    return root / "covers"


def mesh_cover(vertices, triangles, tolerance: float, slab: float, max_balls: int = 24,
               radius_step: float = 0.005, path: str | None = None, use_cache: bool = True) -> MeshCover:
    """The conservative cover of a triangle mesh (``triangles``: array (T, 3) or a callable returning
    it, called only when the cover is not cached): slabs of thickness ``slab`` along the principal
    axis, split while a ball's bound exceeds ``tolerance`` and the mesh has fewer than ``max_balls``;
    radii rounded up to ``radius_step``. ``path``: the mesh file, part of the cache key."""
    V = _check_vertices(vertices, tolerance)
    f = _cache_file(f"v{VERSION} tol={tolerance:.9g} slab={slab:.9g} max={int(max_balls)} step={radius_step:.9g}",
                    V, path)
    if use_cache and f.is_file():
        return _load(f)
    T = np.asarray(triangles() if callable(triangles) else triangles, dtype=np.int64)
    if T.ndim != 2 or T.shape[1] != 3 or T.min(initial=0) < 0 or T.max(initial=0) >= len(V):
        raise InputError(f"triangles: expected vertex indices (T, 3) below {len(V)}")
    cover = _build(V, T, float(tolerance), int(max_balls), float(slab), float(radius_step))
    if use_cache:
        _save(cover, f)
    return cover


def _check_vertices(vertices, tolerance) -> np.ndarray:
    V = np.ascontiguousarray(vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0 or not np.all(np.isfinite(V)):
        raise InputError(f"vertices: expected finite points (V, 3), got shape {V.shape}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"tolerance: expected a distance > 0 in metres, got {tolerance}")
    return V


def _cache_file(settings: str, V: np.ndarray, path) -> Path:
    """The cache entry of a cover: a hash of its construction settings, the loaded vertices and the
    mesh file's bytes."""
    key = hashlib.sha256()
    key.update(settings.encode())
    key.update(V.tobytes())
    if path is not None and Path(path).is_file():
        key.update(Path(path).read_bytes())
    return cache_dir() / f"{key.hexdigest()[:32]}.npz"


def _load(f: Path) -> MeshCover:
    z = np.load(f)
    return MeshCover(z["centres"], z["radii"], float(z["tolerance"]), float(z["bound"]), float(z["overapprox"]),
                     int(z["n_triangles"]))


def _save(cover: MeshCover, f: Path) -> None:
    """Written to a temporary file and renamed: a concurrent reader sees a whole entry or none."""
    f.parent.mkdir(parents=True, exist_ok=True)
    tmp = f.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, centres=cover.centres, radii=cover.radii, tolerance=cover.tolerance, bound=cover.bound,
             overapprox=cover.overapprox, n_triangles=cover.n_triangles)
    os.replace(tmp, f)


def tight_cover(vertices, triangles, tolerance: float, radii, max_edge: float = 0.002, path: str | None = None,
                use_cache: bool = True) -> MeshCover:
    """A conservative cover whose balls all lie within ``tolerance`` of the mesh's solid.

    The faces are bisected to pieces of edge at most ``max_edge``; their corners ``S`` are the
    samples (every surface point within ``h = max_edge / sqrt(3)`` of one). A candidate ball
    ``B(c, rho)`` covers a sample ``s`` when ``|s - c| <= rho - h``, so a ball that covers the sample
    nearest to a surface point holds that point: every face lies in the union. Candidates: centres of
    enclosed voxels with ``rho`` the largest of ``radii`` (ascending, shared by every mesh so that the
    workspace model trains one model per radius) not above ``depth + tolerance`` -- ``depth`` is a
    lower bound, the distance to the nearest sample less ``h``; deep ones thinned --, and samples with
    ``radii[0]`` (``<= tolerance``), one per cell small enough that every sample is covered by its
    cell's, so a cover always exists. Greedy set cover (lazy gains) picks the balls.
    ``bound`` = ``tolerance`` (each ball within it of the solid, by construction)."""
    V = _check_vertices(vertices, tolerance)
    lad = np.sort(np.asarray(radii, dtype=float).reshape(-1))
    h = float(max_edge) / np.sqrt(3.0)
    if len(lad) == 0 or not np.all(np.isfinite(lad)) or not (h < lad[0] <= tolerance):
        raise InputError(f"radii: expected ascending radii, the smallest in ({h:.4g}, tolerance={tolerance:.4g}] m")
    f = _cache_file(f"tight v{TIGHT_VERSION} tol={tolerance:.9g} edge={max_edge:.9g} radii={lad.tolist()}", V, path)
    if use_cache and f.is_file():
        return _load(f)
    T = np.asarray(triangles() if callable(triangles) else triangles, dtype=np.int64)
    if T.ndim != 2 or T.shape[1] != 3 or len(T) == 0 or T.min() < 0 or T.max() >= len(V):
        raise InputError(f"triangles: expected vertex indices (T, 3) below {len(V)}")
    cover = _build_tight(V, T, float(tolerance), lad, float(max_edge), h)
    if use_cache:
        _save(cover, f)
    return cover


def _build_tight(V, T, tol, lad, max_edge, h) -> MeshCover:
    import heapq

    from scipy import ndimage
    from scipy.spatial import cKDTree

    P = subdivide(V[T], max_edge)
    S = np.unique(np.round(P.reshape(-1, 3) / 1e-6).astype(np.int64), axis=0) * 1e-6
    h = h + 1e-6 * np.sqrt(3.0)                     # the rounding moves a sample by at most this
    tree = cKDTree(S)
    extent = float(np.max(V.max(axis=0) - V.min(axis=0)))
    g = max(min(VOXEL, extent / 40.0), 1e-4)
    lo = V.min(axis=0) - 2 * g
    shape = np.ceil((V.max(axis=0) + 2 * g - lo) / g).astype(int) + 1
    surf = np.zeros(shape, dtype=bool)
    k = np.floor((S - lo) / g).astype(int)
    surf[k[:, 0], k[:, 1], k[:, 2]] = True         # samples <= max_edge < g apart: a closed shell
    inside = ndimage.binary_fill_holes(surf) & ~surf
    C = lo + (np.argwhere(inside) + 0.5) * g
    depth = np.maximum(tree.query(C)[0] - h, 0.0) if len(C) else np.zeros(0)
    # deep centres thinned (lattice stride ~ depth / 4 voxels): a deep ball's neighbours cover
    # nearly the same samples, and their sets would fill the memory on a bulky solid (the Z1's gripper)
    ijk = np.argwhere(inside)
    stride = np.maximum(1, (depth / (4 * g)).astype(np.int64))
    keep = np.all(ijk % stride[:, None] == 0, axis=1)
    C, depth = C[keep], depth[keep]
    li = np.searchsorted(lad, depth + tol + 1e-12, side="right") - 1
    C, li = C[li >= 0], li[li >= 0]
    # surface centres: one sample per cell of side (radii[0] - h) / sqrt(3), so every sample has one
    # within radii[0] - h (a cover always exists) without a candidate per sample
    cell = 0.999 * (lad[0] - h) / np.sqrt(3.0)
    _, first = np.unique(np.floor((S - lo) / cell).astype(np.int64), axis=0, return_index=True)
    C = np.vstack([C, S[np.sort(first)]])
    li = np.concatenate([li, np.zeros(len(first), dtype=int)])
    sets: list[np.ndarray] = [np.zeros(0, dtype=np.int32)] * len(C)
    for L in np.unique(li):
        m = np.flatnonzero(li == L)
        for a, s in zip(m, tree.query_ball_point(C[m], lad[L] - h)):
            sets[int(a)] = np.asarray(s, dtype=np.int32)
    covered = np.zeros(len(S), dtype=bool)
    heap = [(-len(s), i) for i, s in enumerate(sets)]
    heapq.heapify(heap)
    chosen = []
    while heap:
        _, i = heapq.heappop(heap)
        gain = int(np.count_nonzero(~covered[sets[i]]))
        if gain == 0:
            continue
        if heap and gain < -heap[0][0]:            # lazy greedy: gains only shrink
            heapq.heappush(heap, (-gain, i))
            continue
        chosen.append(i)
        covered[sets[i]] = True
    if not covered.all():
        raise RuntimeError("tight cover: a sample is outside every ball (a bug)")
    Cc, rc = C[chosen], lad[li[chosen]]
    over = _overapprox(Cc, rc, tree, inside, lo, g, h)
    return MeshCover(np.ascontiguousarray(Cc), rc.astype(float), tol, tol, over, int(len(T)))


def primitive_mesh(shape: str, dims: dict, n: int = 64):
    """A closed triangle mesh ``(vertices, triangles)`` holding a box (``size``) or a cylinder
    (``radius``, ``length`` along z): the cylinder as the prism on the ``n``-gon circumscribing its
    section (reaching ``radius (1 / cos(pi / n) - 1)`` beyond it: 0.12 % at n = 64)."""
    if shape == "box":
        h = 0.5 * np.asarray(dims["size"], dtype=float)
        V = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) * h
        quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        return V, np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.int64)
    if shape == "cylinder":
        rho = float(dims["radius"]) / np.cos(np.pi / n)
        z = 0.5 * float(dims["length"])
        a = 2 * np.pi * np.arange(n) / n
        ring = np.stack([rho * np.cos(a), rho * np.sin(a)], axis=1)
        V = np.vstack([np.c_[ring, np.full(n, -z)], np.c_[ring, np.full(n, z)], [[0, 0, -z], [0, 0, z]]])
        k = np.arange(n)
        k1 = (k + 1) % n
        T = np.vstack([np.stack([k, k1, n + k1], 1), np.stack([k, n + k1, n + k], 1),
                       np.stack([np.full(n, 2 * n), k1, k], 1), np.stack([np.full(n, 2 * n + 1), n + k, n + k1], 1)])
        return V, T.astype(np.int64)
    raise InputError(f"shape: expected 'box' or 'cylinder' for a primitive mesh, got {shape!r}")


def group_cover(centres, radii, n_groups: int, radius_step: float, rng_seed: int = 0):
    """Parents of a two-level cover: the balls ``(centres, radii)`` clustered by k-means on their
    centres into at most ``n_groups`` groups; each parent is a ball holding all its children's balls
    (radius rounded up to ``radius_step``). Returns ``(parent centres (G, 3), parent radii (G,),
    group of each child (K,))``."""
    from scipy.cluster.vq import kmeans2

    C = np.asarray(centres, dtype=float)
    r = np.asarray(radii, dtype=float)
    n = int(min(n_groups, len(C)))
    if n <= 1:
        lab = np.zeros(len(C), dtype=int)
    else:
        _, lab = kmeans2(C, n, minit="++", seed=np.random.default_rng(rng_seed))
    groups = [np.flatnonzero(lab == k) for k in range(n) if np.any(lab == k)]
    pc, pr, out = [], [], np.empty(len(C), dtype=int)
    for k, ids in enumerate(groups):
        c = _enclosing_ball(np.vstack([C[ids] + r[ids, None] * s for s in _DIRS]))[0]
        rad = float(np.max(np.linalg.norm(C[ids] - c, axis=1) + r[ids]))
        pc.append(c)
        pr.append(np.ceil(rad / radius_step - 1e-9) * radius_step)
        out[ids] = k
    return np.array(pc).reshape(-1, 3), np.array(pr), out


_DIRS = np.vstack([np.eye(3), -np.eye(3)])


def subdivide(P: np.ndarray, max_edge: float) -> np.ndarray:
    """Triangles ``P`` (M, 3, 3) (corner coordinates) bisected on their longest edge until no edge
    exceeds ``max_edge``; the pieces tile the originals."""
    done = []
    while len(P):
        e = np.stack([np.linalg.norm(P[:, 1] - P[:, 2], axis=1), np.linalg.norm(P[:, 2] - P[:, 0], axis=1),
                      np.linalg.norm(P[:, 0] - P[:, 1], axis=1)], axis=1)     # edge opposite corner i
        k = np.argmax(e, axis=1)
        long = e[np.arange(len(P)), k] > max_edge
        done.append(P[~long])
        P, k = P[long], k[long]
        rows = np.arange(len(P))
        c, a, b = P[rows, k], P[rows, (k + 1) % 3], P[rows, (k + 2) % 3]
        m = 0.5 * (a + b)
        P = np.concatenate([np.stack([a, m, c], axis=1), np.stack([m, b, c], axis=1)])
    return np.concatenate(done) if done else np.zeros((0, 3, 3))


def _build(V, T, tol, max_balls, slab, radius_step) -> MeshCover:
    from scipy import ndimage
    from scipy.spatial import cKDTree

    if len(T) == 0:
        raise InputError("triangles: the mesh has none")
    pieces = subdivide(V[T], tol)                  # what must be covered (a piece lies in one ball)
    cent = pieces.mean(axis=1)
    extent = float(np.max(V.max(axis=0) - V.min(axis=0)))
    g = max(min(VOXEL, extent / 40.0), 1e-4)       # voxel size: fine enough for thin links
    fine = subdivide(pieces, 0.5 * g)              # surface samples: corners at most g/2 apart
    lo = V.min(axis=0) - 2 * g
    shape = np.ceil((V.max(axis=0) + 2 * g - lo) / g).astype(int) + 1
    # samples snapped to a grid of g/4 (one per cell): a surface point is within h_sample of one
    q = 0.25 * g
    qshape = 4 * shape
    key = np.floor((fine.reshape(-1, 3) - lo) / q).astype(np.int64)
    key = np.array(np.unravel_index(np.unique(np.ravel_multi_index(key.T, qshape)), qshape)).T
    samples = lo + (key + 0.5) * q
    h_sample = 0.5 * g / np.sqrt(3.0) + 0.5 * np.sqrt(3.0) * q
    tree = cKDTree(samples)
    # voxels: surface where a sample falls, interior = enclosed by the surface
    surf = np.zeros(shape, dtype=bool)
    idx = key // 4
    surf[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    inside = ndimage.binary_fill_holes(surf) & ~surf

    def bound(c, r):
        """r - d for a centre inside the solid (d: distance to the surface), r + d outside."""
        d = float(tree.query(c)[0])
        cell = np.floor((c - lo) / g).astype(int)
        ins = bool(np.all((cell >= 0) & (cell < shape)) and inside[tuple(cell)])
        return r - max(d - h_sample, 0.0) if ins else r + d

    # a chain of slabs along the principal axis (thickness <= slab), then splits of the worst ball
    m = cent.mean(axis=0)
    u = np.linalg.svd(cent - m, full_matrices=False)[2][0]
    t = (cent - m) @ u
    n = max(1, int(np.ceil((t.max() - t.min()) / slab - 1e-9)))
    which = np.minimum(((t - t.min()) / (t.max() - t.min() + 1e-12) * n).astype(int), n - 1)
    clusters = [np.flatnonzero(which == k) for k in range(n) if np.any(which == k)]
    balls = [_enclosing_ball(pieces[ids].reshape(-1, 3)) for ids in clusters]
    bounds = [bound(*b) for b in balls]
    frozen = [False] * len(clusters)           # splitting it made no ball better
    while len(clusters) < max_balls:
        open_ = [k for k in range(len(clusters)) if not frozen[k]]
        if not open_:
            break
        k = max(open_, key=lambda k: bounds[k])
        if bounds[k] <= tol:
            break
        ids_k = clusters[k]
        parts = _split(cent[ids_k], lambda p, ids=ids_k: bound(*_enclosing_ball(pieces[ids[p]].reshape(-1, 3))))
        if parts is None:
            frozen[k] = True
            continue
        kids = [ids_k[p] for p in parts]
        kid_balls = [_enclosing_ball(pieces[ids].reshape(-1, 3)) for ids in kids]
        kid_bounds = [bound(*b) for b in kid_balls]
        if max(kid_bounds) >= bounds[k]:
            frozen[k] = True
            continue
        del clusters[k], balls[k], bounds[k], frozen[k]
        clusters += kids
        balls += kid_balls
        bounds += kid_bounds
        frozen += [False, False]
    Cc = np.array([b[0] for b in balls]).reshape(-1, 3)
    rc = np.ceil(np.array([b[1] for b in balls], dtype=float) / radius_step - 1e-9) * radius_step
    # check: every vertex of a triangle inside some ball (faces: their pieces are, by construction)
    used = np.unique(T)
    vt = cKDTree(V[used])
    ok = np.zeros(len(used), dtype=bool)
    for c, rr in zip(Cc, rc):
        ok[vt.query_ball_point(c, rr * (1 + 1e-9) + 1e-12)] = True
    if not ok.all():
        raise RuntimeError("mesh cover: a vertex is outside every ball (a bug)")
    bmax = float(max(bound(c, r) for c, r in zip(Cc, rc)))
    over = _overapprox(Cc, rc, tree, inside, lo, g, h_sample)
    return MeshCover(Cc, rc, tol, bmax, over, int(len(T)))


def _enclosing_ball(X, iters: int = 400):
    """A small ball containing the points ``X`` (Badoiu-Clarkson steps from the bounding-box centre
    on the points' convex hull, then the radius that reaches the farthest point): (centre, radius)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        X = X[ConvexHull(X).vertices]
    except (QhullError, ValueError):   # flat or tiny sets: all points
        pass
    c = 0.5 * (X.min(axis=0) + X.max(axis=0))
    best = (c, float(np.sqrt(((X - c) ** 2).sum(axis=1).max())))
    for i in range(1, iters + 1):
        far = X[int(np.argmax(((X - c) ** 2).sum(axis=1)))]
        c = c + (far - c) / (i + 1)
        r = float(np.sqrt(((X - c) ** 2).sum(axis=1).max()))
        if r < best[1]:
            best = (c.copy(), r)
    return best


def _split(P, ball_bound):
    """Cut the points ``P`` by the plane through their median normal to one of their principal
    axes -- the axis whose halves' balls have the smallest larger bound (``ball_bound(ids)``):
    two index arrays, or None when the points cannot be split."""
    if len(P) < 2:
        return None
    m = P.mean(axis=0)
    axes = np.linalg.svd(P - m, full_matrices=False)[2]
    best = None
    for u in axes:
        s = (P - m) @ u
        side = s > np.median(s)
        if side.all() or not side.any():
            continue
        parts = [np.flatnonzero(~side), np.flatnonzero(side)]
        cost = max(ball_bound(p) for p in parts)
        if best is None or cost < best[0]:
            best = (cost, parts)
    return None if best is None else best[1]


def _overapprox(C, r, tree, inside, lo, g, h_sample, n=128) -> float:
    """Largest distance to the surface of sample points on the union's boundary outside the solid."""
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = np.pi * (1 + 5 ** 0.5) * k
    S = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    X = (C[:, None] + r[:, None, None] * S[None]).reshape(-1, 3)
    own = np.repeat(np.arange(len(C)), n)
    covered = np.zeros(len(X), dtype=bool)
    step = max(1, int(2e6 // len(C)))          # bounded memory: a chunk of points against every ball
    for a in range(0, len(X), step):
        d = np.linalg.norm(X[a:a + step, None] - C[None], axis=2) - r[None]
        d[np.arange(len(d)), own[a:a + step]] = np.inf
        covered[a:a + step] = d.min(axis=1) < -1e-9
    X = X[~covered]
    cell = np.floor((X - lo) / g).astype(int)
    ok = np.all((cell >= 0) & (cell < np.array(inside.shape)), axis=1)
    ins = np.zeros(len(X), dtype=bool)
    ins[ok] = inside[cell[ok, 0], cell[ok, 1], cell[ok, 2]]
    X = X[~ins]
    if len(X) == 0:
        return 0.0
    # distance to the nearest sample over-states the distance to the surface by at most h_sample
    return float(tree.query(X)[0].max())
