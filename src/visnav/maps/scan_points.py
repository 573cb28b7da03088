"""Scan end points in the world frame: the simplest map, and the one Fig. 6 of the SLAM paper shows."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from visnav.errors import check_positive
from visnav.geometry import compose
from visnav.sensors import ScanLog
from visnav.trajectory import Trajectory


def scan_endpoints(
    scans: ScanLog, trajectory: Trajectory, *, max_range_m: float | None = None, every_n_scans: int = 1
) -> NDArray[np.float64]:
    """World-frame end points of all finite beams, placing each scan at ``trajectory``'s pose.

    Parameters
    ----------
    scans : ScanLog
    trajectory : Trajectory
        ``T_world_robot``, interpolated at the scan times (scans outside its span are skipped).
    max_range_m : float, optional
        Drop readings at or beyond this range (the paper keeps readings under 3 m).
    every_n_scans : int, default=1
        Use one scan in ``every_n_scans``.

    Returns
    -------
    ndarray of shape (K, 2), metres, world frame.
    """
    if every_n_scans < 1:
        raise ValueError(f"every_n_scans ({every_n_scans}) must be >= 1")
    if max_range_m is not None:
        check_positive("max_range_m", max_range_m)
    idx = np.arange(0, len(scans), every_n_scans)
    inside = (scans.t_s[idx] >= trajectory.t_s[0]) & (scans.t_s[idx] <= trajectory.t_s[-1])
    idx = idx[inside]
    if idx.size == 0:
        return np.empty((0, 2))
    T_world_sensor = compose(trajectory.interpolate(scans.t_s[idx]).poses, scans.T_robot_sensor)  # (S, 3)
    r = scans.ranges_m[idx]  # (S, B)
    ok = np.isfinite(r) if max_range_m is None else np.isfinite(r) & (r < max_range_m)
    ang = T_world_sensor[:, 2:3] + scans.angles_rad[None, :]
    x = T_world_sensor[:, 0:1] + r * np.cos(ang)
    y = T_world_sensor[:, 1:2] + r * np.sin(ang)
    return np.column_stack([x[ok], y[ok]])
