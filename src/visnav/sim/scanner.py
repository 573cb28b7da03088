"""A planar range scanner simulated by vectorised ray casting against obstacle segments.

Beam ``j`` points at ``angles_rad[j]`` in the sensor frame (counter-clockwise from the sensor's ``x``
axis); the sensor sits at ``T_robot_sensor`` in the robot frame. A true range outside
``[min_range_m, max_range_m]`` gives no return (``inf``); a return gets Gaussian noise of std
``range_noise_std_m + range_noise_fraction * range`` and is clipped at 0.

The living-room robot of seed 001 (Sec. 5) carried a Hokuyo PBS-03JN IR scanner; its datasheet gives
a 180 deg scan, 0.2-3 m detection, about +/-0.1 m accuracy up to 1 m and +/-10 % beyond, and the
paper uses only readings below 3 m "because the data exceeding 3 m are found to be incorrect".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_non_negative, check_positive
from visnav.geometry import compose, ray_segment_intersection
from visnav.sensors import ScanLog

FloatArray = NDArray[np.float64]

__all__ = ["RangeScanner"]

_TWO_PI = 2.0 * np.pi


@dataclass(frozen=True, kw_only=True)
class RangeScanner:
    """Configuration and measurement function of a planar range scanner.

    Parameters
    ----------
    max_range_m : float, default=4.0
        Longest range that gives a return [m].
    fov_rad : float, default=pi
        Angular width of the scan, centred on the sensor's ``x`` axis, in ``(0, 2 pi]`` [rad].
    angular_resolution_rad : float, default=1 deg
        Angle between neighbouring beams [rad]. With ``fov_rad < 2 pi`` both edge beams are included.
    min_range_m : float, default=0.0
        Shorter true ranges give no return [m].
    range_noise_std_m : float, default=0.0
        Constant part of the range noise std [m].
    range_noise_fraction : float, default=0.0
        Range-proportional part of the noise std (std = ``range_noise_std_m + fraction * range``).
    T_robot_sensor : array of shape (3,), default=zeros
        Sensor pose in the robot frame ``[x_m, y_m, theta_rad]``.
    """

    max_range_m: float = 4.0
    fov_rad: float = np.pi
    angular_resolution_rad: float = float(np.deg2rad(1.0))
    min_range_m: float = 0.0
    range_noise_std_m: float = 0.0
    range_noise_fraction: float = 0.0
    T_robot_sensor: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        check_positive("max_range_m", self.max_range_m)
        check_positive("fov_rad", self.fov_rad)
        if self.fov_rad > _TWO_PI + 1e-9:
            raise ConfigError(f"fov_rad ({self.fov_rad!r}) must be <= 2 pi")
        check_positive("angular_resolution_rad", self.angular_resolution_rad)
        if self.angular_resolution_rad > self.fov_rad:
            raise ConfigError(
                f"angular_resolution_rad ({self.angular_resolution_rad!r}) must be <= "
                f"fov_rad ({self.fov_rad!r})"
            )
        check_non_negative("min_range_m", self.min_range_m)
        if self.min_range_m >= self.max_range_m:
            raise ConfigError(
                f"min_range_m ({self.min_range_m!r}) must be < max_range_m ({self.max_range_m!r})"
            )
        check_non_negative("range_noise_std_m", self.range_noise_std_m)
        check_non_negative("range_noise_fraction", self.range_noise_fraction)
        T = np.asarray(self.T_robot_sensor, dtype=float).reshape(-1)
        if T.shape != (3,) or not np.all(np.isfinite(T)):
            raise ConfigError(f"T_robot_sensor ({self.T_robot_sensor!r}) must be 3 finite numbers")
        object.__setattr__(self, "T_robot_sensor", T)

    @property
    def angles_rad(self) -> FloatArray:
        """Beam directions in the sensor frame, shape (B,), increasing [rad]."""
        if self.fov_rad >= _TWO_PI - 1e-9:
            n = max(int(round(_TWO_PI / self.angular_resolution_rad)), 1)
            return np.asarray(-np.pi + np.arange(n) * (_TWO_PI / n), dtype=np.float64)
        n = int(round(self.fov_rad / self.angular_resolution_rad)) + 1
        return np.linspace(-0.5 * self.fov_rad, 0.5 * self.fov_rad, n)

    @property
    def n_beams(self) -> int:
        """Number of beams B."""
        return int(self.angles_rad.shape[0])

    @property
    def is_noisy(self) -> bool:
        return self.range_noise_std_m > 0 or self.range_noise_fraction > 0

    def true_ranges(self, segments: ArrayLike, T_world_robot: ArrayLike) -> FloatArray:
        """Noise-free ranges of shape (B,) [m] from the robot pose ``(3,)``; ``inf`` for no return."""
        T_world_sensor = compose(T_world_robot, self.T_robot_sensor)
        r = ray_segment_intersection(T_world_sensor[:2], T_world_sensor[2] + self.angles_rad, segments)
        return np.where((r >= self.min_range_m) & (r <= self.max_range_m), r, np.inf)

    def scan(
        self, segments: ArrayLike, T_world_robot: ArrayLike, rng: np.random.Generator | None = None
    ) -> FloatArray:
        """One scan, shape (B,) [m], from the robot pose ``T_world_robot`` ``(3,)`` among ``segments`` (M, 4).

        ``rng`` draws the noise (B standard normals per scan); it may be ``None`` only for a noise-free
        scanner.
        """
        return self.scan_many(segments, np.asarray(T_world_robot, dtype=float).reshape(1, 3), rng)[0]

    def scan_many(
        self, segments: ArrayLike, T_world_robot: ArrayLike, rng: np.random.Generator | None = None
    ) -> FloatArray:
        """Scans from each pose of ``T_world_robot`` ``(K, 3)``: ranges of shape (K, B) [m]."""
        poses = np.asarray(T_world_robot, dtype=float).reshape(-1, 3)
        seg = np.asarray(segments, dtype=float).reshape(-1, 4)
        ranges = np.empty((poses.shape[0], self.n_beams))
        for k in range(poses.shape[0]):  # one vectorised ray cast per scan
            ranges[k] = self.true_ranges(seg, poses[k])
        if self.is_noisy:
            if rng is None:
                raise ConfigError("a noisy RangeScanner needs a numpy.random.Generator (rng is None)")
            noise = rng.standard_normal(ranges.shape)
            finite = np.isfinite(ranges)
            std = self.range_noise_std_m + self.range_noise_fraction * np.where(finite, ranges, 0.0)
            ranges = np.where(finite, np.maximum(ranges + std * noise, 0.0), np.inf)
        return ranges

    def scan_log(
        self,
        segments: ArrayLike,
        t_s: ArrayLike,
        T_world_robot: ArrayLike,
        rng: np.random.Generator | None = None,
    ) -> ScanLog:
        """A :class:`~visnav.sensors.ScanLog` of scans taken at times ``t_s`` (K,) from poses (K, 3)."""
        return ScanLog(
            t_s=np.asarray(t_s, dtype=float),
            angles_rad=self.angles_rad,
            ranges_m=self.scan_many(segments, T_world_robot, rng),
            max_range_m=float(self.max_range_m),
            T_robot_sensor=self.T_robot_sensor.copy(),
        )
