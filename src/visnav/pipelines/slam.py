"""Bearing-only SLAM jobs: the living room from camera pixels, and UTIAS MRCLAM from recorded bearings.

Both wire a data source to :class:`visnav.slam.BearingOnlySlam` and then hand the estimate and the
ground truth to evaluation:

* **Living room** (:func:`run_living_room_slam`): the simulator drives the laps (true trajectory,
  encoder odometry, range scans); at ``camera_rate_hz`` the sim side renders a 320 x 240 grey frame
  from the *true* pose (:class:`visnav.sim.camera.CameraRenderer`), the robot side recognises the
  posters in it (:class:`visnav.vision.recognition.ObjectRecognizer`, SIFT + affine RANSAC) and feeds
  the bearings with the odometry to the SLAM. The robot side never sees ground truth. The occupancy
  grid (:class:`visnav.maps.occupancy.OccupancyGrid`) is built from the scans along the *estimated*
  trajectory. ``bearings="geometry"`` replaces the pixels with the true bearings of the well-visible
  posters plus Gaussian noise (fast; used by the Monte Carlo consistency benchmark).
* **MRCLAM** (:func:`run_mrclam_slam`): commanded-velocity odometry and camera bearings of the
  barcoded landmarks; ranges ignored; association by barcode; the filter starts at the ground-truth
  pose (which fixes the map frame, as the paper's known start does).

Odometry calibration (``"calibration"`` in the source defaults, ``calibration`` option, CLI
``--calibrate/--no-calibrate``): the robot block becomes ``[x, y, theta, k_w]``
(:class:`visnav.slam.models.CalibratedOdometryModel`), the turn-rate scale estimated online; on for the
living room (encoder turn-slip), off for MRCLAM (measured not to help there). ``metrics.json`` then has
``odometry_calibration`` and ``odometry_turn_scale``.

Landmark metrics (``metrics.json``): ``landmark_rmse_m`` is over the *registered* landmarks,
``n_landmarks`` of them. The delayed modes (``paper``, ``consistent``) add a landmark to the filter only
when it registers, so these are all their landmarks. The undelayed inverse-depth mode adds every poster
on its first sighting but registers it only once the filter's own position std for it falls under
0.15 m (the paper's registration threshold; see
:class:`visnav.slam.initialization.InverseDepthInitializer`); the others are candidates whose bearings
still correct the robot. Posters in the living room seen only from one short stretch of the lap, 55-65
degrees off their normal, or approached head-on with ~5 degrees of parallax over three laps stay
candidates. ``landmark_rmse_all_m`` / ``n_landmarks_in_filter`` cover every landmark of the filter,
``n_landmarks_unregistered`` counts the candidates and ``n_landmarks_true`` the posters. MRCLAM
registers every landmark (``MRCLAM_DEFAULTS``).

Written files: ``trajectory_est.tum``, ``trajectory_gt.tum``, ``trajectory_odom.tum``,
``landmarks.json``, ``metrics.json``, ``slam.png`` (cf. the paper's Fig. 8), ``errors.png``,
``grid.png`` / ``grid.npy`` (living room), ``report.html``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.estimation import integrate_odometry, nees
from visnav.eval import Report, covariance_ellipses, plot_errors_over_time, save_figure, trajectory_metrics
from visnav.eval.metrics import ate
from visnav.eval.tum import write_tum
from visnav.geometry import wrap_angle
from visnav.io import save_json
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.sensors import OdometryLog
from visnav.slam import (
    BearingOnlySlam,
    CalibratedOdometryModel,
    RateOdometryModel,
    SlamResult,
    make_initializer,
)
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = [
    "BearingStream",
    "LIVING_ROOM_DEFAULTS",
    "MRCLAM_DEFAULTS",
    "SlamRun",
    "demo_section",
    "delayed_odometry",
    "map_only_metrics",
    "geometric_bearings",
    "pixel_bearings",
    "run_living_room_slam",
    "run_mrclam_slam",
    "slam_on_living_room",
]

#: Per-source settings (the same for every run of a source; no per-sequence tuning).
#: Wheel encoders (the living room) drift far less than MRCLAM's commanded velocities, which lag the
#: robot and over-turn; each source gets the odometry noise of its sensor.
LIVING_ROOM_DEFAULTS: dict[str, Any] = {
    # geometric bearings (simulated at 3 mrad): the filter's assumed sigma, as the Monte Carlo uses it
    "bearing_sigma_rad": 0.005,
    # bearings from pixels (SIFT + affine centre, precise up-scaling): measured over 3 laps of seed 0,
    # 1123 detections, rms error 1.32 mrad, 95th percentile 1.8 mrad; the filter assumes a little over
    # twice that, as consecutive frames' errors are correlated
    "pixel_bearing_sigma_rad": 0.003,
    "motion": RateOdometryModel(k_ds=0.02, k_dth=0.05, k_dth_ds=0.01, k_dt_v=0.002, k_dt_w=0.002),
    "init": {},
    # encoder turn-slip is systematic (the robot turns ~6 % less than its encoders say): estimate the
    # turn-rate scale k_w online (CalibratedOdometryModel; None switches it off)
    "calibration": {"sigma_k_w": 0.05, "walk_k_w": 1e-3},
}
MRCLAM_DEFAULTS: dict[str, Any] = {
    "bearing_sigma_rad": 0.035,
    # chosen on the tune split (DS6 robots 1-2, docs/evaluation.md): the odometry's heading error over
    # 30-60 s windows is consistent with these terms (mean NEES 0.8-1.1), and a turn on the spot slips
    # 0.17 rad per square-root radian more than a turn while driving (1-s windows of robot 2)
    "motion": RateOdometryModel(k_ds=0.1, k_dth=0.1, k_dth_ds=0.1, k_dt_v=0.01, k_dt_w=0.02, k_dth_spot=0.17),
    # MRCLAM sees landmarks up to ~9 m away: the particle ray must reach that far.
    # Every inverse-depth landmark counts as registered here (register_std_m None): with 35 mrad
    # bearings few MRCLAM landmarks get under the living room's 0.15 m, and the MRCLAM figures are the
    # robots' ATE; its landmark RMSE stays over every landmark, as before.
    "init": {
        "paper": {"max_range_m": 10.0},
        "consistent": {"max_range_m": 10.0},
        "inverse-depth": {"register_std_m": None},
    },
    "command_delay_s": 0.0,
    "odometry_scale": (1.0, 1.0),
    # bearings often arrive after long blind stretches: relinearise the update (iterated EKF)
    "iterations": 3,
    # online turn-rate calibration does not help here (measured, DS6 robots 1-5, inverse depth: mean
    # ATE 0.652 m off, 0.829 m with the living room's setting, 0.639 m with sigma_k_w 0.02 and walk
    # 1e-4; the estimated k_w is 0.86-0.94 against 0.92-0.94 fitted to the ground truth): off by default
    "calibration": None,
}


@dataclass(frozen=True)
class BearingStream:
    """Time-stamped bearings to identified objects, as the robot received them.

    ``t_s`` (M,) non-decreasing, ``object_id`` (M,), ``bearing_rad`` (M,) robot frame; ``stats`` says
    how they were obtained (frames, recognition counts, per-frame times).
    """

    t_s: FloatArray
    object_id: NDArray[np.int64]
    bearing_rad: FloatArray
    stats: dict[str, Any]


@dataclass
class SlamRun:
    """What :func:`slam_on_living_room` / :func:`run_mrclam_slam` computed."""

    result: SlamResult
    truth: Trajectory
    odometry_trajectory: Trajectory
    landmarks_true: dict[int, FloatArray]
    metrics: dict[str, Any]
    files: dict[str, Path]


# ------------------------------------------------------------------------------------------- sources
def pixel_bearings(
    sim: Any,
    *,
    camera_rate_hz: float = 5.0,
    seed: int = 0,
    max_time_s: float | None = None,
    on_frame: Any = None,
) -> BearingStream:
    """Render frames along the true trajectory (sim side) and recognise the posters (robot side).

    The recogniser's database is built from frontal images of the posters (the paper's Fig. 5b).
    Recognition is evaluated against the renderer's visibility (recall over the well-visible posters,
    false detections = objects reported that are not in view, bearing error of the true detections).
    """
    from visnav.sim.camera import CameraRenderer, object_images, select_visible
    from visnav.vision.recognition import ObjectDatabase, ObjectRecognizer

    renderer = CameraRenderer(sim.world)
    database = ObjectDatabase()
    for obj in object_images(sim.world):
        database.add(obj.object_id, obj.image, obj.centre_px)
    recognizer = ObjectRecognizer(database, renderer.camera, random_state=seed)
    rng = np.random.default_rng(seed)
    times = _frame_times(sim.ground_truth, camera_rate_hz, max_time_s)
    poses = sim.ground_truth.interpolate(times).poses
    t_out, id_out, b_out = [], [], []
    n_visible = n_found = n_false = 0
    errors: list[float] = []
    frame_ms: list[float] = []
    frame_cpu_ms: list[float] = []  # CPU time of this process (all its threads): robust to a shared machine
    for k, (t, pose) in enumerate(zip(times, poses, strict=True)):
        image, visibility = renderer.render_with_truth(pose, rng)  # sim side
        t0, c0 = time.perf_counter(), time.process_time()
        detections = recognizer.detect(image)  # robot side: pixels only
        frame_ms.append(1e3 * (time.perf_counter() - t0))
        frame_cpu_ms.append(1e3 * (time.process_time() - c0))
        for d in detections:
            t_out.append(t)
            id_out.append(d.object_id)
            b_out.append(d.bearing_rad)
        visible = {v.object_id: v.bearing_rad for v in select_visible(visibility, renderer.camera, 0.8, 20.0)}
        in_view = {v.object_id: v.bearing_rad for v in visibility if v.facing and v.visible_fraction > 0}
        n_visible += len(visible)
        found = {d.object_id: d.bearing_rad for d in detections}
        n_found += sum(1 for oid in visible if oid in found)
        n_false += sum(1 for oid in found if oid not in in_view)
        errors += [float(wrap_angle(found[o] - in_view[o])) for o in found if o in in_view]
        if on_frame is not None:
            on_frame(k, len(times))
    err = np.abs(np.asarray(errors))
    stats = {
        "n_frames": len(times),
        "camera_rate_hz": camera_rate_hz,
        "n_detections": len(t_out),
        "recall": n_found / n_visible if n_visible else 0.0,
        "false_detections": n_false,
        "false_detection_rate": n_false / max(len(t_out), 1),
        "bearing_error_median_rad": float(np.median(err)) if err.size else 0.0,
        "recognition_ms_median": float(np.median(frame_ms)) if frame_ms else 0.0,
        "recognition_s_total": float(np.sum(frame_ms) / 1e3),
        "recognition_cpu_ms_median": float(np.median(frame_cpu_ms)) if frame_cpu_ms else 0.0,
        "recognition_cpu_s_total": float(np.sum(frame_cpu_ms) / 1e3),
    }
    return BearingStream(
        np.asarray(t_out, float), np.asarray(id_out, np.int64), np.asarray(b_out, float), stats
    )


def geometric_bearings(
    sim: Any,
    *,
    camera_rate_hz: float = 5.0,
    sigma_rad: float = 0.003,
    seed: int = 0,
    max_time_s: float | None = None,
    fov_deg: float = 56.0,
    max_range_m: float = 8.0,
    max_incidence_deg: float = 70.0,
) -> BearingStream:
    """True bearings of the posters in view plus Gaussian noise (no rendering): a fast stand-in for pixels.

    A poster is seen when its centre is within ``fov_deg / 2`` of the optical axis, within
    ``max_range_m``, faces the camera at less than ``max_incidence_deg`` and no wall or furniture edge
    crosses the line of sight.
    """
    from visnav.geometry import segment_intersection

    rng = np.random.default_rng(seed)
    world = sim.world
    times = _frame_times(sim.ground_truth, camera_rate_hz, max_time_s)
    poses = sim.ground_truth.interpolate(times).poses
    centres = world.object_centres_xy()
    ids = world.object_ids()
    normals = np.array([o.normal_xy for o in world.visual_objects])
    # what blocks the view of a poster hung ~1 m high from a camera 0.8 m high: walls and tall furniture
    tall = [f.edges() for f in world.furniture if f.height_m >= 0.75]
    obstacles = np.vstack([world.walls, *tall])
    half_fov = np.deg2rad(fov_deg) / 2
    t_out, id_out, b_out = [], [], []
    for t, pose in zip(times, poses, strict=True):
        d = centres - pose[:2]
        rng_m = np.hypot(d[:, 0], d[:, 1])
        bearing = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2])
        facing = -(d * normals).sum(axis=1) / np.maximum(rng_m, 1e-9) > np.cos(np.deg2rad(max_incidence_deg))
        for i in np.flatnonzero((np.abs(bearing) < half_fov) & (rng_m < max_range_m) & facing):
            # shorten the sight line a little so the poster's own wall does not occlude it
            end = pose[:2] + d[i] * (1 - 0.05 / rng_m[i])
            sight = np.concatenate([pose[:2], end])
            if any(segment_intersection(sight, seg) is not None for seg in obstacles):
                continue
            t_out.append(t)
            id_out.append(int(ids[i]))
            b_out.append(float(wrap_angle(bearing[i] + sigma_rad * rng.standard_normal())))
    stats = {
        "n_frames": len(times),
        "camera_rate_hz": camera_rate_hz,
        "n_detections": len(t_out),
        "bearing_sigma_rad": sigma_rad,
        "source": "geometry",
    }
    return BearingStream(
        np.asarray(t_out, float), np.asarray(id_out, np.int64), np.asarray(b_out, float), stats
    )


def _frame_times(truth: Trajectory, rate_hz: float, max_time_s: float | None) -> FloatArray:
    if not rate_hz > 0:
        raise ConfigError(f"camera_rate_hz ({rate_hz!r}) must be > 0")
    t_end = truth.t_s[-1] if max_time_s is None else min(truth.t_s[-1], truth.t_s[0] + max_time_s)
    return np.arange(truth.t_s[0], t_end, 1.0 / rate_hz)


# ------------------------------------------------------------------------------------------- SLAM runs
def make_slam(source_defaults: dict[str, Any], init_mode: str, **overrides: Any) -> BearingOnlySlam:
    """The SLAM configured for a source (``LIVING_ROOM_DEFAULTS`` / ``MRCLAM_DEFAULTS``) and a mode."""
    init_opts = dict(source_defaults["init"].get(init_mode, {}))
    init_opts.update(overrides.pop("init_options", {}) or {})
    sigma = overrides.pop("bearing_sigma_rad", source_defaults["bearing_sigma_rad"])
    motion = overrides.pop("motion", source_defaults["motion"])
    calibration = overrides.pop("calibration", source_defaults.get("calibration"))
    if calibration is True:
        calibration = LIVING_ROOM_DEFAULTS["calibration"]
    if calibration and isinstance(motion, RateOdometryModel):
        motion = CalibratedOdometryModel(odometry=motion, **calibration)
    overrides.setdefault("iterations", source_defaults.get("iterations", 1))
    return BearingOnlySlam(
        bearing_sigma_rad=sigma,
        init_mode=make_initializer(init_mode, **init_opts),
        motion=motion,
        **overrides,
    )


def _run_from_known_start(
    slam: BearingOnlySlam,
    odo: OdometryLog,
    t_s: FloatArray,
    ids: Any,
    bearings: FloatArray,
    start: FloatArray,
    seed: int,
) -> SlamResult:
    """Run from a start pose known to 1 mm / 1 mrad: the start defines the map frame."""
    return slam.run(
        odo, t_s, ids, bearings, start_pose=start, start_cov=np.diag([1e-6, 1e-6, 1e-6]),
        rng=np.random.default_rng(seed),
    )


def slam_on_living_room(
    *,
    seed: int = 0,
    laps: int = 3,
    init_mode: str = "inverse-depth",
    bearings: str = "pixels",
    camera_rate_hz: float = 5.0,
    max_time_s: float | None = None,
    on_stage: StageCallback = ignore_stage,
    slam_options: dict[str, Any] | None = None,
) -> tuple[Any, BearingStream, SlamRun]:
    """Simulate, observe and run the SLAM on the living room; returns ``(sim, bearings, run)`` (no files)."""
    from visnav.sim import run_living_room

    on_stage("simulating the living room")
    sim = run_living_room(seed=seed, laps=laps)
    on_stage(f"camera bearings ({bearings})")
    if bearings == "pixels":
        stream = pixel_bearings(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s)
    elif bearings == "geometry":
        stream = geometric_bearings(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s)
    else:
        raise ConfigError(f"bearings ({bearings!r}) must be 'pixels' or 'geometry'")
    on_stage(f"bearing-only SLAM ({init_mode})")
    odo = sim.odometry
    if max_time_s is not None:
        keep = odo.t_s <= odo.t_s[0] + max_time_s
        odo = OdometryLog(odo.t_s[keep], odo.v_mps[keep], odo.omega_radps[keep])
    options = dict(slam_options or {})
    if bearings == "pixels":
        options.setdefault("bearing_sigma_rad", LIVING_ROOM_DEFAULTS["pixel_bearing_sigma_rad"])
    slam = make_slam(LIVING_ROOM_DEFAULTS, init_mode, **options)
    start = sim.ground_truth.poses[0]  # the known start pose defines the map frame
    result = _run_from_known_start(slam, odo, stream.t_s, stream.object_id, stream.bearing_rad, start, seed)
    truth = sim.ground_truth.interpolate(result.trajectory.t_s)
    odom_traj = integrate_odometry(odo, start)
    lm_true = {int(o.object_id): o.centre_xy for o in sim.world.visual_objects}
    metrics = evaluate_slam(result, truth, odom_traj, lm_true)
    duration = float(truth.duration_s)
    processing = result.wall_time_s + float(stream.stats.get("recognition_s_total", 0.0))
    metrics["realtime_factor"] = duration / processing if processing > 0 else 0.0
    metrics["realtime_factor_slam_only"] = duration / result.wall_time_s if result.wall_time_s > 0 else 0.0
    cpu = result.wall_time_s + float(stream.stats.get("recognition_cpu_s_total", 0.0))
    # the same ratio with the recognition's process CPU time (the SLAM part stays wall time)
    metrics["realtime_factor_cpu"] = duration / cpu if cpu > 0 else 0.0
    metrics["recognition"] = stream.stats
    metrics["scenario"] = {
        "world": "living-room",
        "seed": seed,
        "laps": laps,
        "laps_completed": sim.laps_completed,
        "bearings": bearings,
        "camera_rate_hz": camera_rate_hz,
    }
    run = SlamRun(result, truth, odom_traj, lm_true, metrics, {})
    return sim, stream, run


def evaluate_slam(
    result: SlamResult, truth: Trajectory, odometry_traj: Trajectory, landmarks_true: dict[int, FloatArray]
) -> dict[str, Any]:
    """The metrics of ``metrics.json`` (see the module docstring of :mod:`visnav.pipelines.slam`)."""
    est = result.trajectory
    m = trajectory_metrics(truth, est)
    odo = trajectory_metrics(
        truth.interpolate(odometry_traj.t_s) if len(odometry_traj) != len(truth) else truth, odometry_traj
    )
    err = est.poses - truth.poses
    err[:, 2] = wrap_angle(err[:, 2])
    nees_t = nees(err, result.pose_covs + 1e-12 * np.eye(3))
    ids, means, _ = result.landmark_arrays()
    known = [i for i, lid in enumerate(ids) if int(lid) in landmarks_true]
    registered = [i for i in known if result.landmarks[int(ids[i])].registered]
    # landmarks with >= 10 accepted updates, apart from barely-seen ones (whether registered or not)
    mapped = [i for i in known if result.landmarks[int(ids[i])].n_updates >= 10]

    def rmse(rows: list[int]) -> float:
        if not rows:
            return 0.0
        diff = means[rows] - np.array([landmarks_true[int(ids[i])] for i in rows])
        return float(np.sqrt(np.mean(np.sum(diff**2, axis=1))))

    stats = result.stats.as_dict()
    return {
        "init_mode": result.init_mode,
        **calibration_metrics(result),
        "ate_rmse_m": m["ate_rmse_m"],
        "ate_rmse_aligned_m": m["ate_rmse_aligned_m"],
        "ate_max_m": m["ate_max_m"],
        "ate_rmse_odometry_m": odo["ate_rmse_m"],
        "ate_rmse_aligned_odometry_m": odo["ate_rmse_aligned_m"],
        "final_heading_error_deg": abs(m["final_heading_error_deg"]),
        "final_heading_error_odometry_deg": abs(odo["final_heading_error_deg"]),
        "final_position_error_m": m["final_position_error_m"],
        # the map: registered landmarks (every filter landmark in the delayed modes; in the inverse-depth
        # mode those whose position std fell under register_std_m), and how many
        "landmark_rmse_m": rmse(registered),
        "n_landmarks": sum(lm.registered for lm in result.landmarks.values()),
        # every landmark of the filter, candidates included
        "landmark_rmse_all_m": rmse(known),
        "n_landmarks_in_filter": int(len(ids)),
        "n_landmarks_unregistered": sum(not lm.registered for lm in result.landmarks.values()),
        "landmark_rmse_mapped_m": rmse(mapped),
        "n_landmarks_mapped": len(mapped),
        "n_landmarks_pending": len(result.pending),
        "n_landmarks_true": len(landmarks_true),
        "nees_mean": float(np.mean(nees_t)),
        "nees_median": float(np.median(nees_t)),
        "rejected_observations": stats["rejected_observations"],
        "update_us_median": stats["update_us_median"],
        "slam_wall_time_s": result.wall_time_s,
        "duration_s": float(truth.duration_s),
        "path_length_m": truth.path_length_m(),
        "observations": stats,
    }


def calibration_metrics(result: SlamResult) -> dict[str, Any]:
    """``odometry_calibration`` (bool) and the final estimated scale factors (robot states after the pose)."""
    extra = result.robot_extra
    out: dict[str, Any] = {"odometry_calibration": bool(extra.size)}
    if extra.size:
        names = ["odometry_speed_scale", "odometry_turn_scale"][-extra.shape[1] :]
        out.update({name: float(v) for name, v in zip(names, extra[-1], strict=True)})
    return out


# ------------------------------------------------------------------------------------------- outputs
def write_slam_folder(
    folder: Path,
    run: SlamRun,
    report: Report,
    *,
    title: str,
    walls: FloatArray | None = None,
    grid: Any = None,
    metrics_extra: dict[str, Any] | None = None,
    write_metrics: bool = True,
    image_prefix: str = "",
) -> dict[str, Path]:
    """Trajectories (TUM), landmarks (JSON), figure, errors plot, grid, metrics.json; a report section."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    res = run.result
    files = {
        "trajectory_est": write_tum(folder / "trajectory_est.tum", res.trajectory),
        "trajectory_gt": write_tum(folder / "trajectory_gt.tum", run.truth),
        "trajectory_odom": write_tum(folder / "trajectory_odom.tum", run.odometry_trajectory),
    }
    landmarks = [
        {
            "id": lid,
            "mean_xy_m": lm.mean_xy,
            "cov_m2": lm.cov,
            "registered_t_s": lm.registered_t_s,
            "n_updates": lm.n_updates,
            "parametrisation": lm.parametrisation,
            "registered": lm.registered,
            "true_xy_m": run.landmarks_true.get(lid),
        }
        for lid, lm in sorted(res.landmarks.items())
    ]
    pending = [{"id": lid, "mean_xy_m": m, "cov_m2": c} for lid, (m, c) in sorted(res.pending.items())]
    files["landmarks"] = save_json(
        folder / "landmarks.json", {"init_mode": res.init_mode, "landmarks": landmarks, "pending": pending}
    )
    if grid is not None:
        saved = grid.save(folder, "grid")
        files["grid_png"], files["grid_npy"] = saved["png"], saved["npy"]
    files["slam_png"] = plot_slam(folder / "slam.png", run, title=title, walls=walls, grid=grid)
    e_est = ate(run.truth, res.trajectory, align=False)
    odo_truth = (
        run.truth.interpolate(run.odometry_trajectory.t_s)
        if len(run.odometry_trajectory) != len(run.truth)
        else run.truth
    )
    e_odo = ate(odo_truth, run.odometry_trajectory, align=False)
    t0 = run.truth.t_s[0]
    files["errors_png"] = plot_errors_over_time(
        folder / "errors.png",
        None,
        {"SLAM": (e_est.t_s - t0, e_est.errors_m), "odometry": (e_odo.t_s - t0, e_odo.errors_m)},
        title="Position error",
        ylabel="error [m]",
    )
    metrics = dict(run.metrics)
    if metrics_extra:
        metrics.update(metrics_extra)
    if write_metrics:
        files["metrics"] = save_json(folder / "metrics.json", metrics)
    run.files.update(files)
    report.add_section(title, _summary_text(metrics))
    report.add_metrics({k: v for k, v in metrics.items() if not isinstance(v, dict)})
    for key in ("recognition", "observations"):
        if isinstance(metrics.get(key), dict):
            report.add_metrics(metrics[key], caption=key)
    prefix = image_prefix  # path of ``folder`` relative to the report's folder, "" when the same
    report.add_image(
        prefix + files["slam_png"].name,
        "Estimated path (solid), odometry path (dashed), landmarks with 95% ellipses (cf. Fig. 8)",
    )
    report.add_image(prefix + files["errors_png"].name, "Position error against ground truth")
    return files


def _summary_text(m: dict[str, Any]) -> str:
    return (
        f"init mode {m['init_mode']}: ATE {m['ate_rmse_m']:.3f} m (aligned {m['ate_rmse_aligned_m']:.3f} m), "
        f"odometry alone {m['ate_rmse_odometry_m']:.3f} m; final heading error "
        f"{m['final_heading_error_deg']:.2f} deg; {m['n_landmarks']} registered landmarks, "
        f"RMSE {m['landmark_rmse_m']:.3f} m (all {m.get('n_landmarks_in_filter', m['n_landmarks'])} in the "
        f"filter: {m.get('landmark_rmse_all_m', m['landmark_rmse_m']):.3f} m); "
        f"mean robot-pose NEES {m['nees_mean']:.2f} (3 dof); "
        f"{m['rejected_observations']} observations rejected."
    )


def plot_slam(
    path: Path, run: SlamRun, *, title: str = "", walls: FloatArray | None = None, grid: Any = None
) -> Path:
    """The paper's Fig. 8: estimated path (solid), odometry path (dashed), landmarks with ellipses, grid."""
    fig = Figure(figsize=(7.5, 7.5))
    ax = fig.add_subplot()
    if grid is not None and grid.log_odds.size:
        ax.imshow(grid.to_image(), extent=grid.extent_m, cmap="gray", vmin=0, vmax=255, alpha=0.8, zorder=0)
    if walls is not None and len(walls):
        ax.add_collection(
            LineCollection(list(np.asarray(walls).reshape(-1, 2, 2)), colors="0.3", linewidths=1.0)
        )
    gt, est, odo = run.truth, run.result.trajectory, run.odometry_trajectory
    ax.plot(gt.xy[:, 0], gt.xy[:, 1], color="0.55", linewidth=1.0, label="ground truth")
    ax.plot(odo.xy[:, 0], odo.xy[:, 1], "--", color="tab:orange", linewidth=1.0, label="odometry")
    ax.plot(est.xy[:, 0], est.xy[:, 1], "-", color="tab:blue", linewidth=1.3, label="SLAM estimate")
    lt = np.array(list(run.landmarks_true.values())).reshape(-1, 2)
    if lt.size:
        ax.scatter(lt[:, 0], lt[:, 1], marker="*", s=70, c="k", label="landmarks (true)", zorder=4)
    all_ids, all_means, _ = run.result.landmark_arrays()
    ids, means, covs = run.result.landmark_arrays(registered_only=True)
    candidates = all_means[~np.isin(all_ids, ids)]
    if len(candidates):
        ax.scatter(
            candidates[:, 0],
            candidates[:, 1],
            marker="x",
            s=22,
            c="tab:gray",
            label="candidates (position not yet registered)",
            zorder=5,
        )
    if len(means):
        ax.scatter(
            means[:, 0],
            means[:, 1],
            marker="o",
            s=22,
            facecolors="none",
            edgecolors="tab:blue",
            label="landmarks (estimated)",
            zorder=5,
        )
        ell = covariance_ellipses(means, 0.5 * (covs + np.swapaxes(covs, 1, 2)), probability=0.95)
        ax.add_collection(LineCollection(list(ell), colors="tab:blue", linewidths=0.8, label="95% ellipses"))
    pts = np.vstack([gt.xy, est.xy, odo.xy, lt, means.reshape(-1, 2)])  # candidates may lie far out
    lo, hi = pts.min(axis=0) - 1.0, pts.max(axis=0) + 1.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    ax.legend(loc="best", fontsize="small")
    return save_figure(path, fig)


# ------------------------------------------------------------------------------------------- jobs
def run_living_room_slam(
    folder: Path,
    report: Report,
    *,
    seed: int = 0,
    laps: int = 3,
    init_mode: str = "inverse-depth",
    bearings: str = "pixels",
    camera_rate_hz: float = 5.0,
    max_time_s: float | None = None,
    with_grid: bool = True,
    on_stage: StageCallback = ignore_stage,
    write_metrics: bool = True,
    image_prefix: str = "",
    calibration: bool | None = None,
) -> dict[str, Any]:
    """Living-room SLAM (module docstring) into ``folder``, a section in ``report``; returns the metrics.

    ``calibration``: online turn-rate calibration on/off; ``None`` keeps the source default (on).
    """
    sim, _, run = slam_on_living_room(
        seed=seed,
        laps=laps,
        init_mode=init_mode,
        bearings=bearings,
        camera_rate_hz=camera_rate_hz,
        max_time_s=max_time_s,
        on_stage=on_stage,
        slam_options=None if calibration is None else {"calibration": calibration},
    )
    grid = None
    if with_grid:
        on_stage("occupancy grid along the estimate")
        grid = _grid_along(sim.scans, run.result.trajectory)
        if grid is not None:
            run.metrics["grid"] = grid.stats()
    on_stage("writing the run folder")
    title = f"Bearing-only SLAM in the living room ({laps} laps, {bearings}, init {init_mode})"
    write_slam_folder(
        folder,
        run,
        report,
        title=title,
        walls=sim.world.obstacle_segments(),
        grid=grid,
        write_metrics=write_metrics,
        image_prefix=image_prefix,
    )
    return run.metrics


def _grid_along(scans: Any, trajectory: Trajectory) -> Any:
    try:
        from visnav.maps.occupancy import OccupancyGrid
    except ImportError:  # the grid module is optional for the SLAM itself
        return None
    return OccupancyGrid(resolution_m=0.1, max_range_m=3.0).integrate_scans(
        scans, trajectory, every_n_scans=2
    )


def slam_on_mrclam(
    sequence_dir: Path,
    robot: int,
    *,
    init_mode: str = "inverse-depth",
    seed: int = 0,
    max_time_s: float | None = None,
    slam_options: dict[str, Any] | None = None,
    on_stage: StageCallback = ignore_stage,
) -> SlamRun:
    """Bearing-only SLAM on one MRCLAM robot (no files). Needs the robot's ground truth for the start pose
    and the evaluation; without it (Dataset 1 as stored here) only the map is evaluated."""
    from visnav.datasets import load_mrclam

    on_stage(f"loading MRCLAM robot {robot}")
    seq = load_mrclam(sequence_dir, robot)
    odo = seq.odometry
    meas = seq.landmark_measurements
    opts = dict(slam_options or {})
    delay = float(opts.pop("command_delay_s", MRCLAM_DEFAULTS["command_delay_s"]))
    if delay:  # commanded velocities take effect ~delay later
        odo = delayed_odometry(odo, delay)
    v_scale, w_scale = opts.pop("odometry_scale", MRCLAM_DEFAULTS["odometry_scale"])
    if (v_scale, w_scale) != (1.0, 1.0):
        odo = OdometryLog(odo.t_s, v_scale * odo.v_mps, w_scale * odo.omega_radps)
    if max_time_s is not None:
        keep = odo.t_s <= odo.t_s[0] + max_time_s
        odo = OdometryLog(odo.t_s[keep], odo.v_mps[keep], odo.omega_radps[keep])
        meas = meas.select(meas.t_s <= odo.t_s[-1])
    if seq.ground_truth is not None:
        start = seq.ground_truth.interpolate([odo.t_s[0]]).poses[0]
    else:
        start = np.zeros(3)
    on_stage(f"bearing-only SLAM ({init_mode})")
    slam = make_slam(MRCLAM_DEFAULTS, init_mode, **opts)
    result = _run_from_known_start(slam, odo, meas.t_s, meas.subject, meas.bearing_rad, start, seed)
    odom_traj = integrate_odometry(odo, start)
    lm_true = {int(k): np.array(v) for k, v in seq.landmarks.items()}
    if seq.ground_truth is not None:
        truth = seq.ground_truth.interpolate(result.trajectory.t_s)
        metrics = evaluate_slam(result, truth, odom_traj, lm_true)
    else:
        truth = result.trajectory
        metrics = map_only_metrics(result, lm_true)
    metrics["realtime_factor"] = float(result.trajectory.duration_s / max(result.wall_time_s, 1e-9))
    metrics["sequence"] = {
        "folder": str(sequence_dir),
        "robot": robot,
        "has_ground_truth": seq.ground_truth is not None,
        "n_bearings": len(meas),
        "duration_s": float(result.trajectory.duration_s),
    }
    return SlamRun(result, truth, odom_traj, lm_true, metrics, {})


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


def map_only_metrics(result: SlamResult, landmarks_true: dict[int, FloatArray]) -> dict[str, Any]:
    """Without robot ground truth: the landmark map against the surveyed landmarks after an SE(2) fit
    (the start pose is unknown, so the map frame is arbitrary)."""
    from visnav.eval import align_se2

    ids, means, _ = result.landmark_arrays()
    known = [i for i, lid in enumerate(ids) if int(lid) in landmarks_true]
    rmse = 0.0
    if len(known) >= 2:
        true = np.array([landmarks_true[int(ids[i])] for i in known])
        T = align_se2(means[known], true)
        c, s = np.cos(T[2]), np.sin(T[2])
        moved = means[known] @ np.array([[c, s], [-s, c]]) + T[:2]
        rmse = float(np.sqrt(np.mean(np.sum((moved - true) ** 2, axis=1))))
    stats = result.stats.as_dict()
    return {
        "init_mode": result.init_mode,
        **calibration_metrics(result),
        "landmark_rmse_aligned_m": rmse,
        "n_landmarks": int(len(ids)),
        "rejected_observations": stats["rejected_observations"],
        "update_us_median": stats["update_us_median"],
        "nis_mean": stats["nis_mean"],
        "observations": stats,
    }


def run_mrclam_slam(
    folder: Path,
    report: Report,
    sequence_dir: Path,
    robot: int,
    *,
    init_mode: str = "inverse-depth",
    seed: int = 0,
    max_time_s: float | None = None,
    on_stage: StageCallback = ignore_stage,
    calibration: bool | None = None,
) -> dict[str, Any]:
    """MRCLAM bearing-only SLAM into ``folder``; adds a section to ``report``; returns the metrics.

    ``calibration``: online turn-rate calibration on/off; ``None`` keeps the source default (off).
    """
    run = slam_on_mrclam(
        sequence_dir,
        robot,
        init_mode=init_mode,
        seed=seed,
        max_time_s=max_time_s,
        on_stage=on_stage,
        slam_options=None if calibration is None else {"calibration": calibration},
    )
    on_stage("writing the run folder")
    title = f"Bearing-only SLAM on MRCLAM {Path(sequence_dir).name}, robot {robot} (init {init_mode})"
    if run.metrics["sequence"]["has_ground_truth"]:
        write_slam_folder(folder, run, report, title=title)
    else:
        folder.mkdir(parents=True, exist_ok=True)
        write_tum(folder / "trajectory_est.tum", run.result.trajectory)
        save_json(folder / "metrics.json", run.metrics)
        report.add_section(title, "No robot ground truth in this folder: only the map is evaluated.")
        report.add_metrics({k: v for k, v in run.metrics.items() if not isinstance(v, dict)})
    return run.metrics


# ------------------------------------------------------------------------------------------- demo
def demo_section(
    folder: Path, report: Report, *, seed: int = 0, on_stage: StageCallback = ignore_stage
) -> dict:
    """`visnav demo`'s SLAM section: 3 laps of the living room from pixels, camera at 2 Hz (to stay near a
    minute on two cores; `visnav slam --world living-room` runs the 5 Hz camera)."""
    folder = Path(folder)
    return run_living_room_slam(
        folder,
        report,
        seed=seed,
        laps=3,
        init_mode="inverse-depth",
        bearings="pixels",
        camera_rate_hz=2.0,
        on_stage=on_stage,
        image_prefix=folder.name + "/",
    )


# ------------------------------------------------------------------------------------------- Monte Carlo
def consistency_task(task: dict[str, Any]) -> dict[str, Any]:
    """One Monte Carlo run for :func:`visnav.pipelines.runner.run_many`: ``{"seed", "init_mode", "laps",
    "bearings", "calibration"}`` -> the robot-pose NEES per odometry step and the headline metrics
    (module-level, so picklable). ``calibration`` (bool, optional) overrides the source default."""
    calibration = task.get("calibration")
    _, _, run = slam_on_living_room(
        seed=int(task["seed"]),
        laps=int(task.get("laps", 3)),
        init_mode=str(task["init_mode"]),
        bearings=str(task.get("bearings", "geometry")),
        camera_rate_hz=float(task.get("camera_rate_hz", 5.0)),
        slam_options=None if calibration is None else {"calibration": bool(calibration)},
    )
    res, truth = run.result, run.truth
    err = res.trajectory.poses - truth.poses
    err[:, 2] = wrap_angle(err[:, 2])
    keys = (
        "ate_rmse_m",
        "ate_rmse_aligned_m",
        "final_heading_error_deg",
        "landmark_rmse_m",
        "n_landmarks",
        "landmark_rmse_all_m",
        "n_landmarks_in_filter",
        "rejected_observations",
    )
    return {
        "seed": task["seed"],
        "init_mode": task["init_mode"],
        "nees": nees(err, res.pose_covs + 1e-12 * np.eye(3)),
        **{k: run.metrics[k] for k in keys},
    }
