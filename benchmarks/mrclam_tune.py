"""Re-choose the MRCLAM constants that were set before the tune/test split, on the tune robots only.

The protocol (docs/evaluation.md, "UTIAS MRCLAM"): constants are chosen on Dataset 6 robots 1-2 and
the test robots 3-5 are only reported. This script runs a grid on robots 1-2 over

* the EKF (inverse depth): the bearing sigma, the iterated update's iterations and the online
  turn-rate calibration switch;
* the smoother: its bearing sigma and robust loss (Huber / Cauchy, each at 1.345 and 2.385 sigma, the
  95 % efficiency points of the two), among the settings that keep the spin-start simulator's maps
  unrotated (the bounds of ``tests/test_slam_spin_start.py``, issue 12's start fix);

ranks every setting by the mean raw ATE over robots 1-2 (the defaults stay unless a setting beats them by
more than ``TIE_M``, 1 cm) (after printing the bearings' residuals against
the ground truth there, what a measured bearing sigma would be), and then runs the chosen setting and the
current defaults on robots 3-5 for the report (the test figures do not enter the choice).

Run: ``.venv/bin/python benchmarks/mrclam_tune.py [--workers 2] [--skip-smoother]``.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from visnav.datasets import dataset_dir
from visnav.pipelines.runner import run_many

TUNE, TEST = (1, 2), (3, 4, 5)
EKF_GRID = {
    "bearing_sigma_rad": (0.02, 0.035, 0.05),
    "iterations": (1, 2, 3, 5),
    "calibration": (False, True),
}
#: The margin a challenger needs: a setting replaces the defaults in use (:func:`current_defaults`) only
#: with a tune mean lower by more than ``TIE_M`` (the tune robots cannot tell millimetres apart: a change
#: of method moves single robots by centimetres).
TIE_M = 0.01
SMOOTHER_GRID = {
    "bearing_sigma_rad": (0.02, 0.035, 0.05),
    "loss": ("huber", "cauchy"),
    "loss_scale": (1.345, 2.385),  # 95 % efficiency on Gaussian data: Huber 1.345, Cauchy 2.385
}


def current_defaults(estimator: str) -> dict:
    """The grid's point that the library uses today (``MRCLAM_DEFAULTS``, the smoother's own defaults)."""
    import inspect

    from visnav.pipelines.slam import MRCLAM_DEFAULTS
    from visnav.pipelines.slam_smoother import mrclam_smoother_settings
    from visnav.slam.smoother import BearingOnlySmoother

    if estimator == "ekf":
        return {
            "bearing_sigma_rad": MRCLAM_DEFAULTS["bearing_sigma_rad"],
            "iterations": MRCLAM_DEFAULTS["iterations"],
            "calibration": bool(MRCLAM_DEFAULTS["calibration"]),
        }
    params = inspect.signature(BearingOnlySmoother).parameters
    return {
        "bearing_sigma_rad": mrclam_smoother_settings()["bearing_sigma_rad"],
        "loss": params["loss"].default,
        "loss_scale": params["loss_scale"].default,
    }


def one_run(task: dict) -> dict:
    """ATE of one (estimator, robot, options) run (module-level: picklable)."""
    from visnav.pipelines.slam import slam_on_mrclam
    from visnav.pipelines.slam_smoother import smoother_on_mrclam

    folder = dataset_dir("MRCLAM_Dataset6")
    if task["estimator"] == "smoother":
        run = smoother_on_mrclam(folder, task["robot"], smoother_options=dict(task["options"]))
    else:
        run = slam_on_mrclam(folder, task["robot"], slam_options=dict(task["options"]))
    m = run.metrics
    return {**task, "ate_m": float(m["ate_rmse_m"]), "ate_aligned_m": float(m["ate_rmse_aligned_m"])}


def spin_start_run(task: dict) -> dict:
    """The smoother on one spin-start simulator run (``visnav.sim.mrclam_like``, the tune simulator of
    issue 12's "start that cannot rotate the map"): the map's rotation [deg] and the ATE [m]."""
    from visnav.eval import align_se2
    from visnav.eval.metrics import ate
    from visnav.pipelines.slam_smoother import make_smoother, mrclam_smoother_settings
    from visnav.sim.mrclam_like import SpinStartScenario, simulate_spin_start

    scenario = SpinStartScenario(stall_s=8.0) if task["scenario"] == "stall" else SpinStartScenario()
    run = simulate_spin_start(scenario, np.random.default_rng(task["seed"]))
    res = make_smoother(mrclam_smoother_settings(), **task["options"]).run(
        run.odometry,
        run.obs_t_s,
        run.obs_ids,
        run.obs_bearing_rad,
        start_pose=run.truth.poses[0],
        start_cov=np.diag([1e-6, 1e-6, 1e-6]),
        rng=np.random.default_rng(0),
    )
    ids, means, _ = res.landmark_arrays()
    rotation = float(np.degrees(align_se2(means, np.array([run.landmarks[int(i)] for i in ids]))[2]))
    error = ate(run.truth.interpolate(res.trajectory.t_s), res.trajectory, align=False).rmse_m
    return {**task, "rotation_deg": rotation, "ate_m": float(error)}


def spin_start_admissible(settings: list[dict], workers: int) -> list[dict]:
    """The smoother settings that keep the spin-start maps unrotated: |rotation| < 6 deg and ATE < 0.4 m
    on both scenarios x seeds 0-3 (the bounds of ``tests/test_slam_spin_start.py``)."""
    tasks = [
        {"scenario": sc, "seed": seed, "options": o}
        for o in settings
        for sc in ("over-turn", "stall")
        for seed in range(4)
    ]
    rows = run_many(spin_start_run, tasks, workers=workers)
    keep = []
    for o in settings:
        mine = [r for r in rows if r["options"] == o]
        rot = max(abs(r["rotation_deg"]) for r in mine)
        err = max(r["ate_m"] for r in mine)
        ok = rot < 6.0 and err < 0.4
        print(
            f"  spin start {o}: worst rotation {rot:.1f} deg, worst ATE {err:.3f} m: "
            f"{'admissible' if ok else 'rejected'}",
            flush=True,
        )
        if ok:
            keep.append(o)
    return keep


def _grid(grid: dict) -> list[dict]:
    return [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]


def _table(rows: list[dict], robots: tuple[int, ...]) -> list[tuple[float, str, dict]]:
    by_setting: dict[str, dict[int, float]] = {}
    options_of: dict[str, dict] = {}
    for r in rows:
        key = repr(sorted(r["options"].items()))
        by_setting.setdefault(key, {})[r["robot"]] = r["ate_m"]
        options_of[key] = r["options"]
    out = []
    for key, ates in by_setting.items():
        out.append((float(np.mean([ates[k] for k in robots])), key, options_of[key]))
        cells = " ".join(f"r{k} {ates[k]:.3f}" for k in robots)
        print(f"  {key}: {cells} mean {out[-1][0]:.3f} worst {max(ates[k] for k in robots):.3f}", flush=True)
    return sorted(out, key=lambda t: t[0])


def tune_and_report(estimator: str, grid: dict, workers: int) -> None:
    settings = _grid(grid)
    if estimator == "smoother":
        print(f"{estimator}: the spin-start simulator (tune data of the start fix)", flush=True)
        settings = spin_start_admissible(settings, workers)
    tasks = [{"estimator": estimator, "robot": k, "options": o} for o in settings for k in TUNE]
    print(f"{estimator}: {len(settings)} settings on the tune robots {TUNE}", flush=True)
    ranked = _table(run_many(one_run, tasks, workers=workers), TUNE)
    best_mean, _, best = ranked[0]
    defaults = current_defaults(estimator)
    current = [(m, o) for m, _, o in ranked if o == defaults]
    if current and current[0][0] <= best_mean + TIE_M:
        best_mean, best = current[0]
        print(f"{estimator}: the defaults are within {TIE_M} m of the best tune mean: kept", flush=True)
    print(f"{estimator}: chosen on robots {TUNE}: {best} (tune mean {best_mean:.3f})", flush=True)
    report = [{"estimator": estimator, "robot": k, "options": best} for k in TEST]
    report += [{"estimator": estimator, "robot": k, "options": {}} for k in TEST]
    print(f"{estimator}: test robots {TEST}, chosen setting and the current defaults ({{}}):", flush=True)
    _table(run_many(one_run, report, workers=workers), TEST)


def bearing_residuals(robots: tuple[int, ...] = TUNE) -> None:
    """The bearings' residuals against the ground truth (true pose interpolated at each bearing, surveyed
    landmark): what a measured bearing sigma would be, before the filters' own inflation."""
    from visnav.datasets import load_mrclam
    from visnav.geometry import wrap_angle

    for robot in robots:
        seq = load_mrclam(dataset_dir("MRCLAM_Dataset6"), robot)
        m, gt, lms = seq.landmark_measurements, seq.ground_truth, seq.landmarks
        keep = (m.t_s >= gt.t_s[0]) & (m.t_s <= gt.t_s[-1]) & np.isin(m.subject, list(lms))
        t_unique, back = np.unique(m.t_s[keep], return_inverse=True)
        pose = gt.interpolate(t_unique).poses[back]
        lm = np.array([lms[int(k)] for k in m.subject[keep]])
        r = wrap_angle(m.bearing_rad[keep] - np.arctan2(*(lm - pose[:, :2])[:, ::-1].T) + pose[:, 2])
        mad = 1.4826 * np.median(np.abs(r - np.median(r)))
        print(f"robot {robot}: {r.size} bearings, residual std {r.std():.4f} rad, robust (MAD) {mad:.4f} rad")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=0, help="local processes (0: serial)")
    ap.add_argument("--skip-smoother", action="store_true")
    ap.add_argument("--skip-ekf", action="store_true")
    args = ap.parse_args()
    bearing_residuals()
    if not args.skip_ekf:
        tune_and_report("ekf", EKF_GRID, args.workers)
    if not args.skip_smoother:
        tune_and_report("smoother", SMOOTHER_GRID, args.workers)


if __name__ == "__main__":
    main()
