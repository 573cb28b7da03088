"""Dead reckoning against ground truth: the baseline every capability is measured against."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.estimation import integrate_odometry
from visnav.eval import Report, plot_errors_over_time, plot_trajectories, trajectory_metrics, write_tum
from visnav.eval.metrics import ate
from visnav.maps import scan_endpoints
from visnav.sensors import OdometryLog, ScanLog
from visnav.trajectory import Trajectory

StageCallback = Callable[[str], None]


def ignore_stage(_: str) -> None:
    return None


@dataclass
class DeadReckoningResult:
    """What :func:`run_dead_reckoning` computed and wrote."""

    odometry_trajectory: Trajectory
    metrics: dict[str, Any]
    files: dict[str, Path] = field(default_factory=dict)


def run_dead_reckoning(
    folder: Path,
    ground_truth: Trajectory,
    odometry: OdometryLog,
    report: Report,
    *,
    title: str,
    walls: NDArray[np.float64] | None = None,
    objects_xy: NDArray[np.float64] | None = None,
    scans: ScanLog | None = None,
    scan_max_range_m: float = 3.0,
    on_stage: StageCallback = ignore_stage,
) -> DeadReckoningResult:
    """Integrate ``odometry`` from the given start pose, compare with ``ground_truth``, write files.

    The start pose is the first ground-truth pose: it defines the map frame (as the robot's known
    starting point does in the SLAM paper's experiments); nothing after it is shown to the estimator.

    Writes ``trajectory_gt.tum``, ``trajectory_odom.tum``, ``trajectory.png``, ``errors.png`` and, with
    ``scans``, ``scan_map.png`` (Fig. 6 of the SLAM paper: scan points placed by odometry vs by truth).
    Adds a section to ``report``; the caller writes ``metrics.json`` and the report.
    """
    on_stage("dead reckoning")
    keep = odometry.t_s >= ground_truth.t_s[0]  # start where the truth, hence the start pose, is known
    odo = OdometryLog(odometry.t_s[keep], odometry.v_mps[keep], odometry.omega_radps[keep])
    start_pose = ground_truth.interpolate([odo.t_s[0]]).poses[0]
    estimate = integrate_odometry(odo, start_pose).slice_time(ground_truth.t_s[0], ground_truth.t_s[-1])
    truth = ground_truth.interpolate(estimate.t_s)

    on_stage("evaluating")
    metrics = trajectory_metrics(truth, estimate)
    metrics["path_length_m"] = truth.path_length_m()
    metrics["duration_s"] = truth.duration_s

    on_stage("writing trajectories and plots")
    files = {
        "trajectory_gt": write_tum(folder / "trajectory_gt.tum", truth),
        "trajectory_odom": write_tum(folder / "trajectory_odom.tum", estimate),
        "trajectory_png": plot_trajectories(
            folder / "trajectory.png",
            {"ground truth": truth, "odometry": estimate},
            title=title,
            segments=walls,
            landmarks_true=objects_xy,
        ),
    }
    errors = ate(truth, estimate, align=False)  # same time stamps: no association needed
    files["errors_png"] = plot_errors_over_time(
        folder / "errors.png",
        errors.t_s - errors.t_s[0],
        {"odometry position error": errors.errors_m},
        title="Dead-reckoning position error",
        ylabel="error [m]",
    )
    if scans is not None:
        pts_odo = scan_endpoints(scans, estimate, max_range_m=scan_max_range_m, every_n_scans=5)
        pts_gt = scan_endpoints(scans, truth, max_range_m=scan_max_range_m, every_n_scans=5)
        files["scan_map_png"] = plot_trajectories(
            folder / "scan_map.png",
            {"odometry": estimate},
            title="Scan points placed by odometry (cf. Fig. 6)",
            segments=walls,
            points={"scans at true poses": pts_gt, "scans at odometry poses": pts_odo},
        )

    report.add_section(title, "Odometry integrated from the known start pose, against ground truth.")
    report.add_metrics(metrics)
    report.add_image(files["trajectory_png"].name, "Ground truth and dead-reckoned path")
    report.add_image(files["errors_png"].name, "Position error over time")
    if "scan_map_png" in files:
        report.add_image(files["scan_map_png"].name, f"Scan end points under {scan_max_range_m:g} m")
    return DeadReckoningResult(estimate, metrics, files)
