"""Tests of the MRCLAM loader against the real files (counted independently) and malformed copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from visnav.datasets import MrclamSequence, available_robots, load_mrclam
from visnav.errors import ConfigError, DataFormatError, DataNotFoundError

pytestmark = pytest.mark.data

HEADER = (
    "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\r\n"
    "# produced by test\r\n# Data Fomat:\r\n# columns\r\n"
)


def _data_rows(path: Path) -> list[list[str]]:
    """The data lines of a file as lists of fields, read without the loader's code."""
    rows = []
    for line in path.read_text(encoding="ascii").splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            rows.append(line.split())
    return rows


def _barcodes(folder: Path) -> dict[int, int]:
    return {int(b): int(s) for s, b in _data_rows(folder / "Barcodes.dat")}


@pytest.fixture(scope="module")
def ds6_robot1_raw():
    from visnav.datasets.paths import data_root

    folder = data_root() / "MRCLAM_Dataset6"
    if not folder.is_dir():
        return None
    return load_mrclam(folder, 1, trim_to_groundtruth=False), load_mrclam(folder, 1)


def test_robot1_row_counts_match_files(require_dataset, ds6_robot1_raw):
    folder = require_dataset("MRCLAM_Dataset6")
    seq, _ = ds6_robot1_raw
    assert isinstance(seq, MrclamSequence) and seq.robot == 1 and seq.folder == folder
    odo_rows = _data_rows(folder / "Robot1_Odometry.dat")
    meas_rows = _data_rows(folder / "Robot1_Measurement.dat")
    gt_rows = _data_rows(folder / "Robot1_Groundtruth.dat")
    assert (len(odo_rows), len(meas_rows), len(gt_rows)) == (61785, 1942, 49241)
    assert seq.n_odometry_ties_dropped == 0 and seq.n_groundtruth_duplicates_dropped == 0
    assert len(seq.odometry) == len(odo_rows)
    assert len(seq.ground_truth) == len(gt_rows)
    n_meas = len(seq.landmark_measurements) + len(seq.robot_measurements) + seq.n_unknown_barcodes_dropped
    assert n_meas == len(meas_rows)
    # values, not only counts
    np.testing.assert_array_equal(seq.odometry.t_s, [float(r[0]) for r in odo_rows])
    np.testing.assert_array_equal(seq.odometry.v_mps, [float(r[1]) for r in odo_rows])
    np.testing.assert_array_equal(seq.odometry.omega_radps, [float(r[2]) for r in odo_rows])
    np.testing.assert_array_equal(seq.ground_truth.xy[-1], [float(gt_rows[-1][1]), float(gt_rows[-1][2])])


def test_robot1_barcodes_mapped_and_split(require_dataset, ds6_robot1_raw):
    folder = require_dataset("MRCLAM_Dataset6")
    seq, _ = ds6_robot1_raw
    b2s = _barcodes(folder)
    assert seq.barcode_to_subject == b2s
    rows = _data_rows(folder / "Robot1_Measurement.dat")
    unknown = [r for r in rows if int(r[1]) not in b2s]
    assert [int(r[1]) for r in unknown] == [43]
    assert seq.n_unknown_barcodes_dropped == 1
    known = [r for r in rows if int(r[1]) in b2s]
    lm = [r for r in known if b2s[int(r[1])] >= 6]
    rb = [r for r in known if b2s[int(r[1])] <= 5]
    assert (len(lm), len(rb)) == (1534, 407)
    np.testing.assert_array_equal(seq.landmark_measurements.subject, [b2s[int(r[1])] for r in lm])
    np.testing.assert_array_equal(seq.landmark_measurements.t_s, [float(r[0]) for r in lm])
    np.testing.assert_array_equal(seq.landmark_measurements.range_m, [float(r[2]) for r in lm])
    np.testing.assert_array_equal(seq.landmark_measurements.bearing_rad, [float(r[3]) for r in lm])
    np.testing.assert_array_equal(seq.robot_measurements.subject, [b2s[int(r[1])] for r in rb])
    np.testing.assert_array_equal(seq.robot_measurements.range_m, [float(r[2]) for r in rb])
    # first data line: barcode 14 = robot 2 in Dataset 6
    assert seq.robot_measurements.subject[0] == 2 and seq.robot_measurements.range_m[0] == 3.787
    assert set(seq.robot_measurements.subject.tolist()) == {2, 3, 4, 5}
    assert set(seq.landmark_measurements.subject.tolist()) <= set(range(6, 21))
    # several detections per camera frame share a time stamp
    assert np.count_nonzero(np.diff(seq.landmark_measurements.t_s) == 0) > 100


def test_landmarks(require_dataset, ds6_robot1_raw):
    folder = require_dataset("MRCLAM_Dataset6")
    seq, _ = ds6_robot1_raw
    assert seq.landmark_ids.tolist() == list(range(6, 21))
    assert seq.landmark_xy.shape == (15, 2) and seq.landmark_std.shape == (15, 2)
    rows = {int(r[0]): [float(v) for v in r[1:]] for r in _data_rows(folder / "Landmark_Groundtruth.dat")}
    for i, sid in enumerate(seq.landmark_ids):
        np.testing.assert_array_equal(seq.landmark_xy[i], rows[sid][:2])
        np.testing.assert_array_equal(seq.landmark_std[i], rows[sid][2:])
    assert seq.landmarks[6] == (0.58831396, -4.28264845)
    assert np.all(seq.landmark_std > 0) and np.all(seq.landmark_std < 0.01)


def test_robot1_time_span_and_trimming(require_dataset, ds6_robot1_raw):
    require_dataset("MRCLAM_Dataset6")
    raw, trimmed = ds6_robot1_raw
    t_odo0, t_odo1 = 1248444187.156, 1248445075.103
    t_gt0, t_gt1 = 1248444175.103, 1248444946.976
    assert not raw.trimmed and trimmed.trimmed
    assert raw.t_start_s == pytest.approx(t_odo0, abs=1e-3) and raw.t_end_s == pytest.approx(t_odo1, abs=1e-3)
    assert raw.duration_s == pytest.approx(887.947, abs=1e-2)  # ~900 s
    assert trimmed.ground_truth.t_s[0] == pytest.approx(t_gt0, abs=1e-3)
    assert trimmed.ground_truth.t_s[-1] == pytest.approx(t_gt1, abs=1e-3)
    assert raw.t_end_s - trimmed.ground_truth.t_s[-1] == pytest.approx(128.1, abs=0.1)  # gt ends early
    assert trimmed.t_start_s == pytest.approx(t_odo0, abs=1e-3)
    assert trimmed.t_end_s == pytest.approx(t_gt1, abs=1e-3)
    assert trimmed.duration_s == pytest.approx(759.82, abs=1e-2)
    expected = np.count_nonzero(raw.odometry.t_s <= t_gt1 + 1e-6)
    assert len(trimmed.odometry) == expected == 49236
    assert trimmed.n_odometry_trimmed == len(raw.odometry) - expected == 12549
    assert trimmed.n_measurements_trimmed == 0  # robot 1's last sighting precedes the gt end
    for log in (trimmed.odometry, trimmed.landmark_measurements, trimmed.robot_measurements):
        assert log.t_s.min() >= trimmed.t_start_s and log.t_s.max() <= trimmed.t_end_s
    # ground truth is returned whole and covers every trimmed time
    assert len(trimmed.ground_truth) == len(raw.ground_truth)
    trimmed.ground_truth.interpolate(trimmed.odometry.t_s)


def test_all_robots_of_dataset6(require_dataset):
    folder = require_dataset("MRCLAM_Dataset6")
    assert available_robots(folder) == [1, 2, 3, 4, 5]
    unknown = {1: 1, 2: 0, 3: 2, 4: 3, 5: 0}  # barcodes 43, 34 (x2), 50 (x3)
    ties = {1: 0, 2: 1, 3: 8, 4: 10, 5: 4}
    for robot in range(1, 6):
        seq = load_mrclam(folder, robot)
        assert seq.ground_truth is not None and seq.trimmed
        assert seq.n_unknown_barcodes_dropped == unknown[robot]
        assert seq.n_odometry_ties_dropped == ties[robot]
        assert np.all(np.diff(seq.odometry.t_s) > 0)
        assert set(seq.landmark_measurements.subject.tolist()) <= set(range(6, 21))
        assert set(seq.robot_measurements.subject.tolist()) <= set(range(1, 6)) - {robot}
        if robot != 1:
            assert seq.ground_truth.duration_s == pytest.approx(900.0, abs=0.1)
            assert 880.0 < seq.duration_s < 900.0


def test_odometry_ties_keep_last_row(require_dataset):
    folder = require_dataset("MRCLAM_Dataset6")
    seq = load_mrclam(folder, 4, trim_to_groundtruth=False)
    rows = _data_rows(folder / "Robot4_Odometry.dat")
    t = np.array([float(r[0]) for r in rows])
    v = np.array([float(r[1]) for r in rows])
    assert len(seq.odometry) + seq.n_odometry_ties_dropped == len(rows)
    # in Robot4 one tie has different commands: 0.067 m/s then 0.0 m/s at the same time
    i = int(np.flatnonzero((np.diff(t) == 0) & (np.diff(v) != 0))[0])
    k = int(np.flatnonzero(seq.odometry.t_s == t[i])[0])
    assert seq.odometry.v_mps[k] == v[i + 1]


def test_dataset1_has_no_ground_truth(require_dataset):
    folder = require_dataset("MRCLAM_Dataset1")
    assert available_robots(folder) == [1, 2, 3, 4, 5]
    seq = load_mrclam(folder, 3)
    assert seq.ground_truth is None and not seq.trimmed
    assert len(seq.odometry) + seq.n_odometry_ties_dropped == len(_data_rows(folder / "Robot3_Odometry.dat"))
    assert seq.n_unknown_barcodes_dropped == 2  # barcode 43
    assert seq.landmark_ids.tolist() == list(range(6, 21))
    assert seq.barcode_to_subject[72] == 6  # 63 in Dataset 6: each folder's own Barcodes.dat
    assert seq.duration_s == pytest.approx(1488, abs=3)


# ---------------------------------------------------------------- malformed copies in tmp_path


def _small_copy(src: Path, dst: Path, n: int = 60) -> Path:
    """Barcodes, landmarks and the first ``n`` data lines of robot 1's files, bytes unchanged."""
    dst.mkdir()
    for name in ("Barcodes.dat", "Landmark_Groundtruth.dat"):
        shutil.copyfile(src / name, dst / name)
    for kind in ("Odometry", "Measurement", "Groundtruth"):
        lines = (src / f"Robot1_{kind}.dat").read_bytes().split(b"\r\n")
        (dst / f"Robot1_{kind}.dat").write_bytes(b"\r\n".join(lines[: 4 + n]) + b"\r\n")
    return dst


@pytest.fixture
def small(require_dataset, tmp_path) -> Path:
    return _small_copy(require_dataset("MRCLAM_Dataset6"), tmp_path / "ds")


def _replace_line(path: Path, lineno: int, text: str) -> None:
    lines = path.read_bytes().split(b"\r\n")
    lines[lineno - 1] = text.encode()
    path.write_bytes(b"\r\n".join(lines))


def test_small_copy_loads(small):
    seq = load_mrclam(small, 1, trim_to_groundtruth=False)
    assert len(seq.odometry) == 60 and len(seq.ground_truth) == 60
    assert len(seq.landmark_measurements) + len(seq.robot_measurements) == 60


@pytest.mark.parametrize(
    ("kind", "lineno", "text", "match"),
    [
        ("Odometry", 10, "1248444187.356 \t  0.086", "expected 3 columns"),
        ("Odometry", 20, "1248444187.556 \t  abc \t -0.398", r"column 2 \(v\[m/s\]\) is not a number: 'abc'"),
        ("Odometry", 30, "1248444187.756 \t  nan \t -0.398", "column 2 .* is 'nan'"),
        ("Measurement", 7, "1248444190.599 \t  14 \t  3.787", "expected 4 columns"),
        ("Measurement", 8, "1248444190.599 \t  14.5 \t  3.787 \t 0.1", "must be an integer"),
        ("Measurement", 9, "1248444100.000 \t  14 \t  3.787 \t 0.1", "time goes backwards"),
        ("Groundtruth", 40, "1248444175.600 \t 1.4 \t -3.9 \t 2.2 \t 7", "expected 4 columns"),
    ],
)
def test_bad_line_names_file_and_line(small, kind, lineno, text, match):
    path = small / f"Robot1_{kind}.dat"
    _replace_line(path, lineno, text)
    with pytest.raises(DataFormatError, match=match) as info:
        load_mrclam(small, 1)
    assert info.value.path == path and info.value.line == lineno
    assert str(info.value).startswith(f"{path}:{lineno}: ")


def test_bad_barcodes_line(small):
    _replace_line(small / "Barcodes.dat", 6, "  2 \t  x14 ")
    with pytest.raises(DataFormatError, match=r"Barcodes\.dat:6: column 2") as info:
        load_mrclam(small, 1)
    assert info.value.line == 6


def test_duplicate_barcode(small):
    _replace_line(small / "Barcodes.dat", 6, "  2 \t   5 ")
    with pytest.raises(DataFormatError, match="barcode 5 is listed twice") as info:
        load_mrclam(small, 1)
    assert info.value.line == 6


def test_missing_files_and_folder(small, tmp_path):
    (small / "Barcodes.dat").unlink()
    with pytest.raises(DataNotFoundError, match=r"Barcodes\.dat"):
        load_mrclam(small, 1)
    with pytest.raises(DataNotFoundError, match="nowhere"):
        load_mrclam(tmp_path / "nowhere", 1)
    with pytest.raises(DataNotFoundError, match="nowhere"):
        available_robots(tmp_path / "nowhere")


def test_incomplete_robot_names_missing_file(small):
    (small / "Robot1_Odometry.dat").unlink()
    with pytest.raises(DataNotFoundError, match=r"Robot1_Odometry\.dat"):
        load_mrclam(small, 1)


def test_unknown_robot_lists_available(small):
    with pytest.raises(ConfigError, match=r"robot \(7\).*available robots: \[1\]"):
        load_mrclam(small, 7)
    with pytest.raises(ConfigError, match="integer"):
        load_mrclam(small, "1")  # type: ignore[arg-type]


def test_groundtruth_without_overlap(small):
    # the first 60 ground-truth rows end about 11 s before robot 1's odometry starts
    with pytest.raises(DataFormatError, match="does not overlap") as info:
        load_mrclam(small, 1)
    assert info.value.path.name == "Robot1_Groundtruth.dat"
    assert load_mrclam(small, 1, trim_to_groundtruth=False).ground_truth is not None


def test_no_groundtruth_file_gives_none(small):
    (small / "Robot1_Groundtruth.dat").unlink()
    seq = load_mrclam(small, 1)
    assert seq.ground_truth is None and not seq.trimmed and len(seq.odometry) == 60


def test_groundtruth_duplicate_times_keep_first(tmp_path):
    folder = tmp_path / "synthetic"
    folder.mkdir()
    (folder / "Barcodes.dat").write_text(HEADER + "  1 \t   5 \r\n  2 \t  14 \r\n  6 \t  63 \r\n", newline="")
    landmark = "  6 \t 1.0 \t 2.0 \t 0.001 \t 0.002 \r\n"
    (folder / "Landmark_Groundtruth.dat").write_text(HEADER + landmark, newline="")
    odo = "".join(f"{100 + 0.5 * i:.3f} \t 0.1 \t 0.0 \r\n" for i in range(10))  # 100.0 .. 104.5
    (folder / "Robot1_Odometry.dat").write_text(HEADER + odo, newline="")
    meas = "100.200 \t 63 \t 2.0 \t 0.1 \r\n100.200 \t 14 \t 3.0 \t -0.2 \r\n101.000 \t 99 \t 1.0 \t 0.0 \r\n"
    meas += "104.000 \t 63 \t 2.5 \t 0.3 \r\n"
    (folder / "Robot1_Measurement.dat").write_text(HEADER + meas, newline="")
    gt = "99.000 \t 0.0 \t 0.0 \t 0.0 \r\n101.000 \t 1.0 \t 0.0 \t 0.0 \r\n101.000 \t 9.0 \t 9.0 \t 0.0 \r\n"
    gt += "103.000 \t 2.0 \t 0.0 \t 0.0 \r\n"
    (folder / "Robot1_Groundtruth.dat").write_text(HEADER + gt, newline="")

    seq = load_mrclam(folder, 1)
    assert seq.n_groundtruth_duplicates_dropped == 1
    np.testing.assert_array_equal(seq.ground_truth.t_s, [99.0, 101.0, 103.0])
    np.testing.assert_array_equal(seq.ground_truth.xy[1], [1.0, 0.0])  # the first of the two rows
    assert seq.n_unknown_barcodes_dropped == 1
    # trimmed to [max(100, 99), min(104.5, 103)] = [100, 103]
    assert (seq.t_start_s, seq.t_end_s) == (100.0, 103.0)
    np.testing.assert_array_equal(seq.odometry.t_s, [100.0, 100.5, 101.0, 101.5, 102.0, 102.5, 103.0])
    assert seq.n_odometry_trimmed == 3 and seq.n_measurements_trimmed == 1
    assert seq.landmark_measurements.subject.tolist() == [6]
    assert seq.robot_measurements.subject.tolist() == [2]
    assert seq.landmarks == {6: (1.0, 2.0)}
