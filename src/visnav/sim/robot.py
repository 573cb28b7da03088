"""Differential-drive kinematics with exact arc integration.

Frames and units
----------------
* ``T_world_robot`` is ``[x_m, y_m, theta_rad]`` (see :mod:`visnav.geometry`); the robot frame has
  ``x`` forward, ``y`` to the left, and its origin midway between the two wheels.
* Wheel angular velocities are rad/s, positive when the wheel rolls the robot forward.

Kinematics (unicycle form of a differential drive, wheel radius ``r``, track ``b``)::

    d_left = r * phi_left,   d_right = r * phi_right          # wheel contact distances [m]
    ds     = (d_right + d_left) / 2                            # distance of the axle centre [m]
    dtheta = (d_right - d_left) / b                            # heading change [rad]

Over one interval with constant wheel speeds the axle centre moves on a circular arc, so the
body-frame displacement is exactly::

    dx_body = ds * sin(dtheta) / dtheta
    dy_body = ds * (1 - cos(dtheta)) / dtheta

which tends to ``(ds, 0)`` as ``dtheta -> 0``; both factors are evaluated with ``np.sinc`` so the
limit is smooth and there is no division by zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import check_positive
from visnav.geometry import arc_displacement, arc_step  # re-exported: the sim's true motion

FloatArray = NDArray[np.float64]

__all__ = [
    "DiffDriveParams",
    "arc_displacement",
    "arc_step",
    "body_to_wheel",
    "wheel_to_body",
    "wheel_distances_to_increment",
    "advance_pose",
]


@dataclass(frozen=True, kw_only=True)
class DiffDriveParams:
    """Geometry of a differential-drive robot (nominal values, as the robot's software knows them).

    Parameters
    ----------
    wheel_radius_m : float, default=0.05
        Radius of both drive wheels [m].
    track_m : float, default=0.30
        Distance between the two wheel contact points [m].
    robot_radius_m : float, default=0.20
        Radius of the circular footprint used for collision checks [m].
    """

    wheel_radius_m: float = 0.05
    track_m: float = 0.30
    robot_radius_m: float = 0.20

    def __post_init__(self) -> None:
        check_positive("wheel_radius_m", self.wheel_radius_m)
        check_positive("track_m", self.track_m)
        check_positive("robot_radius_m", self.robot_radius_m)


def wheel_to_body(
    omega_left_radps: ArrayLike, omega_right_radps: ArrayLike, params: DiffDriveParams
) -> tuple[FloatArray, FloatArray]:
    """Wheel angular velocities [rad/s] -> body forward speed ``v_mps`` and yaw rate ``omega_radps``."""
    r = params.wheel_radius_m
    wl = np.asarray(omega_left_radps, dtype=float)
    wr = np.asarray(omega_right_radps, dtype=float)
    return 0.5 * r * (wr + wl), r * (wr - wl) / params.track_m


def body_to_wheel(
    v_mps: ArrayLike, omega_radps: ArrayLike, params: DiffDriveParams
) -> tuple[FloatArray, FloatArray]:
    """Body speed ``v_mps`` and yaw rate ``omega_radps`` -> wheel angular velocities (left, right) [rad/s].

    The inverse of :func:`wheel_to_body`.
    """
    v = np.asarray(v_mps, dtype=float)
    w = np.asarray(omega_radps, dtype=float)
    half = 0.5 * params.track_m * w
    return (v - half) / params.wheel_radius_m, (v + half) / params.wheel_radius_m


def wheel_distances_to_increment(
    d_left_m: ArrayLike, d_right_m: ArrayLike, track_m: float
) -> tuple[FloatArray, FloatArray]:
    """Wheel contact distances [m] -> travelled distance ``ds_m`` and heading change ``dtheta_rad``."""
    dl = np.asarray(d_left_m, dtype=float)
    dr = np.asarray(d_right_m, dtype=float)
    return 0.5 * (dr + dl), (dr - dl) / track_m


def advance_pose(
    T_world_robot: ArrayLike,
    omega_left_radps: float,
    omega_right_radps: float,
    dt_s: float,
    params: DiffDriveParams,
) -> FloatArray:
    """Ideal (no slip) motion: the pose after driving the wheels at constant speeds for ``dt_s`` seconds.

    Returns ``T_world_robot`` of shape ``(3,)`` (or the broadcast shape of the inputs).
    """
    r = params.wheel_radius_m
    ds, dth = wheel_distances_to_increment(
        r * np.asarray(omega_left_radps) * dt_s, r * np.asarray(omega_right_radps) * dt_s, params.track_m
    )
    return arc_step(T_world_robot, ds, dth)
