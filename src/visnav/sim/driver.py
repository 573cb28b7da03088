"""A deterministic waypoint-following driver (proportional heading control) for the simulator.

The driver sees the *true* pose (it stands in for the operator or the motion planner of the real
experiment; the estimators never see it). Control law, with ``e`` the heading error to the target::

    omega = clip(heading_gain_per_s * e, -max_yaw_rate_radps, max_yaw_rate_radps)
    v     = max_speed_mps * max(cos(e), 0) ** 2      # turn on the spot when the target is behind

The robot starts at ``waypoints[0]``; reaching a waypoint (within ``switch_radius_m``) selects the next
one, cyclically, and a lap ends on reaching ``waypoints[0]`` again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_positive

FloatArray = NDArray[np.float64]

__all__ = ["DriverConfig", "WaypointDriver"]


@dataclass(frozen=True, kw_only=True)
class DriverConfig:
    """Parameters of :class:`WaypointDriver`.

    Parameters
    ----------
    max_speed_mps : float, default=0.3
    max_yaw_rate_radps : float, default=0.8
    heading_gain_per_s : float, default=2.0
        Yaw rate per radian of heading error [1/s].
    switch_radius_m : float, default=0.3
        Distance at which a waypoint counts as reached [m].
    laps : int, default=3
        Number of laps around the waypoint loop.
    """

    max_speed_mps: float = 0.3
    max_yaw_rate_radps: float = 0.8
    heading_gain_per_s: float = 2.0
    switch_radius_m: float = 0.3
    laps: int = 3

    def __post_init__(self) -> None:
        check_positive("max_speed_mps", self.max_speed_mps)
        check_positive("max_yaw_rate_radps", self.max_yaw_rate_radps)
        check_positive("heading_gain_per_s", self.heading_gain_per_s)
        check_positive("switch_radius_m", self.switch_radius_m)
        if isinstance(self.laps, bool) or not isinstance(self.laps, int | np.integer) or self.laps < 1:
            raise ConfigError(f"laps ({self.laps!r}) must be an integer >= 1")


class WaypointDriver:
    """Follows a closed loop of waypoints ``(W >= 2, 2)`` [m, world frame] for ``config.laps`` laps.

    Owns its progress (target index, laps done) and updates it in place on each :meth:`command`.

    Examples
    --------
    >>> d = WaypointDriver([[0.0, 0.0], [1.0, 0.0]], DriverConfig(laps=1))
    >>> v, w = d.command([0.0, 0.0, 0.0])
    >>> round(v, 2), round(w, 2)
    (0.3, 0.0)
    """

    def __init__(self, waypoints: ArrayLike, config: DriverConfig) -> None:
        wp = np.asarray(waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 2 or wp.shape[0] < 2 or not np.all(np.isfinite(wp)):
            raise ConfigError(f"waypoints must be finite (W >= 2, 2), got shape {wp.shape}")
        self.waypoints = wp
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Start again at ``waypoints[0]``, heading for ``waypoints[1]``."""
        self.target_index = 1
        self.laps_done = 0

    @property
    def finished(self) -> bool:
        return self.laps_done >= self.config.laps

    def start_pose(self) -> FloatArray:
        """``T_world_robot`` at ``waypoints[0]`` facing ``waypoints[1]``, shape (3,)."""
        d = self.waypoints[1] - self.waypoints[0]
        return np.array([self.waypoints[0, 0], self.waypoints[0, 1], math.atan2(d[1], d[0])])

    def command(self, T_world_robot: ArrayLike) -> tuple[float, float]:
        """Body speed ``v_mps`` and yaw rate ``omega_radps`` for the true pose ``(3,)``.

        Returns ``(0.0, 0.0)`` once the laps are done.
        """
        cfg = self.config
        x, y, th = (float(c) for c in np.asarray(T_world_robot, dtype=float).reshape(3))
        while not self.finished:
            tx, ty = self.waypoints[self.target_index]
            if math.hypot(tx - x, ty - y) > cfg.switch_radius_m:
                break
            if self.target_index == 0:
                self.laps_done += 1
            self.target_index = (self.target_index + 1) % self.waypoints.shape[0]
        if self.finished:
            return 0.0, 0.0
        tx, ty = self.waypoints[self.target_index]
        e = (math.atan2(ty - y, tx - x) - th + math.pi) % (2.0 * math.pi) - math.pi
        omega = min(max(cfg.heading_gain_per_s * e, -cfg.max_yaw_rate_radps), cfg.max_yaw_rate_radps)
        v = cfg.max_speed_mps * max(math.cos(e), 0.0) ** 2
        return v, omega
