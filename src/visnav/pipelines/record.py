"""``visnav sim record``: a simulator run written as a ROS bag, and the world's objects as an object folder.

Topics (the defaults of ``visnav slam --bag``), times from the simulation clock plus
:data:`visnav.datasets.bag_writer.DEFAULT_ORIGIN_NS`:

- ``/camera/image_raw`` (sensor_msgs/Image, mono8): the rendered 320 x 240 frames, at ``camera_rate_hz``;
- ``/camera/camera_info`` (sensor_msgs/CameraInfo): K of the camera, no distortion, with every frame;
- ``/odom`` (nav_msgs/Odometry): encoder odometry, the body twist of each 0.1 s step and the pose
  integrated from the known start;
- ``/scan`` (sensor_msgs/LaserScan): the 180-degree scanner, every 0.1 s;
- ``/tf`` (tf2_msgs/TFMessage): ``odom -> base_link`` (the odometry pose);
- ``/tf_static``: ``base_link -> laser`` and ``base_link -> camera_optical_frame``;
- ``/ground_truth/odom`` (nav_msgs/Odometry): the true pose in ``map``, evaluation only;
- ``/ground_truth/landmarks`` (visualization_msgs/MarkerArray): the posters' true centres (marker id =
  object id), evaluation only.

The frames are the ones ``visnav slam --world living-room`` renders for the same seed and camera rate
(:class:`visnav.sim.source.SimulatorSource`), so SLAM on the bag repeats the direct run. The object
folder ``<bag>.objects/`` (:mod:`visnav.datasets.objects`) holds each poster's frontal photo, the
database of the direct run. Frames are rendered and written one at a time (memory does not grow with
the run's length).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from visnav.datasets.bag_writer import OPTICAL_QUATERNION, BagWriter, quaternion_of_yaw
from visnav.errors import ConfigError
from visnav.estimation import integrate_odometry
from visnav.pipelines.odometry import StageCallback, ignore_stage

__all__ = ["TOPICS", "objects_folder_for", "record_living_room", "record_simulation"]

TOPICS = {
    "image": "/camera/image_raw",
    "camera_info": "/camera/camera_info",
    "odom": "/odom",
    "scan": "/scan",
    "tf": "/tf",
    "tf_static": "/tf_static",
    "truth": "/ground_truth/odom",
    "landmarks": "/ground_truth/landmarks",
}
CAMERA_FRAME = "camera_optical_frame"
LASER_HEIGHT_M = 0.3


def objects_folder_for(bag: str | Path) -> Path:
    """``FILE.objects`` beside a bag ``FILE.bag`` / ``.db3`` / ``.mcap``."""
    p = Path(bag)
    return p.with_name(p.stem + ".objects")


def record_simulation(
    path: str | Path,
    source: Any,
    *,
    overwrite: bool = False,
    on_stage: StageCallback = ignore_stage,
    log: Any = None,
) -> dict[str, Any]:
    """Write ``source`` (a :class:`visnav.sim.source.SimulatorSource`) as a bag and its object folder.

    Returns a summary: the counts per topic, the duration, the file size, the object folder.
    ``log``: a :class:`visnav.eval.mcap_log.RunLog` that also receives the run (poses, scans, frames).
    """
    path = Path(path)
    objects = objects_folder_for(path)
    if objects.exists() and not overwrite:
        raise ConfigError(
            f"--out {path}: the object folder {objects} exists (give --overwrite to replace it)"
        )
    sim = source.sim
    truth, odo, scans = sim.ground_truth, source.odometry(), source.scans()
    odo_path = integrate_odometry(odo, source.start_pose())
    scanner = sim.config.scanner
    mount = scanner.T_robot_sensor
    camera = source.camera()
    on_stage("recording the bag")
    with BagWriter(path, overwrite=overwrite) as bag:
        bag.transforms(
            TOPICS["tf_static"],
            0.0,
            [
                ("base_link", "laser", (mount[0], mount[1], LASER_HEIGHT_M), quaternion_of_yaw(mount[2])),
                ("base_link", CAMERA_FRAME, (0.0, 0.0, 0.8), OPTICAL_QUATERNION),
            ],
        )
        ids = [o.object_id for o in sim.world.visual_objects]
        bag.landmarks(
            TOPICS["landmarks"],
            0.0,
            ids,
            [o.centre_xy for o in sim.world.visual_objects],
            [o.name for o in sim.world.visual_objects],
            z_m=[o.centre_height_m for o in sim.world.visual_objects],
        )
        k_odo = k_scan = 0

        def flush(until_s: float) -> None:
            nonlocal k_odo, k_scan
            while k_odo < len(odo) and odo.t_s[k_odo] <= until_s:
                _write_step(bag, k_odo, odo, odo_path, truth)
                if log:
                    log.pose("/odom/pose", float(odo.t_s[k_odo]), odo_path.poses[k_odo], frame_id="odom")
                    log.pose(
                        "/ground_truth/pose", float(odo.t_s[k_odo]), truth.poses[k_odo], child_frame_id=None
                    )
                k_odo += 1
            while scans is not None and k_scan < len(scans) and scans.t_s[k_scan] <= until_s:
                bag.scan(
                    TOPICS["scan"],
                    float(scans.t_s[k_scan]),
                    scans.angles_rad,
                    scans.ranges_m[k_scan],
                    range_min_m=scanner.min_range_m,
                    range_max_m=scans.max_range_m,
                    frame_id="laser",
                )
                if log:
                    log.scan(
                        "/scan",
                        float(scans.t_s[k_scan]),
                        scans.angles_rad,
                        scans.ranges_m[k_scan],
                        frame_id="laser",
                    )
                k_scan += 1

        for frame in source.frames():
            flush(frame.t_s)
            bag.image(TOPICS["image"], frame.t_s, frame.image, CAMERA_FRAME)
            bag.camera_info(TOPICS["camera_info"], frame.t_s, camera, CAMERA_FRAME)
            if log:
                log.image("/camera/image", frame.t_s, frame.image)
        flush(np.inf)
        counts = bag.counts
    on_stage("writing the object folder")
    _write_objects(objects, source.object_photos())
    return {
        "bag": str(path),
        "objects": str(objects),
        "format": path.suffix.lower().lstrip("."),
        "counts": counts,
        "duration_s": float(truth.duration_s),
        "size_bytes": path.stat().st_size,
        "camera_rate_hz": source.camera_rate_hz,
        "laps_completed": sim.laps_completed,
    }


def _write_step(bag: BagWriter, k: int, odo: Any, odo_path: Any, truth: Any) -> None:
    t = float(odo.t_s[k])
    pose = odo_path.poses[k]
    bag.odometry(TOPICS["odom"], t, pose, odo.v_mps[k], odo.omega_radps[k])
    bag.transforms(
        TOPICS["tf"], t, [("odom", "base_link", (pose[0], pose[1], 0.0), quaternion_of_yaw(pose[2]))]
    )
    # the true twist: the next true pose relative to this one, per second (zero at the end)
    v, w = 0.0, 0.0
    if k + 1 < len(truth):
        dt = truth.t_s[k + 1] - truth.t_s[k]
        d = truth.poses[k + 1] - truth.poses[k]
        th = truth.poses[k, 2]
        v = float((np.cos(th) * d[0] + np.sin(th) * d[1]) / dt)
        w = float(np.arctan2(np.sin(d[2]), np.cos(d[2])) / dt)
    bag.odometry(TOPICS["truth"], t, truth.poses[k], v, w, frame_id="map")


def _write_objects(folder: Path, photos: list[Any]) -> None:
    """The object folder of the world's posters, built beside and swapped into place."""
    from visnav.datasets.objects import add_object

    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    tmp.chmod(0o755)
    try:
        for photo in sorted(photos, key=lambda p: p.object_id):
            entry = add_object(tmp, photo.name, [photo.image])
            if entry.object_id != photo.object_id:
                raise ConfigError(
                    f"object ids must be 0, 1, ... in order; got {photo.object_id} for {photo.name}"
                )
        if folder.exists():
            shutil.rmtree(folder)
        tmp.rename(folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def record_living_room(
    path: str | Path,
    *,
    seed: int = 0,
    laps: int = 3,
    camera_rate_hz: float = 5.0,
    max_time_s: float | None = None,
    overwrite: bool = False,
    on_stage: StageCallback = ignore_stage,
    log: Any = None,
) -> dict[str, Any]:
    """Simulate ``laps`` laps of the living room (``seed``) and record them (:func:`record_simulation`).

    ``max_time_s`` ends the simulation there (default: the scenario's 30 minutes at most).
    """
    import dataclasses

    from visnav.sim import LivingRoomScenario, run_living_room
    from visnav.sim.source import SimulatorSource

    on_stage("simulating the living room")
    scenario = LivingRoomScenario()
    if max_time_s is not None:
        scenario = dataclasses.replace(scenario, max_duration_s=float(max_time_s))
    sim = run_living_room(seed=seed, laps=laps, scenario=scenario)
    source = SimulatorSource(sim, camera_rate_hz=camera_rate_hz, seed=seed, name="living-room")
    summary = record_simulation(path, source, overwrite=overwrite, on_stage=on_stage, log=log)
    summary.update({"world": "living-room", "seed": seed, "laps": laps})
    return summary
