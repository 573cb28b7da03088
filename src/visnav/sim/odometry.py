"""Wheel-encoder odometry with systematic and random errors.

The controller commands wheel angular velocities; the wheels turn by exactly the commanded angles
``dphi_left_rad``, ``dphi_right_rad`` per step, and

* the **true** motion uses the true wheel radii and track (nominal values times the scale factors of
  :class:`EncoderErrorModel`) plus slip between wheels and floor;
* the **encoder** reading converts the measured wheel angles with the *nominal* radius and track of
  :class:`~visnav.sim.robot.DiffDriveParams`, so it never sees the scale errors or the slip.

Per step, with nominal radius ``r``, nominal track ``b`` and the error model's fields::

    d_left  = r * left_radius_scale  * dphi_left          # true wheel contact distances [m]
    d_right = r * right_radius_scale * dphi_right
    ds_true     = (d_left + d_right) / 2 + distance_noise_std_m_per_sqrt_m * sqrt(|ds|) * n0
    dtheta_true = (1 - turn_slip_fraction) * (d_right - d_left) / (b * track_scale)
                  + yaw_drift_rad_per_m * |ds| + yaw_noise_std_rad_per_sqrt_m * sqrt(|ds|) * n1

    ds_enc     = r * (dphi_left + dphi_right) / 2          # what the encoders report
    dtheta_enc = r * (dphi_right - dphi_left) / b

with ``n0, n1`` independent standard normal draws. Random slip has a variance proportional to the
distance travelled, so it does not depend on the time step. The paper (seed 001, Sec. 5, Fig. 6)
reports that dead reckoning alone rotated the map by about 80 degrees after 3 laps of the living
room "because of the inherent encoder error mainly due to the slippage between the robot and the
floor"; :meth:`EncoderErrorModel.living_room` is tuned to reproduce that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_non_negative, check_positive
from visnav.sensors import OdometryLog
from visnav.sim.robot import DiffDriveParams, wheel_distances_to_increment

FloatArray = NDArray[np.float64]

__all__ = ["EncoderErrorModel", "encoder_increments", "encoder_odometry"]


@dataclass(frozen=True, kw_only=True)
class EncoderErrorModel:
    """How the true motion differs from what the encoders report (see the module docstring).

    Parameters
    ----------
    left_radius_scale, right_radius_scale : float, default=1.0
        True wheel radius divided by the nominal radius (> 0).
    track_scale : float, default=1.0
        True track width divided by the nominal track (> 0).
    turn_slip_fraction : float, default=0.0
        Systematic fraction of each kinematic heading change lost to wheel slip, in ``[0, 1)``.
    yaw_drift_rad_per_m : float, default=0.0
        Systematic heading change per metre travelled (e.g. a sloped floor or carpet), rad/m, any sign.
    distance_noise_std_m_per_sqrt_m : float, default=0.0
        Random slip along the path: the per-step distance error has std ``this * sqrt(|ds_m|)`` [m].
    yaw_noise_std_rad_per_sqrt_m : float, default=0.0
        Random yaw slip: the per-step heading error has std ``this * sqrt(|ds_m|)`` [rad].
    ticks_per_rev : int or None, default=None
        Encoder resolution; ``None`` reads the wheel angles exactly.
    """

    left_radius_scale: float = 1.0
    right_radius_scale: float = 1.0
    track_scale: float = 1.0
    turn_slip_fraction: float = 0.0
    yaw_drift_rad_per_m: float = 0.0
    distance_noise_std_m_per_sqrt_m: float = 0.0
    yaw_noise_std_rad_per_sqrt_m: float = 0.0
    ticks_per_rev: int | None = None

    def __post_init__(self) -> None:
        check_positive("left_radius_scale", self.left_radius_scale)
        check_positive("right_radius_scale", self.right_radius_scale)
        check_positive("track_scale", self.track_scale)
        if not (0.0 <= self.turn_slip_fraction < 1.0):
            raise ConfigError(f"turn_slip_fraction ({self.turn_slip_fraction!r}) must be in [0, 1)")
        if not np.isfinite(self.yaw_drift_rad_per_m):
            raise ConfigError(f"yaw_drift_rad_per_m ({self.yaw_drift_rad_per_m!r}) must be finite")
        check_non_negative("distance_noise_std_m_per_sqrt_m", self.distance_noise_std_m_per_sqrt_m)
        check_non_negative("yaw_noise_std_rad_per_sqrt_m", self.yaw_noise_std_rad_per_sqrt_m)
        if self.ticks_per_rev is not None and (
            isinstance(self.ticks_per_rev, bool)
            or not isinstance(self.ticks_per_rev, int | np.integer)
            or self.ticks_per_rev < 1
        ):
            raise ConfigError(f"ticks_per_rev ({self.ticks_per_rev!r}) must be an integer >= 1 or None")

    @classmethod
    def ideal(cls) -> EncoderErrorModel:
        """No errors at all: the encoder odometry equals the true motion."""
        return cls()

    @classmethod
    def living_room(cls) -> EncoderErrorModel:
        """The default of the living-room scenario: ~80 deg heading error after 3 laps (seed 001, Fig. 6).

        Mostly turn slip (the robot turns 4.5% less than its wheels say), a slightly wider true track,
        a 0.15% left/right radius mismatch, and small random slip. Over 3 counter-clockwise laps
        (~65 m, ~1080 deg of turning) the dead-reckoned heading ends up rotated by ~80 deg.
        """
        return cls(
            left_radius_scale=1.0008,
            right_radius_scale=0.9993,
            track_scale=1.01,
            turn_slip_fraction=0.045,
            yaw_drift_rad_per_m=0.0,
            distance_noise_std_m_per_sqrt_m=0.01,
            yaw_noise_std_rad_per_sqrt_m=0.005,
            ticks_per_rev=2048,
        )

    def true_increments(
        self,
        dphi_left_rad: ArrayLike,
        dphi_right_rad: ArrayLike,
        params: DiffDriveParams,
        standard_normal: ArrayLike | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """The true ``(ds_m, dtheta_rad)`` of steps in which the wheels turned by the given angles.

        Parameters
        ----------
        dphi_left_rad, dphi_right_rad : array of shape (N,) or scalars
            Wheel rotation during each step [rad].
        params : DiffDriveParams
            Nominal geometry; the true one is scaled by this model.
        standard_normal : array of shape (..., 2), optional
            Standard normal draws ``(n0, n1)`` for the random slip of each step (broadcast against the
            angles). ``None`` gives the noise-free (systematic errors only) motion.
        """
        r = params.wheel_radius_m
        dl = r * self.left_radius_scale * np.asarray(dphi_left_rad, dtype=float)
        dr = r * self.right_radius_scale * np.asarray(dphi_right_rad, dtype=float)
        ds, dth = wheel_distances_to_increment(dl, dr, params.track_m * self.track_scale)
        dth = (1.0 - self.turn_slip_fraction) * dth + self.yaw_drift_rad_per_m * np.abs(ds)
        if standard_normal is not None:
            n = np.asarray(standard_normal, dtype=float)
            root = np.sqrt(np.abs(ds))
            ds = ds + self.distance_noise_std_m_per_sqrt_m * root * n[..., 0]
            dth = dth + self.yaw_noise_std_rad_per_sqrt_m * root * n[..., 1]
        return ds, dth


def encoder_increments(
    dphi_left_rad: ArrayLike, dphi_right_rad: ArrayLike, params: DiffDriveParams, errors: EncoderErrorModel
) -> tuple[FloatArray, FloatArray]:
    """What the encoders report, ``(ds_m, dtheta_rad)`` of shape (N,), for wheel rotations of shape (N,).

    The wheel angles are read exactly, or quantised to ``errors.ticks_per_rev`` (the tick count of the
    cumulative angle, starting at zero), and converted with the *nominal* radius and track.
    """
    left = np.asarray(dphi_left_rad, dtype=float).reshape(-1)
    right = np.asarray(dphi_right_rad, dtype=float).reshape(-1)
    if errors.ticks_per_rev is not None:
        rad_per_tick = 2.0 * np.pi / errors.ticks_per_rev

        def quantise(dphi: FloatArray) -> FloatArray:
            ticks = np.floor(np.cumsum(dphi) / rad_per_tick)
            return np.diff(ticks, prepend=0.0) * rad_per_tick

        left, right = quantise(left), quantise(right)
    r = params.wheel_radius_m
    return wheel_distances_to_increment(r * left, r * right, params.track_m)


def encoder_odometry(
    t_s: ArrayLike,
    dphi_left_rad: ArrayLike,
    dphi_right_rad: ArrayLike,
    params: DiffDriveParams,
    errors: EncoderErrorModel,
) -> OdometryLog:
    """Encoder odometry as an :class:`~visnav.sensors.OdometryLog`.

    Parameters
    ----------
    t_s : array of shape (N + 1,)
        Strictly increasing times [s]; step ``i`` runs from ``t_s[i]`` to ``t_s[i + 1]``.
    dphi_left_rad, dphi_right_rad : array of shape (N,)
        Wheel rotation during each step [rad].

    Returns
    -------
    OdometryLog with ``N + 1`` samples (the last has zero velocity), body frame.
    """
    ds, dth = encoder_increments(dphi_left_rad, dphi_right_rad, params, errors)
    return OdometryLog.from_increments(np.asarray(t_s, dtype=float), ds, dth)
