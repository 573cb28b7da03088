"""How the fixed lag's map turns through its marginal prior (issue 16): heading error over a recorded hour.

On a recorded room (``visnav sim record --laps 51 --max-time 3700``; bearings recognised from its pixels,
cached as in ``benchmarks/slam_smoother_cost.py``), three estimators on the same bearings: the full batch
solve (re-solved every 30 s), the 180-s fixed lag with its marginal prior re-expanded about the current
estimate (``gauge_consistent_prior=True``, the default) and with the prior as formed (``False``). For each,
the heading error of the online estimate (each keyframe as the first re-solve that contains it left it)
against the ground truth, averaged over 60-s bins, and the final ATE; a PNG of the three curves.

    .venv/bin/python benchmarks/smoother_heading_drift.py --room-bag room51.mcap --cache b.npz
        [--out docs/img/smoother_heading_drift.png]
"""

from __future__ import annotations

import argparse
import io

import numpy as np

from visnav.eval.metrics import ate
from visnav.geometry import wrap_angle

VARIANTS = {
    "batch": {"window_s": None, "solve_every_s": 30.0},
    "fixed lag 180 s, prior re-expanded": {},
    "fixed lag 180 s, prior as formed": {"gauge_consistent_prior": False},
}


def heading_error_deg(estimate, truth, bin_s: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """Mean heading error [deg] of ``estimate`` against ``truth`` per ``bin_s`` bin (bin centres [min])."""
    est = estimate.slice_time(truth.t_s[0], truth.t_s[-1])
    err = np.degrees(wrap_angle(est.poses[:, 2] - truth.interpolate(est.t_s).poses[:, 2]))
    t = est.t_s - est.t_s[0]
    k = (t // bin_s).astype(int)
    means = np.bincount(k, weights=err) / np.maximum(np.bincount(k), 1)
    return (np.arange(means.size) + 0.5) * bin_s / 60.0, means


def main() -> None:
    from slam_smoother_cost import room_bag_inputs
    from visnav.pipelines.slam import LIVING_ROOM_DEFAULTS
    from visnav.pipelines.slam_smoother import make_smoother

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room-bag", required=True)
    ap.add_argument("--objects")
    ap.add_argument("--cache")
    ap.add_argument("--out", default="runs/smoother_heading_drift.png")
    args = ap.parse_args()
    odometry, t_s, ids, z, start, truth = room_bag_inputs(args.room_bag, args.objects, args.cache)
    curves = {}
    for label, kw in VARIANTS.items():
        sm = make_smoother(LIVING_ROOM_DEFAULTS, **kw)
        res = sm.run(odometry, t_s, ids, z, start_pose=start, start_cov=np.diag([1e-6, 1e-6, 1e-6]))
        minutes, err = heading_error_deg(sm.online_trajectory_, truth)
        final = res.trajectory.slice_time(truth.t_s[0], truth.t_s[-1])
        rmse = ate(truth.interpolate(final.t_s), final, align=False).rmse_m
        curves[label] = (minutes, err, rmse)
        cells = " ".join(f"{m:.0f}min={e:+.2f}" for m, e in zip(minutes[4::10], err[4::10], strict=True))
        print(f"{label}: final ATE {rmse:.3f} m; online heading error [deg] {cells}", flush=True)
    plot(curves, args.out)
    print(f"wrote {args.out}")


def plot(curves: dict, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from visnav.io import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(7.5, 3.6), dpi=110)
    for label, (minutes, err, rmse) in curves.items():
        ax.plot(minutes, err, label=f"{label} (final ATE {rmse:.3f} m)")
    ax.set_xlabel("time [min]")
    ax.set_ylabel("online heading error [deg], 60-s means")
    ax.set_ylim(-0.5, 2.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Recorded living room, 60 min: the fixed lag's map turning through its prior")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(out, buf.getvalue())


if __name__ == "__main__":
    main()
