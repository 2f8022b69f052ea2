"""The fixed-wing engine-out glide in the decision table (issue 17): memory, guards, handlers
and rows. Pure: the supervisor (:mod:`companion.glide_supervisor`) plans, uploads and watches;
this decides.

Flow: MONITORING —ENGINE_OUT→ GLIDE_SETUP (glide switch + a site selection) —Sites→ PLANNING
(plan from the energy state) —GlidePlanned→ UPLOADING (mission, read back, AUTO)
—GlideUploaded→ LOITERING (high key: burn the excess) —GlideProgress "exit"→ APPROACH
—"final"→ FINAL → LANDED. Every ``glide_replan_s`` in LOITERING/APPROACH the plan is re-made
from the actual energy state: the strip in force is kept while its margin (the height left
over at the aim point flying it from here) is ≥ 0; else the next reachable strip; else the
least-risk point straight ahead. A pilot's mode change yields (the table's first row)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from companion.decision.model import (
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_EMERGENCY,
    MAV_SEVERITY_WARNING,
    Action,
    Awaiting,
    CandidateSite,
    Context,
    FlyGlide,
    GlidePlanned,
    GlideProgress,
    GlideSetup,
    GlideUploaded,
    LeaveLoiter,
    Machine,
    ModeChange,
    PlanGlide,
    Purpose,
    RequestSelection,
    Sites,
    State,
    StopCommanding,
    Tick,
    Trigger,
    _status,
)
from companion.triggers import Cause, Severity
from flight.modes import ModeCause

Result = tuple[Machine, list[Action]]


def site_id(s: CandidateSite) -> str:
    """A strip's id across selections: its position (the rank changes)."""
    return f"{s.lat_deg:.6f},{s.lon_deg:.6f}"


@dataclass(frozen=True, slots=True)
class GlideMemory:
    """plan: the ApproachPlan in force (None: straight ahead); site_id its strip; plan_t_s
    when it was last (re-)planned; uploads: attempts of the plan in force; dropped: strips
    given up (out of reach, unsafe)."""

    plan: Any = None
    site_id: str = ""
    straight: bool = False
    straight_ne_m: tuple[float, float] = (0.0, 0.0)
    plan_t_s: float = 0.0
    uploads: int = 0
    dropped: tuple[str, ...] = ()
    replans: int = 0
    selects: int = 0  # selections asked again after an empty answer (GLIDE_SETUP)


def _mem(m: Machine) -> GlideMemory:
    return m.glide if isinstance(m.glide, GlideMemory) else GlideMemory()


# --------------------------------------------------------------------------------- guards
def g_engine_out(m: Machine, ctx: Context, ev: Trigger) -> bool:
    return ev.event.cause == Cause.ENGINE_OUT and ev.event.severity >= Severity.CRITICAL


def g_glide_select_timeout(m: Machine, ctx: Context, ev: Tick) -> bool:
    return m.awaiting is Awaiting.SELECT and ctx.t_s - m.await_t_s > ctx.params.select_timeout_s


GLIDE_SELECT_TRIES = 3


def g_glide_sites_empty_retry(m: Machine, ctx: Context, ev: Sites) -> bool:
    """No strip in the answer (e.g. the frame unusable: banked, off the map) and tries left
    (the select timeout still bounds them): ask again before planning straight ahead."""
    return not ev.sites and _mem(m).selects < GLIDE_SELECT_TRIES


def g_plan_found(m: Machine, ctx: Context, ev: GlidePlanned) -> bool:
    return ev.plan is not None


def g_uploaded_loiter(m: Machine, ctx: Context, ev: GlideUploaded) -> bool:
    pl = _mem(m).plan
    return ev.ok and pl is not None and not pl.direct


def g_uploaded(m: Machine, ctx: Context, ev: GlideUploaded) -> bool:
    return ev.ok


def g_upload_retry(m: Machine, ctx: Context, ev: GlideUploaded) -> bool:
    return not ev.ok and _mem(m).uploads <= ctx.params.glide_upload_retries


def g_exit_due(m: Machine, ctx: Context, ev: GlideProgress) -> bool:
    return ev.phase == "exit"


def g_on_final(m: Machine, ctx: Context, ev: GlideProgress) -> bool:
    return ev.phase == "final"


def g_replan_due(m: Machine, ctx: Context, ev: Tick) -> bool:
    return (m.awaiting is not Awaiting.COMMAND and ctx.vehicle is not None
            and ctx.vehicle.position_ok
            and ctx.t_s - _mem(m).plan_t_s >= ctx.params.glide_replan_s)


def g_keep(m: Machine, ctx: Context, ev: GlidePlanned) -> bool:
    """The plan in force still makes it (margin ≥ −``glide_keep_margin_m``, the approach
    reserve) and does not land long (margin ≤ ``glide_long_margin_m``, or no fresh plan to
    its strip fits better), or straight ahead and still nothing."""
    g = _mem(m)
    if g.straight:
        return ev.plan is None
    k = ev.keep_margin_m
    if k is None or k < -ctx.params.glide_keep_margin_m:
        return False
    # long by more than glide_long_margin_m: a fresh plan to the same strip that fits better
    # (its own residual smaller) replaces it
    fresh = ev.plan
    return not (k > ctx.params.glide_long_margin_m and fresh is not None
                and ev.site_id == g.site_id and abs(fresh.excess_m) < k - 3.0)


def g_press_on(m: Machine, ctx: Context, ev: GlidePlanned) -> bool:
    """On the approach (out of the loiter, toward the final), short and nothing else in
    reach: the strip ahead is the straight-ahead spot — its approach was seen on the way in,
    a fresh straight-ahead point lies at the footprint's edge in an unknown direction."""
    return ev.plan is None and not _mem(m).straight and bool(_mem(m).site_id)


def g_glide_touchdown(m: Machine, ctx: Context, ev: Tick) -> bool:
    """On the ground in any glide phase (touchdown on or off the mission's NAV_LAND)."""
    v = ctx.vehicle
    return (v is not None and v.position_ok and v.agl_m <= ctx.params.glide_touchdown_agl_m
            and v.groundspeed_mps <= ctx.params.glide_touchdown_mps)


def g_glide_failsafe(m: Machine, ctx: Context, ev: ModeChange) -> bool:
    return ev.cause is ModeCause.FAILSAFE and ctx.params.take_over_failsafe


def g_glide_failsafe_observe(m: Machine, ctx: Context, ev: ModeChange) -> bool:
    return ev.cause is ModeCause.FAILSAFE


# --------------------------------------------------------------------------------- handlers
def h_glide_start(m: Machine, ctx: Context, ev: Trigger) -> Result:
    te = ev.event
    m2 = Machine(state=m.state, since_t_s=m.since_t_s, trigger=te, awaiting=Awaiting.SELECT,
                 await_t_s=ctx.t_s, first_command_t_s=ctx.t_s, glide=GlideMemory())
    return m2, [_status("FL: engine out — gliding to a strip", MAV_SEVERITY_EMERGENCY),
                GlideSetup(te.detail), RequestSelection(Purpose.SELECT)]


def h_glide_sites(m: Machine, ctx: Context, ev: Sites) -> Result:
    sites = tuple(s for s in ev.sites if not s.last_resort) or ev.sites
    m2 = replace(m, sites=sites, awaiting=Awaiting.NOTHING, await_t_s=ctx.t_s)
    return m2, [PlanGlide(sites, _mem(m).dropped)]


def h_glide_reselect(m: Machine, ctx: Context, ev: Sites) -> Result:
    g = _mem(m)
    return replace(m, glide=replace(g, selects=g.selects + 1)), [RequestSelection(Purpose.SELECT)]


def h_glide_no_sites(m: Machine, ctx: Context, ev: Tick) -> Result:
    m2 = replace(m, sites=(), awaiting=Awaiting.NOTHING, await_t_s=ctx.t_s)
    return m2, [_status("FL: no strip seen — planning straight ahead", MAV_SEVERITY_WARNING),
                PlanGlide((), _mem(m).dropped)]


def _fly(m: Machine, ctx: Context, ev: GlidePlanned, text: str) -> Result:
    g = _mem(m)
    new = replace(g, plan=ev.plan, site_id=ev.site_id, straight=ev.plan is None,
                  straight_ne_m=ev.straight_ne_m, plan_t_s=ctx.t_s, uploads=1,
                  replans=g.replans + 1)
    idx = next((i for i, s in enumerate(m.sites) if site_id(s) == ev.site_id), -1)
    m2 = replace(m, glide=new, site_index=idx, awaiting=Awaiting.COMMAND, await_t_s=ctx.t_s)
    return m2, [_status(text, MAV_SEVERITY_CRITICAL), FlyGlide(ev.plan, ev.straight_ne_m)]


def h_glide_fly(m: Machine, ctx: Context, ev: GlidePlanned) -> Result:
    pl = ev.plan
    how = "straight in" if pl.direct else f"{pl.laps} laps"
    rank = next((s.rank for s in m.sites if site_id(s) == ev.site_id), 0)
    return _fly(m, ctx, ev, f"FL: strip {rank} hdg {pl.landing.heading_deg:.0f} {how}, "
                f"margin {pl.margin_m:.0f} m")


def h_glide_straight(m: Machine, ctx: Context, ev: GlidePlanned) -> Result:
    return _fly(m, ctx, ev, "FL: no strip in reach — straight ahead")


def h_glide_flying(m: Machine, ctx: Context, ev: GlideUploaded) -> Result:
    return replace(m, awaiting=Awaiting.NOTHING, await_t_s=ctx.t_s), []


def h_glide_retry(m: Machine, ctx: Context, ev: GlideUploaded) -> Result:
    g = _mem(m)
    m2 = replace(m, glide=replace(g, uploads=g.uploads + 1), await_t_s=ctx.t_s)
    return m2, [_status(f"FL: mission {ev.detail} — retry {g.uploads}"[:50],
                        MAV_SEVERITY_WARNING), FlyGlide(g.plan, g.straight_ne_m)]


def h_glide_upload_failed(m: Machine, ctx: Context, ev: GlideUploaded) -> Result:
    """The mission did not get through: the glide switch is on, the autopilot flies what it
    had; re-planning goes on (a later upload may work)."""
    g = _mem(m)
    m2 = replace(m, awaiting=Awaiting.NOTHING, glide=replace(g, plan_t_s=ctx.t_s))
    return m2, [_status(f"FL: mission failed ({ev.detail})"[:50], MAV_SEVERITY_CRITICAL)]


def h_leave_loiter(m: Machine, ctx: Context, ev: GlideProgress) -> Result:
    return m, [_status(f"FL: leaving the loiter ({ev.excess_m:+.0f} m)", MAV_SEVERITY_WARNING),
               LeaveLoiter(ev.excess_m)]


def h_on_final(m: Machine, ctx: Context, ev: GlideProgress) -> Result:
    return m, [_status("FL: on final", MAV_SEVERITY_WARNING)]


def h_replan(m: Machine, ctx: Context, ev: Tick) -> Result:
    g = _mem(m)
    return replace(m, glide=replace(g, plan_t_s=ctx.t_s)), [
        PlanGlide(m.sites, g.dropped, g.plan)]


def h_keep(m: Machine, ctx: Context, ev: GlidePlanned) -> Result:
    return m, []


def h_drop_site(m: Machine, ctx: Context, ev: GlidePlanned) -> Result:
    """The plan in force no longer makes it (margin < 0): a new plan to the same strip if
    one is feasible from here, else the next reachable strip (the old one dropped)."""
    g = _mem(m)
    why = f"margin {ev.keep_margin_m:.0f} m" if ev.keep_margin_m is not None else "no plan"
    if ev.site_id != g.site_id and g.site_id and not g.straight:
        m = replace(m, glide=replace(g, dropped=g.dropped + (g.site_id,)))
        text = f"FL: strip out of reach ({why}) — next"
    else:
        text = f"FL: re-planned ({why})"
    m2, acts = h_glide_fly(m, ctx, ev)
    return m2, [_status(text, MAV_SEVERITY_CRITICAL), *acts]


def h_press_on(m: Machine, ctx: Context, ev: GlidePlanned) -> Result:
    why = f"{ev.keep_margin_m:.0f} m" if ev.keep_margin_m is not None else "no plan"
    return m, [_status(f"FL: short ({why}), no other strip — pressing on",
                       MAV_SEVERITY_WARNING)]


def h_drop_straight(m: Machine, ctx: Context, ev: GlidePlanned) -> Result:
    g = _mem(m)
    m = replace(m, glide=replace(g, dropped=g.dropped + ((g.site_id,) if g.site_id else ())))
    return h_glide_straight(m, ctx, ev)


def h_glide_touchdown(m: Machine, ctx: Context, ev: Tick) -> Result:
    g = _mem(m)
    where = "on final" if m.state == State.FINAL else f"in {m.state.value.lower()}"
    text = f"FL: touchdown {where}" + ("" if g.site_id or g.straight else " (no plan)")
    return replace(m, awaiting=Awaiting.NOTHING), [_status(text, MAV_SEVERITY_WARNING)]


def h_glide_resume(m: Machine, ctx: Context, ev: ModeChange) -> Result:
    """The autopilot's own failsafe mode during the glide: the engine is dead, its RTL cannot
    fly home — the approach is sent again."""
    g = _mem(m)
    m2 = replace(m, glide=replace(g, uploads=1), awaiting=Awaiting.COMMAND, await_t_s=ctx.t_s)
    return m2, [_status(f"FL: autopilot {ev.mode.value} — resuming glide", MAV_SEVERITY_CRITICAL),
                FlyGlide(g.plan, g.straight_ne_m)]


def h_glide_observe_failsafe(m: Machine, ctx: Context, ev: ModeChange) -> Result:
    return replace(m, awaiting=Awaiting.NOTHING), [
        StopCommanding(f"autopilot {ev.mode.value}"),
        _status(f"FL: autopilot {ev.mode.value} (config) — not interfering")]
