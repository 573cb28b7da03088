"""Motion and measurement models: the maths of a sensor, separate from the filter that uses it.

A measurement model observes the robot pose ``x_r = [x, y, theta]`` and at most one landmark ``l``;
its Jacobian is therefore non-zero only in the robot's and that landmark's columns, which the
:class:`~visnav.estimation.ekf.EKF` exploits. A new sensor is a new model class, not a new filter.

Equations cited as "(Eq. n)" are from Kim et al., *Bearing-only SLAM using SIFT-based object
recognition in indoor environments*, URAI 2006 (``shared/seeds/001_*.txt``, Section 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, check_non_negative, check_positive
from visnav.geometry import arc_step, wrap_angle

FloatArray = NDArray[np.float64]


@runtime_checkable
class MeasurementModel(Protocol):
    """z = h(x_r, l) + v with v ~ N(0, R).

    Attributes
    ----------
    dim : measurement dimension m
    landmark_dim : dimension k of the observed landmark block (0: the model sees only the robot)
    """

    @property
    def dim(self) -> int: ...

    @property
    def landmark_dim(self) -> int: ...

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        """Predicted measurement ``h(x_r, l)``, shape (m,)."""
        ...

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """``(dh/dx_r (m, 3), dh/dl (m, k))``."""
        ...

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        """``z - z_pred`` with angular components wrapped, shape (m,)."""
        ...

    # Optional: ``linearize(robot, landmark) -> (h(x) (m,), H (m, 3 + k))`` with ``H = [dh/dx_r, dh/dl]``
    # in one call. The EKF uses it when a model has it (the shared terms evaluated once).

    def noise_cov(self) -> FloatArray:
        """Measurement noise covariance R, shape (m, m) (``V R V^T`` of Eq. 14 with V = I)."""
        ...


@runtime_checkable
class MotionModel(Protocol):
    """x_r' = f(x_r, u, dt), with control noise u ~ N(u_measured, Q(u, dt))."""

    @property
    def control_dim(self) -> int: ...

    def predict(self, robot: FloatArray, u: FloatArray, dt_s: float) -> FloatArray: ...

    def jacobians(self, robot: FloatArray, u: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """``(F_x = df/dx_r (3, 3), F_u = df/du (3, c))``."""
        ...

    def control_cov(self, u: FloatArray, dt_s: float) -> FloatArray:
        """Q, covariance of the control, shape (c, c)."""
        ...


@dataclass(frozen=True, kw_only=True)
class BearingModel:
    """Bearing to a point landmark in the robot frame: ``h = atan2(y_l - y, x_l - x) - theta`` (Eq. 8-10).

    The Jacobians are Eq. 15-17: with ``dx = x_l - x``, ``dy = y_l - y``, ``q = dx^2 + dy^2``,
    ``dh/dx_r = [dy/q, -dx/q, -1]`` and ``dh/dl = [-dy/q, dx/q]``.

    Parameters
    ----------
    sigma_rad : float
        Standard deviation of the bearing noise, rad.
    """

    sigma_rad: float
    dim: int = 1
    landmark_dim: int = 2

    def __post_init__(self) -> None:
        check_positive("sigma_rad", self.sigma_rad)

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        lm = _require_landmark(landmark, 2)
        # scalar maths (math.atan2, float %): the same values as the array functions, without their
        # call overhead, which dominates a one-number measurement
        bearing = math.atan2(float(lm[1] - robot[1]), float(lm[0] - robot[0])) - float(robot[2])
        return np.array([_wrap_scalar(bearing)])

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        dx, dy, q = _offset(robot, landmark, "bearing")
        return np.array([[dy / q, -dx / q, -1.0]]), np.array([[-dy / q, dx / q]])

    def linearize(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """``(h, [dh/dx_r, dh/dl])`` of Eq. 8-10 and 15-17 from one evaluation of ``dx, dy, q``."""
        try:
            lx, ly = landmark.tolist()  # type: ignore[union-attr]
        except (AttributeError, ValueError):  # not a 2-vector array: check it the usual way
            lm = _require_landmark(landmark, 2)
            lx, ly = float(lm[0]), float(lm[1])
        rx, ry, rth = robot[:3].tolist()
        dx, dy = lx - rx, ly - ry
        q = dx * dx + dy * dy
        if q < 1e-18:
            raise ValueError("bearing undefined: landmark coincides with the robot position")
        z_pred = np.array([_wrap_scalar(math.atan2(dy, dx) - rth)])
        return z_pred, np.array([[dy / q, -dx / q, -1.0, -dy / q, dx / q]])

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        if type(z) is np.ndarray and type(z_pred) is np.ndarray and z.shape == z_pred.shape == (1,):
            return np.array([_wrap_scalar(float(z[0]) - float(z_pred[0]))])  # the EKF's case, fast
        return wrap_angle(np.asarray(z, dtype=float) - z_pred)

    def noise_cov(self) -> FloatArray:
        return np.array([[self.sigma_rad**2]])


@dataclass(frozen=True, kw_only=True)
class RangeBearingModel:
    """Range and bearing to a point landmark: ``h = [sqrt(q), atan2(dy, dx) - theta]``."""

    sigma_range_m: float
    sigma_bearing_rad: float
    dim: int = 2
    landmark_dim: int = 2

    def __post_init__(self) -> None:
        check_positive("sigma_range_m", self.sigma_range_m)
        check_positive("sigma_bearing_rad", self.sigma_bearing_rad)

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        lm = _require_landmark(landmark, 2)
        dx, dy = lm[0] - robot[0], lm[1] - robot[1]
        return np.array([np.hypot(dx, dy), wrap_angle(np.arctan2(dy, dx) - robot[2])])

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        dx, dy, q = _offset(robot, landmark, "range-bearing")
        r = np.sqrt(q)
        H_l = np.array([[dx / r, dy / r], [-dy / q, dx / q]])
        H_r = np.hstack([-H_l, np.array([[0.0], [-1.0]])])
        return H_r, H_l

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        d = np.asarray(z, dtype=float) - z_pred
        d[1] = wrap_angle(d[1])
        return d

    def noise_cov(self) -> FloatArray:
        return np.diag([self.sigma_range_m**2, self.sigma_bearing_rad**2])


_TWO_PI = 2.0 * math.pi


def _wrap_scalar(angle_rad: float) -> float:
    """:func:`visnav.geometry.wrap_angle` for one Python float (same formula, same result)."""
    return (angle_rad + math.pi) % _TWO_PI - math.pi


def _offset(robot: FloatArray, landmark: FloatArray | None, what: str) -> tuple[float, float, float]:
    """``(dx, dy, dx^2 + dy^2)`` from the robot position to a point landmark (Eq. 15-17's terms)."""
    lm = _require_landmark(landmark, 2)
    lx, ly = lm[0], lm[1]
    dx, dy = float(lx - robot[0]), float(ly - robot[1])
    q = dx * dx + dy * dy
    if q < 1e-18:
        raise ValueError(f"{what} undefined: landmark coincides with the robot position")
    return dx, dy, q


def _require_landmark(landmark: FloatArray | None, k: int) -> FloatArray:
    if landmark is None or getattr(landmark, "shape", None) != (k,) and np.shape(landmark) != (k,):
        raise ValueError(f"this model observes a landmark of dimension {k}, got {landmark!r}")
    return landmark


_SERIES_LIMIT = 1e-3  # |omega * dt| below which F_u is evaluated by its Taylor series in omega


@dataclass(frozen=True, kw_only=True)
class UnicycleModel:
    """Constant (v, omega) over dt with exact arc integration; the prediction of Eq. 4-7.

    ``x' = x + v/w (sin(th + w dt) - sin th)``, ``y' = y - v/w (cos(th + w dt) - cos th)``,
    ``th' = th + w dt``, evaluated by :func:`visnav.geometry.arc_step` (stable as ``w -> 0``).

    Control noise Q (the "Q" of Eq. 6) is diagonal in (v, omega), with standard deviations
    ``sigma_v = sigma_v_mps + alpha_v * |v|`` and ``sigma_w = sigma_omega_radps + alpha_omega * |w|``.
    """

    sigma_v_mps: float = 0.01
    sigma_omega_radps: float = 0.01
    alpha_v: float = 0.0
    alpha_omega: float = 0.0
    control_dim: int = 2

    def __post_init__(self) -> None:
        for name in ("sigma_v_mps", "sigma_omega_radps", "alpha_v", "alpha_omega"):
            check_non_negative(name, getattr(self, name))
        if self.sigma_v_mps == 0 and self.alpha_v == 0:
            raise ConfigError("sigma_v_mps (0) and alpha_v (0) cannot both be 0: Q would be singular")
        if self.sigma_omega_radps == 0 and self.alpha_omega == 0:
            raise ConfigError("sigma_omega_radps (0) and alpha_omega (0) cannot both be 0")

    def predict(self, robot: FloatArray, u: FloatArray, dt_s: float) -> FloatArray:
        return arc_step(robot, u[0] * dt_s, u[1] * dt_s)

    def jacobians(self, robot: FloatArray, u: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        th = robot[2]
        v, w = u
        dx, dy = arc_step(robot, v * dt_s, w * dt_s)[:2] - robot[:2]
        F_x = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
        s1, c1 = np.sin(th), np.cos(th)
        if abs(w * dt_s) > _SERIES_LIMIT:
            th2 = th + w * dt_s
            s2, c2 = np.sin(th2), np.cos(th2)
            dxdv, dydv = (s2 - s1) / w, -(c2 - c1) / w
            dxdw = v * (s1 - s2) / w**2 + v * c2 * dt_s / w
            dydw = v * (c2 - c1) / w**2 + v * s2 * dt_s / w
        else:  # Taylor series in w: the closed form cancels catastrophically as w -> 0
            t2, t3 = dt_s**2, dt_s**3
            dxdv = dt_s * c1 - 0.5 * w * t2 * s1 - w**2 * t3 * c1 / 6
            dydv = dt_s * s1 + 0.5 * w * t2 * c1 - w**2 * t3 * s1 / 6
            dxdw = -0.5 * v * t2 * s1 - v * w * t3 * c1 / 3
            dydw = 0.5 * v * t2 * c1 - v * w * t3 * s1 / 3
        F_u = np.array([[dxdv, dxdw], [dydv, dydw], [0.0, dt_s]])
        return F_x, F_u

    def control_cov(self, u: FloatArray, dt_s: float) -> FloatArray:
        sv = self.sigma_v_mps + self.alpha_v * abs(u[0])
        sw = self.sigma_omega_radps + self.alpha_omega * abs(u[1])
        return np.diag([sv**2, sw**2])
