"""Simulated obstacle sensor (the observations ``Y(k) = H[X(k)] + nu(k)`` of the report's eq. 10).

Frames arrive at ``t_k = k / f_O``. In each frame every observed obstacle is, independently,

- missing with probability ``dropout`` (the frame carries ``None`` for it);
- observed at its true position plus Gaussian noise ``N(0, position_noise^2 I_3)``, and, when
  ``heading_noise`` is set, at its true yaw plus ``N(0, heading_noise^2)`` (wrapped to [-pi, pi));
- with probability ``outlier`` additionally displaced by ``N(0, outlier_scale^2 I_3)`` (a clutter /
  mis-association return); the :class:`Observation` keeps the ground-truth ``outlier`` flag for
  evaluation only; trackers do not read it.

Every frame draws the same number of random numbers per obstacle whatever the outcome, so two
sensors with the same seed and different dropout/outlier rates see the same noise.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.transforms import yaw_of
from fastron_ompl.world.motion import wrap_angle


@dataclass
class Observation:
    """One obstacle's measurement at time ``t``: position (3,), yaw (or ``None``)."""

    t: float
    position: np.ndarray
    yaw: float | None = None
    outlier: bool = False            # ground truth label (evaluation only)

    def vector(self) -> np.ndarray:
        """``[x, y, z]`` or ``[x, y, z, yaw]``."""
        if self.yaw is None:
            return np.asarray(self.position, dtype=float)
        return np.append(np.asarray(self.position, dtype=float), self.yaw)


@dataclass
class Frame:
    t: float
    observations: dict = field(default_factory=dict)   # obstacle name -> Observation | None


def sensor_rng(seed: int) -> np.random.Generator:
    """The generator the CLI and the benchmark use for a scene seed (independent of the motions')."""
    return np.random.default_rng([abs(int(seed)), int(seed < 0), 0x5E5])


class SimulatedSensor:
    """Observations of ``obstacles`` (objects with ``.name`` and ``.pose(t)``) per ``settings``.

    ``settings`` is a :class:`fastron_ompl.world.scene.SensorSettings`; ``rng`` a seeded
    ``numpy.random.Generator`` (required: every random step is seeded).
    """

    def __init__(self, obstacles, settings, rng: np.random.Generator, rate: float | None = None):
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        self.obstacles = list(obstacles)
        self.settings = settings
        self.rate = float(settings.rate if rate is None else rate)
        self.rng = rng
        for name, v, lo, hi in (("rate", self.rate, 0.0, np.inf),
                                ("position_noise", settings.position_noise, 0.0, np.inf),
                                ("dropout", settings.dropout, 0.0, 1.0),
                                ("outlier", settings.outlier, 0.0, 1.0),
                                ("outlier_scale", settings.outlier_scale, 0.0, np.inf)):
            if not np.isfinite(v) or v < lo or v > hi or (name == "rate" and v <= 0):
                raise InputError(f"sensor.{name}: {v} is out of range")
        if settings.heading_noise is not None and not settings.heading_noise >= 0:
            raise InputError(f"sensor.heading_noise: {settings.heading_noise} is out of range")

    @classmethod
    def from_scene(cls, scene, rng: np.random.Generator | None = None, only_moving: bool = True,
                   rate: float | None = None):
        """A sensor on the scene's (moving) obstacles; ``rng`` defaults to ``sensor_rng(scene.seed)``."""
        obstacles = [o for o in scene.obstacles if o.moving or not only_moving]
        return cls(obstacles, scene.sensor, sensor_rng(scene.seed) if rng is None else rng, rate=rate)

    @property
    def observes_heading(self) -> bool:
        return self.settings.heading_noise is not None

    def observe(self, obstacle, t: float) -> Observation | None:
        """Draw one (possibly missing or outlying) observation of ``obstacle`` at time ``t``."""
        s = self.settings
        u = self.rng.random(2)
        noise = self.rng.standard_normal(4)
        jump = self.rng.standard_normal(3)
        if u[0] < s.dropout:
            return None
        T = obstacle.pose(t)
        pos = T[:3, 3] + s.position_noise * noise[:3]
        outlier = bool(u[1] < s.outlier)
        if outlier:
            pos = pos + s.outlier_scale * jump
        yaw = None
        if s.heading_noise is not None:
            yaw = float(wrap_angle(yaw_of(T) + s.heading_noise * noise[3]))
        return Observation(t=float(t), position=pos, yaw=yaw, outlier=outlier)

    def frame(self, t: float) -> Frame:
        return Frame(t=float(t), observations={o.name: self.observe(o, t) for o in self.obstacles})

    def times(self, seconds: float) -> np.ndarray:
        """Frame times ``k / f_O`` for ``0 <= t <= seconds``."""
        n = int(np.floor(seconds * self.rate + 1e-9))
        return np.arange(n + 1) / self.rate

    def frames(self, seconds: float) -> list[Frame]:
        """All frames from ``t = 0`` to ``seconds`` (inclusive)."""
        if not np.isfinite(seconds) or seconds < 0:
            raise InputError(f"seconds: expected a finite number >= 0, got {seconds}")
        return [self.frame(t) for t in self.times(seconds)]
