"""Bearing-only SLAM jobs: the living room from camera pixels, UTIAS MRCLAM from recorded bearings, ROS bags.

Each wires a sensor source (:class:`visnav.sensors.SensorSource`: :class:`visnav.sim.source.SimulatorSource`,
:class:`visnav.datasets.sources.MrclamSource`, :class:`visnav.datasets.bags.BagSource`) to
:class:`visnav.slam.BearingOnlySlam` (:func:`slam_on_stream`: the source's odometry, its known start pose,
bearings from :func:`recognise_frames` of its camera frames or from its own detector) and then hands the
estimate and the source's ground truth to evaluation:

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
* **A ROS bag** (:func:`run_bag_slam`): the bag's camera frames (undistorted with its CameraInfo) are
  recognised with the user's object folder, with the bag's odometry twist; the start pose is the truth
  topic's first pose when the bag has one (evaluation then as for the living room), else the
  odometry's own. A bag recorded by ``visnav sim record`` repeats the direct living-room run exactly.
  ``estimator="smoother"`` runs :mod:`visnav.pipelines.slam_smoother` on the same stream instead.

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

from visnav.datasets.sources import delayed_odometry
from visnav.errors import ConfigError
from visnav.estimation import integrate_odometry, nees
from visnav.eval import Report, covariance_ellipses, plot_errors_over_time, save_figure, trajectory_metrics
from visnav.eval.metrics import ate
from visnav.eval.tum import write_tum
from visnav.geometry import wrap_angle
from visnav.io import save_json
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.sensors import OdometryLog, RangeBearingLog, SensorSource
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
    "database_from_photos",
    "log_slam_run",
    "recognise_frames",
    "run_bag_slam",
    "slam_on_bag",
    "run_mrclam_slam",
    "slam_on_living_room",
    "slam_on_mrclam",
    "slam_on_stream",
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
def database_from_photos(photos: Any) -> Any:
    """The recogniser's database from frontal photos (``ObjectImage``-like: ``object_id``, ``image``,
    ``centre_px``), the paper's Fig. 5b."""
    from visnav.vision.recognition import ObjectDatabase

    database = ObjectDatabase()
    for obj in photos:
        database.add(obj.object_id, obj.image, obj.centre_px)
    return database


def recognise_frames(
    source: SensorSource,
    database: Any,
    *,
    seed: int = 0,
    camera_yaw_rad: float = 0.0,
    on_frame: Any = None,
    log: Any = None,
) -> BearingStream:
    """Recognise the database's objects in every frame of ``source`` (streamed) and return their bearings.

    The frames are undistorted with the source's CameraInfo first (:class:`visnav.vision.undistort.
    Undistorter`); bearings are in the robot frame (the camera's bearing plus ``camera_yaw_rad``, its
    mounting). When a frame carries the simulator's visibility as ``truth``, recognition is evaluated
    against it (recall over the well-visible posters, false detections = objects reported that are not in
    view, bearing error of the true detections); otherwise only counts and times are reported.
    ``log``: a :class:`visnav.eval.mcap_log.RunLog` that receives each frame with its detections'
    outlines.
    """
    from visnav.vision.recognition import ObjectRecognizer
    from visnav.vision.undistort import Undistorter

    info = source.camera()
    if info is None:
        raise ConfigError(f"{source.name}: no camera calibration (CameraInfo) for the frames")
    undistort = Undistorter(info)
    recognizer = ObjectRecognizer(database, undistort.camera, random_state=seed)
    t_out, id_out, b_out = [], [], []
    n_frames = n_visible = n_found = n_false = n_truth = 0
    errors: list[float] = []
    frame_ms: list[float] = []
    frame_cpu_ms: list[float] = []  # CPU time of this process (all its threads): robust to a shared machine
    for frame in source.frames():
        n_frames += 1
        image = undistort(frame.image)
        t0, c0 = time.perf_counter(), time.process_time()
        detections = recognizer.detect(image)  # robot side: pixels only
        frame_ms.append(1e3 * (time.perf_counter() - t0))
        frame_cpu_ms.append(1e3 * (time.process_time() - c0))
        for d in detections:
            t_out.append(frame.t_s)
            id_out.append(d.object_id)
            bearing = d.bearing_rad
            b_out.append(float(wrap_angle(bearing + camera_yaw_rad)) if camera_yaw_rad else bearing)
        if log:
            log.image("/camera/image", frame.t_s, image, outlines=[_outline(database, d) for d in detections],
                      labels=[str(d.object_id) for d in detections])
        if frame.truth is not None:  # evaluation only: the simulator's visibility of the posters
            from visnav.sim.camera import select_visible  # only here: a recording's robot side needs no sim

            n_truth += 1
            visibility: Any = frame.truth
            well_visible = select_visible(visibility, undistort.camera, 0.8, 20.0)
            visible = {v.object_id: v.bearing_rad for v in well_visible}
            in_view = {v.object_id: v.bearing_rad for v in visibility if v.facing and v.visible_fraction > 0}
            n_visible += len(visible)
            found = {d.object_id: d.bearing_rad for d in detections}
            n_found += sum(1 for oid in visible if oid in found)
            n_false += sum(1 for oid in found if oid not in in_view)
            errors += [float(wrap_angle(found[o] - in_view[o])) for o in found if o in in_view]
        if on_frame is not None:
            on_frame(n_frames - 1)
    stats: dict[str, Any] = {"n_frames": n_frames, "n_detections": len(t_out)}
    if n_truth:
        err = np.abs(np.asarray(errors))
        stats.update({
            "recall": n_found / n_visible if n_visible else 0.0,
            "false_detections": n_false,
            "false_detection_rate": n_false / max(len(t_out), 1),
            "bearing_error_median_rad": float(np.median(err)) if err.size else 0.0,
        })
    stats.update({
        "recognition_ms_median": float(np.median(frame_ms)) if frame_ms else 0.0,
        "recognition_s_total": float(np.sum(frame_ms) / 1e3),
        "recognition_cpu_ms_median": float(np.median(frame_cpu_ms)) if frame_cpu_ms else 0.0,
        "recognition_cpu_s_total": float(np.sum(frame_cpu_ms) / 1e3),
    })
    return BearingStream(
        np.asarray(t_out, float), np.asarray(id_out, np.int64), np.asarray(b_out, float), stats
    )


def _outline(database: Any, detection: Any) -> FloatArray:
    """The detected object's photo outline mapped into the frame by the detection's affine, (4, 2) px."""
    index = int(np.flatnonzero(database.object_ids_ == detection.object_id)[0])
    h, w = database.images_[index].shape[:2]
    corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])
    return corners @ detection.affine[:, :2].T + detection.affine[:, 2]


def pixel_bearings(
    sim: Any,
    *,
    camera_rate_hz: float = 5.0,
    seed: int = 0,
    max_time_s: float | None = None,
    on_frame: Any = None,
    log: Any = None,
) -> BearingStream:
    """Render frames along the true trajectory (sim side) and recognise the posters (robot side).

    The recogniser's database is built from frontal images of the posters (the paper's Fig. 5b); see
    :func:`recognise_frames` for the evaluation against the renderer's visibility.
    """
    from visnav.sim.source import SimulatorSource

    source = SimulatorSource(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s)
    stream = recognise_frames(
        source, database_from_photos(source.object_photos()), seed=seed,
        on_frame=None if on_frame is None else (lambda k: on_frame(k, len(source.times_s))),
        log=log,
    )
    stats = {"n_frames": stream.stats["n_frames"], "camera_rate_hz": camera_rate_hz, **stream.stats}
    return BearingStream(stream.t_s, stream.object_id, stream.bearing_rad, stats)


def geometric_bearings(
    sim: Any,
    *,
    camera_rate_hz: float = 5.0,
    sigma_rad: float = 0.003,
    seed: int = 0,
    max_time_s: float | None = None,
    **visibility: float,
) -> BearingStream:
    """True bearings of the posters in view plus Gaussian noise (no rendering): a fast stand-in for pixels
    (:func:`visnav.sim.source.geometric_bearings`)."""
    from visnav.sim.source import frame_times
    from visnav.sim.source import geometric_bearings as true_plus_noise

    log = true_plus_noise(
        sim, camera_rate_hz=camera_rate_hz, sigma_rad=sigma_rad, seed=seed, max_time_s=max_time_s,
        **visibility,
    )
    return _stream_of(log, {
        "n_frames": len(frame_times(sim.ground_truth, camera_rate_hz, max_time_s)),
        "camera_rate_hz": camera_rate_hz, "bearing_sigma_rad": sigma_rad, "source": "geometry",
    })


def _stream_of(log: RangeBearingLog, stats: dict[str, Any]) -> BearingStream:
    return BearingStream(log.t_s, log.subject, log.bearing_rad, {**stats, "n_detections": len(log)})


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


def slam_on_stream(
    source: SensorSource,
    stream: BearingStream,
    *,
    source_defaults: dict[str, Any],
    init_mode: str = "inverse-depth",
    seed: int = 0,
    slam_options: dict[str, Any] | None = None,
    with_recognition: bool = True,
) -> SlamRun:
    """Bearing-only SLAM on any source's odometry and a bearing stream, from its known start pose; the
    source's ground truth (if any) enters only the evaluation afterwards (no files).

    ``with_recognition``: the real-time factors include the recognition time of ``stream.stats``
    (``realtime_factor``, ``realtime_factor_slam_only``, ``realtime_factor_cpu``); otherwise only
    ``realtime_factor`` of the filter. Without landmark truth the landmark errors are left out; without
    ground truth only the map is evaluated (:func:`map_only_metrics`).
    """
    odo = source.odometry()
    slam = make_slam(source_defaults, init_mode, **dict(slam_options or {}))
    start = source.start_pose()  # the known start pose defines the map frame
    result = _run_from_known_start(slam, odo, stream.t_s, stream.object_id, stream.bearing_rad, start, seed)
    odom_traj = integrate_odometry(odo, start)
    lm_true = source.landmarks_true() or {}
    truth_full = source.ground_truth()
    if truth_full is not None:
        result, odom_traj = _within(result, odom_traj, truth_full)
        truth = truth_full.interpolate(result.trajectory.t_s)
        metrics = evaluate_slam(result, truth, odom_traj, lm_true)
    else:
        truth = result.trajectory
        metrics = map_only_metrics(result, lm_true)
    if not lm_true:
        metrics = {k: v for k, v in metrics.items() if not k.startswith("landmark_rmse")}
    if with_recognition:
        duration = float(truth.duration_s)
        wall = result.wall_time_s
        processing = wall + float(stream.stats.get("recognition_s_total", 0.0))
        metrics["realtime_factor"] = duration / processing if processing > 0 else 0.0
        metrics["realtime_factor_slam_only"] = duration / wall if wall > 0 else 0.0
        cpu = wall + float(stream.stats.get("recognition_cpu_s_total", 0.0))
        # the same ratio with the recognition's process CPU time (the SLAM part stays wall time)
        metrics["realtime_factor_cpu"] = duration / cpu if cpu > 0 else 0.0
        metrics["recognition"] = stream.stats
    else:
        metrics["realtime_factor"] = float(result.trajectory.duration_s / max(result.wall_time_s, 1e-9))
    return SlamRun(result, truth, odom_traj, lm_true, metrics, {})


def _within(result: SlamResult, odom_traj: Trajectory, truth: Trajectory) -> tuple[SlamResult, Trajectory]:
    """The result and the odometry path cut to the ground truth's time span (unchanged when inside it)."""
    t = result.trajectory.t_s
    if t[0] >= truth.t_s[0] and t[-1] <= truth.t_s[-1]:
        return result, odom_traj
    from dataclasses import replace

    keep = (t >= truth.t_s[0]) & (t <= truth.t_s[-1])
    if keep.sum() < 2:
        raise ConfigError("the ground truth does not overlap the odometry: nothing to evaluate")
    clipped = replace(
        result,
        trajectory=Trajectory(t[keep], result.trajectory.poses[keep]),
        pose_covs=result.pose_covs[keep],
        robot_extra=result.robot_extra[keep],
    )
    return clipped, odom_traj.slice_time(truth.t_s[0], truth.t_s[-1])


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
    log: Any = None,
) -> tuple[Any, BearingStream, SlamRun]:
    """Simulate, observe and run the SLAM on the living room; returns ``(sim, bearings, run)`` (no files).

    ``log``: a :class:`visnav.eval.mcap_log.RunLog` for the camera frames with their detections."""
    from visnav.sim import run_living_room
    from visnav.sim.source import SimulatorSource

    on_stage("simulating the living room")
    sim = run_living_room(seed=seed, laps=laps)
    on_stage(f"camera bearings ({bearings})")
    if bearings == "pixels":
        stream = pixel_bearings(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s, log=log)
    elif bearings == "geometry":
        stream = geometric_bearings(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s)
    else:
        raise ConfigError(f"bearings ({bearings!r}) must be 'pixels' or 'geometry'")
    on_stage(f"bearing-only SLAM ({init_mode})")
    options = dict(slam_options or {})
    if bearings == "pixels":
        options.setdefault("bearing_sigma_rad", LIVING_ROOM_DEFAULTS["pixel_bearing_sigma_rad"])
    source = SimulatorSource(sim, camera_rate_hz=camera_rate_hz, seed=seed, max_time_s=max_time_s)
    run = slam_on_stream(
        source, stream, source_defaults=LIVING_ROOM_DEFAULTS, init_mode=init_mode, seed=seed,
        slam_options=options,
    )
    run.metrics["scenario"] = {
        "world": "living-room",
        "seed": seed,
        "laps": laps,
        "laps_completed": sim.laps_completed,
        "bearings": bearings,
        "camera_rate_hz": camera_rate_hz,
    }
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
    if "landmark_rmse_m" in m:
        lm = (
            f"{m['n_landmarks']} registered landmarks, RMSE {m['landmark_rmse_m']:.3f} m (all "
            f"{m.get('n_landmarks_in_filter', m['n_landmarks'])} in the filter: "
            f"{m.get('landmark_rmse_all_m', m['landmark_rmse_m']):.3f} m)"
        )
    else:  # no landmark ground truth (a recording without it)
        lm = f"{m['n_landmarks']} registered landmarks (no landmark ground truth)"
    return (
        f"init mode {m['init_mode']}: ATE {m['ate_rmse_m']:.3f} m (aligned {m['ate_rmse_aligned_m']:.3f} m), "
        f"odometry alone {m['ate_rmse_odometry_m']:.3f} m; final heading error "
        f"{m['final_heading_error_deg']:.2f} deg; {lm}; "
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
    log: Any = None,
) -> dict[str, Any]:
    """Living-room SLAM (module docstring) into ``folder``, a section in ``report``; returns the metrics.

    ``calibration``: online turn-rate calibration on/off; ``None`` keeps the source default (on).
    ``log``: a :class:`visnav.eval.mcap_log.RunLog` receiving the frames, the estimate, the map and scans.
    """
    sim, _, run = slam_on_living_room(
        log=log,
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
    if log:
        log_slam_run(log, run, grid=grid, scans=sim.scans)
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


def log_slam_run(log: Any, run: SlamRun, *, grid: Any = None, scans: Any = None) -> None:
    """Send a SLAM run to a viewer log (:mod:`visnav.eval.mcap_log`): the estimate at every step
    (``/slam/pose`` and ``map -> base_link``), the final paths of the estimate, the odometry and the
    ground truth, the landmarks with their 95 % ellipses, the grid and the scans (``laser`` frame)."""
    est = run.result.trajectory
    for t, pose in zip(est.t_s, est.poses, strict=True):
        log.pose("/slam/pose", float(t), pose)
    t_end = float(est.t_s[-1])
    log.path("/slam/path", t_end, est.poses)
    log.path("/odometry/path", t_end, run.odometry_trajectory.poses)
    if run.truth is not est:
        log.path("/ground_truth/path", t_end, run.truth.poses)
    ids, means, covs = run.result.landmark_arrays()
    log.landmarks("/slam/landmarks", t_end, ids, means, covs)
    if grid is not None and grid.log_odds.size:
        p = grid.probabilities()
        log.grid("/slam/grid", t_end, np.where(grid.known(), p, np.nan), grid.origin_xy_m, grid.resolution_m)
    if scans is not None:  # the scans of the estimate's span
        inside = np.flatnonzero((scans.t_s >= est.t_s[0]) & (scans.t_s <= t_end))
        if inside.size:
            log.transform(float(scans.t_s[inside[0]]), "base_link", "laser", scans.T_robot_sensor)
        for k in inside:
            log.scan("/scan", float(scans.t_s[k]), scans.angles_rad, scans.ranges_m[k])


def slam_on_bag(
    source: Any,
    database: Any,
    *,
    init_mode: str = "inverse-depth",
    seed: int = 0,
    calibration: bool | None = None,
    on_stage: StageCallback = ignore_stage,
    log: Any = None,
    estimator: str = "ekf",
) -> tuple[BearingStream, SlamRun]:
    """SLAM on a recording with a camera (:class:`visnav.datasets.bags.BagSource`): the frames are
    recognised with ``database`` (the user's objects) and the bearings fed to the SLAM with the bag's
    odometry, with the settings of a camera-and-wheel-encoder robot (``LIVING_ROOM_DEFAULTS``, pixel
    bearing sigma); the bag's truth topic, if any, is used only to evaluate.

    ``estimator``: ``"ekf"`` (with ``init_mode`` and ``calibration``) or ``"smoother"`` (the living-room
    smoother's construction, :func:`visnav.pipelines.slam_smoother.smoother_on_stream`; ``init_mode``
    and ``calibration`` do not apply)."""
    if estimator not in ("ekf", "smoother"):
        raise ConfigError(f"estimator ({estimator!r}) must be 'ekf' or 'smoother'")
    on_stage("recognising the objects in the frames")
    stream = recognise_frames(source, database, seed=seed, camera_yaw_rad=source.camera_yaw_rad(), log=log)
    if estimator == "smoother":
        from visnav.pipelines.slam_smoother import smoother_on_stream

        on_stage("bearing-only smoothing")
        return stream, smoother_on_stream(source, stream, source_defaults=LIVING_ROOM_DEFAULTS)
    on_stage(f"bearing-only SLAM ({init_mode})")
    options: dict[str, Any] = {"bearing_sigma_rad": LIVING_ROOM_DEFAULTS["pixel_bearing_sigma_rad"]}
    if calibration is not None:
        options["calibration"] = calibration
    run = slam_on_stream(
        source, stream, source_defaults=LIVING_ROOM_DEFAULTS, init_mode=init_mode, seed=seed,
        slam_options=options,
    )
    return stream, run


def run_bag_slam(
    folder: Path,
    report: Report,
    source: Any,
    database: Any,
    *,
    init_mode: str = "inverse-depth",
    seed: int = 0,
    calibration: bool | None = None,
    on_stage: StageCallback = ignore_stage,
    log: Any = None,
    names: dict[int, str] | None = None,
    estimator: str = "ekf",
) -> dict[str, Any]:
    """:func:`slam_on_bag` into ``folder`` (the run folder of the living room; without a truth topic the
    estimate, the landmarks and the grid only), a section in ``report``; returns the metrics.
    ``estimator``: ``"ekf"`` or ``"smoother"`` (as :func:`slam_on_bag`)."""
    stream, run = slam_on_bag(
        source, database, init_mode=init_mode, seed=seed, calibration=calibration, on_stage=on_stage, log=log,
        estimator=estimator,
    )
    scans = source.scans()
    grid = None
    if scans is not None:
        on_stage("occupancy grid along the estimate")
        grid = _grid_along(scans, run.result.trajectory)
        if grid is not None:
            run.metrics["grid"] = grid.stats()
    run.metrics["bag"] = {
        "path": str(source.path), "format": source.format, "image_topic": source.image_topic,
        "odom_topic": source.odom_topic, "camera_info_topic": source.camera_info_topic,
        "truth_topic": source.truth_topic, "scan_topic": source.scan_topic, "origin_ns": source.origin_ns,
        "camera_yaw_rad": source.camera_yaw_rad(), "objects": names or {},
    }
    if log:
        log_slam_run(log, run, grid=grid, scans=scans)
    on_stage("writing the run folder")
    title = (
        f"Bearing-only smoothing on {Path(source.path).name}" if estimator == "smoother"
        else f"Bearing-only SLAM on {Path(source.path).name} (init {init_mode})"
    )
    if source.truth_topic is not None:
        write_slam_folder(folder, run, report, title=title, grid=grid)
    else:
        folder.mkdir(parents=True, exist_ok=True)
        write_tum(folder / "trajectory_est.tum", run.result.trajectory)
        write_tum(folder / "trajectory_odom.tum", run.odometry_trajectory)
        ids, means, covs = run.result.landmark_arrays()
        save_json(folder / "landmarks.json", {"init_mode": run.result.init_mode, "landmarks": [
            {"id": int(i), "mean_xy_m": m, "cov_m2": c} for i, m, c in zip(ids, means, covs, strict=True)
        ]})
        if grid is not None:
            grid.save(folder, "grid")
        save_json(folder / "metrics.json", run.metrics)
        report.add_section(title, "No ground-truth topic in this bag: the estimate and the map only.")
        report.add_metrics({k: v for k, v in run.metrics.items() if not isinstance(v, dict)})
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
    from visnav.datasets.sources import MrclamSource

    on_stage(f"loading MRCLAM robot {robot}")
    opts = dict(slam_options or {})
    source = MrclamSource(
        sequence_dir, robot, max_time_s=max_time_s,
        command_delay_s=float(opts.pop("command_delay_s", MRCLAM_DEFAULTS["command_delay_s"])),
        odometry_scale=opts.pop("odometry_scale", MRCLAM_DEFAULTS["odometry_scale"]),
    )
    meas = source.bearings()
    on_stage(f"bearing-only SLAM ({init_mode})")
    stream = BearingStream(meas.t_s, meas.subject, meas.bearing_rad, {"n_detections": len(meas)})
    run = slam_on_stream(
        source, stream, source_defaults=MRCLAM_DEFAULTS, init_mode=init_mode, seed=seed, slam_options=opts,
        with_recognition=False,
    )
    run.metrics["sequence"] = {
        "folder": str(sequence_dir),
        "robot": robot,
        "has_ground_truth": source.ground_truth() is not None,
        "n_bearings": len(meas),
        "duration_s": float(run.result.trajectory.duration_s),
    }
    return run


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
    log: Any = None,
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
    if log:
        log_slam_run(log, run)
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
