"""`visnav localize`: rough-map localisation from stereo (paper 000-1)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import (
    OutOption,
    OverwriteOption,
    SeedOption,
    check_out,
    command_run,
    print_summary,
    stages,
)


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add this capability's commands to the top-level app and to ``visnav eval``."""

    @app.command()
    def localize(
        world: Annotated[str | None, typer.Option(help="Built-in world: 'campus'.")] = None,
        map_file: Annotated[
            Path | None, typer.Option("--map", help="Rough map (GeoJSON) of your own data.")
        ] = None,
        images: Annotated[
            Path | None, typer.Option(help="Folder with left/, right/ and calibration.yaml.")
        ] = None,
        odometry: Annotated[
            Path | None, typer.Option(help="Odometry: TUM poses or CSV t_s,v_mps,omega_radps.")
        ] = None,
        montecarlo: Annotated[int, typer.Option(min=0, help="Monte Carlo runs (campus only).")] = 0,
        max_frames: Annotated[
            int | None, typer.Option(min=1, help="Stop the campus lap after this many frames.")
        ] = None,
        seed: SeedOption = 0,
        out: OutOption = None,
        overwrite: OverwriteOption = False,
    ) -> None:
        """Localise on a rough map from stereo walls, vanishing points and building corners."""
        from visnav.errors import ConfigError, require_dir, require_file

        config = {
            "world": world, "map": map_file, "images": images, "odometry": odometry,
            "montecarlo": montecarlo, "max_frames": max_frames,
        }
        if map_file is not None or images is not None or odometry is not None:
            if world is not None:
                raise ConfigError("give either --world or --map/--images/--odometry, not both")
            if map_file is None or images is None or odometry is None:
                raise ConfigError("your own data needs all of --map, --images and --odometry")
            from visnav.maps.rough_map import read_geojson
            from visnav.pipelines.localize import run_user_data

            check_out(out, "localize-user", overwrite)
            read_geojson(require_file(map_file, "rough map (GeoJSON)", "--map"))  # fail before any output
            require_dir(images, "stereo image folder", "--images")
            require_file(odometry, "odometry file", "--odometry")
            with (
                command_run(out, "localize-user", overwrite=overwrite, seed=seed, config=config) as folder,
                stages(total=3) as on_stage,
            ):
                m = run_user_data(folder, map_file, images, odometry, on_stage=on_stage)
            print_summary(
                folder,
                {
                    "stereo pairs": m["n_pairs"],
                    "final std x [m]": m["final_std_m_m_deg"][0],
                    "final std y [m]": m["final_std_m_m_deg"][1],
                    "final std theta [deg]": m["final_std_m_m_deg"][2],
                },
            )
            return
        from visnav.pipelines.localize import check_world, run_campus, table1_text  # noqa: F401

        check_world(world or "campus")
        with (
            command_run(out, "localize-campus", overwrite=overwrite, seed=seed, config=config) as folder,
            stages(total=4 if montecarlo else 3) as on_stage,
        ):
            m = run_campus(
                folder, seed=seed, n_montecarlo=montecarlo, max_frames=max_frames, on_stage=on_stage
            )
        typer.echo((folder / "table1.txt").read_text(encoding="utf-8"))
        print_summary(
            folder,
            {
                "final std x [m]": m["final_std_m_m_deg"][0],
                "final std y [m]": m["final_std_m_m_deg"][1],
                "final std theta [deg]": m["final_std_m_m_deg"][2],
                "true pose inside 95% ellipse": m["true_pose_inside_95"],
                "route ATE RMSE [m]": m["ate_rmse_m"],
                "dead reckoning ATE RMSE [m]": m["ate_rmse_odometry_m"],
                "NEES mean": m["nees_mean"],
            },
        )
