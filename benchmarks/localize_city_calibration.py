"""Calibration of the city localiser's noise models, measured once on calibration seeds of the tune city.

What a user would measure before trusting the filter (``visnav.pipelines.city.CityCalibration``):

* odometry random slip per square-root metre: simulated drives of ``--drives`` routes (seeds
  ``[seed, k]``, 900 by default, kept apart from every reported seed) against their ground truth, RMS of
  the 20 m window errors over the square root of the window (:func:`slip_from_ground_truth`);
* front-end covariance scales: every frame of ``--frames`` along one calibration route, each wall, corner
  and vanishing point scored against its true map feature at the true pose with the true building
  offsets (the smallest NIS, scales set to 1; a corner only against map corners in view); the scale
  is the NIS 95th percentile over the chi-square
  95% quantile (observations with NIS > 100, clutter, left out), as the campus calibration does.

Writes ``--out`` (default ``src/visnav/data/calibration/city.json``) and prints key=value lines.
Usage: python benchmarks/localize_city_calibration.py [--map OSM] [--seed 900] [--drives 4] [--frames 30]
       [--rig paper-small]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from visnav.localization.localizer import RoughMapLocalizer
from visnav.pipelines.city import build_city, city_frontend, load_map, make_rig, slip_from_ground_truth
from visnav.sim.city import render_city_stereo

ROOT = Path(__file__).resolve().parents[1]
TUNE_MAP = ROOT.parent / "shared" / "datasets" / "osm" / "karlsruhe_kitti_2011_09_26_drive_0005.osm"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--map", default=str(TUNE_MAP))
    ap.add_argument("--seed", type=int, default=900)
    ap.add_argument("--drives", type=int, default=4)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--rig", default="paper-small")
    ap.add_argument("--out", default=str(ROOT / "src" / "visnav" / "data" / "calibration" / "city.json"))
    a = ap.parse_args()
    rough = load_map(a.map)
    rig = make_rig(a.rig)
    slips = []
    cities = [build_city(rough, np.random.default_rng([a.seed, k])) for k in range(a.drives)]
    for c in cities:
        slips.append(slip_from_ground_truth(c.ground_truth, c.odometry))
    sd, sy = np.sqrt(np.mean(np.square(slips), axis=0))
    print(f"slip_distance_std_m_per_sqrt_m={sd:.4f} slip_yaw_std_rad_per_sqrt_m={sy:.5f}")
    city = cities[0]
    front = city_frontend(rig)
    loc = RoughMapLocalizer(
        rough,
        rig.camera,
        wall_cov_scale=1.0,
        vp_var_scale=1.0,
        corner_cov_scale=1.0,
        max_range_m=float(min(80.0, rig.camera.fb / 2.5)),
    )
    rng = np.random.default_rng([a.seed, 99])
    offsets = np.nan_to_num(city.world.offsets)
    nis: dict[str, list[float]] = {"wall": [], "corner": [], "vanishing_point": []}
    for n in city.frame_steps[: a.frames]:
        pose = city.ground_truth.poses[n]
        left, right = render_city_stereo(city.world, pose, rig, rng)
        f = front.process(left, right, rng)
        loc.start(pose, np.diag([1e-8, 1e-8, 1e-10]))
        for kind, rows in loc.frame_candidates(f.walls, f.vanishing_points, f.corners).items():
            for row in rows:
                best = np.inf
                for p in row:
                    m = p.make(pose)
                    try:
                        nu = m.residual(p.z, m.predict(pose, offsets[p.building]))
                        S = m.noise_cov()
                    except ValueError:
                        continue
                    if kind == "corner" and (abs(nu[0]) > 0.1 * rig.width_px or S[0, 0] > 100.0):
                        continue  # a map corner out of view or at the image plane: no true match
                    best = min(best, float(nu @ np.linalg.solve(S, nu)))
                if np.isfinite(best):
                    nis[kind].append(best)
    scales = {}
    for kind, q, key in (
        ("wall", 5.991, "wall_cov_scale"),
        ("vanishing_point", 3.841, "vp_var_scale"),
        ("corner", 5.991, "corner_cov_scale"),
    ):
        v = np.array(nis[kind])
        v = v[v < 100.0]
        scales[key] = float(max(1.0, np.quantile(v, 0.95) / q)) if v.size >= 10 else 1.5
        print(
            f"{kind}_n={v.size} {kind}_mean_nis={v.mean() if v.size else float('nan'):.2f} "
            f"{kind}_q95_over_chi2={np.quantile(v, 0.95) / q if v.size else float('nan'):.2f}"
        )
    out = {
        "distance_std_m_per_sqrt_m": float(sd),
        "yaw_std_rad_per_sqrt_m": float(sy),
        **{k: round(v, 3) for k, v in scales.items()},
        "measured_on": f"{Path(a.map).name}, calibration seeds [{a.seed}, 0..{a.drives - 1}], "
        f"{a.frames} frames, rig {a.rig}",
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
