"""Route ATE on city seeds with three corner treatments: every detected corner, none, wall-end corners.

The table of the README's city section ("The corner rule") and of ``docs/evaluation.md``: for each seed
the same world, route, odometry and image noise (``visnav localize --world city`` draws them the same way)
are tracked by the route EKF of :func:`visnav.pipelines.city.city_route` three times:

* ``every``: the front end keeps every corner the skyline gives (the rule off);
* ``none``: no corner is fused (the localiser's ``corner_max_position_std_m`` set below any std);
* ``wall-end``: the front end as shipped (``corners_at_wall_ends``, one SAD window).

Prints one ``key=value`` line per seed and variant: ATE, dead reckoning and their ratio (target <= 0.25).
Karlsruhe is the tune city (docs/evaluation.md); other maps are reported only.

Usage: python benchmarks/city_corner_rule.py [--map OSM] [--seeds 1,2,3,4,5] [--variants every,none,wall-end]
       [--max-frames 100] [--jobs 2]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from unittest import mock

import numpy as np

from visnav.datasets.paths import dataset_dir
from visnav.pipelines import city as city_pipeline
from visnav.pipelines.runner import run_many

TUNE_MAP = "karlsruhe_kitti_2011_09_26_drive_0005.osm"
VARIANTS = ("every", "none", "wall-end")


class _Calibration:
    """The shipped calibration, its localiser built with extra options."""

    def __init__(self, base: city_pipeline.CityCalibration, options: dict) -> None:
        self.base, self.options = base, options

    def localizer(self, rough, rig, **overrides):
        return self.base.localizer(rough, rig, **(self.options | overrides))


def _every_corner_frontend(rig, **kwargs):
    front = _SHIPPED_FRONTEND(rig, **kwargs)
    front.corner_wall_px = None
    return front


_SHIPPED_FRONTEND = city_pipeline.city_frontend


def one_route(task: dict) -> dict:
    """ATE of one (seed, variant) route (module-level: picklable)."""
    rough = city_pipeline.load_map(task["map"])
    city = city_pipeline.build_city(rough, np.random.default_rng([task["seed"], 0]), frame_every_m=5.0)
    rig = city_pipeline.make_rig("paper-small")
    calib = city_pipeline.CityCalibration.load()
    options = {"corner_max_position_std_m": 1e-9} if task["variant"] == "none" else {}
    frontend = _every_corner_frontend if task["variant"] == "every" else _SHIPPED_FRONTEND
    with mock.patch.object(city_pipeline, "city_frontend", frontend):
        res = city_pipeline.city_route(
            city,
            rig,
            _Calibration(calib, options),  # type: ignore[arg-type]
            np.random.default_rng([task["seed"], 3]),
            max_frames=task["max_frames"],
        )
    return {**task, "ate_m": res.ate_rmse_m, "dead_reckoning_m": res.ate_rmse_odometry_m}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", type=Path, default=None, help=f"OSM file (default: the tune city {TUNE_MAP})")
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--max-frames", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    osm = args.map or dataset_dir("osm") / TUNE_MAP
    variants = args.variants.split(",")
    if not set(variants) <= set(VARIANTS):
        raise SystemExit(f"--variants must be among {', '.join(VARIANTS)}")
    tasks = [
        {"map": str(osm), "seed": int(s), "variant": v, "max_frames": args.max_frames}
        for s in args.seeds.split(",")
        for v in variants
    ]
    for r in run_many(one_route, tasks, workers=args.jobs):
        print(
            f"map={Path(r['map']).stem} seed={r['seed']} variant={r['variant']} ate_m={r['ate_m']:.2f} "
            f"dead_reckoning_m={r['dead_reckoning_m']:.2f} ratio={r['ate_m'] / r['dead_reckoning_m']:.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
