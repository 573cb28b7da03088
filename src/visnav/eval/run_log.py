"""A finished run folder, sent to a viewer log: what every ``--log FILE.mcap`` gets at the least.

Commands that stream their own data to the log while they run (``slam``, ``grid --bag``, ``sim record``)
log more (every pose, the frames with their detections, the scans). Every other run command calls
:func:`log_run_folder` on its run folder when it has finished, which sends the standard outputs in the
folder's own terms:

- each TUM trajectory ``<name>.tum`` (any depth) as a path ``/<folder>/<name>/path`` and, for the
  estimates (``trajectory_est*``, ``*estimate*``), every pose on ``/<folder>/<name>/pose``;
- a ``landmarks.json`` (``id``, ``mean_xy_m``, ``cov_m2``) as landmarks with 95 % ellipses;
- a ``grid.npy`` of log-odds with the ``grid`` block of ``metrics.json`` (``extent_m``, ``resolution_m``)
  as an occupancy grid;
- every PNG plot of the folder (detections drawn on photos, maps, error curves) as an image on
  ``/<folder>/plots/<name>``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from visnav.eval.mcap_log import RunLog
from visnav.eval.tum import read_tum

__all__ = ["log_run_folder"]

_ESTIMATE_MARKERS = ("trajectory_est", "estimate")


def _topic(folder: Path, path: Path) -> str:
    parts = [p.replace("-", "_") for p in path.relative_to(folder).with_suffix("").parts]
    return "/" + "/".join(parts)


def log_run_folder(folder: str | Path, log: RunLog) -> dict[str, int]:
    """Send the run folder's trajectories, landmarks, grid and plots to ``log``; returns counts."""
    folder = Path(folder)
    counts = {"paths": 0, "poses": 0, "landmarks": 0, "grids": 0, "images": 0}
    t_end = 0.0
    for tum in sorted(folder.rglob("*.tum")):
        trajectory = read_tum(tum)
        if len(trajectory) == 0:
            continue
        topic = _topic(folder, tum)
        t_end = max(t_end, float(trajectory.t_s[-1]))
        log.path(f"{topic}/path", float(trajectory.t_s[-1]), trajectory.poses)
        counts["paths"] += 1
        if any(marker in tum.stem for marker in _ESTIMATE_MARKERS):
            for t, pose in zip(trajectory.t_s, trajectory.poses, strict=True):
                log.pose(f"{topic}/pose", float(t), pose)
            counts["poses"] += len(trajectory)
    for landmarks_file in sorted(folder.rglob("landmarks.json")):
        counts["landmarks"] += _log_landmarks(folder, landmarks_file, log, t_end)
    for grid_file in sorted(folder.rglob("grid.npy")):
        counts["grids"] += _log_grid(folder, grid_file, log, t_end)
    for png in sorted(folder.rglob("*.png")):
        image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
        if image is None:
            continue
        log.image(f"{_topic(folder, png.parent / 'plots' / png.name)}", t_end, image, frame_id="plot")
        counts["images"] += 1
    return counts


def _log_landmarks(folder: Path, path: Path, log: RunLog, t_s: float) -> int:
    items: list[dict[str, Any]] = json.loads(path.read_text(encoding="utf-8")).get("landmarks", [])
    usable = [lm for lm in items if "mean_xy_m" in lm and "cov_m2" in lm]
    if not usable:
        return 0
    ids = np.array([int(lm.get("id", k)) for k, lm in enumerate(usable)])
    means = np.array([lm["mean_xy_m"] for lm in usable], dtype=float)
    covs = np.array([lm["cov_m2"] for lm in usable], dtype=float)
    log.landmarks(_topic(folder, path), t_s, ids, means, covs)
    return len(usable)


def _log_grid(folder: Path, path: Path, log: RunLog, t_s: float) -> int:
    metrics_file = path.parent / "metrics.json"
    if not metrics_file.is_file():
        return 0
    block = json.loads(metrics_file.read_text(encoding="utf-8")).get("grid", {})
    if "extent_m" not in block or "resolution_m" not in block:
        return 0
    log_odds = np.load(path, allow_pickle=False)
    known = log_odds != 0.0
    probability = np.where(known, 1.0 / (1.0 + np.exp(-log_odds)), np.nan)
    x_min, _, y_min, _ = block["extent_m"]
    log.grid(_topic(folder, path), t_s, probability, (x_min, y_min), float(block["resolution_m"]))
    return 1
