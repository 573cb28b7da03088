"""Shared fixtures. Dataset tests skip when data is absent, unless VISNAV_REQUIRE_DATA=1 (CI)."""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from visnav.datasets.paths import data_root

# CI runs property tests with a fixed derivation of examples, so a red run can be reproduced.
settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


def _require(name: str) -> Path:
    folder = data_root() / name
    if folder.is_dir():
        return folder
    message = f"dataset {name} not found under {data_root()} (set VISNAV_DATA)"
    if os.environ.get("VISNAV_REQUIRE_DATA") == "1":
        pytest.fail(message + "; VISNAV_REQUIRE_DATA=1 makes this an error")
    pytest.skip(message)


def _require_extra(module: str, extra: str):
    """Import ``module`` of the optional extra ``extra``; skip when it is missing, but fail under
    VISNAV_REQUIRE_DATA=1 (CI installs every extra through ``.[dev]``)."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        message = f"{module} (visnav[{extra}]) is not installed: {exc}"
        if os.environ.get("VISNAV_REQUIRE_DATA") == "1":
            pytest.fail(message + "; VISNAV_REQUIRE_DATA=1 makes this an error")
        pytest.skip(message)


@pytest.fixture
def require_extra():
    """Call with (module, extra name); returns the imported module or skips (fails under
    VISNAV_REQUIRE_DATA=1)."""
    return _require_extra


@pytest.fixture
def require_dataset():
    """Call with a dataset folder name; returns its path or skips (fails under VISNAV_REQUIRE_DATA=1)."""
    return _require


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
