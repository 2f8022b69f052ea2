"""The forced-landing state machine: a transition TABLE (data) and a pure ``step()``.

``step(machine, ctx, event) -> (machine', actions)``: ``machine`` is the immutable memory
(:class:`Machine`: the :class:`State` plus the mission — trigger, sites, target, retries),
``ctx`` what is observed now (:class:`Context`: time, vehicle, link/camera health, time budget,
parameters), ``event`` what happened. Actions are data (:class:`Reposition`, :class:`LandHere`,
:class:`SendStatus`, ...) that the orchestrator (:mod:`companion.app`) executes; nothing here
does I/O or reads a clock.

``TABLE`` lists ``(state, event type, guard, next state, handler)`` rows; the first row whose
state and event type match and whose guard holds is taken (``ACTIVE`` matches every airborne
phase in which we command). Guards and handlers are pure functions named in the rows.

Flow: MONITORING → TRIGGERED (controllability) → SELECTING → REPOSITIONING → DESCENDING
(re-verify at ``reverify_agl_m``) → LANDED; YIELDED on a pilot mode change; FALLBACK
(climb-and-move search) when no site; LANDING_IN_PLACE when out of options; SECONDARY
(parachute) when not controllable; AUTOPILOT_LANDING when the autopilot's own LAND flies and
we may not or cannot take over (e.g. GPS lost: "requires position").
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from companion.triggers import CAUSE_WORDS, Cause, Severity, TriggerEvent
from flight.geodesy import horizontal_m, offset_latlon
from flight.modes import CommandKind, ModeCause, Word
from flight.telemetry import FlightMode

log = logging.getLogger(__name__)

# (handler, from, to) of every transition a handler chose that its row did not declare
UNDECLARED: list[tuple[str, State, State]] = []


class State(enum.Enum):
    MONITORING = "MONITORING"
    TRIGGERED = "TRIGGERED"
    SELECTING = "SELECTING"
    REPOSITIONING = "REPOSITIONING"
    DESCENDING = "DESCENDING"
    LANDED = "LANDED"
    YIELDED = "YIELDED"
    FALLBACK = "FALLBACK"
    LANDING_IN_PLACE = "LANDING_IN_PLACE"
    SECONDARY = "SECONDARY"
    AUTOPILOT_LANDING = "AUTOPILOT_LANDING"


class Awaiting(Word):
    """What the machine waits for (str-valued: equal to its journal word)."""

    NOTHING = ""
    SELECT = "select"
    VERIFY = "verify"
    COMMAND = "command"


class Purpose(Word):
    """What a frame is asked for: the machine's ``SELECT`` / ``VERIFY``; the supervisor's own
    ``PRESELECT`` (while monitoring), ``RECHECK`` (on the way) and ``WATCH`` (final metres)."""

    SELECT = "select"
    VERIFY = "verify"
    PRESELECT = "preselect"
    RECHECK = "recheck"
    WATCH = "watch"


class MotionPurpose(Word):
    """Why a reposition is flown."""

    SITE = "site"
    DESCEND = "descend"
    CLIMB = "climb"
    SEARCH = "search"


# Phases in which a pilot mode change means "stand down".
ACTIVE = frozenset({State.TRIGGERED, State.SELECTING, State.REPOSITIONING, State.DESCENDING,
                    State.FALLBACK, State.LANDING_IN_PLACE, State.SECONDARY,
                    State.AUTOPILOT_LANDING})
# Phases in which we have sent a motion command that may need re-sending.
COMMANDING = frozenset({State.REPOSITIONING, State.DESCENDING, State.FALLBACK})

MAV_SEVERITY_EMERGENCY, MAV_SEVERITY_CRITICAL, MAV_SEVERITY_WARNING = 0, 2, 4
MAV_SEVERITY_NOTICE, MAV_SEVERITY_INFO = 5, 6


# --------------------------------------------------------------------------------- inputs
@dataclass(frozen=True, slots=True)
class CandidateSite:
    """A geolocated landing site (from a vision selection), best first by ``rank`` (1..N)."""

    rank: int
    lat_deg: float
    lon_deg: float
    ground_alt_amsl_m: float
    class_name: str
    suitability: float
    risk: float
    distance_m: float
    bearing_deg: float
    ellipse_95_m: float = 0.0  # semi-major axis of the 95 % position ellipse
    reachable: bool = True
    relaxed: bool = False
    heading_deg: float = 0.0
    # water/trees-like site: taken only when nothing else is left (no search possible)
    last_resort: bool = False
    confirmations: int = 1  # frames in which this ground site was found free
    score: float = 0.0  # the companion's ranking score (suitability x confirmation x safety)
    free_margin_m: float = 0.0  # obstacle-free ground around the footprint (vision), m


@dataclass(frozen=True, slots=True)
class Vehicle:
    """What the machine needs of the vehicle, in SI units."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    agl_m: float
    groundspeed_mps: float = 0.0
    mode: FlightMode = FlightMode.UNKNOWN
    armed: bool = True
    landed: bool = False
    position_ok: bool = True


@dataclass(frozen=True, slots=True)
class MachineParams:
    """Parameters of the procedure (built from :class:`companion.config.AppConfig`)."""

    reverify_agl_m: tuple[float, ...] = (15.0, 8.0)  # m, descending order
    arrival_radius_m: float = 1.0  # m
    arrival_speed_mps: float = 0.6  # m/s
    arrival_alt_tol_m: float = 1.0  # m
    progress_timeout_s: float = 8.0  # s
    search_step_m: float = 6.0  # m
    search_climb_m: float = 2.0  # m
    search_max_agl_m: float = 25.0  # m
    search_max_tries: int = 6
    command_retries: int = 3
    take_over_failsafe: bool = True
    parachute: bool = False
    min_agl_m: float = 4.0  # m: below this, no vision re-check
    reselect_period_s: float = 2.0  # s: selection retry period while the autopilot lands
    select_timeout_s: float = 3.0  # s: no selection result → retry / fall back
    reject_radius_m: float = 5.0  # m: sites this close to one found unsafe are skipped too

    @staticmethod
    def from_config(cfg: Any) -> MachineParams:
        s, a = cfg.selection, cfg.autopilot
        return MachineParams(
            reverify_agl_m=tuple(sorted(s.reverify_agl_m, reverse=True)),
            arrival_radius_m=s.arrival_radius_m,
            arrival_speed_mps=s.arrival_speed_mps,
            progress_timeout_s=s.progress_timeout_s,
            search_step_m=s.search_step_m,
            search_climb_m=s.search_climb_m,
            search_max_agl_m=s.search_max_agl_m,
            search_max_tries=s.search_max_tries,
            command_retries=a.command_retries,
            take_over_failsafe=a.take_over_failsafe,
            parachute=cfg.vehicle.parachute,
            min_agl_m=s.min_agl_m,
        )


@dataclass(frozen=True, slots=True)
class Context:
    t_s: float
    params: MachineParams
    vehicle: Vehicle | None = None
    link_ok: bool = True
    camera_ok: bool = True
    time_left_s: float = math.inf  # flight time budget left (battery), s


# --------------------------------------------------------------------------------- events
@dataclass(frozen=True, slots=True)
class Trigger:
    event: TriggerEvent


@dataclass(frozen=True, slots=True)
class Controllability:
    ok: bool
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Sites:
    """Result of a selection request (purpose ``select``): geolocated sites, best first."""

    sites: tuple[CandidateSite, ...]
    reason: str = ""  # why empty, if empty


@dataclass(frozen=True, slots=True)
class Verify:
    """Result of a re-check of the target site from a fresh frame."""

    ok: bool
    detail: str = ""
    refined_lat_deg: float | None = None
    refined_lon_deg: float | None = None


@dataclass(frozen=True, slots=True)
class CommandDone:
    """Outcome of a command the orchestrator ran (``ok`` = ACCEPTED / sent)."""

    kind: CommandKind
    ok: bool
    result: str = "ACCEPTED"  # MAV_RESULT name or TIMEOUT / ERROR
    detail: str = ""


@dataclass(frozen=True, slots=True)
class ModeChange:
    """An armed mode change we did not command, attributed (:mod:`flight.modes`)."""

    cause: ModeCause  # FAILSAFE or PILOT
    mode: FlightMode


@dataclass(frozen=True, slots=True)
class Tick:
    pass


Event = Trigger | Controllability | Sites | Verify | CommandDone | ModeChange | Tick


# --------------------------------------------------------------------------------- actions
@dataclass(frozen=True, slots=True)
class SendStatus:
    text: str
    severity: int = MAV_SEVERITY_WARNING


@dataclass(frozen=True, slots=True)
class Reposition:
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    purpose: MotionPurpose = MotionPurpose.SITE


@dataclass(frozen=True, slots=True)
class LandHere:
    reason: str = ""


@dataclass(frozen=True, slots=True)
class DeployParachute:
    reason: str = ""


@dataclass(frozen=True, slots=True)
class CheckControllability:
    pass


@dataclass(frozen=True, slots=True)
class RequestSelection:
    purpose: Purpose = Purpose.SELECT
    site: CandidateSite | None = None


@dataclass(frozen=True, slots=True)
class StopCommanding:
    reason: str = ""


@dataclass(frozen=True, slots=True)
class ResumeCommanding:
    """Lift the pilot latch (an operator asked again, or the next flight)."""

    reason: str = ""


Action = (SendStatus | Reposition | LandHere | DeployParachute | CheckControllability
          | RequestSelection | StopCommanding | ResumeCommanding)


# --------------------------------------------------------------------------------- memory
@dataclass(frozen=True, slots=True)
class Machine:
    state: State = State.MONITORING
    since_t_s: float = 0.0
    trigger: TriggerEvent | None = None
    failsafe_takeover: bool = False  # started from the autopilot's own failsafe
    sites: tuple[CandidateSite, ...] = ()
    site_index: int = -1
    target: Reposition | None = None  # the motion command in force
    target_sent_t_s: float = 0.0
    best_dist_m: float = math.inf  # progress watch
    best_dist_t_s: float = 0.0
    verify_level: int = 0  # index into reverify heights of the next re-check
    awaiting: Awaiting = Awaiting.NOTHING  # what we wait for
    await_t_s: float = 0.0
    retries: int = 0
    search_try: int = 0
    rejected: tuple[str, ...] = ()  # reasons sites were dropped, for the journal
    rejected_at: tuple[tuple[float, float], ...] = ()  # (lat, lon) of sites found unsafe
    first_command_t_s: float | None = None
    note: str = ""

    @property
    def site(self) -> CandidateSite | None:
        if 0 <= self.site_index < len(self.sites):
            return self.sites[self.site_index]
        return None


# --------------------------------------------------------------------------------- helpers
_COMPASS = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")


def compass(bearing_deg: float) -> str:
    return _COMPASS[int(((bearing_deg % 360) + 22.5) // 45) % 8]


def site_words(site: CandidateSite) -> str:
    rel = " (relaxed)" if site.relaxed else ""
    rel += " last resort" if site.last_resort else ""
    return (f"site {site.rank} {site.class_name}{rel} {site.distance_m:.0f} m "
            f"{compass(site.bearing_deg)}")


def _status(text: str, sev: int = MAV_SEVERITY_WARNING) -> SendStatus:
    return SendStatus(text[:50], sev)  # STATUSTEXT holds 50 characters


def _goto(m: Machine, ctx: Context, cmd: Reposition, **kw: Any) -> Machine:
    v = ctx.vehicle
    d = horizontal_m(v.lat_deg, v.lon_deg, cmd.lat_deg, cmd.lon_deg) if v else math.inf
    d += abs(v.alt_amsl_m - cmd.alt_amsl_m) if v else 0.0
    first = m.first_command_t_s if m.first_command_t_s is not None else ctx.t_s
    return replace(m, target=cmd, target_sent_t_s=ctx.t_s, best_dist_m=d, best_dist_t_s=ctx.t_s,
                   awaiting=Awaiting.COMMAND, await_t_s=ctx.t_s, first_command_t_s=first, **kw)


def _dist_to_target(m: Machine, ctx: Context) -> float:
    v, tg = ctx.vehicle, m.target
    if v is None or tg is None:
        return math.inf
    return horizontal_m(v.lat_deg, v.lon_deg, tg.lat_deg, tg.lon_deg)


def _remaining_heights(ctx: Context, site: CandidateSite, level: int) -> list[float]:
    """Re-check heights (AGL) still ahead, starting at ``level``."""
    v = ctx.vehicle
    agl = v.alt_amsl_m - site.ground_alt_amsl_m if v else math.inf
    hs = ctx.params.reverify_agl_m[level:]
    return [h for h in hs if h < agl + ctx.params.arrival_alt_tol_m + 0.1]


def _reachable(m: Machine, start: int = 0, avoid: tuple[tuple[float, float], ...] = (),
               radius_m: float = 0.0, last_resort_ok: bool = True) -> int:
    """Index of the next reachable site from ``start`` not within ``radius_m`` of ``avoid``:
    an ordinary site first; a last-resort one (water, trees) only if ``last_resort_ok``."""
    fallback = -1
    for i in range(start, len(m.sites)):
        s = m.sites[i]
        if not s.reachable:
            continue
        if any(horizontal_m(a[0], a[1], s.lat_deg, s.lon_deg) < radius_m for a in avoid):
            continue
        if s.last_resort:
            if last_resort_ok and fallback < 0:
                fallback = i
            continue
        return i
    return fallback


def _last_resort_ok(m: Machine, ctx: Context) -> bool:
    """A last-resort site (water, trees) is taken only when nothing else is left: no search
    possible (thrust loss: seconds to the ground; the autopilot's own LAND is under way;
    search tries used up; out of time)."""
    p = ctx.params
    return (m.failsafe_takeover or m.search_try >= p.search_max_tries or ctx.time_left_s <= 0
            or (m.trigger is not None and m.trigger.cause == Cause.THRUST_LOSS))


def _avoid(m: Machine) -> tuple[tuple[float, float], ...]:
    cur = m.site
    return m.rejected_at + (((cur.lat_deg, cur.lon_deg),) if cur is not None else ())


# --------------------------------------------------------------------------------- guards
Guard = Callable[[Machine, Context, Any], bool]


def g_forced_landing(m: Machine, ctx: Context, ev: Trigger) -> bool:
    return ev.event.severity >= Severity.CRITICAL and ev.event.cause != Cause.AUTOPILOT_FAILSAFE


def g_failsafe_takeover(m: Machine, ctx: Context, ev: Trigger) -> bool:
    return (ev.event.cause == Cause.AUTOPILOT_FAILSAFE and ev.event.severity >= Severity.CRITICAL
            and ctx.params.take_over_failsafe)


def g_failsafe_observe(m: Machine, ctx: Context, ev: Trigger) -> bool:
    return ev.event.cause == Cause.AUTOPILOT_FAILSAFE and ev.event.severity >= Severity.CRITICAL


def g_not_controllable(m: Machine, ctx: Context, ev: Controllability) -> bool:
    return not ev.ok


def g_no_position(m: Machine, ctx: Context, ev: Any) -> bool:
    return ctx.vehicle is None or not ctx.vehicle.position_ok


def g_no_position_autopilot_lands(m: Machine, ctx: Context, ev: Any) -> bool:
    return g_no_position(m, ctx, ev) and ctx.vehicle is not None and ctx.vehicle.mode in (
        FlightMode.LAND, FlightMode.RTL)


def g_has_reachable(m: Machine, ctx: Context, ev: Sites) -> bool:
    ok_last = _last_resort_ok(m, ctx)
    return any(s.reachable and (ok_last or not s.last_resort) for s in ev.sites) and \
        not g_no_position(m, ctx, ev)


def g_failsafe_no_site(m: Machine, ctx: Context, ev: Sites) -> bool:
    return m.failsafe_takeover


def g_no_time_to_search(m: Machine, ctx: Context, ev: Sites) -> bool:
    """After a thrust loss the vehicle is on the ground in seconds: no search."""
    return m.trigger is not None and m.trigger.cause == Cause.THRUST_LOSS


def g_camera_dead(m: Machine, ctx: Context, ev: Tick) -> bool:
    return not ctx.camera_ok


def g_select_timeout(m: Machine, ctx: Context, ev: Tick) -> bool:
    return m.awaiting is Awaiting.SELECT and ctx.t_s - m.await_t_s > ctx.params.select_timeout_s


def g_landed(m: Machine, ctx: Context, ev: Tick) -> bool:
    v = ctx.vehicle
    return v is not None and (v.landed or not v.armed)


def g_out_of_time(m: Machine, ctx: Context, ev: Tick) -> bool:
    return ctx.time_left_s <= 0.0


def g_arrived(m: Machine, ctx: Context, ev: Tick) -> bool:
    v, tg, p = ctx.vehicle, m.target, ctx.params
    if v is None or tg is None or not ctx.link_ok:
        return False
    return (_dist_to_target(m, ctx) <= p.arrival_radius_m
            and v.groundspeed_mps <= p.arrival_speed_mps
            and abs(v.alt_amsl_m - tg.alt_amsl_m) <= p.arrival_alt_tol_m)


def g_stalled(m: Machine, ctx: Context, ev: Tick) -> bool:
    return (m.target is not None and ctx.link_ok
            and ctx.t_s - m.best_dist_t_s > ctx.params.progress_timeout_s)


def g_stalled_give_up(m: Machine, ctx: Context, ev: Tick) -> bool:
    return g_stalled(m, ctx, ev) and m.retries >= ctx.params.command_retries


def g_unsafe_next(m: Machine, ctx: Context, ev: Verify) -> bool:
    return not ev.ok and _reachable(m, m.site_index + 1, _avoid(m), ctx.params.reject_radius_m,
                                    _last_resort_ok(m, ctx)) >= 0


def g_unsafe(m: Machine, ctx: Context, ev: Verify) -> bool:
    return not ev.ok


def g_verify_ok(m: Machine, ctx: Context, ev: Verify) -> bool:
    return ev.ok


def g_pilot(m: Machine, ctx: Context, ev: ModeChange) -> bool:
    return ev.cause is ModeCause.PILOT


def g_operator(m: Machine, ctx: Context, ev: Trigger) -> bool:
    """An operator asks for a forced landing (MAV_CMD_USER_1, ``forcedland trigger``)."""
    return ev.event.cause == Cause.OPERATOR and ev.event.severity >= Severity.CRITICAL


def g_failsafe_resume(m: Machine, ctx: Context, ev: ModeChange) -> bool:
    return (ev.cause is ModeCause.FAILSAFE and ctx.params.take_over_failsafe and m.target is not None
            and not g_no_position(m, ctx, ev))


def g_failsafe_mode(m: Machine, ctx: Context, ev: ModeChange) -> bool:
    return ev.cause is ModeCause.FAILSAFE


def g_needs_position(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    """The autopilot refused because it has no position (ArduPilot: "Mode change to GUIDED
    failed: requires position"), or we know we have none."""
    refused = ev.result not in ("ACCEPTED", "TIMEOUT", "CANCELLED")
    return not ev.ok and refused and ("requires position" in ev.detail.lower()
                                      or g_no_position(m, ctx, ev))


def g_land_got_through(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    """No ACK for the land command, yet the autopilot is in LAND: it got through."""
    return (not ev.ok and ev.kind == CommandKind.LAND and ctx.vehicle is not None
            and ctx.vehicle.mode == FlightMode.LAND)


def g_cmd_retry(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    return not ev.ok and m.retries < ctx.params.command_retries and m.target is not None


def g_cmd_failed_but_moving(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    """No ACK (lost), yet the vehicle is closing on the target: the command got through."""
    return (not ev.ok and ev.result == "TIMEOUT"
            and _dist_to_target(m, ctx) < m.best_dist_m - 1.0)


def g_cmd_failed(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    return not ev.ok


def g_cmd_ok(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    return ev.ok


def g_search_arrived(m: Machine, ctx: Context, ev: Tick) -> bool:
    return m.awaiting is not Awaiting.SELECT and g_arrived(m, ctx, ev)


def g_verify_due(m: Machine, ctx: Context, ev: Tick) -> bool:
    return m.awaiting is not Awaiting.VERIFY and g_arrived(m, ctx, ev)


def g_reselect_due(m: Machine, ctx: Context, ev: Tick) -> bool:
    return (ctx.params.take_over_failsafe and not g_no_position(m, ctx, ev) and ctx.camera_ok
            and m.awaiting is not Awaiting.SELECT and ctx.vehicle is not None
            and ctx.vehicle.agl_m > ctx.params.min_agl_m + 2.0
            and ctx.t_s - m.await_t_s > ctx.params.reselect_period_s)


def g_airborne_again(m: Machine, ctx: Context, ev: Tick) -> bool:
    v = ctx.vehicle
    return v is not None and v.armed and not v.landed and v.agl_m > 2.0


def g_disarmed(m: Machine, ctx: Context, ev: Tick) -> bool:
    v = ctx.vehicle
    return v is not None and not v.armed


def g_always(m: Machine, ctx: Context, ev: Any) -> bool:
    return True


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


def _search_point(m: Machine, ctx: Context) -> Reposition:
    """Next point of the climb-and-move search: a neighbour ≤ search_step_m away, +climb."""
    v = ctx.vehicle
    assert v is not None
    p = ctx.params
    k = m.search_try
    ang = math.radians((k * 135.0) % 360.0)  # N, SE, W, NE, S, NW, E, SW ...: no revisits
    n, e = p.search_step_m * math.cos(ang), p.search_step_m * math.sin(ang)
    lat, lon = offset_latlon(v.lat_deg, v.lon_deg, n, e)
    ground = v.alt_amsl_m - v.agl_m
    alt = min(v.alt_amsl_m + p.search_climb_m, ground + p.search_max_agl_m)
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
        # landing itself refused: nothing better to offer than retrying it next tick
        return m, [_status(f"FL: land {ev.result}", MAV_SEVERITY_CRITICAL), LandHere("retry")]
    return h_land_in_place(m, ctx, ev, f"{ev.kind} {ev.result}")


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


# --------------------------------------------------------------------------------- the table
@dataclass(frozen=True, slots=True)
class Row:
    """``state`` (or any of a set) × ``event`` type: when ``guard`` holds, ``handler`` runs and
    the machine goes to ``next`` (None: stays) — or to one of ``may_become``, the states the
    handler itself may choose (declared here, so the printed table is what runs)."""

    state: State | frozenset[State]
    event: type
    guard: Guard
    next: State | None
    handler: Handler
    may_become: frozenset[State] = frozenset()


S = State
_LANDINGS = frozenset({S.LANDING_IN_PLACE, S.SECONDARY, S.AUTOPILOT_LANDING})

TABLE: tuple[Row, ...] = (
    # pilot first: in every active phase a pilot mode change means stand down, at once
    Row(ACTIVE, ModeChange, g_pilot, S.YIELDED, h_yield),
    # touchdown
    Row(ACTIVE, Tick, g_landed, S.LANDED, h_landed),
    # --- monitoring
    Row(S.MONITORING, Trigger, g_forced_landing, S.TRIGGERED, h_trigger),
    Row(S.MONITORING, Trigger, g_failsafe_takeover, S.TRIGGERED, h_trigger),
    Row(S.MONITORING, Trigger, g_failsafe_observe, S.AUTOPILOT_LANDING, h_observe_failsafe),
    Row(S.MONITORING, Trigger, g_always, None, h_warning),
    # --- triggered: controllability decides
    Row(S.TRIGGERED, Controllability, g_not_controllable, S.SECONDARY, h_secondary),
    Row(S.TRIGGERED, Controllability, g_no_position_autopilot_lands, S.AUTOPILOT_LANDING,
        h_no_position),
    Row(S.TRIGGERED, Controllability, g_no_position, S.LANDING_IN_PLACE, h_no_position_land),
    Row(S.TRIGGERED, Controllability, g_always, S.SELECTING, h_select),
    # --- selecting
    Row(S.SELECTING, Sites, g_has_reachable, S.REPOSITIONING, h_go_site),
    Row(S.SELECTING, Sites, g_camera_dead, S.LANDING_IN_PLACE, h_camera_dead),
    Row(S.SELECTING, Sites, g_no_position_autopilot_lands, S.AUTOPILOT_LANDING, h_no_position),
    Row(S.SELECTING, Sites, g_failsafe_no_site, S.AUTOPILOT_LANDING, h_failsafe_no_site),
    Row(S.SELECTING, Sites, g_no_time_to_search, S.LANDING_IN_PLACE, h_land_in_place),
    Row(S.SELECTING, Sites, g_always, S.FALLBACK, h_search, frozenset({S.LANDING_IN_PLACE})),
    Row(S.SELECTING, Tick, g_camera_dead, S.LANDING_IN_PLACE, h_camera_dead),
    Row(S.SELECTING, Tick, g_select_timeout, S.FALLBACK, h_select_timeout,
        frozenset({S.LANDING_IN_PLACE})),
    # --- repositioning to a site
    Row(S.REPOSITIONING, Verify, g_unsafe_next, None, h_next_site),
    Row(S.REPOSITIONING, Verify, g_unsafe, S.SELECTING, h_reselect),
    Row(S.REPOSITIONING, Verify, g_verify_ok, None, h_refine),
    Row(S.REPOSITIONING, Tick, g_out_of_time, S.LANDING_IN_PLACE, h_out_of_time),
    Row(S.REPOSITIONING, Tick, g_arrived, S.DESCENDING, h_descend),
    Row(S.REPOSITIONING, Tick, g_stalled_give_up, S.LANDING_IN_PLACE, h_stalled_give_up),
    Row(S.REPOSITIONING, Tick, g_stalled, None, h_stalled),
    # --- descending with re-checks
    Row(S.DESCENDING, Verify, g_verify_ok, None, h_verify_ok),
    Row(S.DESCENDING, Verify, g_unsafe_next, S.REPOSITIONING, h_next_site),
    Row(S.DESCENDING, Verify, g_unsafe, S.SELECTING, h_reselect),
    Row(S.DESCENDING, Tick, g_verify_due, None, h_request_verify),
    Row(S.DESCENDING, Tick, g_stalled_give_up, S.LANDING_IN_PLACE, h_stalled_give_up),
    Row(S.DESCENDING, Tick, g_stalled, None, h_stalled),
    # --- fallback search
    Row(S.FALLBACK, Tick, g_out_of_time, S.LANDING_IN_PLACE, h_out_of_time),
    Row(S.FALLBACK, Tick, g_camera_dead, S.LANDING_IN_PLACE, h_camera_dead),
    Row(S.FALLBACK, Tick, g_search_arrived, S.SELECTING, h_select),
    Row(S.FALLBACK, Tick, g_stalled_give_up, S.LANDING_IN_PLACE, h_stalled_give_up),
    Row(S.FALLBACK, Tick, g_stalled, None, h_stalled),
    # --- the autopilot's own failsafe while we command: resume (take over) or stand aside
    Row(COMMANDING, ModeChange, g_failsafe_resume, None, h_failsafe_resume),
    Row(COMMANDING | {S.SELECTING}, ModeChange, g_failsafe_mode, S.AUTOPILOT_LANDING,
        h_failsafe_yield),
    # --- the first command got no response: not controllable after all
    Row(COMMANDING, Controllability, g_not_controllable, S.SECONDARY, h_secondary),
    # --- command outcomes
    Row(ACTIVE, CommandDone, g_cmd_ok, None, h_cmd_ok),
    Row(ACTIVE, CommandDone, g_needs_position, S.AUTOPILOT_LANDING, h_needs_position),
    Row(ACTIVE, CommandDone, g_land_got_through, None, h_land_got_through),
    Row(COMMANDING, CommandDone, g_cmd_failed_but_moving, None, h_cmd_failed_but_moving),
    Row(COMMANDING, CommandDone, g_cmd_retry, None, h_cmd_retry),
    Row(COMMANDING, CommandDone, g_cmd_failed, S.LANDING_IN_PLACE, h_cmd_failed),
    Row(_LANDINGS, CommandDone, g_cmd_failed, None, h_cmd_failed, frozenset({S.LANDING_IN_PLACE})),
    # --- while the autopilot lands by itself: take over once a safe site is known
    Row(S.AUTOPILOT_LANDING, Sites, g_has_reachable, S.REPOSITIONING, h_go_site),
    Row(S.AUTOPILOT_LANDING, Sites, g_always, None, h_failsafe_sites),
    Row(S.AUTOPILOT_LANDING, Tick, g_reselect_due, None, h_reselect_periodic),
    # --- further triggers during a forced landing: tell, keep going
    Row(ACTIVE, Trigger, g_always, None, h_status_only),
    # --- back to monitoring for the next flight
    Row(S.LANDED, Tick, g_airborne_again, S.MONITORING, h_reset),
    Row(S.YIELDED, Tick, g_disarmed, S.MONITORING, h_reset),
    # --- after a pilot took over: only an operator hands control back
    Row(S.YIELDED, Trigger, g_operator, S.TRIGGERED, h_operator_again),
    Row(S.YIELDED, Trigger, g_always, None, h_pilot_has_control),
    Row(S.AUTOPILOT_LANDING, Tick, g_disarmed, S.LANDED, h_landed),
    # --- progress bookkeeping (no transition)
    Row(COMMANDING, Tick, g_always, None, h_progress),
)


def _ignore(states: State | frozenset[State], events: tuple[type, ...], why: str
            ) -> dict[tuple[State, type], str]:
    sts = states if isinstance(states, frozenset) else frozenset({states})
    return {(st, ev): why for st in sts for ev in events}


# (state, event type) pairs no row handles, on purpose, and why: with TABLE they cover every
# pair (tests/test_statemachine.py checks it)
IGNORED: dict[tuple[State, type], str] = {
    **_ignore(S.MONITORING, (Controllability, Sites, Verify, CommandDone),
              "nothing asked for: a late answer of the last forced landing"),
    **_ignore(S.MONITORING, (ModeChange,), "not ours to judge before a trigger"),
    **_ignore(S.MONITORING, (Tick,), "the trigger monitor runs on the tick, outside the table"),
    **_ignore(S.LANDED, (Trigger, Controllability, Sites, Verify, CommandDone, ModeChange),
              "on the ground: nothing to do until airborne again"),
    **_ignore(S.YIELDED, (Controllability, Sites, Verify, CommandDone, ModeChange),
              "the pilot flies: late answers and mode changes are not acted on"),
    **_ignore(S.TRIGGERED, (Sites, Verify), "no selection asked yet: a monitoring leftover"),
    **_ignore(frozenset({S.SELECTING, S.LANDING_IN_PLACE, S.SECONDARY, S.AUTOPILOT_LANDING}),
              (Controllability,), "controllability is decided once, at the trigger"),
    **_ignore(frozenset({S.SELECTING, S.FALLBACK, S.LANDING_IN_PLACE, S.SECONDARY,
                         S.AUTOPILOT_LANDING}), (Verify,),
              "no site under re-check: a late answer"),
    **_ignore(frozenset({S.REPOSITIONING, S.DESCENDING, S.FALLBACK, S.LANDING_IN_PLACE,
                         S.SECONDARY}), (Sites,),
              "a site is already chosen (or none is wanted): a late selection"),
}


def _matches(row: Row, state: State, ev: object) -> bool:
    st = row.state
    ok = state in st if isinstance(st, frozenset) else state == st
    return ok and isinstance(ev, row.event)


def step(machine: Machine, ctx: Context, event: Event) -> tuple[Machine, list[Action]]:
    """One transition: the first matching TABLE row whose guard holds. Pure."""
    for row in TABLE:
        if not _matches(row, machine.state, event):
            continue
        if not row.guard(machine, ctx, event):
            continue
        m2, actions = row.handler(machine, ctx, event)
        if m2.state == machine.state:
            if row.next is not None:
                m2 = replace(m2, state=row.next)
        elif m2.state != row.next and m2.state not in row.may_become:
            # a handler chose a state its row does not declare: taken (never stall mid-flight),
            # but it is a defect of the table — logged, and the table tests fail on it
            UNDECLARED.append((row.handler.__name__, machine.state, m2.state))
            log.error("TABLE: %s went %s -> %s, not declared in its row",
                      row.handler.__name__, machine.state.value, m2.state.value)
        if m2.state != machine.state:
            m2 = replace(m2, since_t_s=ctx.t_s)
        return m2, list(actions)
    return machine, []


def describe_table() -> list[dict[str, str]]:
    """The table as plain rows (for the docs / the journal header)."""
    out = []
    for r in TABLE:
        st = (",".join(sorted(s.value for s in r.state)) if isinstance(r.state, frozenset)
              else r.state.value)
        nxt = r.next.value if r.next else "(stay)"
        if r.may_become:
            nxt += " or " + "/".join(sorted(x.value for x in r.may_become)) + " (handler)"
        out.append({"state": st, "event": r.event.__name__,
                    "guard": r.guard.__name__.removeprefix("g_"), "next": nxt,
                    "handler": r.handler.__name__.removeprefix("h_")})
    return out


def action_to_dict(a: object) -> dict[str, Any]:
    d: dict[str, Any] = {"action": type(a).__name__}
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        v = getattr(a, f.name)
        is_inst = dataclasses.is_dataclass(v) and not isinstance(v, type)
        d[f.name] = dataclasses.asdict(v) if is_inst else v  # type: ignore[arg-type]
    return d


_ = field  # re-exported for handlers that build dataclasses
