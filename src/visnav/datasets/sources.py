"""Recorded datasets as :class:`~visnav.sensors.SensorSource`: UTIAS MRCLAM (ROS bags: ``bags.BagSource``).

:class:`MrclamSource` is one MRCLAM robot (:func:`visnav.datasets.mrclam.load_mrclam`): its commanded
velocities as odometry (optionally as executed ``command_delay_s`` later, and scaled), its identified
landmark sightings as :meth:`~MrclamSource.bearings` (ranges kept, a bearing-only user ignores them), and
its Vicon ground truth and surveyed landmarks for evaluation. The start pose is the ground truth at the
first odometry time (the known start that fixes the map frame), or the origin without ground truth.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from visnav.datasets.mrclam import MrclamSequence, load_mrclam
from visnav.sensors import CameraFrame, CameraInfo, OdometryLog, RangeBearingLog, ScanLog
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = ["MrclamSource", "delayed_odometry"]


def delayed_odometry(odo: OdometryLog, delay_s: float) -> OdometryLog:
    """The command log as executed ``delay_s`` later: same first time stamp (standing still until the
    first command arrives), every command held from ``t + delay_s``; the span is unchanged."""
    t = odo.t_s
    shifted = t + delay_s
    keep = shifted < t[-1]
    t_new = np.concatenate([[t[0]], shifted[keep], [t[-1]]])
    v = np.concatenate([[0.0], odo.v_mps[keep], [0.0]])
    w = np.concatenate([[0.0], odo.omega_radps[keep], [0.0]])
    ok = np.concatenate([np.diff(t_new) > 0, [True]])
    return OdometryLog(t_new[ok], v[ok], w[ok])


class MrclamSource:
    """One MRCLAM robot as a sensor source (module notes).

    Parameters
    ----------
    folder : MRCLAM folder (any folder of the layout).
    robot : int, the robot number.
    max_time_s : float, optional, only the first ``max_time_s`` seconds of odometry (and the bearings up
        to its end).
    command_delay_s : float, default=0.0, commands take effect this much later.
    odometry_scale : (float, float), default=(1.0, 1.0), factors on ``v`` and ``omega``.
    """

    def __init__(
        self,
        folder: str | Path,
        robot: int,
        *,
        max_time_s: float | None = None,
        command_delay_s: float = 0.0,
        odometry_scale: tuple[float, float] = (1.0, 1.0),
    ) -> None:
        self.folder = Path(folder)
        self.robot = robot
        self.name = f"mrclam-{self.folder.name}-robot{robot}"
        self.sequence: MrclamSequence = load_mrclam(self.folder, robot)
        odo = self.sequence.odometry
        meas = self.sequence.landmark_measurements
        if command_delay_s:
            odo = delayed_odometry(odo, command_delay_s)
        v_scale, w_scale = odometry_scale
        if (v_scale, w_scale) != (1.0, 1.0):
            odo = OdometryLog(odo.t_s, v_scale * odo.v_mps, w_scale * odo.omega_radps)
        if max_time_s is not None:
            keep = odo.t_s <= odo.t_s[0] + max_time_s
            odo = OdometryLog(odo.t_s[keep], odo.v_mps[keep], odo.omega_radps[keep])
            meas = meas.select(meas.t_s <= odo.t_s[-1])
        self._odometry = odo
        self._bearings = meas

    def odometry(self) -> OdometryLog:
        return self._odometry

    def scans(self) -> ScanLog | None:
        return None

    def camera(self) -> CameraInfo | None:
        return None

    def frames(self) -> Iterator[CameraFrame]:
        return iter(())

    def bearings(self) -> RangeBearingLog:
        return self._bearings

    def start_pose(self) -> FloatArray:
        gt = self.sequence.ground_truth
        return gt.interpolate([self._odometry.t_s[0]]).poses[0] if gt is not None else np.zeros(3)

    def ground_truth(self) -> Trajectory | None:
        return self.sequence.ground_truth

    def landmarks_true(self) -> dict[int, FloatArray]:
        return {int(k): np.array(v) for k, v in self.sequence.landmarks.items()}
