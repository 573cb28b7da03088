"""CARMEN log loader and `visnav grid --carmen`."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from visnav.datasets.carmen import flaser_angles, load_carmen
from visnav.errors import DataFormatError, DataNotFoundError


def _flaser(ranges, pose, t):
    r = " ".join(f"{v:g}" for v in ranges)
    p = " ".join(f"{v:g}" for v in pose)
    return f"FLASER {len(ranges)} {r} {p} {p} {t:g} host {t:g}\n"


def _odom(pose, t):
    return f"ODOM {pose[0]:g} {pose[1]:g} {pose[2]:g} 0 0 0 {t:g} host {t:g}\n"


def _write_log(path, lines, gz=False):
    text = "# message formats defined: PARAM SYNC ODOM FLASER\nPARAM robot_frontlaser_offset 0.0 nohost 0\n"
    text += "".join(lines)
    if gz:
        with gzip.open(path, "wt") as fh:
            fh.write(text)
    else:
        path.write_text(text)
    return path


def test_flaser_angles_follow_carmen():
    a = flaser_angles(180)
    assert a[0] == pytest.approx(-np.pi / 2) and np.diff(a) == pytest.approx(np.full(179, np.pi / 180))
    assert np.diff(flaser_angles(360))[0] == pytest.approx(np.pi / 360)
    assert flaser_angles(91)[-1] == pytest.approx(np.pi / 2)


@pytest.mark.parametrize("gz", [False, True])
def test_synthetic_log_round_trip(tmp_path, gz):
    lines = [
        _odom((0, 0, 0), 0.1),
        _flaser([1.0, 2.0, 85.0], (0.5, 0.1, 0.2), 0.2),
        _odom((0.5, 0.1, 0.2), 0.0),  # corrected-pose echo, stamped 0: dropped
        "NEFF 12\n",
        _odom((0.2, 0.0, 0.0), 0.3),
        _odom((0.3, 0.0, 0.0), 0.9),  # stamp jumps ahead: dropped
        _odom((0.4, 0.0, 0.1), 0.5),
        _flaser([1.5, 2.5, 3.5], (0.6, 0.2, 0.3), 0.6),
    ]
    log = load_carmen(_write_log(tmp_path / ("x.log.gz" if gz else "x.log"), lines, gz=gz))
    assert len(log) == 2 and log.laser_message == "FLASER"
    assert np.allclose(log.scans.ranges_m[0, :2], [1.0, 2.0]) and np.isinf(log.scans.ranges_m[0, 2])
    assert np.allclose(log.laser_poses, [[0.5, 0.1, 0.2], [0.6, 0.2, 0.3]])
    assert np.allclose(log.trajectory.t_s, [0.2, 0.6])
    assert np.allclose(log.scans.angles_rad, flaser_angles(3))
    assert np.allclose(log.odometry_poses.t_s, [0.1, 0.3, 0.5])
    assert log.n_odometry_zero_time_dropped == 1 and log.n_odometry_dropped == 1
    assert log.skipped["NEFF"] == 1 and log.params["robot_frontlaser_offset"] == "0.0"
    assert log.odometry.v_mps[0] == pytest.approx(0.2 / 0.2)


def test_robotlaser1_is_read(tmp_path):
    ranges = "1 2 3 4"
    line = (f"ROBOTLASER1 0 -0.5 1.0 0.25 8.0 0.01 0 4 {ranges} 0 1 2 0.3 1.1 2.1 0.31 0 0 0.5 0.2 0 "
            "7.5 host 7.5\n")
    log = load_carmen(_write_log(tmp_path / "r.log", [line]))
    assert log.laser_message == "ROBOTLASER1" and log.no_return_m == 8.0
    assert np.allclose(log.scans.angles_rad, [-0.5, -0.25, 0.0, 0.25])
    assert np.allclose(log.laser_poses[0], [1, 2, 0.3]) and np.allclose(log.robot_poses[0], [1.1, 2.1, 0.31])


@pytest.mark.parametrize(
    "bad, match",
    [
        ("FLASER 3 1.0 x 3.0 0 0 0 0 0 0 1.0 host 1.0\n", "'x' is not a number"),
        ("FLASER 3 1.0 2.0 0 0 0 0 0 0 1.0 host 1.0\n", "fields, expected 14"),
        ("FLASER 3 1.0 nan 3.0 0 0 0 0 0 0 1.0 host 1.0\n", "NaN"),
        ("FLASER 3 1.0 -2.0 3.0 0 0 0 0 0 0 1.0 host 1.0\n", "negative range"),
        ("FLASER 2 1.0 2.0 0 0 0 0 0 0 1.0 host 1.0\n", "differ from the first scan"),
        ("ODOM 0 0 zero 0 0 0 1.0 host 1.0\n", "not a number"),
        ("ODOM 0 0 0 0 0 1.0 host 1.0\n", "expected 10"),
    ],
)
def test_corrupt_line_names_file_and_line(tmp_path, bad, match):
    lines = [_flaser([1.0, 2.0, 3.0], (0, 0, 0), 0.5), bad]
    path = _write_log(tmp_path / "bad.log", lines)
    with pytest.raises(DataFormatError, match=match) as info:
        load_carmen(path)
    assert info.value.line == 4 and info.value.path == path
    assert str(info.value).startswith(f"{path}:4: ")


def test_missing_and_empty_logs(tmp_path):
    with pytest.raises(DataNotFoundError):
        load_carmen(tmp_path / "nope.log")
    with pytest.raises(DataFormatError, match="no FLASER"):
        load_carmen(_write_log(tmp_path / "empty.log", [_odom((0, 0, 0), 1.0)]))
    trunc = tmp_path / "trunc.log.gz"
    data = gzip.compress(b"ODOM 0 0 0 0 0 0 1 h 1\n" * 100)
    trunc.write_bytes(data[: len(data) - 8])  # the CRC and length trailer cut off
    with pytest.raises(DataFormatError, match="cannot read"):
        load_carmen(trunc)


def test_intel_log(require_dataset):
    folder = require_dataset("carmen_logs")
    log = load_carmen(folder / "intel-corrected.log.gz")
    assert log.scans.ranges_m.shape == (906, 180)  # 910 FLASER lines, 4 with a stamp out of order
    assert log.n_scans_dropped == 4 and log.n_odometry_zero_time_dropped == 841
    assert np.all(np.diff(log.scans.t_s) > 0)
    finite = log.scans.ranges_m[np.isfinite(log.scans.ranges_m)]
    assert finite.min() > 0.2 and finite.max() < 80.0
    assert 480 < log.trajectory.path_length_m() < 520
    # ODOM is the raw odometry: close to the corrected poses at the start, not identical
    i = np.searchsorted(log.odometry_poses.t_s, log.scans.t_s[:50])
    gap = np.linalg.norm(log.odometry_poses.xy[i] - log.laser_poses[:50, :2], axis=1)
    assert np.median(gap) < 0.2


def test_grid_command_on_intel(require_dataset, tmp_path):
    from visnav.cli import main

    folder = require_dataset("carmen_logs")
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as info:
        main(["grid", "--carmen", str(folder / "intel-corrected.log.gz"), "--out", str(out), "--every", "2"])
    assert info.value.code == 0
    for name in ("grid.png", "grid.npy", "metrics.json", "report.html", "comparison.png", "overlay.png"):
        assert (out / name).is_file(), name
    m = json.loads((out / "metrics.json").read_text())
    a = m["agreement"]
    # every second scan, readings < 3 m: our walls lie on the published walls, far above the floor
    assert a["precision"] > 0.85 and a["recall"] > 0.7 and a["shifted_precision"] < 0.5
    assert a["rotation_k90"] == 0 and 0.12 < a["published_resolution_m"] < 0.17
    assert np.load(out / "grid.npy").shape == (m["grid"]["rows"], m["grid"]["cols"])


def test_grid_command_bad_input(tmp_path, capsys):
    from visnav.cli import main

    with pytest.raises(SystemExit) as info:
        main(["grid", "--carmen", str(tmp_path / "missing.log")])
    assert info.value.code == 2
    log = _write_log(tmp_path / "x.log", [_flaser([1.0, 2.0, 3.0], (0, 0, 0), 0.5)])
    with pytest.raises(SystemExit) as info:
        main(["grid", "--carmen", str(log), "--resolution", "-1", "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == "visnav: error: --resolution (-1.0) must be a finite number > 0"
    assert not (tmp_path / "o").exists()  # checked before the run folder is made


def test_grid_command_with_no_usable_reading(tmp_path, capsys):
    from visnav.cli import main

    log = _write_log(tmp_path / "x.log", [_flaser([5.0, 6.0, 7.0], (0, 0, 0), 0.5)])
    with pytest.raises(SystemExit) as info:
        main(["grid", "--carmen", str(log), "--max-range", "3", "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    assert "no reading" in capsys.readouterr().err


@pytest.mark.parametrize("traversal", ["rays", "polygon"])
def test_grid_command_without_published_map(tmp_path, traversal):
    from visnav.cli import main

    lines = [_flaser([1.0 + 0.01 * k] * 91, (0.1 * k, 0, 0), 0.5 + k) for k in range(5)]
    log = _write_log(tmp_path / "small.log", lines)
    out = tmp_path / "o"
    with pytest.raises(SystemExit) as info:
        main(["grid", "--carmen", str(log), "--out", str(out), "--traversal", traversal])
    assert info.value.code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert "agreement" not in m and m["grid"]["cells_occupied"] > 0 and m["traversal"] == traversal
    assert (out / "report.html").is_file() and not (out / "overlay.png").exists()
