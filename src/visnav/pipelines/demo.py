"""``visnav demo``: the built-in living-room scenario, end to end, into one run folder."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from visnav import __version__
from visnav.eval import Report
from visnav.io import save_json
from visnav.pipelines.odometry import StageCallback, ignore_stage, run_dead_reckoning
from visnav.sim import run_living_room


def run_demo(
    folder: Path, *, seed: int = 0, laps: int = 3, on_stage: StageCallback = ignore_stage
) -> dict[str, Any]:
    """Simulate ``laps`` laps of the living room, dead-reckon the odometry, write the run folder.

    Files: ``trajectory_gt.tum``, ``trajectory_odom.tum``, ``metrics.json``, ``trajectory.png``,
    ``errors.png``, ``scan_map.png``, ``report.html``. Returns the metrics.
    """
    on_stage("simulating the living room")
    sim = run_living_room(seed=seed, laps=laps)
    world = sim.world
    objects_xy = np.array([o.centre_xy for o in world.visual_objects]) if world.visual_objects else None
    report = Report("visnav demo: the living room of Kim et al. (URAI 2006)")
    dr = run_dead_reckoning(
        folder,
        sim.ground_truth,
        sim.odometry,
        report,
        title="Odometry dead reckoning",
        walls=world.obstacle_segments(),
        objects_xy=objects_xy,
        scans=sim.scans,
        on_stage=on_stage,
    )
    metrics: dict[str, Any] = {
        "visnav_version": __version__,
        "scenario": {
            "world": "living-room",
            "seed": seed,
            "laps": laps,
            "laps_completed": sim.laps_completed,
            "n_visual_objects": len(world.visual_objects),
            "n_scans": len(sim.scans),
        },
        "odometry": dr.metrics,
        "ate_rmse_odometry_m": dr.metrics["ate_rmse_m"],
    }
    on_stage("writing metrics and report")
    save_json(folder / "metrics.json", metrics)
    report.write(folder / "report.html")
    return metrics
