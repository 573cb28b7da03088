"""Global start on a real city map: record the front end's output once per start, then replay the
particle filter (and the EKF it hands over to) on it with any :class:`GlobalStart` settings.

Recording 50 starts of 55 frames (the stereo renders of the city and the front end's walls, skyline,
vanishing points and corners) took about 0.06 s of CPU per frame here (2026-12-21, 2-core VM); replaying
one start's filter and EKF on them about 14 s of CPU, most of it the EKF's joint association and the
particles' ray cast. Recording once lets the filter's settings be compared on identical inputs (``--pf``
given several times), as :func:`visnav.pipelines.city.global_once` runs them (same starts, same draws).

Run: ``python benchmarks/global_start_replay.py --map ../shared/datasets/osm/CITY.osm --seed 1
--starts 50 --jobs 2 [--quiet] [--pf '{"street_off_share": null}' --pf '{}'] [--ekf '{...}']``; the
recordings are kept under ``runs/global-start-cache/``."""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path

import numpy as np

from visnav.pipelines.city import (
    GLOBAL_MAX_FRAMES,
    GLOBAL_TRACK_FRAMES,
    CityCalibration,
    GlobalRun,
    _city_from_task,
    global_start_frame,
    global_start_frames,
    global_summary,
    replay_global_start,
)
from visnav.pipelines.runner import run_many


def record_start(task: dict) -> dict:
    """Every frame of one global start, drawn as ``visnav.pipelines.city.global_task`` draws them."""
    _, city, rig = _city_from_task(task)
    rng = np.random.default_rng([task["seed"], 2, task["k"]])
    start_frame = global_start_frame(rng, len(city.frame_steps), task["max_frames"], GLOBAL_TRACK_FRAMES)
    r_off, r_pf, r_img = rng.spawn(3)
    n_frames = task["max_frames"] + GLOBAL_TRACK_FRAMES
    start = global_start_frames(city, rig, start_frame, r_off, r_img, n_frames=n_frames)
    return {**start, "steps": list(start["steps"]), "pf_rng_state": r_pf.bit_generator.state, "task": task}


_CITIES: dict[str, tuple] = {}


def replay_task(task: dict) -> tuple[int, GlobalRun]:
    """Replay one recorded start (``task["record"]``, a cache path) with the task's filter options."""
    rec = pickle.loads(Path(task["record"]).read_bytes())
    key = json.dumps(rec["task"] | {"k": None}, sort_keys=True)
    if key not in _CITIES:
        _, city, rig = _city_from_task(rec["task"])
        _CITIES.clear()
        _CITIES[key] = (city, rig, CityCalibration.load())
    city, rig, calib = _CITIES[key]
    run = replay_global_start(
        city,
        rig,
        calib,
        {**rec, "steps": iter(rec["steps"])},
        n_particles=task["particles"],
        max_frames=task["max_frames"],
        track_frames=GLOBAL_TRACK_FRAMES,
        pf_options=task["pf"],
        ekf_options=task["ekf"],
    )
    return rec["task"]["k"], run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--starts", type=int, default=10)
    parser.add_argument("--first", type=int, default=0, help="index of the first start")
    parser.add_argument("--rig", default="paper-small")
    parser.add_argument("--particles", type=int, default=2000)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument(
        "--pf", action="append", default=None, help="GlobalStart options as JSON (repeatable: compared)"
    )
    parser.add_argument("--ekf", default="{}", help="options of the EKF handed over to, as JSON")
    parser.add_argument(
        "--max-frames", type=int, default=GLOBAL_MAX_FRAMES, help="frames the particles may take to converge"
    )
    parser.add_argument("--quiet", action="store_true", help="the summary line of each setting only")
    parser.add_argument("--cache", type=Path, default=Path("runs/global-start-cache"))
    args = parser.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    tasks = [
        {
            "map": str(args.map),
            "route": None,
            "seed": args.seed,
            "rig": args.rig,
            "frame_every_m": 5.0,
            "max_frames": args.max_frames,
            "k": k,
        }
        for k in range(args.first, args.first + args.starts)
    ]
    def cache_path(task: dict) -> Path:
        name = f"{args.map.stem}_s{args.seed}_{task['rig']}_f{task['max_frames']}_k{task['k']}.pkl"
        return args.cache / name

    paths = [cache_path(t) for t in tasks]
    todo = [t for t, p in zip(tasks, paths, strict=True) if not p.is_file()]
    for rec in run_many(record_start, todo, workers=args.jobs):
        cache_path(rec["task"]).write_bytes(pickle.dumps(rec))
    for text in args.pf or ["{}"]:
        options = json.loads(text)
        jobs = [
            {"record": str(p), "pf": options, "ekf": json.loads(args.ekf), "particles": args.particles,
             "max_frames": args.max_frames}
            for p in paths
        ]
        runs = []
        for k, run in run_many(replay_task, jobs, workers=args.jobs):
            runs.append(run)
            if not args.quiet:
                print(f"start {k}: {run}")
        summary = global_summary(runs)
        print(
            f"{args.map.stem} seed {args.seed} starts {len(runs)} pf {json.dumps(options)} ekf {args.ekf}: "
            f"success {summary['global_init_success_rate']:.2f} converged "
            f"{summary['global_init_converged_rate']:.2f} frames "
            f"{summary['global_init_frames_to_converge_median']:.1f} final error median "
            f"{summary['global_init_final_error_m_median']:.1f} m",
            flush=True,
        )


if __name__ == "__main__":
    main()
