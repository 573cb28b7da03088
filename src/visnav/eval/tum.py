"""TUM RGB-D trajectory files for planar trajectories.

Format (Sturm et al., "A Benchmark for the Evaluation of RGB-D SLAM Systems", IROS 2012): one pose
per line, ``timestamp tx ty tz qx qy qz qw``, separated by spaces; ``#`` starts a comment line.
The pose is ``T_world_robot``: the translation is the robot's position in the world frame and the
unit quaternion ``(qx, qy, qz, qw)`` its orientation.

A planar :class:`~visnav.trajectory.Trajectory` is written with ``z = 0`` and the quaternion of a
rotation by ``theta`` about +z, ``(0, 0, sin(theta/2), cos(theta/2))``. Reading projects onto the
plane: ``z`` is dropped and ``theta`` is the yaw of the quaternion,
``atan2(2 (qw qz + qx qy), 1 - 2 (qy^2 + qz^2))`` (the z-y-x Euler angle).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from visnav.errors import DataFormatError, DataNotFoundError
from visnav.io import atomic_write_text
from visnav.trajectory import Trajectory

__all__ = ["write_tum", "read_tum", "TUM_HEADER", "QUAT_NORM_TOL"]

TUM_HEADER = "# timestamp tx ty tz qx qy qz qw"
#: Largest accepted ``| |q| - 1 |`` when reading; files written with 6 decimals are far inside it.
QUAT_NORM_TOL = 1e-3

_N_COLUMNS = 8


def yaw_to_quaternion(theta_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quaternions ``(qx, qy, qz, qw)`` of rotations by ``theta_rad`` (N,) about +z: shape (N, 4)."""
    half = 0.5 * np.asarray(theta_rad, dtype=float)
    zeros = np.zeros_like(half)
    return np.column_stack([zeros, zeros, np.sin(half), np.cos(half)])


def quaternion_to_yaw(q_xyzw: NDArray[np.float64]) -> NDArray[np.float64]:
    """Yaw (z-y-x Euler angle, radians) of unit quaternions ``(qx, qy, qz, qw)`` of shape (N, 4)."""
    qx, qy, qz, qw = (q_xyzw[:, k] for k in range(4))
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def write_tum(path: str | Path, traj: Trajectory) -> Path:
    """Write ``traj`` to ``path`` in TUM format (atomically), ``z = 0``, full float precision.

    Parameters
    ----------
    path : destination file; its folder is created if needed.
    traj : the planar trajectory ``T_world_robot`` (N poses).

    Returns
    -------
    The path written.
    """
    q = yaw_to_quaternion(traj.poses[:, 2])
    table = np.column_stack([traj.t_s, traj.poses[:, 0], traj.poses[:, 1], np.zeros(len(traj)), q])
    # repr-precision (17 significant digits) makes write -> read an exact round trip.
    body = "".join(" ".join(f"{v:.17g}" for v in row) + "\n" for row in table.tolist())
    return atomic_write_text(path, TUM_HEADER + "\n" + body)


def read_tum(path: str | Path, quat_norm_tol: float = QUAT_NORM_TOL) -> Trajectory:
    """Read a TUM trajectory file and project it onto the plane.

    Parameters
    ----------
    path : the TUM file.
    quat_norm_tol : float, default=1e-3
        Largest accepted ``| |q| - 1 |``; accepted quaternions are normalised before use.

    Returns
    -------
    Trajectory with ``poses[:, :2] = (tx, ty)`` and ``poses[:, 2]`` the yaw of the quaternion.

    Raises
    ------
    DataNotFoundError
        ``path`` does not exist or is not a file.
    DataFormatError
        The file holds no pose, or a line (1-based, named in the error) has a number of columns
        other than 8, a non-numeric, NaN or infinite value, a time stamp not greater than the
        previous one, or a quaternion whose norm is off 1 by more than ``quat_norm_tol``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"TUM trajectory file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DataFormatError(path, f"not a UTF-8 text file ({exc.reason})") from None

    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) != _N_COLUMNS:
            message = f"expected {_N_COLUMNS} columns (t tx ty tz qx qy qz qw), got {len(fields)}"
            raise DataFormatError(path, message, line=number)
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise DataFormatError(path, f"non-numeric value {bad!r}", line=number) from None
        line_numbers.append(number)

    if not rows:
        raise DataFormatError(path, "no poses in file (empty or only comments)")
    table = np.array(rows)  # (N, 8)
    lines = np.array(line_numbers)

    finite = np.isfinite(table)
    if not finite.all():
        r, c = np.argwhere(~finite)[0]
        message = f"value {table[r, c]!r} in column {c + 1} is not finite"
        raise DataFormatError(path, message, line=int(lines[r]))
    t = table[:, 0]
    bad_t = np.flatnonzero(np.diff(t) <= 0)
    if bad_t.size:
        r = bad_t[0] + 1
        message = f"time stamp {t[r]!r} is not greater than the previous one ({t[r - 1]!r})"
        raise DataFormatError(path, message, line=int(lines[r]))
    q = table[:, 4:8]
    norm = np.linalg.norm(q, axis=1)
    bad_q = np.flatnonzero(np.abs(norm - 1.0) > quat_norm_tol)
    if bad_q.size:
        r = bad_q[0]
        raise DataFormatError(
            path, f"quaternion norm {norm[r]:.6g} differs from 1 by more than {quat_norm_tol:g}",
            line=int(lines[r]),
        )
    theta = quaternion_to_yaw(q / norm[:, None])
    return Trajectory(t, np.column_stack([table[:, 1], table[:, 2], theta]))


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
