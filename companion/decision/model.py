"""The decision core's data: states, what it is told (events, the vehicle, parameters), what it
asks for (actions), its memory (:class:`Machine`) and the small pure helpers the guards and
handlers share. No I/O, no clock."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import Any

from companion.triggers import Cause, TriggerEvent
from flight.geodesy import horizontal_m
from flight.modes import CommandKind, ModeCause, Word
from flight.telemetry import FlightMode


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
    # fixed-wing engine out (companion.decision.glide): the glide switch and a selection,
    # the approach planned from the energy state, uploaded as a mission, flown in AUTO
    GLIDE_SETUP = "GLIDE_SETUP"
    PLANNING = "PLANNING"
    UPLOADING = "UPLOADING"
    LOITERING = "LOITERING"
    APPROACH = "APPROACH"
    FINAL = "FINAL"


class Awaiting(Word):
    """What the machine waits for (str-valued: equal to its journal word)."""

    NOTHING = ""
    SELECT = "select"
    VERIFY = "verify"
    COMMAND = "command"
    RETRY = "retry"  # a refused land command: sent again at the next tick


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
                    State.AUTOPILOT_LANDING, State.GLIDE_SETUP, State.PLANNING,
                    State.UPLOADING, State.LOITERING, State.APPROACH, State.FINAL})
# The glide phases (fixed-wing engine out)
GLIDING = frozenset({State.GLIDE_SETUP, State.PLANNING, State.UPLOADING, State.LOITERING,
                     State.APPROACH, State.FINAL})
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
    search_step_agl_frac: float = 0.5  # m of search step per m above ground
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
    glide_replan_s: float = 3.0  # s: fixed-wing glide re-plan period
    glide_upload_retries: int = 2  # mission upload / AUTO attempts before straight ahead
    # m: the plan in force is kept while its margin flown from here is above minus this (the
    # approach reserve: after the loiter exit the margin is ~0 by design, and a strip must not
    # be dropped for the model's few metres of error)
    glide_keep_margin_m: float = 10.0
    # a fixed-wing is on the ground below this height AGL (m) and ground speed (m/s: under
    # the stall speed it cannot be flying); ArduPlane reports ON_GROUND ~10 s after a
    # touchdown and stays armed after one off its NAV_LAND (plane/README.md)
    # m: ... and re-planned to the same strip when it would leave this much height over at
    # the aim point (landing long: ~40 m at L/D 4.7) and a fresh plan matches better
    glide_long_margin_m: float = 8.0
    glide_touchdown_agl_m: float = 1.0
    glide_touchdown_mps: float = 6.0

    @staticmethod
    def from_config(cfg: Any) -> MachineParams:
        s, a = cfg.selection, cfg.autopilot
        return MachineParams(
            reverify_agl_m=tuple(sorted(s.reverify_agl_m, reverse=True)),
            arrival_radius_m=s.arrival_radius_m,
            arrival_speed_mps=s.arrival_speed_mps,
            progress_timeout_s=s.progress_timeout_s,
            search_step_m=s.search_step_m,
            search_step_agl_frac=s.search_step_agl_frac,
            search_climb_m=s.search_climb_m,
            search_max_agl_m=s.search_max_agl_m,
            search_max_tries=s.search_max_tries,
            command_retries=a.command_retries,
            take_over_failsafe=a.take_over_failsafe,
            parachute=cfg.vehicle.parachute,
            min_agl_m=s.min_agl_m,
            glide_replan_s=getattr(getattr(cfg, "fixed_wing", None), "replan_period_s", 3.0),
            glide_keep_margin_m=getattr(getattr(cfg, "fixed_wing", None), "reserve_m", 10.0),
            glide_long_margin_m=getattr(getattr(cfg, "fixed_wing", None), "long_margin_m", 8.0),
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


@dataclass(frozen=True, slots=True)
class GlidePlanned:
    """A glide plan from the present energy state (:func:`companion.glide_plan.choose`, run by
    the supervisor): ``plan`` the best feasible approach (None: nothing reachable), the site
    id it goes to, ``keep_margin_m`` the height spare at the aim point of the plan in force
    flown from here (None: no plan in force), the refusals."""

    t_s: float
    plan: Any  # companion.glide_plan.ApproachPlan | None
    site_id: str = ""
    straight_ne_m: tuple[float, float] = (0.0, 0.0)
    keep_margin_m: float | None = None
    refused: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class GlideUploaded:
    """The approach mission is on the vehicle (read back) and AUTO is on (or why not)."""

    ok: bool
    detail: str = ""


@dataclass(frozen=True, slots=True)
class GlideProgress:
    """The mission's progress as the supervisor sees it: ``phase`` "exit" (the energy says
    leave the loiter now, ``excess_m`` left over), "final" (on the landing leg)."""

    phase: str
    excess_m: float = 0.0
    seq: int = -1


Event = (Trigger | Controllability | Sites | Verify | CommandDone | ModeChange | Tick
         | GlidePlanned | GlideUploaded | GlideProgress)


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


@dataclass(frozen=True, slots=True)
class GlideSetup:
    """Put the autopilot into gliding flight (ArduPlane THR_MAX 0 + best-glide speed)."""

    reason: str = ""


@dataclass(frozen=True, slots=True)
class PlanGlide:
    """Plan from the present energy state over the machine's sites (answer: GlidePlanned);
    ``exclude`` site ids not to go to."""

    sites: tuple[CandidateSite, ...] = ()
    exclude: tuple[str, ...] = ()
    current: Any = None  # the ApproachPlan in force (its keep margin is measured)


@dataclass(frozen=True, slots=True)
class FlyGlide:
    """Upload ``plan`` as a mission (read back), make it current, AUTO (answer:
    GlideUploaded); ``plan`` None: straight ahead to ``straight_ne_m``."""

    plan: Any
    straight_ne_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True, slots=True)
class LeaveLoiter:
    """Make the item after the loiter current (the energy-managed loiter exit)."""

    excess_m: float = 0.0


Action = (SendStatus | Reposition | LandHere | DeployParachute | CheckControllability
          | RequestSelection | StopCommanding | ResumeCommanding | GlideSetup | PlanGlide
          | FlyGlide | LeaveLoiter)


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
    glide: Any = None  # companion.decision.glide.GlideMemory while gliding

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
