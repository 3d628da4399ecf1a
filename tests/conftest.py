"""Shared fixtures. Real-data tests skip when ../shared/data is absent, except in CI where they must run."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def _data_root() -> Path | None:
    from stlie.data.paths import find_data_root

    try:
        return find_data_root(None)
    except Exception:
        return None


@pytest.fixture(scope="session")
def data_root() -> Path:
    """The recorded-motion folder (../shared/data or $STLIE_DATA). Required when CI=true."""
    root = _data_root()
    if root is None:
        msg = "recorded motion data not found: set STLIE_DATA or place it at ../shared/data"
        if _in_ci():
            pytest.fail(f"CI=true but {msg}; a missing dataset in CI is a failure")
        pytest.skip(msg)
    return root
