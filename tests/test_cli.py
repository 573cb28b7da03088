"""The command line as a user meets it: real subprocesses, exit codes, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from visnav.eval import read_tum


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "visnav", *args], capture_output=True, text=True, cwd=cwd, timeout=900
    )


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("demo")
    return out, run_cli("demo", "--out", str(out))  # the defaults of `make demo`


def test_demo_writes_run_folder(demo_run):
    out, proc = demo_run
    assert proc.returncode == 0, proc.stderr
    for name in ("trajectory_gt.tum", "trajectory_odom.tum", "metrics.json", "trajectory.png", "report.html"):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"]["seed"] == 0 and metrics["scenario"]["laps_completed"] == 3
    gt, odo = read_tum(out / "trajectory_gt.tum"), read_tum(out / "trajectory_odom.tum")
    assert len(gt) == len(odo) == metrics["odometry"]["n_poses"]
    # Fig. 6 of the SLAM paper: the odometry-only map turns by about 80 degrees over 3 laps.
    assert 60 < abs(metrics["odometry"]["final_heading_error_deg"]) < 100
    assert metrics["odometry"]["ate_rmse_m"] > metrics["odometry"]["rpe_trans_rmse_m"]
    html = (out / "report.html").read_text()
    assert "trajectory.png" in html and "Odometry dead reckoning" in html
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_has_a_section_per_capability(demo_run):
    out, proc = demo_run
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    html = (out / "report.html").read_text()
    for section in ("slam", "localize", "teach", "attend"):
        assert isinstance(metrics[section], dict) and metrics[section], section
        assert (out / section).is_dir(), section
    # the main section: SLAM from pixels keeps the heading the odometry loses (Fig. 6 vs Fig. 8)
    slam_heading, odometry_heading = (metrics[k]["final_heading_error_deg"] for k in ("slam", "odometry"))
    assert abs(slam_heading) < abs(odometry_heading)
    assert html.index("SLAM") < html.index("Odometry dead reckoning")


def test_demo_is_deterministic(demo_run, tmp_path):
    out, _ = demo_run
    proc = run_cli("demo", "--out", str(tmp_path), "--sections", "odometry")
    assert proc.returncode == 0, proc.stderr
    a = read_tum(out / "trajectory_odom.tum")
    b = read_tum(tmp_path / "trajectory_odom.tum")
    np.testing.assert_array_equal(a.poses, b.poses)


def readme_demo_figures() -> dict[str, float]:
    """The figures the README's Quick start says `make demo` prints (its first ```text block)."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = readme.split("```text\n", 1)[1].split("```", 1)[0]
    figures = {}
    for line in block.splitlines():
        label, _, value = line.rpartition(" ")
        if label.strip() and label.strip() != "run folder:":
            figures[label.strip()] = float(value)
    return figures


def test_readme_quick_start_figures_are_what_the_demo_prints(demo_run):
    _, proc = demo_run
    assert proc.returncode == 0, proc.stderr
    printed = {}
    for line in proc.stdout.splitlines():
        label, _, value = line.rpartition(" ")
        try:
            printed[label.strip()] = float(value)
        except ValueError:
            continue
    expected = readme_demo_figures()
    assert len(expected) >= 8, expected
    for label, value in expected.items():
        assert label in printed, f"README figure {label!r} is not printed by the demo"
        assert printed[label] == pytest.approx(value, rel=0.01, abs=1e-3), label


def test_demo_rejects_unknown_section(tmp_path):
    proc = run_cli("demo", "--out", str(tmp_path), "--sections", "slam,fly")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "visnav: error: --sections ('slam,fly') must be 'all' or a comma list of: "
        "odometry, slam, localize, teach, attend"
    ]


def test_version_and_help():
    from visnav import __version__

    for args in (("version",), ("--version",)):
        proc = run_cli(*args)
        assert proc.returncode == 0 and proc.stdout.strip() == f"visnav {__version__}"
    for command in ("demo", "odometry", "evaluate", "grid"):
        help_proc = run_cli(command, "--help")
        assert help_proc.returncode == 0
        for flag in ("--seed", "--out", "--overwrite"):
            assert flag in help_proc.stdout, (command, flag)
    # units in brackets survive (rich markup would have eaten "[s]" and "[m]")
    assert "[s]" in run_cli("evaluate", "--help").stdout
    assert "[m]" in run_cli("grid", "--help").stdout


def _start_long_run(tmp_path: Path, **env: str) -> tuple[subprocess.Popen[str], Path]:
    import os
    import signal
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "visnav", "slam", "--world", "living-room", "--bearings", "geometry",
         "--laps", "20", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, **env},
        # a suite started in the background (`cmd &`) inherits SIGINT ignored, and so would the CLI
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while not (out / "run.json").exists():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    time.sleep(0.5)
    return proc, out


@pytest.mark.parametrize("signum", ["SIGINT", "SIGTERM"])
def test_interrupt_prints_one_line_exits_130_and_marks_the_run(tmp_path, signum):
    import signal

    proc, out = _start_long_run(tmp_path)
    proc.send_signal(getattr(signal, signum))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "visnav: interrupted"
    assert "Traceback" not in err
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "interrupted" and record["duration_s"] > 0
    assert not list(out.rglob("*.tmp"))


def test_progress_lines_when_stderr_is_not_a_terminal(tmp_path):
    import signal

    proc, _ = _start_long_run(tmp_path, VISNAV_PROGRESS_INTERVAL_S="0.2")
    import time

    time.sleep(1.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    progress = [line for line in err.splitlines() if line.startswith("visnav: [")]
    assert len(progress) >= 3, err
    assert all(line.endswith(" s)") for line in progress)


def _assert_one_line_error(proc, *fragments: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_missing_input_file_is_one_line(tmp_path):
    proc = run_cli(
        "evaluate", str(tmp_path / "nope.tum"), str(tmp_path / "nope2.tum"), "--out", str(tmp_path)
    )
    _assert_one_line_error(proc, "nope.tum")


def test_malformed_input_file_names_line(tmp_path):
    bad = tmp_path / "bad.tum"
    bad.write_text("# header\n0 0 0 0 0 0 0 1\n1 1 oops 0 0 0 0 1\n")
    proc = run_cli("evaluate", str(bad), str(bad), "--out", str(tmp_path))
    _assert_one_line_error(proc, "bad.tum:3")


@pytest.mark.parametrize(
    "args, fragment",
    [(("demo", "--laps", "0"), "--laps"), (("demo", "--seed", "x"), "--seed"), (("fly",), "fly")],
)
def test_bad_values_are_one_line(args, fragment):
    _assert_one_line_error(run_cli(*args), fragment)


def test_missing_sequence_folder_is_one_line(tmp_path):
    proc = run_cli("odometry", "--sequence", str(tmp_path / "none"), "--out", str(tmp_path))
    _assert_one_line_error(proc, "none")


def test_evaluate_round_trip(demo_run, tmp_path):
    out, _ = demo_run
    proc = run_cli(
        "evaluate", str(out / "trajectory_gt.tum"), str(out / "trajectory_odom.tum"), "--out", str(tmp_path)
    )
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    demo = json.loads((out / "metrics.json").read_text())["odometry"]
    assert metrics["ate_rmse_m"] == pytest.approx(demo["ate_rmse_m"], rel=1e-9)


def test_odometry_on_mrclam(require_dataset, tmp_path):
    folder = require_dataset("MRCLAM_Dataset6")
    proc = run_cli("odometry", "--sequence", str(folder), "--robot", "2", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())["odometry"]
    assert metrics["duration_s"] > 800
    # dead reckoning is deterministic: 2.967 m measured (README "Data"); a wrong sign, unit or time
    # step in the integration moves it by metres
    assert 2.9 < metrics["ate_rmse_m"] < 3.05
    # the odometry path length against the Vicon path length, computed here from the file itself
    gt = np.loadtxt(folder / "Robot2_Groundtruth.dat", comments="#")
    gt_length = np.sum(np.hypot(*np.diff(gt[:, 1:3], axis=0).T))
    assert metrics["path_length_m"] == pytest.approx(gt_length, rel=0.03)
    assert (tmp_path / "trajectory_odom.tum").exists()
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["status"] == "complete" and run["config"]["robot"] == 2
