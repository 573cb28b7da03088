"""The ``visnav`` command line: thin wrappers that parse, call a pipeline, and save a run folder.

User mistakes (:class:`visnav.errors.VisnavError`, a bad option, a file the system refuses) print
one line on stderr and exit with code 2; Ctrl-C (or SIGTERM) prints ``visnav: interrupted`` and exits
with 130. Set ``VISNAV_DEBUG=1`` to see the traceback of a user mistake too.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

import visnav.commands
from visnav.commands.common import (
    LogOption,
    OutOption,
    OverwriteOption,
    RerunOption,
    SeedOption,
    command_run,
    print_summary,
    stages,
)

# Help texts carry units in brackets ("[m]", "[s]"): rich markup would eat them, so it is off.
app = typer.Typer(
    name="visnav",
    help="Vision-based mobile-robot navigation: SLAM, localisation, teaching, attention.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
eval_app = typer.Typer(
    help="Score a method on any folder laid out like the shipped datasets.",
    no_args_is_help=True,
    rich_markup_mode=None,
)
app.add_typer(eval_app, name="eval")


def _print_version(value: bool) -> None:
    if value:
        from visnav import __version__

        typer.echo(f"visnav {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    show_version: Annotated[
        bool,
        typer.Option("--version", is_eager=True, callback=_print_version, help="Print the version and exit."),
    ] = False,
) -> None:
    """Vision-based mobile-robot navigation: SLAM, localisation, teaching, attention."""


@app.command()
def version() -> None:
    """Print the visnav version."""
    _print_version(True)


@app.command()
def demo(
    seed: SeedOption = 0,
    out: OutOption = None,
    overwrite: OverwriteOption = False,
    log: LogOption = None,
    rerun: RerunOption = None,
    laps: Annotated[int, typer.Option(min=1, help="Laps of the living room (odometry section).")] = 3,
    sections: Annotated[
        str, typer.Option(help="'all' or a comma list of: odometry, slam, localize, teach, attend.")
    ] = "all",
) -> None:
    """Run every capability on its built-in scenario; write trajectories, maps, metrics, plots, a report."""
    from visnav.pipelines.demo import STAGES_PER_SECTION, parse_sections, run_demo

    chosen = parse_sections(sections)
    config = {"laps": laps, "sections": list(chosen)}
    with (
        command_run(
            out, "demo", overwrite=overwrite, seed=seed, config=config, log=log, rerun=rerun
        ) as folder,
        stages(total=5 + STAGES_PER_SECTION * len(chosen)) as on_stage,
    ):
        metrics = run_demo(folder, seed=seed, laps=laps, sections=chosen, on_stage=on_stage)
    odo = metrics["odometry"]
    summary: dict[str, object] = {
        "path length [m]": odo["path_length_m"],
        "odometry ATE RMSE [m]": odo["ate_rmse_m"],
        "odometry final heading error [deg]": odo["final_heading_error_deg"],
    }
    for name, keys in DEMO_SUMMARY.items():
        for key, label in keys.items():
            if name in metrics and key in metrics[name]:
                summary[label] = metrics[name][key]
    print_summary(folder, summary)


DEMO_SUMMARY: dict[str, dict[str, str]] = {
    "slam": {
        "ate_rmse_m": "SLAM ATE RMSE [m]",
        "final_heading_error_deg": "SLAM final heading error [deg]",
        "landmark_rmse_m": "SLAM landmark RMSE [m]",
    },
    "localize": {"ate_rmse_m": "localisation ATE RMSE [m]"},
    "teach": {"success_rate": "teaching success rate", "queries_asked": "teaching queries asked"},
    "attend": {"success_rate": "attention success rate", "mean_extractors_per_step": "extractors per step"},
}


@app.command()
def odometry(
    dataset: Annotated[str, typer.Option(help="Recorded dataset: 'mrclam'.")] = "mrclam",
    robot: Annotated[int, typer.Option(min=1, help="Robot number in the sequence.")] = 1,
    sequence: Annotated[
        Path | None, typer.Option(help="Sequence folder (default: $VISNAV_DATA/MRCLAM_Dataset6).")
    ] = None,
    seed: SeedOption = 0,
    out: OutOption = None,
    overwrite: OverwriteOption = False,
    log: LogOption = None,
    rerun: RerunOption = None,
) -> None:
    """Dead-reckon a recorded sequence's odometry and evaluate it against its ground truth."""
    from visnav.errors import ConfigError, require_dir
    from visnav.eval import Report
    from visnav.io import save_json
    from visnav.pipelines.odometry import run_dead_reckoning

    if dataset != "mrclam":
        raise ConfigError(f"--dataset ({dataset!r}) must be one of: mrclam")
    from visnav.commands.common import check_out
    from visnav.datasets import dataset_dir, load_mrclam

    name = f"odometry-mrclam-robot{robot}"
    check_out(out, name, overwrite)
    folder_in = (
        require_dir(sequence, "MRCLAM folder", "--sequence") if sequence else dataset_dir("MRCLAM_Dataset6")
    )
    seq = load_mrclam(folder_in, robot)
    if seq.ground_truth is None:
        raise ConfigError(f"{folder_in} has no Robot{robot}_Groundtruth.dat: nothing to evaluate against")
    report = Report(f"visnav odometry: MRCLAM {Path(folder_in).name}, robot {robot}")
    config = {"sequence": str(folder_in), "robot": robot}
    with (
        command_run(out, name, overwrite=overwrite, seed=seed, config=config, log=log, rerun=rerun) as folder,
        stages(total=3) as on_stage,
    ):
        result = run_dead_reckoning(
            folder,
            seq.ground_truth,
            seq.odometry,
            report,
            title="Odometry dead reckoning",
            objects_xy=seq.landmark_xy,
            on_stage=on_stage,
        )
        save_json(
            folder / "metrics.json",
            {"sequence": str(folder_in), "robot": robot, "seed": seed, "odometry": result.metrics},
        )
        report.write(folder / "report.html")
    print_summary(
        folder,
        {
            "odometry ATE RMSE [m]": result.metrics["ate_rmse_m"],
            "path length [m]": result.metrics["path_length_m"],
        },
    )


def _register_commands() -> None:
    """Every module of :mod:`visnav.commands` with a ``register(app, eval_app)`` adds its commands."""
    for info in sorted(pkgutil.iter_modules(visnav.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"visnav.commands.{info.name}")
        register = getattr(module, "register", None)
        if callable(register):
            register(app, eval_app)


_register_commands()

#: typer turns Ctrl-C into ``Exit(130)``, which ``standalone_mode=False`` hands back as the result.
_INTERRUPTED = 130


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app, turning user mistakes into one line on stderr and exit code 2."""
    from visnav.errors import VisnavError

    click_error = _base_class(typer.BadParameter, "ClickException")
    debug = os.environ.get("VISNAV_DEBUG") == "1"
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)  # a killed run cleans up like Ctrl-C
    import visnav.runs

    visnav.runs.command_line = ["visnav", *(sys.argv[1:] if argv is None else argv)]
    try:
        result = app(args=argv, standalone_mode=False, prog_name="visnav")
    except VisnavError as exc:
        if debug:
            raise
        _fail(str(exc))
    except click_error as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare `visnav`: help was wanted
            app(args=["--help"], standalone_mode=True, prog_name="visnav")
        _fail(exc.format_message())  # type: ignore[attr-defined]
    except (KeyboardInterrupt, typer.Abort):
        result = _INTERRUPTED
    except OSError as exc:  # the system refused a file the user named (permissions, disk full, ...)
        if debug:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        _fail(f"{where}{exc.strerror or exc}")
    finally:
        signal.signal(signal.SIGTERM, previous)
    if result == _INTERRUPTED:
        print("visnav: interrupted", file=sys.stderr)
    sys.exit(result if isinstance(result, int) else 0)


def _fail(message: str) -> None:
    print(f"visnav: error: {message}", file=sys.stderr)
    sys.exit(2)


def _base_class(cls: type, name: str) -> type[BaseException]:
    """typer vendors click; find its ClickException through the public BadParameter's ancestry."""
    return next(c for c in cls.__mro__ if c.__name__ == name)


if __name__ == "__main__":
    main()
