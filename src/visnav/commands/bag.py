"""`visnav bag info`: what a ROS bag holds (topics, types, counts, duration, rates)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add ``visnav bag``."""
    bag_app = typer.Typer(
        help="ROS bags (ROS 1 .bag, ROS 2 .db3 / .mcap): inspect.",
        no_args_is_help=True,
        rich_markup_mode=None,
    )
    app.add_typer(bag_app, name="bag")

    @bag_app.command("info")
    def info(
        bag: Annotated[
            Path, typer.Argument(help="ROS 1 .bag, ROS 2 .db3 or .mcap file, or a ROS 2 bag folder.")
        ],
        recover: Annotated[
            bool, typer.Option(help="Read a ROS 1 bag with a damaged index by scanning its chunks.")
        ] = False,
        as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    ) -> None:
        """Topics, message types, counts, first/last times, rates and duration of a bag (writes nothing)."""
        import json

        from visnav.datasets.bags import bag_info

        summary = bag_info(bag, recover=recover)
        if as_json:
            typer.echo(json.dumps(summary.as_dict(), indent=2))
            return
        typer.echo(f"bag       {summary.path}")
        typer.echo(
            f"format    {summary.format}{' (recovered without its index)' if summary.recovered else ''}"
        )
        typer.echo(f"size      {summary.size_bytes / 1e6:.2f} MB")
        typer.echo(f"start     {summary.start_ns / 1e9:.3f} s (bag clock)")
        typer.echo(f"duration  {summary.duration_s:.3f} s")
        typer.echo(f"messages  {summary.n_messages}")
        width = max([len(t.name) for t in summary.topics] + [5])
        typer.echo(
            f"{'topic':<{width}}  {'type':<40} {'count':>7} {'first [s]':>10} {'last [s]':>10} "
            f"{'rate [Hz]':>9}"
        )
        for t in summary.topics:
            typer.echo(
                f"{t.name:<{width}}  {t.msgtype:<40} {t.count:>7} {t.first_s:>10.3f} {t.last_s:>10.3f} "
                f"{t.rate_hz:>9.2f}"
            )
