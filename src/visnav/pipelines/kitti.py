"""``visnav localize --kitti DIR --map MAP``: rough-map localisation on a KITTI raw drive.

OXTS is the ground truth (lat/lon projected by the map's own projection, yaw as heading) and, with
noise, the odometry: the forward speed ``vf`` and yaw rate ``wu`` per frame interval with random slip
of ``ODOMETRY_NOISE`` drawn from the seed (the filter's Q is that documented slip,
:class:`~visnav.localization.motion.SlipOdometryModel`). Each frame's camera pitch and roll come from
the OXTS roll and pitch (a level-mounted head; KITTI's devkit signs: pitch positive = front down,
roll positive = left side up) and go to the horizon, the height cut and the vanishing points
(:class:`~visnav.vision.stereo.CameraTilt`). Association is the joint one (JCBB) of the simulated
routes (:meth:`RoughMapLocalizer.update_frame`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.datasets.kitti import KittiDrive
from visnav.errors import ConfigError
from visnav.estimation.consistency import consistency_test
from visnav.estimation.motion import integrate_odometry
from visnav.eval.metrics import ate
from visnav.geometry import wrap_angle
from visnav.localization.localizer import RoughMapLocalizer
from visnav.localization.motion import SlipOdometryModel
from visnav.maps.rough_map import RoughMap
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.sensors import OdometryLog
from visnav.trajectory import Trajectory
from visnav.vision.stereo import CameraTilt

FloatArray = NDArray[np.float64]

#: Random slip added to the OXTS velocities to make the odometry (along-track m/sqrt(m), yaw rad/sqrt(m)).
ODOMETRY_NOISE = (0.03, 0.01)
PRIOR_STD = (2.0, 2.0, 5.0)  # m, m, deg about the first OXTS pose


def kitti_ground_truth(rough: RoughMap, drive: KittiDrive) -> Trajectory:
    """OXTS poses in the map frame (transverse Mercator of the map; yaw 0 = east, counter-clockwise)."""
    from visnav.maps.osm import lonlat_projector

    if rough.projection:
        from pyproj import Transformer

        tr = Transformer.from_crs("EPSG:4326", rough.projection, always_xy=True)
        x, y = tr.transform(drive.oxts[:, 1], drive.oxts[:, 0])
        xy = np.column_stack([x, y])
    elif rough.origin_lonlat is not None:
        f, _ = lonlat_projector((rough.origin_lonlat[1], rough.origin_lonlat[0]))
        xy = f(drive.oxts[:, [1, 0]])
    else:
        raise ConfigError(
            "--map: the map has neither a projection nor an origin (lat/lon); import it with "
            "`visnav map import`"
        )
    return Trajectory(drive.t_s, np.column_stack([xy, wrap_angle(drive.oxts[:, 5])]))


def noisy_odometry(drive: KittiDrive, rng: np.random.Generator) -> OdometryLog:
    """OXTS ``vf`` and ``wu`` per interval with random slip of :data:`ODOMETRY_NOISE`."""
    t = drive.t_s
    dt = np.diff(t)
    v, w = drive.oxts[:-1, 8], drive.oxts[:-1, 22]
    ds = np.abs(v * dt)
    v_n = v + ODOMETRY_NOISE[0] * np.sqrt(ds) * rng.standard_normal(v.size) / dt
    w_n = w + ODOMETRY_NOISE[1] * np.sqrt(ds) * rng.standard_normal(w.size) / dt
    return OdometryLog(t, np.append(v_n, 0.0), np.append(w_n, 0.0))


def run_kitti(
    folder: Path,
    rough: RoughMap,
    drive: KittiDrive,
    *,
    seed: int = 0,
    max_frames: int | None = None,
    on_stage: StageCallback = ignore_stage,
) -> dict[str, Any]:
    """Localise every stereo pair of the drive; trajectories, metrics.json (ATE, NEES) into ``folder``."""
    from visnav.eval.tum import write_tum
    from visnav.io import save_json
    from visnav.localization.frontend import StereoFrontEnd
    from visnav.pipelines.city import WALL_MAX_FOOT_M, CityCalibration, hidden_foot_rows
    from visnav.vision.skyline import SkylineDetector
    from visnav.vision.stereo import SADStereo
    from visnav.vision.walls import WallExtractor

    on_stage("ground truth and odometry from OXTS")
    rng_odo, rng_prior = np.random.default_rng([seed, 7]).spawn(2)
    gt = kitti_ground_truth(rough, drive)
    odo = noisy_odometry(drive, rng_odo)
    n = len(drive) if max_frames is None else min(len(drive), max_frames)
    cam = drive.camera
    calib = CityCalibration.load()
    scale = cam.width_px / 640.0
    block = 11  # SAD window [px]
    front = StereoFrontEnd(
        cam,
        stereo=SADStereo(
            num_disparities=int(min(256, 16 * np.ceil(cam.fb / 4.0 / 16))),
            block_size=block,
            uniqueness_ratio=15,
            speckle_window_size=int(100 * scale),
            speckle_range=2,
        ),
        walls=WallExtractor(
            cam,
            camera_height_m=1.65,
            floor_height_m=3.0,
            min_height_m=1.0,
            min_disparity_px=2.0 * scale,
            jump_px=1.0,
            min_columns=round(25 * scale),
            max_bottom_height_m=WALL_MAX_FOOT_M,
            hidden_foot_rows=hidden_foot_rows(cam.width_px),
        ),
        skyline=SkylineDetector(
            cam,
            min_segment_px=round(30 * scale),
            disparity_erode_px=13,
            corner_window_px=(3, round(12 * scale)),
        ),
        corner_wall_px=float(block),  # one SAD window, as in the city front end
    )
    loc = RoughMapLocalizer(
        rough,
        cam,
        motion=SlipOdometryModel(
            distance_std_m_per_sqrt_m=ODOMETRY_NOISE[0], yaw_std_rad_per_sqrt_m=ODOMETRY_NOISE[1]
        ),
        wall_cov_scale=calib.wall_cov_scale,
        vp_var_scale=calib.vp_var_scale,
        corner_cov_scale=calib.corner_cov_scale,
        max_range_m=80.0,
        max_assoc_walls=6,
        max_assoc_corners=6,
        max_nodes=600,
        pregate_probability=0.999,
        max_candidates=4,
    )
    P0 = np.diag([PRIOR_STD[0] ** 2, PRIOR_STD[1] ** 2, np.deg2rad(PRIOR_STD[2]) ** 2])
    mean0 = rng_prior.multivariate_normal(gt.poses[0], P0)
    loc.start(mean0, P0)
    on_stage(f"localising {n} stereo pairs")
    est, nees = [], []
    counts = {"wall": [0, 0], "vanishing_point": [0, 0], "corner": [0, 0]}
    for i in range(n):
        if i:
            loc.predict(
                float(odo.v_mps[i - 1]), float(odo.omega_radps[i - 1]), float(odo.t_s[i] - odo.t_s[i - 1])
            )
        left, right = drive.pair(i)
        tilt = CameraTilt(pitch_rad=-float(drive.oxts[i, 4]), roll_rad=float(drive.oxts[i, 3]))
        f = front.process(left, right, tilt=tilt)
        for up in loc.update_frame(f.walls, f.vanishing_points, f.corners):
            counts[up.kind][0] += up.n_matched
            counts[up.kind][1] += up.n_observed
        e = loc.pose - gt.poses[i]
        e[2] = wrap_angle(e[2])
        nees.append(float(e @ np.linalg.solve(loc.pose_cov, e)))
        est.append(loc.pose)
    on_stage("writing results")
    t = gt.t_s[:n]
    ref = Trajectory(t, gt.poses[:n])
    est_t = Trajectory(t, np.array(est))
    dr = integrate_odometry(OdometryLog(odo.t_s[:n], odo.v_mps[:n], odo.omega_radps[:n]), mean0)
    write_tum(folder / "trajectory_gt.tum", ref)
    write_tum(folder / "trajectory_est.tum", est_t)
    write_tum(folder / "trajectory_odom.tum", dr)
    ct = consistency_test(np.array(nees)[None, :], dof=3)
    metrics = {
        "drive": str(drive.path),
        "n_pairs": n,
        "rectified_input": bool(drive.calibration.rect_size == drive.calibration.raw_size),
        "ate_rmse_m": float(ate(ref, est_t, align=False).rmse_m),
        "ate_rmse_odometry_m": float(ate(ref, dr, align=False).rmse_m),
        "nees": ct.summary(),
        "nees_per_frame": nees,
        "matched_observed": counts,
        "odometry_noise_m_per_sqrt_m_rad_per_sqrt_m": list(ODOMETRY_NOISE),
        "attribution": rough.attribution,
    }
    save_json(folder / "metrics.json", metrics)
    return metrics
