"""The handlers of the transition table: pure ``h_x(machine, ctx, event) -> (machine', actions)``."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from companion.decision.guards import (
    g_no_position,
)
from companion.decision.model import (
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_EMERGENCY,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_NOTICE,
    MAV_SEVERITY_WARNING,
    Action,
    Awaiting,
    CandidateSite,
    CheckControllability,
    CommandDone,
    Context,
    Controllability,
    DeployParachute,
    LandHere,
    Machine,
    ModeChange,
    MotionPurpose,
    Purpose,
    Reposition,
    RequestSelection,
    ResumeCommanding,
    Sites,
    State,
    StopCommanding,
    Tick,
    Trigger,
    Verify,
    _avoid,
    _dist_to_target,
    _goto,
    _last_resort_ok,
    _reachable,
    _remaining_heights,
    _status,
    site_words,
)
from companion.triggers import CAUSE_WORDS, Cause, Severity
from flight.geodesy import horizontal_m, offset_latlon
from flight.modes import CommandKind

# --------------------------------------------------------------------------------- handlers
Result = tuple[Machine, list[Action]]
Handler = Callable[[Machine, Context, Any], Result]


def h_nothing(m: Machine, ctx: Context, ev: Any) -> Result:
    return m, []


def h_trigger(m: Machine, ctx: Context, ev: Trigger) -> Result:
    te = ev.event
    takeover = te.cause == Cause.AUTOPILOT_FAILSAFE
    words = CAUSE_WORDS[te.cause]
    text = (f"FL: {words} — taking over" if takeover else f"FL: {words} — forced landing")
    sev = MAV_SEVERITY_EMERGENCY if te.severity >= Severity.EMERGENCY else MAV_SEVERITY_CRITICAL
    m2 = Machine(state=m.state, since_t_s=m.since_t_s, trigger=te, failsafe_takeover=takeover)
    return m2, [_status(text, sev), CheckControllability()]


def h_warning(m: Machine, ctx: Context, ev: Trigger) -> Result:
    te = ev.event
    if te.severity < Severity.WARNING:
        return m, []
    return m, [_status(f"FL: {CAUSE_WORDS[te.cause].replace(' critical', ' low')} — watching"
                       if te.cause == Cause.BATTERY else
                       f"FL: {CAUSE_WORDS[te.cause]} — watching", MAV_SEVERITY_NOTICE)]


def h_observe_failsafe(m: Machine, ctx: Context, ev: Trigger) -> Result:
    m2 = replace(m, trigger=ev.event, failsafe_takeover=True)
    return m2, [_status("FL: autopilot failsafe — not taking over (config)")]


def h_select(m: Machine, ctx: Context, ev: Any) -> Result:
    return replace(m, awaiting=Awaiting.SELECT, await_t_s=ctx.t_s), [RequestSelection(Purpose.SELECT)]


def h_secondary(m: Machine, ctx: Context, ev: Controllability) -> Result:
    if ctx.params.parachute:
        return m, [_status(f"FL: not controllable ({ev.detail}) — parachute",
                           MAV_SEVERITY_EMERGENCY), DeployParachute(ev.detail)]
    return m, [_status(f"FL: not controllable ({ev.detail}) — land here",
                       MAV_SEVERITY_EMERGENCY), LandHere(ev.detail)]


def h_no_position(m: Machine, ctx: Context, ev: Any) -> Result:
    return m, [_status("FL: no position — autopilot LAND, not interfering")]


def h_no_position_land(m: Machine, ctx: Context, ev: Any) -> Result:
    return m, [_status("FL: no position — cannot steer, landing in place"),
               LandHere("no position")]


def _go_site(m: Machine, ctx: Context, sites: tuple[CandidateSite, ...], idx: int,
             prefix: str = "", climb: bool = False) -> Result:
    site = sites[idx]
    v = ctx.vehicle
    assert v is not None
    # transit height: stay where we are (obstacle clearance) but never below the first
    # re-check height above the site; never climb above the search ceiling to get there;
    # ``climb`` (a descent aborted): back up to the first re-check height
    heights = ctx.params.reverify_agl_m
    floor = site.ground_alt_amsl_m + (heights[0] if heights else 5.0)
    alt = max(v.alt_amsl_m, floor) if (v.alt_amsl_m >= floor - 0.5 or climb) \
        else v.alt_amsl_m
    if m.trigger is not None and m.trigger.cause == Cause.THRUST_LOSS and heights:
        # it cannot hold height anyway: aim low so the autopilot does not fight the sink
        alt = min(v.alt_amsl_m, site.ground_alt_amsl_m + heights[-1])
    cmd = Reposition(site.lat_deg, site.lon_deg, alt, MotionPurpose.SITE)
    m2 = _goto(m, ctx, cmd, sites=sites, site_index=idx, verify_level=0, retries=0)
    return m2, [_status(f"FL: {prefix}{site_words(site)}", MAV_SEVERITY_CRITICAL), cmd]


def h_go_site(m: Machine, ctx: Context, ev: Sites) -> Result:
    probe = replace(m, sites=ev.sites)
    ok_last = _last_resort_ok(m, ctx)
    idx = _reachable(probe, 0, m.rejected_at, ctx.params.reject_radius_m, ok_last)
    if idx < 0:
        idx = next(i for i, s in enumerate(ev.sites)
                   if s.reachable and (ok_last or not s.last_resort))
    return _go_site(m, ctx, ev.sites, idx)


def h_failsafe_no_site(m: Machine, ctx: Context, ev: Sites) -> Result:
    why = ev.reason or "no reachable site"
    return replace(m, awaiting=Awaiting.NOTHING, await_t_s=ctx.t_s), [
        _status(f"FL: {why} — leaving autopilot LAND")]


def spiral_heading_deg(k: int) -> float:
    """Heading of the ``k``-th move (0-based) of a square spiral walked one step at a time:
    legs of 1, 1, 2, 2, 3, 3, ... steps turning N, E, S, W — every stop shows new ground."""
    leg, n = 1, k
    while True:
        for turn in range(2):
            if n < leg:
                return float(((2 * (leg - 1) + turn) % 4) * 90)
            n -= leg
        leg += 1


def _search_point(m: Machine, ctx: Context) -> Reposition:
    """Next point of the climb-and-move search: the next stop of a square spiral from here, a
    step of ``search_step_m`` or ``search_step_agl_frac`` x the height above ground (the view
    moves by about half its width), climbing ``search_climb_m`` up to ``search_max_agl_m`` —
    never down: from above the ceiling it searches at the height it has."""
    v = ctx.vehicle
    assert v is not None
    p = ctx.params
    step_m = max(p.search_step_m, p.search_step_agl_frac * v.agl_m)
    ang = math.radians(spiral_heading_deg(m.search_try))
    lat, lon = offset_latlon(v.lat_deg, v.lon_deg, step_m * math.cos(ang), step_m * math.sin(ang))
    ground = v.alt_amsl_m - v.agl_m
    alt = max(v.alt_amsl_m, min(v.alt_amsl_m + p.search_climb_m, ground + p.search_max_agl_m))
    return Reposition(lat, lon, alt, MotionPurpose.SEARCH)


def h_search(m: Machine, ctx: Context, ev: Any) -> Result:
    p = ctx.params
    why = getattr(ev, "reason", "") or "no safe site"
    if any(s.reachable and s.last_resort for s in getattr(ev, "sites", ())):
        why = "only water/trees"
    if m.search_try >= p.search_max_tries or ctx.time_left_s <= 0 or ctx.vehicle is None:
        return h_land_in_place(m, ctx, ev, f"{why}, search over")
    cmd = _search_point(m, ctx)
    m2 = _goto(m, ctx, cmd, search_try=m.search_try + 1, sites=(), site_index=-1, retries=0)
    return m2, [_status(f"FL: {why} — search {m.search_try + 1}/{p.search_max_tries}"), cmd]


def h_land_in_place(m: Machine, ctx: Context, ev: Any, why: str = "") -> Result:
    why = why or getattr(ev, "detail", "") or getattr(ev, "reason", "") or "no option left"
    m2 = replace(m, state=State.LANDING_IN_PLACE, target=None, awaiting=Awaiting.COMMAND,
                 await_t_s=ctx.t_s, first_command_t_s=m.first_command_t_s if m.first_command_t_s is not None
                 else ctx.t_s)
    return m2, [_status(f"FL: {why} — landing in place", MAV_SEVERITY_CRITICAL), LandHere(why)]


def h_camera_dead(m: Machine, ctx: Context, ev: Tick) -> Result:
    return h_land_in_place(m, ctx, ev, "camera dead")


def h_select_timeout(m: Machine, ctx: Context, ev: Tick) -> Result:
    return h_search(m, ctx, Sites((), "no frame result"))


def h_out_of_time(m: Machine, ctx: Context, ev: Tick) -> Result:
    return h_land_in_place(m, ctx, ev, "out of time")


def h_descend(m: Machine, ctx: Context, ev: Any) -> Result:
    """Arrived over the site (or a re-check passed): go down to the next re-check height, or
    land when none is left."""
    site = m.site
    assert site is not None
    heights = _remaining_heights(ctx, site, m.verify_level)
    v = ctx.vehicle
    if not heights or (v is not None and v.agl_m <= ctx.params.min_agl_m):
        m2 = replace(m, awaiting=Awaiting.COMMAND, await_t_s=ctx.t_s, target=None)
        return m2, [_status(f"FL: landing on site {site.rank}", MAV_SEVERITY_CRITICAL),
                    LandHere(f"site {site.rank}")]
    h = heights[0]
    level = ctx.params.reverify_agl_m.index(h)
    cmd = Reposition(site.lat_deg, site.lon_deg, site.ground_alt_amsl_m + h, MotionPurpose.DESCEND)
    m2 = _goto(m, ctx, cmd, verify_level=level, retries=0)
    return m2, [_status(f"FL: descending to {h:.0f} m over site {site.rank}",
                        MAV_SEVERITY_INFO), cmd]


def h_request_verify(m: Machine, ctx: Context, ev: Tick) -> Result:
    m2 = replace(m, awaiting=Awaiting.VERIFY, await_t_s=ctx.t_s)
    return m2, [RequestSelection(Purpose.VERIFY, m.site)]


def h_verify_ok(m: Machine, ctx: Context, ev: Verify) -> Result:
    site = m.site
    assert site is not None
    # a refined position is taken while a descent step is still ahead (it flies there); at
    # the last check the vehicle lands where it is, so the site stays where it was flown to
    more = bool(_remaining_heights(ctx, site, m.verify_level + 1))
    if more and ev.refined_lat_deg is not None and ev.refined_lon_deg is not None:
        site = replace(site, lat_deg=ev.refined_lat_deg, lon_deg=ev.refined_lon_deg)
        sites = m.sites[: m.site_index] + (site,) + m.sites[m.site_index + 1:]
        m = replace(m, sites=sites)
    m = replace(m, verify_level=m.verify_level + 1, awaiting=Awaiting.NOTHING)
    return h_descend(m, ctx, ev)


def h_refine(m: Machine, ctx: Context, ev: Verify) -> Result:
    """A re-check on the way passed: move the target to the refined position (closer frames
    geolocate better)."""
    site, tg = m.site, m.target
    if site is None or tg is None or ev.refined_lat_deg is None or ev.refined_lon_deg is None:
        return m, []
    site = replace(site, lat_deg=ev.refined_lat_deg, lon_deg=ev.refined_lon_deg)
    sites = m.sites[: m.site_index] + (site,) + m.sites[m.site_index + 1:]
    cmd = replace(tg, lat_deg=site.lat_deg, lon_deg=site.lon_deg)
    moved = horizontal_m(tg.lat_deg, tg.lon_deg, cmd.lat_deg, cmd.lon_deg)
    if moved < 0.3:
        return replace(m, sites=sites), []
    return replace(m, sites=sites, target=cmd, target_sent_t_s=ctx.t_s), [cmd]


def h_next_site(m: Machine, ctx: Context, ev: Verify) -> Result:
    old = m.site
    avoid = _avoid(m)
    idx = _reachable(m, m.site_index + 1, avoid, ctx.params.reject_radius_m,
                     _last_resort_ok(m, ctx))
    rej = m.rejected + (f"site {old.rank if old else '?'}: {ev.detail}",)
    m2 = replace(m, rejected=rej, rejected_at=avoid)
    # a descent aborted: climb and take the next site (the spec's "abort → climb")
    return _go_site(m2, ctx, m.sites, idx, prefix=f"site {old.rank if old else '?'} unsafe — ",
                    climb=m.state == State.DESCENDING)


def h_reselect(m: Machine, ctx: Context, ev: Verify) -> Result:
    """The site failed its re-check and no alternative is left: climb back to the first re-check
    height (when low) and select again."""
    old = m.site
    v = ctx.vehicle
    acts: list[Action] = [_status(f"FL: site {old.rank if old else '?'} unsafe — reselecting")]
    m2 = replace(m, rejected=m.rejected + (ev.detail,), rejected_at=_avoid(m),
                 awaiting=Awaiting.SELECT, await_t_s=ctx.t_s)
    if v is not None and old is not None:
        top = old.ground_alt_amsl_m + ctx.params.reverify_agl_m[0]
        if v.alt_amsl_m < top - 1.0:
            cmd = Reposition(v.lat_deg, v.lon_deg, top, MotionPurpose.CLIMB)
            m2 = replace(_goto(m2, ctx, cmd), awaiting=Awaiting.SELECT, await_t_s=ctx.t_s)
            acts.append(cmd)
    acts.append(RequestSelection(Purpose.SELECT))
    return m2, acts


def h_landed(m: Machine, ctx: Context, ev: Tick) -> Result:
    v = ctx.vehicle
    site = m.site
    if site is not None and v is not None and m.state in (State.DESCENDING,
                                                          State.REPOSITIONING):
        d = horizontal_m(v.lat_deg, v.lon_deg, site.lat_deg, site.lon_deg)
        text = f"FL: landed {d:.1f} m from site {site.rank}"
    else:
        text = "FL: landed"
    return replace(m, target=None, awaiting=Awaiting.NOTHING), [_status(text, MAV_SEVERITY_NOTICE)]


def h_yield(m: Machine, ctx: Context, ev: ModeChange) -> Result:
    """For good: nothing is sent until an operator asks again (or the next flight)."""
    return replace(m, target=None, awaiting=Awaiting.NOTHING), [
        StopCommanding(f"pilot selected {ev.mode.value}"),
        _status("FL: pilot override — standing down", MAV_SEVERITY_CRITICAL),
        _status("FL: no commands until operator re-trigger", MAV_SEVERITY_WARNING)]


def h_operator_again(m: Machine, ctx: Context, ev: Trigger) -> Result:
    """After a yield, an operator's request is the only thing that hands control back."""
    m2, actions = h_trigger(m, ctx, ev)
    return m2, [ResumeCommanding(f"operator: {ev.event.detail}"), *actions]


def h_pilot_has_control(m: Machine, ctx: Context, ev: Trigger) -> Result:
    te = ev.event
    if te.severity < Severity.CRITICAL or te.cause == Cause.AUTOPILOT_FAILSAFE:
        return m, []
    return m, [_status(f"FL: {CAUSE_WORDS[te.cause]} — pilot has control", MAV_SEVERITY_CRITICAL)]


def h_failsafe_resume(m: Machine, ctx: Context, ev: ModeChange) -> Result:
    assert m.target is not None
    cmd = m.target
    m2 = _goto(m, ctx, cmd, retries=0)
    return m2, [_status(f"FL: autopilot {ev.mode.value} — resuming", MAV_SEVERITY_CRITICAL),
                cmd]


def h_failsafe_yield(m: Machine, ctx: Context, ev: ModeChange) -> Result:
    why = "no position" if g_no_position(m, ctx, ev) else "config"
    return replace(m, target=None, awaiting=Awaiting.NOTHING), [
        StopCommanding(f"autopilot {ev.mode.value}"),
        _status(f"FL: autopilot {ev.mode.value} ({why}) — not interfering")]


def h_needs_position(m: Machine, ctx: Context, ev: CommandDone) -> Result:
    return replace(m, target=None, awaiting=Awaiting.NOTHING), [
        StopCommanding("requires position"),
        _status("FL: no position — autopilot LAND, not interfering", MAV_SEVERITY_CRITICAL)]


def h_cmd_retry(m: Machine, ctx: Context, ev: CommandDone) -> Result:
    assert m.target is not None
    return replace(m, retries=m.retries + 1, target_sent_t_s=ctx.t_s), [
        _status(f"FL: {ev.kind} {ev.result} — retry {m.retries + 1}", MAV_SEVERITY_WARNING),
        m.target]


def h_land_got_through(m: Machine, ctx: Context, ev: CommandDone) -> Result:
    return replace(m, awaiting=Awaiting.NOTHING), [_status(f"FL: no ACK for land ({ev.result}), but landing",
                                             MAV_SEVERITY_INFO)]


def h_cmd_failed_but_moving(m: Machine, ctx: Context, ev: CommandDone) -> Result:
    return replace(m, awaiting=Awaiting.NOTHING), [_status(f"FL: no ACK for {ev.kind}, but moving — go on",
                                             MAV_SEVERITY_INFO)]


def h_cmd_failed(m: Machine, ctx: Context, ev: CommandDone) -> Result:
    if ev.kind == CommandKind.LAND:
        # landing itself refused: nothing better to offer than retrying it at the next tick
        # (h_land_retry) — not at once: an instant refusal (UNSUPPORTED) would loop forever
        return replace(m, awaiting=Awaiting.RETRY), [
            _status(f"FL: land {ev.result}", MAV_SEVERITY_CRITICAL)]
    return h_land_in_place(m, ctx, ev, f"{ev.kind} {ev.result}")


def h_land_retry(m: Machine, ctx: Context, ev: Tick) -> Result:
    """The refused land, sent again (one tick after the refusal)."""
    return replace(m, awaiting=Awaiting.COMMAND, await_t_s=ctx.t_s), [LandHere("retry")]


def h_cmd_ok(m: Machine, ctx: Context, ev: CommandDone) -> Result:
    return (replace(m, awaiting=Awaiting.NOTHING) if m.awaiting is Awaiting.COMMAND else m), []


def h_progress(m: Machine, ctx: Context, ev: Tick) -> Result:
    """Keep the progress watch current (no transition)."""
    d = _dist_to_target(m, ctx)
    v, tg = ctx.vehicle, m.target
    if v is not None and tg is not None:
        d += abs(v.alt_amsl_m - tg.alt_amsl_m)
    if d < m.best_dist_m - 0.5:
        return replace(m, best_dist_m=d, best_dist_t_s=ctx.t_s), []
    return m, []


def h_stalled(m: Machine, ctx: Context, ev: Tick) -> Result:
    assert m.target is not None
    m2 = replace(m, retries=m.retries + 1, best_dist_t_s=ctx.t_s)
    return m2, [_status("FL: no progress — resending", MAV_SEVERITY_WARNING), m.target]


def h_stalled_give_up(m: Machine, ctx: Context, ev: Tick) -> Result:
    return h_land_in_place(m, ctx, ev, "no progress")


def h_reset(m: Machine, ctx: Context, ev: Any) -> Result:
    """The next flight: a new mission, and a pilot latch of the last one lifted."""
    return Machine(state=m.state, since_t_s=ctx.t_s), [ResumeCommanding("disarmed")]


def h_reselect_periodic(m: Machine, ctx: Context, ev: Tick) -> Result:
    return replace(m, awaiting=Awaiting.SELECT, await_t_s=ctx.t_s), [RequestSelection(Purpose.SELECT)]


def h_failsafe_sites(m: Machine, ctx: Context, ev: Sites) -> Result:
    return replace(m, awaiting=Awaiting.NOTHING, await_t_s=ctx.t_s), []


def h_status_only(m: Machine, ctx: Context, ev: Trigger) -> Result:
    te = ev.event
    if te.severity < Severity.CRITICAL or te.cause == Cause.AUTOPILOT_FAILSAFE:
        return m, []
    return m, [_status(f"FL: also {CAUSE_WORDS[te.cause]}", MAV_SEVERITY_WARNING)]
