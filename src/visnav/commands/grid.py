"""`visnav grid`: occupancy grids from range scans."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import OutOption, OverwriteOption, SeedOption, command_run, print_summary, stages


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @app.command()
    def grid(
        carmen: Annotated[
            Path, typer.Option("--carmen", help="CARMEN log (.log or .log.gz) with corrected laser poses.")
        ],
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
    ) -> None:
        """Build the log-odds occupancy grid of a CARMEN laser log and compare it with the published map.

        Nothing here is random; --seed is recorded in run.json like every command's."""
        from visnav.errors import ConfigError, check_positive, require_file
        from visnav.pipelines.grid import run_carmen_grid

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
