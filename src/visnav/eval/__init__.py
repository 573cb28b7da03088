"""Trajectory evaluation: TUM files, ATE/RPE metrics (evo's definitions), figures and HTML reports.

Layering: imports numpy, scipy, matplotlib and visnav's geometry, trajectory, errors and io only;
never the simulator, the estimators or the CLI.
"""

from visnav.eval.metrics import (
    AteResult,
    ErrorStats,
    RpeResult,
    align_se2,
    associate,
    ate,
    matching_time_indices,
    rpe,
    rpe_pairs,
)
from visnav.eval.plots import (
    covariance_ellipse,
    covariance_ellipses,
    ellipse_scale,
    plot_errors_over_time,
    plot_trajectories,
    save_figure,
)
from visnav.eval.report import Report, Section
from visnav.eval.summary import trajectory_metrics
from visnav.eval.tum import read_tum, write_tum

__all__ = [
    "AteResult",
    "ErrorStats",
    "Report",
    "RpeResult",
    "Section",
    "align_se2",
    "associate",
    "ate",
    "covariance_ellipse",
    "covariance_ellipses",
    "ellipse_scale",
    "matching_time_indices",
    "plot_errors_over_time",
    "plot_trajectories",
    "read_tum",
    "rpe",
    "rpe_pairs",
    "save_figure",
    "trajectory_metrics",
    "write_tum",
]
