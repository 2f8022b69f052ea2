"""``forcedland check --fly-test`` against the REAL firmware (../shared/firmware), each started
seconds before the check, as a new user does it: it waits until the vehicle is ready, flies the
test and prints the landing error; a vehicle that cannot get ready (GPS off) makes it give up
with the failing checks. Marker ``firmware`` (skipped without the folder, an error under CI).

Speed-ups: ArduCopter 5x (lock-step, reliable on 2 cores), PX4 SIH 4x. Wall time ≈ 20-30 s each.
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from tests.firmware_sitl import requires_firmware, start_firmware

pytestmark = [*requires_firmware, pytest.mark.slow]

CLI = [sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())"]


def _check(url: str, *extra: str) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    r = subprocess.run(CLI + ["check", "--connect", url, "--fly-test", "--json", *extra],
                       capture_output=True, text=True, timeout=300)
    try:
        rep = json.loads(r.stdout)
    except json.JSONDecodeError:
        raise AssertionError(f"no JSON on stdout (rc {r.returncode}): {r.stdout!r}\n"
                             f"{r.stderr[-3000:]}") from None
    return r, rep


@pytest.mark.parametrize("kind,speedup,autopilot", [
    ("arducopter", 5.0, "ardupilot"),
    ("px4", 4.0, "px4"),
])
def test_fly_test_passes_on_real_firmware_started_seconds_before(
        kind: str, speedup: float, autopilot: str) -> None:
    with start_firmware(kind, speedup=speedup) as fw:
        r, rep = _check(fw.url)
        tail = fw.log_tail()
    assert r.returncode == 0 and rep["ok"], (rep, r.stderr[-3000:], tail)
    assert rep["autopilot"] == autopilot and rep["sitl"] is True
    assert rep["landing_error_m"] is not None and 0.0 <= rep["landing_error_m"] <= 2.0, rep
    assert rep["not_ready"] == [] and rep["prearm_ok"] is True and rep["ekf_ok"] is True
    assert rep["home"] is not None and rep["arm_attempts"] >= 1
    assert [a["result"] for a in rep["acks"]] == ["MAV_RESULT_ACCEPTED"] * len(rep["acks"])
    if rep["not_ready_at_start"]:  # it had to wait: the progress line named what for
        first = rep["not_ready_at_start"][0].split(":")[0]
        assert "waiting for the vehicle to be ready" in r.stderr and f"{first}:" in r.stderr
    print(f"{kind} x{speedup:g}: landing error {rep['landing_error_m']} m, not ready at start "
          f"{rep['not_ready_at_start']}, ready after {rep['ready_after_s']} s, "
          f"{rep['arm_attempts']} ARM attempt(s)")


def test_fly_test_gives_up_on_real_arducopter_without_gps() -> None:
    with start_firmware("arducopter", speedup=5.0, params={"SIM_GPS1_ENABLE": 0}) as fw:
        r, rep = _check(fw.url, "--ready-timeout-s", "15")
    assert r.returncode == 1 and not rep["ok"] and rep["landing_error_m"] is None
    names = [x.split(":")[0] for x in rep["not_ready"]]
    assert {"gps", "ekf", "home"} <= set(names), rep["not_ready"]
    assert rep["arm_attempts"] == 0 and rep["armed"] is False
    assert "waiting for the vehicle to be ready" in r.stderr
    assert "check: gave up: not ready to arm after 15 s; failing: gps: " in r.stderr
