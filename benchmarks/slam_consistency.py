"""Monte Carlo consistency of the bearing-only SLAM in the living room, per landmark-initialisation mode.

50 runs (seeds 0..49) of 3 laps per mode through ``visnav.pipelines.runner.run_many`` (local process pool;
``--scheduler tcp://host:8786`` for a Dask cluster). Bearings: the true bearings of the well-visible
posters plus 0.003 rad noise at 5 Hz (``bearings="geometry"``; rendering and recognising ~1000 frames per
run would take minutes per run).

Printed per mode, Bar-Shalom's Monte Carlo consistency test of the robot-pose NEES (3 dof;
:func:`visnav.estimation.consistency_test`, Bar-Shalom, Li and Kirubarajan 2001, Sec. 5.4.2), two
different statistics with two different bands:

* per time step, the NEES averaged over the N runs, against its band ``chi2(N * 3) / N``
  (``step_band``), and the fraction of the time steps inside it (``steps_in_step_band``; 0.95 expected);
* the time average (over all runs and steps, ``nees_time_average``) against its own band
  ``chi2(N * T * 3) / (N * T)`` (``time_average_band``; it assumes independent steps, so it is a
  necessary check only: a filter's errors are correlated in time).

Also the median of the run means (no band), the mean ATE, and the landmark RMSE over the registered
landmarks (``n_landmarks``; every landmark of the delayed modes, the inverse-depth landmarks whose
position std fell under 0.15 m) and over all of them.

    .venv/bin/python benchmarks/slam_consistency.py [--runs 50] [--modes paper,consistent,inverse-depth]
        [--scheduler ADDRESS] [--workers N] [--from-pixels]

Modes: ``paper`` (particle cloud registered with Eq. 18-19, zero cross-covariance), ``consistent`` (the
same cloud decides when; the landmark enters by exact EKF steps from pose clones, every buffered bearing
re-used against the pose it was taken from: :mod:`visnav.slam.cloning`), ``inverse-depth`` (undelayed).

``--from-pixels`` renders and recognises every frame instead (the real pipeline; ~2.5 min of CPU per
3-lap run on this machine, so 50 runs per mode want a Dask cluster: ``--scheduler``).
"""

from __future__ import annotations

import argparse

import numpy as np

from visnav.estimation import consistency_test
from visnav.pipelines.runner import run_many
from visnav.pipelines.slam import consistency_task


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--modes", default="paper,consistent,inverse-depth")
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--calibration", default="on", help="on, off, or on,off (online turn-rate scale)")
    ap.add_argument("--from-pixels", action="store_true", help="bearings from rendered frames (slow)")
    args = ap.parse_args()
    modes = args.modes.split(",")
    calibs = [c == "on" for c in args.calibration.split(",")]
    bearings = "pixels" if args.from_pixels else "geometry"
    tasks = [
        {"seed": s, "init_mode": m, "laps": args.laps, "bearings": bearings, "calibration": c}
        for m in modes
        for c in calibs
        for s in range(args.runs)
    ]
    results = run_many(
        consistency_task,
        tasks,
        scheduler=args.scheduler,
        workers=args.workers,
        progress=True,
        description="SLAM Monte Carlo",
    )
    print(f"runs={args.runs} laps={args.laps} bearings={bearings} dof=3 probability=0.95")
    for mode, calib in [(m, c) for m in modes for c in calibs]:
        rs = [
            r
            for r, t in zip(results, tasks, strict=True)
            if t["init_mode"] == mode and t["calibration"] == calib
        ]
        n = min(len(r["nees"]) for r in rs)
        values = np.array([r["nees"][:n] for r in rs])
        test = consistency_test(values, dof=3)
        step_lo, step_hi = test.band
        avg_lo, avg_hi = test.time_average_band
        print(
            f"mode={mode} calibration={'on' if calib else 'off'} "
            f"step_band=[{step_lo:.3f},{step_hi:.3f}] steps_in_step_band={test.fraction_inside:.3f} "
            f"nees_time_average={test.time_average:.3f} time_average_band=[{avg_lo:.3f},{avg_hi:.3f}] "
            f"time_average_in_band={test.time_average_inside} "
            f"nees_median_of_run_means={np.median(values.mean(axis=1)):.3f} "
            f"ate_mean_m={np.mean([r['ate_rmse_m'] for r in rs]):.3f} "
            f"ate_aligned_mean_m={np.mean([r['ate_rmse_aligned_m'] for r in rs]):.3f} "
            f"heading_err_mean_deg={np.mean([r['final_heading_error_deg'] for r in rs]):.2f} "
            f"landmark_rmse_mean_m={np.mean([r['landmark_rmse_m'] for r in rs]):.3f} "
            f"n_landmarks_mean={np.mean([r['n_landmarks'] for r in rs]):.1f} "
            f"landmark_rmse_all_mean_m={np.mean([r['landmark_rmse_all_m'] for r in rs]):.3f} "
            f"n_landmarks_in_filter_mean={np.mean([r['n_landmarks_in_filter'] for r in rs]):.1f}"
        )


if __name__ == "__main__":
    main()
