"""The fixed-wing glide rows of the decision table (companion.decision.glide): pure step()
over hand-built contexts, with real plans from companion.glide_plan."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from companion.config import AppConfig, ConfigError, config_from_dict
from companion.decision.glide import GlideMemory, site_id
from companion.decision.model import (
    CandidateSite,
    FlyGlide,
    GlideSetup,
    LeaveLoiter,
    MachineParams,
    PlanGlide,
    RequestSelection,
    SendStatus,
    StopCommanding,
    Vehicle,
)
from companion.glide import GlideState
from companion.glide_plan import StripParams, StripSite, choose
from companion.glide_strips import polygon_axis_deg
from companion.glide_supervisor import glide_params, speed_to_fly
from companion.statemachine import (
    Context,
    GlidePlanned,
    GlideProgress,
    GlideUploaded,
    Machine,
    ModeChange,
    Sites,
    State,
    Tick,
    Trigger,
    step,
)
from companion.triggers import Cause, Severity, TriggerEvent
from flight.geodesy import offset_latlon
from flight.modes import ModeCause
from flight.telemetry import FlightMode

LAT, LON, GROUND = -35.36, 149.16, 584.0
P = MachineParams(glide_replan_s=3.0)
GP = glide_params(AppConfig())
SP = StripParams()


def ctx(t: float, agl: float = 150.0) -> Context:
    return Context(t, P, Vehicle(LAT, LON, GROUND + agl, agl, 12.0, FlightMode.AUTO))


def site(rank: int, n: float, e: float, last_resort: bool = False) -> CandidateSite:
    lat, lon = offset_latlon(LAT, LON, n, e)
    return CandidateSite(rank, lat, lon, GROUND, "grass", 0.9, 0.05, math.hypot(n, e), 0.0,
                         last_resort=last_resort)


def texts(actions: list) -> list[str]:
    return [a.text for a in actions if isinstance(a, SendStatus)]


def plan(n: float, e: float, height: float = 150.0, sid: str = "s"):
    """A real plan from (0, 0) heading north to a strip at (n, e) with its axis north."""
    gs = GlideState(0.0, (0.0, 0.0), height, 11.0, 0.0, (0.0, 0.0))
    return choose(gs, [StripSite(sid, (n, e), 0.0, 60.0, 15.0)], GP, SP)


def to_planning() -> tuple[Machine, list]:
    m, a = step(Machine(), ctx(0.0), Trigger(TriggerEvent(0.0, Cause.ENGINE_OUT,
                                                         Severity.EMERGENCY, "energy")))
    assert m.state == State.GLIDE_SETUP
    assert any(isinstance(x, GlideSetup) for x in a)
    assert RequestSelection("select") in a
    assert texts(a) == ["FL: engine out — gliding to a strip"]
    sites = (site(1, 300.0, 0.0), site(2, -200.0, 100.0), site(3, 50.0, 50.0, last_resort=True))
    m, a = step(m, ctx(0.5), Sites(sites))
    assert m.state == State.PLANNING
    (pg,) = [x for x in a if isinstance(x, PlanGlide)]
    assert [s.rank for s in pg.sites] == [1, 2]  # the water/trees site is not planned for
    return m, a


def fly(m: Machine, pl, sid: str, t: float = 1.0) -> Machine:
    m, a = step(m, ctx(t), GlidePlanned(t, pl, sid, (500.0, 0.0), None))
    assert m.state == State.UPLOADING
    (fg,) = [x for x in a if isinstance(x, FlyGlide)]
    assert fg.plan is pl
    return m


def test_engine_out_to_loiter_final_landed() -> None:
    m, _ = to_planning()
    ch = plan(300.0, 0.0)
    assert ch.plan is not None and not ch.plan.direct  # high: over the strip, loiter down
    sid = site_id(m.sites[0])
    m = fly(m, ch.plan, sid)
    assert m.glide.site_id == sid and m.site_index == 0
    m, a = step(m, ctx(2.0), GlideUploaded(True, "7 items"))
    assert m.state == State.LOITERING and a == []
    m, a = step(m, ctx(2.5), GlideProgress("exit", 0.8, 4))
    assert m.state == State.APPROACH and LeaveLoiter(0.8) in a
    m, a = step(m, ctx(3.0), GlideProgress("final", seq=6))
    assert m.state == State.FINAL and texts(a) == ["FL: on final"]
    # no re-plan on the final, whatever the time
    m2, a = step(m, ctx(30.0), Tick())
    assert m2.state == State.FINAL and not any(isinstance(x, PlanGlide) for x in a)
    v = replace(ctx(40.0, 0.0).vehicle, landed=True)
    m, a = step(m, replace(ctx(40.0, 0.0), vehicle=v), Tick())
    assert m.state == State.LANDED


def test_direct_plan_goes_to_approach_and_nothing_reachable_goes_straight() -> None:
    m, _ = to_planning()
    ch = plan(200.0, 0.0, height=60.0)  # low and close: straight in
    assert ch.plan is not None and ch.plan.direct
    m = fly(m, ch.plan, "x")
    m, _ = step(m, ctx(2.0), GlideUploaded(True))
    assert m.state == State.APPROACH
    m, _ = to_planning()
    far = plan(3000.0, 0.0, height=100.0)
    assert far.plan is None and far.refused  # out of reach: refused with a reason
    m, a = step(m, ctx(1.0), GlidePlanned(1.0, None, "", far.straight_ahead_ne_m, None,
                                          far.refused))
    assert m.state == State.UPLOADING and m.glide.straight
    (fg,) = [x for x in a if isinstance(x, FlyGlide)]
    assert fg.plan is None and fg.straight_ne_m == far.straight_ahead_ne_m
    assert texts(a) == ["FL: no strip in reach — straight ahead"]


def test_upload_retries_then_gives_up_but_keeps_replanning() -> None:
    m, _ = to_planning()
    m = fly(m, plan(300.0, 0.0).plan, "s")
    for k in range(P.glide_upload_retries):
        m, a = step(m, ctx(2.0 + k), GlideUploaded(False, "TIMEOUT"))
        assert m.state == State.UPLOADING and any(isinstance(x, FlyGlide) for x in a)
    m, a = step(m, ctx(9.0), GlideUploaded(False, "TIMEOUT"))
    assert m.state == State.APPROACH and texts(a) == ["FL: mission failed (TIMEOUT)"]


def test_replan_period_keep_drop_and_straight() -> None:
    m, _ = to_planning()
    pl = plan(300.0, 0.0).plan
    s1 = site_id(m.sites[0])
    m = fly(m, pl, s1, t=1.0)
    m, _ = step(m, ctx(1.5), GlideUploaded(True))
    assert m.state == State.LOITERING
    m2, a = step(m, ctx(3.0), Tick())  # 1.5 s after the plan: not yet
    assert not any(isinstance(x, PlanGlide) for x in a)
    m, a = step(m, ctx(4.1), Tick())
    (pg,) = [x for x in a if isinstance(x, PlanGlide)]
    assert pg.current is pl and pg.exclude == ()
    # still makes it: keep, nothing sent
    m2, a = step(m, ctx(4.5), GlidePlanned(4.5, pl, s1, (0.0, 0.0), keep_margin_m=6.0))
    assert m2.state == State.LOITERING and a == []
    # a little short (within the approach reserve): still kept
    other = plan(-200.0, 100.0, sid=site_id(m.sites[1])).plan
    s2 = site_id(m.sites[1])
    m2, a = step(m, ctx(4.5), GlidePlanned(4.5, other, s2, (0.0, 0.0), keep_margin_m=-9.0))
    assert m2.state == State.LOITERING and a == []
    # short beyond the reserve: the next strip, the old one dropped
    m3, a = step(m, ctx(4.5), GlidePlanned(4.5, other, s2, (0.0, 0.0), keep_margin_m=-16.0))
    assert m3.state == State.UPLOADING and m3.glide.dropped == (s1,) and m3.site_index == 1
    assert "FL: strip out of reach (margin -16 m) — next" in texts(a)
    # short and nothing reachable: straight ahead
    m4, a = step(m, ctx(4.5), GlidePlanned(4.5, None, "", (900.0, 0.0), keep_margin_m=-16.0))
    assert m4.state == State.UPLOADING and m4.glide.straight and m4.glide.dropped == (s1,)
    # out of the loiter, short and nothing else in reach: press on to the strip ahead
    ap = replace(m, state=State.APPROACH)
    m6, a = step(ap, ctx(4.5), GlidePlanned(4.5, None, "", (900.0, 0.0), keep_margin_m=-16.0))
    assert m6.state == State.APPROACH and m6.glide.site_id == s1 and not m6.glide.straight
    assert not any(isinstance(x, FlyGlide) for x in a)
    assert texts(a) == ["FL: short (-16 m), no other strip — pressing on"]
    # ... but another strip in reach is taken
    m7, a = step(ap, ctx(4.5), GlidePlanned(4.5, other, s2, (0.0, 0.0), keep_margin_m=-16.0))
    assert m7.state == State.UPLOADING and m7.site_index == 1
    # straight ahead and still nothing: keep flying it
    m4 = replace(m4, state=State.APPROACH)
    m5, a = step(m4, ctx(9.0), GlidePlanned(9.0, None, "", (880.0, 0.0)))
    assert m5.state == State.APPROACH and a == []


def test_pilot_yields_and_failsafe_resumes() -> None:
    m, _ = to_planning()
    m = fly(m, plan(300.0, 0.0).plan, "s")
    m, _ = step(m, ctx(2.0), GlideUploaded(True))
    y, a = step(m, ctx(3.0), ModeChange(ModeCause.PILOT, FlightMode.STABILIZED))
    assert y.state == State.YIELDED and any(isinstance(x, StopCommanding) for x in a)
    assert not any(isinstance(x, (FlyGlide, PlanGlide, LeaveLoiter)) for x in a)
    r, a = step(m, ctx(3.0), ModeChange(ModeCause.FAILSAFE, FlightMode.RTL))
    assert r.state == State.UPLOADING and any(isinstance(x, FlyGlide) for x in a)
    p2 = replace(P, take_over_failsafe=False)
    o, a = step(m, replace(ctx(3.0), params=p2), ModeChange(ModeCause.FAILSAFE, FlightMode.RTL))
    assert o.state == State.AUTOPILOT_LANDING and any(isinstance(x, StopCommanding) for x in a)


def test_select_timeout_plans_without_strips() -> None:
    m, _ = step(Machine(), ctx(0.0), Trigger(TriggerEvent(0.0, Cause.ENGINE_OUT,
                                                         Severity.EMERGENCY, "rpm")))
    m2, a = step(m, ctx(1.0), Tick())
    assert m2.state == State.GLIDE_SETUP
    m2, a = step(m, ctx(P.select_timeout_s + 0.1), Tick())
    assert m2.state == State.PLANNING and PlanGlide((), ()) in a
    assert isinstance(m2.glide, GlideMemory)


def test_fixed_wing_config_section() -> None:
    cfg = config_from_dict({"vehicle": {"kind": "fixed_wing"},
                            "fixed_wing": {"best_glide_mps": 14, "glide_ratio": 9.0}})
    assert cfg.fixed_wing.best_glide_mps == 14.0 and glide_params(cfg).glide_ratio == 9.0
    with pytest.raises(ConfigError, match="fixed_wing.glide_ratio"):
        config_from_dict({"fixed_wing": {"glide_ratio": 0.5}})
    with pytest.raises(ConfigError, match="fixed_wing.max_glide_mps"):
        config_from_dict({"fixed_wing": {"best_glide_mps": 20.0, "max_glide_mps": 15.0}})
    with pytest.raises(ConfigError, match="fixed_wing.strip_lenght_m"):
        config_from_dict({"fixed_wing": {"strip_lenght_m": 40.0}})


def test_speed_to_fly_and_polygon_axis() -> None:
    gp = glide_params(AppConfig())
    assert speed_to_fly(gp, 0.0, 16.0).best_glide_mps == pytest.approx(11.0)
    assert speed_to_fly(gp, 10.0, 16.0).best_glide_mps == pytest.approx(14.0)
    assert speed_to_fly(gp, 20.0, 16.0).best_glide_mps == pytest.approx(16.0)
    import numpy as np

    a = math.radians(30.0)
    u, w = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    rect = np.array([s * 30 * u + t * 7.5 * w for s, t in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
    assert polygon_axis_deg(rect) == pytest.approx(30.0, abs=1e-6)


def test_strip_turned_into_the_wind_within_its_free_margin() -> None:
    from companion.glide_strips import into_wind_axis_deg, rotation_fits

    # a 60 x 15 m strip turned 90 deg needs 22.5 m of free ground beside it
    assert rotation_fits(60.0, 15.0, 22.6, 90.0) and not rotation_fits(60.0, 15.0, 22.4, 90.0)
    assert rotation_fits(60.0, 15.0, 0.0, 0.0) and not rotation_fits(60.0, 15.0, 1.0, 10.0)
    wind = (0.0, -10.0)  # air moving west: the wind axis is 90 deg (east-west)
    # found north-south (crosswind 10 m/s): turned until the crosswind is <= 5 m/s (off 30 deg)
    a = into_wind_axis_deg(0.0, 60.0, 15.0, 40.0, wind, 6.0)
    assert a in (pytest.approx(60.0), pytest.approx(120.0))  # 90 deg off: either way
    assert 10.0 * abs(math.cos(math.radians(a))) <= 5.0 + 1e-9
    # little free ground: only as far as it fits (less than 10 deg here), never further
    b = into_wind_axis_deg(0.0, 60.0, 15.0, 4.0, wind, 6.0)
    turn = (b + 90.0) % 180.0 - 90.0
    assert 0.0 < abs(turn) < 10.0 and rotation_fits(60.0, 15.0, 4.0, turn)
    # already within the crosswind limit, or calm: the selector's axis
    assert into_wind_axis_deg(80.0, 60.0, 15.0, 40.0, wind, 6.0) == 80.0
    assert into_wind_axis_deg(0.0, 60.0, 15.0, 40.0, (0.1, 0.1), 6.0) == 0.0


def test_touchdown_in_any_glide_phase_is_landed() -> None:
    """A touchdown short of the mission's NAV_LAND (FINAL never reached) still ends the glide:
    ArduPlane stays armed and reports ON_GROUND ~10 s later."""
    m, _ = to_planning()
    ch = plan(300.0, 0.0)
    m = fly(m, ch.plan, site_id(m.sites[0]))
    m, _ = step(m, ctx(2.0), GlideUploaded(True, "7 items"))
    m, _ = step(m, ctx(2.5), GlideProgress("exit", 0.8, 4))
    assert m.state == State.APPROACH
    low_fast = replace(ctx(3.0, 0.5).vehicle, groundspeed_mps=11.0)  # the flare: flying
    m2, _ = step(m, replace(ctx(3.0, 0.5), vehicle=low_fast), Tick())
    assert m2.state == State.APPROACH
    rolling = replace(ctx(4.0, 0.1).vehicle, groundspeed_mps=4.0)
    m2, a = step(m, replace(ctx(4.0, 0.1), vehicle=rolling), Tick())
    assert m2.state == State.LANDED and texts(a) == ["FL: touchdown in approach"]


def test_empty_selection_at_the_trigger_is_asked_again() -> None:
    """An unusable frame (banked, off the map) at the trigger: the strips are asked for again
    (up to 3 times, within the select timeout) before planning straight ahead."""
    m, _ = step(Machine(), ctx(0.0), Trigger(TriggerEvent(0.0, Cause.ENGINE_OUT,
                                                         Severity.EMERGENCY, "energy")))
    for i in range(3):
        m, a = step(m, ctx(0.1 + 0.1 * i), Sites((), "frame unusable"))
        assert m.state == State.GLIDE_SETUP and a == [RequestSelection("select")], a
    m, a = step(m, ctx(0.5), Sites((), "frame unusable"))
    assert m.state == State.PLANNING and any(isinstance(x, PlanGlide) for x in a)


def test_a_plan_that_lands_long_is_remade_for_its_strip() -> None:
    """The exit the plan in force will take leaves +28 m at the aim point (a real ArduPlane
    run: the loiter could not burn it without a lap too many): a fresh plan to the same
    strip that fits (its residual ~0) replaces it; one that fits no better does not."""
    m, _ = to_planning()
    pl = plan(300.0, 0.0).plan
    s1 = site_id(m.sites[0])
    m = fly(m, pl, s1, t=1.0)
    m, _ = step(m, ctx(1.5), GlideUploaded(True))
    fresh = replace(plan(300.0, 0.0, height=140.0).plan, excess_m=0.5)
    m2, a = step(m, ctx(4.5), GlidePlanned(4.5, fresh, s1, (0.0, 0.0), keep_margin_m=28.0))
    assert m2.state == State.UPLOADING and m2.glide.dropped == ()
    (fg,) = [x for x in a if isinstance(x, FlyGlide)]
    assert fg.plan is fresh and "FL: re-planned (margin 28 m)" in texts(a)
    no_better = replace(fresh, excess_m=27.0)
    m3, a = step(m, ctx(4.5), GlidePlanned(4.5, no_better, s1, (0.0, 0.0), keep_margin_m=28.0))
    assert m3.state == State.LOITERING and a == []
    m4, a = step(m, ctx(4.5), GlidePlanned(4.5, fresh, s1, (0.0, 0.0), keep_margin_m=6.0))
    assert m4.state == State.LOITERING and a == []  # within glide_long_margin_m: kept
