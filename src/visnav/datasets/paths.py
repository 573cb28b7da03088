"""Where datasets live: ``$VISNAV_DATA``, else ``shared/datasets`` beside the visnav checkout.

The default does not depend on the current directory: it is found from this file, walking up to
the checkout that holds ``src/visnav`` and taking ``../shared/datasets`` from there. An installed
(non-editable) visnav has no checkout; then ``../shared/datasets`` from the current directory is
the last resort, and the error says how to set ``VISNAV_DATA``.
"""

from __future__ import annotations

import os
from pathlib import Path

from visnav.errors import DataNotFoundError

_SHARED = Path("shared") / "datasets"


def default_data_root() -> Path:
    """``<checkout>/../shared/datasets`` for a source checkout, else ``../shared/datasets``."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "src" / "visnav").is_dir() and (parent / "pyproject.toml").is_file():
            return parent.parent / _SHARED
    return Path("..") / _SHARED


def data_root() -> Path:
    """The dataset root folder: ``VISNAV_DATA`` if set, else :func:`default_data_root` (unchecked)."""
    env = os.environ.get("VISNAV_DATA")
    return Path(env).expanduser() if env else default_data_root()


def dataset_dir(name: str) -> Path:
    """The folder ``<data_root>/<name>``; raises :class:`DataNotFoundError` when it is missing."""
    folder = data_root() / name
    if not folder.is_dir():
        source = "VISNAV_DATA" if os.environ.get("VISNAV_DATA") else "the default data root"
        raise DataNotFoundError(
            f"dataset folder {folder} not found (from {source}); set VISNAV_DATA to the folder that "
            f"holds {name}/, e.g. `export VISNAV_DATA=/path/to/datasets`"
        )
    return folder
