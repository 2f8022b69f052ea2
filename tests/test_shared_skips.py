"""Without ../shared (a user's fresh clone) the tests that need it skip, one reason each, and the
summary says how many and how to get them; under CI=true the same absence is an error naming
the folder. Run as a subprocess with both folders pointed at a path that does not exist."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# one test that reads ../shared/data, two (parametrised) that start the real firmware
SELECTED = ["tests/test_app.py::test_replay_nominal_does_nothing",
            "tests/test_firmware_sitl.py"]


def _pytest(tmp_path: Path, ci: bool) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env.update(FORCEDLAND_SHARED_DATA=str(tmp_path / "no-data"),
               FORCEDLAND_FIRMWARE=str(tmp_path / "no-firmware"))
    if ci:
        env["CI"] = "true"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           *SELECTED], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)


def test_absent_shared_folders_skip_with_reason_and_summary(tmp_path: Path) -> None:
    r = _pytest(tmp_path, ci=False)
    assert r.returncode == 0, r.stdout[-3000:]
    assert "3 skipped" in r.stdout
    assert f"shared data not found at {tmp_path / 'no-data'}" in r.stdout
    assert f"real firmware SITL not found at {tmp_path / 'no-firmware'}" in r.stdout
    assert (f"1 tests skipped: {tmp_path / 'no-data'} is absent; set FORCEDLAND_SHARED_DATA="
            in r.stdout)
    assert (f"2 tests skipped: {tmp_path / 'no-firmware'} is absent; set FORCEDLAND_FIRMWARE="
            in r.stdout)


def test_absent_shared_folders_are_an_error_under_ci(tmp_path: Path) -> None:
    r = _pytest(tmp_path, ci=True)
    assert r.returncode != 0, r.stdout[-3000:]
    assert "skipped" not in r.stdout.split("short test summary")[-1]
    assert f"CI=true: shared data not found at {tmp_path / 'no-data'}" in r.stdout
    assert f"CI=true: real firmware SITL not found at {tmp_path / 'no-firmware'}" in r.stdout
    assert "3 errors in" in r.stdout and "passed" not in r.stdout, r.stdout[-2000:]
    assert "3 tests errored" not in r.stdout  # counted per folder:
    assert f"1 tests errored (CI=true makes the absence an error): {tmp_path / 'no-data'}" \
        in r.stdout
