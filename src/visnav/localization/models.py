"""Observation models of paper 000-1 ("Kalman Filter Framework"): walls, vanishing points, building corners.

Each model implements :class:`visnav.estimation.models.MeasurementModel` and observes the robot pose
``x_r = (x, y, theta)`` and one *building offset* landmark ``l = (dx_m, dy_m, dphi_rad)``: the rough
map's error in the position and orientation of that building's outline (prior ``N(0, diag(sigma_p^2,
sigma_p^2, sigma_phi^2))`` from the map, see :attr:`visnav.maps.rough_map.Building.pose_cov`). Keeping
the map error in the state keeps the filter consistent when the same rough building is seen from many
poses; with ``l = 0`` the models are exactly the paper's ``z = H(X, M)``. A true map point ``p`` is
``c + R(dphi) (p - c) + (dx, dy)`` with ``c`` the building centroid.

Frames: world x east, y north; robot x forward, y left; camera (left camera at the robot origin,
horizontal optical axis along robot x) X right, Y down, Z forward; pixel ``u`` is the column, and the
wall model uses ``u - cx`` (as :class:`visnav.vision.walls.WallObservation`).

* :class:`WallModel`: the map wall ``y = A + B x`` (stored as ``n . p = rho``, ``n = (-sin theta_b,
  cos theta_b)``) in the camera frame is the vertical plane ``sin(phi) Z - cos(phi) X = rho_r`` with
  ``phi = theta - theta_b`` and ``rho_r = rho - n . r`` (robot position ``r``), which in disparity space
  is the line ``d = alpha + beta (u - cx)`` with ``alpha = f b sin(phi) / rho_r`` and
  ``beta = -b cos(phi) / rho_r`` (:meth:`visnav.vision.stereo.StereoCamera.vertical_plane_line`).
* :class:`VanishingPointModel`: ``z = pi/2 + theta_b - theta_vp`` (paper Eq. 3), predicted ``z = theta``
  (minus the building's ``dphi``); directions are defined modulo pi.
* :class:`CornerModel`: ``z = (u, d)`` of a map corner ``m``:
  ``x_c = (m_x - x) cos(theta) + (m_y - y) sin(theta)``,
  ``y_c = -(m_x - x) sin(theta) + (m_y - y) cos(theta)``
  (the paper's ``(m_x - x_p) sin(theta_p) - (m_y - y_p) cos(theta_p)`` is ``-y_c``),
  ``u = cx - f y_c / x_c``, ``d = f b / x_c``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.geometry import wrap_angle

FloatArray = NDArray[np.float64]

__all__ = ["CornerModel", "VanishingPointModel", "WallModel", "wrap_half_turn"]


def wrap_half_turn(angle_rad: NDArray | float) -> FloatArray:
    """Wrap angles of undirected lines to ``[-pi/2, pi/2)``."""
    return np.asarray((np.asarray(angle_rad, dtype=float) + np.pi / 2) % np.pi - np.pi / 2)


def _landmark(landmark: FloatArray | None) -> FloatArray:
    if landmark is None:
        return np.zeros(3)
    lm = np.asarray(landmark, dtype=float)
    if lm.shape != (3,):
        raise ValueError(f"building offset landmark must have shape (3,), got {lm.shape}")
    return lm


def _check_cov(name: str, cov: FloatArray, m: int) -> FloatArray:
    c = np.asarray(cov, dtype=float)
    if c.shape != (m, m) or not np.all(np.isfinite(c)):
        raise ConfigError(f"{name} must be a finite ({m}, {m}) covariance, got shape {c.shape}")
    return c


@dataclass(frozen=True, kw_only=True)
class WallModel:
    """Disparity-space line ``z = (alpha, beta)`` of a map wall (see the module docstring).

    Parameters
    ----------
    focal_px, baseline_m : float
        Stereo intrinsics ``f`` [px] and ``b`` [m].
    theta_b_rad : float
        Map direction of the wall.
    rho0_m : float
        Offset of the wall line from the building centroid: ``n . (p1 - c)`` [m].
    centroid_xy : array of shape (2,)
        Building centroid ``c`` [m].
    cov : array of shape (2, 2)
        Measurement noise of ``(alpha, beta)`` (from the wall fit).
    sigma_rho_m : float, default=0
        Extra independent error of the wall's offset (the map's per-vertex uncertainty) [m].
    at_robot : array of shape (3,), optional
        Pose where ``sigma_rho_m`` is propagated into ``noise_cov`` (the current estimate).
    sigma_dir_rad : float, default=0
        Independent error of the wall's own direction, a rotation about its midpoint (per-vertex map
        noise ``sigma_v`` on a wall of length ``L`` gives ``sqrt(2) sigma_v / L``), propagated at
        ``at_robot`` (needs ``midpoint_rel_xy``).
    midpoint_rel_xy : array of shape (2,), optional
        The wall's midpoint relative to the building centroid [m].
    """

    focal_px: float
    baseline_m: float
    theta_b_rad: float
    rho0_m: float
    centroid_xy: FloatArray
    cov: FloatArray
    sigma_rho_m: float = 0.0
    at_robot: FloatArray | None = None
    sigma_dir_rad: float = 0.0
    midpoint_rel_xy: FloatArray | None = None
    dim: int = 2
    landmark_dim: int = 3

    def _terms(
        self, robot: FloatArray, landmark: FloatArray | None
    ) -> tuple[float, float, float, FloatArray]:
        lm = _landmark(landmark)
        thb = self.theta_b_rad + lm[2]
        n = np.array([-np.sin(thb), np.cos(thb)])
        g = np.asarray(self.centroid_xy) + lm[:2] - robot[:2]
        rho = self.rho0_m + float(n @ g)
        if abs(rho) < 1e-6:
            raise ValueError("wall model undefined: the camera lies on the wall's plane")
        return float(robot[2] - thb), rho, thb, g

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        phi, rho, _, _ = self._terms(robot, landmark)
        return np.array(
            [self.focal_px * self.baseline_m * np.sin(phi) / rho, -self.baseline_m * np.cos(phi) / rho]
        )

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        phi, rho, thb, g = self._terms(robot, landmark)
        s, c = np.sin(phi), np.cos(phi)
        # d rho / d(x, y, theta, dx, dy, dphi) and d phi / d(...)
        d_rho = np.array(
            [
                np.sin(thb),
                -np.cos(thb),
                0.0,
                -np.sin(thb),
                np.cos(thb),
                -np.cos(thb) * g[0] - np.sin(thb) * g[1],
            ]
        )
        d_phi = np.array([0.0, 0.0, 1.0, 0.0, 0.0, -1.0])
        fb, b = self.focal_px * self.baseline_m, self.baseline_m
        d_alpha = fb * (c * d_phi / rho - s * d_rho / rho**2)
        d_beta = b * (s * d_phi / rho + c * d_rho / rho**2)
        J = np.vstack([d_alpha, d_beta])
        return J[:, :3], J[:, 3:]

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        return np.asarray(z, dtype=float) - z_pred

    def noise_cov(self) -> FloatArray:
        R = _check_cov("wall cov", self.cov, 2)
        if self.sigma_rho_m > 0 and self.at_robot is not None:
            phi, rho, _, _ = self._terms(np.asarray(self.at_robot, dtype=float), None)
            j = (
                np.array([-self.focal_px * self.baseline_m * np.sin(phi), self.baseline_m * np.cos(phi)])
                / rho**2
            )
            R = R + self.sigma_rho_m**2 * np.outer(j, j)
        if self.sigma_dir_rad > 0 and self.at_robot is not None and self.midpoint_rel_xy is not None:
            robot = np.asarray(self.at_robot, dtype=float)
            m = np.asarray(self.midpoint_rel_xy, dtype=float)
            eps = 1e-4

            def h(delta: float) -> FloatArray:
                th = self.theta_b_rad + delta
                n = np.array([-np.sin(th), np.cos(th)])
                moved = WallModel(focal_px=self.focal_px, baseline_m=self.baseline_m, theta_b_rad=th,
                                  rho0_m=float(n @ m), centroid_xy=self.centroid_xy, cov=self.cov)
                return moved.predict(robot, None)

            try:
                j = (h(eps) - h(-eps)) / (2 * eps)
            except ValueError:
                return R
            R = R + self.sigma_dir_rad**2 * np.outer(j, j)
        return R


@dataclass(frozen=True, kw_only=True)
class VanishingPointModel:
    """Robot heading from a vanishing point: ``z = pi/2 + theta_b - theta_vp``, ``h = theta - dphi`` (Eq. 3).

    ``z`` is built with the map's nominal ``theta_b`` (:meth:`measurement`); a building whose true
    orientation differs by ``dphi`` shifts it by ``-dphi``. Residuals are taken modulo pi (a wall's
    direction and its reverse give the same vanishing point).
    """

    sigma_rad: float
    dim: int = 1
    landmark_dim: int = 3

    def __post_init__(self) -> None:
        if not (self.sigma_rad > 0 and np.isfinite(self.sigma_rad)):
            raise ConfigError(f"sigma_rad ({self.sigma_rad!r}) must be a finite number > 0")

    @staticmethod
    def measurement(theta_b_rad: float, theta_vp_rad: float) -> FloatArray:
        """The paper's ``z = pi/2 + theta_b - theta_vp``, shape (1,)."""
        return np.array([float(wrap_angle(np.pi / 2 + theta_b_rad - theta_vp_rad))])

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        return np.array([float(wrap_angle(robot[2] - _landmark(landmark)[2]))])

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        return np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, -1.0]])

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        return wrap_half_turn(np.asarray(z, dtype=float) - z_pred)

    def noise_cov(self) -> FloatArray:
        return np.array([[self.sigma_rad**2]])


@dataclass(frozen=True, kw_only=True)
class CornerModel:
    """Column and disparity ``z = (u, d)`` of a building corner (a vertical skyline).

    Parameters
    ----------
    focal_px, baseline_m, cx_px : float
        Stereo intrinsics.
    corner_rel_xy : array of shape (2,)
        Map corner relative to the building centroid, ``m - c`` [m].
    centroid_xy : array of shape (2,)
    cov : array of shape (2, 2)
        Measurement noise of ``(u, d)`` [px^2].
    sigma_vertex_m : float, default=0
        The map's per-vertex uncertainty (each axis) [m], propagated at ``at_robot``.
    at_robot : array of shape (3,), optional
    """

    focal_px: float
    baseline_m: float
    cx_px: float
    corner_rel_xy: FloatArray
    centroid_xy: FloatArray
    cov: FloatArray
    sigma_vertex_m: float = 0.0
    at_robot: FloatArray | None = None
    dim: int = 2
    landmark_dim: int = 3

    def _terms(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[float, float, FloatArray]:
        lm = _landmark(landmark)
        cph, sph = np.cos(lm[2]), np.sin(lm[2])
        w = np.array(
            [
                cph * self.corner_rel_xy[0] - sph * self.corner_rel_xy[1],
                sph * self.corner_rel_xy[0] + cph * self.corner_rel_xy[1],
            ]
        )
        m = np.asarray(self.centroid_xy) + w + lm[:2]
        ct, st = np.cos(robot[2]), np.sin(robot[2])
        dx, dy = m[0] - robot[0], m[1] - robot[1]
        xc, yc = ct * dx + st * dy, -st * dx + ct * dy
        if xc < 1e-3:
            raise ValueError("corner model undefined: the corner is not in front of the camera")
        return float(xc), float(yc), w

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        xc, yc, _ = self._terms(robot, landmark)
        return np.array([self.cx_px - self.focal_px * yc / xc, self.focal_px * self.baseline_m / xc])

    def _jac_point(self, robot: FloatArray, xc: float, yc: float) -> tuple[FloatArray, FloatArray]:
        """``d(u, d)/d(x, y, theta)`` and ``d(u, d)/d m`` (the corner's world position)."""
        f, fb = self.focal_px, self.focal_px * self.baseline_m
        ct, st = np.cos(robot[2]), np.sin(robot[2])
        du = np.array([f * yc / xc**2, -f / xc])  # d u / d(xc, yc)
        dd = np.array([-fb / xc**2, 0.0])
        dc_dr = np.array([[-ct, -st, yc], [st, -ct, -xc]])  # d(xc, yc) / d(x, y, theta)
        dc_dm = np.array([[ct, st], [-st, ct]])
        A = np.vstack([du, dd])
        return A @ dc_dr, A @ dc_dm

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        xc, yc, w = self._terms(robot, landmark)
        H_r, H_m = self._jac_point(robot, xc, yc)
        dm_dl = np.array([[1.0, 0.0, -w[1]], [0.0, 1.0, w[0]]])
        return H_r, H_m @ dm_dl

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        return np.asarray(z, dtype=float) - z_pred

    def noise_cov(self) -> FloatArray:
        R = _check_cov("corner cov", self.cov, 2)
        if self.sigma_vertex_m > 0 and self.at_robot is not None:
            robot = np.asarray(self.at_robot, dtype=float)
            xc, yc, _ = self._terms(robot, None)
            _, H_m = self._jac_point(robot, xc, yc)
            R = R + self.sigma_vertex_m**2 * H_m @ H_m.T
        return R
