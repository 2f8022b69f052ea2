"""Shared fixtures: the real data in ``../shared/data`` (read in place, never copied)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FORCEDLAND_SHARED_DATA", ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` from the project root; the tests that need it fail loudly without it."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"shared data not found at {SHARED_DATA} (set FORCEDLAND_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def sitl_data(shared_data: Path) -> Path:
    return shared_data / "sitl"


@pytest.fixture(scope="session")
def aerial_data(shared_data: Path) -> Path:
    return shared_data / "aerial"
