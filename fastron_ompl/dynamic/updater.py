"""The per-cycle dynamic Fastron update (report section 2, eq. 9 and the update of section 1)::

    S_{t+1} = kernel_perceptron(S_t, exploit(S_t), explore())

One cycle from ``t`` to ``t + dt`` (:meth:`DynamicUpdater.step`):

1. the world at ``t`` (truth, or the tracker's estimate) and the obstacle motion to ``t + dt``
   (truth, or the tracker's prediction with its covariance) — :mod:`fastron_ompl.tracking.worlds`;
2. exploitation centres: the support points as they are (Gaussian baseline) or shifted by
   ``dtheta = J^+ dx`` to their equivalent configurations (IK shift, eq. 7-8) —
   :mod:`fastron_ompl.dynamic.exploitation`; with the tracker each shifted point carries
   ``Cov(dtheta) = J^+ Cov(dx) J^+T`` (:attr:`DynamicUpdater.shift_covariance_`);
3. the active set: ``per_point`` samples ``N(centre, sigma^2 I)`` (eq. 9) around the centres, uniform
   exploration filling the rest of the ``allowance``, and the support set itself;
4. labels from the ground-truth checker against the world at ``t + dt`` (truth, or the predicted
   poses);
5. a warm-start :meth:`Fastron.update` (support points keep their weights and get their new labels).

Budget semantics (equal for both heuristics): ``allowance`` new labelled configurations per cycle
(exploitation + exploration); ``exploration`` the share of the allowance reserved for uniform
samples; exploitation gets the rest, ``per_point`` samples per centre, centres drawn at random
without replacement when the support set is larger than the exploitation share allows; any
exploitation share left over goes to exploration. The support set is re-labelled on top
(``relabel_support``), and the IK heuristic's nearest-pair queries are counted separately.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fastron_ompl.dynamic.exploitation import NearestPairs, exploitation_samples, make_heuristic
from fastron_ompl.errors import InputError
from fastron_ompl.geometry.collision import bounding_radius
from fastron_ompl.models.training import train_model
from fastron_ompl.tracking.worlds import TrackedWorld, TruthWorld

SHIFT_MODES = ("all", "sampled")
WORLD_SOURCES = ("truth", "tracker")
COST_KEYS = ("targets", "jacobians", "sampling", "labelling", "update")


@dataclass
class CycleSettings:
    """Per-cycle budget and heuristic parameters (exposed on the CLI and the bench).

    ``allowance``: new labels per cycle (exploitation + exploration); ``per_point``: exploitation
    samples per centre (``None``: ``2 * nq``, the reference Fastron's choice); ``sigma``: std-dev of
    the exploitation samples, normalised joint units; ``exploration``: share of the allowance for
    uniform samples; ``shift``: 'all' support points are shifted every cycle (and get a
    ``Cov(dtheta)``) or only the 'sampled' centres (cheaper); ``relabel_support``: re-label the
    support set against the new world (the report's Theta_support); ``target``: 'centroid' |
    'deepest'; ``damping``: DLS lambda (m).

    Label memory (the reference Fastron keeps none: each update sees only the support set and the
    new labels): ``memory_cycles`` = k > 0 keeps the new labelled configurations of the last k
    cycles and trains on them again; ``memory_relabel``: re-label them against the new world every
    cycle (counted in ``n_relabel``, so it spends labels) or keep their labels as they were (free,
    stale by up to k cycles of motion) and drop them after k cycles.

    ``skip_unchanged``: re-label only the support points whose label *can* have changed: a support
    point whose robot bounding spheres miss the bounding sphere of every obstacle that moved, both where
    the checker last labelled and at ``t + dt``, keeps its label (against the unchanged obstacles
    nothing changed; against the moved ones it is free before and after). Exact, so the update is the
    same as with every support point re-labelled; the support labels are taken to be those of the
    world the checker holds when :meth:`DynamicUpdater.step` starts. Off with stale memory (a stale
    label can become a support label).
    """

    allowance: int = 200
    per_point: int | None = None
    sigma: float = 0.05
    exploration: float = 0.5
    shift: str = "all"
    relabel_support: bool = True
    target: str = "centroid"
    damping: float = 0.01
    memory_cycles: int = 0
    memory_relabel: bool = False
    skip_unchanged: bool = True

    def __post_init__(self):
        for name in ("allowance", "memory_cycles"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise InputError(f"{name}: expected a non-negative integer, got {v!r}")
        if self.per_point is not None and (isinstance(self.per_point, bool) or
                                           not isinstance(self.per_point, (int, np.integer)) or self.per_point < 1):
            raise InputError(f"per_point: expected a positive integer or None, got {self.per_point!r}")
        if not (np.isfinite(self.sigma) and self.sigma >= 0):
            raise InputError(f"sigma: expected a number >= 0, got {self.sigma!r}")
        if not (np.isfinite(self.exploration) and 0.0 <= self.exploration <= 1.0):
            raise InputError(f"exploration: expected a share in [0, 1], got {self.exploration!r}")
        if self.shift not in SHIFT_MODES:
            raise InputError(f"shift: expected one of {SHIFT_MODES}, got {self.shift!r}")
        if not (np.isfinite(self.damping) and self.damping > 0):
            raise InputError(f"damping: expected a number > 0, got {self.damping!r}")


@dataclass
class CycleReport:
    """What one cycle did and cost. ``t``: the time the updated model stands for (``t + dt``)."""

    t: float
    heuristic: str
    n_support: int
    n_exploit: int
    n_explore: int
    n_relabel: int
    n_targets: int
    n_memory: int = 0                                # remembered configurations trained on again
    n_kept: int = 0                                  # support configurations whose label provably did not change
    seconds: dict = field(default_factory=dict)      # COST_KEYS -> s
    mean_shift: float = 0.0                          # mean |dtheta| (normalised units) of shifted points
    scores: dict = field(default_factory=dict)       # filled by evaluate(): accuracy, recall, ...

    @property
    def n_labels(self) -> int:
        """Ground-truth labels spent: new samples plus re-labelled support (and memory) points."""
        return self.n_exploit + self.n_explore + self.n_relabel

    @property
    def total_seconds(self) -> float:
        return float(sum(self.seconds.values()))


def model_parts(model) -> list:
    """Parts of a model as ``(key, fastron, primitive indices or None)``
    (:meth:`~fastron_ompl.models.base.LearnedModel.cspace_parts`)."""
    return model.cspace_parts()


def support_set(model):
    """Support configurations of ``model`` with, per row, the part it belongs to.

    Returns ``(Q (M, nq), allowed (M, n_primitives) bool or None, parts)``: ``allowed`` marks the
    primitives of each row's part (``None`` for a single model); ``parts`` is a list of
    ``(key, slice into Q)``.
    """
    ps = model_parts(model)
    if ps[0][2] is None:
        if not hasattr(model, "support_"):
            raise InputError("model: not fitted yet")
        S = np.asarray(model.support_, dtype=float)
        return S, None, [(None, slice(0, len(S)))]
    n_prim = len(model.robot.primitives)
    Qs, masks, parts, start = [], [], [], 0
    for key, m, prims in ps:
        S = m.support_
        mask = np.zeros((len(S), n_prim), dtype=bool)
        mask[:, prims] = True
        Qs.append(S)
        masks.append(mask)
        parts.append((key, slice(start, start + len(S))))
        start += len(S)
    return np.vstack(Qs), np.vstack(masks), parts


def forget_memory(model, checker, rng: np.random.Generator) -> int:
    """Prepare a statically trained model for dynamic updates: drop the labelled non-support points
    it keeps (``memory``), which would carry stale labels into every later cycle. One warm-start
    update (memory labels still valid; plus one fresh uniform sample, as the feature maps need a
    non-empty batch) re-fits the support set without them. Returns the labels spent (1)."""
    for _, m, _ in model_parts(model):
        m.memory = 0
    model.memory = 0
    Q = checker.robot.sample_uniform(1, rng)
    model.update(Q, model.labels_from_checker(checker, Q))
    return 1


def initial_model(settings, robot, checker, rng: np.random.Generator):
    """Static active-learning training at the current world (``train_model``), then
    :func:`forget_memory`."""
    model = train_model(settings, robot, checker, rng)
    n_labels = model.n_labels_ + forget_memory(model, checker, rng)
    model.n_labels_ = n_labels
    return model


def make_world(scene, source: str, rng: np.random.Generator | None = None):
    """``'truth'`` (the scene's obstacle motion) or ``'tracker'`` (sensor + UKF; needs ``rng``)."""
    if source == "truth":
        return TruthWorld.from_scene(scene)
    if source == "tracker":
        if rng is None:
            raise InputError("rng: the tracker-driven world needs a numpy.random.Generator")
        return TrackedWorld(scene, rng)
    raise InputError(f"world: expected one of {WORLD_SOURCES}, got {source!r}")


class DynamicUpdater:
    """Runs the cycle update on a fitted model (``Fastron`` or ``PerLinkFastron``).

    After each :meth:`step`: ``support_`` (M, nq) the support set the cycle started from,
    ``support_parts_`` the ``(key, slice)`` parts of a per-link model (``[(None, all)]`` otherwise),
    ``shift_index_`` the rows that
    were shifted, ``shifted_support_`` (len(shift_index_), nq) the centres ``theta + dtheta``,
    ``dtheta_``, and ``shift_covariance_`` (len(shift_index_), nq, nq) ``Cov(dtheta)`` in joint units
    (tracker-driven world; ``None`` when the motion is exact or for the Gaussian heuristic).
    """

    def __init__(self, model, robot, checker, world, heuristic="ik", settings: CycleSettings | None = None,
                 rng: np.random.Generator | None = None):
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        self.model, self.robot, self.checker, self.world = model, robot, checker, world
        self.settings = settings if settings is not None else CycleSettings()
        if isinstance(heuristic, str):
            heuristic = make_heuristic(heuristic, **({"target": self.settings.target,
                                                      "damping": self.settings.damping}
                                                     if heuristic == "ik" else {}))
        self.heuristic = heuristic
        self.rng = rng
        self.nearest = NearestPairs(robot, checker.obstacles) if heuristic.needs_motion else None
        self.reports: list[CycleReport] = []
        self._memory: list[tuple[np.ndarray, np.ndarray]] = []     # (Q, labels) of recent cycles, oldest first
        prims = robot.primitives                                     # bounding spheres for skip_unchanged
        self._prim_joint = np.array([p.joint for p in prims], dtype=np.int64)
        self._prim_offset = np.array([p.placement[:3, 3] for p in prims], dtype=float).reshape(-1, 3)
        self._prim_radius = np.array([bounding_radius(p.shape, p.dims) for p in prims]) + checker.margin
        self._obs_radius = np.array([bounding_radius(o.shape, o.dims) for o in checker.obstacles])
        # learned by step (None until the first cycle)
        self.support_: np.ndarray | None = None
        self.support_parts_: list | None = None
        self.shift_index_: np.ndarray | None = None
        self.shifted_support_: np.ndarray | None = None
        self.dtheta_: np.ndarray | None = None
        self.shift_covariance_: np.ndarray | None = None

    def _allocate(self, M: int):
        s = self.settings
        k = s.per_point if s.per_point is not None else 2 * self.robot.nq
        n_explore = int(round(s.allowance * s.exploration))
        cap = s.allowance - n_explore if M else 0
        counts = np.zeros(M, dtype=int)
        if M * k <= cap:
            counts[:] = k
        else:
            n_full = cap // k
            rest = cap - n_full * k
            pick = self.rng.choice(M, size=min(M, n_full + (rest > 0)), replace=False)
            counts[pick[:n_full]] = k
            if rest > 0 and len(pick) > n_full:
                counts[pick[n_full]] = rest
        n_explore = s.allowance - int(counts.sum())
        return counts, n_explore

    def _may_change(self, Q, old_poses, new_poses) -> np.ndarray:
        """Boolean (N,): rows of ``Q`` whose label can differ between the two obstacle poses. A row is
        certainly unchanged when the bounding sphere of every robot primitive misses the bounding
        sphere of every obstacle that moved, at both poses (one batched FK of the primitive centres)."""
        moved = [k for k, (a, b) in enumerate(zip(old_poses, new_poses)) if not np.array_equal(a, b)]
        if not moved:
            return np.zeros(len(Q), dtype=bool)
        c = self.robot.points(Q, self._prim_joint, self._prim_offset)                 # (N, P, 3)
        O = np.array([old_poses[k][:3, 3] for k in moved] + [new_poses[k][:3, 3] for k in moved])
        r = np.concatenate([self._obs_radius[moved]] * 2)
        d2 = (c * c).sum(-1)[..., None] + (O * O).sum(-1) - 2.0 * (c @ O.T)           # (N, P, 2K)
        reach = self._prim_radius[:, None] + r[None, :] + 1e-6
        return (d2 <= reach * reach).any(axis=(1, 2))

    def _remembered(self, support):
        """The remembered configurations and their stored labels, oldest cycle first, without those that
        are support points now (they are trained on, and re-labelled, as support points)."""
        if not self._memory:
            return np.zeros((0, self.robot.nq)), None
        Q = np.vstack([q for q, _ in self._memory])
        Y = np.concatenate([y for _, y in self._memory])
        S = np.ascontiguousarray(support, dtype=float)
        sv = {r.tobytes() for r in S}
        keep = np.array([np.ascontiguousarray(r).tobytes() not in sv for r in Q], dtype=bool)
        return Q[keep], Y[keep]

    def step(self, t: float, dt: float) -> CycleReport:
        """One cycle: move the model from the world at ``t`` to the world at ``t + dt``."""
        s, robot, checker, world = self.settings, self.robot, self.checker, self.world
        sec = dict.fromkeys(COST_KEYS, 0.0)
        support, allowed, parts = support_set(self.model)
        M = len(support)
        counts, n_explore = self._allocate(M)
        idx = np.arange(M) if s.shift == "all" else np.flatnonzero(counts > 0)

        # 1-2: centres (the IK heuristic needs the world at t and the motion to t + dt)
        shift_cov = None
        mean_shift = 0.0
        if self.heuristic.needs_motion and len(idx):
            state = world.state(t)
            motion = world.motion(t, dt)
            sh = self.heuristic.centres(robot, support[idx], None if allowed is None else allowed[idx], state, motion,
                                        self.nearest)
            sec["targets"] += sh.timings.get("targets", 0.0)
            sec["jacobians"] += sh.timings.get("jacobians", 0.0)
            centres = support.copy()
            centres[idx] = sh.mean
            shift_cov = sh.cov
            self.dtheta_ = sh.dtheta
            mean_shift = float(np.mean(np.linalg.norm(
                robot.normalize(sh.mean) - robot.normalize(support[idx]), axis=1)))
        else:
            centres = support
            self.dtheta_ = np.zeros((len(idx), robot.nq))
        self.support_, self.support_parts_, self.shift_index_ = support, parts, idx
        self.shifted_support_ = centres[idx]
        self.shift_covariance_ = shift_cov

        # 3: active set
        t0 = time.perf_counter()
        Qx = exploitation_samples(robot, centres, counts, s.sigma, self.rng,
                                  include_means=getattr(self.heuristic, "label_means", False))
        Qe = robot.sample_uniform(n_explore, self.rng)
        Qa = np.vstack([Qx, Qe])
        sec["sampling"] = time.perf_counter() - t0

        # 4: labels against the world at t + dt (new samples, support set, memory if re-labelled)
        t0 = time.perf_counter()
        old_poses = [np.array(T) for T in checker.poses]
        # (stale memory can make a stale label a support label: then every support point is re-labelled)
        skip = s.relabel_support and s.skip_unchanged and M and not (s.memory_cycles and not s.memory_relabel)
        sec["labelling"] = time.perf_counter() - t0
        world.next_state(t, dt).apply(checker)
        t0 = time.perf_counter()
        support_labels: dict | np.ndarray | None = None     # per part (per-link model) or one array
        n_relabel = n_kept = 0
        Qm, Ym_stale = self._remembered(support)
        relabel_mem = s.memory_relabel and len(Qm) > 0
        batch = [Qa] + ([Qm] if relabel_mem else [])
        if s.relabel_support and M:
            need = self._may_change(support, old_poses, checker.poses) if skip else np.ones(M, dtype=bool)
            uniq, inv = np.unique(support[need], axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            batch = [uniq] + batch
            n_relabel = len(uniq)
            # distinct configurations kept (a per-link model can hold one in several parts)
            n_kept = 0 if need.all() else len(np.unique(support, axis=0)) - n_relabel
        Y = self.model.labels_from_checker(checker, np.vstack(batch))
        if s.relabel_support and M:
            Ys, Y = Y[:len(uniq)], Y[len(uniq):]
            ps = model_parts(self.model)
            full = np.concatenate([m.support_labels_ for _, m, _ in ps]).astype(np.int8)   # rows of `support`
            rows = np.flatnonzero(need)
            if ps[0][0] is not None:       # per-part labels (a per-link model)
                part_of_row = np.empty(M, dtype=int)
                for c, (_, sl) in enumerate(parts):
                    part_of_row[sl] = c
                full[rows] = Ys[inv, part_of_row[rows]]
                support_labels = {key: full[sl] for key, sl in parts}
            else:
                full[rows] = Ys[inv]
                support_labels = full
        Ya = Y[:len(Qa)]
        if relabel_mem:
            Ym = Y[len(Qa):]
            n_relabel += len(Qm)
        else:
            Ym = Ym_stale if len(Qm) else Ya[:0]
        sec["labelling"] += time.perf_counter() - t0

        # 5: warm-start update (on the memory too), then remember this cycle's new labels
        t0 = time.perf_counter()
        self.model.update(np.vstack([Qa, Qm]), np.concatenate([Ya, Ym]), support_labels=support_labels)
        sec["update"] = time.perf_counter() - t0
        if s.memory_cycles > 0:
            self._memory.append((Qa, Ya))
            del self._memory[:-s.memory_cycles]

        rep = CycleReport(t=float(t + dt), heuristic=self.heuristic.name, n_support=M, n_exploit=len(Qx),
                          n_explore=len(Qe), n_relabel=n_relabel,
                          n_targets=len(idx) if self.heuristic.needs_motion else 0, n_memory=len(Qm), n_kept=n_kept, seconds=sec,
                          mean_shift=mean_shift)
        self.reports.append(rep)
        return rep


def score(model, Q, y) -> dict:
    """Accuracy and collision recall of ``model`` on configurations ``Q`` with true labels ``y``."""
    p = model.predict(Q)
    y = np.asarray(y)
    coll = y == 1
    return {"accuracy": float(np.mean(p == y)),
            "recall": float(np.mean(p[coll] == 1)) if coll.any() else float("nan"),
            "colliding": float(coll.mean())}


def gt_check_seconds(checker, robot, rng: np.random.Generator, n: int = 2000) -> float:
    """Seconds per ground-truth check (``checker.labels``, one configuration) in the current world,
    best of three batches of ``n`` uniform configurations (the unit of the cost ratios)."""
    Q = robot.sample_uniform(n, rng)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        checker.labels(Q)
        best = min(best, time.perf_counter() - t0)
    return best / n
