"""``forcedland check --fly-test`` as a user runs it, over a real TCP socket, against
``forcedland sim --cold-start`` (the simulated ArduCopter booting like the real firmware,
sitl/coldstart.py): the progress line on stderr names what it waits for, the JSON reports the
wait and the landing error; a sim that never gets ready makes it give up listing the checks.

Slow (≈ 40 s + 15 s wall): the sim runs paced at 4x.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from typing import Any

import pytest

pytestmark = pytest.mark.slow

CLI = [sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main())"]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _run(ekf_ready: str, *check_args: str) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    port = _free_port()
    sim = subprocess.Popen(CLI + ["sim", "--autopilot", "ardupilot", "--cold-start",
                                  "--ekf-ready", ekf_ready, "--speedup", "4",
                                  "--mavlink", f"tcpin://127.0.0.1:{port}", "--duration", "600"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while True:  # the sim needs a moment to import and bind
            try:
                socket.create_connection(("127.0.0.1", port), timeout=2).close()
                break
            except OSError:
                assert sim.poll() is None and time.monotonic() < deadline, "sim never listened"
                time.sleep(0.2)
        r = subprocess.run(CLI + ["check", "--connect", f"tcpout://127.0.0.1:{port}",
                                  "--fly-test", "--json", *check_args],
                           capture_output=True, text=True, timeout=240)
    finally:
        sim.terminate()
        try:
            sim.wait(10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait(10)
    try:
        return r, json.loads(r.stdout)
    except json.JSONDecodeError:
        raise AssertionError(f"no JSON (rc {r.returncode}): {r.stdout!r} {r.stderr}") from None


def test_check_waits_for_a_cold_sim_and_flies() -> None:
    r, rep = _run("80")  # the measured 41 s boot stretched to 80 s: 20 s of wall time at 4x
    assert r.returncode == 0 and rep["ok"], (rep, r.stderr)
    assert rep["landing_error_m"] is not None and rep["landing_error_m"] <= 1.5
    # the check started a few seconds into the boot: it had to wait, and said for what
    assert rep["not_ready_at_start"] and rep["ready_after_s"] > 0.0, rep
    lines = [x for x in r.stderr.splitlines() if x.startswith("check: waiting")]
    assert lines and "ekf: EKF not ready" in lines[-1] and "prearm: " in r.stderr
    assert rep["arm_attempts"] == 1 and rep["not_ready"] == []


def test_check_gives_up_on_a_sim_that_never_gets_ready() -> None:
    r, rep = _run("inf", "--ready-timeout-s", "8")
    assert r.returncode == 1 and not rep["ok"] and rep["landing_error_m"] is None
    # left in STABILIZE, the firmware's own pre-arm checks pass without a position (as the
    # real one's do); the check still waits for one to fly GUIDED
    assert rep["not_ready"] == ["ekf: EKF not ready: no absolute position (flags 0xa7)"]
    assert rep["prearm_ok"] is True and rep["home"] is not None
    assert "check: gave up: not ready to arm after 8 s; failing: ekf: EKF not ready" in r.stderr
    assert rep["arm_attempts"] == 0 and rep["armed"] is False
