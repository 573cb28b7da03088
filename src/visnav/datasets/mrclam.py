"""Loader for the UTIAS Multi-Robot Cooperative Localization and Mapping (MRCLAM) datasets.

Leung, Halpern, Barfoot, Liu, "The UTIAS Multi-Robot Cooperative Localization and Mapping Dataset",
IJRR 30(8):969-974, 2011. Works on any folder of the MRCLAM layout::

    Barcodes.dat               Subject#  Barcode#            (subjects 1-5 robots, 6-20 landmarks)
    Landmark_Groundtruth.dat   Subject#  x[m]  y[m]  x_std[m]  y_std[m]
    RobotN_Odometry.dat        Time[s]  v[m/s]  omega[rad/s]           (commanded velocities)
    RobotN_Measurement.dat     Time[s]  Barcode#  range[m]  bearing[rad]
    RobotN_Groundtruth.dat     Time[s]  x[m]  y[m]  theta[rad]         (Vicon; optional)

Files are whitespace (tab + space) separated ASCII with CRLF line endings and ``#`` header lines.
Times are Unix epoch seconds (NTP-synchronised across the robots), kept as they are so that the
robots of one dataset share one clock. Positions are in the Vicon world frame, metres; headings and
bearings in radians, counter-clockwise positive.

Quirks handled here (numbers for Dataset 6, checked against the files):

* The second column of a measurement file is a **barcode**, mapped to a subject through the
  ``Barcodes.dat`` of the *same* folder (the assignment differs between datasets). Barcodes that
  ``Barcodes.dat`` does not list are misreads: they are dropped and counted
  (Dataset 6: one row of barcode 43 in Robot1, two of 34 in Robot3, three of 50 in Robot4).
* Sightings of other robots (subjects 1-5) are returned apart from the landmark sightings.
* Several detections of one camera frame share a time stamp (about a third of the measurement
  rows); they are all kept (:class:`~visnav.sensors.RangeBearingLog` allows equal times).
* A few odometry rows repeat the previous time stamp (Dataset 6: Robot2 1, Robot3 8, Robot4 10,
  Robot5 4, Robot1 none). Such a row would hold for zero seconds; of each group of equal times only
  the **last** row is kept (the command in force from that time on), so odometry times increase
  strictly. Integrating the velocities gives the same result either way.
* Ground truth must increase strictly (:class:`~visnav.trajectory.Trajectory`). Dataset 6 has no
  repeated ground-truth time stamp, but should a file have one, the **first** row of each group is
  kept and the others counted in ``n_groundtruth_duplicates_dropped``.
* Robot ground truth may end early (Dataset 6 Robot1: ~128 s before its odometry). With
  ``trim_to_groundtruth`` (the default) odometry and measurements are cut to the common span of
  odometry and ground truth, so that every returned sample can be evaluated.
* Dataset 1 as stored here has no ground-truth files: ``ground_truth`` is then ``None`` and nothing
  is trimmed.

Parsing is vectorised (:func:`numpy.loadtxt`); only when that fails, or a check on the parsed
arrays fails, are the lines scanned one by one to name the first bad line in the error.
"""

from __future__ import annotations

import io
import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.sensors import OdometryLog, RangeBearingLog
from visnav.trajectory import Trajectory

__all__ = ["MRCLAM_ROBOT_SUBJECTS", "MrclamSequence", "available_robots", "load_mrclam"]

MRCLAM_ROBOT_SUBJECTS: tuple[int, ...] = (1, 2, 3, 4, 5)
"""Subject numbers of the robots in every MRCLAM dataset (the other subjects are landmarks)."""

_ROBOT_FILE = re.compile(r"^Robot(\d+)_Odometry\.dat$")


@dataclass(frozen=True)
class MrclamSequence:
    """One robot's recording from an MRCLAM folder.

    Attributes
    ----------
    folder : Path
        The dataset folder.
    robot : int
        The robot number ``N`` of the ``RobotN_*.dat`` files (also its subject number).
    odometry : OdometryLog
        Commanded body-frame velocities: ``v_mps`` forward, m/s; ``omega_radps`` yaw rate, rad/s,
        counter-clockwise positive. Times strictly increasing (see the module notes on ties).
    landmark_measurements : RangeBearingLog
        Camera sightings of landmarks. ``subject`` is the landmark subject number (a value of
        ``landmark_ids``), ``range_m`` in metres, ``bearing_rad`` in the robot frame, radians,
        counter-clockwise from the robot's forward (x) axis.
    robot_measurements : RangeBearingLog
        Sightings of the other robots, same units; ``subject`` is the seen robot's number (1-5).
    ground_truth : Trajectory or None
        Vicon poses ``T_world_robot`` (x_m, y_m, theta_rad) from ``RobotN_Groundtruth.dat``, the
        whole file (not trimmed); ``None`` when the folder has no such file. For evaluation only:
        an estimator must not read it.
    landmark_ids : ndarray of shape (L,), int64
        Landmark subject numbers from ``Landmark_Groundtruth.dat``, ascending.
    landmark_xy : ndarray of shape (L, 2)
        Landmark positions in the world frame, metres.
    landmark_std : ndarray of shape (L, 2)
        Standard deviations (sigma, not variance) of ``landmark_xy``, metres.
    barcode_to_subject : dict[int, int]
        The folder's ``Barcodes.dat``.
    t_start_s, t_end_s : float
        Epoch seconds. When ``trimmed``, the common span of odometry and ground truth; otherwise
        the span of all returned odometry and measurements. Every returned odometry and
        measurement sample lies in ``[t_start_s, t_end_s]``.
    trimmed : bool
        Whether odometry and measurements were cut to the ground-truth span.
    n_unknown_barcodes_dropped : int
        Measurement rows (whole file, before trimming) whose barcode ``Barcodes.dat`` lacks.
    n_odometry_ties_dropped : int
        Odometry rows dropped because the next row has the same time stamp.
    n_groundtruth_duplicates_dropped : int
        Ground-truth rows dropped because the previous row has the same time stamp.
    n_odometry_trimmed, n_measurements_trimmed : int
        Rows removed by trimming (measurements: landmark and robot sightings together).
    """

    folder: Path
    robot: int
    odometry: OdometryLog
    landmark_measurements: RangeBearingLog
    robot_measurements: RangeBearingLog
    ground_truth: Trajectory | None
    landmark_ids: NDArray[np.int64]
    landmark_xy: NDArray[np.float64]
    landmark_std: NDArray[np.float64]
    barcode_to_subject: dict[int, int]
    t_start_s: float
    t_end_s: float
    trimmed: bool
    n_unknown_barcodes_dropped: int
    n_odometry_ties_dropped: int
    n_groundtruth_duplicates_dropped: int
    n_odometry_trimmed: int
    n_measurements_trimmed: int

    @property
    def duration_s(self) -> float:
        """``t_end_s - t_start_s``, seconds."""
        return float(self.t_end_s - self.t_start_s)

    @property
    def landmarks(self) -> dict[int, tuple[float, float]]:
        """Landmark subject number -> world position ``(x_m, y_m)``."""
        pairs = zip(self.landmark_ids, self.landmark_xy, strict=True)
        return {int(i): (float(x), float(y)) for i, (x, y) in pairs}


def available_robots(folder: str | Path) -> list[int]:
    """Robot numbers ``N`` for which ``folder`` holds both ``RobotN_Odometry.dat`` and
    ``RobotN_Measurement.dat``, ascending. Raises :class:`DataNotFoundError` if ``folder`` is missing."""
    folder = _check_folder(folder)
    robots = []
    for path in folder.iterdir():
        match = _ROBOT_FILE.match(path.name)
        if match and (folder / f"Robot{match.group(1)}_Measurement.dat").is_file():
            robots.append(int(match.group(1)))
    return sorted(robots)


def load_mrclam(folder: str | Path, robot: int, trim_to_groundtruth: bool = True) -> MrclamSequence:
    """Load robot ``robot`` of the MRCLAM folder ``folder``.

    Parameters
    ----------
    folder : str or Path
        A folder of the MRCLAM layout (see the module docstring).
    robot : int
        Robot number, one of :func:`available_robots`.
    trim_to_groundtruth : bool, default=True
        If the folder has ``RobotN_Groundtruth.dat``, keep only odometry and measurements with
        ``max(t_odo[0], t_gt[0]) <= t <= min(t_odo[-1], t_gt[-1])``. The ground truth itself is
        returned whole (so it can be interpolated at any returned time). Without a ground-truth
        file this does nothing.

    Returns
    -------
    MrclamSequence

    Raises
    ------
    DataNotFoundError
        ``folder`` or one of the required files is missing (the message names it).
    ConfigError
        ``robot`` is not a robot of this folder (the message lists the available ones).
    DataFormatError
        A file has a bad line (wrong column count, a non-numeric, NaN or infinite field, a
        non-integer id, time going backwards): the error names the file and the 1-based line.
    """
    folder = _check_folder(folder)
    if isinstance(robot, bool) or not isinstance(robot, int | np.integer):
        raise ConfigError(f"robot ({robot!r}) must be an integer robot number")
    robot = int(robot)
    odo_path = folder / f"Robot{robot}_Odometry.dat"
    meas_path = folder / f"Robot{robot}_Measurement.dat"
    gt_path = folder / f"Robot{robot}_Groundtruth.dat"
    robots = available_robots(folder)
    if robot not in robots:
        for path in (odo_path, meas_path):
            if not path.is_file() and (odo_path.is_file() or meas_path.is_file()):
                raise DataNotFoundError(f"{path} not found (robot {robot} of {folder} is incomplete)")
        raise ConfigError(f"robot ({robot}) has no files in {folder}; available robots: {robots}")

    barcode_to_subject, lm_ids, lm_xy, lm_std = _read_maps(folder)

    odo = _read_table(odo_path, ("Time[s]", "v[m/s]", "omega[rad/s]"), time_col=True)
    meas = _read_table(
        meas_path, ("Time[s]", "Barcode#", "range[m]", "bearing[rad]"), int_cols=(1,), time_col=True,
        allow_empty=True,
    )
    gt = None
    if gt_path.is_file():
        gt = _read_table(gt_path, ("Time[s]", "x[m]", "y[m]", "theta[rad]"), time_col=True)

    # Odometry: of equal time stamps keep the last row (the command in force afterwards).
    keep = np.append(np.diff(odo[:, 0]) > 0, True)
    n_odo_ties = int(odo.shape[0] - keep.sum())
    odo = odo[keep]

    # Measurements: barcode -> subject; unknown barcodes dropped and counted.
    barcodes = np.array(sorted(barcode_to_subject), dtype=np.int64)
    subjects_of = np.array([barcode_to_subject[b] for b in barcodes], dtype=np.int64)
    code = meas[:, 1].astype(np.int64)
    pos = np.clip(np.searchsorted(barcodes, code), 0, barcodes.size - 1)
    known = barcodes[pos] == code
    n_unknown = int(np.count_nonzero(~known))
    meas = meas[known]
    subject = subjects_of[pos[known]]

    ground_truth = None
    n_gt_dups = 0
    if gt is not None:
        # Ground truth: of equal time stamps keep the first row.
        keep = np.insert(np.diff(gt[:, 0]) > 0, 0, True)
        n_gt_dups = int(gt.shape[0] - keep.sum())
        gt = gt[keep]
        ground_truth = Trajectory(gt[:, 0], gt[:, 1:4])

    trimmed = bool(trim_to_groundtruth and ground_truth is not None)
    n_odo_trim = n_meas_trim = 0
    if trimmed:
        assert ground_truth is not None
        t_start = max(float(odo[0, 0]), float(ground_truth.t_s[0]))
        t_end = min(float(odo[-1, 0]), float(ground_truth.t_s[-1]))
        if t_end < t_start:
            raise DataFormatError(
                gt_path, f"ground truth ({ground_truth.t_s[0]}..{ground_truth.t_s[-1]} s) does not overlap "
                f"odometry ({odo[0, 0]}..{odo[-1, 0]} s); use trim_to_groundtruth=False"
            )
        in_odo = (odo[:, 0] >= t_start) & (odo[:, 0] <= t_end)
        in_meas = (meas[:, 0] >= t_start) & (meas[:, 0] <= t_end)
        n_odo_trim = int(odo.shape[0] - in_odo.sum())
        n_meas_trim = int(meas.shape[0] - in_meas.sum())
        odo, meas, subject = odo[in_odo], meas[in_meas], subject[in_meas]
    else:
        times = [odo[0, 0], odo[-1, 0]] + ([meas[0, 0], meas[-1, 0]] if meas.shape[0] else [])
        t_start, t_end = float(min(times)), float(max(times))

    is_robot = np.isin(subject, MRCLAM_ROBOT_SUBJECTS)
    all_meas = RangeBearingLog(meas[:, 0], subject, meas[:, 2], meas[:, 3])
    return MrclamSequence(
        folder=folder,
        robot=robot,
        odometry=OdometryLog(odo[:, 0], odo[:, 1], odo[:, 2]),
        landmark_measurements=all_meas.select(~is_robot),
        robot_measurements=all_meas.select(is_robot),
        ground_truth=ground_truth,
        landmark_ids=lm_ids,
        landmark_xy=lm_xy,
        landmark_std=lm_std,
        barcode_to_subject=barcode_to_subject,
        t_start_s=t_start,
        t_end_s=t_end,
        trimmed=trimmed,
        n_unknown_barcodes_dropped=n_unknown,
        n_odometry_ties_dropped=n_odo_ties,
        n_groundtruth_duplicates_dropped=n_gt_dups,
        n_odometry_trimmed=n_odo_trim,
        n_measurements_trimmed=n_meas_trim,
    )


# --------------------------------------------------------------------------------------------------


def _check_folder(folder: str | Path) -> Path:
    folder = Path(folder)
    if not folder.is_dir():
        raise DataNotFoundError(f"MRCLAM dataset folder {folder} not found")
    return folder


def _read_maps(
    folder: Path,
) -> tuple[dict[int, int], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Barcodes.dat and Landmark_Groundtruth.dat, cross-checked."""
    bc_path = folder / "Barcodes.dat"
    lm_path = folder / "Landmark_Groundtruth.dat"
    bc = _read_table(bc_path, ("Subject#", "Barcode#"), int_cols=(0, 1)).astype(np.int64)
    for col, what in ((1, "barcode"), (0, "subject")):
        _, first, counts = np.unique(bc[:, col], return_index=True, return_counts=True)
        if np.any(counts > 1):
            row = int(np.sort(first[counts > 1])[0])
            dup = np.flatnonzero(bc[:, col] == bc[row, col])[1]
            raise DataFormatError(
                bc_path, f"{what} {bc[row, col]} is listed twice", line=_line_of_row(bc_path, int(dup))
            )
    lm = _read_table(lm_path, ("Subject#", "x[m]", "y[m]", "x_std[m]", "y_std[m]"), int_cols=(0,))
    order = np.argsort(lm[:, 0], kind="stable")
    lm_ids = lm[order, 0].astype(np.int64)
    if np.any(np.diff(lm_ids) == 0):
        dup_id = int(lm_ids[np.flatnonzero(np.diff(lm_ids) == 0)[0]])
        row = int(np.flatnonzero(lm[:, 0] == dup_id)[1])
        raise DataFormatError(lm_path, f"subject {dup_id} is listed twice", line=_line_of_row(lm_path, row))
    for row, sid in enumerate(lm[:, 0].astype(np.int64)):
        if sid in MRCLAM_ROBOT_SUBJECTS:
            raise DataFormatError(
                lm_path, f"subject {sid} is a robot (1-5), not a landmark", line=_line_of_row(lm_path, row)
            )
    lm_set = set(lm_ids.tolist())
    for row, (sid, code) in enumerate(bc.tolist()):
        if sid not in MRCLAM_ROBOT_SUBJECTS and sid not in lm_set:
            raise DataFormatError(
                bc_path, f"subject {sid} (barcode {code}) is neither a robot (1-5) nor a landmark of "
                f"{lm_path.name}", line=_line_of_row(bc_path, row),
            )
    mapping = {int(code): int(sid) for sid, code in bc.tolist()}
    return mapping, lm_ids, lm[order, 1:3].copy(), lm[order, 3:5].copy()


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise DataNotFoundError(f"{path} not found")
    # latin-1 decodes any byte; a stray non-ASCII byte then fails as a non-numeric field.
    text = path.read_bytes().decode("latin-1")
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _data_lines(text: str):
    """Yield ``(line_number, fields)`` for every data line (1-based; ``#`` starts a comment)."""
    for lineno, raw in enumerate(text.split("\n"), start=1):
        body = raw.split("#", 1)[0].strip()
        if body:
            yield lineno, body.split()


def _line_of_row(path: Path, row: int) -> int | None:
    """1-based line number of data row ``row`` (0-based) of ``path``."""
    for k, (lineno, _) in enumerate(_data_lines(_read_text(path))):
        if k == row:
            return lineno
    return None


def _read_table(
    path: Path,
    columns: tuple[str, ...],
    *,
    int_cols: tuple[int, ...] = (),
    time_col: bool = False,
    allow_empty: bool = False,
) -> NDArray[np.float64]:
    """Parse a whitespace-separated numeric table, shape (rows, len(columns)).

    Fast path: :func:`numpy.loadtxt` plus vectorised checks. On any failure the lines are scanned to
    raise a :class:`DataFormatError` naming the first bad line.
    """
    text = _read_text(path)
    n = len(columns)
    data: NDArray[np.float64] | None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            data = np.loadtxt(io.StringIO(text), comments="#", dtype=float, ndmin=2)
    except ValueError:
        data = None
    ok = data is not None and (data.shape[1] == n or data.shape[0] == 0)
    if ok:
        assert data is not None
        data = data.reshape(-1, n)
        ok = bool(np.all(np.isfinite(data)))
        if ok and int_cols:
            ints = data[:, list(int_cols)]
            ok = bool(np.all(ints == np.round(ints)))
        if ok and time_col and data.shape[0] > 1:
            ok = bool(np.all(np.diff(data[:, 0]) >= 0))
    if not ok:
        _raise_first_bad_line(path, text, columns, int_cols, time_col)
        raise DataFormatError(path, "cannot be parsed as a numeric table")
    assert data is not None
    if data.shape[0] == 0 and not allow_empty:
        raise DataFormatError(path, f"has no data rows (expected columns: {' '.join(columns)})")
    return data


def _raise_first_bad_line(
    path: Path, text: str, columns: tuple[str, ...], int_cols: tuple[int, ...], time_col: bool
) -> None:
    n = len(columns)
    prev_t = -math.inf
    for lineno, fields in _data_lines(text):
        if len(fields) != n:
            raise DataFormatError(
                path, f"expected {n} columns ({' '.join(columns)}), found {len(fields)}", line=lineno
            )
        values = []
        for j, field in enumerate(fields):
            try:
                x = float(field)
            except ValueError:
                raise DataFormatError(
                    path, f"column {j + 1} ({columns[j]}) is not a number: {field!r}", line=lineno
                ) from None
            if not math.isfinite(x):
                raise DataFormatError(path, f"column {j + 1} ({columns[j]}) is {field!r}", line=lineno)
            if j in int_cols and x != round(x):
                raise DataFormatError(
                    path, f"column {j + 1} ({columns[j]}) must be an integer, got {field!r}", line=lineno
                )
            values.append(x)
        if time_col:
            if values[0] < prev_t:
                raise DataFormatError(
                    path, f"time goes backwards ({values[0]} after {prev_t})", line=lineno
                )
            prev_t = values[0]
