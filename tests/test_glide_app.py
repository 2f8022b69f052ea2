"""The fixed-wing engine-out flow through the app: the ENGINE_OUT trigger in the trigger
monitor (the real ArduPlane recording, replayed at the app's 10 Hz control rate), and
`forcedland demo --scenario engine_out --json` landing the sitl plane on a safe strip."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from companion.config import TriggerConfig
from companion.engine_out import MESSAGE_IDS, EngineOutDetector
from companion.triggers import Cause, Severity, TriggerInputs, TriggerMonitor
from flight.state import StateTracker, tlog_messages
from flight.tlog import iter_tlog

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "sitl"


def _replay(name: str, det: EngineOutDetector | None) -> tuple[float | None, list]:
    path = DATA / name
    if not path.exists():
        pytest.skip(f"{path} not present")
    t0 = next(iter_tlog(path)).t_s
    tr = StateTracker()
    mon = TriggerMonitor(TriggerConfig(), 4, 0, engine_out=det)
    t_fail, out, next_tick = None, [], t0
    for t, m in tlog_messages(path, MESSAGE_IDS | {23, 253, 1}):
        if m.get_type() == "PARAM_SET":
            if m.param_id == "SIM_ENGINE_FAIL" and m.param_value == 4 and t_fail is None:
                t_fail = t - t0
            continue
        tr.update(m, t)
        if t >= next_tick:  # the app's control tick
            next_tick = t + 0.1
            out += [(e.t_s - t0, e) for e in mon.update(TriggerInputs(t, tr.state))]
    return t_fail, out


def test_engine_out_trigger_on_the_real_recording() -> None:
    t_fail, evs = _replay("plane_engine_out.tlog", EngineOutDetector())
    assert t_fail is not None
    eo = [(t, e) for t, e in evs if e.cause == Cause.ENGINE_OUT]
    assert len(eo) == 1 and eo[0][1].severity == Severity.EMERGENCY
    assert 0.0 < eo[0][0] - t_fail <= 2.0, (eo[0][0], t_fail)
    # the throttle servo at full while sinking is not a multicopter motor failure here
    assert not [e for _t, e in evs if e.cause == Cause.THRUST_LOSS]


def test_no_engine_out_trigger_on_a_nominal_recording() -> None:
    _t, evs = _replay("nominal.tlog", EngineOutDetector())
    assert not [e for _t, e in evs if e.cause == Cause.ENGINE_OUT]


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path, subprocess.CompletedProcess]:
    d = tmp_path_factory.mktemp("demo") / "demo"
    out = subprocess.run([sys.executable, "-m", "companion.cli", "demo", "--json", "--scenario",
                          "engine_out", "--autopilot", "ardupilot", "--log-dir", str(d)],
                         capture_output=True, text=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1]), d, out


def test_demo_engine_out_flies_the_glide(demo: tuple) -> None:
    """The demo flies the whole glide through the app and prints the glide figures."""
    res, d, out = demo
    assert res["outcome"] == "landed", res  # a strip plan flown to the final and down
    assert res["crashed"] is False
    for k in ("touchdown_along_err_m", "touchdown_cross_err_m", "touchdown_heading_err_deg"):
        assert math.isfinite(res[k]), res
    assert 0.0 < res["detect_latency_s"] <= 2.0
    assert 0.0 < res["touchdown_vspeed_mps"] < 3.0
    html = (d / "report.html").read_text()
    for text in ("FL: engine out — gliding to a strip", "glide footprint", "planned path",
                 "aim point", "FL: on final", "touchdown_along_err_m"):
        assert text in html, text
    recs = [json.loads(x) for x in (d / "journal.jsonl").read_text().splitlines()]
    missions = [r for r in recs if r["kind"] == "glide_mission"]
    assert missions and all(r["ok"] for r in missions)
    states = [r["new"] for r in recs if r["kind"] == "state"]
    assert states[:3] == ["GLIDE_SETUP", "PLANNING", "UPLOADING"], states
    assert states[-2:] == ["FINAL", "LANDED"], states


def test_demo_engine_out_lands_on_a_safe_strip(demo: tuple) -> None:
    res, _d, out = demo
    assert res["ok"] is True and res["touchdown_safe"] is True, res
    assert out.returncode == 0, out.stderr[-2000:]
    # the bench targets are medians (bench/glide.py); one run is held to looser bounds
    assert abs(res["touchdown_along_err_m"]) <= 40.0
    assert abs(res["touchdown_cross_err_m"]) <= 12.0
    assert abs(res["touchdown_heading_err_deg"]) <= 20.0
