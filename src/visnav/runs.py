"""Run folders: checked before anything runs, recorded in ``run.json``, never left half-written.

Every ``visnav`` command that writes results goes through :func:`open_run`::

    with open_run(out, "slam-living-room", overwrite=False, seed=0) as folder:
        ...  # write metrics.json, trajectories, plots into folder

- The folder is validated first: ``--out`` below a file, in a read-only place or on a pseudo file
  system (``/proc``, ``/sys``) is a :class:`~visnav.errors.ConfigError` naming ``--out``; a folder
  that already holds files is refused unless ``overwrite`` is set, and then only if it is a visnav
  run folder (it has a ``run.json``) whose old contents are removed first, so no stale file stays
  beside the new ones.
- ``run.json`` is written before the work starts (``status: running``, the command line, versions,
  the git commit, the seed) and rewritten at the end as ``complete``, ``failed`` (with the error)
  or ``interrupted``: a run that died is visible as such.
- A user mistake found while running (a :class:`~visnav.errors.VisnavError`) removes the folder
  again when this run created it, so a bad input leaves nothing behind; other failures keep what
  was written, marked ``failed``.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from visnav.errors import ConfigError, VisnavError
from visnav.io import remove_stale_temporaries, save_json

__all__ = ["RUN_RECORD", "check_out_folder", "open_run", "run_environment"]

RUN_RECORD = "run.json"
#: The command line recorded in run.json; the CLI entry point sets it (``sys.argv`` otherwise).
command_line: list[str] | None = None
_PSEUDO_FILE_SYSTEMS = ("/proc", "/sys", "/dev")


def check_out_folder(folder: Path, *, overwrite: bool, flag: str = "--out") -> bool:
    """Raise :class:`ConfigError` unless ``folder`` can become a fresh run folder; True if it exists.

    Nothing is created or removed here, so a command can check its output before its inputs.
    """
    resolved = folder.expanduser().absolute()
    for pseudo in _PSEUDO_FILE_SYSTEMS:
        if str(resolved) == pseudo or str(resolved).startswith(pseudo + "/"):
            raise ConfigError(f"{flag} {folder}: {pseudo} is not a place for files (a pseudo file system)")
    if resolved.exists():
        if not resolved.is_dir():
            raise ConfigError(f"{flag} {folder}: exists and is not a folder")
        if not os.access(resolved, os.W_OK | os.X_OK):
            raise ConfigError(f"{flag} {folder}: the folder is not writable")
        entries = [p for p in resolved.iterdir() if not _is_stale_temporary(p)]
        if entries:
            if not overwrite:
                raise ConfigError(
                    f"{flag} {folder}: the folder is not empty (give --overwrite to replace a previous run)"
                )
            if not (resolved / RUN_RECORD).is_file():
                raise ConfigError(
                    f"{flag} {folder}: not a visnav run folder (no {RUN_RECORD}); "
                    "refusing to delete its files"
                )
        return True
    ancestor = resolved.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"{flag} {folder}: {ancestor} is a file, not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {folder}: cannot create it, {ancestor} is not writable")
    return False


def _is_stale_temporary(path: Path) -> bool:
    return path.name.startswith(".") and path.name.endswith(".tmp")


def _git_commit() -> str | None:
    """The commit of the checkout visnav runs from (with ``-dirty`` for local changes), if any."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "describe", "--always", "--dirty", "--abbrev=40"],
            capture_output=True, text=True, timeout=5, check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def run_environment() -> dict[str, Any]:
    """Versions and machine facts that make a run's figures reproducible."""
    from importlib.metadata import PackageNotFoundError, version

    versions: dict[str, str] = {"python": platform.python_version()}
    for package in ("visnav", "numpy", "scipy", "opencv-python-headless", "scikit-learn", "scikit-image"):
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            continue
    return {
        "versions": versions,
        "git_commit": _git_commit(),
        "machine": {"platform": platform.platform(), "processor": platform.machine(), "cpus": os.cpu_count()},
    }


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


@contextmanager
def open_run(
    out: str | Path | None,
    default_name: str,
    *,
    overwrite: bool = False,
    seed: int | None = None,
    config: Mapping[str, Any] | None = None,
    argv: list[str] | None = None,
) -> Iterator[Path]:
    """Create the run folder (``out`` or ``runs/<default_name>``), record the run, yield the folder."""
    folder = Path(out) if out is not None else Path("runs") / default_name
    existed = check_out_folder(folder, overwrite=overwrite)
    if existed:
        _clear(folder)
    created = folder  # the outermost folder this run creates (removed again on a user error)
    while not created.parent.exists():
        created = created.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {folder}: cannot create it ({exc.strerror})") from None
    record: dict[str, Any] = {
        "status": "running",
        "command": list(argv if argv is not None else command_line if command_line is not None else sys.argv),
        "cwd": str(Path.cwd()),
        "started": _now(),
        "seed": seed,
        "config": dict(config or {}),
        **run_environment(),
    }
    save_json(folder / RUN_RECORD, record)
    start = time.perf_counter()

    def finish(status: str, error: str | None = None) -> None:
        remove_stale_temporaries(folder)
        record.update(status=status, finished=_now(), duration_s=round(time.perf_counter() - start, 3))
        if error is not None:
            record["error"] = error
        record["files"] = sorted(
            str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() and p.name != RUN_RECORD
        )
        save_json(folder / RUN_RECORD, record)

    try:
        yield folder
    except VisnavError:
        if existed:
            _clear(folder)
        else:
            shutil.rmtree(created, ignore_errors=True)
        raise
    except KeyboardInterrupt:
        finish("interrupted")
        raise
    except BaseException as exc:
        finish("failed", f"{type(exc).__name__}: {exc}")
        raise
    else:
        finish("complete")


def _clear(folder: Path) -> None:
    """Remove a previous run's files (the folder itself stays)."""
    for entry in folder.iterdir():
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
