"""A smoother whose cost does not grow (issue 16): time per keyframe over a long run, and the price in ATE.

``--estimator smoother`` keeps a window of ``window_s`` (180 s) of keyframes and marginalises the older ones
into a prior on the first kept pose and the landmarks (:class:`visnav.slam.smoother.BearingOnlySmoother`,
fixed lag). Beside it, in the same process, the batch smoother (``window_s=None``: every keyframe kept,
the whole graph re-solved every ``solve_every_s``). Printed per run:

* ``per_keyframe_ms_at_10min`` / ``_at_60min`` (or at the end of a shorter recording): the wall time of
  the online steps (append, re-solve, marginalise) finished within +-1 minute of that time, divided by the
  keyframes they added (median over those steps), for both estimators, and their ratio;
* ``ate_m`` of each final estimate and ``ate_ratio_fixed_lag_to_batch`` (the fixed lag's own estimate:
  every keyframe back-substituted from the conditionals kept at marginalisation; no batch pass).

``fixed_lag_iterations_per_step_at_10min`` / ``_at_late``: the Levenberg-Marquardt iterations of those
steps (the work per step; the wall times also carry the load of a shared machine). Also
``ate_aligned_*`` (after an SE(2) fit), ``fixed_lag_rms_from_batch_m`` (the RMS position difference of
the two final estimates) and ``gated_bearings`` (refused by the fixed lag's validation gate).

Runs: the living room for ``--laps`` laps (51 laps, about 60 minutes; bearings from geometry, 5 Hz), or
with ``--room-bag FILE`` a recorded room (``visnav sim record --laps 51 --max-time 3700``: the frames
recognised from the bag's pixels once, as ``visnav slam --bag`` does, then both estimators on those
bearings); every robot of MRCLAM Dataset 6 (15 minutes each: there ``_at_60min`` is the end of the
recording), and with ``--dataset1`` of Dataset 1 (25 minutes; no robot ground truth there, so only the
times and the fixed lag's distance from the batch). The machine is shared: the ratios, measured side by
side in one run, are what counts.

    .venv/bin/python benchmarks/slam_smoother_cost.py [--laps 51 | --room-bag FILE [--objects DIR]]
        [--robots 1,2,3,4,5] [--dataset1] [--skip-room] [--skip-mrclam] [--room-batch-solve-every-s 30]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from visnav.eval.metrics import ate


def per_keyframe_ms(sm, t_s: float) -> float:
    """Median over the online steps ending within +-60 s of ``t_s`` (data time from the start) of the
    step's wall time per keyframe it added, ms."""
    t = sm.chunk_t_s_ - sm.chunk_t_s_[0] + sm.solve_every_s
    sel = (np.abs(t - t_s) <= 60.0) & (sm.chunk_keyframes_ > 0)
    if not np.any(sel):
        return float("nan")
    return float(1e3 * np.median(np.asarray(sm.solve_s_)[sel] / sm.chunk_keyframes_[sel]))


def iterations_per_step(sm, t_s: float) -> float:
    """Mean LM iterations of the online steps ending within +-60 s of ``t_s``: the work per step, which
    a loaded machine does not change (the wall times above it do)."""
    t = sm.chunk_t_s_ - sm.chunk_t_s_[0] + sm.solve_every_s
    sel = np.abs(t - t_s) <= 60.0
    return float(np.mean(sm.chunk_iterations_[sel])) if np.any(sel) else float("nan")


def compare(name: str, odometry, t_s, ids, z, start, truth, make, batch_every_s: float) -> None:
    """Both estimators on one log; ``truth=None`` (a recording without it): the ATE columns give way
    to the fixed lag's RMS position difference from the batch estimate."""
    rows, trajectories = {}, {}
    for label, kw in (("fixed_lag", {}), ("batch", {"window_s": None, "solve_every_s": batch_every_s})):
        sm = make(**kw)
        t0 = time.perf_counter()
        res = sm.run(odometry, t_s, ids, z, start_pose=start, start_cov=np.diag([1e-6, 1e-6, 1e-6]))
        wall = time.perf_counter() - t0
        trajectories[label] = res.trajectory
        if truth is None:
            rows[label] = (sm, float("nan"), float("nan"), wall)
            continue
        est = res.trajectory.slice_time(truth.t_s[0], truth.t_s[-1])
        ref = truth.interpolate(est.t_s)
        rows[label] = (sm, ate(ref, est, align=False).rmse_m, ate(ref, est, align=True).rmse_m, wall)
    gap = trajectories["fixed_lag"].poses[:, :2] - trajectories["batch"].poses[:, :2]
    lag_vs_batch = float(np.sqrt(np.mean(np.sum(gap**2, axis=1))))
    duration = float(odometry.t_s[-1] - odometry.t_s[0])
    late = min(3600.0, duration - 60.0)
    lag, batch = rows["fixed_lag"][0], rows["batch"][0]
    f10, f60 = per_keyframe_ms(lag, 600.0), per_keyframe_ms(lag, late)
    b10, b60 = per_keyframe_ms(batch, 600.0), per_keyframe_ms(batch, late)
    print(
        f"run={name} duration_min={duration / 60:.1f} late_min={late / 60:.1f} keyframes={lag.n_nodes_} "
        f"fixed_lag_per_keyframe_ms_at_10min={f10:.2f} fixed_lag_per_keyframe_ms_at_late={f60:.2f} "
        f"fixed_lag_ratio_late_to_10min={f60 / f10:.2f} "
        f"batch_per_keyframe_ms_at_10min={b10:.2f} batch_per_keyframe_ms_at_late={b60:.2f} "
        f"batch_ratio_late_to_10min={b60 / b10:.2f} "
        f"fixed_lag_iterations_per_step_at_10min={iterations_per_step(lag, 600.0):.2f} "
        f"fixed_lag_iterations_per_step_at_late={iterations_per_step(lag, late):.2f} "
        f"ate_fixed_lag_m={rows['fixed_lag'][1]:.3f} ate_batch_m={rows['batch'][1]:.3f} "
        f"ate_ratio_fixed_lag_to_batch={rows['fixed_lag'][1] / rows['batch'][1]:.3f} "
        f"ate_aligned_fixed_lag_m={rows['fixed_lag'][2]:.3f} ate_aligned_batch_m={rows['batch'][2]:.3f} "
        f"fixed_lag_rms_from_batch_m={lag_vs_batch:.3f} gated_bearings={lag.graph_.n_gated} "
        f"wall_fixed_lag_s={rows['fixed_lag'][3]:.1f} wall_batch_s={rows['batch'][3]:.1f} "
        f"batch_solve_every_s={batch_every_s:g}",
        flush=True,
    )


def living_room(laps: int, batch_every_s: float) -> None:
    from visnav.pipelines.slam import LIVING_ROOM_DEFAULTS, geometric_bearings
    from visnav.pipelines.slam_smoother import make_smoother
    from visnav.sim import run_living_room
    from visnav.sim.living_room import LivingRoomScenario

    # the scenario stops at 30 minutes (max_duration_s 1800): lift that so the laps set the length
    scenario = dataclasses.replace(LivingRoomScenario(), max_duration_s=4 * 3600.0)
    sim = run_living_room(seed=0, laps=laps, scenario=scenario)
    stream = geometric_bearings(sim, camera_rate_hz=5.0, seed=0)

    def make(**kw):
        return make_smoother(LIVING_ROOM_DEFAULTS, **kw)

    compare(
        f"living-room-{laps}-laps",
        sim.odometry,
        stream.t_s,
        stream.object_id,
        stream.bearing_rad,
        sim.ground_truth.poses[0],
        sim.ground_truth,
        make,
        batch_every_s,
    )


def room_bag_inputs(path: str, objects: str | None = None, cache: str | None = None) -> tuple:
    """A recorded room (``visnav sim record``) as the smoother's inputs: odometry, bearing times, ids and
    bearings (the frames recognised once, as ``visnav slam --bag`` does), start pose, ground truth.
    ``cache``: an ``.npz`` the recognised bearings are written to, and read from when it exists (the
    recognition of a 60-minute bag takes about 20 minutes here)."""
    from pathlib import Path

    from visnav.datasets.bags import BagSource
    from visnav.datasets.objects import load_object_database
    from visnav.pipelines.record import objects_folder_for
    from visnav.pipelines.slam import recognise_frames

    bag = Path(path)
    source = BagSource(
        bag, odom_topic="/odom", image_topic="/camera/image_raw", camera_info_topic="/camera/camera_info",
        truth_topic="/ground_truth/odom",
    )
    if cache is not None and Path(cache).exists():
        with np.load(cache) as saved:
            t_s, ids, z = saved["t_s"], saved["object_id"], saved["bearing_rad"]
    else:
        database, _ = load_object_database(Path(objects) if objects else objects_folder_for(bag))
        t0 = time.perf_counter()
        stream = recognise_frames(source, database, seed=0, camera_yaw_rad=source.camera_yaw_rad())
        print(f"recognised {stream.t_s.size} bearings in {time.perf_counter() - t0:.0f} s", flush=True)
        t_s, ids, z = stream.t_s, stream.object_id, stream.bearing_rad
        if cache is not None:
            np.savez(cache, t_s=t_s, object_id=ids, bearing_rad=z)
    return source.odometry(), t_s, ids, z, source.start_pose(), source.ground_truth()


def room_bag(path: str, objects: str | None, batch_every_s: float, cache: str | None = None) -> None:
    """A recorded room: both estimators on the same recognised bearings (:func:`room_bag_inputs`)."""
    from pathlib import Path

    from visnav.pipelines.slam import LIVING_ROOM_DEFAULTS
    from visnav.pipelines.slam_smoother import make_smoother

    def make(**kw):
        return make_smoother(LIVING_ROOM_DEFAULTS, **kw)

    compare(f"room-bag-{Path(path).stem}", *room_bag_inputs(path, objects, cache), make, batch_every_s)


def mrclam(robot: int, batch_every_s: float, dataset: str = "MRCLAM_Dataset6") -> None:
    from visnav.datasets import dataset_dir
    from visnav.pipelines.slam_smoother import make_smoother, mrclam_inputs, mrclam_smoother_settings

    odo, meas, start, truth, _ = mrclam_inputs(dataset_dir(dataset), robot)

    def make(**kw):
        return make_smoother(mrclam_smoother_settings(), **kw)

    compare(
        f"mrclam-{dataset.removeprefix('MRCLAM_').lower()}-robot{robot}",
        odo,
        meas.t_s,
        meas.subject,
        meas.bearing_rad,
        start,
        truth,
        make,
        batch_every_s,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=51)
    ap.add_argument("--robots", default="1,2,3,4,5")
    ap.add_argument("--skip-room", action="store_true")
    ap.add_argument("--skip-mrclam", action="store_true")
    ap.add_argument(
        "--dataset1", action="store_true",
        help="also MRCLAM Dataset 1 (25 minutes, no robot ground truth: the fixed lag against the batch)",
    )
    ap.add_argument("--room-bag", help="a recorded room (visnav sim record) instead of the direct room run")
    ap.add_argument("--objects", help="with --room-bag: its object folder (default: <bag>.objects)")
    ap.add_argument("--cache", help="with --room-bag: .npz of the recognised bearings (written, then read)")
    ap.add_argument(
        "--room-batch-solve-every-s",
        type=float,
        default=30.0,
        help="re-solve period of the batch comparison in the long room run (MRCLAM: 5 s, as the fixed lag)",
    )
    args = ap.parse_args()
    if not args.skip_mrclam:
        for robot in (int(r) for r in args.robots.split(",")):
            mrclam(robot, 5.0)
            if args.dataset1:
                mrclam(robot, 5.0, "MRCLAM_Dataset1")
    if not args.skip_room:
        if args.room_bag:
            room_bag(args.room_bag, args.objects, args.room_batch_solve_every_s, args.cache)
        else:
            living_room(args.laps, args.room_batch_solve_every_s)


if __name__ == "__main__":
    main()
