"""Conformance against the real SITL recordings: the ground station's side of each
recording (every packet not from the vehicle, raw bytes, at its recorded time) is played to
the simulator, and the vehicle's answers are compared with the real vehicle's in the same
file: every COMMAND_ACK (command and result, in order), the sequence of flight modes and when
they changed, the STATUSTEXTs (numbers masked), the landed-state changes, where it ended."""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import all as M

from sitl.harness import DirectLink
from sitl.sim import SimConfig, Simulator

sys.path.insert(0, str(Path(__file__).parent))
from sitl_recordings import Rec, load  # noqa: E402

START_S = 2.0  # the recordings start on a booted vehicle; replay starts this far into boot
# texts the simulator does not reproduce (boot hash differs per run)
_SKIP = re.compile(r"^[0-9a-f]{32}$")


def _mask(text: str) -> str:
    return re.sub(r"\d+(\.\d+)?", "#", text)


def _events(items: list[tuple[float, object]]) -> dict[str, list]:
    acks, modes, texts, landed, armed, track = [], [], [], [], [], []
    last_mode = last_landed = last_armed = None
    final = None
    for t, m in items:
        typ = m.get_type()
        if typ == "COMMAND_ACK":
            acks.append((t, m.command, m.result))
        elif typ == "HEARTBEAT":
            if m.custom_mode != last_mode:
                last_mode = m.custom_mode
                modes.append((t, m.custom_mode))
            a = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if a != last_armed:
                last_armed = a
                armed.append((t, a))
        elif typ == "STATUSTEXT" and not _SKIP.match(m.text):
            texts.append((t, m.severity, _mask(m.text)))
        elif typ == "EXTENDED_SYS_STATE" and m.landed_state != last_landed:
            last_landed = m.landed_state
            landed.append((t, m.landed_state))
        elif typ == "GLOBAL_POSITION_INT":
            final = m
            track.append((t, m))
    return {"acks": acks, "modes": modes, "texts": texts, "landed": landed, "armed": armed,
            "final": final, "track": track}


def _replay(recs: list[Rec], autopilot: str, vehicle: str) -> tuple[Simulator, dict]:
    sim = Simulator(SimConfig(autopilot=autopilot, vehicle=vehicle, ekf_ready_s=1.0))
    link = DirectLink(sim)
    gcs = [r for r in recs if r.src != 1]
    i = 0
    end = recs[-1].t_s + START_S
    while sim.t_s < end:
        while i < len(gcs) and gcs[i].t_s + START_S <= sim.t_s + 1e-9:
            sim.receive(gcs[i].raw)
            i += 1
        link.run(0.01)
    got = [(r.t_s - START_S, r.msg) for r in link.log]
    return sim, _events(got)


# (recording, flavour, vehicle, tolerance in s on mode-change times: the real runs differ by
# seconds over a whole flight, see BEHAVIOUR.md "Takeoff ... ≈26 s; landing ... ≈38-43 s")
CASES = [
    ("nominal.tlog", "ardupilot", "copter", 2.0),
    ("battery_failsafe.tlog", "ardupilot", "copter", 2.0),
    ("thrust_loss.tlog", "ardupilot", "copter", 3.0),
    ("gps_loss.tlog", "ardupilot", "copter", 2.0),
    ("pilot_override.tlog", "ardupilot", "copter", 2.0),
    ("gcs_loss.tlog", "ardupilot", "copter", 2.0),
    ("px4/px4_nominal.tlog", "px4", "copter", 3.0),
    ("px4/px4_battery_failure.tlog", "px4", "copter", 3.0),
    ("px4/px4_offboard.tlog", "px4", "copter", 3.0),
    ("px4/px4_pilot_override.tlog", "px4", "copter", 3.0),
]


@pytest.mark.parametrize(("name", "autopilot", "vehicle", "tol_s"), CASES,
                         ids=[c[0].split("/")[-1].removesuffix(".tlog") for c in CASES])
def test_replayed_gcs_gets_the_real_answers(sitl_data: Path, name: str, autopilot: str,
                                            vehicle: str, tol_s: float) -> None:
    recs = load(sitl_data / name)
    real = _events([(r.t_s, r.msg) for r in recs if r.src == 1 and r.msg.get_srcComponent() == 1])
    sim, got = _replay(recs, autopilot, vehicle)
    # every command gets the same answer, in the same order
    assert [(c, r) for _, c, r in got["acks"]] == [(c, r) for _, c, r in real["acks"]]
    # the same modes in the same order, each within tol_s
    assert [m for _, m in got["modes"]] == [m for _, m in real["modes"]]
    for (ts, _), (tr, m) in zip(got["modes"][1:], real["modes"][1:], strict=True):
        assert abs(ts - tr) < tol_s, f"mode {m:#x}: sim {ts:.2f} s, real {tr:.2f} s"
    assert [a for _, a in got["armed"]] == [a for _, a in real["armed"]]
    for (ts, _), (tr, a) in zip(got["armed"][1:], real["armed"][1:], strict=True):
        # the disarm ends a whole landing; the real SITLs themselves vary by 3-5 s there
        # (BEHAVIOUR.md: ArduCopter lands from 30 m in 38-43 s, PX4 from 20 m in 25-28 s)
        assert abs(ts - tr) < tol_s + 2.5, f"armed={a}: sim {ts:.2f} s, real {tr:.2f} s"
    # the firmware's own texts: same text and severity, each within tol_s
    crash = next((t for t, _, x in real["texts"] if x.startswith("SIM Hit ground at")), 1e9)
    for tr, sev, text in real["texts"]:
        if name.startswith("thrust") and tr > crash + 0.5:
            continue  # the real quad hops about after the crash (more texts); ours stays put
        match = [x for x in got["texts"] if x[1] == sev and x[2] == text and
                 abs(x[0] - tr) < tol_s * 2]
        assert match, f"text {text!r} sev {sev} at {tr:.2f} s missing; sim said {got['texts']}"
    assert [s for _, s in got["landed"]][-1] == [s for _, s in real["landed"]][-1]
    fs, fr = got["final"], real["final"]
    if name.startswith("thrust"):
        # where it first hit the ground: the real quad hops metres about afterwards
        def at_crash(ev: dict) -> object:
            t_hit = next(t for t, _, x in ev["texts"] if x.startswith("SIM Hit ground at"))
            return min(ev["track"], key=lambda tm: abs(tm[0] - t_hit))[1]
        fs, fr = at_crash(got), at_crash(real)
    d_n = (fs.lat - fr.lat) * 1e-7 * 111320.0
    d_e = (fs.lon - fr.lon) * 1e-7 * 111320.0 * math.cos(math.radians(fr.lat * 1e-7))
    # a quad that lost a motor loops away as it sinks and a GPS-less estimate random-walks: in
    # those two the real end point is itself a few metres of chance (7 m truth-vs-estimate in
    # gps_loss)
    # px4_offboard ends after 18 s of PX4's uncontrolled POSCTL sink (real drift 4 m W, 2 m S)
    tol_m = 6.0 if name.startswith(("thrust", "gps")) or "offboard" in name else 2.5
    assert math.hypot(d_n, d_e) < tol_m, f"ended {d_n:.1f} m N, {d_e:.1f} m E of the real one"
