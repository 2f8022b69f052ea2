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


def test_demo_engine_out_lands_on_a_safe_strip(tmp_path: Path) -> None:
    d = tmp_path / "demo"
    out = subprocess.run([sys.executable, "-m", "companion.cli", "demo", "--json", "--scenario",
                          "engine_out", "--autopilot", "ardupilot", "--log-dir", str(d)],
                         capture_output=True, text=True, timeout=600)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["outcome"] == "landed", res
    assert res["ok"] is True and res["crashed"] is False and res["touchdown_safe"] is True
    assert out.returncode == 0, out.stderr[-2000:]
    # the bench targets are medians (bench/glide.py); one run is held to looser bounds:
    # measured on this seed -31.0 m and +1.0 m along (the vision's thread timing is not
    # bit-exact), the strip's footprint is 60 m long and the aim 20 m past its near end
    assert abs(res["touchdown_along_err_m"]) <= 40.0
    assert abs(res["touchdown_cross_err_m"]) <= 12.0
    assert abs(res["touchdown_heading_err_deg"]) <= 20.0
    assert 0.0 < res["detect_latency_s"] <= 2.0
    assert 0.0 < res["touchdown_vspeed_mps"] < 3.0
    assert math.isfinite(res["touchdown_lat_deg"])
    html = (d / "report.html").read_text()
    for text in ("FL: engine out — gliding to a strip", "glide footprint", "planned path",
                 "aim point", "FL: on final", "touchdown_along_err_m"):
        assert text in html, text
    recs = [json.loads(x) for x in (d / "journal.jsonl").read_text().splitlines()]
    missions = [r for r in recs if r["kind"] == "glide_mission"]
    assert missions and all(r["ok"] for r in missions)
    states = [r["new"] for r in recs if r["kind"] == "state"]
    assert states[:4] == ["GLIDE_SETUP", "PLANNING", "UPLOADING", "LOITERING"] or \
        states[:4] == ["GLIDE_SETUP", "PLANNING", "UPLOADING", "APPROACH"], states
    assert states[-2:] == ["FINAL", "LANDED"], states
