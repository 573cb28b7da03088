"""`visnav sim record`: record a simulator run as a ROS bag (and its objects as an object folder)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visnav.commands.common import LogOption, RerunOption, SeedOption, check_log, stages


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add ``visnav sim``."""
    sim_app = typer.Typer(
        help="The simulator: record its runs as robot data.", no_args_is_help=True, rich_markup_mode=None
    )
    app.add_typer(sim_app, name="sim")

    @sim_app.command("record")
    def record(
        out: Annotated[
            Path,
            typer.Option(
                "--out",
                help="The bag to write: FILE.bag (ROS 1), FILE.db3 or FILE.mcap (ROS 2).",
                dir_okay=False,
            ),
        ],
        world: Annotated[str, typer.Option(help="Simulated world: 'living-room'.")] = "living-room",
        laps: Annotated[int, typer.Option(min=1, help="Laps of the living room (as for visnav slam).")] = 3,
        camera_rate_hz: Annotated[
            float, typer.Option("--camera-rate-hz", min=0.1, help="Camera frames/s.")
        ] = 5.0,
        max_time: Annotated[
            float | None, typer.Option("--max-time", min=1.0, help="End the run after this many seconds.")
        ] = None,
        seed: SeedOption = 0,
        overwrite: Annotated[
            bool, typer.Option("--overwrite", help="Replace FILE and FILE.objects/ when they exist.")
        ] = False,
        log: LogOption = None,
        rerun: RerunOption = None,
    ) -> None:
        """Simulate a run and write its images, CameraInfo, odometry, laser, tf and ground truth as a bag.

        The world's object photos go beside it as FILE.objects/ (the layout of `visnav objects add`);
        `visnav slam --bag FILE --objects FILE.objects` runs the SLAM on it."""
        from visnav.errors import ConfigError
        from visnav.eval.mcap_log import open_log
        from visnav.pipelines.record import record_living_room

        if world != "living-room":
            raise ConfigError(f"--world ({world!r}) must be: living-room")
        if out.suffix.lower() not in (".bag", ".db3", ".mcap"):
            raise ConfigError(f"--out {out}: must end in .bag, .db3 or .mcap")
        if out.exists() and not overwrite:
            raise ConfigError(f"--out {out}: exists (give --overwrite to replace it)")
        check_log(log, rerun)
        from visnav.datasets.bag_writer import DEFAULT_ORIGIN_NS
        from visnav.pipelines.record import objects_folder_for

        if objects_folder_for(out).exists() and not overwrite:
            folder = objects_folder_for(out)
            raise ConfigError(f"--out {out}: {folder} exists (give --overwrite to replace it)")

        with stages(total=3) as on_stage, open_log(log, rerun, origin_ns=DEFAULT_ORIGIN_NS) as run_log:
            summary = record_living_room(
                out,
                seed=seed,
                laps=laps,
                camera_rate_hz=camera_rate_hz,
                max_time_s=max_time,
                overwrite=overwrite,
                on_stage=on_stage,
                log=run_log,
            )
        lines: dict[str, object] = {
            "duration [s]": summary["duration_s"],
            "laps completed": summary["laps_completed"],
            "size [MB]": summary["size_bytes"] / 1e6,
            **{f"messages {topic}": n for topic, n in sorted(summary["counts"].items())},
            "object folder": summary["objects"],
        }
        for key, value in lines.items():
            typer.echo(f"{key:<36} {value:.4g}" if isinstance(value, float) else f"{key:<36} {value}")
        typer.echo(f"bag: {out}")
