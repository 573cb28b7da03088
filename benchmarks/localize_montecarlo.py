"""Monte Carlo of rough-map localisation (paper 000-1) on the campus, from rendered pixels.

* Table 1: ``--runs`` random views (true pose jittered by 1 m / 3 deg around the Table-1 view, rough
  world drawn from the map's uncertainty) and start poses drawn from the paper's prior
  (10 m, 10 m, 10 deg): how often the true pose lies in the final 95% ellipse and the final std is at
  or below the paper's (6.2 m, 3.6 m, 3.0 deg). ``--association jcbb`` (default: joint compatibility +
  iterated EKF) or ``nn`` (the paper's nearest neighbour, one feature type at a time).
* Route: ``--runs`` laps of the campus (odometry + visual update every 4 m): ATE of the EKF and of dead
  reckoning, and the run-averaged NEES per frame against the 95% chi-square band for that many runs;
  per feature type the mean NIS of the fused observations against its band (and against the band of
  values truncated at the 99% association gate), to tell which measurement model is off.

Runs go through :func:`visnav.pipelines.runner.run_many` (local process pool, ``--jobs``; or a Dask
scheduler with ``--scheduler tcp://host:8786``); each task carries its seed, so results do not depend
on the backend.

Usage: python benchmarks/localize_montecarlo.py [--runs 50] [--jobs 2] [--seed 0] [--skip-route]
       [--skip-table1] [--association jcbb|nn] [--route-no-vp]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from visnav.estimation.consistency import consistency_test
from visnav.pipelines.localize import NIS_DOF, PAPER_FINAL_STD, nis_summary, route_scenario, table1_scenario
from visnav.pipelines.runner import run_many


def table1_task(task: dict) -> tuple[bool, list[float], float]:
    r = table1_scenario(
        np.random.default_rng([task["seed"], task["k"]]), jitter=True, association=task["association"]
    )
    s = r.records[-1].std
    e = r.records[-1].mean[:2] - r.true_pose[:2]
    return r.inside_95, [float(s[0]), float(s[1]), float(np.rad2deg(s[2]))], float(np.hypot(*e))


def route_task(task: dict) -> tuple[np.ndarray, float, float, dict[str, np.ndarray]]:
    r = route_scenario(
        np.random.default_rng([task["seed"], 1000 + task["k"]]),
        association=task["association"],
        use_vanishing_points=task["route_vps"],
        max_frames=task.get("max_frames"),
    )
    return r.frame_nees, r.ate_rmse_m, r.ate_rmse_odometry_m, r.nis


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--association", default="jcbb", choices=("jcbb", "nn"))
    ap.add_argument("--skip-route", action="store_true")
    ap.add_argument("--skip-table1", action="store_true")
    ap.add_argument("--route-no-vp", action="store_true", help="route without vanishing-point updates")
    a = ap.parse_args()
    tasks = [
        {"seed": a.seed, "k": k, "association": a.association, "route_vps": not a.route_no_vp}
        for k in range(a.runs)
    ]
    print(f"association={a.association} seed={a.seed} runs={a.runs} route_vps={not a.route_no_vp}")
    if not a.skip_table1:
        t0 = time.perf_counter()
        t1 = run_many(table1_task, tasks, workers=a.jobs, scheduler=a.scheduler)
        inside = np.array([t[0] for t in t1])
        f = np.array([t[1] for t in t1])
        below = np.all(f <= np.array(PAPER_FINAL_STD), axis=1)
        print(f"table1_inside_95_fraction={inside.mean():.3f}")
        print(f"table1_std_at_or_below_paper_fraction={below.mean():.3f}")
        print(f"table1_final_std_median_m_m_deg={np.round(np.median(f, axis=0), 2).tolist()}")
        print(f"table1_final_std_max_m_m_deg={np.round(f.max(axis=0), 2).tolist()}")
        print(f"table1_final_error_median_m={np.median([t[2] for t in t1]):.2f}")
        print(f"table1_wall_s={time.perf_counter() - t0:.1f}")
    if a.skip_route:
        return
    t0 = time.perf_counter()
    rr = run_many(route_task, tasks, workers=a.jobs, scheduler=a.scheduler)
    n = min(len(r[0]) for r in rr)
    values = np.array([r[0][:n] for r in rr])
    ct = consistency_test(values, dof=3)
    ate_ekf, ate_dr = np.mean([r[1] for r in rr]), np.mean([r[2] for r in rr])
    print(f"route_runs={a.runs} route_frames={n}")
    print(f"ate_rmse_m_mean={ate_ekf:.3f}")
    print(f"ate_rmse_odometry_m_mean={ate_dr:.3f}")
    print(f"ate_ratio_ekf_over_dead_reckoning={ate_ekf / ate_dr:.3f}")
    # Bar-Shalom: each frame's run average against the per-step band chi2(N dof)/N (fraction inside,
    # expected 95%), and the average over runs and frames against its own band chi2(N T dof)/(N T)
    print(f"nees_step_band_95={ct.band[0]:.3f},{ct.band[1]:.3f}")
    print(f"nees_fraction_of_frames_in_step_band={ct.fraction_inside:.3f}")
    print(f"nees_median_of_frame_means={np.median(ct.mean):.3f}")
    print(f"nees_time_average={ct.time_average:.3f}")
    lo, hi = ct.time_average_band
    print(f"nees_time_average_band_95={lo:.3f},{hi:.3f} inside={ct.time_average_inside}")
    nis = nis_summary({k: np.concatenate([r[3][k] for r in rr]) for k in NIS_DOF})
    for k in NIS_DOF:
        if f"nis_mean_{k}" in nis:
            lo, hi = nis[f"nis_band_{k}"]
            print(
                f"nis_mean_{k}={nis[f'nis_mean_{k}']:.3f} nis_band_{k}={lo:.3f},{hi:.3f} "
                f"nis_band_gated_{k}={nis[f'nis_band_gated_{k}'][0]:.3f},{nis[f'nis_band_gated_{k}'][1]:.3f} "
                f"nis_count_{k}={nis[f'nis_count_{k}']}"
            )
    print(f"route_wall_s={time.perf_counter() - t0:.1f}")


if __name__ == "__main__":
    main()
