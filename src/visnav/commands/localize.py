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
        world: Annotated[
            str | None, typer.Option(help="Simulated world: 'campus', or 'city' (built from --map).")
        ] = None,
        map_file: Annotated[
            Path | None,
            typer.Option("--map", help="Rough map: GeoJSON, or an OSM extract (.osm) for --world city."),
        ] = None,
        route: Annotated[
            str, typer.Option(help="--world city: 'auto' (a tour along the streets) or a file of x_m y_m.")
        ] = "auto",
        rig: Annotated[
            str, typer.Option(help="--world city rig: 'paper-small' (320x240), 'paper' (640x480), 'kitti'.")
        ] = "paper-small",
        starts: Annotated[int, typer.Option(min=0, help="--world city: Table 1 starts (Monte Carlo).")] = 50,
        global_starts: Annotated[
            int, typer.Option(min=0, help="--world city: global starts from 50 m / any heading.")
        ] = 50,
        frame_every: Annotated[
            float, typer.Option(min=1.0, help="--world city: metres between stereo frames on the route.")
        ] = 5.0,
        jobs: Annotated[int, typer.Option(min=1, help="--world city: worker processes.")] = 1,
        kitti: Annotated[
            Path | None, typer.Option("--kitti", help="A KITTI raw drive folder (image_00/01, oxts/, calib).")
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
            "montecarlo": montecarlo, "max_frames": max_frames, "route": route, "rig": rig,
            "starts": starts, "global_starts": global_starts, "frame_every": frame_every, "kitti": kitti,
        }
        if kitti is not None:
            _kitti(kitti, map_file, world, seed, out, overwrite, max_frames, config)
            return
        if world == "city":
            _city(map_file, route, rig, starts, global_starts, frame_every, jobs, max_frames, seed, out,
                  overwrite, config)
            return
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
                "NEES time average": m["nees_time_average"],
                "NEES time-average band": "[{:.3g}, {:.3g}]".format(*m["nees_time_average_band"]),
            },
        )


def _city(map_file, route, rig, starts, global_starts, frame_every, jobs, max_frames, seed, out, overwrite,
          config) -> None:  # noqa: ANN001 - the options of `localize`
    from visnav.errors import ConfigError, require_file
    from visnav.pipelines.city import load_map, make_rig, read_route

    if map_file is None:
        raise ConfigError("--world city needs --map MAP.geojson or FILE.osm")
    make_rig(rig)
    check_out(out, "localize-city", overwrite)
    rough = load_map(require_file(map_file, "rough map (GeoJSON or .osm)", "--map"))
    route_path = None
    if route != "auto":
        route_path = require_file(route, "route (x_m y_m lines)", "--route")
        read_route(route_path)
    elif not rough.streets:
        raise ConfigError(f"--route auto: the map {map_file} has no streets; give --route FILE")
    with (
        command_run(out, "localize-city", overwrite=overwrite, seed=seed, config=config) as folder,
        stages(total=5) as on_stage,
    ):
        from visnav.pipelines.city import run_city

        m = run_city(folder, map_file, route=route_path, seed=seed, rig_name=rig, n_starts=starts,
                     n_global=global_starts, max_frames=max_frames, frame_every_m=frame_every, jobs=jobs,
                     on_stage=on_stage)
    lines: dict[str, object] = {
        "route length [m]": m["route_length_m"],
        "route ATE RMSE [m]": m["ate_rmse_m"],
        "dead reckoning ATE RMSE [m]": m["ate_rmse_odometry_m"],
        "NEES time average (band)": "{:.3g} [{:.3g}, {:.3g}]".format(
            m["nees_time_average"], *m["nees_time_average_band"]
        ),
    }
    if "final_std_m_m_deg" in m:
        lines["Table 1 final std (m, m, deg)"] = ", ".join(f"{v:.2f}" for v in m["final_std_m_m_deg"])
        lines["truth inside 95% ellipse [%]"] = m["inside_95_pct"]
    if "global_init_success_rate" in m:
        lines["global start success rate"] = m["global_init_success_rate"]
    print_summary(folder, lines)


def _kitti(kitti, map_file, world, seed, out, overwrite, max_frames, config) -> None:  # noqa: ANN001
    from visnav.errors import ConfigError, require_dir, require_file

    if world is not None:
        raise ConfigError("give either --world or --kitti, not both")
    if map_file is None:
        raise ConfigError("--kitti needs --map MAP.geojson (or FILE.osm) of the drive's area")
    from visnav.datasets.kitti import read_kitti_drive
    from visnav.pipelines.city import load_map

    check_out(out, "localize-kitti", overwrite)
    require_dir(kitti, "KITTI raw drive folder", "--kitti")
    rough = load_map(require_file(map_file, "rough map (GeoJSON or .osm)", "--map"))
    drive = read_kitti_drive(kitti)
    with (
        command_run(out, "localize-kitti", overwrite=overwrite, seed=seed, config=config) as folder,
        stages(total=3) as on_stage,
    ):
        from visnav.pipelines.kitti import run_kitti

        m = run_kitti(folder, rough, drive, seed=seed, max_frames=max_frames, on_stage=on_stage)
    print_summary(folder, {"stereo pairs": m["n_pairs"], "ATE RMSE [m]": m["ate_rmse_m"],
                           "odometry ATE RMSE [m]": m["ate_rmse_odometry_m"]})
