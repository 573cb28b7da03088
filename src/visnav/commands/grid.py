"""`visnav grid`: occupancy grids from range scans."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import (
    LogOption,
    OutOption,
    OverwriteOption,
    RerunOption,
    SeedOption,
    check_log,
    check_out,
    command_run,
    print_summary,
    stages,
)


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @app.command()
    def grid(
        carmen: Annotated[
            Path | None,
            typer.Option("--carmen", help="CARMEN log (.log or .log.gz) with corrected laser poses."),
        ] = None,
        bag: Annotated[
            Path | None,
            typer.Option("--bag", help="A ROS bag with laser scans and odometry (instead of --carmen)."),
        ] = None,
        scan_topic: Annotated[
            str, typer.Option("--scan-topic", help="With --bag: LaserScan topic.")
        ] = "/scan",
        odom_topic: Annotated[
            str, typer.Option("--odom-topic", help="With --bag: nav_msgs/Odometry topic (the scans' poses).")
        ] = "/odom",
        recover: Annotated[
            bool, typer.Option(help="With --bag: read a ROS 1 bag whose index is damaged, chunk by chunk.")
        ] = False,
        resolution: Annotated[float, typer.Option(help="Cell size [m], > 0.")] = 0.1,
        max_range: Annotated[
            float, typer.Option(help="Use readings under this range [m] (the paper: 3 m).")
        ] = 3.0,
        clear_beyond: Annotated[
            bool, typer.Option(help="Let no-return / longer beams clear cells up to --max-range.")
        ] = False,
        every: Annotated[int, typer.Option(min=1, help="Use one scan in EVERY.")] = 1,
        traversal: Annotated[
            str, typer.Option(help="'rays' (vectorised beam sampling) or 'polygon' (cv2.fillPoly per scan).")
        ] = "rays",
        published: Annotated[
            Path | None,
            typer.Option(help="Published map to compare with (default: <stem>.png beside the log)."),
        ] = None,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
        log: LogOption = None,
        rerun: RerunOption = None,
    ) -> None:
        """Build the log-odds occupancy grid of a CARMEN laser log and compare it with the published map,
        or of a ROS bag's laser scans placed at its odometry poses (--bag).

        Nothing here is random; --seed is recorded in run.json like every command's."""
        from visnav.errors import ConfigError, check_positive, require_file
        from visnav.pipelines.grid import run_carmen_grid

        if (carmen is None) == (bag is None):
            raise ConfigError("give exactly one of --carmen LOG or --bag FILE")
        check_log(log, rerun)
        if bag is not None:
            check_positive("--resolution", resolution)
            check_positive("--max-range", max_range)
            if traversal not in ("rays", "polygon"):
                raise ConfigError(f"--traversal ({traversal!r}) must be one of: rays, polygon")
            _bag_grid(
                bag, scan_topic, odom_topic, recover, resolution, max_range, clear_beyond, every, traversal,
                seed, out, overwrite, log, rerun,
            )
            return
        if log is not None or rerun is not None:
            raise ConfigError("--log / --rerun are wired into grid --bag only")
        assert carmen is not None
        require_file(carmen, "CARMEN log", "--carmen")
        if published is not None:
            require_file(published, "published map image", "--published")
        check_positive("--resolution", resolution)
        check_positive("--max-range", max_range)
        if traversal not in ("rays", "polygon"):
            raise ConfigError(f"--traversal ({traversal!r}) must be one of: rays, polygon")
        stem = carmen.name.removesuffix(".gz").removesuffix(".log")
        config = {
            "carmen": carmen, "resolution_m": resolution, "max_range_m": max_range,
            "clear_beyond": clear_beyond, "every": every, "traversal": traversal, "published": published,
        }
        with (
            command_run(out, f"grid-{stem}", overwrite=overwrite, seed=seed, config=config) as folder,
            stages(total=4) as on_stage,
        ):
            metrics = run_carmen_grid(
                folder, carmen, resolution_m=resolution, max_range_m=max_range,
                clear_beyond_max_range=clear_beyond, every_n_scans=every, traversal=traversal,
                published=published if published is not None else "auto", on_stage=on_stage,
            )
        g = metrics["grid"]
        lines: dict[str, object] = {
            "scans": metrics["n_scans"],
            "cells known": g["cells_known"],
            "occupied fraction of known": g["occupied_fraction_of_known"],
            "grid time [s]": metrics["grid_s"],
        }
        if "agreement" in metrics:
            a = metrics["agreement"]
            lines.update({
                "agreement precision (1 px)": a["precision"],
                "agreement recall (1 px)": a["recall"],
                "agreement F1 (1 px)": a["f1"],
                "shifted-map precision (floor)": a["shifted_precision"],
            })
        print_summary(folder, lines)


def _bag_grid(
    bag: Path,
    scan_topic: str,
    odom_topic: str,
    recover: bool,
    resolution: float,
    max_range: float,
    clear_beyond: bool,
    every: int,
    traversal: str,
    seed: int,
    out: Path | None,
    overwrite: bool,
    log: Path | None,
    rerun: Path | None,
) -> None:
    """``grid --bag``: scans at the odometry's poses (:func:`visnav.pipelines.grid.run_bag_grid`)."""
    from visnav.datasets.bags import BagSource
    from visnav.eval.mcap_log import open_log
    from visnav.pipelines.grid import run_bag_grid

    name = f"grid-{bag.stem}"
    check_out(out, name, overwrite)
    source = BagSource(
        bag, odom_topic=odom_topic, scan_topic=scan_topic, recover=recover,
        flags={"path": "--bag", "odom_topic": "--odom-topic", "scan_topic": "--scan-topic"},
    )
    config = {
        "bag": bag, "scan_topic": scan_topic, "odom_topic": odom_topic, "recover": recover,
        "resolution_m": resolution, "max_range_m": max_range, "clear_beyond": clear_beyond, "every": every,
        "traversal": traversal,
    }
    with (
        command_run(out, name, overwrite=overwrite, seed=seed, config=config) as folder,
        stages(total=3) as on_stage,
        open_log(log, rerun, origin_ns=source.origin_ns) as run_log,
    ):
        metrics = run_bag_grid(
            folder, source, resolution_m=resolution, max_range_m=max_range,
            clear_beyond_max_range=clear_beyond, every_n_scans=every, traversal=traversal, on_stage=on_stage,
            log=run_log,
        )
    g = metrics["grid"]
    print_summary(folder, {
        "scans": metrics["n_scans_in_odometry_span"],
        "path length [m]": metrics["path_length_m"],
        "cells known": g["cells_known"],
        "occupied fraction of known": g["occupied_fraction_of_known"],
        "grid time [s]": metrics["grid_s"],
    })
