"""Issue 11 beside the real ArduCopter SITL (``../shared/firmware``): battery critical at 40 m,
``forcedland run`` (unmodified, a subprocess, synthetic camera over a world at the SITL home)
takes over and flies to its site; the RC link drops (SIM_RC_FAIL 1: "Radio Failsafe", RTL)
and the app takes the RTL over; RC comes back (SIM_RC_FAIL 0: "Radio Failsafe Cleared"); 0.5 s
later the pilot moves the mode switch (RC override of channel 5 to 1685 = FLTMODE5, LOITER in
copter.parm). LOITER must stay, and the app must send nothing after the pilot's change."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from tests.firmware_gcs import Gcs
from tests.firmware_sitl import requires_firmware, start_firmware

pytestmark = requires_firmware

SPEEDUP = 4.0
HOME = (-35.363261, 149.165230, 584.0)
LOITER, GUIDED, RTL = 5, 4, 6


def _cli(*args: str, **kw: Any) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "companion.cli", *args], **kw)


def test_pilot_after_rc_failsafe_on_real_arducopter(tmp_path: Path) -> None:
    world, logs = tmp_path / "world", tmp_path / "logs"
    subprocess.run([sys.executable, "-m", "companion.cli", "make-world", "--out", str(world),
                    f"--origin={HOME[0]},{HOME[1]},{HOME[2]}"], check=True,
                   capture_output=True)
    cfg = tmp_path / "fl.toml"
    cfg.write_text(f'[triggers]\noperator_socket = "{tmp_path / "op.sock"}"\n')
    # the firmware's own battery failsafe off: the RTL below is the radio failsafe's
    no_batt_fs = {"BATT_FS_LOW_ACT": 0, "BATT_FS_CRT_ACT": 0}
    with start_firmware("arducopter", speedup=SPEEDUP, params=no_batt_fs) as fw:
        gcs = Gcs(fw.gcs_url, SPEEDUP)
        app_log = (tmp_path / "app.log").open("wb")
        app = _cli("run", "--connect", fw.url, "--camera", f"world:{world}", "--log-dir",
                   str(logs), "--config", str(cfg), stdout=app_log, stderr=subprocess.STDOUT,
                   cwd=Path(__file__).resolve().parents[1])
        try:
            gcs.mav.mav.request_data_stream_send(1, 1, 0, 4, 1)
            # a cold ArduCopter accepts arming ≈ 44 s after boot: retry like a GCS
            armed = False
            for _ in range(120):
                gcs.mav.mav.set_mode_send(1, 1, GUIDED)
                gcs.command(gcs.m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                if gcs.pump(1.0, lambda: gcs.armed):
                    armed = True
                    break
            assert armed, f"never armed; texts: {gcs.texts[-5:]}"
            gcs.command(gcs.m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 40)
            assert gcs.pump(60, lambda: gcs.rel_alt_m > 38.0), f"takeoff: {gcs.rel_alt_m}"
            gcs.param("SIM_BATT_VOLTAGE", 10.0)  # 3.33 V/cell: the app's battery critical
            assert gcs.pump(40, lambda: gcs.saw("FL: site")), gcs.texts[-8:]
            gcs.pump(2.0 / SPEEDUP)
            gcs.param("SIM_RC_FAIL", 1)
            assert gcs.pump(20, lambda: gcs.saw("Radio Failsafe") and gcs.mode == RTL)
            assert gcs.pump(20, lambda: gcs.mode == GUIDED), "the app took the RTL over"
            gcs.pump(2.0 / SPEEDUP)
            gcs.param("SIM_RC_FAIL", 0)
            assert gcs.pump(20, lambda: gcs.saw("Radio Failsafe Cleared"))
            gcs.pump(0.5 / SPEEDUP)
            gcs.rc = [1500, 1500, 1500, 1500, 1685, 65535, 65535, 65535]  # FLTMODE5: LOITER
            assert gcs.pump(10, lambda: gcs.mode == LOITER), gcs.modes[-4:]
            t_loiter = time.monotonic()
            gcs.pump(12.0 / SPEEDUP)  # 12 s of simulated flight in the pilot's hands
            after = [m for t, m in gcs.modes if t > t_loiter]
            assert after == [] and gcs.mode == LOITER, gcs.modes[-6:]  # LOITER stayed
            assert gcs.saw("FL: pilot override"), [t for _, t in gcs.texts if t.startswith("FL")]
        finally:
            app.send_signal(signal.SIGTERM)
            try:
                app.wait(15)
            except subprocess.TimeoutExpired:
                app.kill()
            app_log.close()
            gcs.close()
    from companion.journal import read_journal

    recs = read_journal(logs)
    modes = [r for r in recs if r["kind"] == "mode" and r.get("who") in ("failsafe", "pilot")]
    assert [(r["who"], r["name"]) for r in modes][-2:] == [("failsafe", "RTL"),
                                                          ("pilot", "LOITER")], modes
    assert "Failsafe" in modes[-2]["why"] or "CRITICAL" in modes[-2]["why"], modes[-2]
    t_pilot = modes[-1]["t_s"]
    sent = [r for r in recs if r["kind"] == "command"]
    assert sent and all(r["t_s"] < t_pilot for r in sent), [r for r in sent
                                                            if r["t_s"] >= t_pilot]
    # the synthetic camera rendered at the firmware's own truth (SIM_STATE), not at the pose
    # the app was told: the estimate's error against it is journalled, and small
    truths = [r for r in recs if r["kind"] == "truth"]
    assert len(truths) >= 2
    errs = sorted(math.hypot(*r["est_err_ne_m"]) for r in truths)
    assert errs[len(errs) // 2] < 3.0, truths
    states = [r["new"] for r in recs if r["kind"] == "state"]
    assert states[-1] == "YIELDED", states
    # on the wire (the app's own link.tlog, every packet in and out): not one command that
    # moves the vehicle or changes its mode after the first LOITER heartbeat it received
    wire = _wire(logs / "link.tlog")
    t_loiter_wire = next(t for t, kind, what in wire if kind == "in" and what == LOITER)
    late = [(t - t_loiter_wire, what) for t, kind, what in wire
            if kind == "out" and t >= t_loiter_wire]
    assert late == []
    assert any(kind == "out" for _, kind, _ in wire)  # it did command before


_MOVING = {"MAV_CMD_DO_REPOSITION", "MAV_CMD_NAV_LAND", "MAV_CMD_DO_SET_MODE",
           "MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_NAV_TAKEOFF", "MAV_CMD_DO_CHANGE_SPEED",
           "MAV_CMD_DO_PARACHUTE"}


def _wire(tlog: Path) -> list[tuple[float, str, Any]]:
    """(t, "in", custom_mode) of the autopilot's heartbeats and (t, "out", command) of the
    app's motion / mode commands, from the app's link .tlog."""
    from pymavlink import mavutil

    out: list[tuple[float, str, Any]] = []
    m = mavutil.mavlink_connection(str(tlog))
    enums = mavutil.mavlink.enums["MAV_CMD"]
    while (msg := m.recv_match()) is not None:
        name, t = msg.get_type(), msg._timestamp
        if name == "HEARTBEAT" and msg.get_srcComponent() == 1:
            out.append((t, "in", msg.custom_mode))
        elif msg.get_srcComponent() == 191 and name in ("COMMAND_LONG", "COMMAND_INT"):
            cmd = enums[msg.command].name if msg.command in enums else str(msg.command)
            if cmd in _MOVING:
                out.append((t, "out", cmd))
        elif msg.get_srcComponent() == 191 and (name == "SET_MODE"
                                                 or name.startswith("SET_POSITION_TARGET")):
            out.append((t, "out", name))
    return out
