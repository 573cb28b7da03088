"""Bearing-only smoothing on UTIAS MRCLAM beside the EKF modes, run side by side in one script.

Per robot and estimator: ATE (raw and SE(2)-aligned), landmark RMSE, real-time factor (data duration /
wall time of the whole run), and for the smoother the causal (online) ATE too. Estimators:

* ``smoother``: :class:`visnav.slam.smoother.BearingOnlySmoother` (:mod:`visnav.pipelines.slam_smoother`);
* ``ekf-inverse-depth``: the best EKF mode (:func:`visnav.pipelines.slam.slam_on_mrclam`, inverse depth);
* ``ekf-paper``: the URAI 2006 paper's mode (particle-filter initialisation);
* ``gtsam`` (optional, the ``ref`` extra): the GTSAM iSAM2 + batch reference
  (:mod:`visnav.slam.gtsam_reference`); its ``ate_online_m`` column is the iSAM2 pass before the batch
  refinement (a smoothed estimate, not a causal one).

Per estimator, the mean over the tune robots (1-2) and over the test robots (3-5) of Dataset 6 (the
protocol of docs/evaluation.md), then over all. The same settings for every robot and dataset: bearings
only (ranges ignored), barcode association,
commanded-velocity odometry, start at the ground-truth pose. Dataset 1 as stored here has no robot
ground truth: its map is scored after an SE(2) fit to the surveyed landmarks, as stored and with
subjects 11 and 17 exchanged (see ``benchmarks/slam_mrclam.py`` for why).
Wall times are of a shared 2-core machine: the real-time factors are lower bounds.

    .venv/bin/python benchmarks/slam_smoother_mrclam.py [--robots 1,2,3,4,5]
        [--estimators smoother,ekf-inverse-depth,ekf-paper] [--datasets MRCLAM_Dataset6,MRCLAM_Dataset1]
        [--workers 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from visnav.datasets import dataset_dir
from visnav.pipelines.runner import run_many

#: The declared splits (docs/evaluation.md, "UTIAS MRCLAM"): constants are chosen on ``tune`` only.
SPLITS = {"MRCLAM_Dataset6": {"tune": (1, 2), "test": (3, 4, 5)}}


def one_run(task: dict) -> dict:
    """One (dataset, robot, estimator) run -> its headline metrics (module-level: picklable)."""
    from visnav.pipelines.slam import slam_on_mrclam
    from visnav.pipelines.slam_smoother import smoother_on_mrclam

    folder = dataset_dir(task["dataset"])
    est = task["estimator"]
    if est == "gtsam":
        return {**task, **_gtsam_row(folder, task["robot"])}
    if est == "smoother":
        run = smoother_on_mrclam(folder, task["robot"])
    else:
        run = slam_on_mrclam(folder, task["robot"], init_mode=est.removeprefix("ekf-"))
    m = dict(run.metrics)
    if not m["sequence"]["has_ground_truth"]:
        from slam_mrclam import _map_rmse_swapped  # the Dataset 1 labels check of the EKF benchmark

        m["landmark_rmse_aligned_11_17_exchanged_m"] = _map_rmse_swapped(run, (11, 17))
    return {**task, **{k: v for k, v in m.items() if not isinstance(v, dict)}}


def _gtsam_row(folder, robot: int) -> dict:
    """The GTSAM iSAM2 + batch reference (``ref`` extra), scored like the others (no NEES)."""
    from visnav.datasets import load_mrclam
    from visnav.estimation import integrate_odometry
    from visnav.eval.metrics import ate
    from visnav.pipelines.gtsam_reference import run_gtsam_mrclam

    seq = load_mrclam(folder, robot)
    run = run_gtsam_mrclam(seq)
    t0 = max(float(seq.odometry.t_s[0]), float(seq.ground_truth.t_s[0]))
    dead = integrate_odometry(seq.odometry, seq.ground_truth.interpolate([t0]).poses[0])
    dead = dead.slice_time(seq.ground_truth.t_s[0], seq.ground_truth.t_s[-1])
    m = run.metrics
    return {
        "ate_rmse_m": m["ate_rmse_m"],
        "ate_rmse_aligned_m": m["ate_rmse_aligned_m"],
        "ate_rmse_online_m": m["isam_ate_rmse_m"],  # the iSAM2 pass's final estimate (before batch LM)
        "ate_rmse_causal_m": float("nan"),
        "landmark_rmse_m": m["landmark_rmse_m"],
        "ate_rmse_odometry_m": ate(seq.ground_truth.interpolate(dead.t_s), dead, align=False).rmse_m,
        "nees_mean": float("nan"),
        "n_landmarks": m["n_landmarks"],
        "rejected_observations": m["n_bearings"] - m["n_bearings_used"],
        "realtime_factor": m["duration_s"] / m["runtime_s"],
        "sequence": {"has_ground_truth": True},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="1,2,3,4,5")
    ap.add_argument("--estimators", default="smoother,ekf-inverse-depth,ekf-paper")
    ap.add_argument("--datasets", default="MRCLAM_Dataset6")
    ap.add_argument("--workers", type=int, default=0, help="local processes (0: serial, fair timings)")
    args = ap.parse_args()
    robots = [int(r) for r in args.robots.split(",")]
    estimators = args.estimators.split(",")
    tasks = [
        {"dataset": d, "robot": r, "estimator": e}
        for d in args.datasets.split(",") for e in estimators for r in robots
    ]
    rows = run_many(one_run, tasks, workers=args.workers, progress=False)
    for row in rows:
        base = f"dataset={row['dataset']} estimator={row['estimator']} robot={row['robot']}"
        if "ate_rmse_m" in row:
            online = (
                f" ate_online_m={row['ate_rmse_online_m']:.3f} ate_causal_m={row['ate_rmse_causal_m']:.3f}"
                if "ate_rmse_online_m" in row
                else ""
            )
            print(
                f"{base} ate_m={row['ate_rmse_m']:.3f} ate_aligned_m={row['ate_rmse_aligned_m']:.3f}{online} "
                f"landmark_rmse_m={row['landmark_rmse_m']:.3f} "
                f"odometry_ate_m={row['ate_rmse_odometry_m']:.3f} "
                f"nees_mean={row['nees_mean']:.2f} n_landmarks={row['n_landmarks']} "
                f"rejected={row['rejected_observations']} realtime_factor={row['realtime_factor']:.1f}",
                flush=True,
            )
        else:
            print(
                f"{base} landmark_rmse_aligned_m={row['landmark_rmse_aligned_m']:.3f} "
                "landmark_rmse_aligned_11_17_exchanged_m="
                f"{row['landmark_rmse_aligned_11_17_exchanged_m']:.3f} "
                f"n_landmarks={row['n_landmarks']} realtime_factor={row['realtime_factor']:.1f}",
                flush=True,
            )
    for d in args.datasets.split(","):
        for e in estimators:
            sel = [r for r in rows if r["dataset"] == d and r["estimator"] == e]
            if sel and "ate_rmse_m" in sel[0]:
                for split, members in SPLITS.get(d, {}).items():  # docs/evaluation.md
                    part = [r for r in sel if r["robot"] in members]
                    if part:
                        ate_part = [r["ate_rmse_m"] for r in part]
                        names = ",".join(str(r["robot"]) for r in part)
                        print(
                            f"dataset={d} estimator={e} split={split} robots={names} "
                            f"mean_ate_rmse_m={np.mean(ate_part):.3f} "
                            f"max_ate_rmse_m={np.max(ate_part):.3f} "
                            f"mean_ate_rmse_aligned_m={np.mean([r['ate_rmse_aligned_m'] for r in part]):.3f}",
                            flush=True,
                        )
                ate = [r["ate_rmse_m"] for r in sel]
                ratio = np.mean(ate) / np.mean([r["ate_rmse_odometry_m"] for r in sel])
                keys = ["ate_rmse_aligned_m", "landmark_rmse_m", "ate_rmse_odometry_m", "realtime_factor"]
                if "ate_rmse_online_m" in sel[0]:
                    keys[1:1] = ["ate_rmse_online_m", "ate_rmse_causal_m"]
                means = " ".join(f"mean_{k}={np.mean([r[k] for r in sel]):.3f}" for k in keys)
                print(
                    f"dataset={d} estimator={e} MEAN mean_ate_rmse_m={np.mean(ate):.3f} "
                    f"max_ate_rmse_m={np.max(ate):.3f} {means} "
                    f"ratio_to_dead_reckoning={ratio:.3f}",
                    flush=True,
                )
            elif sel:
                keys = [
                    "landmark_rmse_aligned_m", "landmark_rmse_aligned_11_17_exchanged_m", "realtime_factor"
                ]
                means = " ".join(f"mean_{k}={np.mean([r[k] for r in sel]):.3f}" for k in keys)
                print(f"dataset={d} estimator={e} MEAN {means}", flush=True)


if __name__ == "__main__":
    main()
