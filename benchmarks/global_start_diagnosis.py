"""Why global starts fail: three measurements on the recordings of ``benchmarks/global_start_replay.py``.

Per recorded start (``runs/global-start-cache/``, written by that benchmark; run it first):

1. **coverage of the start cloud**: how many of the particles ``GlobalStart.start`` draws lie within
   2 m / 5 deg and within 4 m / 10 deg of the true pose;
2. **the particles alone**: the particle filter run on past its convergence, without the EKF: is its mean
   within 3 m and 5 deg of the truth ``track`` frames after converging (the success rule of
   :func:`visnav.pipelines.city.global_once`, which judges the EKF at that frame instead);
3. **what the EKF pairs**: the EKF started as :func:`visnav.pipelines.city.replay_global_start` starts
   it, tracking for ``track`` frames; per start its success, its hand-over error, and the frames from
   the hand-over on in which it paired no wall.

The truth enters only the printed errors. Prints one line per start and a summary: the median particle
counts, the success count of the particles alone against the EKF's, and, over the starts the EKF fails
although handed over less than 10 m and 90 deg off, the frames without a paired wall.

Run: ``.venv/bin/python benchmarks/global_start_diagnosis.py --map
../shared/datasets/osm/karlsruhe_kitti_2011_09_26_drive_0005.osm --seed 1 --starts 50 --jobs 1``
(the tune city; 24 min with ``--jobs 1`` on the 2-core development VM, the test suite beside it).
"""

from __future__ import annotations

import argparse
import copy
import pickle
from pathlib import Path

import numpy as np

from visnav.geometry import wrap_angle
from visnav.localization.global_start import GlobalStart
from visnav.pipelines.city import (
    GLOBAL_TRACK_FRAMES,
    HANDOVER_CORNER_STD_M,
    CityCalibration,
    _city_from_task,
    _predict,
)
from visnav.pipelines.runner import run_many

_CITY: dict[str, tuple] = {}


def _errors(pose: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    e = pose - truth
    return float(np.hypot(*e[:2])), float(abs(np.rad2deg(wrap_angle(e[2]))))


def diagnose(task: dict) -> dict:
    rec = pickle.loads(Path(task["record"]).read_bytes())
    if "city" not in _CITY:
        _, city, rig = _city_from_task(rec["task"])
        _CITY["city"] = (city, rig, CityCalibration.load())
    city, rig, calib = _CITY["city"]
    r_pf = np.random.default_rng()
    r_pf.bit_generator.state = rec["pf_rng_state"]
    pf = GlobalStart(
        city.rough, rig.camera, n_particles=task["particles"],
        distance_std_m_per_sqrt_m=calib.distance_std_m_per_sqrt_m,
        yaw_std_rad_per_sqrt_m=calib.yaw_std_rad_per_sqrt_m, camera_height_m=rig.camera_height_m,
    )
    pf.start(rec["centre"], 60.0, r_pf)
    steps = rec["steps"]
    truth0 = steps[0]["truth"]
    d = np.hypot(*(pf.particles[:, :2] - truth0[:2]).T)
    h = np.abs(np.rad2deg(wrap_angle(pf.particles[:, 2] - truth0[2])))
    out = {
        "k": rec["task"]["k"], "near_2m_5deg": int(((d < 2) & (h < 5)).sum()),
        "near_4m_10deg": int(((d < 4) & (h < 10)).sum()), "converged": False,
    }
    loc, alone, tracked, no_wall = None, None, 0, 0
    for k, step in enumerate(steps):
        if loc is None:
            pf.predict(*step["increment"], r_pf)
            pf.update(step["walls"], step.get("skyline_v"))
            est = pf.estimate()
            if not est.converged:
                if k == task["max_frames"] - 1:
                    break
                continue
            out["converged"] = True
            out["handover_error_m"], out["handover_error_deg"] = _errors(est.mean, step["truth"])
            alone = copy.deepcopy(pf)
            loc = calib.localizer(city.rough, rig, corner_max_position_std_m=HANDOVER_CORNER_STD_M)
            loc.start(est.mean, pf.handover_covariance(est.cov))
            walls, _, _ = loc.update_frame(step["walls"], step["vanishing_points"], step["corners"])
            no_wall += walls.n_matched == 0
            continue
        alone.predict(*step["increment"], r_pf)
        alone.update(step["walls"], step.get("skyline_v"))
        _predict(loc, city.odometry, *step["odometry_span"])
        walls, _, _ = loc.update_frame(step["walls"], step["vanishing_points"], step["corners"])
        tracked += 1
        no_wall += walls.n_matched == 0
        if tracked >= task["track"]:
            break
    if loc is not None and tracked >= task["track"]:
        ekf_m, ekf_deg = _errors(loc.pose, step["truth"])
        pf_m, pf_deg = _errors(alone.estimate().mean, step["truth"])
        out |= {
            "ekf_success": ekf_m < 3.0 and ekf_deg < 5.0, "alone_success": pf_m < 3.0 and pf_deg < 5.0,
            "ekf_error_m": ekf_m, "alone_error_m": pf_m, "frames": tracked + 1,
            "frames_without_wall": no_wall,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--starts", type=int, default=50)
    ap.add_argument("--rig", default="paper-small")
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--max-frames", type=int, default=50)
    ap.add_argument("--track", type=int, default=GLOBAL_TRACK_FRAMES)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=Path("runs/global-start-cache"))
    args = ap.parse_args()
    paths = [
        args.cache / f"{args.map.stem}_s{args.seed}_{args.rig}_f{args.max_frames}_k{k}.pkl"
        for k in range(args.starts)
    ]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise SystemExit(f"{missing[0]}: not recorded; run benchmarks/global_start_replay.py first")
    tasks = [
        {"record": str(p), "particles": args.particles, "max_frames": args.max_frames, "track": args.track}
        for p in paths
    ]
    rows = run_many(diagnose, tasks, workers=args.jobs)
    for r in rows:
        print(r)
    judged = [r for r in rows if "ekf_success" in r]
    failing = [
        r for r in judged
        if not r["ekf_success"] and r["handover_error_m"] < 10.0 and r["handover_error_deg"] < 90.0
    ]
    print(
        f"{args.map.stem} seed {args.seed} starts {len(rows)}: particles within 2 m / 5 deg median "
        f"{np.median([r['near_2m_5deg'] for r in rows]):.1f} (none in "
        f"{sum(r['near_2m_5deg'] == 0 for r in rows)}), within 4 m / 10 deg median "
        f"{np.median([r['near_4m_10deg'] for r in rows]):.1f}; {args.track} frames after converging "
        f"within 3 m / 5 deg: particles alone {sum(r['alone_success'] for r in judged)}, EKF "
        f"{sum(r['ekf_success'] for r in judged)}; EKF failures handed over < 10 m / 90 deg off: "
        f"{len(failing)}, frames from the hand-over on without a paired wall "
        f"{sum(r['frames_without_wall'] for r in failing)} of {sum(r['frames'] for r in failing)}",
        flush=True,
    )


if __name__ == "__main__":
    main()
