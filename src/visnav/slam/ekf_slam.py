"""Bearing-only EKF SLAM over ``[x, y, theta, landmarks]`` (Kim et al., URAI 2006, Sections 3-4).

The state, its prediction (Eq. 4-7: ``F_x``, ``F_u``, ``Q``) and its update (Eq. 8-17: bearing ``h``,
``H``, ``V``) run in the one :class:`visnav.estimation.EKF`; this module adds what SLAM needs around
it: association by object identity (a recognised object id, an MRCLAM barcode), NIS gating against
wrong recognitions (counted), the landmark initialisation strategy
(:mod:`visnav.slam.initialization`), robust handling of bad input (a NaN bearing is a counted
rejection, never a NaN in the state) and the per-step record of the robot pose and covariance.

The robot sees only :class:`~visnav.sensors.OdometryLog` samples and ``(t, object id, bearing)``
triples; ground truth enters nowhere.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_positive
from visnav.estimation import EKF, BearingModel, MeasurementModel, MotionModel
from visnav.sensors import OdometryLog
from visnav.slam.initialization import LandmarkInitializer, landmark_point, make_initializer
from visnav.slam.models import InverseDepthBearingModel, RateOdometryModel
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = ["BearingOnlySlam", "LandmarkEstimate", "SlamResult", "SlamStats"]


@dataclass(frozen=True)
class LandmarkEstimate:
    """One landmark of the filter: world position ``mean_xy`` (2,) m, covariance ``cov`` (2, 2) m^2.

    ``registered_t_s`` is when it entered the filter. ``registered`` says whether it is part of the
    map: always for the delayed modes (they add a landmark only once registered); in the
    inverse-depth mode once its position is known to the initialiser's ``register_std_m``
    (:class:`~visnav.slam.initialization.InverseDepthInitializer`), else it is a candidate that only
    corrects the robot.
    """

    landmark_id: int
    mean_xy: FloatArray
    cov: FloatArray
    registered_t_s: float
    n_updates: int
    parametrisation: str  # "point" or "inverse-depth"
    registered: bool = True


@dataclass
class SlamStats:
    """Counters of what happened to the observations (reported in ``metrics.json``)."""

    n_observations: int = 0
    n_updates: int = 0
    n_rejected_gate: int = 0  # NIS over the gate: likely wrong recognitions
    n_rejected_invalid: int = 0  # NaN / infinite bearings
    n_rejected_init: int = 0  # inconsistent with a pending landmark's particles
    n_outside_odometry: int = 0  # time stamps outside the odometry span
    n_registered: int = 0
    n_reseeded: int = 0  # landmarks removed after repeated gate failures, then started afresh
    update_us: list[float] = field(default_factory=list)
    nis: list[float] = field(default_factory=list)

    @property
    def rejected_observations(self) -> int:
        return self.n_rejected_gate + self.n_rejected_invalid + self.n_rejected_init

    def as_dict(self) -> dict[str, float | int]:
        upd = np.asarray(self.update_us)
        nis = np.asarray(self.nis)
        return {
            "n_observations": self.n_observations,
            "n_updates": self.n_updates,
            "rejected_observations": self.rejected_observations,
            "n_rejected_gate": self.n_rejected_gate,
            "n_rejected_invalid": self.n_rejected_invalid,
            "n_rejected_init": self.n_rejected_init,
            "n_outside_odometry": self.n_outside_odometry,
            "n_registered": self.n_registered,
            "n_reseeded": self.n_reseeded,
            "update_us_median": float(np.median(upd)) if upd.size else 0.0,
            "nis_mean": float(nis.mean()) if nis.size else 0.0,
        }


@dataclass(frozen=True)
class SlamResult:
    """The output of :meth:`BearingOnlySlam.run`.

    Attributes
    ----------
    trajectory : Trajectory
        Estimated ``T_world_robot`` after each odometry step (the odometry time stamps).
    pose_covs : ndarray of shape (N, 3, 3)
        The robot block of ``P`` at those times.
    landmarks : dict[int, LandmarkEstimate]
        The map at the end.
    pending : dict[int, tuple[ndarray (2,), ndarray (2, 2)]]
        Landmarks still being initialised at the end (delayed modes).
    stats : SlamStats
    init_mode : str
    wall_time_s : float
        Processing time of the whole run (excluding recording), seconds.
    robot_extra : ndarray of shape (N, r - 3)
        The robot states after the pose at those times (odometry calibration ``[k_v, k_w]`` with
        :class:`~visnav.slam.models.CalibratedOdometryModel`; width 0 for a bare pose).
    """

    trajectory: Trajectory
    pose_covs: FloatArray
    landmarks: dict[int, LandmarkEstimate]
    pending: dict[int, tuple[FloatArray, FloatArray]]
    stats: SlamStats
    init_mode: str
    wall_time_s: float
    robot_extra: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))

    def landmark_arrays(
        self, *, registered_only: bool = False
    ) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
        """``(ids (L,), means (L, 2), covariances (L, 2, 2))`` sorted by id (only the registered ones
        with ``registered_only``)."""
        ids = np.array(
            sorted(i for i, lm in self.landmarks.items() if lm.registered or not registered_only),
            dtype=np.int64,
        )
        means = np.array([self.landmarks[i].mean_xy for i in ids]).reshape(-1, 2)
        covs = np.array([self.landmarks[i].cov for i in ids]).reshape(-1, 2, 2)
        return ids, means, covs


class BearingOnlySlam:
    """EKF SLAM from odometry and bearings to identified objects.

    Parameters
    ----------
    bearing_sigma_rad : float, default=0.01
        Standard deviation of a bearing (the ``R`` of Eq. 14), rad.
    init_mode : str or LandmarkInitializer, default="inverse-depth"
        ``"paper"``, ``"consistent"``, ``"inverse-depth"`` (see :mod:`visnav.slam.initialization`) or a
        configured strategy object (copied at each :meth:`reset`).
    motion : MotionModel, default=RateOdometryModel()
        Prediction model (Eq. 4-7). A model with a ``state_dim`` attribute larger than 3 (e.g.
        :class:`~visnav.slam.models.CalibratedOdometryModel`) extends the robot block after the pose
        with its ``initial_state()`` / ``initial_cov()``.
    gate_probability : float or None, default=0.999
        NIS gate on each update (chi-square, 1 dof); ``None`` accepts everything.
    max_gap_s : float, default=1.0
        A longer odometry gap is still predicted (the robot kept the last command) but also counted.
    iterations : int, default=1
        Gauss-Newton iterations of the update (iterated EKF, Bell & Cathey 1993): 1 is the plain EKF
        of Eq. 11-14; more relinearise ``h`` at the updated robot and landmark before the covariance
        update, which matters when a bearing arrives after a long blind stretch.

    Examples
    --------
    >>> slam = BearingOnlySlam(bearing_sigma_rad=0.01, init_mode="inverse-depth")
    >>> _ = slam.reset([0.0, 0.0, 0.0], np.diag([1e-6, 1e-6, 1e-6]))
    >>> slam.observe(3, 0.2, rng=np.random.default_rng(0))
    'registered'
    """

    def __init__(
        self,
        *,
        bearing_sigma_rad: float = 0.01,
        init_mode: str | LandmarkInitializer = "inverse-depth",
        motion: MotionModel | None = None,
        gate_probability: float | None = 0.999,
        max_gap_s: float = 1.0,
        iterations: int = 1,
    ) -> None:
        self.iterations = iterations
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise ConfigError(f"iterations ({iterations!r}) must be an integer >= 1")
        self.bearing_sigma_rad = bearing_sigma_rad
        self.init_mode = init_mode
        self.motion = motion
        self.gate_probability = gate_probability
        self.max_gap_s = max_gap_s
        check_positive("bearing_sigma_rad", bearing_sigma_rad)
        check_positive("max_gap_s", max_gap_s)
        if gate_probability is not None and not 0.0 < gate_probability < 1.0:
            raise ConfigError(f"gate_probability ({gate_probability!r}) must be in (0, 1) or None")
        self._initializer_template = make_initializer(init_mode) if isinstance(init_mode, str) else init_mode

    # ------------------------------------------------------------------ step by step
    def reset(self, start_pose: ArrayLike, start_cov: ArrayLike) -> BearingOnlySlam:
        """Start a new map at ``start_pose`` (3,) with covariance ``start_cov`` (3, 3); returns self.

        A motion model with extra robot states appends its prior mean and covariance after the pose.
        """
        self.motion_ = cast(MotionModel, self.motion if self.motion is not None else RateOdometryModel())
        mean = np.asarray(start_pose, dtype=float).reshape(-1)
        cov = np.asarray(start_cov, dtype=float)
        if int(getattr(self.motion_, "state_dim", 3)) > 3:
            extra_mean = np.asarray(self.motion_.initial_state(), dtype=np.float64)  # type: ignore[attr-defined]
            extra_cov = np.asarray(self.motion_.initial_cov(), dtype=np.float64)  # type: ignore[attr-defined]
            if mean.shape != (3,) or cov.shape != (3, 3):
                raise ConfigError(f"start pose must be (3,), its cov (3, 3), got {mean.shape}, {cov.shape}")
            k = extra_mean.shape[0]
            full = np.zeros((3 + k, 3 + k))
            full[:3, :3] = cov
            full[3:, 3:] = extra_cov
            mean, cov = np.concatenate([mean, extra_mean]), full
        self.ekf_ = EKF(mean, cov)
        self.initializer_ = _fresh(self._initializer_template)
        self.stats_ = SlamStats()
        self.registered_t_s_: dict[int, float] = {}
        self.n_updates_: dict[int, int] = {}
        self._point_model = BearingModel(sigma_rad=self.bearing_sigma_rad)
        self._idepth_model = InverseDepthBearingModel(sigma_rad=self.bearing_sigma_rad)
        self.t_s_ = 0.0
        return self

    @property
    def mode(self) -> str:
        return self._initializer_template.mode

    def predict(self, v_mps: float, omega_radps: float, dt_s: float) -> None:
        """Propagate the robot by the command ``(v, omega)`` held for ``dt_s`` seconds (Eq. 4-7)."""
        if dt_s <= 0:
            return
        self.ekf_.predict(self.motion_, (v_mps, omega_radps), dt_s)
        self.t_s_ += dt_s

    def observe(self, landmark_id: int, bearing_rad: float, rng: np.random.Generator) -> str:
        """Fuse one bearing (rad, robot frame) to object ``landmark_id``.

        Returns ``"updated"``, ``"pending"``/``"registered"`` (initialisation), or ``"rejected"``
        (NaN bearing, NIS over the gate, or inconsistent with a pending landmark); never raises on a
        bad measurement and never lets one into the state.
        """
        stats = self.stats_
        stats.n_observations += 1
        if not math.isfinite(bearing_rad):
            stats.n_rejected_invalid += 1
            return "rejected"
        ekf = self.ekf_
        lid = int(landmark_id)
        if not ekf.has_landmark(lid):
            outcome = self.initializer_.observe(ekf, lid, float(bearing_rad), self.bearing_sigma_rad, rng)
            if outcome == "rejected":
                stats.n_rejected_init += 1
            elif outcome == "registered":
                stats.n_registered += 1
                self.registered_t_s_[lid] = self.t_s_
                self.n_updates_[lid] = 0
            return outcome
        model = cast(
            MeasurementModel,
            self._idepth_model if ekf.landmark_mean(lid).shape[0] == 4 else self._point_model,
        )
        t0 = time.perf_counter()
        try:
            if self.iterations > 1:
                model = iterated_linearisation(ekf, lid, bearing_rad, model, self.iterations)
            result = ekf.update([bearing_rad], model, lid, gate_probability=self.gate_probability)
        except (ValueError, np.linalg.LinAlgError):  # degenerate geometry: robot on the landmark
            stats.n_rejected_invalid += 1
            return "rejected"
        stats.update_us.append((time.perf_counter() - t0) * 1e6)
        if not result.accepted:
            stats.n_rejected_gate += 1
            if self.initializer_.gated(ekf, lid):
                stats.n_reseeded += 1
                self.registered_t_s_.pop(lid, None)
                self.n_updates_.pop(lid, None)
            return "rejected"
        stats.n_updates += 1
        stats.nis.append(result.nis)
        self.n_updates_[lid] += 1
        self.initializer_.maintain(ekf, lid)
        return "updated"

    def landmarks(self) -> dict[int, LandmarkEstimate]:
        """Every landmark of the filter as a point with its 2 x 2 covariance (``registered``: in the map)."""
        registered_fn = getattr(self.initializer_, "registered", None)
        registered = set(registered_fn(self.ekf_)) if callable(registered_fn) else set(self.ekf_.landmark_ids)
        auxiliary_fn = getattr(self.initializer_, "auxiliary_ids", None)  # state blocks that are no landmark
        auxiliary = set(auxiliary_fn()) if callable(auxiliary_fn) else set()
        out = {}
        for lid in self.ekf_.landmark_ids:
            if lid in auxiliary:
                continue
            mean, cov = landmark_point(self.ekf_, lid)
            kind = "point" if self.ekf_.landmark_mean(lid).shape[0] == 2 else "inverse-depth"
            out[lid] = LandmarkEstimate(
                lid, mean, cov, self.registered_t_s_[lid], self.n_updates_[lid], kind, lid in registered
            )
        return out

    # ------------------------------------------------------------------ whole logs
    def run(
        self,
        odometry: OdometryLog,
        obs_t_s: ArrayLike,
        obs_ids: ArrayLike,
        obs_bearing_rad: ArrayLike,
        *,
        start_pose: ArrayLike,
        start_cov: ArrayLike,
        rng: np.random.Generator,
    ) -> SlamResult:
        """Process an odometry log and time-stamped bearings in time order.

        Odometry sample ``i`` holds from ``t_s[i]`` to ``t_s[i + 1]``; a bearing at time ``t`` in that
        interval is fused after predicting to ``t`` (several at one time stamp one after another).
        The filter starts at ``odometry.t_s[0]`` with ``start_pose`` / ``start_cov``. Bearings outside
        the odometry span are counted in ``n_outside_odometry`` and skipped.
        """
        t_obs = np.asarray(obs_t_s, dtype=float).reshape(-1)
        ids = np.asarray(obs_ids).reshape(-1).astype(np.int64)
        bearings = np.asarray(obs_bearing_rad, dtype=float).reshape(-1)
        if not (t_obs.shape == ids.shape == bearings.shape):
            raise ConfigError(
                f"observation arrays differ in length: {t_obs.shape}, {ids.shape}, {bearings.shape}"
            )
        if t_obs.size > 1 and np.any(np.diff(t_obs) < 0):
            raise ConfigError("observation times must be non-decreasing")
        if len(odometry) < 2:
            raise ConfigError(f"odometry has {len(odometry)} samples; need at least 2")
        self.reset(start_pose, start_cov)
        t_odo = odometry.t_s
        v, w = odometry.v_mps, odometry.omega_radps
        n = len(odometry)
        poses = np.empty((n, 3))
        covs = np.empty((n, 3, 3))
        extra = np.empty((n, self.ekf_.robot_dim - 3))
        inside = (t_obs >= t_odo[0]) & (t_obs < t_odo[-1])
        self.stats_.n_outside_odometry = int(np.count_nonzero(~inside))
        # observations of interval i are obs[first[i]:first[i + 1]]
        first = np.searchsorted(t_obs, t_odo, side="left")
        self.t_s_ = float(t_odo[0])
        poses[0], covs[0] = self.ekf_.robot_mean[:3], self.ekf_.robot_cov[:3, :3]
        extra[0] = self.ekf_.robot_mean[3:]
        t0 = time.perf_counter()
        ekf = self.ekf_
        for i in range(n - 1):
            t_now = float(t_odo[i])
            for j in range(int(first[i]), int(first[i + 1])):
                self.predict(v[i], w[i], float(t_obs[j]) - t_now)
                t_now = float(t_obs[j])
                self.t_s_ = t_now
                self.observe(int(ids[j]), float(bearings[j]), rng)
            self.predict(v[i], w[i], float(t_odo[i + 1]) - t_now)
            self.t_s_ = float(t_odo[i + 1])
            robot_mean = ekf.robot_mean
            poses[i + 1] = robot_mean[:3]
            covs[i + 1] = ekf.robot_cov[:3, :3]
            extra[i + 1] = robot_mean[3:]
        wall = time.perf_counter() - t0
        return SlamResult(
            trajectory=Trajectory(t_odo, poses),
            pose_covs=covs,
            landmarks=self.landmarks(),
            pending=self.initializer_.pending(),
            stats=self.stats_,
            init_mode=self.mode,
            wall_time_s=wall,
            robot_extra=extra,
        )


class _Linearised:
    """A measurement model linearised at ``(robot_i, landmark_i)`` instead of the filter's mean.

    For the state ``(robot_0, landmark_0)`` the EKF passes in, it predicts
    ``h(x_i) + H_i (x_0 - x_i)`` with Jacobian ``H_i``: the EKF's standard update with this model is
    the last Gauss-Newton step of the iterated EKF.
    """

    def __init__(self, base: MeasurementModel, robot_i: FloatArray, landmark_i: FloatArray) -> None:
        self.base = base
        self.robot_i = robot_i
        self.landmark_i = landmark_i
        self.dim = base.dim
        self.landmark_dim = int(landmark_i.shape[0])

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        assert landmark is not None
        H_r, H_l = self.base.jacobians(self.robot_i, self.landmark_i)
        dr = robot[:3] - self.robot_i
        dr[2] = math.remainder(dr[2], 2 * math.pi)
        z_i = self.base.predict(self.robot_i, self.landmark_i)
        return z_i + H_r @ dr + H_l @ (landmark - self.landmark_i)

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        return self.base.jacobians(self.robot_i, self.landmark_i)

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        return self.base.residual(z, z_pred)

    def noise_cov(self) -> FloatArray:
        return self.base.noise_cov()


def iterated_linearisation(
    ekf: EKF, landmark_id: int, bearing_rad: float, model: MeasurementModel, iterations: int
) -> MeasurementModel:
    """Gauss-Newton iterations of the update on the robot and landmark block (iterated EKF).

    ``x_{i+1} = x_0 + K_i (z - h(x_i) - H_i (x_0 - x_i))``, ``K_i = P H_i^T (H_i P H_i^T + R)^-1`` over
    the (3 + k) observed components (``h`` depends on no others); returns the model linearised at the
    last iterate, for :meth:`EKF.update` to apply to the whole state and covariance.
    """
    from visnav.slam.initialization import landmark_slot

    start = landmark_slot(ekf, landmark_id)
    k = ekf.landmark_mean(landmark_id).shape[0]
    idx = np.r_[0:3, start : start + k]
    P = ekf.marginal_cov(idx)
    x0 = ekf.x[idx].copy()
    xi = x0.copy()
    R = model.noise_cov()
    z = np.array([bearing_rad])
    for _ in range(iterations - 1):
        H_r, H_l = model.jacobians(xi[:3], xi[3:])
        H = np.hstack([H_r, H_l])
        S = H @ P @ H.T + R
        dx = x0 - xi
        dx[2] = math.remainder(dx[2], 2 * math.pi)
        nu = model.residual(z, model.predict(xi[:3], xi[3:])) - H @ dx
        step = (P @ H.T @ np.linalg.solve(S, nu)).ravel()
        x_new = x0 + step
        if not np.all(np.isfinite(x_new)):
            break
        converged = np.max(np.abs(x_new - xi)) < 1e-6
        xi = x_new
        if converged:
            break
    return _Linearised(model, xi[:3].copy(), xi[3:].copy())


def _fresh(initializer: LandmarkInitializer) -> LandmarkInitializer:
    """A copy of a strategy with its configuration and none of its state."""
    if dataclasses.is_dataclass(initializer) and not isinstance(initializer, type):
        return dataclasses.replace(initializer)  # type: ignore[return-value]
    return initializer
