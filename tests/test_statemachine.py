"""companion.statemachine: the table and pure step() over hand-built contexts."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from companion.decision.model import (
    Awaiting,
    CandidateSite,
    CheckControllability,
    LandHere,
    MachineParams,
    Reposition,
    RequestSelection,
    ResumeCommanding,
    SendStatus,
    StopCommanding,
    Vehicle,
    compass,
)
from companion.statemachine import (
    ACTIVE,
    IGNORED,
    TABLE,
    CommandDone,
    Context,
    Controllability,
    Event,
    Machine,
    ModeChange,
    Sites,
    State,
    Tick,
    Trigger,
    Verify,
    describe_table,
    horizontal_m,
    offset_latlon,
    step,
)
from companion.triggers import Cause, Severity, TriggerEvent
from flight.modes import ModeCause
from flight.telemetry import FlightMode

LAT, LON, GROUND = -35.36, 149.16, 584.0
P = MachineParams()


def veh(n=0.0, e=0.0, agl=30.0, **kw) -> Vehicle:
    lat, lon = offset_latlon(LAT, LON, n, e)
    return Vehicle(lat, lon, GROUND + agl, agl, **kw)


def ctx(t, v=None, **kw) -> Context:
    return Context(t, P, v if v is not None else veh(), **kw)


def site(rank, n, e, cls="grass", reachable=True) -> CandidateSite:
    lat, lon = offset_latlon(LAT, LON, n, e)
    d = math.hypot(n, e)
    b = math.degrees(math.atan2(e, n)) % 360
    return CandidateSite(rank, lat, lon, GROUND, cls, 0.9, 0.05, d, b, 1.0, reachable)


def trig(t=0.0, cause=Cause.BATTERY, sev=Severity.CRITICAL) -> Trigger:
    return Trigger(TriggerEvent(t, cause, sev, "test"))


def texts(actions):
    return [a.text for a in actions if isinstance(a, SendStatus)]


def to_selecting():
    m, a = step(Machine(), ctx(0.0), trig())
    assert m.state == State.TRIGGERED
    assert texts(a) == ["FL: battery critical — forced landing"]
    assert any(isinstance(x, CheckControllability) for x in a)
    m, a = step(m, ctx(0.0), Controllability(True))
    assert m.state == State.SELECTING and a == [RequestSelection("select")]
    return m


def test_table_is_data_and_complete() -> None:
    """Every (state, event type) pair is handled by a row or explicitly ignored (not both);
    rows hold the functions themselves; a handler's own choice of state is in its row."""
    import typing

    events = typing.get_args(Event)
    assert len(events) == 10  # 7 + the glide's GlidePlanned, GlideUploaded, GlideProgress
    handled = {(st, r.event) for r in TABLE
               for st in (r.state if isinstance(r.state, frozenset) else {r.state})}
    every = {(st, ev) for st in State for ev in events}
    assert every - handled - set(IGNORED) == set()
    assert handled & set(IGNORED) == set()
    assert all(callable(r.guard) and callable(r.handler) for r in TABLE)
    rows = describe_table()
    assert len(rows) == len(TABLE) > 30
    assert rows[0] == {"state": ",".join(sorted(s.value for s in ACTIVE)), "event": "ModeChange",
                       "guard": "pilot", "next": "YIELDED", "handler": "yield"}
    search = next(r for r in rows if r["handler"] == "search")
    assert search["next"] == "FALLBACK or LANDING_IN_PLACE (handler)"


def test_a_handler_choosing_an_undeclared_state_is_caught() -> None:
    """The search handler may land in place (declared); with the declaration removed, the
    same step is taken but recorded as a table defect."""
    import companion.statemachine as smod

    m = replace(to_selecting(), search_try=P.search_max_tries)  # no search left: lands
    m2, a = step(m, ctx(2.0), Sites(()))
    assert m2.state == State.LANDING_IN_PLACE and smod.UNDECLARED == []
    row = next(r for r in TABLE if r.handler.__name__ == "h_search")
    bare = replace(row, may_become=frozenset())
    saved = smod.TABLE
    try:
        smod.TABLE = tuple(bare if r is row else r for r in saved)
        m3, _ = step(m, ctx(2.0), Sites(()))
    finally:
        smod.TABLE = saved
    assert m3.state == State.LANDING_IN_PLACE
    assert smod.UNDECLARED.pop() == ("h_search", State.SELECTING, State.LANDING_IN_PLACE)


def test_geometry_helpers() -> None:
    lat, lon = offset_latlon(LAT, LON, 30.0, 40.0)
    assert horizontal_m(LAT, LON, lat, lon) == pytest.approx(50.0, abs=1e-3)
    assert [compass(b) for b in (0, 44, 46, 90, 180, 270, 337.6, 359)] == [
        "N", "NE", "NE", "E", "S", "W", "N", "N"]


def test_full_forced_landing_sequence() -> None:
    m = to_selecting()
    s1, s2 = site(1, 30.0, 30.0), site(2, -20.0, 0.0)
    m, a = step(m, ctx(0.1), Sites((s1, s2)))
    assert m.state == State.REPOSITIONING and m.first_command_t_s == 0.1
    rep = [x for x in a if isinstance(x, Reposition)]
    assert rep == [Reposition(s1.lat_deg, s1.lon_deg, GROUND + 30.0, "site")]
    assert texts(a) == ["FL: site 1 grass 42 m NE"]
    # on the way: not arrived yet
    m, a = step(m, ctx(5.0, veh(20, 20)), Tick())
    assert m.state == State.REPOSITIONING and a == []
    # arrived over the site at 30 m: descend to the first re-check height (15 m)
    m, a = step(m, ctx(10.0, veh(30, 30)), Tick())
    assert m.state == State.DESCENDING
    assert [x for x in a if isinstance(x, Reposition)] == [
        Reposition(s1.lat_deg, s1.lon_deg, GROUND + 15.0, "descend")]
    m, a = step(m, ctx(15.0, veh(30, 30, agl=15.0)), Tick())
    assert a == [RequestSelection("verify", s1)]
    m, a = step(m, ctx(15.2, veh(30, 30, agl=15.0)), Verify(True))
    assert [x for x in a if isinstance(x, Reposition)] == [
        Reposition(s1.lat_deg, s1.lon_deg, GROUND + 8.0, "descend")]
    m, a = step(m, ctx(19.0, veh(30, 30, agl=8.0)), Tick())
    assert a == [RequestSelection("verify", s1)]
    m, a = step(m, ctx(19.2, veh(30, 30, agl=8.0)), Verify(True))
    assert m.state == State.DESCENDING
    assert [type(x) for x in a] == [SendStatus, LandHere]
    m, a = step(m, ctx(25.0, veh(30.3, 30, agl=0.0, landed=True)), Tick())
    assert m.state == State.LANDED and texts(a) == ["FL: landed 0.3 m from site 1"]


def test_pilot_override_yields_from_every_active_state() -> None:
    for st in ACTIVE:
        m = replace(Machine(state=st), target=Reposition(LAT, LON, 600.0))
        m2, a = step(m, ctx(1.0), ModeChange(ModeCause.PILOT, FlightMode.POSITION))
        assert m2.state == State.YIELDED, st
        assert isinstance(a[0], StopCommanding)
        assert texts(a) == ["FL: pilot override — standing down",
                            "FL: no commands until operator re-trigger"]
        assert not any(isinstance(x, (Reposition, LandHere)) for x in a)
    # not active: a mode change while monitoring is nobody's business
    m2, a = step(Machine(), ctx(1.0), ModeChange(ModeCause.PILOT, FlightMode.POSITION))
    assert m2.state == State.MONITORING and a == []


def test_after_a_yield_only_an_operator_hands_control_back() -> None:
    y = Machine(state=State.YIELDED)
    # another trigger (battery critical): said on the GCS, nothing commanded, still YIELDED
    m2, a = step(y, ctx(2.0), trig())
    assert m2.state == State.YIELDED
    assert texts(a) == ["FL: battery critical — pilot has control"]
    assert all(isinstance(x, SendStatus) for x in a)
    # the autopilot's own failsafe while the pilot flies: not ours to resume
    m2, a = step(y, ctx(2.0), ModeChange(ModeCause.FAILSAFE, FlightMode.RTL))
    assert m2.state == State.YIELDED and a == []
    # an operator asks again: the latch is lifted first, then a forced landing as usual
    m3, a = step(y, ctx(3.0), Trigger(TriggerEvent(3.0, Cause.OPERATOR, Severity.CRITICAL,
                                          "MAV_CMD_USER_1 from 255/190")))
    assert m3.state == State.TRIGGERED
    assert isinstance(a[0], ResumeCommanding) and "MAV_CMD_USER_1" in a[0].reason
    assert isinstance(a[-1], CheckControllability)
    # the next flight (disarmed on the ground) lifts it too
    m4, a = step(y, Context(4.0, P, veh(armed=False)), Tick())
    assert m4.state == State.MONITORING and a == [ResumeCommanding("disarmed")]


def test_warning_does_not_start_a_landing() -> None:
    m, a = step(Machine(), ctx(0.0), trig(sev=Severity.WARNING))
    assert m.state == State.MONITORING and texts(a) == ["FL: battery low — watching"]


def test_not_controllable_goes_secondary() -> None:
    m, _ = step(Machine(), ctx(0.0), trig(cause=Cause.THRUST_LOSS, sev=Severity.EMERGENCY))
    m2, a = step(m, ctx(0.1), Controllability(False, "roll 70 deg"))
    assert m2.state == State.SECONDARY and any(isinstance(x, LandHere) for x in a)
    p2 = replace(P, parachute=True)
    m3, a = step(m, Context(0.1, p2, veh()), Controllability(False, "roll 70 deg"))
    assert m3.state == State.SECONDARY and type(a[-1]).__name__ == "DeployParachute"


def test_gps_loss_autopilot_land_is_not_fought() -> None:
    m, _ = step(Machine(), ctx(0.0), trig(cause=Cause.GPS_LOSS))
    v = veh(position_ok=False, mode=FlightMode.LAND)
    m2, a = step(m, ctx(0.1, v), Controllability(True))
    assert m2.state == State.AUTOPILOT_LANDING
    assert not any(isinstance(x, (Reposition, LandHere)) for x in a)
    assert "not interfering" in texts(a)[0]
    # still in GUIDED: land in place (it cannot steer without a position)
    m3, a = step(m, ctx(0.1, veh(position_ok=False)), Controllability(True))
    assert m3.state == State.LANDING_IN_PLACE and any(isinstance(x, LandHere) for x in a)


def test_reposition_refused_requires_position() -> None:
    m = to_selecting()
    m, _ = step(m, ctx(0.1), Sites((site(1, 20, 0),)))
    m2, a = step(m, ctx(0.2), CommandDone("reposition", False, "FAILED",
                                          "Mode change to GUIDED failed: requires position"))
    assert m2.state == State.AUTOPILOT_LANDING
    assert isinstance(a[0], StopCommanding) and "not interfering" in texts(a)[0]


def test_unsafe_site_on_the_way_takes_the_next() -> None:
    m = to_selecting()
    s1, s2 = site(1, 30, 0), site(2, 0, -25, "soil")
    m, _ = step(m, ctx(0.1), Sites((s1, s2)))
    m2, a = step(m, ctx(3.0, veh(10, 0)), Verify(False, "person in footprint"))
    assert m2.state == State.REPOSITIONING and m2.site == s2
    assert texts(a) == ["FL: site 1 unsafe — site 2 soil 25 m W"]
    assert m2.rejected == ("site 1: person in footprint",)
    # descending, the last site fails: climb back and reselect
    m3 = replace(m2, state=State.DESCENDING)
    m4, a = step(m3, ctx(9.0, veh(0, -25, agl=8.0)), Verify(False, "car"))
    assert m4.state == State.SELECTING
    climbs = [x for x in a if isinstance(x, Reposition)]
    assert climbs and climbs[0].purpose == "climb" and climbs[0].alt_amsl_m == GROUND + 15.0


def test_unreachable_sites_and_fallback_search() -> None:
    m = to_selecting()
    m, a = step(m, ctx(0.1), Sites((site(1, 200, 0, reachable=False),)))
    assert m.state == State.FALLBACK
    rep = [x for x in a if isinstance(x, Reposition)][0]
    v = veh()
    assert horizontal_m(v.lat_deg, v.lon_deg, rep.lat_deg, rep.lon_deg) == pytest.approx(6.0,
                                                                                         abs=1e-3)
    assert rep.alt_amsl_m == GROUND + 25.0  # 30 m AGL already above the 25 m ceiling → capped
    # arrive at the search point → select again → nothing → next point, +2 m
    m2 = m
    for k in range(1, P.search_max_tries):
        tg = m2.target
        arrived = Vehicle(tg.lat_deg, tg.lon_deg, tg.alt_amsl_m, tg.alt_amsl_m - GROUND)
        m2, a = step(m2, ctx(10.0 * k, arrived), Tick())
        assert m2.state == State.SELECTING and a == [RequestSelection("select")]
        m2, a = step(m2, ctx(10.0 * k + 0.1, arrived), Sites((), "no safe site in view"))
        assert m2.state == State.FALLBACK and m2.search_try == k + 1
    tg = m2.target
    arrived = Vehicle(tg.lat_deg, tg.lon_deg, tg.alt_amsl_m, tg.alt_amsl_m - GROUND)
    m2, _ = step(m2, ctx(100.0, arrived), Tick())
    m2, a = step(m2, ctx(100.1, arrived), Sites((), "no safe site in view"))
    assert m2.state == State.LANDING_IN_PLACE and any(isinstance(x, LandHere) for x in a)


def test_search_climbs_two_metres_per_try_below_ceiling() -> None:
    m = to_selecting()
    m, a = step(m, ctx(0.1, veh(agl=12.0)), Sites(()))
    assert [x for x in a if isinstance(x, Reposition)][0].alt_amsl_m == GROUND + 14.0


def test_camera_dead_lands_in_place() -> None:
    m = to_selecting()
    m2, a = step(m, ctx(1.0, camera_ok=False), Tick())
    assert m2.state == State.LANDING_IN_PLACE
    assert texts(a) == ["FL: camera dead — landing in place"]


def test_autopilot_failsafe_takeover_and_resume() -> None:
    # the autopilot's LAND failsafe starts it: we take over when a site is known
    m, a = step(Machine(), ctx(0.0), trig(cause=Cause.AUTOPILOT_FAILSAFE))
    assert m.state == State.TRIGGERED and texts(a) == ["FL: autopilot failsafe — taking over"]
    m, _ = step(m, ctx(0.0), Controllability(True))
    m2, a = step(m, ctx(0.1), Sites(()))
    assert m2.state == State.AUTOPILOT_LANDING  # no site: leave the autopilot's LAND alone
    assert not any(isinstance(x, (Reposition, LandHere)) for x in a)
    m3, a = step(m2, ctx(3.0), Tick())
    assert a == [RequestSelection("select")]
    m4, a = step(m3, ctx(3.1), Sites((site(1, 10, 10),)))
    assert m4.state == State.REPOSITIONING and any(isinstance(x, Reposition) for x in a)
    # the autopilot switches to LAND again while we fly: resume
    m5, a = step(m4, ctx(4.0), ModeChange(ModeCause.FAILSAFE, FlightMode.LAND))
    assert m5.state == State.REPOSITIONING and a[-1] == m4.target
    # config forbids take-over: stand aside
    p2 = replace(P, take_over_failsafe=False)
    m6, a = step(m4, Context(4.0, p2, veh()), ModeChange(ModeCause.FAILSAFE, FlightMode.LAND))
    assert m6.state == State.AUTOPILOT_LANDING and isinstance(a[0], StopCommanding)


def test_ack_lost_retry_then_moving_then_give_up() -> None:
    m = to_selecting()
    m, _ = step(m, ctx(0.1), Sites((site(1, 40, 0),)))
    m2, a = step(m, ctx(1.6), CommandDone("reposition", False, "TIMEOUT"))
    assert m2.retries == 1 and a[-1] == m.target
    # no ACK again but the vehicle is closing in: the command got through
    m3, a = step(m2, ctx(3.1, veh(10, 0)), CommandDone("reposition", False, "TIMEOUT"))
    assert m3.state == State.REPOSITIONING and "moving" in texts(a)[0]
    # no progress at all: resend after progress_timeout, then give up after retries
    m4 = replace(m, retries=P.command_retries)
    m5, a = step(m4, ctx(20.0), Tick())
    assert m5.state == State.LANDING_IN_PLACE


def test_out_of_time_lands_in_place() -> None:
    m = to_selecting()
    m, _ = step(m, ctx(0.1), Sites((site(1, 40, 0),)))
    m2, a = step(m, ctx(5.0, time_left_s=0.0), Tick())
    assert m2.state == State.LANDING_IN_PLACE and "out of time" in texts(a)[0]


def test_statustext_fits_mavlink() -> None:
    m = to_selecting()
    long = replace(site(1, 30, 30), class_name="grass_and_low_vegetation_very_long_name")
    _, a = step(m, ctx(0.1), Sites((long,)))
    assert all(len(t) <= 50 for t in texts(a))


def test_landed_then_next_flight_monitoring() -> None:
    m = Machine(state=State.LANDED)
    m2, _ = step(m, ctx(1.0, veh(agl=10.0)), Tick())
    assert m2.state == State.MONITORING


def test_water_is_a_last_resort_taken_only_when_search_is_over() -> None:
    m = to_selecting()
    water = replace(site(1, 10.0, 0.0, cls="water"), last_resort=True)
    # only water in view: search first (a neighbour point), not the lake
    m, a = step(m, ctx(0.1), Sites((water,)))
    assert m.state == State.FALLBACK and m.search_try == 1
    assert texts(a) == [f"FL: only water/trees — search 1/{P.search_max_tries}"]
    # water listed after a grass site: the grass site is taken even though ranked second
    m2, a = step(to_selecting(), ctx(0.1), Sites((water, site(2, -20.0, 0.0))))
    assert m2.state == State.REPOSITIONING and m2.site is not None and m2.site.rank == 2
    # search tries used up: now the water site is better than landing blind
    m3 = replace(m, state=State.SELECTING, search_try=P.search_max_tries, awaiting="select")
    m3, a = step(m3, ctx(40.0), Sites((water,)))
    assert m3.state == State.REPOSITIONING and m3.site == water
    assert texts(a) == ["FL: site 1 water last resort 10 m N"]
    # after a thrust loss there is no time to search: taken at once
    mt, _ = step(Machine(), ctx(0.0), trig(cause=Cause.THRUST_LOSS, sev=Severity.EMERGENCY))
    mt, _ = step(mt, ctx(0.0), Controllability(True))
    mt, _ = step(mt, ctx(0.1), Sites((water,)))
    assert mt.state == State.REPOSITIONING and mt.site == water


def test_refined_site_moves_the_descent_but_not_the_final_landing() -> None:
    m = to_selecting()
    s1 = site(1, 30.0, 30.0)
    m, _ = step(m, ctx(0.1), Sites((s1,)))
    m, _ = step(m, ctx(10.0, veh(30, 30)), Tick())  # arrived: descend to 15 m
    m, _ = step(m, ctx(15.0, veh(30, 30, agl=15.0)), Tick())
    la, lo = offset_latlon(LAT, LON, 31.0, 30.0)
    m, a = step(m, ctx(15.2, veh(30, 30, agl=15.0)), Verify(True, "", la, lo))
    # a step is still ahead: it flies to the refined position
    assert [x for x in a if isinstance(x, Reposition)] == [
        Reposition(la, lo, GROUND + 8.0, "descend")]
    m, _ = step(m, ctx(19.0, veh(31, 30, agl=8.0)), Tick())
    la2, lo2 = offset_latlon(LAT, LON, 32.0, 30.0)
    m, a = step(m, ctx(19.2, veh(31, 30, agl=8.0)), Verify(True, "", la2, lo2))
    # the last check: it lands where it is, so the site stays where it was flown to
    assert [type(x) for x in a] == [SendStatus, LandHere]
    assert m.site is not None and (m.site.lat_deg, m.site.lon_deg) == (la, lo)


def test_descent_aborted_climbs_and_takes_the_next_site() -> None:
    m = to_selecting()
    s1, s2 = site(1, 30.0, 30.0), site(2, 10.0, 30.0)
    m, _ = step(m, ctx(0.1), Sites((s1, s2)))
    m, _ = step(m, ctx(10.0, veh(30, 30)), Tick())
    m, _ = step(m, ctx(15.0, veh(30, 30, agl=15.0)), Tick())
    m, _ = step(m, ctx(15.2, veh(30, 30, agl=15.0)), Verify(True))
    m, _ = step(m, ctx(19.0, veh(30, 30, agl=8.0)), Tick())
    m, _ = step(m, ctx(19.2, veh(30, 30, agl=8.0)), Verify(True))  # landing under way
    # a car drives in during the landing: back up to the first re-check height, site 2
    m, a = step(m, ctx(22.0, veh(30, 30, agl=6.0)), Verify(False, "obstacle (12 %)"))
    assert m.state == State.REPOSITIONING and m.site == s2
    assert [x for x in a if isinstance(x, Reposition)] == [
        Reposition(s2.lat_deg, s2.lon_deg, GROUND + 15.0, "site")]


def test_a_refused_land_is_sent_again_at_the_next_tick_not_at_once() -> None:
    """An instant refusal (ArduPlane: UNSUPPORTED) used to be re-sent in the same step, for
    ever, at one instant; now the retry waits for the next tick."""
    m = Machine(State.LANDING_IN_PLACE, awaiting=Awaiting.COMMAND)
    m2, a = step(m, ctx(10.0), CommandDone("land", False, "UNSUPPORTED", "no NAV_LAND"))
    assert m2.state == State.LANDING_IN_PLACE and m2.awaiting is Awaiting.RETRY
    assert [type(x) for x in a] == [SendStatus] and a[0].text == "FL: land UNSUPPORTED"
    m3, a = step(m2, ctx(10.1), Tick())
    assert [x.reason for x in a if isinstance(x, LandHere)] == ["retry"]
    assert m3.awaiting is Awaiting.COMMAND and m3.await_t_s == 10.1
    _, a = step(m3, ctx(10.2), Tick())
    assert not [x for x in a if isinstance(x, LandHere)]  # once per refusal


def test_the_sites_land_without_an_ack_is_sent_again_over_the_site() -> None:
    """Over the site at the last re-check height the land goes out; its ACK is lost (the fault
    campaign's 50 % ACK loss): the machine stays on the site (DESCENDING, not LANDING_IN_PLACE)
    and sends the land again at the next tick."""
    m = to_selecting()
    s1 = site(1, 30.0, 30.0)
    m, _ = step(m, ctx(0.1), Sites((s1,)))
    m, _ = step(m, ctx(10.0, veh(30, 30)), Tick())
    m, _ = step(m, ctx(15.0, veh(30, 30, agl=15.0)), Tick())
    m, _ = step(m, ctx(15.2, veh(30, 30, agl=15.0)), Verify(True))
    m, _ = step(m, ctx(19.0, veh(30, 30, agl=8.0)), Tick())
    m, a = step(m, ctx(19.2, veh(30, 30, agl=8.0)), Verify(True))
    assert [type(x) for x in a] == [SendStatus, LandHere]
    m, a = step(m, ctx(22.2, veh(30, 30, agl=7.0)), CommandDone("land", False, "TIMEOUT", ""))
    assert m.state == State.DESCENDING and m.awaiting is Awaiting.RETRY and m.site == s1
    assert [x.text for x in a if isinstance(x, SendStatus)] == ["FL: land TIMEOUT"]
    m, a = step(m, ctx(22.3, veh(30, 30, agl=7.0)), Tick())
    assert m.state == State.DESCENDING
    assert [x.reason for x in a if isinstance(x, LandHere)] == ["retry"]
