"""Real-time factor of the whole living-room run from pixels, and the per-update EKF cost.

3 laps (~212 s of robot time) with a 5 Hz camera: the sim side renders each frame, the robot side
recognises the posters (SIFT + FLANN + affine RANSAC) and runs the SLAM. ``realtime_factor`` =
robot time / (recognition + SLAM wall time), target >= 2; rendering is the simulator's cost and is not
counted. Beside it: the SLAM alone, and the per-update time of the structured in-place EKF against the
textbook dense update (``visnav.estimation.reference.dense_update``) on a state of the same size.

    .venv/bin/python benchmarks/slam_realtime.py [--laps 3] [--camera-rate-hz 5] [--seed 0]

Landmark figures: ``landmark_rmse_m`` is over the *registered* landmarks (inverse-depth landmarks whose
position std fell under 0.15 m, the paper's registration threshold; ``n_landmarks`` of them),
``landmark_rmse_all_m`` over every landmark in the filter (``n_landmarks_in_filter``, candidates seen
from one spot or head-on included), out of the 12 posters of the room.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from visnav.estimation import BearingModel
from visnav.estimation.reference import dense_update
from visnav.pipelines.slam import slam_on_living_room


def dense_update_us(n_landmarks: int, repeats: int = 2000) -> float:
    rng = np.random.default_rng(0)
    n = 3 + 2 * n_landmarks
    A = rng.normal(size=(n, n))
    P = A @ A.T / n + np.eye(n)
    x = rng.normal(size=n)
    model = BearingModel(sigma_rad=0.005)
    H = np.zeros((1, n))
    t0 = time.perf_counter()
    for _ in range(repeats):
        H_r, H_l = model.jacobians(x[:3], x[3:5])
        H[:, :3], H[:, 3:5] = H_r, H_l
        dense_update(x, P, np.array([0.01]), H, model.noise_cov())
    return 1e6 * (time.perf_counter() - t0) / repeats


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--camera-rate-hz", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--calibration",
        choices=["default", "on", "off"],
        default="default",
        help="online odometry turn-rate calibration (default: the living room's, on)",
    )
    args = ap.parse_args()
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    _, stream, run = slam_on_living_room(
        seed=args.seed,
        laps=args.laps,
        init_mode="inverse-depth",
        bearings="pixels",
        camera_rate_hz=args.camera_rate_hz,
        slam_options={} if args.calibration == "default" else {"calibration": args.calibration == "on"},
    )
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    m = run.metrics
    n_lm = max(m["n_landmarks_in_filter"], 1)
    dense = dense_update_us(n_lm)
    print(
        f"seed={args.seed} robot_time_s={m['duration_s']:.1f} frames={stream.stats['n_frames']} "
        f"detections={stream.stats['n_detections']} recall={stream.stats['recall']:.3f} "
        f"false_detections={stream.stats['false_detections']}"
    )
    print(
        f"realtime_factor={m['realtime_factor']:.2f} "
        f"realtime_factor_slam_only={m['realtime_factor_slam_only']:.1f} "
        f"realtime_factor_cpu={m['realtime_factor_cpu']:.2f} "
        f"recognition_ms_median={stream.stats['recognition_ms_median']:.1f} "
        f"recognition_cpu_ms_median={stream.stats['recognition_cpu_ms_median']:.1f} "
        f"whole_job_wall_s={wall:.1f} whole_job_cpu_s={cpu:.1f} (rendering included)"
    )
    print(
        f"update_us_median={m['update_us_median']:.1f} dense_textbook_update_us={dense:.1f} "
        f"ratio_dense_to_ours={dense / max(m['update_us_median'], 1e-9):.2f} "
        f"n_landmarks_in_filter={m['n_landmarks_in_filter']}"
    )
    print(
        f"ate_rmse_m={m['ate_rmse_m']:.3f} final_heading_error_deg={m['final_heading_error_deg']:.2f} "
        f"odometry_heading_error_deg={m['final_heading_error_odometry_deg']:.1f} "
        f"landmark_rmse_m={m['landmark_rmse_m']:.3f} n_landmarks={m['n_landmarks']} "
        f"landmark_rmse_all_m={m['landmark_rmse_all_m']:.3f} "
        f"n_landmarks_in_filter={m['n_landmarks_in_filter']} "
        f"landmark_rmse_mapped_m={m['landmark_rmse_mapped_m']:.3f} "
        f"n_landmarks_mapped={m['n_landmarks_mapped']}"
    )
    print(
        f"odometry_calibration={m['odometry_calibration']} "
        f"odometry_turn_scale={m.get('odometry_turn_scale', 1.0):.4f} nees_mean={m['nees_mean']:.2f}"
    )


if __name__ == "__main__":
    main()
