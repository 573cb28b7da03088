"""Bearing-only SLAM by incremental smoothing (:class:`visnav.slam.smoother.BearingOnlySmoother`) on data.

The same wiring as the EKF jobs of :mod:`visnav.pipelines.slam`, and the same outputs: the robot side
sees the odometry, the identified bearings and the start pose; ground truth enters only
:func:`visnav.pipelines.slam.evaluate_slam` afterwards. The result is a
:class:`~visnav.pipelines.slam.SlamRun`, so the run folder (:func:`visnav.pipelines.slam.write_slam_folder`:
TUM trajectories, ``landmarks.json`` with covariances, ``metrics.json`` with the EKF's keys,
``slam.png``) is written by the same code as the EKF's.

Extra ``metrics.json`` keys: ``estimator`` (``"smoother"``), ``ate_rmse_online_m`` /
``ate_rmse_online_aligned_m`` (each keyframe as it was right after the first re-solve that contained
it, which saw at most ``solve_every_s`` of later data), ``ate_rmse_causal_m`` (strictly causal: the
previous solution with the odometry since, what the robot knew at each moment), ``smoother``
(keyframes, re-solves, LM iterations, solve and covariance times). ``update_us_median`` is the median
online re-solve time (the smoother has no per-bearing update) and ``realtime_factor`` the data
duration over the wall time of the whole run.

Settings per source, never per sequence: the bearing noise and the odometry noise model are the EKF's
(``MRCLAM_DEFAULTS`` / ``LIVING_ROOM_DEFAULTS``), for MRCLAM overridden by ``MRCLAM_SMOOTHER_DEFAULTS``
(chosen on the tune split); the smoother's own defaults hold for every source.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from visnav.estimation import integrate_odometry
from visnav.eval import Report
from visnav.eval.metrics import ate
from visnav.eval.tum import write_tum
from visnav.io import save_json
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.pipelines.slam import (
    LIVING_ROOM_DEFAULTS,
    MRCLAM_DEFAULTS,
    SlamRun,
    delayed_odometry,
    evaluate_slam,
    log_slam_run,
    map_only_metrics,
    write_slam_folder,
)
from visnav.sensors import OdometryLog
from visnav.slam.ekf_slam import SlamResult
from visnav.slam.smoother import BearingOnlySmoother
from visnav.trajectory import Trajectory

__all__ = [
    "MRCLAM_SMOOTHER_DEFAULTS",
    "make_smoother",
    "mrclam_smoother_settings",
    "mrclam_inputs",
    "run_living_room_smoother",
    "run_mrclam_smoother",
    "smooth_log",
    "smoother_on_living_room",
    "smoother_on_mrclam",
    "smoother_on_stream",
]

START_COV = np.diag([1e-6, 1e-6, 1e-6])  # the known start pose (1 mm, 1 mrad) defines the map frame

#: The smoother's own MRCLAM settings over ``MRCLAM_DEFAULTS`` (the EKF's), chosen on the tune split (DS6
#: robots 1-2; docs/evaluation.md): the commands take effect 0.2 s late (the lag that minimises the
#: turn-rate error against the ground truth on both robots). The EKF keeps no delay: measured worse for
#: it on robot 1 (1.3-3.0 m against 0.57-0.65 m). The bearing sigma stays the EKF's 0.035 rad: of 0.02,
#: 0.035 and 0.05 rad, 0.02 rotates the spin-start simulator's map by 10.4 deg (bound 6 deg) and 0.035
#: has the lower mean ATE on robots 1-2 of the other two (``benchmarks/mrclam_tune.py``).
MRCLAM_SMOOTHER_DEFAULTS: dict[str, Any] = {"command_delay_s": 0.2}


def mrclam_smoother_settings() -> dict[str, Any]:
    """``MRCLAM_DEFAULTS`` with the smoother's own MRCLAM settings on top (for :func:`make_smoother`)."""
    return {**MRCLAM_DEFAULTS, **MRCLAM_SMOOTHER_DEFAULTS}


def make_smoother(source_defaults: dict[str, Any], **overrides: Any) -> BearingOnlySmoother:
    """The smoother for a source: its bearing sigma and motion model, the smoother's defaults else."""
    opts = {"bearing_sigma_rad": source_defaults["bearing_sigma_rad"], "motion": source_defaults["motion"]}
    opts.update(overrides)
    return BearingOnlySmoother(**opts)


def smooth_log(
    smoother: BearingOnlySmoother,
    odometry: OdometryLog,
    t_s: Any,
    ids: Any,
    bearings: Any,
    start_pose: Any,
    *,
    truth: Trajectory | None = None,
    landmarks_true: dict[int, Any] | None = None,
) -> SlamRun:
    """Run ``smoother`` on any odometry and bearing log; evaluate when ground truth is given.

    With ``truth`` (covering the odometry span or part of it) the EKF's metrics are computed on the
    overlap; without it only the map (after an SE(2) fit to ``landmarks_true``, if given).
    """
    result = smoother.run(odometry, t_s, ids, bearings, start_pose=start_pose, start_cov=START_COV)
    odom_traj = integrate_odometry(odometry, start_pose)
    lm_true = {int(k): np.asarray(v, dtype=float) for k, v in (landmarks_true or {}).items()}
    if truth is not None:
        result = _clip_to(result, truth)
        odom_traj = odom_traj.slice_time(truth.t_s[0], truth.t_s[-1])
        truth_at = truth.interpolate(result.trajectory.t_s)
        metrics = evaluate_slam(result, truth_at, odom_traj, lm_true)
        online = smoother.online_trajectory_.slice_time(truth.t_s[0], truth.t_s[-1])
        online_truth = truth.interpolate(online.t_s)
        metrics["ate_rmse_online_m"] = ate(online_truth, online, align=False).rmse_m
        metrics["ate_rmse_online_aligned_m"] = ate(online_truth, online, align=True).rmse_m
        causal = smoother.causal_trajectory_.slice_time(truth.t_s[0], truth.t_s[-1])
        metrics["ate_rmse_causal_m"] = ate(truth.interpolate(causal.t_s), causal, align=False).rmse_m
    else:
        truth_at = result.trajectory
        metrics = map_only_metrics(result, lm_true)
    duration = float(odometry.t_s[-1] - odometry.t_s[0])
    metrics["estimator"] = "smoother"
    metrics["realtime_factor"] = duration / max(result.wall_time_s, 1e-9)
    metrics["smoother"] = {
        "n_keyframes": smoother.n_nodes_,
        "n_solves": smoother.n_solves_,
        "n_iterations": smoother.n_iterations_,
        "solve_ms_median": 1e3 * float(np.median(smoother.solve_s_)),
        "solve_ms_max": 1e3 * float(np.max(smoother.solve_s_)),
        "final_solve_s": smoother.final_solve_s_,
        "covariance_s": smoother.covariance_s_,
        "wall_time_s": result.wall_time_s,
        "n_landmarks_never_initialised": smoother.n_pending_,
        "config": {k: v for k, v in smoother.get_params().items() if k != "motion"},
        "motion": repr(smoother.motion),
    }
    return SlamRun(result, truth_at, odom_traj, lm_true, metrics, {})


def _clip_to(result: SlamResult, truth: Trajectory) -> SlamResult:
    """The result restricted to the ground truth's time span (MRCLAM robot 1's ends before its odometry)."""
    t = result.trajectory.t_s
    keep = (t >= truth.t_s[0]) & (t <= truth.t_s[-1])
    if np.all(keep):
        return result
    from dataclasses import replace

    return replace(
        result,
        trajectory=Trajectory(t[keep], result.trajectory.poses[keep]),
        pose_covs=result.pose_covs[keep],
        robot_extra=result.robot_extra[keep],
    )


def mrclam_inputs(
    sequence_dir: Path, robot: int, *, max_time_s: float | None = None
) -> tuple[OdometryLog, Any, np.ndarray, Trajectory | None, dict[int, Any]]:
    """What the robot side gets from one MRCLAM robot, as the EKF job prepares it: the commanded odometry
    (delayed by ``command_delay_s`` of ``MRCLAM_SMOOTHER_DEFAULTS``, scaled by ``odometry_scale`` of
    ``MRCLAM_DEFAULTS``), the landmark
    bearings, and the start pose; plus, for evaluation, the ground truth (``None`` without one) and the
    surveyed landmarks."""
    from visnav.datasets import load_mrclam

    seq = load_mrclam(sequence_dir, robot)
    odo, meas = seq.odometry, seq.landmark_measurements
    delay = float(mrclam_smoother_settings()["command_delay_s"])
    if delay:
        odo = delayed_odometry(odo, delay)
    v_scale, w_scale = MRCLAM_DEFAULTS["odometry_scale"]  # one calibration for every robot and sequence
    if (v_scale, w_scale) != (1.0, 1.0):
        odo = OdometryLog(odo.t_s, v_scale * odo.v_mps, w_scale * odo.omega_radps)
    if max_time_s is not None:
        keep = odo.t_s <= odo.t_s[0] + max_time_s
        odo = OdometryLog(odo.t_s[keep], odo.v_mps[keep], odo.omega_radps[keep])
        meas = meas.select(meas.t_s <= odo.t_s[-1])
    gt = seq.ground_truth
    start = gt.interpolate([odo.t_s[0]]).poses[0] if gt is not None else np.zeros(3)
    return odo, meas, start, gt, seq.landmarks


def smoother_on_mrclam(
    sequence_dir: Path,
    robot: int,
    *,
    max_time_s: float | None = None,
    smoother_options: dict[str, Any] | None = None,
    on_stage: StageCallback = ignore_stage,
) -> SlamRun:
    """The smoother on one MRCLAM robot (bearings only, barcode association, commanded odometry, start at
    the ground-truth pose as :func:`visnav.pipelines.slam.slam_on_mrclam` does); no files."""
    on_stage(f"loading MRCLAM robot {robot}")
    odo, meas, start, gt, landmarks = mrclam_inputs(sequence_dir, robot, max_time_s=max_time_s)
    on_stage("bearing-only smoothing")
    smoother = make_smoother(mrclam_smoother_settings(), **(smoother_options or {}))
    run = smooth_log(
        smoother, odo, meas.t_s, meas.subject, meas.bearing_rad, start,
        truth=gt, landmarks_true=landmarks,
    )
    run.metrics["sequence"] = {
        "folder": str(sequence_dir),
        "robot": robot,
        "has_ground_truth": gt is not None,
        "n_bearings": len(meas),
        "duration_s": float(odo.t_s[-1] - odo.t_s[0]),
    }
    return run


def smoother_on_stream(
    source: Any,
    stream: Any,
    *,
    source_defaults: dict[str, Any],
    smoother_options: dict[str, Any] | None = None,
) -> SlamRun:
    """The smoother on any source's odometry and a recognised bearing stream, from its known start pose
    (as :func:`visnav.pipelines.slam.slam_on_stream` for the EKF); the source's ground truth and landmark
    truth (if any) enter only the evaluation. The recognition stats go to ``metrics["recognition"]`` and
    ``realtime_factor`` covers the whole robot side (recognition + smoothing;
    ``realtime_factor_slam_only`` the smoothing alone)."""
    odometry = source.odometry()
    smoother = make_smoother(source_defaults, **(smoother_options or {}))
    run = smooth_log(
        smoother, odometry, stream.t_s, stream.object_id, stream.bearing_rad, source.start_pose(),
        truth=source.ground_truth(), landmarks_true=source.landmarks_true() or {},
    )
    if not run.landmarks_true:  # a recording without landmark truth: no landmark errors
        run.metrics = {k: v for k, v in run.metrics.items() if not k.startswith("landmark_rmse")}
    run.metrics["recognition"] = stream.stats
    duration = float(odometry.t_s[-1] - odometry.t_s[0])
    processing = run.result.wall_time_s + float(stream.stats.get("recognition_s_total", 0.0))
    run.metrics["realtime_factor_slam_only"] = run.metrics["realtime_factor"]
    run.metrics["realtime_factor"] = duration / max(processing, 1e-9)
    return run


def smoother_on_living_room(
    *, seed: int = 0, laps: int = 3, bearings: str = "geometry", camera_rate_hz: float = 5.0,
    max_time_s: float | None = None, smoother_options: dict[str, Any] | None = None,
    on_stage: StageCallback = ignore_stage, log: Any = None,
) -> tuple[Any, SlamRun]:
    """The smoother in the simulated living room (bearings from pixels or geometry, as the EKF job);
    returns ``(sim, run)``. ``max_time_s``: only the first seconds (odometry and frames, as the EKF job);
    ``log``: a :class:`visnav.eval.mcap_log.RunLog` for the camera frames with their detections."""
    from visnav.pipelines.slam import geometric_bearings, pixel_bearings
    from visnav.sim import run_living_room
    from visnav.sim.source import SimulatorSource

    on_stage("simulating the living room")
    sim = run_living_room(seed=seed, laps=laps)
    on_stage(f"camera bearings ({bearings})")
    if bearings == "pixels":
        stream = pixel_bearings(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s, log=log)
    else:
        stream = geometric_bearings(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s)
    on_stage("bearing-only smoothing")
    source = SimulatorSource(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s)
    run = smoother_on_stream(
        source, stream, source_defaults=LIVING_ROOM_DEFAULTS, smoother_options=smoother_options
    )
    return sim, run


def run_living_room_smoother(
    folder: Path,
    report: Report,
    *,
    seed: int = 0,
    laps: int = 3,
    bearings: str = "pixels",
    camera_rate_hz: float = 5.0,
    max_time_s: float | None = None,
    smoother_options: dict[str, Any] | None = None,
    on_stage: StageCallback = ignore_stage,
    log: Any = None,
) -> dict[str, Any]:
    """Living-room smoothing into ``folder`` (the EKF job's files, no grid), a section in ``report``;
    ``log``: a :class:`visnav.eval.mcap_log.RunLog` receiving the frames, the estimate, the map and the
    scans (as the EKF job's)."""
    sim, run = smoother_on_living_room(
        seed=seed, laps=laps, bearings=bearings, camera_rate_hz=camera_rate_hz, max_time_s=max_time_s,
        smoother_options=smoother_options, on_stage=on_stage, log=log,
    )
    if log:
        log_slam_run(log, run, scans=sim.scans)
    on_stage("writing the run folder")
    title = f"Bearing-only smoothing in the living room ({laps} laps, {bearings})"
    write_slam_folder(folder, run, report, title=title, walls=sim.world.obstacle_segments())
    return run.metrics


def run_mrclam_smoother(
    folder: Path,
    report: Report,
    sequence_dir: Path,
    robot: int,
    *,
    max_time_s: float | None = None,
    smoother_options: dict[str, Any] | None = None,
    on_stage: StageCallback = ignore_stage,
    log: Any = None,
) -> dict[str, Any]:
    """MRCLAM smoothing into ``folder`` (the EKF job's files), a report section; returns the metrics.
    ``log``: a :class:`visnav.eval.mcap_log.RunLog` receiving the estimate and the map."""
    run = smoother_on_mrclam(
        sequence_dir, robot, max_time_s=max_time_s, smoother_options=smoother_options, on_stage=on_stage
    )
    if log:
        log_slam_run(log, run)
    on_stage("writing the run folder")
    title = f"Bearing-only smoothing on MRCLAM {Path(sequence_dir).name}, robot {robot}"
    if run.metrics["sequence"]["has_ground_truth"]:
        online = run.metrics
        write_slam_folder(folder, run, report, title=title)
        report.add_metrics(
            {k: online[k] for k in ("ate_rmse_online_m", "ate_rmse_causal_m", "realtime_factor")},
            caption="online (lag <= solve_every_s) and strictly causal estimates, speed",
        )
    else:
        folder.mkdir(parents=True, exist_ok=True)
        write_tum(folder / "trajectory_est.tum", run.result.trajectory)
        save_json(folder / "metrics.json", run.metrics)
        report.add_section(title, "No robot ground truth in this folder: only the map is evaluated.")
        report.add_metrics({k: v for k, v in run.metrics.items() if not isinstance(v, dict)})
    return run.metrics
