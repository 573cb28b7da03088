"""Errors that mean "the user gave something wrong": the CLI prints them as one line, exit code 2."""

from __future__ import annotations

from pathlib import Path


class VisnavError(Exception):
    """Base class of every user-facing error in visnav."""


class ConfigError(VisnavError, ValueError):
    """A parameter has a bad value; the message names the parameter and the value."""


class DataFormatError(VisnavError):
    """An input file cannot be read; the message names the file and, where known, the line."""

    def __init__(self, path: str | Path, message: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else f"{self.path}"
        super().__init__(f"{where}: {message}")


class DataNotFoundError(VisnavError, FileNotFoundError):
    """A file or dataset folder the user named does not exist."""


def check_positive(name: str, value: float) -> float:
    """Return ``value`` if it is a finite number > 0, else raise ``ConfigError`` naming ``name``."""
    if not (value > 0) or value != value or value == float("inf"):
        raise ConfigError(f"{name} ({value!r}) must be a finite number > 0")
    return value


def check_non_negative(name: str, value: float) -> float:
    """Return ``value`` if it is a finite number >= 0, else raise ``ConfigError`` naming ``name``."""
    if not (value >= 0) or value == float("inf"):
        raise ConfigError(f"{name} ({value!r}) must be a finite number >= 0")
    return value


def require_file(path: str | Path, what: str, flag: str | None = None) -> Path:
    """Return ``path`` if it is an existing file; else raise a one-line error saying what is wrong.

    ``what`` names the input ("CARMEN log"), ``flag`` the option it came from ("--carmen"), so the
    message reads ``--carmen x.log: CARMEN log not found``.
    """
    p = Path(path)
    where = f"{flag} {p}" if flag else f"{what} {p}"
    if p.is_dir():
        raise DataNotFoundError(f"{where}: is a folder, expected a file ({what})")
    if not p.exists():
        raise DataNotFoundError(f"{where}: not found" + (f" ({what})" if flag else ""))
    return p


def require_dir(path: str | Path, what: str, flag: str | None = None) -> Path:
    """Return ``path`` if it is an existing folder; else raise a one-line error saying what is wrong."""
    p = Path(path)
    where = f"{flag} {p}" if flag else f"{what} {p}"
    if p.exists() and not p.is_dir():
        raise DataNotFoundError(f"{where}: is a file, expected a folder ({what})")
    if not p.exists():
        raise DataNotFoundError(f"{where}: not found" + (f" ({what})" if flag else ""))
    return p
