"""Obstacle tracking: one unscented Kalman filter per obstacle (the report's section 3).

State of one obstacle (eq. 11-14; ``G(z)`` is first order so its internal state ``X_m`` is its
output ``X_y``)::

    X = [r_rho, r_psi, r_z,   y_rho, y_psi, z,   x, y]
         setpoints X_r (11)   outputs X_y (12)    X_p (13)

Process model ``X(k+1) = F[X(k)] + w(k)`` (eq. 10, 16-20), step ``T_s``, ``a = exp(-T_s / tau)``::

    X_r(k+1) = X_r(k) + w_r(k)                           (16)  w_r ~ N(0, diag(q) T_s)
    y(k+1)   = a y(k) + (1 - a) r(k)                      (17)  (heading: on the wrapped difference)
    x(k+1)   = x(k) + T_s y_rho(k) cos(y_psi(k))          (18)  (the report's y_n is y_rho)
    y(k+1)   = y(k) + T_s y_rho(k) sin(y_psi(k))          (19)

Process noise enters the setpoints only (eq. 16); the other states get a 1e-10 numerical floor so
the covariance stays positive definite for the Cholesky factor of the sigma points. Observations
``Y = H[X] + nu`` (eq. 10) are the position ``[x, y, z]`` and, when the sensor reports it and the
obstacle's yaw follows its heading, the heading ``y_psi``. The filter is filterpy's
``UnscentedKalmanFilter`` (eq. 21-35) with ``MerweScaledSigmaPoints``; angles are averaged on the
circle in the sigma-point means (eq. 27, 30) and wrapped in the residuals (eq. 28, 31-34).

Rates (section 3, f_P vs f_O): the filter steps at ``T_s = 1 / max(f_P, f_O)``. When
``f_P > f_O`` it runs predict steps between observations (every f_P tick has its own estimate);
when ``f_P <= f_O`` estimates at f_P ticks interpolate the filtered estimates at the observation
times (:meth:`estimate`). :meth:`predict_horizon` repeats the predict step (eq. 26-28) at ``1/f_P``
up to ``T`` and returns per step the pose mean and covariance of ``[x, y, z, yaw]``.

Observations: ``None`` (missing frame) predicts only; outliers are gated by the normalised
innovation squared ``NIS = nu^T S^-1 nu`` against the chi-square quantile ``gate`` and recorded in
``rejected`` (a non-finite NIS is a rejection too); after ``max_rejections`` consecutive rejections
the track restarts from the observations that follow (never from the gated ones: a new track needs
``init_window`` seconds of mutually consistent observations). Bad observations (NaN, wrong shape,
beyond :data:`MAX_COORDINATE`, time going backwards or beyond :data:`MAX_TIME`) raise
:class:`InputError` naming the field and leave the filter unchanged.

Robustness: the covariance is kept symmetric positive definite (after every predict and update a
matrix whose Cholesky factor fails is symmetrised and its eigenvalues floored, a PSD repair); a
track without an accepted observation for :data:`MAX_COAST` seconds is *lost* -- it re-initialises
from new observations and meanwhile answers the last estimate with a covariance growing at
``UNKNOWN_SPEED`` (inflated), so a long gap or a jump in time costs O(1), not one predict step per
``T_s``; prediction horizons are bounded (``dt > 0``, at most :data:`MAX_PREDICTION` seconds and
:data:`MAX_HORIZON_STEPS` steps) with an error naming the argument.

:class:`ConstantVelocityKF` is the baseline: filterpy ``KalmanFilter`` on ``[x, vx, y, vy, z, vz]``
with white-noise acceleration, same observations, gating and initialisation.
:class:`SceneTracker` holds one filter per moving obstacle of a scene.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.stats import chi2

from fastron_ompl.errors import InputError
from fastron_ompl.geometry.transforms import yaw_of
from fastron_ompl.world.motion import wrap_angle

if TYPE_CHECKING:                        # annotation only: no runtime import of the scene loader
    from fastron_ompl.world.scene import Scene

STATE_NAMES = ("r_rho", "r_psi", "r_z", "y_rho", "y_psi", "z", "x", "y")
DIM_X = 8
ANGLES = (1, 4)                  # r_psi, y_psi
SETPOINTS = (0, 1, 2)
POSE_NAMES = ("x", "y", "z", "yaw")
OBS_NAMES = ("x", "y", "z", "yaw")

DEFAULT_TIME_CONSTANT = 0.5      # s, when neither the tracker settings nor the motion give one
DEFAULT_NOISE = (0.1, 0.5, 0.01)  # setpoint random-walk std-devs (speed, heading, altitude) per sqrt(s)
MIN_POSITION_NOISE = 1e-3        # m: floor on the filter's R (a noise-free sensor still needs S > 0)
MIN_HEADING_NOISE = 1e-3         # rad
NUMERICAL_FLOOR = 1e-10          # per-second variance added to non-setpoint states (keeps P > 0)
UNKNOWN_SPEED = 1.0              # m/s: covariance growth of a track that has not started yet
MAX_COAST = 5.0                  # s without an accepted observation after which a track is lost (restarts)
MAX_TIME = 1e9                   # s: observation / query times beyond +-this are refused
MAX_COORDINATE = 1e6             # m (and rad for yaw): observations beyond this are refused
MAX_PREDICTION = 600.0           # s: estimates and horizons at most this far ahead of the filter
MAX_HORIZON_STEPS = 100_000      # predict steps per horizon
PSD_FLOOR = 1e-12                # eigenvalue floor of the PSD repair


def repair_covariance(P: np.ndarray) -> np.ndarray:
    """``P`` if it is symmetric positive definite (its Cholesky factor exists), else the nearest
    such matrix by symmetrising and flooring the eigenvalues (relative to the largest)."""
    try:
        np.linalg.cholesky(P)
        return P
    except np.linalg.LinAlgError:
        pass
    S = 0.5 * (P + P.T)
    w, V = np.linalg.eigh(S)
    floor = max(PSD_FLOOR, PSD_FLOOR * float(np.max(np.abs(w))))
    return (V * np.maximum(w, floor)) @ V.T


# ----------------------------------------------------------------------------- model (eq. 16-20)

def fx_setpoint(x: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """Process model ``F`` (eq. 16-20) for one state (8,) or a batch (..., 8). Noise-free part."""
    x = np.asarray(x, dtype=float)
    out = np.array(x, copy=True)
    a = np.exp(-dt / tau)
    yr, yp = x[..., 3], x[..., 4]
    out[..., 6] = x[..., 6] + dt * yr * np.cos(yp)                            # eq. 18
    out[..., 7] = x[..., 7] + dt * yr * np.sin(yp)                            # eq. 19
    out[..., 3] = a * yr + (1 - a) * x[..., 0]                                # eq. 17, speed
    out[..., 4] = _wrap(yp + (1 - a) * _wrap(x[..., 1] - yp))                 # eq. 17, heading
    out[..., 5] = a * x[..., 5] + (1 - a) * x[..., 2]                         # eq. 17, altitude
    out[..., 1] = _wrap(x[..., 1])                                            # eq. 16 (mean part)
    return out


def hx_position(x: np.ndarray) -> np.ndarray:
    """Observation model ``H`` (eq. 10): position ``[x, y, z]``."""
    x = np.asarray(x, dtype=float)
    return np.stack([x[..., 6], x[..., 7], x[..., 5]], axis=-1)


def hx_position_heading(x: np.ndarray) -> np.ndarray:
    """Observation model ``H`` (eq. 10): ``[x, y, z, y_psi]``."""
    x = np.asarray(x, dtype=float)
    return np.stack([x[..., 6], x[..., 7], x[..., 5], x[..., 4]], axis=-1)


def make_mean_fn(angles):
    """Sigma-point mean (eq. 27, 30) with circular means for the ``angles`` components."""
    angles = tuple(angles)

    def mean_fn(sigmas, Wm):
        sigmas = np.atleast_2d(sigmas)
        m = np.dot(Wm, sigmas)
        for j in angles:
            m[j] = np.arctan2(np.dot(Wm, np.sin(sigmas[:, j])), np.dot(Wm, np.cos(sigmas[:, j])))
        return m
    return mean_fn


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def make_residual_fn(angles):
    """``a - b`` with the ``angles`` components wrapped to [-pi, pi) (eq. 28, 31-34)."""
    angles = list(angles)

    def residual(a, b):
        d = np.subtract(a, b)
        if angles:
            d[..., angles] = _wrap(d[..., angles])
        return d
    return residual


def make_add_fn(angles):
    """``a + b`` with the ``angles`` components wrapped (the state update of eq. 34)."""
    angles = list(angles)

    def add(a, b):
        s = np.add(a, b)
        if angles:
            s[..., angles] = _wrap(s[..., angles])
        return s
    return add


def batched_unscented_transform(sigmas, Wm, Wc, noise_cov=None, mean_fn=None, residual_fn=None):
    """filterpy's ``unscented_transform`` (eq. 27-28, 30-31) with the residuals taken in one batch.

    ``residual_fn`` must accept a (2n+1, d) array of sigma points and a (d,) mean.
    """
    x = np.dot(Wm, sigmas) if mean_fn is None else mean_fn(sigmas, Wm)
    y = sigmas - x if residual_fn is None else residual_fn(sigmas, x)
    P = y.T @ (Wc[:, None] * y)
    if noise_cov is not None:
        P = P + noise_cov
    return x, P


class _BatchedSigmaPoints(MerweScaledSigmaPoints):
    """filterpy's Merwe points (eq. 21-24) with the 2n offsets applied in one batched ``subtract``
    (which must accept a (2n, d) array) instead of one call per point: the same points, ~8x fewer
    Python calls per predict step."""

    def sigma_points(self, x, P):
        x = np.atleast_1d(np.asarray(x, dtype=float))
        if x.size != self.n:
            raise ValueError(f"expected size(x) {self.n}, but size is {x.size}")
        lambda_ = self.alpha ** 2 * (self.n + self.kappa) - self.n
        # numpy's lower factor, transposed: filterpy's scipy upper factor without scipy's per-call checks
        U = np.linalg.cholesky((lambda_ + self.n) * np.atleast_2d(P)).T
        return np.vstack([x[None, :], self.subtract(x[None, :], -U), self.subtract(x[None, :], U)])


class _BatchedUKF(UnscentedKalmanFilter):
    """filterpy's ``UnscentedKalmanFilter`` with the sigma points pushed through ``fx`` in one call
    and the cross covariance (eq. 32) in one batch; the algorithm is unchanged."""

    def compute_process_sigmas(self, dt, fx=None, **fx_args):
        fx = self.fx if fx is None else fx
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = np.asarray(fx(sigmas, dt, **fx_args), dtype=float)

    def cross_variance(self, x, z, sigmas_f, sigmas_h):
        dx = self.residual_x(sigmas_f, x)
        dz = self.residual_z(sigmas_h, z)
        return dx.T @ (self.Wc[:, None] * dz)

    def predict(self, dt=None, UT=None, fx=None, **fx_args):
        super().predict(dt=dt, UT=batched_unscented_transform if UT is None else UT, fx=fx, **fx_args)

    def update(self, z, R=None, UT=None, hx=None, **hx_args):
        super().update(z, R=R, UT=batched_unscented_transform if UT is None else UT, hx=hx, **hx_args)


def chi2_band(dim: int, runs: int = 1, p: float = 0.95) -> tuple[float, float]:
    """Two-sided ``p`` band of the average of ``runs`` independent chi-square(``dim``) values."""
    lo, hi = chi2.ppf([(1 - p) / 2, (1 + p) / 2], dim * runs)
    return float(lo / runs), float(hi / runs)


def nees(x_true, x_est, P, angles=ANGLES) -> float:
    """Normalised estimation error squared ``e^T P^-1 e`` (angles wrapped)."""
    e = make_residual_fn(angles)(np.asarray(x_true, float), np.asarray(x_est, float))
    return float(e @ np.linalg.solve(P, e))


# ----------------------------------------------------------------------------- configuration

@dataclass
class TrackConfig:
    """Everything one obstacle's filter needs, resolved from a scene (see :func:`track_config`)."""

    rate: float = 10.0               # f_P, Hz
    obs_rate: float = 10.0           # f_O, Hz
    time_constant: float = DEFAULT_TIME_CONSTANT
    noise: tuple = DEFAULT_NOISE     # setpoint random-walk std-devs (speed, heading, altitude)
    position_noise: float = 0.01     # m (observation std-dev)
    heading_noise: float | None = None   # rad; None: yaw not observed
    yaw_follows_heading: bool = False
    yaw0: float = 0.0                # yaw when it does not follow the heading and is not observed
    gate: float = 0.9999
    max_rejections: int = 5
    init_window: float = 0.5
    cv_accel_noise: float = 0.5
    alpha: float = 0.5               # Merwe sigma-point spread
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self):
        for name in ("rate", "obs_rate", "time_constant"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"tracker.{name}: must be a finite number > 0, got {v}")
        from fastron_ompl.validation import check_setting

        # bounded rates and time constants: a filter step of 1e-300 s would never reach the next frame
        check_setting("tracker.rate", self.rate, "tracker.rate")
        check_setting("sensor.rate", self.obs_rate, "tracker.obs_rate")
        check_setting("tracker.time_constant", self.time_constant, "tracker.time_constant")
        if not 0.0 < self.gate < 1.0:
            raise InputError(f"tracker.gate: must be a probability in (0, 1), got {self.gate}")
        if not self.init_window >= 0:
            raise InputError(f"tracker.init_window: must be >= 0, got {self.init_window}")
        if self.max_rejections < 1:
            raise InputError(f"tracker.max_rejections: must be >= 1, got {self.max_rejections}")

    @property
    def step(self) -> float:
        """Filter step ``T_s = 1 / max(f_P, f_O)``."""
        return 1.0 / max(self.rate, self.obs_rate)

    @property
    def observes_heading(self) -> bool:
        return self.heading_noise is not None


def track_config(obstacle, sensor, tracker=None, **overrides) -> TrackConfig:
    """Resolve a :class:`TrackConfig` for ``obstacle`` from scene ``sensor`` and ``tracker`` settings.

    Unset tracker values come from the obstacle's setpoint motion (the report assumes the
    obstacle's dynamics ``G(z)`` and the setpoint random walks known; a zero random-walk noise is
    taken as is), else from the module defaults (other motion types).
    """
    m = obstacle.motion
    tau = getattr(tracker, "time_constant", None)
    if tau is None:
        tau = float(getattr(m, "time_constant", DEFAULT_TIME_CONSTANT))
    motion_noise = getattr(m, "noise", None)
    noise = []
    for j, key in enumerate(("speed_noise", "heading_noise", "altitude_noise")):
        v = getattr(tracker, key, None)
        if v is None:
            v = float(motion_noise[j]) if motion_noise is not None else DEFAULT_NOISE[j]
        noise.append(float(v))
    kw = dict(obs_rate=sensor.rate, time_constant=float(tau), noise=tuple(noise),
              position_noise=sensor.position_noise, heading_noise=sensor.heading_noise,
              yaw_follows_heading=bool(getattr(m, "yaw_follows_heading", False)),
              yaw0=yaw_of(obstacle.pose0))
    if tracker is not None:
        kw.update(rate=tracker.rate, gate=tracker.gate, max_rejections=tracker.max_rejections,
                  init_window=tracker.init_window, cv_accel_noise=tracker.cv_accel_noise)
    kw.update(overrides)
    return TrackConfig(**kw)


# ----------------------------------------------------------------------------- results

@dataclass
class Horizon:
    """Predicted obstacle poses at ``times``: ``means`` (N, 4) of ``[x, y, z, yaw]``, ``covs`` (N, 4, 4)."""

    times: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    states: np.ndarray | None = None       # (N, n) filter state means
    state_covs: np.ndarray | None = None   # (N, n, n)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance at ``t`` (linear interpolation between steps, yaw on the circle)."""
        return _interp(self.times, self.means, self.covs, t)

    def poses(self) -> np.ndarray:
        """Mean poses as 4x4 matrices (planar yaw; roll and pitch zero), shape (N, 4, 4)."""
        out = np.tile(np.eye(4), (len(self.times), 1, 1))
        c, s = np.cos(self.means[:, 3]), np.sin(self.means[:, 3])
        out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
        out[:, :3, 3] = self.means[:, :3]
        return out


@dataclass
class Rejection:
    t: float
    observation: np.ndarray
    nis: float
    threshold: float


def _interp(times, means, covs, t):
    times = np.asarray(times)
    if t <= times[0]:
        return means[0].copy(), covs[0].copy()
    if t >= times[-1]:
        return means[-1].copy(), covs[-1].copy()
    k = int(np.searchsorted(times, t, side="right") - 1)
    f = (t - times[k]) / (times[k + 1] - times[k])
    m = (1 - f) * means[k] + f * means[k + 1]
    m[3] = wrap_angle(means[k][3] + f * wrap_angle(means[k + 1][3] - means[k][3]))
    return m, (1 - f) * covs[k] + f * covs[k + 1]


# ----------------------------------------------------------------------------- common track logic

class _Track:
    """Time stepping, initialisation, validation, gating, history; subclasses supply the model."""

    dim_x: int
    method = "track"

    def __init__(self, config: TrackConfig, name: str = "obstacle"):
        self.config = config
        self.name = name
        self.obs_dim = 4 if config.observes_heading else 3
        self.use_heading = config.observes_heading and config.yaw_follows_heading and self._can_use_heading
        self.dim_z = 4 if self.use_heading else 3
        sp = max(config.position_noise, MIN_POSITION_NOISE)
        r = [sp ** 2] * 3
        if self.use_heading:
            assert config.heading_noise is not None       # use_heading: the sensor reports the heading
            r.append(max(config.heading_noise, MIN_HEADING_NOISE) ** 2)
        self.R = np.diag(r)
        self.gate_threshold = float(chi2.ppf(config.gate, self.dim_z))
        self.t: float | None = None          # time of the filter state
        self.initialized = False
        self._buffer: list[tuple[float, np.ndarray]] = []
        self._rejections_in_a_row = 0
        self._yaw_obs_sin = 0.0
        self._yaw_obs_cos = 0.0
        self._yaw_obs_n = 0
        # history
        self.times: list[float] = []
        self.means: list[np.ndarray] = []
        self.covs: list[np.ndarray] = []
        self.nis_log: list[tuple[float, float]] = []      # (t, NIS) of accepted updates
        self.rejected: list[Rejection] = []
        self.restarts: list[float] = []
        self.missing = 0
        self.updates = 0
        self._t_seen: float | None = None     # time of the last accepted observation (or of the start)
        self._last_seen = None                # (t, observation-like vector) answered while lost
        self._t_last: float | None = None     # time of the last step (time cannot go back before it)

    _can_use_heading = True

    # ---- subclass interface
    def _init_state(self, pos, cov_pv, vel, yaw_obs):  # pragma: no cover - abstract
        raise NotImplementedError

    def _predict(self, dt):  # pragma: no cover
        raise NotImplementedError

    def _update(self, z):  # returns NIS; must leave self.x/P restorable
        raise NotImplementedError

    def _get(self):
        raise NotImplementedError

    def _set(self, state):
        raise NotImplementedError

    def _pose(self, x, P):
        """``[x, y, z, yaw]`` mean and covariance from a state mean and covariance."""
        raise NotImplementedError

    # ---- validation
    def _check(self, t, z):
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise InputError(f"{self.name}: observation.t: expected a number, got {t!r}") from None
        if not np.isfinite(t):
            raise InputError(f"{self.name}: observation.t: non-finite time {t}")
        if abs(t) > MAX_TIME:
            raise InputError(f"{self.name}: observation.t: {t} s is outside [-{MAX_TIME:g}, {MAX_TIME:g}] s")
        last = self._t_last          # every step so far, missing frames and unstarted tracks included
        if last is not None and t < last - 1e-12:
            raise InputError(f"{self.name}: observation.t: {t} is before the track's time {last}")
        if z is None:
            return t, None
        if hasattr(z, "vector"):
            z = z.vector()
        try:
            arr = np.array(z, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{self.name}: observation: expected {self.obs_dim} numbers "
                             f"[{', '.join(OBS_NAMES[:self.obs_dim])}], got {z!r}") from None
        if arr.ndim != 1 or arr.size != self.obs_dim:
            raise InputError(f"{self.name}: observation: expected {self.obs_dim} numbers "
                             f"[{', '.join(OBS_NAMES[:self.obs_dim])}], got shape {arr.shape}")
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise InputError(f"{self.name}: observation.{OBS_NAMES[bad[0]]}: non-finite value {arr[bad[0]]}")
        bad = np.flatnonzero(np.abs(arr) > MAX_COORDINATE)
        if bad.size:
            raise InputError(f"{self.name}: observation.{OBS_NAMES[bad[0]]}: {arr[bad[0]]} is beyond "
                             f"+-{MAX_COORDINATE:g} (m, rad)")
        return t, arr

    # ---- main entry point
    def step(self, t: float, z=None) -> bool | None:
        """Advance to time ``t`` and fuse observation ``z`` (``None``: missing, predict only).

        ``z`` is ``[x, y, z]`` (or ``[x, y, z, yaw]`` when the sensor reports the heading) or an
        :class:`~fastron_ompl.world.sensor.Observation`. Returns ``True`` if ``z`` was used, ``False`` if
        it was gated out, ``None`` if there was nothing to fuse (missing, or track not started).
        """
        t, z = self._check(t, z)
        self._t_last = t
        if self.initialized:
            assert self._t_seen is not None   # set when the track starts
            if t - self._t_seen > MAX_COAST:
                self._lose(t)                 # a long gap: re-initialise rather than coast through it
        if not self.initialized:
            if z is not None:
                self._buffer.append((t, z))
                self._try_init()
            return None
        self._advance(t)
        if z is None:
            self.missing += 1
            return None
        saved = self._get()
        with np.errstate(all="ignore"):
            nis = self._update(z[:self.dim_z])
        # a NaN NIS compares False with the gate: reject it explicitly, and any update that left the
        # state non-finite
        if not (np.isfinite(nis) and nis <= self.gate_threshold and np.all(np.isfinite(self._get()[0]))
                and np.all(np.isfinite(self._get()[1]))):
            self._set(saved)
            self.rejected.append(Rejection(t, z.copy(), nis, self.gate_threshold))
            self._rejections_in_a_row += 1
            if self._rejections_in_a_row >= self.config.max_rejections:
                self._restart(t, z)
            return False
        self._rejections_in_a_row = 0
        self._t_seen = t
        self.updates += 1
        self.nis_log.append((t, nis))
        if self.obs_dim == 4 and not self.use_heading:
            self._yaw_obs_sin += np.sin(z[3])
            self._yaw_obs_cos += np.cos(z[3])
            self._yaw_obs_n += 1
        self._record(replace_last=True)
        return True

    def _restart(self, t, z):
        """After ``max_rejections`` gated observations in a row: start again from the observations
        that follow (the gated ones, ``z`` included, are not used: they may all be outliers)."""
        self._lose(t)

    def _lose(self, t):
        """Drop the filter state; until a new track starts, answer the last estimate with a
        covariance growing at ``UNKNOWN_SPEED`` from the last accepted observation's time."""
        m, _ = self._pose(*self._get()[:2])
        t_seen = self._t_seen if self._t_seen is not None else self.t
        self._last_seen = (float(t_seen), m[:self.obs_dim].copy())
        self.initialized = False
        self.restarts.append(t)
        self._buffer = []
        self._rejections_in_a_row = 0

    def _advance(self, t):
        dt_total = t - self.t
        n = max(1, int(np.ceil(dt_total / self.config.step - 1e-9)))
        h = dt_total / n
        for _ in range(n):
            self._predict(h)
            self.t = self.t + h
            self._record()
        self.t = t

    def _record(self, replace_last=False):
        x, P = self._get()[:2]
        if replace_last and self.times and abs(self.times[-1] - self.t) < 1e-12:
            self.means[-1], self.covs[-1] = x.copy(), P.copy()
        else:
            self.times.append(self.t)
            self.means.append(x.copy())
            self.covs.append(P.copy())

    # ---- initialisation from a least-squares fit over the first init_window seconds
    def _try_init(self):
        """Start the track from a least-squares line fit over ``init_window`` seconds (>= 4 points).

        Outliers are removed one at a time by their deleted residual (the point's distance from
        the line fitted to the others, normalised by its predictive variance), which is not fooled
        by the leverage of an outlier at the end of the window.
        """
        ts = np.array([b[0] for b in self._buffer])
        if len(ts) < 4 or ts[-1] - ts[0] < self.config.init_window - 1e-9:
            return
        Z = np.array([b[1] for b in self._buffer])
        keep = np.ones(len(ts), bool)
        s2 = self.R[0, 0]
        thr = chi2.ppf(self.config.gate, 3)
        A_all = np.column_stack([np.ones(len(ts)), ts - ts[-1]])
        res = np.zeros(len(ts))
        dropped = {}
        while keep.sum() > 3:
            res[:] = -np.inf
            for i in np.flatnonzero(keep):
                others = keep.copy()
                others[i] = False
                A = A_all[others]
                coef, *_ = np.linalg.lstsq(A, Z[others, :3], rcond=None)
                lev = A_all[i] @ np.linalg.solve(A.T @ A, A_all[i])
                res[i] = np.sum((Z[i, :3] - A_all[i] @ coef) ** 2) / (s2 * (1.0 + lev))
            worst = int(np.argmax(res))
            if res[worst] <= thr:
                break
            keep[worst] = False
            dropped[worst] = float(res[worst])
        if keep.sum() < 3 or ts[keep][-1] - ts[keep][0] < self.config.init_window / 2:
            return
        A = A_all[keep]
        coef, *_ = np.linalg.lstsq(A, Z[keep, :3], rcond=None)
        for i in sorted(dropped):
            self.rejected.append(Rejection(float(ts[i]), Z[i].copy(), dropped[i], float(thr)))
        cov_pv = s2 * np.linalg.inv(A.T @ A)   # per axis: [[var p, cov], [cov, var v]] at t_last
        pos, vel = coef[0], coef[1]
        yaw_obs = None
        if self.obs_dim == 4:
            yk = Z[keep, 3]
            yaw_obs = (float(yk[-1]), float(np.arctan2(np.sin(yk).sum(), np.cos(yk).sum())), int(keep.sum()))
            if not self.use_heading:
                self._yaw_obs_sin, self._yaw_obs_cos = float(np.sin(yk).sum()), float(np.cos(yk).sum())
                self._yaw_obs_n = int(keep.sum())
        self.t = float(ts[-1])
        self._init_state(pos, cov_pv, vel, yaw_obs)
        self.initialized = True
        self._t_seen = self.t
        self._buffer = []
        self._record()

    # ---- yaw when it does not follow the heading
    def _fixed_yaw(self):
        if self._yaw_obs_n:
            return (float(np.arctan2(self._yaw_obs_sin, self._yaw_obs_cos)),
                    self.config.heading_noise ** 2 / self._yaw_obs_n)
        return float(self.config.yaw0), 0.0

    # ---- outputs
    @property
    def nis_values(self) -> np.ndarray:
        return np.array([v for _, v in self.nis_log])

    def estimate(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Pose mean ``[x, y, z, yaw]`` and covariance at time ``t``.

        Inside the filtered history this interpolates the filtered estimates (case f_P <= f_O; with
        f_P > f_O every f_P tick is a filter step); after the last filter step it predicts.
        """
        t = _check_query_time(t, self.name)
        if not self.initialized:
            return self._unstarted(t)
        assert self.t is not None             # set when the track starts
        if t - self.t > MAX_PREDICTION:
            raise InputError(f"{self.name}: t: {t} s is {t - self.t:.3g} s after the track's last step; "
                             f"estimates reach at most {MAX_PREDICTION:g} s ahead")
        if t <= self.t + 1e-12:
            if t < self.times[0] - 1e-12:
                raise InputError(f"{self.name}: t: {t} is before the track started ({self.times[0]})")
            k = int(np.searchsorted(self.times, t, side="right") - 1)
            k = min(max(k, 0), len(self.times) - 1)
            m0, P0 = self._pose(self.means[k], self.covs[k])
            if k + 1 >= len(self.times) or abs(self.times[k] - t) < 1e-12:
                return m0, P0
            m1, P1 = self._pose(self.means[k + 1], self.covs[k + 1])
            return _interp([self.times[k], self.times[k + 1]], np.array([m0, m1]), np.array([P0, P1]), t)
        span = t - self.t
        h = self.predict_horizon(span, dt=span / max(1, int(np.ceil(span * self.config.rate - 1e-9))))
        return h.means[-1], h.covs[-1]

    def _unstarted(self, t):
        if self._buffer:
            t0, z = self._buffer[-1]
        elif self._last_seen is not None:   # a lost track: its last estimate
            t0, z = self._last_seen
        else:
            raise InputError(f"{self.name}: no observation yet")
        yaw, vy = (float(z[3]), self.config.heading_noise ** 2) if self.obs_dim == 4 else self._fixed_yaw()
        cov = np.diag([self.R[0, 0]] * 3 + [vy])
        cov[:3, :3] += np.eye(3) * (UNKNOWN_SPEED * max(t - t0, self.config.init_window)) ** 2
        return np.array([*z[:3], yaw]), cov

    def predict_horizon(self, T: float, dt: float | None = None) -> Horizon:
        """Repeat the predict step (eq. 26-28) at ``dt = 1/f_P`` from the current state up to ``T``.

        Returns a :class:`Horizon` with ``N = ceil(T / dt)`` steps at times ``t + k dt``, ``k = 1..N``.
        The filter itself is left unchanged. Before the track has started (fewer than
        ``init_window`` seconds of observations) the last observation is held with a covariance
        growing at ``UNKNOWN_SPEED``.
        """
        T, dt, n = check_horizon(T, dt, self.config.rate)
        if not self.initialized:
            t0 = self._buffer[-1][0] if self._buffer else (self._last_seen[0] if self._last_seen else 0.0)
            ticks = t0 + dt * np.arange(1, n + 1)
            mc = [self._unstarted(t) for t in ticks]
            return Horizon(ticks, np.array([m for m, _ in mc]), np.array([c for _, c in mc]))
        assert self.t is not None             # set when the track starts
        saved = self._get()
        times: list[float] = []
        means, covs, xs, Ps = [], [], [], []
        try:
            for k in range(1, n + 1):
                self._predict(dt)
                x, P = self._get()[:2]
                m, C = self._pose(x, P)
                times.append(self.t + k * dt)
                means.append(m)
                covs.append(C)
                xs.append(x.copy())
                Ps.append(P.copy())
        finally:
            self._set(saved)
        return Horizon(np.array(times), np.array(means), np.array(covs), np.array(xs), np.array(Ps))

    @property
    def x(self):
        return self._get()[0]

    @property
    def P(self):
        return self._get()[1]


def _check_query_time(t, name):
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise InputError(f"{name}: t: expected a number, got {t!r}") from None
    if not (np.isfinite(t) and abs(t) <= MAX_TIME):
        raise InputError(f"{name}: t: expected a finite time within +-{MAX_TIME:g} s, got {t}")
    return t


def check_horizon(T, dt, rate: float) -> tuple[float, float, int]:
    """``(T, dt, steps)`` of a prediction horizon: ``0 < T <= MAX_PREDICTION``, ``dt > 0`` (default
    ``1 / rate``), at most ``MAX_HORIZON_STEPS`` steps; else InputError naming the argument."""
    try:
        T = float(T)
        dt = 1.0 / rate if dt is None else float(dt)
    except (TypeError, ValueError):
        raise InputError(f"T, dt: expected numbers, got {T!r}, {dt!r}") from None
    if not (np.isfinite(T) and 0 < T <= MAX_PREDICTION):
        raise InputError(f"T: horizon must be a number in (0, {MAX_PREDICTION:g}] s, got {T}")
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"dt: horizon step must be a finite number > 0, got {dt}")
    n = max(1, int(np.ceil(T / dt - 1e-9)))
    if n > MAX_HORIZON_STEPS:
        raise InputError(f"dt: {T} s at steps of {dt} s is {n} steps, more than {MAX_HORIZON_STEPS}")
    return T, dt, n


def _speed_heading(vel, cov_v):
    """Speed and heading of a planar velocity with the linearised covariance (heading std <= pi/2)."""
    vx, vy = vel
    s = float(np.hypot(vx, vy))
    psi = float(np.arctan2(vy, vx))
    s_safe = max(s, 1e-6)
    J = np.array([[vx / s_safe, vy / s_safe], [-vy / s_safe ** 2, vx / s_safe ** 2]])
    C = J @ cov_v @ J.T
    if s < 1e-6:
        C = np.diag([cov_v[0, 0] + cov_v[1, 1], (np.pi / 2) ** 2])
    if C[1, 1] > (np.pi / 2) ** 2:
        scale = np.pi / 2 / np.sqrt(C[1, 1])
        C[1, :] *= scale
        C[:, 1] *= scale
    return s, psi, J, C


# ----------------------------------------------------------------------------- UKF

class ObstacleUKF(_Track):
    """UKF on the report's setpoint + ``G(z)`` model (eq. 10-35) for one obstacle.

    Parameters
    ----------
    config : TrackConfig
        Rates, ``tau``, setpoint noises ``q``, sensor noises, gating and sigma-point parameters.
    name : str
        Used in error messages.

    Attributes
    ----------
    ukf : filterpy.kalman.UnscentedKalmanFilter
        The filter; ``ukf.x`` is ``[r_rho, r_psi, r_z, y_rho, y_psi, z, x, y]``.
    rejected : list of Rejection
        Observations gated out by NIS (and outliers dropped from the initial fit).
    nis_log : list of (t, NIS)
        Accepted updates.
    """

    dim_x = DIM_X
    method = "ukf"

    def __init__(self, config: TrackConfig, name: str = "obstacle"):
        super().__init__(config, name)
        self.tau = config.time_constant
        self.residual_x = make_residual_fn(ANGLES)
        z_angles = (3,) if self.use_heading else ()
        points = _BatchedSigmaPoints(DIM_X, alpha=config.alpha, beta=config.beta, kappa=config.kappa,
                                     subtract=self.residual_x)
        self.ukf = _BatchedUKF(
            dim_x=DIM_X, dim_z=self.dim_z, dt=config.step,
            hx=hx_position_heading if self.use_heading else hx_position,
            fx=lambda x, dt: fx_setpoint(x, dt, self.tau), points=points,
            x_mean_fn=make_mean_fn(ANGLES), z_mean_fn=make_mean_fn(z_angles),
            residual_x=self.residual_x, residual_z=make_residual_fn(z_angles),
            state_add=make_add_fn(ANGLES))
        self.ukf.R = self.R.copy()
        self._q = np.array(config.noise, dtype=float) ** 2

    def Q(self, dt: float) -> np.ndarray:
        """Process noise over ``dt``: ``diag(q) dt`` on the setpoints (eq. 16), a floor elsewhere."""
        q = np.full(DIM_X, NUMERICAL_FLOOR)
        q[list(SETPOINTS)] = self._q
        return np.diag(q * dt)

    def _init_state(self, pos, cov_pv, vel, yaw_obs):
        """Initial mean and covariance (eq. 21-22) from the least-squares fit.

        Setpoints start at the outputs plus the stationary spread of ``r - y`` under a random walk
        through a first-order lag, ``q tau / 2``.
        """
        var_p, cov_pv_, var_v = cov_pv[0, 0], cov_pv[0, 1], cov_pv[1, 1]
        s, psi, J, C = _speed_heading(vel[:2], np.eye(2) * var_v)
        # u = [px, py, pz, speed, psi]
        Cu = np.zeros((5, 5))
        Cu[:3, :3] = np.eye(3) * var_p
        Cu[3:5, 3:5] = C
        Cxy_v = np.eye(2) * cov_pv_                       # cov([px, py], [vx, vy])
        # the linearisation J is meaningless at (near) zero speed, where C is replaced: no cross term
        Cu[0:2, 3:5] = Cxy_v @ J.T if s >= 1e-6 else 0.0
        Cu[3:5, 0:2] = Cu[0:2, 3:5].T
        if yaw_obs is not None and self.use_heading:
            last, _, _ = yaw_obs
            psi = last                                    # the heading is observed directly
            Cu[4, :] = 0.0
            Cu[:, 4] = 0.0
            Cu[4, 4] = self.R[3, 3]
        M = np.zeros((DIM_X, 5))
        M[[0, 3], 3] = 1.0           # r_rho, y_rho <- speed
        M[[1, 4], 4] = 1.0           # r_psi, y_psi <- heading
        M[[2, 5], 2] = 1.0           # r_z, z <- altitude
        M[6, 0] = M[7, 1] = 1.0
        gap = np.zeros(DIM_X)
        gap[list(SETPOINTS)] = self._q * self.tau / 2
        P = M @ Cu @ M.T + np.diag(gap) + np.diag(np.full(DIM_X, NUMERICAL_FLOOR))
        x = np.array([s, psi, pos[2], s, psi, pos[2], pos[0], pos[1]])
        self.ukf.x = x
        # the capped heading variance (see _speed_heading) can leave the cross terms too large
        self.ukf.P = repair_covariance(0.5 * (P + P.T))
        self.ukf.x_post, self.ukf.P_post = x.copy(), self.ukf.P.copy()

    def _predict(self, dt):
        """Prediction step (eq. 25-28) over ``dt``."""
        self.ukf.Q = self.Q(dt)
        self.ukf.predict(dt=dt)
        self.ukf.P = repair_covariance(self.ukf.P)

    def _update(self, z):
        """Update step (eq. 29-35); returns the NIS ``nu^T S^-1 nu``."""
        self.ukf.update(z)
        if np.all(np.isfinite(self.ukf.P)):
            self.ukf.P = repair_covariance(self.ukf.P)
        nu = self.ukf.y
        return float(nu @ self.ukf.SI @ nu)

    def _get(self):
        u = self.ukf
        return (u.x.copy(), u.P.copy(), u.sigmas_f.copy(), u.x_prior.copy(), u.P_prior.copy())

    def _set(self, state):
        u = self.ukf
        u.x, u.P, u.sigmas_f, u.x_prior, u.P_prior = (a.copy() for a in state)

    def _pose(self, x, P):
        idx = [6, 7, 5, 4]
        m = x[idx].copy()
        C = P[np.ix_(idx, idx)].copy()
        if not self.config.yaw_follows_heading:
            m[3], C[3, 3] = self._fixed_yaw()
            C[3, :3] = C[:3, 3] = 0.0
        return m, C


# ----------------------------------------------------------------------------- CV-KF baseline

class ConstantVelocityKF(_Track):
    """Baseline: linear constant-velocity Kalman filter (filterpy ``KalmanFilter``).

    State ``[x, vx, y, vy, z, vz]``, ``F = [[1, dt], [0, 1]]`` per axis, white-noise acceleration
    ``Q = Q_discrete_white_noise(2, dt, cv_accel_noise^2)`` per axis, ``H`` picks the position. Same
    initialisation, gating and rates as :class:`ObstacleUKF`; the heading observation is not used
    (yaw is the velocity direction, or fixed, as for the UKF).
    """

    dim_x = 6
    method = "cv"
    _can_use_heading = False

    def __init__(self, config: TrackConfig, name: str = "obstacle"):
        super().__init__(config, name)
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        H = np.zeros((3, 6))
        H[0, 0] = H[1, 2] = H[2, 4] = 1.0
        self.kf.H = H
        self.kf.R = self.R[:3, :3].copy()
        self.q = float(config.cv_accel_noise) ** 2

    @staticmethod
    def F(dt):
        return np.kron(np.eye(3), np.array([[1.0, dt], [0.0, 1.0]]))

    def Q(self, dt):
        return Q_discrete_white_noise(dim=2, dt=dt, var=self.q, block_size=3, order_by_dim=True)

    def _init_state(self, pos, cov_pv, vel, yaw_obs):
        self.kf.x = np.array([pos[0], vel[0], pos[1], vel[1], pos[2], vel[2]])
        self.kf.P = np.kron(np.eye(3), cov_pv)

    def _predict(self, dt):
        self.kf.predict(F=self.F(dt), Q=self.Q(dt))
        self.kf.P = repair_covariance(self.kf.P)

    def _update(self, z):
        self.kf.update(z)
        if np.all(np.isfinite(self.kf.P)):
            self.kf.P = repair_covariance(self.kf.P)
        nu = self.kf.y
        return float(nu @ self.kf.SI @ nu)

    def _get(self):
        return (self.kf.x.copy(), self.kf.P.copy())

    def _set(self, state):
        self.kf.x, self.kf.P = state[0].copy(), state[1].copy()

    def _pose(self, x, P):
        m = np.array([x[0], x[2], x[4], 0.0])
        C = np.zeros((4, 4))
        ip = [0, 2, 4]
        C[:3, :3] = P[np.ix_(ip, ip)]
        if self.config.yaw_follows_heading:
            _, psi, J, Cv = _speed_heading(x[[1, 3]], P[np.ix_([1, 3], [1, 3])])
            m[3] = psi
            C[3, 3] = Cv[1, 1]
            C[3, :3] = J[1] @ P[np.ix_([1, 3], ip)]
            C[:3, 3] = C[3, :3]
        else:
            m[3], C[3, 3] = self._fixed_yaw()
        return m, C


METHODS = {"ukf": ObstacleUKF, "cv": ConstantVelocityKF}


# ----------------------------------------------------------------------------- scene wrapper

@dataclass
class SceneTracker:
    """One filter per moving obstacle of a scene (obstacles assumed independent, section 3).

    Static obstacles are known from the map: their horizon is the fixed pose with zero covariance.
    """

    scene: Scene
    method: str = "ukf"
    rate: float | None = None            # f_P override
    obs_rate: float | None = None        # f_O override (default: the scene sensor's rate)
    overrides: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"method: expected one of {sorted(METHODS)}, got {self.method!r}")
        self.tracks: dict[str, _Track] = {}
        for o in self.scene.obstacles:
            if not o.moving:
                continue
            kw = dict(self.overrides)
            if self.rate is not None:
                kw["rate"] = self.rate
            if self.obs_rate is not None:
                kw["obs_rate"] = self.obs_rate
            cfg = track_config(o, self.scene.sensor, getattr(self.scene, "tracker", None), **kw)
            self.tracks[o.name] = METHODS[self.method](cfg, name=o.name)

    def process(self, frame) -> dict:
        """Fuse one sensor frame (``frame.t``, ``frame.observations[name]``); returns name -> outcome."""
        out = {}
        for name, track in self.tracks.items():
            out[name] = track.step(frame.t, frame.observations.get(name))
        return out

    def run(self, frames) -> SceneTracker:
        for f in frames:
            self.process(f)
        return self

    def estimate(self, t: float) -> dict:
        return {name: tr.estimate(t) for name, tr in self.tracks.items()}

    def predict_horizon(self, T: float, dt: float | None = None) -> dict:
        """name -> :class:`Horizon` for every obstacle (static ones: fixed pose, zero covariance)."""
        rate = getattr(getattr(self.scene, "tracker", None), "rate", 10.0)
        T, dt_checked, _ = check_horizon(T, dt, rate)
        out = {name: tr.predict_horizon(T, dt) for name, tr in self.tracks.items()}
        ref = next(iter(out.values()), None)
        for o in self.scene.obstacles:
            if o.name in out:
                continue
            if ref is not None:
                times = ref.times
            else:
                step = dt if dt is not None else 1.0 / getattr(getattr(self.scene, "tracker", None), "rate", 10.0)
                times = step * np.arange(1, max(1, int(np.ceil(T / step - 1e-9))) + 1)
            p = o.pose0
            m = np.array([p[0, 3], p[1, 3], p[2, 3], yaw_of(p)])
            out[o.name] = Horizon(np.array(times), np.tile(m, (len(times), 1)), np.zeros((len(times), 4, 4)))
        return out


# ----------------------------------------------------------------------------- scoring (CLI, bench)

@dataclass
class TrackScore:
    """Errors and consistency figures of one obstacle's track over one simulated run."""

    name: str
    method: str
    dim_x: int
    dim_z: int
    track: _Track
    tick_sq_err: np.ndarray                  # squared position error at the f_P ticks (after warm-up)
    horizon_sq_err: dict                     # horizon h -> squared position errors of h-ahead predictions
    nis: dict                                # round(t, 6) -> NIS of accepted updates
    nees: dict                               # round(t, 6) -> NEES of the filter state (when truth known)
    outliers: int = 0                        # outliers the sensor injected
    rejected_outliers: int = 0               # ... of which the gate rejected
    rejected: int = 0                        # all rejected observations

    @property
    def tick_rmse(self) -> float:
        return float(np.sqrt(np.mean(self.tick_sq_err))) if self.tick_sq_err.size else float("nan")

    def horizon_rmse(self, h) -> float:
        e = self.horizon_sq_err.get(h, np.array([]))
        return float(np.sqrt(np.mean(e))) if len(e) else float("nan")


def _truth_state(obstacle, t, method):
    """True filter state of ``obstacle`` at ``t`` for NEES, or ``None`` if the motion has no state."""
    m = obstacle.motion
    if not hasattr(m, "state"):
        return None
    s = m.state(t)
    if method == "ukf":
        return s
    eps = 1e-4
    v = (m.state(t + eps) - s)[[6, 7, 5]] / eps
    return np.array([s[6], v[0], s[7], v[1], s[5], v[2]])


def score_run(scene, frames, method="ukf", horizons=(0.1, 0.5, 1.0), warmup=1.0, query_every=None,
              rate=None, obs_rate=None, **overrides) -> dict:
    """Track ``frames`` online with one ``method`` filter per moving obstacle and score the tracks.

    After each frame (once a track is ``warmup`` seconds old, every ``query_every`` seconds,
    default every frame) the horizon is predicted to ``max(horizons)`` at ``1/f_P`` and compared with
    the true positions at ``t + h``. Tick errors compare :meth:`_Track.estimate` at the f_P ticks
    with the truth. NEES (state) is computed at every filter step where the motion exposes its true
    state (setpoint motions); NIS at every accepted update. Returns name -> :class:`TrackScore`.
    """
    st = SceneTracker(scene, method=method, rate=rate, obs_rate=obs_rate, overrides=overrides)
    obstacles = {o.name: o for o in scene.obstacles}
    hmax = max(horizons)
    h_err: dict[str, dict[float, list[float]]] = {name: {h: [] for h in horizons} for name in st.tracks}
    last_query = {name: -np.inf for name in st.tracks}
    for f in frames:
        st.process(f)
        for name, tr in st.tracks.items():
            if not tr.initialized or f.t < tr.times[0] + warmup - 1e-9:
                continue
            if query_every is not None and f.t < last_query[name] + query_every - 1e-9:
                continue
            last_query[name] = f.t
            hz = tr.predict_horizon(hmax)
            for h in horizons:
                mu, _ = hz.at(tr.t + h)
                true = obstacles[name].pose(tr.t + h)[:3, 3]
                h_err[name][h].append(float(np.sum((mu[:3] - true) ** 2)))
    out = {}
    for name, tr in st.tracks.items():
        o = obstacles[name]
        tick_err = []
        if tr.times:
            rate_p = tr.config.rate
            assert tr.t is not None           # a track with a history has started
            k0 = int(np.ceil((tr.times[0] + warmup) * rate_p - 1e-9))
            for k in range(k0, int(np.floor(tr.t * rate_p + 1e-9)) + 1):
                t = k / rate_p
                mu, _ = tr.estimate(t)
                tick_err.append(float(np.sum((mu[:3] - o.pose(t)[:3, 3]) ** 2)))
        nees_d = {}
        if hasattr(o.motion, "state"):
            for t, x, P in zip(tr.times, tr.means, tr.covs):
                xt = _truth_state(o, t, tr.method)
                angles = ANGLES if tr.method == "ukf" else ()
                nees_d[round(t, 6)] = nees(xt, x, P, angles)
        outl = sum(1 for fr in frames if (ob := fr.observations.get(name)) is not None and ob.outlier)
        rej_t = {round(r.t, 6) for r in tr.rejected}
        rej_out = sum(1 for fr in frames if (ob := fr.observations.get(name)) is not None and ob.outlier
                      and round(fr.t, 6) in rej_t)
        out[name] = TrackScore(name=name, method=tr.method, dim_x=tr.dim_x, dim_z=tr.dim_z, track=tr,
                               tick_sq_err=np.array(tick_err),
                               horizon_sq_err={h: np.array(v) for h, v in h_err[name].items()},
                               nis={round(t, 6): v for t, v in tr.nis_log}, nees=nees_d,
                               outliers=outl, rejected_outliers=rej_out, rejected=len(tr.rejected))
    return out
