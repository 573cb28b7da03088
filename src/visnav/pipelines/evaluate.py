"""``visnav evaluate``: an estimated trajectory against a reference: TUM files, or topics of a ROS bag.

A bag's reference can be a ``nav_msgs/Odometry`` topic (a full pose; evo's ATE and RPE as for TUM files)
or a ``sensor_msgs/NavSatFix`` topic (GNSS): the fixes are converted to east-north metres about the first
fix (:mod:`visnav.datasets.gnss`) and only positions are compared. The odometry's frame (``odom``)
starts wherever the robot stood, facing wherever it faced, so against GNSS the estimate is first fitted
by one SE(2) transform (Umeyama, :func:`visnav.eval.align_se2`: the three unknowns of that start pose);
``ate_rmse_aligned_m`` is then the position error, at the fix times, with the estimate interpolated
there. The receiver's own horizontal standard deviation (median) is reported beside it: GNSS is a rough
reference (metres), so an error near it says the estimate is as good as the reference can tell.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.eval import Report, align_se2, plot_trajectories, write_tum
from visnav.io import atomic_write_text, save_json
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = ["position_metrics", "run_gnss_evaluation"]


def position_metrics(
    ref_t_s: FloatArray, ref_xy_m: FloatArray, estimate: Trajectory
) -> tuple[dict[str, Any], Trajectory]:
    """Position-only ATE of ``estimate`` against reference positions ``(N, 2)`` at ``ref_t_s`` (N,).

    The estimate is interpolated at the reference times inside its span and aligned by SE(2). Returns the
    metrics and the aligned estimate (all its poses moved by the fitted transform).
    """
    inside = (ref_t_s >= estimate.t_s[0]) & (ref_t_s <= estimate.t_s[-1])
    if inside.sum() < 3:
        raise ConfigError(
            f"the reference and the estimate overlap at {int(inside.sum())} reference times; 3 are needed"
        )
    at = estimate.interpolate(ref_t_s[inside])
    ref = ref_xy_m[inside]
    T = align_se2(at.xy, ref)
    c, s = np.cos(T[2]), np.sin(T[2])
    R = np.array([[c, -s], [s, c]])
    moved = at.xy @ R.T + T[:2]
    err = np.linalg.norm(moved - ref, axis=1)
    poses = estimate.poses.copy()
    poses[:, :2] = estimate.xy @ R.T + T[:2]
    poses[:, 2] += T[2]
    metrics: dict[str, Any] = {
        "ate_rmse_aligned_m": float(np.sqrt(np.mean(err**2))),
        "ate_median_aligned_m": float(np.median(err)),
        "ate_max_aligned_m": float(np.max(err)),
        "final_position_error_aligned_m": float(err[-1]),
        "n_matched": int(inside.sum()),
        "alignment_xy_theta": [float(v) for v in T],
        "path_length_reference_m": float(np.linalg.norm(np.diff(ref, axis=0), axis=1).sum()),
        "path_length_estimate_m": at.path_length_m(),
    }
    return metrics, Trajectory(estimate.t_s, poses)


def run_gnss_evaluation(
    folder: Path,
    bag_path: Path,
    reference_topic: str,
    estimate: Trajectory,
    estimate_name: str,
    *,
    recover: bool = False,
    log: Any = None,
) -> dict[str, Any]:
    """Score ``estimate`` against the NavSatFix topic of a bag; writes ``metrics.json``,
    ``reference_enu.csv``, ``trajectory_est_aligned.tum``, ``trajectory.png`` and ``report.html``."""
    from visnav.datasets.bags import navsat_arrays, open_bag
    from visnav.datasets.gnss import navsat_reference

    with open_bag(bag_path, recover=recover, flag="--bag") as bag:
        bag.require_topic(reference_topic, "--reference-topic", ("sensor_msgs/msg/NavSatFix",))
        origin = bag.start_ns()
        fixes = navsat_arrays(bag.messages([reference_topic]), origin)
    ref = navsat_reference(fixes)
    metrics, aligned = position_metrics(ref.t_s, ref.xy_m, estimate)
    std = ref.horizontal_std_m[np.isfinite(ref.horizontal_std_m)]
    metrics.update(
        {
            "reference": f"{bag_path}:{reference_topic}",
            "estimate": estimate_name,
            "n_fixes": int(len(ref.t_s)),
            "n_fixes_dropped": ref.n_dropped,
            "gnss_horizontal_std_median_m": float(np.median(std)) if std.size else None,
            "enu_origin_lat_lon_alt": list(ref.origin_lat_lon_alt),
        }
    )
    folder.mkdir(parents=True, exist_ok=True)
    rows = "\n".join(
        f"{t:.9f},{x:.4f},{y:.4f},{s:.4f}"
        for t, (x, y), s in zip(ref.t_s, ref.xy_m, ref.horizontal_std_m, strict=True)
    )
    atomic_write_text(folder / "reference_enu.csv", "t_s,east_m,north_m,horizontal_std_m\n" + rows + "\n")
    write_tum(folder / "trajectory_est_aligned.tum", aligned)
    plot_trajectories(
        folder / "trajectory.png",
        {f"{estimate_name} (SE(2)-aligned)": aligned},
        title=f"{Path(bag_path).name}: estimate against GNSS ({reference_topic})",
        points={"GNSS fixes (ENU)": ref.xy_m},
    )
    report = Report(f"visnav evaluate: {Path(bag_path).name}")
    report.add_section("Estimate against GNSS", __doc__.split("\n\n")[1] if __doc__ else "")
    report.add_metrics({k: v for k, v in metrics.items() if not isinstance(v, list | dict)})
    report.add_image("trajectory.png", "GNSS fixes and the SE(2)-aligned estimate")
    report.write(folder / "report.html")
    save_json(folder / "metrics.json", metrics)
    if log:
        log.path("/reference/gnss", float(ref.t_s[-1]), np.column_stack([ref.xy_m, np.zeros(len(ref.t_s))]))
        log.path("/estimate/aligned", float(aligned.t_s[-1]), aligned.poses)
        for t, pose in zip(aligned.t_s, aligned.poses, strict=True):
            log.pose("/estimate/pose", float(t), pose)
    return metrics
