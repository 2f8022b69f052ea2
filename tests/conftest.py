"""Shared fixtures: the real data in ``../shared/data`` (read in place, never copied) and the real
firmware in ``../shared/firmware``.

Where either folder is absent (a user's fresh clone), the tests that need it are skipped with one
reason each, and the summary says how many and how to get them. Under ``CI=true`` the absence is
an error instead (CI must never pass by skipping).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

from tests.firmware_sitl import FIRMWARE_DIR, ON_CI, firmware_missing_reason

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FORCEDLAND_SHARED_DATA", ROOT.parent / "shared" / "data"))
DATA_MISSING = (f"shared data not found at {SHARED_DATA} "
                "(set FORCEDLAND_SHARED_DATA to the folder with sitl/ and aerial/)")
FIRMWARE_MISSING = firmware_missing_reason()


def _missing(reason: str) -> None:
    """Skip the test, or under CI make it an error."""
    if ON_CI:
        pytest.fail(f"CI=true: {reason}", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` from the project root (``FORCEDLAND_SHARED_DATA``)."""
    if not SHARED_DATA.is_dir():
        _missing(DATA_MISSING)
    return SHARED_DATA


@pytest.fixture(scope="session")
def sitl_data(shared_data: Path) -> Path:
    return shared_data / "sitl"


@pytest.fixture(scope="session")
def aerial_data(shared_data: Path) -> Path:
    return shared_data / "aerial"


# Under pytest-xdist (`make test` runs `-n auto --dist loadgroup`) the tests that start real
# firmware share one worker, one after the other (PX4's GCS link is UDP 14550 for every
# instance), and so do the campaign tests (each starts its own worker pool or Ray cluster).
SERIAL_GROUPS = ("firmware", "campaign")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        for group in SERIAL_GROUPS:
            if item.get_closest_marker(group) is not None:
                item.add_marker(pytest.mark.xdist_group(group))
                break


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked ``firmware`` need ``../shared/firmware`` (``FORCEDLAND_FIRMWARE``)."""
    if FIRMWARE_MISSING is not None and item.get_closest_marker("firmware") is not None:
        _missing(FIRMWARE_MISSING)


def _count(reports: list[Any], reason: str) -> int:
    n = 0
    for r in reports:
        text = r.longrepr[2] if isinstance(r.longrepr, tuple) else str(r.longrepr)
        n += reason in text
    return n


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """How many tests were skipped (or, under CI, errored) for want of ../shared, and the fix."""
    stats = terminalreporter.stats
    reports = stats.get("skipped", []) + stats.get("error", []) + stats.get("failed", [])
    lines = []
    for reason, env, path in ((DATA_MISSING, "FORCEDLAND_SHARED_DATA", SHARED_DATA),
                              (FIRMWARE_MISSING, "FORCEDLAND_FIRMWARE", FIRMWARE_DIR)):
        if reason is None:
            continue
        n = _count(reports, reason)
        if n:
            verb = "errored (CI=true makes the absence an error)" if ON_CI else "skipped"
            lines.append(f"{n} tests {verb}: {path} is absent; set {env}=/path/to/it "
                         f"(or place it at {path}) to run them")
    if lines:
        terminalreporter.section("needs ../shared")
        for line in lines:
            terminalreporter.write_line(line)
