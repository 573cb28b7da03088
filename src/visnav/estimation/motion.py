"""Dead reckoning: integrate an odometry log into a trajectory (vectorised, exact arcs)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from visnav.geometry import arc_displacement, wrap_angle
from visnav.sensors import OdometryLog
from visnav.trajectory import Trajectory


def integrate_odometry(odometry: OdometryLog, start_pose: ArrayLike = (0.0, 0.0, 0.0)) -> Trajectory:
    """Poses at the odometry time stamps, starting from ``start_pose`` at ``odometry.t_s[0]``.

    Each sample's (v, omega) holds until the next time stamp; the step is the exact circular arc
    (:func:`visnav.geometry.arc_displacement`, as the :class:`~visnav.estimation.models.UnicycleModel`
    predicts), evaluated for all steps at once.
    Samples with equal time stamps contribute nothing; the returned trajectory keeps the first of them.
    """
    t = odometry.t_s
    if len(t) == 0:
        raise ValueError("cannot integrate an empty odometry log")
    pose0 = np.asarray(start_pose, dtype=float).reshape(3)
    dt = np.diff(t)
    v, w = odometry.v_mps[:-1], odometry.omega_radps[:-1]
    theta = pose0[2] + np.concatenate([[0.0], np.cumsum(w * dt)])
    dx_body, dy_body = arc_displacement(v * dt, w * dt)
    c, s = np.cos(theta[:-1]), np.sin(theta[:-1])
    dx, dy = c * dx_body - s * dy_body, s * dx_body + c * dy_body
    poses = np.column_stack(
        [
            pose0[0] + np.concatenate([[0.0], np.cumsum(dx)]),
            pose0[1] + np.concatenate([[0.0], np.cumsum(dy)]),
            wrap_angle(theta),
        ]
    )
    keep = np.concatenate([[True], dt > 0])
    return Trajectory(t[keep], poses[keep])
