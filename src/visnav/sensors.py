"""Sensor data as plain arrays: the interface that both the simulator and recorded datasets fill.

The robot's algorithms see only these types; they never see the simulator or ground truth.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from visnav.trajectory import Trajectory


def _check_same_length(name: str, n: int, **arrays: NDArray) -> None:
    for key, arr in arrays.items():
        if arr.shape[0] != n:
            raise ValueError(f"{name}.{key} has {arr.shape[0]} rows, expected {n}")


def _check_times(name: str, t: NDArray) -> None:
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name}.t_s contains NaN or infinite values")
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise ValueError(f"{name}.t_s must be non-decreasing")


@dataclass(frozen=True)
class OdometryLog:
    """Body-frame velocities; sample ``i`` holds from ``t_s[i]`` until ``t_s[i + 1]``.

    Attributes
    ----------
    t_s : ndarray of shape (N,), seconds.
    v_mps : ndarray of shape (N,), forward speed, m/s.
    omega_radps : ndarray of shape (N,), yaw rate, rad/s (counter-clockwise positive).
    """

    t_s: NDArray[np.float64]
    v_mps: NDArray[np.float64]
    omega_radps: NDArray[np.float64]

    def __post_init__(self) -> None:
        for key in ("t_s", "v_mps", "omega_radps"):
            object.__setattr__(self, key, np.asarray(getattr(self, key), dtype=float).reshape(-1))
        _check_same_length("OdometryLog", self.t_s.shape[0], v_mps=self.v_mps, omega_radps=self.omega_radps)
        _check_times("OdometryLog", self.t_s)
        if not (np.all(np.isfinite(self.v_mps)) and np.all(np.isfinite(self.omega_radps))):
            raise ValueError("OdometryLog contains NaN or infinite velocities")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @classmethod
    def from_increments(
        cls, t_s: NDArray[np.float64], ds_m: NDArray[np.float64], dtheta_rad: NDArray[np.float64]
    ) -> OdometryLog:
        """Build from per-interval travelled distance and heading change (e.g. wheel encoders).

        ``ds_m[i]`` and ``dtheta_rad[i]`` happen between ``t_s[i]`` and ``t_s[i + 1]``; the last sample
        gets zero velocity.
        """
        t = np.asarray(t_s, dtype=float)
        dt = np.diff(t)
        if np.any(dt <= 0):
            raise ValueError("from_increments needs strictly increasing times")
        ds = np.asarray(ds_m, dtype=float)
        dth = np.asarray(dtheta_rad, dtype=float)
        if ds.shape[0] != dt.shape[0] or dth.shape[0] != dt.shape[0]:
            raise ValueError(f"need {dt.shape[0]} increments for {t.shape[0]} times")
        return cls(t, np.append(ds / dt, 0.0), np.append(dth / dt, 0.0))


@dataclass(frozen=True)
class RangeBearingLog:
    """Observations of identified objects. ``range_m`` is NaN for a bearing-only sensor.

    Attributes
    ----------
    t_s : ndarray of shape (M,)
    subject : ndarray of shape (M,), integer identity of the observed object
    range_m : ndarray of shape (M,)
    bearing_rad : ndarray of shape (M,), in the robot frame, counter-clockwise from the x axis
    """

    t_s: NDArray[np.float64]
    subject: NDArray[np.int64]
    range_m: NDArray[np.float64]
    bearing_rad: NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", np.asarray(self.t_s, dtype=float).reshape(-1))
        object.__setattr__(self, "subject", np.asarray(self.subject, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "range_m", np.asarray(self.range_m, dtype=float).reshape(-1))
        object.__setattr__(self, "bearing_rad", np.asarray(self.bearing_rad, dtype=float).reshape(-1))
        n = self.t_s.shape[0]
        _check_same_length(
            "RangeBearingLog", n, subject=self.subject, range_m=self.range_m, bearing_rad=self.bearing_rad
        )
        _check_times("RangeBearingLog", self.t_s)
        if not np.all(np.isfinite(self.bearing_rad)):
            raise ValueError("RangeBearingLog.bearing_rad contains NaN or infinite values")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def select(self, mask: NDArray[np.bool_]) -> RangeBearingLog:
        return RangeBearingLog(self.t_s[mask], self.subject[mask], self.range_m[mask], self.bearing_rad[mask])


@dataclass(frozen=True)
class ScanLog:
    """Planar range scans. ``ranges_m`` is ``inf`` where nothing was hit within ``max_range_m``.

    Attributes
    ----------
    t_s : ndarray of shape (K,)
    angles_rad : ndarray of shape (B,), beam directions in the sensor frame
    ranges_m : ndarray of shape (K, B)
    max_range_m : float
    T_robot_sensor : ndarray of shape (3,), sensor pose in the robot frame
    """

    t_s: NDArray[np.float64]
    angles_rad: NDArray[np.float64]
    ranges_m: NDArray[np.float64]
    max_range_m: float
    T_robot_sensor: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", np.asarray(self.t_s, dtype=float).reshape(-1))
        object.__setattr__(self, "angles_rad", np.asarray(self.angles_rad, dtype=float).reshape(-1))
        object.__setattr__(self, "ranges_m", np.atleast_2d(np.asarray(self.ranges_m, dtype=float)))
        object.__setattr__(self, "T_robot_sensor", np.asarray(self.T_robot_sensor, dtype=float).reshape(3))
        if self.ranges_m.shape != (self.t_s.shape[0], self.angles_rad.shape[0]):
            raise ValueError(
                f"ScanLog.ranges_m has shape {self.ranges_m.shape}, expected "
                f"({self.t_s.shape[0]}, {self.angles_rad.shape[0]})"
            )
        _check_times("ScanLog", self.t_s)
        if np.any(np.isnan(self.ranges_m)):
            raise ValueError("ScanLog.ranges_m contains NaN (use inf for no return)")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True)
class ImageLog:
    """A camera stream: grey images at increasing times.

    Attributes
    ----------
    t_s : ndarray of shape (N,), seconds.
    images : ndarray of shape (N, H, W), uint8, indexed ``images[k, row, col]``.
    """

    t_s: NDArray[np.float64]
    images: NDArray[np.uint8]

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", np.asarray(self.t_s, dtype=float).reshape(-1))
        images = np.asarray(self.images)
        if images.ndim != 3 or images.dtype != np.uint8:
            raise ValueError(
                f"ImageLog.images must be uint8 of shape (N, H, W), got {images.dtype} {images.shape}"
            )
        object.__setattr__(self, "images", images)
        _check_same_length("ImageLog", self.t_s.shape[0], images=images)
        _check_times("ImageLog", self.t_s)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)`` of every image."""
        return (int(self.images.shape[1]), int(self.images.shape[2]))


@dataclass(frozen=True)
class CameraInfo:
    """Camera intrinsics as a recording stores them (ROS ``sensor_msgs/CameraInfo``, ``plumb_bob``).

    Attributes
    ----------
    width, height : int, image size [px].
    K : ndarray of shape (3, 3), intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` [px].
    D : ndarray of shape (5,), plumb-bob distortion ``(k1, k2, p1, p2, k3)`` (zeros: none).
    distortion_model : str, ``"plumb_bob"`` (the only model read here) or ``""`` for none.
    """

    width: int
    height: int
    K: NDArray[np.float64]
    D: NDArray[np.float64] = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float).reshape(3, 3)
        D = np.asarray(self.D, dtype=float).reshape(-1)
        if D.size < 5:
            D = np.concatenate([D, np.zeros(5 - D.size)])
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
            raise ValueError("CameraInfo.K and D must be finite")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or int(self.width) < 2 or int(self.height) < 2:
            raise ValueError(f"CameraInfo needs fx, fy > 0 and a size >= 2 px, got K={K.tolist()}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D[:5] if not np.any(D[5:]) else D)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def distorted(self) -> bool:
        """Whether the images need undistorting (any non-zero distortion coefficient)."""
        return bool(np.any(self.D != 0))


@dataclass(frozen=True)
class CameraFrame:
    """One camera image as the robot received it: ``t_s`` [s], ``image`` grey uint8 ``(H, W)``.

    ``truth`` is evaluation-only data a simulator attaches (what was really in view); an algorithm
    never reads it, and a recording leaves it ``None``.
    """

    t_s: float
    image: NDArray[np.uint8]
    truth: object = None


@runtime_checkable
class SensorSource(Protocol):
    """Any source of one robot's sensor data: the simulator, a ROS bag, a dataset's files, a live robot.

    The robot side reads :meth:`odometry`, :meth:`scans`, :meth:`camera` with :meth:`frames`
    (streamed: one image in memory at a time), :meth:`bearings` (a source with its own object detector,
    such as MRCLAM's identified landmark sightings) and :meth:`start_pose` (the known start that fixes
    the map frame). :meth:`ground_truth` and :meth:`landmarks_true` are for evaluation only. A method
    whose data the source does not have returns ``None``.
    """

    name: str

    def odometry(self) -> OdometryLog: ...

    def scans(self) -> ScanLog | None: ...

    def camera(self) -> CameraInfo | None: ...

    def frames(self) -> Iterator[CameraFrame]: ...

    def bearings(self) -> RangeBearingLog | None: ...

    def start_pose(self) -> NDArray[np.float64]: ...

    def ground_truth(self) -> Trajectory | None: ...

    def landmarks_true(self) -> dict[int, NDArray[np.float64]] | None: ...
