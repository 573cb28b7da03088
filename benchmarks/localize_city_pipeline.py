"""Time per stereo pair of the whole front end at KITTI's 1242 x 375, as a ratio to OpenCV StereoBM alone.

A pair rendered in the Karlsruhe city (KITTI rig: f = 721.5 px, b = 0.54 m) on a street of the map.
Timed side by side in one process, median of ``--repeats``:

* floor: ``cv2.StereoBM`` alone with the front end's parameters (the pipeline cannot be faster);
* front end: StereoBM + walls (regions, RANSAC lines) + sky, skylines, vanishing points, corners;
* front end + EKF: plus the joint association (JCBB) and iterated update of a tracking frame
  (prior 1 m / 3 deg), as on the route.

Target (issue 15): front end / StereoBM <= 4. Prints key=value lines.
Usage: python benchmarks/localize_city_pipeline.py [--repeats 10] [--map OSM]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from visnav.datasets.paths import dataset_dir
from visnav.pipelines.city import CityCalibration, build_city, city_frontend, load_map, make_rig
from visnav.sim.city import render_city_stereo

#: The tune city of the calibration (docs/evaluation.md), found through VISNAV_DATA like every dataset.
TUNE_MAP_NAME = "karlsruhe_kitti_2011_09_26_drive_0005.osm"


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--map", default=None, help=f"default: $VISNAV_DATA/osm/{TUNE_MAP_NAME}")
    ap.add_argument("--frame", type=int, default=10, help="route frame to render")
    a = ap.parse_args()
    rough = load_map(a.map or dataset_dir("osm") / TUNE_MAP_NAME)
    rig = make_rig("kitti")
    city = build_city(rough, np.random.default_rng([1, 0]), frame_every_m=10.0)
    pose = city.ground_truth.poses[city.frame_steps[a.frame]]
    left, right = render_city_stereo(city.world, pose, rig, np.random.default_rng(1))
    fe = city_frontend(rig)
    calib = CityCalibration.load()

    def bm() -> None:
        fe.stereo.compute(left, right)

    def front() -> None:
        fe.process(left, right)

    def front_ekf() -> None:
        f = fe.process(left, right)
        loc = calib.localizer(rough, rig)
        loc.start(pose + [0.5, -0.5, 0.02], np.diag([1.0, 1.0, np.deg2rad(3.0) ** 2]))
        loc.update_frame(f.walls, f.vanishing_points, f.corners)

    front()
    t_bm = _median_s(bm, a.repeats)
    t_fe = _median_s(front, a.repeats)
    t_all = _median_s(front_ekf, max(3, a.repeats // 2))
    f = fe.process(left, right)
    print(
        f"image={rig.width_px}x{rig.height_px} repeats={a.repeats} "
        f"num_disparities={fe.stereo.num_disparities}"
    )
    print(f"walls={len(f.walls)} vanishing_points={len(f.vanishing_points)} corners={len(f.corners)}")
    print(f"stereobm_ms={1e3 * t_bm:.1f}")
    print(f"frontend_ms={1e3 * t_fe:.1f}")
    print(f"frontend_over_stereobm={t_fe / t_bm:.2f} (target <= 4)")
    print(f"frontend_plus_ekf_ms={1e3 * t_all:.1f}")
    print(f"frontend_plus_ekf_over_stereobm={t_all / t_bm:.2f}")


if __name__ == "__main__":
    main()
