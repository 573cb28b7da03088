"""A timed planar trajectory: the one type that ground truth, odometry and estimates share."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.geometry import wrap_angle


@dataclass(frozen=True)
class Trajectory:
    """Poses ``T_world_robot`` at strictly increasing times.

    Attributes
    ----------
    t_s : ndarray of shape (N,), time stamps in seconds.
    poses : ndarray of shape (N, 3), rows ``[x_m, y_m, theta_rad]``, theta wrapped to [-pi, pi).
    """

    t_s: NDArray[np.float64]
    poses: NDArray[np.float64]

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=float).reshape(-1)
        p = np.asarray(self.poses, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"poses must have shape (N, 3), got {p.shape}")
        if p.shape[0] != t.shape[0]:
            raise ValueError(f"{t.shape[0]} time stamps but {p.shape[0]} poses")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ValueError("trajectory contains NaN or infinite values")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(f"time stamps must increase strictly (t[{i}]={t[i]}, t[{i + 1}]={t[i + 1]})")
        p = p.copy()
        p[:, 2] = wrap_angle(p[:, 2])
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "poses", p)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def xy(self) -> NDArray[np.float64]:
        """Positions, shape (N, 2)."""
        return self.poses[:, :2]

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self) else 0.0

    def path_length_m(self) -> float:
        """Length of the polyline through the positions."""
        return float(np.linalg.norm(np.diff(self.xy, axis=0), axis=1).sum()) if len(self) > 1 else 0.0

    def interpolate(self, t_s: ArrayLike) -> Trajectory:
        """Poses at ``t_s`` (inside the span) by linear interpolation of x, y and unwrapped theta."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        if t.size and (t.min() < self.t_s[0] or t.max() > self.t_s[-1]):
            raise ValueError(
                f"cannot interpolate outside [{self.t_s[0]}, {self.t_s[-1]}] (asked {t.min()}..{t.max()})"
            )
        theta = np.unwrap(self.poses[:, 2])
        poses = np.column_stack(
            [
                np.interp(t, self.t_s, self.poses[:, 0]),
                np.interp(t, self.t_s, self.poses[:, 1]),
                np.interp(t, self.t_s, theta),
            ]
        )
        return Trajectory(t, poses)

    def slice_time(self, t_start_s: float, t_end_s: float) -> Trajectory:
        """The poses with ``t_start_s <= t <= t_end_s``."""
        keep = (self.t_s >= t_start_s) & (self.t_s <= t_end_s)
        return Trajectory(self.t_s[keep], self.poses[keep])
