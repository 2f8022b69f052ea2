"""Adapters against the sitl simulator in both flavours (virtual time) and the pilot-override
classifier against the real recordings."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import pytest

from flight.adapters import ArduPilotCopter, Px4, distance_m, make_adapter
from flight.adapters.base import AdapterBase
from flight.errors import CommandRejected
from flight.link import LinkConfig, MavLink, mavlink
from flight.state import StateTracker, tlog_messages
from flight.telemetry import FlightMode
from flight.tlog import iter_tlog
from sitl import vtime
from sitl.failures import Failure
from sitl.harness import sim_session
from sitl.sim import SimConfig

M_PER_DEG_LAT = 111_320.0


def _offset(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    return (lat + north_m / M_PER_DEG_LAT,
            lon + east_m / (M_PER_DEG_LAT * math.cos(math.radians(lat))))


async def _ready(s: Any, **cfg: Any) -> tuple[MavLink, AdapterBase]:
    link = MavLink(s.transport, LinkConfig(**cfg))
    await link.start()
    ad = await make_adapter(link)
    await ad.tracker.wait_for(
        lambda st: st.home is not None and st.position is not None and bool(st.ekf_ok)
        and st.gps_fix is not None and st.gps_fix >= 3, 60.0, "home, position, EKF ok")
    return link, ad


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_takeoff_reposition_50m_land_at_point_and_disarm(autopilot: str) -> None:
    async def main() -> dict[str, Any]:
        async with sim_session(SimConfig(autopilot=autopilot, seed=1)) as s:
            link, ad = await _ready(s)
            assert isinstance(ad, ArduPilotCopter if autopilot == "ardupilot" else Px4)
            await ad.takeoff(20.0)
            p0 = ad.state.position
            assert p0 is not None and abs(p0.alt_rel_m - 20.0) <= 1.0
            lat1, lon1 = _offset(p0.lat_deg, p0.lon_deg, 50.0, 0.0)
            await ad.reposition(lat1, lon1, p0.alt_amsl_m)
            d1 = await ad.wait_arrival(lat1, lon1, 1.0)
            await ad.hold()
            held = ad.state.mode
            lat2, lon2 = _offset(lat1, lon1, 0.0, 12.0)  # the landing site, 12 m east
            err_cmd = await ad.land_at(lat2, lon2)
            final = await ad.wait_disarmed(120.0)
            truth = s.truth
            out = {
                "d1": d1, "err_cmd": err_cmd, "armed": final.armed, "truth_armed": truth.armed,
                "truth_err": distance_m(truth.lat_deg, truth.lon_deg, lat2, lon2),
                "est_err": distance_m(final.position.lat_deg, final.position.lon_deg, lat2, lon2)
                if final.position else math.inf,
                "on_ground": truth.on_ground, "pilot": ad.is_pilot_in_control(),
                "acks": [(a.command_name, a.result_name) for a in ad.acks],
                "held": held,
            }
            await link.close()
            return out

    r = vtime.run(main())
    assert r["d1"] <= 1.0 and r["err_cmd"] <= 0.5
    assert r["armed"] is False and r["truth_armed"] is False and r["on_ground"]
    assert r["truth_err"] <= 1.5 and r["est_err"] <= 1.5, r
    assert r["pilot"] is False
    assert r["held"] is (FlightMode.GUIDED if autopilot == "ardupilot" else FlightMode.HOLD)
    assert all(res == "MAV_RESULT_ACCEPTED" for _, res in r["acks"]), r["acks"]
    names = [c for c, _ in r["acks"]]
    assert "MAV_CMD_DO_REPOSITION" in names and "MAV_CMD_NAV_TAKEOFF" in names
    if autopilot == "px4":
        assert "MAV_CMD_NAV_LAND" in names
    else:
        assert names[-1] == "MAV_CMD_DO_SET_MODE"  # LAND by mode, as flown on the real vehicle


@pytest.mark.parametrize(("autopilot", "rc_mode"), [("ardupilot", "LOITER"), ("px4", "POSCTL")])
def test_pilot_mode_change_reported_within_one_heartbeat(autopilot: str, rc_mode: str) -> None:
    async def main() -> dict[str, Any]:
        async with sim_session(SimConfig(autopilot=autopilot, seed=2)) as s:
            link, ad = await _ready(s)
            await ad.takeoff(15.0)
            p0 = ad.state.position
            assert p0 is not None
            lat1, lon1 = _offset(p0.lat_deg, p0.lon_deg, 60.0, 0.0)
            await ad.reposition(lat1, lon1, p0.alt_amsl_m)
            await link.clock.sleep(4.0)
            assert not ad.is_pilot_in_control()
            mode_before = s.truth.mode_name
            if autopilot == "ardupilot":  # RC mode switch (sim failure rc_mode)
                s.inject(Failure("rc_mode", s.truth.t_s + 0.05, (("mode", rc_mode),)))
            else:  # PX4 SIH has no RC: a GCS switches to POSCTL with MANUAL_CONTROL flowing,
                # as in px4_pilot_override.tlog (sent on the raw link: not the adapter's command)
                async def manual() -> None:
                    while True:
                        link.send(link.mav.manual_control_encode(1, 0, 0, 500, 0, 0))
                        await asyncio.sleep(0.1)

                stick = asyncio.get_running_loop().create_task(manual())
                await asyncio.sleep(1.0)
                await link.commands.command_long(mavlink.MAV_CMD_DO_SET_MODE, (1, 3, 0), acks=2)
            tr = await s.wait_until(lambda t: t.mode_name != mode_before, 5.0, "mode switch")
            t_switch = link.now_s()
            await ad.tracker.wait_for(lambda st: ad.is_pilot_in_control(), 3.0, "pilot detected")
            t_seen = link.now_s()
            ov = ad.last_override
            assert ov is not None
            with pytest.raises(CommandRejected) as ei:
                await ad.wait_arrival(lat1, lon1, 1.0, timeout_s=5.0)
            if autopilot == "px4":
                stick.cancel()
            out = {"dt": t_seen - t_switch, "cause": ov.cause.value, "new": ov.change.new,
                   "result": ei.value.result, "truth_mode": tr.mode_name}
            await link.close()
            return out

    r = vtime.run(main())
    assert r["cause"] == "pilot" and r["new"] is FlightMode.POSITION
    assert 0.0 <= r["dt"] <= 1.05, r  # the next HEARTBEAT (1 Hz) carries it
    assert r["result"] == "PILOT_OVERRIDE"


def test_denied_commands_raise_command_rejected() -> None:
    async def main() -> list[tuple[str, str]]:
        out = []
        async with sim_session(SimConfig(autopilot="ardupilot", seed=3)) as s:
            link, ad = await _ready(s)
            await ad.set_mode(FlightMode.GUIDED)
            await ad.arm()
            with pytest.raises(CommandRejected) as ei:  # real ArduPilot: DENIED
                await link.commands.command_int(
                    mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    (0, 0, 0, math.nan), 0, 0, 10.0, want="takeoff as COMMAND_INT frame 6")
            out.append((ei.value.result, ei.value.command))
            with pytest.raises(CommandRejected) as ei:  # only taken as COMMAND_INT
                await link.commands.command_long(mavlink.MAV_CMD_DO_REPOSITION,
                                                 (-1, 1, 0, math.nan, 0, 0, 600))
            out.append((ei.value.result, ei.value.command))
            with pytest.raises(CommandRejected) as ei:  # CHUTE_ENABLED = 0
                await ad.deploy_parachute()
            out.append((ei.value.result, ei.value.command))
            await link.close()
        async with sim_session(SimConfig(autopilot="px4", seed=3)) as s:
            link, ad = await _ready(s)
            link.send(link.mav.param_set_encode(1, 1, b"SYS_FAILURE_EN", 0,
                                                mavlink.MAV_PARAM_TYPE_INT32))
            await link.wait_message("PARAM_VALUE", timeout_s=2.0)
            with pytest.raises(CommandRejected) as ei:
                await link.commands.command_long(mavlink.MAV_CMD_INJECT_FAILURE, (100, 1, 0))
            out.append((ei.value.result, ei.value.command))
            await ad.takeoff(10.0)
            with pytest.raises(CommandRejected) as ei:  # ACCEPTED, then TEMPORARILY_REJECTED
                await ad.set_mode(FlightMode.POSITION)
            out.append((ei.value.result, ei.value.detail))
            await link.close()
        return out

    r = vtime.run(main())
    assert r[0] == ("MAV_RESULT_DENIED", "MAV_CMD_NAV_TAKEOFF")
    assert r[1] == ("MAV_RESULT_UNSUPPORTED", "MAV_CMD_DO_REPOSITION")
    assert r[2] == ("MAV_RESULT_FAILED", "MAV_CMD_DO_PARACHUTE")
    assert r[3] == ("MAV_RESULT_DENIED", "MAV_CMD_INJECT_FAILURE")
    assert r[4][0] == "MAV_RESULT_TEMPORARILY_REJECTED" and "not available" in r[4][1]


def test_ardupilot_gps_loss_guided_refused() -> None:
    async def main() -> tuple[str, str, FlightMode]:
        async with sim_session(SimConfig(autopilot="ardupilot", seed=4)) as s:
            link, ad = await _ready(s)
            await ad.takeoff(15.0)
            s.inject(Failure("gps_loss", s.truth.t_s + 0.1))
            await ad.tracker.wait_for(lambda st: st.mode is FlightMode.LAND, 30.0, "EKF failsafe LAND")
            assert ad.last_override is not None and ad.last_override.cause.value == "failsafe"
            assert not ad.is_pilot_in_control()
            with pytest.raises(CommandRejected) as ei:
                await ad.set_mode(FlightMode.GUIDED)
            mode = ad.state.mode
            await link.close()
            return ei.value.result, ei.value.detail, mode

    result, detail, mode = vtime.run(main())
    assert result == "MAV_RESULT_FAILED" and "requires position" in detail
    assert mode is FlightMode.LAND


# ---------------------------------------------------------------------------- recordings


class _NoLink:
    """Just enough of a link for an adapter that only classifies (no commands sent)."""

    commands = None


@pytest.mark.parametrize(
    ("name", "commanded", "want"),
    [
        ("pilot_override", FlightMode.GUIDED, [("pilot", "LOITER"), ("pilot", "LAND")]),
        ("battery_failsafe", FlightMode.GUIDED, [("failsafe", "RTL"), ("failsafe", "LAND")]),
        ("gps_loss", FlightMode.GUIDED, [("failsafe", "LAND")]),
        ("gcs_loss", FlightMode.GUIDED, [("failsafe", "RTL")]),
        ("px4_offboard", FlightMode.OFFBOARD, [("failsafe", "POSCTL"), ("pilot", "AUTO.LAND")]),
        ("px4_pilot_override", FlightMode.HOLD, [("pilot", "POSCTL"), ("pilot", "AUTO.LAND")]),
        ("px4_battery_failure", FlightMode.HOLD, [("failsafe", "AUTO.LAND")]),
    ],
)
def test_override_classifier_on_recordings(
    sitl_data: Path, name: str, commanded: FlightMode, want: list[tuple[str, str]]
) -> None:
    """Pretend we commanded ``commanded`` once airborne: each later uncommanded change is
    classified as the README says happened (pilot switch vs autopilot failsafe)."""
    path = sitl_data / ("px4" if name.startswith("px4_") else "") / f"{name}.tlog"
    tr = StateTracker()
    ad = AdapterBase(_NoLink(), tr)  # type: ignore[arg-type]
    taken = False
    first_hb_after: float | None = None
    for t, msg in tlog_messages(path):
        tr.update(msg, t)
        st = tr.state
        if not taken and st.mode is commanded and st.position and st.position.alt_rel_m > 10:
            ad._expect(commanded)
            taken = True
        if name == "pilot_override" and first_hb_after is None and ad.overrides:
            first_hb_after = t
    got = [(o.cause.value, o.change.new_name) for o in ad.overrides]
    assert got == want
    if name == "pilot_override":  # reported at the heartbeat that shows LOITER (t = 32.45 s)
        t0 = next(iter(iter_tlog(path))).t_s
        assert first_hb_after is not None and first_hb_after - t0 == pytest.approx(32.45, abs=0.02)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_cli_check_report_with_fly_test_on_sim(autopilot: str) -> None:
    from companion.cli_flight import check_link

    async def main() -> dict[str, Any]:
        async with sim_session(SimConfig(autopilot=autopilot, seed=5)) as s:
            link = MavLink(s.transport, LinkConfig())
            await link.start()
            await link.wait_target(5.0)
            await link.clock.sleep(2.0)  # let the EKF converge (sim ekf_ready_s)
            rep = await check_link(link, fly_test=True)
            await link.close()
            return rep

    rep = vtime.run(main())
    assert rep["ok"] and rep["sitl"] and rep["autopilot"] == autopilot, rep
    assert rep["streams_hz"]["GLOBAL_POSITION_INT"] >= 5.0 and rep["streams_hz"]["HEARTBEAT"] >= 0.8
    assert rep["stream_requests"]["GLOBAL_POSITION_INT"] == "MAV_RESULT_ACCEPTED"
    assert rep["landing_error_m"] is not None and rep["landing_error_m"] <= 1.5
    assert rep["acks"] and all(a["result"] == "MAV_RESULT_ACCEPTED" for a in rep["acks"])
    assert rep["prearm_ok"] is True and rep["firmware"] and rep["unhealthy_sensors"] == []


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_take_over_from_autopilot_battery_failsafe_and_land_at_site(autopilot: str) -> None:
    """As companion_takeover.tlog / px4_companion_takeover.tlog: the autopilot's battery
    failsafe (RTL / Hold→Land) is classified as a failsafe, not a pilot, and land_at wins."""

    async def main() -> dict[str, Any]:
        async with sim_session(SimConfig(autopilot=autopilot, seed=6)) as s:
            link, ad = await _ready(s)
            if autopilot == "ardupilot":
                for name, val in (("BATT_LOW_VOLT", 11.0), ("BATT_CRT_VOLT", 10.4),
                                  ("BATT_FS_LOW_ACT", 2.0), ("BATT_FS_CRT_ACT", 1.0)):
                    link.send(link.mav.param_set_encode(1, 1, name.encode(), val,
                                                        mavlink.MAV_PARAM_TYPE_REAL32))
                    await link.wait_message("PARAM_VALUE", lambda m, n=name: m.param_id == n, 2.0)
            await ad.takeoff(20.0)
            p0 = ad.state.position
            assert p0 is not None
            fail = ("volt", 10.9) if autopilot == "ardupilot" else ("off", 1.0)
            s.inject(Failure("battery", s.truth.t_s + 0.1, (fail,)))
            want = FlightMode.RTL if autopilot == "ardupilot" else FlightMode.LAND
            await ad.tracker.wait_for(lambda st: st.mode is want, 30.0, f"failsafe {want.value}")
            ov = ad.last_override
            site = _offset(p0.lat_deg, p0.lon_deg, 0.0, 25.0)
            await ad.land_at(*site, alt_amsl_m=p0.alt_amsl_m)
            await ad.wait_disarmed(120.0)
            t = s.truth
            out = {"cause": None if ov is None else ov.cause.value, "pilot": ad.is_pilot_in_control(),
                   "err": distance_m(t.lat_deg, t.lon_deg, *site), "armed": t.armed}
            await link.close()
            return out

    r = vtime.run(main())
    assert r["cause"] == "failsafe" and r["pilot"] is False
    assert r["armed"] is False and r["err"] <= 1.5, r


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_autopilot_time_mapped_to_companion_clock(autopilot: str) -> None:
    async def main() -> tuple[str, float, float, float]:
        async with sim_session(SimConfig(autopilot=autopilot, seed=7)) as s:
            link, ad = await _ready(s)
            await link.clock.sleep(5.0)
            st = ad.state
            true_offset = link.now_s() - s.truth.t_s  # companion clock - autopilot boot clock
            att = st.attitude
            assert att is not None and st.autopilot_time_offset_s is not None
            age = link.now_s() - att.t_s
            await link.close()
            return st.time_sync_source, st.autopilot_time_offset_s, true_offset, age

    source, est, true, age = vtime.run(main())
    assert source == "timesync"
    assert abs(est - true) <= 0.02
    assert 0.0 <= age <= 0.2  # sample stamped at capture, not in the future
