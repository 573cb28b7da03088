"""Options and helpers shared by every ``visnav`` command: seed, run folder, progress, summary."""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

SeedOption = Annotated[
    int, typer.Option("--seed", min=0, help="Seed of every random draw (numpy Generator), >= 0.")
]
OutOption = Annotated[
    Path | None,
    typer.Option(
        "--out",
        help="Run folder to write (default: runs/<name>, the name printed at the end; see run.json).",
        file_okay=False,
    ),
]
OverwriteOption = Annotated[
    bool,
    typer.Option(
        "--overwrite", help="Replace the run folder given by --out when it holds a previous run."
    ),
]

#: Seconds between plain progress lines when stderr is not a terminal (logged runs).
PROGRESS_INTERVAL_S = float(os.environ.get("VISNAV_PROGRESS_INTERVAL_S", "5"))


@contextmanager
def command_run(
    out: Path | None,
    default_name: str,
    *,
    overwrite: bool = False,
    seed: int | None = None,
    config: Mapping[str, Any] | None = None,
    log: Path | None = None,
    rerun: Path | None = None,
) -> Iterator[Path]:
    """The run folder of one command (:func:`visnav.runs.open_run`): validated, recorded, cleaned up.

    With ``log`` (``--log FILE.mcap``) or ``rerun`` (``--rerun FILE.rrd``), the finished folder's
    trajectories, landmarks, grid and plots are also written for a viewer
    (:func:`visnav.eval.run_log.log_run_folder`); commands that stream their data to a log while they
    run do that themselves instead.
    """
    from visnav.runs import open_run

    check_log(log, rerun)
    with open_run(out, default_name, overwrite=overwrite, seed=seed, config=config) as folder:
        yield folder
        if log is not None or rerun is not None:
            from visnav.eval.mcap_log import open_log
            from visnav.eval.run_log import log_run_folder

            with open_log(mcap=log, rerun=rerun) as viewer_log:
                log_run_folder(folder, viewer_log)


def check_out(out: Path | None, default_name: str, overwrite: bool) -> None:
    """Fail early (before long input checks or loading) on an ``--out`` that cannot be used."""
    from visnav.runs import check_out_folder

    check_out_folder(out if out is not None else Path("runs") / default_name, overwrite=overwrite)


@contextmanager
def stages(total: int) -> Iterator[Callable[[str], None]]:
    """Progress on stderr, advanced by the yielded ``on_stage(name)`` callback.

    On a terminal: a rich progress bar. Otherwise (a log file, CI): a plain line with the current
    stage every :data:`PROGRESS_INTERVAL_S` seconds (``VISNAV_PROGRESS_INTERVAL_S``, default 5), so a
    logged run never goes quiet for long.
    """
    if sys.stderr.isatty():
        with _rich_stages(total) as on_stage:
            yield on_stage
    else:
        with _plain_stages(total) as on_stage:
            yield on_stage


@contextmanager
def _rich_stages(total: int) -> Iterator[Callable[[str], None]]:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("[bold]{task.description:<34}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
    ) as progress:
        task = progress.add_task("starting", total=total)
        started = [False]

        def on_stage(name: str) -> None:
            if started[0]:
                progress.advance(task)
            started[0] = True
            progress.update(task, description=name)

        yield on_stage
        progress.update(task, completed=total, description="done")


@contextmanager
def _plain_stages(total: int) -> Iterator[Callable[[str], None]]:
    """Every :data:`PROGRESS_INTERVAL_S` seconds, one line with the stage the run is in.

    Nothing is printed before the first interval has passed, so a run that stops early on a bad
    input shows only its one-line error.
    """
    start = time.monotonic()
    state = {"k": 0, "name": "starting"}
    lock = threading.Lock()
    stop = threading.Event()

    def on_stage(name: str) -> None:
        with lock:
            state["k"] = min(state["k"] + 1, total)
            state["name"] = name

    def heartbeat() -> None:
        while not stop.wait(PROGRESS_INTERVAL_S):
            with lock:
                elapsed = time.monotonic() - start
                print(f"visnav: [{state['k']}/{total}] {state['name']} ({elapsed:.0f} s)", file=sys.stderr,
                      flush=True)

    beat = threading.Thread(target=heartbeat, name="visnav-progress", daemon=True)
    beat.start()
    try:
        yield on_stage
    finally:
        stop.set()
        beat.join()


def print_summary(folder: Path, lines: Mapping[str, object]) -> None:
    from rich.console import Console

    console = Console()
    for key, value in lines.items():
        console.print(
            f"{key:<36} {value:.4g}" if isinstance(value, float) else f"{key:<36} {value}", markup=False
        )
    console.print(f"run folder: {folder}", markup=False)


LogOption = Annotated[
    Path | None,
    typer.Option(
        "--log",
        help="Also write the run for a viewer: a Foxglove MCAP log (FILE.mcap; visnav.eval.mcap_log).",
        dir_okay=False,
    ),
]
RerunOption = Annotated[
    Path | None,
    typer.Option(
        "--rerun",
        help="Also write the run as a rerun recording (FILE.rrd; needs visnav[viz]).",
        dir_okay=False,
    ),
]


def check_log(log: Path | None, rerun: Path | None = None) -> None:
    """Fail early on a ``--log`` / ``--rerun`` path that cannot be written (wrong suffix, a folder)."""
    from visnav.errors import ConfigError

    for flag, path, suffix in (("--log", log, ".mcap"), ("--rerun", rerun, ".rrd")):
        if path is None:
            continue
        if path.suffix.lower() != suffix:
            raise ConfigError(f"{flag} {path}: must end in {suffix}")
        if path.is_dir():
            raise ConfigError(f"{flag} {path}: is a folder, expected a file")
        parent = path.expanduser().absolute().parent
        while not parent.exists():
            parent = parent.parent
        if not os.access(parent, os.W_OK):
            raise ConfigError(f"{flag} {path}: {parent} is not writable")
