"""One call that compares an estimated trajectory with the truth and returns JSON-ready metrics."""

from __future__ import annotations

import numpy as np

from visnav.eval.metrics import associate, ate, rpe
from visnav.geometry import angle_diff
from visnav.trajectory import Trajectory


def trajectory_metrics(
    reference: Trajectory, estimate: Trajectory, *, prefix: str = "", max_diff_s: float = 0.01,
    rpe_delta_m: float = 1.0,
) -> dict[str, float | int]:
    """ATE (raw and SE(2)-aligned), RPE per ``rpe_delta_m`` of path, and the final pose error.

    Keys (each preceded by ``prefix``): ``ate_rmse_m``, ``ate_rmse_aligned_m``, ``ate_max_m``,
    ``rpe_trans_rmse_m``, ``rpe_rot_rmse_deg``, ``final_position_error_m``, ``final_heading_error_deg``,
    ``n_poses``. The estimate is associated with the reference by time stamp first.
    """
    ref, est = associate(reference, estimate, max_diff_s=max_diff_s)
    raw = ate(ref, est, align=False)
    aligned = ate(ref, est, align=True)
    out: dict[str, float | int] = {
        "ate_rmse_m": raw.rmse_m,
        "ate_rmse_aligned_m": aligned.rmse_m,
        "ate_max_m": raw.max_m,
        "final_position_error_m": float(np.linalg.norm(est.xy[-1] - ref.xy[-1])),
        "final_heading_error_deg": float(np.rad2deg(angle_diff(est.poses[-1, 2], ref.poses[-1, 2]))),
        "n_poses": len(ref),
    }
    if ref.path_length_m() > 2 * rpe_delta_m:
        r = rpe(ref, est, delta=rpe_delta_m, delta_unit="meters", pairs_from_reference=True)
        out["rpe_trans_rmse_m"] = r.rmse_m
        out["rpe_rot_rmse_deg"] = r.rotation_deg.rmse
    return {prefix + k: v for k, v in out.items()}
