"""flight.modes — the one mode attribution — on exact cases and on the packet sequence of the
pilot-safety issue (a real ArduCopter SITL: RC failsafe RTL, "Radio Failsafe Cleared", the
pilot's LOITER 0.5 s later; and PX4's manual-control loss then the pilot's POSCTL), fed to the
tracker, to ``forcedland replay`` and to the live app: each must end YIELDED, with zero
commands after the pilot's change."""

from __future__ import annotations

import asyncio
import struct
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from flight.modes import (
    AttributionParams,
    ModeAttributor,
    ModeCause,
    is_failsafe_text,
)
from flight.state import StateTracker
from flight.telemetry import FlightMode

M = mav2
HOME = (-35.363261, 149.165230, 584.0)
# PX4 custom modes (main << 16 | sub << 24)
PX4 = {"HOLD": 0x03040000, "RTL": 0x05040000, "POSCTL": 0x00030000, "LAND": 0x06040000}
AP = {"GUIDED": 4, "RTL": 6, "LOITER": 5, "LAND": 9}
T_PILOT = 22.5  # the pilot's mode heartbeat in both scripts


# ------------------------------------------------------------------ exact cases
@pytest.mark.parametrize(("text", "starts"), [
    ("Radio Failsafe", True), ("Radio Failsafe Cleared", False), ("GCS Failsafe", True),
    ("GCS Failsafe Cleared", False), ("Battery Failsafe", True),
    ("Battery 1 is low 10.90V used 383 mAh", True), ("EKF variance", True),
    ("EKF Failsafe: changed to LAND Mode", True), ("Failsafe activated", True),
    ("Failsafe activated: entering Hold for 5 seconds", True), ("GPS Glitch cleared", False),
    ("Radio link restored", False), ("Battery OK", False), ("SmartRTL deactivated: bad position",
                                                            False),
    ("Switching to Position is currently not available", False), ("Arming motors", False),
    ("FL: autopilot failsafe — not taking over (config)", False),
])
def test_failsafe_texts(text: str, starts: bool) -> None:
    assert is_failsafe_text(text) is starts


def test_attribution_params_range_checked() -> None:
    with pytest.raises(ValueError, match="text_after_s"):
        AttributionParams(text_after_s=5.0)


# ------------------------------------------------------------------ the packet scripts
def _mav() -> Any:
    m = M.MAVLink(None, srcSystem=1, srcComponent=1)
    m.robust_parsing = True
    return m


def issue_script(flavour: str) -> list[tuple[float, Any]]:
    """(t_s, message) of the vehicle, 0–30 s: airborne at 40 m under our control; battery
    critical at 5 s (MAV_STATE_CRITICAL from then on, so the RC failsafe's only evidence is its
    text); the RC failsafe at 20.0 s; our mode again at 20.3 s; RC back at 22.0 s; the pilot's
    mode switch at 22.5 s (ArduCopter LOITER / PX4 POSCTL)."""
    ap = flavour == "ardupilot"
    autopilot = M.MAV_AUTOPILOT_ARDUPILOTMEGA if ap else M.MAV_AUTOPILOT_PX4
    ours, fs_mode, pilot = (("GUIDED", "RTL", "LOITER") if ap else ("HOLD", "RTL", "POSCTL"))
    table = AP if ap else PX4
    out: list[tuple[float, Any]] = []
    mav = _mav()
    t, mode, status = 0.0, ours, M.MAV_STATE_ACTIVE
    events = {20.0: (fs_mode, M.MAV_STATE_CRITICAL), 20.3: (ours, None), T_PILOT: (pilot, None)}
    texts = ({20.0: "Radio Failsafe", 22.0: "Radio Failsafe Cleared"} if ap else
             {19.8: "Failsafe activated"})
    lat, lon, alt = HOME[0] + 1e-4, HOME[1], HOME[2] + 40.0
    out.append((0.0, mav.home_position_encode(int(HOME[0] * 1e7), int(HOME[1] * 1e7),
                                              int(HOME[2] * 1e3), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)))
    step = 0.1
    while t < 30.0 + 1e-9:
        k = round(t, 1)
        if k in events:
            mode = events[k][0]
            if events[k][1] is not None:
                status = events[k][1]
        if k >= 5.0 and status == M.MAV_STATE_ACTIVE and k < 20.0:
            status = M.MAV_STATE_CRITICAL  # battery critical: stays CRITICAL
        volt_mv = 12400 if k < 5.0 else 10000
        hb_due = abs(k - round(k)) < 1e-6 or k in events
        if hb_due:
            base = (M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
            out.append((t, mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, autopilot, base,
                                                table[mode], status, 3)))
        if k in texts:  # after the heartbeat, in the same millisecond (as ArduCopter does)
            out.append((t + 0.001, mav.statustext_encode(
                M.MAV_SEVERITY_WARNING if ap else M.MAV_SEVERITY_CRITICAL,
                texts[k].encode())))
        out.append((t + 0.002, mav.global_position_int_encode(
            int(t * 1000), int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 40000, 0, 0, 0,
            0)))
        out.append((t + 0.003, mav.attitude_encode(int(t * 1000), 0.0, 0.0, 0.0, 0.0, 0.0,
                                                   0.0)))
        if abs(k * 2 - round(k * 2)) < 1e-6:
            out.append((t + 0.004, mav.sys_status_encode(0, 0, 0, 500, volt_mv, 1000, 50, 0, 0,
                                                         0, 0, 0, 0)))
            out.append((t + 0.005, mav.gps_raw_int_encode(int(t * 1e6), 3, int(lat * 1e7),
                                                          int(lon * 1e7), int(alt * 1000),
                                                          80, 100, 0, 0, 10)))
            out.append((t + 0.006, mav.extended_sys_state_encode(0, M.MAV_LANDED_STATE_IN_AIR)))
        t = round(t + step, 3)
    return sorted(out, key=lambda x: x[0])


def _fold(flavour: str, expect_from_s: float = 1.0) -> tuple[ModeAttributor, list[Any]]:
    tr = StateTracker()
    att = ModeAttributor().attach(tr)
    ours = FlightMode.GUIDED if flavour == "ardupilot" else FlightMode.HOLD
    engaged = False
    for t, msg in issue_script(flavour):
        buf = msg.pack(_mav())
        (decoded,) = _mav().parse_buffer(buf)
        tr.update(decoded, t)
        if not engaged and t >= expect_from_s:
            att.expect({ours})
            engaged = True
    return att, [(a.cause, a.change.new) for a in att.history if a.engaged]


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_issue_sequence_attributed_failsafe_then_pilot(flavour: str) -> None:
    att, got = _fold(flavour)
    ours = FlightMode.GUIDED if flavour == "ardupilot" else FlightMode.HOLD
    pilot = FlightMode.POSITION
    assert got == [(ModeCause.FAILSAFE, FlightMode.RTL), (ModeCause.OURS, ours),
                   (ModeCause.PILOT, pilot)]
    assert att.pilot is not None and att.pilot.change.t_s == pytest.approx(T_PILOT)
    # decided at the pilot's heartbeat itself: LOITER / POSCTL is no failsafe action
    assert att.pilot.t_s == pytest.approx(T_PILOT)
    assert att.commands_blocked


def test_cleared_text_never_explains_a_change() -> None:
    """The old rule: a failsafe word in the last 2 s → failsafe. "Radio Failsafe Cleared"
    0.5 s before an RTL by the pilot's switch: the pilot's (after the grace period)."""
    from flight.state import ModeChange, StatusText
    from flight.telemetry import Autopilot

    a = ModeAttributor()
    a.expect({FlightMode.GUIDED})
    a.on_text(StatusText(10.0, 4, "Radio Failsafe Cleared"))
    a.on_change(ModeChange(10.5, FlightMode.GUIDED, FlightMode.RTL, 4, 6, "RTL", 5, True, 5,
                           Autopilot.ARDUPILOT, 2))
    assert a.pending is not None and a.commands_blocked and a.pilot is None
    a.poll(10.7)
    assert a.pending is not None  # 0.2 s: its text may still come
    a.poll(10.81)
    assert a.pilot is not None and a.pilot.cause is ModeCause.PILOT
    # a failsafe text explains one change only: the second RTL after one "Radio Failsafe"
    b = ModeAttributor()
    b.expect({FlightMode.GUIDED})
    b.on_text(StatusText(20.0, 4, "Radio Failsafe"))
    ch = ModeChange(20.1, FlightMode.GUIDED, FlightMode.RTL, 4, 6, "RTL", 5, True, 5,
                    Autopilot.ARDUPILOT, 2)
    b.on_change(ch)
    assert b.history[-1].cause is ModeCause.FAILSAFE
    b.on_change(ModeChange(20.5, FlightMode.RTL, FlightMode.GUIDED, 6, 4, "GUIDED", 5, True, 5,
                           Autopilot.ARDUPILOT, 2))
    b.on_change(ModeChange(21.0, FlightMode.GUIDED, FlightMode.RTL, 4, 6, "RTL", 5, True, 5,
                           Autopilot.ARDUPILOT, 2))
    b.poll(21.5)
    assert [x.cause for x in b.history] == [ModeCause.FAILSAFE, ModeCause.OURS, ModeCause.PILOT]


def test_px4_failsafe_action_after_its_delay_is_the_failsafe() -> None:
    """Beside the real PX4 1.16 SIH (tests/test_firmware_real_worlds.py): battery failure →
    system_status CRITICAL at a heartbeat whose mode stays Hold (its failsafe's "Hold for 5 s"),
    then AUTO.LAND with the status already CRITICAL, and no STATUSTEXT on the onboard link.
    That Land is PX4's failsafe (the rise 5 s before, once); beyond status_before_s, on
    ArduPilot (no failsafe delay), or a second change on the same rise: the pilot's."""
    from flight.state import ModeChange, StatusChange
    from flight.telemetry import Autopilot

    def run(autopilot: Autopilot, dt_s: float) -> list[ModeCause]:
        a = ModeAttributor()
        a.expect({FlightMode.HOLD})
        a.on_status(StatusChange(10.0, 4, 5))  # MAV_STATE_ACTIVE -> CRITICAL, mode unchanged
        a.on_change(ModeChange(10.0 + dt_s, FlightMode.HOLD, FlightMode.LAND, 0, 0, "LAND", 5,
                               True, 5, autopilot, 2))
        a.poll(10.0 + dt_s + 0.5)
        if a.pilot is None:  # ours again, then PX4 lands again on the same evidence
            a.on_change(ModeChange(11.0 + dt_s, FlightMode.LAND, FlightMode.HOLD, 0, 0, "HOLD",
                                   5, True, 5, autopilot, 2))
            a.on_change(ModeChange(12.0 + dt_s, FlightMode.HOLD, FlightMode.LAND, 0, 0, "LAND",
                                   5, True, 5, autopilot, 2))
            a.poll(12.6 + dt_s)
        return [x.cause for x in a.history]

    assert run(Autopilot.PX4, 5.0) == [ModeCause.FAILSAFE, ModeCause.OURS, ModeCause.PILOT]
    assert run(Autopilot.PX4, 6.5) == [ModeCause.PILOT]  # beyond status_before_s (6 s)
    assert run(Autopilot.ARDUPILOT, 5.0) == [ModeCause.PILOT]
    with pytest.raises(ValueError, match="status_before_s"):
        AttributionParams(status_before_s=40.0)


def test_pilot_latch_survives_our_commands_until_released() -> None:
    att, _ = _fold("ardupilot")
    assert att.pilot is not None
    att.expect({FlightMode.GUIDED})  # a later command must not clear it (the old bug)
    assert att.pilot is not None and att.commands_blocked
    att.release("operator: test")
    assert att.pilot is None and not att.commands_blocked


# ------------------------------------------------------------------ replay of the packets
def _write_tlog(path: Path, script: list[tuple[float, Any]], t0_unix: float = 1.7e9) -> None:
    mav = _mav()
    with path.open("wb") as f:
        for t, msg in script:
            f.write(struct.pack(">Q", int((t0_unix + t) * 1e6) & ~3))
            f.write(msg.pack(mav))


def _replay(path: Path) -> list[dict[str, Any]]:
    """``forcedland replay`` with the camera and finder of the live test below."""
    from companion.config import AppConfig
    from companion.replay import replay_tlog

    return list(replay_tlog(path, AppConfig(), camera=_Cam(), finder=_NoSites()))


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_replay_of_the_issue_packets_yields(tmp_path: Path, flavour: str) -> None:
    p = tmp_path / f"{flavour}.tlog"
    _write_tlog(p, issue_script(flavour))
    recs = _replay(p)
    modes = [(r["who"], r["mode"]) for r in recs if r["kind"] == "mode"]
    assert modes == [("failsafe", "RTL"), ("pilot", "POSITION")]
    states = [r["to"] for r in recs if r["kind"] == "state"]
    assert states[-1] == "YIELDED"
    t_pilot = next(r["t_rel_s"] for r in recs if r["kind"] == "mode" and r["who"] == "pilot")
    moves = [r for r in recs if r["kind"] == "action"
             and r["action"] in ("Reposition", "LandHere", "DeployParachute")]
    assert moves and all(r["t_rel_s"] < t_pilot for r in moves)
    # the RC failsafe's RTL does not end the landing: a command follows it before the pilot
    t_fs = next(r["t_rel_s"] for r in recs if r["kind"] == "mode" and r["who"] == "failsafe")
    assert any(t_fs < r["t_rel_s"] < t_pilot for r in moves)


# ------------------------------------------------------------------ the live app, same packets
_MOVING = {M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_SET_MODE,
           M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_CHANGE_SPEED,
           M.MAV_CMD_DO_PARACHUTE}


class ScriptedVehicle:
    """Plays ``script`` (t_s, message) on a memory link at loop time and ACKs every command
    ACCEPTED; records every command that moves the vehicle or changes its mode."""

    def __init__(self, end: Any, script: list[tuple[float, Any]]) -> None:
        self.end, self.script = end, script
        self.mav = _mav()
        self.commands: list[tuple[float, str]] = []

    async def play(self) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for t, msg in self.script:
            delay = t0 + t - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            self.end.write(msg.pack(self.mav))

    async def listen(self) -> None:
        loop = asyncio.get_running_loop()
        parser = _mav()
        while True:
            data = await self.end.read()
            if not data:
                return
            for m in parser.parse_buffer(data) or []:
                name = m.get_type()
                if name in ("COMMAND_LONG", "COMMAND_INT"):
                    if m.command in _MOVING:
                        self.commands.append((loop.time(), f"{name} {m.command}"))
                    self.end.write(self.mav.command_ack_encode(
                        m.command, M.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(),
                        m.get_srcComponent()).pack(self.mav))
                elif name in ("SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT",
                              "SET_POSITION_TARGET_LOCAL_NED"):
                    self.commands.append((loop.time(), name))


class _NoSites:
    def find(self, image_bgr: Any, pose: Any, reach: Any, **kw: Any) -> Any:
        from companion.sites import FinderResult

        return FinderResult(pose.t_s, True, "nothing safe in view", (), 0.05, 0.001)

    def reevaluate(self, res: Any, *a: Any, **k: Any) -> Any:
        return res

    def verify(self, *a: Any, **k: Any) -> Any:
        raise AssertionError("no site, nothing to verify")


class _Cam:
    intrinsics = None
    name = "fake"

    async def capture(self, after_t_s: float, timeout_s: float) -> Any:
        import numpy as np

        from companion.camera_source import Frame

        return Frame(after_t_s, np.zeros((72, 128, 3), np.uint8), 1)

    def close(self) -> None:
        pass


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_live_app_fed_the_issue_packets_yields_and_sends_nothing_after(
        tmp_path: Path, flavour: str) -> None:
    from companion.app import ForcedLandingApp
    from companion.config import AppConfig, LogConfig
    from companion.journal import Journal, read_journal
    from companion.statemachine import State
    from flight.adapters import make_adapter
    from flight.link import LinkConfig, MavLink
    from flight.transport import memory_pipe
    from sitl import vtime

    async def main() -> tuple[Any, ScriptedVehicle, Any]:
        app_end, veh_end = memory_pipe()
        veh = ScriptedVehicle(veh_end, issue_script(flavour))
        tasks = [asyncio.create_task(veh.listen()), asyncio.create_task(veh.play())]
        link = MavLink(app_end, LinkConfig(timesync_hz=0))
        await link.start()
        adapter = await make_adapter(link, flavour)
        cfg = AppConfig(log=LogConfig(log_dir=str(tmp_path)))
        app = ForcedLandingApp(cfg, link, adapter, _Cam(), Journal(tmp_path), vtime=True,
                               finder=_NoSites())
        run = asyncio.create_task(app.run(29.0))
        await run
        for t in tasks:
            t.cancel()
        await link.close()
        return app, veh, adapter

    app, veh, adapter = vtime.run(main())
    assert app.machine.state == State.YIELDED
    assert app.stats.task_errors == 0, app.stats.errors
    assert adapter.is_pilot_in_control()
    assert veh.commands, "the app flew (searched) before the failsafe"
    after = [c for c in veh.commands if c[0] >= T_PILOT]
    assert after == []
    assert any(20.0 <= c[0] < T_PILOT for c in veh.commands), "resumed after the RC failsafe"
    recs = read_journal(tmp_path)
    live = [(r["who"], r["name"]) for r in recs if r["kind"] == "mode" and r["who"] != "ours"]
    assert [w for w, _ in live] == ["failsafe", "pilot"]
    texts = [r["text"] for r in recs if r["kind"] == "status"]
    assert "FL: no commands until operator re-trigger" in texts
    # replay of the same packets decides the same: failsafe then pilot, YIELDED
    p = tmp_path / "same.tlog"
    _write_tlog(p, issue_script(flavour))
    rec = _replay(p)
    assert [r["who"] for r in rec if r["kind"] == "mode"] == [w for w, _ in live]
    assert [r["to"] for r in rec if r["kind"] == "state"][-1] == "YIELDED"
