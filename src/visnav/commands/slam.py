"""`visnav slam`: bearing-only SLAM in the simulated living room (from pixels) or on UTIAS MRCLAM."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import (
    LogOption,
    OutOption,
    OverwriteOption,
    RerunOption,
    SeedOption,
    check_log,
    check_out,
    command_run,
    print_summary,
    stages,
)


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @app.command()
    def slam(
        world: Annotated[str | None, typer.Option(help="Simulated world: 'living-room'.")] = None,
        dataset: Annotated[str | None, typer.Option(help="Recorded dataset: 'mrclam'.")] = None,
        bag: Annotated[
            Path | None,
            typer.Option(help="A ROS bag (.bag, .db3, .mcap) with camera images and odometry, e.g. from "
                         "`visnav sim record`."),
        ] = None,
        objects: Annotated[
            Path | None,
            typer.Option(help="With --bag: the object folder to recognise (`visnav objects add`; "
                         "default: <bag>.objects beside the bag)."),
        ] = None,
        image_topic: Annotated[str, typer.Option("--image-topic", help="With --bag: Image or "
                                                 "CompressedImage topic.")] = "/camera/image_raw",
        odom_topic: Annotated[str, typer.Option("--odom-topic", help="With --bag: nav_msgs/Odometry "
                                                "topic.")] = "/odom",
        camera_info_topic: Annotated[
            str | None, typer.Option("--camera-info-topic", help="With --bag: CameraInfo topic "
                                     "(default /camera/camera_info).")
        ] = None,
        camera: Annotated[
            Path | None, typer.Option("--camera", help="With --bag: camera calibration YAML instead of "
                                      "--camera-info-topic (ROS camera_calibration format).")
        ] = None,
        truth_topic: Annotated[
            str | None, typer.Option("--truth-topic", help="With --bag: ground-truth nav_msgs/Odometry "
                                     "topic, for evaluation only (default /ground_truth/odom if present).")
        ] = None,
        scan_topic: Annotated[
            str | None, typer.Option("--scan-topic", help="With --bag: LaserScan topic for the grid "
                                     "(default /scan if present).")
        ] = None,
        log: LogOption = None,
        rerun: RerunOption = None,
        robot: Annotated[int, typer.Option(min=1, help="MRCLAM robot number.")] = 1,
        sequence: Annotated[
            Path | None, typer.Option(help="MRCLAM folder (default: $VISNAV_DATA/MRCLAM_Dataset6).")
        ] = None,
        init_mode: Annotated[
            str,
            typer.Option("--init-mode", help="Landmark initialisation: paper, consistent, inverse-depth."),
        ] = "inverse-depth",
        laps: Annotated[int, typer.Option(min=1, help="Living-room laps.")] = 3,
        bearings: Annotated[
            str, typer.Option(help="Living room: 'pixels' (render + recognise) or 'geometry' (true + noise).")
        ] = "pixels",
        camera_rate_hz: Annotated[
            float, typer.Option("--camera-rate-hz", min=0.1, help="Camera frames/s.")
        ] = 5.0,
        max_time: Annotated[
            float | None, typer.Option("--max-time", min=1.0, help="Stop after this many seconds of data.")
        ] = None,
        calibrate: Annotated[
            bool | None,
            typer.Option(
                "--calibrate/--no-calibrate",
                help="Estimate the odometry turn-rate scale online (default: on for the living room, "
                "off for MRCLAM).",
            ),
        ] = None,
        estimator: Annotated[
            str,
            typer.Option(
                help="'ekf' (the paper's filter, with --init-mode) or 'smoother' (incremental smoothing "
                "over keyframes and landmarks, visnav.slam.smoother).",
            ),
        ] = "ekf",
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
    ) -> None:
        """Bearing-only SLAM (URAI 2006 EKF, or smoothing): trajectories, landmarks, grid, metrics, Fig. 8."""
        from visnav.errors import ConfigError
        from visnav.eval import Report
        from visnav.slam import INIT_MODES

        if init_mode not in INIT_MODES:
            raise ConfigError(f"--init-mode ({init_mode!r}) must be one of: {', '.join(INIT_MODES)}")
        if sum(x is not None for x in (world, dataset, bag)) != 1:
            raise ConfigError("give exactly one of --world living-room, --dataset mrclam or --bag FILE")
        if estimator not in ("ekf", "smoother"):
            raise ConfigError(f"--estimator ({estimator!r}) must be one of: ekf, smoother")
        if bearings not in ("pixels", "geometry"):
            raise ConfigError(f"--bearings ({bearings!r}) must be one of: pixels, geometry")
        config = {
            "world": world, "dataset": dataset, "robot": robot, "sequence": sequence, "init_mode": init_mode,
            "laps": laps, "bearings": bearings, "camera_rate_hz": camera_rate_hz, "max_time_s": max_time,
            "calibrate": calibrate, "estimator": estimator,
        }
        check_log(log, rerun)
        if bag is not None:
            config.update({
                "bag": bag, "objects": objects, "image_topic": image_topic, "odom_topic": odom_topic,
                "camera_info_topic": camera_info_topic, "camera": camera, "truth_topic": truth_topic,
                "scan_topic": scan_topic,
            })
            metrics, folder = _bag_slam(
                bag, objects, image_topic, odom_topic, camera_info_topic, camera, truth_topic, scan_topic,
                init_mode, calibrate, seed, out, overwrite, config, log, rerun, estimator,
            )
            print_summary(folder, {k: metrics[k] for k in SUMMARY_KEYS if k in metrics})
            return
        if estimator == "smoother":
            metrics, folder = _smoother(
                world, dataset, robot, sequence, laps, bearings, camera_rate_hz, max_time, seed, out,
                overwrite, config, log, rerun,
            )
            print_summary(folder, {k: metrics[k] for k in SUMMARY_KEYS if k in metrics})
            return
        if world is not None:
            if world != "living-room":
                raise ConfigError(f"--world ({world!r}) must be: living-room")
            from visnav.eval.mcap_log import open_log
            from visnav.pipelines.slam import run_living_room_slam

            name = f"slam-living-room-{init_mode}"
            report = Report(f"visnav slam: living room, {laps} laps, init {init_mode}")
            with (
                command_run(out, name, overwrite=overwrite, seed=seed, config=config) as folder,
                stages(total=5) as on_stage,
                open_log(log, rerun) as run_log,
            ):
                metrics = run_living_room_slam(
                    folder,
                    report,
                    seed=seed,
                    laps=laps,
                    init_mode=init_mode,
                    bearings=bearings,
                    camera_rate_hz=camera_rate_hz,
                    max_time_s=max_time,
                    on_stage=on_stage,
                    calibration=calibrate,
                    log=run_log,
                )
                report.write(folder / "report.html")
        else:
            from visnav.eval.mcap_log import open_log
            from visnav.pipelines.slam import run_mrclam_slam

            folder_in = _mrclam_folder(dataset, sequence)
            name = f"slam-mrclam-robot{robot}-{init_mode}"
            check_out(out, name, overwrite)
            report = Report(f"visnav slam: MRCLAM {Path(folder_in).name}, robot {robot}, init {init_mode}")
            with (
                command_run(out, name, overwrite=overwrite, seed=seed, config=config) as folder,
                stages(total=3) as on_stage,
                open_log(log, rerun) as run_log,
            ):
                metrics = run_mrclam_slam(
                    folder,
                    report,
                    Path(folder_in),
                    robot,
                    init_mode=init_mode,
                    seed=seed,
                    max_time_s=max_time,
                    on_stage=on_stage,
                    calibration=calibrate,
                    log=run_log,
                )
                report.write(folder / "report.html")
        print_summary(folder, {k: metrics[k] for k in SUMMARY_KEYS if k in metrics})


SUMMARY_KEYS = (
    "ate_rmse_m",
    "ate_rmse_aligned_m",
    "ate_rmse_online_m",
    "ate_rmse_causal_m",
    "ate_rmse_odometry_m",
    "final_heading_error_deg",
    "landmark_rmse_m",
    "landmark_rmse_aligned_m",
    "n_landmarks",
    "n_landmarks_in_filter",
    "landmark_rmse_all_m",
    "nees_mean",
    "rejected_observations",
    "realtime_factor",
    "odometry_turn_scale",
)


def _smoother(
    world: str | None,
    dataset: str | None,
    robot: int,
    sequence: Path | None,
    laps: int,
    bearings: str,
    camera_rate_hz: float,
    max_time: float | None,
    seed: int,
    out: Path | None,
    overwrite: bool,
    config: dict,
    log: Path | None,
    rerun: Path | None,
) -> tuple[dict, Path]:
    """``--estimator smoother``: the run folder of :mod:`visnav.pipelines.slam_smoother`."""
    from visnav.errors import ConfigError
    from visnav.eval import Report
    from visnav.eval.mcap_log import open_log

    if world is not None:
        if world != "living-room":
            raise ConfigError(f"--world ({world!r}) must be: living-room")
        from visnav.pipelines.slam_smoother import run_living_room_smoother

        report = Report(f"visnav slam: living room, {laps} laps, smoother")
        with (
            command_run(out, "slam-living-room-smoother", overwrite=overwrite, seed=seed, config=config)
            as folder,
            stages(total=4) as on_stage,
            open_log(log, rerun) as run_log,
        ):
            metrics = run_living_room_smoother(
                folder, report, seed=seed, laps=laps, bearings=bearings, camera_rate_hz=camera_rate_hz,
                max_time_s=max_time, on_stage=on_stage, log=run_log,
            )
            report.write(folder / "report.html")
    else:
        from visnav.pipelines.slam_smoother import run_mrclam_smoother

        folder_in = _mrclam_folder(dataset, sequence)
        name = f"slam-mrclam-robot{robot}-smoother"
        check_out(out, name, overwrite)
        report = Report(f"visnav slam: MRCLAM {folder_in.name}, robot {robot}, smoother")
        with (
            command_run(out, name, overwrite=overwrite, seed=seed, config=config) as folder,
            stages(total=3) as on_stage,
            open_log(log, rerun) as run_log,
        ):
            metrics = run_mrclam_smoother(
                folder, report, folder_in, robot, max_time_s=max_time, on_stage=on_stage, log=run_log
            )
            report.write(folder / "report.html")
    return metrics, folder


def _bag_slam(
    bag: Path,
    objects: Path | None,
    image_topic: str,
    odom_topic: str,
    camera_info_topic: str | None,
    camera: Path | None,
    truth_topic: str | None,
    scan_topic: str | None,
    init_mode: str,
    calibrate: bool | None,
    seed: int,
    out: Path | None,
    overwrite: bool,
    config: dict,
    log: Path | None,
    rerun: Path | None,
    estimator: str = "ekf",
) -> tuple[dict, Path]:
    """``--bag``: SLAM on a recording (:func:`visnav.pipelines.slam.run_bag_slam`), inputs checked first."""
    from visnav.datasets.bags import BagSource, open_bag, read_camera_yaml
    from visnav.datasets.objects import load_object_database
    from visnav.errors import ConfigError, require_dir
    from visnav.eval import Report
    from visnav.eval.mcap_log import open_log
    from visnav.pipelines.record import objects_folder_for
    from visnav.pipelines.slam import run_bag_slam

    name = f"slam-bag-{bag.stem}-{init_mode if estimator == 'ekf' else 'smoother'}"
    check_out(out, name, overwrite)
    if camera is not None and camera_info_topic is not None:
        raise ConfigError("give --camera-info-topic or --camera, not both")
    objects_dir = require_dir(objects if objects is not None else objects_folder_for(bag), "object folder",
                              "--objects")
    info = read_camera_yaml(camera) if camera is not None else None
    with open_bag(bag, flag="--bag") as reader:  # optional topics: the defaults only when the bag has them
        topics = reader.topics()
    default_truth = "/ground_truth/odom" if "/ground_truth/odom" in topics else None
    truth = truth_topic if truth_topic is not None else default_truth
    scan = scan_topic if scan_topic is not None else ("/scan" if "/scan" in topics else None)
    landmarks = "/ground_truth/landmarks" if "/ground_truth/landmarks" in topics else None
    source = BagSource(
        bag, odom_topic=odom_topic, image_topic=image_topic,
        camera_info_topic=None if info is not None else (camera_info_topic or "/camera/camera_info"),
        camera=info, scan_topic=scan, truth_topic=truth, landmarks_topic=landmarks,
        flags={"odom_topic": "--odom-topic", "image_topic": "--image-topic", "camera_info_topic":
               "--camera-info-topic", "truth_topic": "--truth-topic", "scan_topic": "--scan-topic"},
    )
    database, names = load_object_database(objects_dir)
    source.camera()  # a missing or bad CameraInfo fails here, before the run folder exists
    what = f"init {init_mode}" if estimator == "ekf" else "smoother"
    report = Report(f"visnav slam: {bag.name}, {what}")
    with (
        command_run(out, name, overwrite=overwrite, seed=seed, config=config) as folder,
        stages(total=5) as on_stage,
        open_log(log, rerun, origin_ns=source.origin_ns) as run_log,
    ):
        metrics = run_bag_slam(
            folder, report, source, database, init_mode=init_mode, seed=seed, calibration=calibrate,
            on_stage=on_stage, log=run_log, names=names, estimator=estimator,
        )
        report.write(folder / "report.html")
    return metrics, folder


def _mrclam_folder(dataset: str | None, sequence: Path | None) -> Path:
    """The MRCLAM sequence folder of ``--dataset mrclam [--sequence DIR]``, checked."""
    from visnav.datasets import dataset_dir
    from visnav.errors import ConfigError, require_dir

    if dataset != "mrclam":
        raise ConfigError(f"--dataset ({dataset!r}) must be: mrclam")
    if sequence is not None:
        return require_dir(sequence, "MRCLAM sequence folder", "--sequence")
    return dataset_dir("MRCLAM_Dataset6")
