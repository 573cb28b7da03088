"""Models the bearing-only SLAM adds to :mod:`visnav.estimation`: inverse-depth landmarks and a
rate-based odometry noise model.

Both follow the :class:`~visnav.estimation.models.MeasurementModel` /
:class:`~visnav.estimation.models.MotionModel` protocols, so the one
:class:`~visnav.estimation.ekf.EKF` runs them unchanged (a new sensor is a new model, not a new filter).

Inverse-depth landmarks (Civera, Davison, Montiel, "Inverse depth parametrization for monocular
SLAM", IEEE T-RO 24(5), 2008), written here for the plane: a landmark first seen from the robot
position ``(x0, y0)`` along the world direction ``phi`` at inverse distance ``rho`` is the point

    p = [x0, y0] + (1 / rho) [cos phi, sin phi].

A bearing ``z = atan2(d_y, d_x) - theta`` with ``d = rho ([x0, y0] - [x, y]) + [cos phi, sin phi]``
(``d`` is ``rho (p - robot)``: same direction for ``rho > 0``) is close to linear in ``rho`` even when
the depth is unknown, which lets a landmark enter the filter on its first sighting (undelayed), with
an honest Gaussian over ``rho`` that covers "anywhere from ``1 / (rho + 2 sigma)`` to infinity".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, check_non_negative, check_positive
from visnav.estimation import UnicycleModel
from visnav.geometry import arc_step, wrap_angle

FloatArray = NDArray[np.float64]

__all__ = [
    "CalibratedOdometryModel",
    "InverseDepthBearingModel",
    "RateOdometryModel",
    "inverse_depth_to_point",
]


@dataclass(frozen=True, kw_only=True)
class InverseDepthBearingModel:
    """Bearing to an inverse-depth landmark ``l = [x0, y0, phi, rho]`` (the plane version of Civera 2008).

    ``h(x_r, l) = atan2(d_y, d_x) - theta``, ``d = rho ([x0, y0] - [x, y]) + [cos phi, sin phi]``.
    With ``q = |d|^2`` the Jacobians are (the Eq. 15-17 pattern of the seed paper, chained through d)::

        dh/dx_r = [rho d_y / q, -rho d_x / q, -1]
        dh/dl   = [-rho d_y / q, rho d_x / q, (d_x cos phi + d_y sin phi) / q,
                   (d_x (y0 - y) - d_y (x0 - x)) / q]

    Parameters
    ----------
    sigma_rad : float
        Standard deviation of the bearing noise, rad.
    """

    sigma_rad: float
    dim: int = 1
    landmark_dim: int = 4

    def __post_init__(self) -> None:
        check_positive("sigma_rad", self.sigma_rad)

    def _d(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[float, float, float, float, float]:
        if landmark is None or np.shape(landmark) != (4,):
            raise ValueError(f"this model observes a landmark of dimension 4, got {landmark!r}")
        x0, y0, phi, rho = (float(v) for v in landmark)
        ax, ay = x0 - float(robot[0]), y0 - float(robot[1])
        dx, dy = rho * ax + np.cos(phi), rho * ay + np.sin(phi)
        return dx, dy, ax, ay, rho

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        dx, dy, _, _, _ = self._d(robot, landmark)
        return np.array([wrap_angle(np.arctan2(dy, dx) - robot[2])])

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        dx, dy, ax, ay, rho = self._d(robot, landmark)
        q = dx * dx + dy * dy
        if q < 1e-18:
            raise ValueError("inverse-depth bearing undefined: the robot stands on the landmark")
        assert landmark is not None
        phi = float(landmark[2])
        H_r = np.array([[rho * dy / q, -rho * dx / q, -1.0]])
        H_l = np.array(
            [
                [
                    -rho * dy / q,
                    rho * dx / q,
                    (dx * np.cos(phi) + dy * np.sin(phi)) / q,
                    (dx * ay - dy * ax) / q,
                ]
            ]
        )
        return H_r, H_l

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        return wrap_angle(np.asarray(z, dtype=float) - z_pred)

    def noise_cov(self) -> FloatArray:
        return np.array([[self.sigma_rad**2]])


def inverse_depth_to_point(landmark: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The Euclidean point of an inverse-depth landmark and its Jacobian.

    Parameters
    ----------
    landmark : array of shape (4,), ``[x0_m, y0_m, phi_rad, rho_per_m]`` with ``rho != 0``.

    Returns
    -------
    point : ndarray of shape (2,), world frame, metres.
    J : ndarray of shape (2, 4), ``d point / d landmark``.
    """
    x0, y0, phi, rho = (float(v) for v in landmark)
    if rho == 0.0:
        raise ValueError("inverse depth rho is 0: the landmark is at infinity")
    c, s = np.cos(phi), np.sin(phi)
    point = np.array([x0 + c / rho, y0 + s / rho])
    J = np.array([[1.0, 0.0, -s / rho, -c / rho**2], [0.0, 1.0, c / rho, -s / rho**2]])
    return point, J


@dataclass(frozen=True, kw_only=True)
class RateOdometryModel:
    """Unicycle motion (exact arcs, Eq. 4-7) with odometry noise that grows with distance and turn.

    :class:`~visnav.estimation.models.UnicycleModel` puts white noise of a fixed standard deviation on
    the velocities, so the pose variance a second of driving adds depends on the odometry rate. Here
    the variance of the increments ``ds = v dt`` and ``dtheta = omega dt`` is

        var(ds)     = k_ds^2 |ds|  + k_dt_v^2 dt
        var(dtheta) = k_dth^2 |dtheta| + k_dth_ds^2 |ds| + k_dt_w^2 dt
                      + k_dth_spot^2 max(|dtheta| - |ds| / spot_radius_m, 0)

    (random walks in distance travelled, angle turned and time), which is the same for any rate and
    is zero for a robot standing still except for the small time terms. ``Q`` on ``(v, omega)`` is
    that divided by ``dt^2``. The last term is the angle turned *on the spot* (the part of the turn
    beyond a turning radius of ``spot_radius_m``): a robot turning in place slips far more per radian
    than one turning while it drives (MRCLAM's commanded velocities, measured on Dataset 6 robots 1-2:
    heading error 0.30 rad per square-root radian over 1-s windows of turning on the spot, 0.13 while
    driving), and a noise model without it cannot explain the heading a spin loses.

    Parameters
    ----------
    k_ds : float, default=0.1, m^(1/2): distance noise per square-root metre.
    k_dth : float, default=0.1, rad^(1/2): heading noise per square-root radian turned.
    k_dth_ds : float, default=0.1, rad / m^(1/2): heading noise per square-root metre (slip, bumps).
    k_dt_v : float, default=0.01, m / s^(1/2); k_dt_w : float, default=0.02, rad / s^(1/2).
    k_dth_spot : float, default=0.0, rad^(1/2): extra heading noise per square-root radian turned on
        the spot.
    spot_radius_m : float, default=0.1: turning radius below which a turn counts as on the spot.

    The defaults are deliberately generous (a robot whose commanded or encoder odometry slips by
    several per cent, lags its commands, or runs over carpet); the same values serve the simulated
    living room and every MRCLAM robot.
    """

    k_ds: float = 0.1
    k_dth: float = 0.1
    k_dth_ds: float = 0.1
    k_dt_v: float = 0.01
    k_dt_w: float = 0.02
    k_dth_spot: float = 0.0
    spot_radius_m: float = 0.1
    control_dim: int = 2

    def __post_init__(self) -> None:
        for name in ("k_ds", "k_dth", "k_dth_ds", "k_dth_spot"):
            check_non_negative(name, getattr(self, name))
        check_positive("k_dt_v", self.k_dt_v)
        check_positive("k_dt_w", self.k_dt_w)
        check_positive("spot_radius_m", self.spot_radius_m)

    def increment_variances(
        self, ds_m: FloatArray, dtheta_rad: FloatArray, dt_s: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """``(var(ds), var(dtheta))`` of odometry increments (any shape, the class docstring's formula)."""
        ds, dth = np.abs(ds_m), np.abs(dtheta_rad)
        var_ds = self.k_ds**2 * ds + self.k_dt_v**2 * dt_s
        spot = np.maximum(dth - ds / self.spot_radius_m, 0.0)
        var_dth = self.k_dth**2 * dth + self.k_dth_ds**2 * ds + self.k_dt_w**2 * dt_s
        var_dth = var_dth + self.k_dth_spot**2 * spot
        return var_ds, var_dth

    def predict(self, robot: FloatArray, u: FloatArray, dt_s: float) -> FloatArray:
        return _UNICYCLE.predict(robot, u, dt_s)

    def jacobians(self, robot: FloatArray, u: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        return _UNICYCLE.jacobians(robot, u, dt_s)

    def control_cov(self, u: FloatArray, dt_s: float) -> FloatArray:
        if not dt_s > 0:
            raise ConfigError(f"dt_s ({dt_s!r}) must be > 0 for a rate-based noise model")
        var_ds, var_dth = self.increment_variances(
            np.array(float(u[0]) * dt_s), np.array(float(u[1]) * dt_s), np.array(dt_s)
        )
        return np.diag([float(var_ds), float(var_dth)]) / dt_s**2


_UNICYCLE = UnicycleModel()


@dataclass(frozen=True, kw_only=True)
class CalibratedOdometryModel:
    """Odometry with online calibration: robot block ``[x, y, theta, k_w]`` (r = 4) or, with
    ``speed_scale=True``, ``[x, y, theta, k_v, k_w]`` (r = 5).

    The robot moves by the command scaled by two unknown factors, ``v_true = k_v v``,
    ``omega_true = k_w omega`` (commanded velocities that over-travel or over-turn by a few per cent,
    wheel radii or a wheel base a little off), and the factors drift slowly (random walks)::

        [x, y, theta]' = arc_step([x, y, theta], k_v v dt, k_w omega dt)      (Eq. 4-7, scaled)
        [k_v, k_w]'    = [k_v, k_w] + [n_kv, n_kw],  var(n_k) = walk_k^2 dt

    Jacobians: with ``(F_x^u, F_u^u)`` the unicycle's at the scaled command,
    ``F_x = [[F_x^u, F_u^u diag(v, omega)], [0, I_2]]`` (5 x 5) and, on the noise input
    ``[n_v, n_omega, n_kv, n_kw]`` (command noise before scaling, then the walks),
    ``F_u = [[F_u^u diag(k_v, k_w), 0], [0, I_2]]`` (5 x 4) with ``Q = diag(Q_odo(u, dt), walk^2 dt)``
    (4 x 4, ``Q_odo`` from :class:`RateOdometryModel`). Bearings see the pose only, so their robot
    Jacobian (1 x 3) is zero-padded by the EKF and the factors are learnt through their correlation
    with the pose. Without ``k_v`` (the default) its row and column are dropped (``k_v = 1``).

    Why ``k_v`` is off by default: bearings carry no scale, so in bearing-only SLAM the map's scale
    comes from the odometry alone and ``k_v`` is unobservable (a gauge freedom held only by its
    prior); estimating it lets the whole map drift in scale. ``k_w`` is observable (the heading is
    fixed by the bearings to mapped landmarks).

    Parameters
    ----------
    odometry : RateOdometryModel
        Noise on the commanded ``(v, omega)`` (the un-modelled, non-systematic part).
    sigma_k_v, sigma_k_w : float, default=0.05
        Prior standard deviation of the factors around 1 (a 5 % calibration error is 1 sigma).
    walk_k_v, walk_k_w : float, default=1e-3
        Random-walk intensity of the factors, 1 / s^(1/2).
    speed_scale : bool, default=False
        Also estimate ``k_v``.
    """

    odometry: RateOdometryModel = field(default_factory=RateOdometryModel)
    sigma_k_v: float = 0.05
    sigma_k_w: float = 0.05
    walk_k_v: float = 1e-3
    walk_k_w: float = 1e-3
    speed_scale: bool = False
    control_dim: int = 2

    @property
    def state_dim(self) -> int:
        """Size of the robot block: 5 with ``k_v``, else 4."""
        return 5 if self.speed_scale else 4

    def __post_init__(self) -> None:
        for name in ("sigma_k_v", "sigma_k_w", "walk_k_v", "walk_k_w"):
            check_positive(name, getattr(self, name))

    def initial_state(self) -> FloatArray:
        """The calibration states' prior mean: ``[k_v, k_w] = [1, 1]`` or ``[k_w] = [1]``."""
        return np.ones(self.state_dim - 3)

    def initial_cov(self) -> FloatArray:
        """Their prior covariance, ``diag(sigma_k_v^2, sigma_k_w^2)`` (or ``[[sigma_k_w^2]]``)."""
        sig = [self.sigma_k_v, self.sigma_k_w] if self.speed_scale else [self.sigma_k_w]
        return np.diag(np.square(sig))

    def _factors(self, robot: FloatArray) -> tuple[float, float]:
        if self.speed_scale:
            return float(robot[3]), float(robot[4])
        return 1.0, float(robot[3])

    def predict(self, robot: FloatArray, u: FloatArray, dt_s: float) -> FloatArray:
        kv, kw = self._factors(robot)
        pose = arc_step(robot[:3], kv * u[0] * dt_s, kw * u[1] * dt_s)
        return np.concatenate([pose, robot[3 : self.state_dim]])

    def jacobians(self, robot: FloatArray, u: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        kv, kw = self._factors(robot)
        v, w = float(u[0]), float(u[1])
        F_xu, F_uu = _UNICYCLE.jacobians(robot[:3], np.array([kv * v, kw * w]), dt_s)
        r = self.state_dim
        F_x = np.eye(r)
        F_x[:3, :3] = F_xu
        if self.speed_scale:
            F_x[:3, 3] = F_uu[:, 0] * v
        F_x[:3, r - 1] = F_uu[:, 1] * w
        F_u = np.zeros((r, r - 1))
        F_u[:3, 0] = F_uu[:, 0] * kv
        F_u[:3, 1] = F_uu[:, 1] * kw
        F_u[3:, 2:] = np.eye(r - 3)
        return F_x, F_u

    def control_cov(self, u: FloatArray, dt_s: float) -> FloatArray:
        walks = [self.walk_k_v, self.walk_k_w] if self.speed_scale else [self.walk_k_w]
        q = self.state_dim - 1
        Q = np.zeros((q, q))
        Q[:2, :2] = self.odometry.control_cov(u, dt_s)
        Q[2:, 2:] = np.diag(np.square(walks) * dt_s)
        return Q
