"""Odometry noise derived from a wheel-slip model (the "Q" of the localiser's prediction).

Random wheel slip whose variance grows with the distance travelled (the model of
:class:`visnav.sim.odometry.EncoderErrorModel` and of most encoder error budgets) gives, per step of
length ``|ds| = |v| dt``,

    var(ds)     = sigma_d^2 |ds|,        var(dtheta) = sigma_theta^2 |ds|

with ``sigma_d`` [m / sqrt(m)] and ``sigma_theta`` [rad / sqrt(m)]. As a noise on the control
``u = (v, omega)`` held over ``dt`` this is

    Q = diag(sigma_d^2 |v| / dt, sigma_theta^2 |v| / dt)

so the predicted covariance after a distance ``s`` does not depend on the step size (what a fixed
``sigma_v``, ``sigma_omega`` in m/s, rad/s cannot give). A small floor (``floor_v_mps``,
``floor_omega_radps``) keeps Q positive definite at standstill; encoder quantisation, when known,
adds ``(r * 2 pi / ticks)^2 / 12`` per wheel and step (uniform rounding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from visnav.errors import check_non_negative
from visnav.estimation.models import UnicycleModel

FloatArray = NDArray[np.float64]

__all__ = ["SlipOdometryModel"]


@dataclass(frozen=True, kw_only=True)
class SlipOdometryModel(UnicycleModel):
    """Unicycle prediction (exact arcs) with Q from distance-proportional wheel slip.

    Parameters
    ----------
    distance_std_m_per_sqrt_m : float
        Std of the along-track error per square-root metre travelled.
    yaw_std_rad_per_sqrt_m : float
        Std of the heading error per square-root metre travelled.
    quantisation_m : float, default=0
        One encoder tick at the wheel rim ``2 pi r / ticks_per_rev`` [m] (0: exact encoders).
    track_m : float, default=0.4
        Wheel track, for the heading part of the quantisation noise [m].
    floor_v_mps, floor_omega_radps : float, default=1e-4
        Numerical floor of the control std (standstill), far below the slip terms when moving.
    """

    distance_std_m_per_sqrt_m: float
    yaw_std_rad_per_sqrt_m: float
    quantisation_m: float = 0.0
    track_m: float = 0.4
    floor_v_mps: float = 1e-4
    floor_omega_radps: float = 1e-4
    sigma_v_mps: float = 1e-4
    sigma_omega_radps: float = 1e-4

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in (
            "distance_std_m_per_sqrt_m",
            "yaw_std_rad_per_sqrt_m",
            "quantisation_m",
            "floor_v_mps",
            "floor_omega_radps",
        ):
            check_non_negative(name, getattr(self, name))

    def control_cov(self, u: FloatArray, dt_s: float) -> FloatArray:
        if dt_s <= 0:
            return np.diag([self.floor_v_mps**2, self.floor_omega_radps**2])
        ds = abs(float(u[0])) * dt_s
        q_wheel = self.quantisation_m**2 / 12.0  # per wheel and step [m^2]
        var_ds = self.distance_std_m_per_sqrt_m**2 * ds + q_wheel / 2.0
        var_dth = self.yaw_std_rad_per_sqrt_m**2 * ds + 2.0 * q_wheel / self.track_m**2
        return np.diag(
            [var_ds / dt_s**2 + self.floor_v_mps**2, var_dth / dt_s**2 + self.floor_omega_radps**2]
        )
