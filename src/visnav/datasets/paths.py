"""Where datasets live: $VISNAV_DATA, default ../shared/datasets (relative to the working directory)."""

from __future__ import annotations

import os
from pathlib import Path

from visnav.errors import DataNotFoundError

DEFAULT_DATA_ROOT = Path("..") / "shared" / "datasets"


def data_root() -> Path:
    """The dataset root folder from ``VISNAV_DATA`` (not checked for existence)."""
    return Path(os.environ.get("VISNAV_DATA", str(DEFAULT_DATA_ROOT))).expanduser()


def dataset_dir(name: str) -> Path:
    """The folder ``<data_root>/<name>``; raises :class:`DataNotFoundError` when it is missing."""
    folder = data_root() / name
    if not folder.is_dir():
        raise DataNotFoundError(
            f"dataset folder {folder} not found (set VISNAV_DATA to the folder that holds {name}/)"
        )
    return folder
