"""The supervisor's fixed-wing part (issue 17): executes the glide actions the decision table
(:mod:`companion.decision.glide`) asks for and reports back as events. It decides nothing.

- :class:`~companion.decision.model.GlideSetup` — the glide switch (:func:`flight.params.
  glide_switch`: ArduPlane THR_MAX 0 → TECS gliding, AIRSPEED_CRUISE / TECS_LAND_ARSPD at the
  speed to fly; PX4 FW_THR_MAX 0, FW_AIRSPD_TRIM).
- :class:`~companion.decision.model.PlanGlide` — the energy state now (:func:`companion.glide.
  glide_state_from`, wind from WIND or the wind triangle) and :func:`companion.glide_plan.choose`
  over the machine's strips (selector sites: footprint centre, long axis from the footprint
  polygon, risk), answered with :class:`GlidePlanned` (plus the margin of the plan in force
  flown from here, :func:`companion.glide_exit.exit_excess_m`).
- :class:`~companion.decision.model.FlyGlide` — the approach as a mission (DO_LAND_START,
  DO_CHANGE_SPEED, entry waypoint, NAV_LOITER_UNLIM, final waypoint, NAV_LAND; or straight
  ahead: DO_LAND_START + NAV_LAND), uploaded with the mission protocol, made current, AUTO
  through the adapter (so the one mode attribution knows AUTO is ours), read back and compared;
  answered with :class:`GlideUploaded`.
- :class:`~companion.decision.model.LeaveLoiter` — the item after the loiter made current.
- :meth:`GlideSupervisor.tick` watches MISSION_CURRENT and the energy: the loiter exit
  (:func:`companion.glide_exit.loiter_exit_now`) and the final leg, as :class:`GlideProgress`.

Nothing is sent once a pilot has the vehicle (the adapter's latch) or after a yield.
The journal gets ``glide_plan`` records (footprint, planned path, aim, strip) for the report.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
from typing import Any

import numpy as np

from companion.decision import model as dm  # the events posted back: dm.Glide*
from companion.decision.glide import site_id
from companion.decision.model import (
    GLIDING,
    CandidateSite,
    FlyGlide,
    GlideSetup,
    LeaveLoiter,
    PlanGlide,
    State,
)
from companion.engine_out import EngineOutDetector, EngineOutParams
from companion.glide import (
    G_MPS2,
    GlideParams,
    GlideState,
    footprint,
    glide_state_from,
    reach_margin_m,
    wind_estimate,
)
from companion.glide_exit import (
    exit_excess_m,
    expected_exit_excess_m,
    joining_excess_m,
    loiter_exit_now,
)
from companion.glide_final import FinalParams, final_speed_mps
from companion.glide_plan import (
    ApproachPlan,
    StripParams,
    StripSite,
    choose,
    to_glide_approach,
)
from companion.glide_strips import into_wind_axis_deg, polygon_axis_deg
from flight.geodesy import LocalFrame
from flight.mission import (
    CMD_NAV_LAND,
    MissionClient,
    MissionItem,
    compare_items,
    glide_mission,
    loiter_index,
    straight_in_mission,
)
from flight.params import glide_switch
from flight.telemetry import Autopilot, FlightMode, VehicleState

log = logging.getLogger(__name__)

ACTIONS = (GlideSetup, PlanGlide, FlyGlide, LeaveLoiter)
MAX_STRIPS = 5  # strips planned per re-plan (each plan ≈ 0.1 s of CPU)
# exits with bigger turns than this fly less like the model (glide_exit also closes the
# exits next to where the firmware's L1 way flips)
EXIT_MAX_TURN_DEG = 150.0
FINAL_SPEED_PERIOD_S = 2.0  # the final's airspeed judged this often
FINAL_PARAMS = FinalParams()
HERE_LEAD_S = 1.0  # the first waypoint of a re-uploaded mission: this far ahead (upload time)
STRONG_WIND_FRAC = 0.6  # wind above this fraction of the airspeed: straight-in plans may turn 180°


def glide_params(cfg: Any) -> GlideParams:
    """The airframe's glide from ``[fixed_wing]``."""
    f = cfg.fixed_wing
    return GlideParams(best_glide_mps=f.best_glide_mps, glide_ratio=f.glide_ratio,
                       bank_deg=f.bank_deg, reserve_m=f.reserve_m, polar_a=f.polar_a,
                       polar_b=f.polar_b, speed_excess_frac=f.speed_excess_frac)


def strip_params(cfg: Any) -> StripParams:
    f = cfg.fixed_wing
    return StripParams(width_m=f.strip_width_m, length_m=f.strip_length_m, runout_m=f.runout_m,
                       max_crosswind_mps=f.max_crosswind_mps,
                       aim_margin_m=f.aim_margin_m - f.flare_float_m,
                       float_headwind_s=f.float_headwind_s,
                       final_min_m=f.final_min_m, loiter_radius_m=f.loiter_radius_m,
                       loiter_radius_max_m=f.loiter_radius_max_m,
                       # 20 m final-length steps: 0.7 s of CPU per 5-strip re-plan instead of
                       # 3.2 s (same margins, residuals within 1 m); the plan's thread holds
                       # the GIL, and on a loaded 2-core machine the app's ticks (the loiter
                       # exit) starved behind it (real ArduPlane run, load average 15)
                       step_m=20.0)


def strip_params_for(sp: StripParams, gp: GlideParams, wind_mps: float) -> StripParams:
    """The loiter radii a ground circle can be held on in this wind: at least the turn radius
    at the planned bank flown downwind, (V + w)² / (g tan φ) (smaller circles are not held:
    the plane drifts off them downwind and the energy model with them)."""
    r_min = (gp.best_glide_mps + wind_mps) ** 2 / (G_MPS2 * math.tan(math.radians(gp.bank_deg)))
    if wind_mps >= STRONG_WIND_FRAC * gp.best_glide_mps:
        # a ground circle is not held in this wind (its upwind side crawls): the circuit
        # instead — downwind to T, the 180° turn, a long final into the wind
        sp = dataclasses.replace(sp, direct_max_turn_deg=180.0)
    if r_min <= sp.loiter_radius_m:
        return sp
    r_min = min(r_min, 1000.0)
    return dataclasses.replace(sp, loiter_radius_m=r_min,
                               loiter_radius_max_m=max(r_min, sp.loiter_radius_max_m))


def touchdown_aim_ne_m(plan: ApproachPlan, cfg: Any) -> tuple[float, float]:
    """Where the touchdown is aimed: the strip's near end + ``aim_margin_m`` (the plan's own
    aim point is the flare float short of it)."""
    ld = plan.landing
    r = math.radians(ld.heading_deg)
    k = cfg.fixed_wing.aim_margin_m
    return (ld.near_end_ne_m[0] + k * math.cos(r), ld.near_end_ne_m[1] + k * math.sin(r))


def speed_to_fly(gp: GlideParams, wind_mps: float, max_mps: float) -> GlideParams:
    """Into a wind fly faster: best glide + 0.3 × the wind speed, capped; unchanged without a
    polar. (The pilots' rule is + half the wind; on the draggy sitl airframe — L/D 4.7 at
    11 m/s, 2.5 at 16 — that lost the loiter its height in a 10 m/s wind.)"""
    if not gp.has_polar:
        return gp
    return gp.at_airspeed(min(max_mps, gp.best_glide_mps + 0.3 * wind_mps))


class GlideSupervisor:
    """Owned by :class:`companion.app.ForcedLandingApp` (``app.glide``) for a fixed-wing."""

    def __init__(self, app: Any) -> None:
        self.app = app
        cfg = app.cfg
        self.fw = cfg.fixed_wing
        self.gp = glide_params(cfg)
        self.sp = strip_params(cfg)
        self.detector = EngineOutDetector(EngineOutParams(throttle_servo=self.fw.throttle_servo))
        self.frame: LocalFrame | None = None
        self.strip_alt_amsl_m: float | None = None
        self.axes: dict[str, float] = {}  # site id -> long-axis heading (deg), from polygons
        self.items: list[MissionItem] = []
        self.loiter_seq: int | None = None
        self.land_seq: int | None = None
        self.seq = -1  # MISSION_CURRENT
        self.plan: ApproachPlan | None = None  # the plan flown (uploaded)
        self._exit_sent = False
        self._final_sent = False
        self._tasks: set[asyncio.Task[Any]] = set()
        self.mc = MissionClient(app.link, timeout_s=1.0)
        self.setup_t_s: float | None = None
        self.switched_mps = math.nan  # airspeed the glide switch has written
        self.wind_mps = 0.0
        # id(plan) -> (plan, the glide it was planned at)
        self.plan_gp: dict[int, tuple[ApproachPlan, GlideParams]] = {}
        self.aim: dict[str, Any] | None = None  # aim point + heading of the plan flown
        self._speed_t_s = -math.inf  # the final's airspeed last judged
        self._speed_busy = False
        if hasattr(app.link, "add_listener"):
            app.link.add_listener(self._on_msg)

    # ------------------------------------------------------------------ wiring
    def _on_msg(self, m: Any, _t: float) -> None:
        if m.get_type() == "MISSION_CURRENT":
            with contextlib.suppress(Exception):
                if m.get_srcSystem() == self.app.link.target_ids()[0]:
                    self.seq = int(m.seq)

    def handles(self, a: Any) -> bool:
        return isinstance(a, ACTIONS)

    def _blocked(self) -> bool:
        return bool(self.app._silenced or self.app.adapter.is_pilot_in_control())

    def _spawn(self, name: str, coro: Any) -> None:
        t = asyncio.create_task(coro, name=f"fl-glide-{name}")
        self._tasks.add(t)
        t.add_done_callback(self._tasks.discard)

    def on_selection(self, res: Any) -> None:
        """Every selection's footprints: the long axis of each strip (world heading)."""
        st = self.app.tracker.state
        p = st.position
        if p is None:
            return
        fr = LocalFrame(p.lat_deg, p.lon_deg, p.alt_amsl_m)
        for g in getattr(res, "sites", ()):
            poly = getattr(g, "polygon_latlon", ())
            if len(poly) < 3:
                continue
            ne = np.array([fr.to_ned(la, lo, p.alt_amsl_m)[:2] for la, lo in poly])
            self.axes[site_id(g.site)] = polygon_axis_deg(ne)
        if len(self.axes) > 500:
            for k in list(self.axes)[:-500]:
                del self.axes[k]

    # ------------------------------------------------------------------ frame and energy
    def _ensure_frame(self, st: VehicleState, sites: tuple[CandidateSite, ...] = ()) -> bool:
        if self.frame is None:
            ref = st.home or st.position
            if ref is None:
                return False
            self.frame = LocalFrame(ref.lat_deg, ref.lon_deg, ref.alt_amsl_m)
        if self.strip_alt_amsl_m is None:
            if sites:
                self.strip_alt_amsl_m = sites[0].ground_alt_amsl_m
            elif st.home is not None:
                self.strip_alt_amsl_m = st.home.alt_amsl_m
            elif st.position is not None:
                self.strip_alt_amsl_m = st.position.alt_amsl_m - st.position.alt_rel_m
        return self.strip_alt_amsl_m is not None

    def ne(self, lat: float, lon: float) -> tuple[float, float]:
        assert self.frame is not None
        v = self.frame.to_ned(lat, lon, self.frame.alt0_m)
        return float(v[0]), float(v[1])

    def latlon(self, ne: tuple[float, float]) -> tuple[float, float]:
        assert self.frame is not None
        la, lo, _ = self.frame.to_geodetic((ne[0], ne[1], 0.0))
        return la, lo

    def glide_state(self) -> GlideState | None:
        st = self.app.tracker.state
        if st.position is None or not self._ensure_frame(st):
            return None
        assert self.strip_alt_amsl_m is not None
        return glide_state_from(st, self.ne(st.position.lat_deg, st.position.lon_deg),
                                self.strip_alt_amsl_m)

    def course_deg(self) -> float:
        p = self.app.tracker.state.position
        assert p is not None
        return math.degrees(math.atan2(p.vel_ned_mps[1], p.vel_ned_mps[0])) % 360.0

    def strips(self, sites: tuple[CandidateSite, ...], exclude: tuple[str, ...],
               wind: tuple[float, float] | None = None, gs: GlideState | None = None,
               gp: GlideParams | None = None, keep_site: str = "") -> list[StripSite]:
        """The MAX_STRIPS strips to plan (``keep_site``, the strip in force, always among
        them: a re-plan that left it out judged it gone and went straight ahead)."""
        st = self.app.tracker.state
        yaw = math.degrees(st.attitude.yaw_rad) if st.attitude is not None else 0.0
        v = self.app.cfg.vehicle
        out = []
        # the fixed-wing order, not the selector's (the copter's free-margin credit and
        # distance): risk (surface class, people) first, then the straight-glide reach margin
        # in the wind (glide.reach_margin_m; else the distance); the MAX_STRIPS planned are
        # then ranked by glide_plan.rank_key
        def pre(s: CandidateSite) -> tuple[float, float]:
            r = math.floor(s.risk / self.sp.risk_bin)
            if gs is None or gp is None:
                return (r, s.distance_m)
            m = reach_margin_m(gs, self.ne(s.lat_deg, s.lon_deg), gp)
            return (r, -m if math.isfinite(m) else math.inf)

        ordered = sorted(sites, key=pre)
        ordered.sort(key=lambda s: site_id(s) != keep_site)  # stable: the one in force first
        for s in ordered:
            sid = site_id(s)
            if sid in exclude:
                continue
            axis = self.axes.get(sid, (s.heading_deg + yaw) % 180.0)
            length = max(v.footprint_length_m, v.footprint_width_m)
            width = min(v.footprint_length_m, v.footprint_width_m)
            if wind is not None:  # turned toward the wind within the free ground around it
                axis = into_wind_axis_deg(axis, length, width, s.free_margin_m, wind,
                                          self.sp.max_crosswind_mps)
            out.append(StripSite(sid, self.ne(s.lat_deg, s.lon_deg), axis, length, width,
                                 s.risk, s.free_margin_m))
            if len(out) >= MAX_STRIPS:
                break
        return out

    def gp_of(self, plan: Any) -> GlideParams:
        """The glide (airspeed) ``plan`` was made for (the present one if unknown)."""
        got = self.plan_gp.get(id(plan)) if plan is not None else None
        return got[1] if got is not None and got[0] is plan else self.gp

    # ------------------------------------------------------------------ actions
    def execute(self, a: Any, ctx: Any) -> Any:
        """Run one glide action (answers come as events posted to the app)."""
        if isinstance(a, GlideSetup):
            self.setup_t_s = ctx.t_s
            self._spawn("setup", self._setup())
        elif isinstance(a, PlanGlide):
            self._spawn("plan", self._plan(a))
        elif isinstance(a, FlyGlide):
            self._spawn("fly", self._fly(a))
        elif isinstance(a, LeaveLoiter):
            self._spawn("exit", self._leave_loiter(a))
        return None

    async def _setup(self) -> None:
        if self._blocked():
            return
        st = self.app.tracker.state
        w = wind_estimate(st) or (0.0, 0.0)
        self.wind_mps = math.hypot(*w)
        try:
            got = await glide_switch(self.app.link, st.autopilot, self.gp.best_glide_mps)
            self.switched_mps = self.gp.best_glide_mps
            self.app.journal.write("glide_switch", self.app.now(), params=got,
                                   airspeed_mps=self.gp.best_glide_mps)
        except Exception as e:  # noqa: BLE001 - the glide goes on: planning does not need it
            self.app.journal.write("glide_switch", self.app.now(), error=f"{type(e).__name__}: {e}")
            self.app.link.send_statustext("FL: glide switch failed"[:50], 4)

    async def _plan(self, a: PlanGlide) -> None:
        gs = self.glide_state()
        st = self.app.tracker.state
        if gs is None or not self._ensure_frame(st, a.sites):
            if a.current is not None:  # a re-plan without a position: fly the plan in force
                self.app.journal.write("note", self.app.now(), text="glide re-plan: no position "
                                       "— the mission in force flies on")
                return
            self.app.post(dm.GlidePlanned(self.app.now(), None, "", (0.0, 0.0), None,
                                       ("no position",)))
            return
        cur = a.current if isinstance(a.current, ApproachPlan) else None
        strips = self.strips(a.sites, a.exclude, gs.wind_ne_mps, gs, glide_params(self.app.cfg),
                             cur.landing.site.site_id if cur is not None else "")
        sp = self.sp
        base = glide_params(self.app.cfg)
        fast = speed_to_fly(base, math.hypot(*gs.wind_ne_mps), self.fw.max_glide_mps)
        speeds = [base] + ([fast] if fast.best_glide_mps > base.best_glide_mps + 0.5 else [])
        course = self.course_deg()

        # a re-plan: a strip other than the one in force needs a margin (new_strip_margin_m)
        keep_site = cur.landing.site.site_id if cur is not None else ""
        min_margin = self.fw.new_strip_margin_m if a.current is not None else 0.0
        in_loiter = (cur is not None and cur is self.plan and not cur.direct
                     and not self._exit_sent and self.loiter_seq is not None
                     and self.seq <= self.loiter_seq)

        def work() -> tuple[Any, GlideParams, float | None]:
            # the speed (best glide, or faster into the wind) whose plan keeps more margin
            w = math.hypot(*gs.wind_ne_mps)
            chs = [(choose(gs, strips, g, strip_params_for(sp, g, w), min_margin, keep_site),
                    g) for g in speeds]
            ch, g = max(chs, key=lambda c: c[0].plan.margin_m if c[0].plan else -math.inf)
            keep = None
            if cur is not None and in_loiter and self.seq < (self.loiter_seq or 0):
                # still on the way to the circle: the exit forecast (on the circle) does not
                # apply — it judged a loiter 107 m short on its way in and dropped the strip
                # (sitl seed 1, 400 m); the plan's excess, as the height at its entry differs
                keep = joining_excess_m(gs, cur, self.gp_of(cur))
            elif cur is not None and in_loiter:  # the exit it will take (now or a lap on)
                keep = expected_exit_excess_m(gs, course, cur, self.gp_of(cur),
                                              self.fw.exit_margin_m, EXIT_MAX_TURN_DEG,
                                              self.fw.wp_radius_m)
            elif cur is not None:
                keep = exit_excess_m(gs, course, cur, self.gp_of(cur),
                                     self.fw.wp_radius_m)
            return ch, g, keep

        ch, gp, keep = await self.app._compute(work)
        pl = ch.plan
        if cur is not None and (keep is None or keep < -self.fw.reserve_m):
            # the plan in force no longer makes it: while its strip is still in reach from
            # here, a new plan to it (the issue: drop to the next strip when the margin goes
            # negative) — not whichever strip ranks first now (a sitl run swapped four)
            pl = next((p for p in ch.ranked if p.landing.site.site_id == keep_site), pl)
        if pl is not None:
            self.plan_gp[id(pl)] = (pl, gp)
            while len(self.plan_gp) > 64:
                del self.plan_gp[next(iter(self.plan_gp))]
        fp = footprint(gs, gp)
        self.app.journal.write(
            "glide_plan", self.app.now(), height_m=gs.height_agl_m, wind_ne_mps=gs.wind_ne_mps,
            pos_latlon=self.latlon(gs.pos_ne_m), heading_deg_now=gs.heading_deg,
            airspeed_now_mps=gs.airspeed_mps,
            airspeed_mps=gp.best_glide_mps, keep_margin_m=keep,
            footprint_latlon=[self.latlon(v) for v in fp.vertices_ne_m],
            strips=[{"id": s.site_id, "centre": self.latlon(s.centre_ne_m), "axis_deg": s.axis_deg}
                    for s in strips],
            refused=list(ch.refused), site_id=pl.landing.site.site_id if pl else "",
            path_latlon=[self.latlon(p) for p in pl.path_ne_m] if pl else [],
            aim_latlon=self.latlon(pl.aim_ne_m) if pl else None,
            heading_deg=pl.landing.heading_deg if pl else None,
            margin_m=pl.margin_m if pl else None, laps=pl.laps if pl else None,
            straight_latlon=self.latlon(ch.straight_ahead_ne_m))
        self.app.post(dm.GlidePlanned(self.app.now(), pl, pl.landing.site.site_id if pl else "",
                                   ch.straight_ahead_ne_m, keep, tuple(ch.refused)))

    def _mission(self, a: FlyGlide) -> list[MissionItem]:
        st = self.app.tracker.state
        assert self.frame is not None and self.strip_alt_amsl_m is not None
        home = st.home
        home_alt = home.alt_amsl_m if home is not None else self.frame.alt0_m
        home_t = (home.lat_deg, home.lon_deg, home.alt_amsl_m) if home is not None else (
            self.frame.lat0_deg, self.frame.lon0_deg, self.frame.alt0_m)
        # item 0 is home on ArduPilot only (PX4 flies its item 0 as a waypoint)
        home0 = home_t if self.first_seq == 1 else None
        px4 = self.first_seq == 0  # PX4 refuses DO_LAND_START (MISSION_ACK UNSUPPORTED)
        here = self._here(home_alt) if not px4 and st.mode == FlightMode.AUTO else None
        if a.plan is not None:
            gp = self.gp_of(a.plan)
            return glide_mission(to_glide_approach(a.plan, self.frame, self.strip_alt_amsl_m,
                                                   home_alt, gp.best_glide_mps), home0,
                                 with_land_start=not px4, here=here)
        la, lo = self.latlon(a.straight_ne_m)
        return straight_in_mission(la, lo, self.strip_alt_amsl_m - home_alt, home0,
                                   with_land_start=not px4, here=here)

    def _here(self, home_alt_amsl_m: float,
              lead_s: float = HERE_LEAD_S) -> tuple[float, float, float] | None:
        """(lat, lon, alt rel home) ``lead_s`` ahead of the aircraft on its ground track: the
        first waypoint of a mission replaced in AUTO (:func:`flight.mission.glide_mission`)."""
        p = self.app.tracker.state.position
        if p is None:
            return None
        n, e = self.ne(p.lat_deg, p.lon_deg)
        v = p.vel_ned_mps
        la, lo = self.latlon((n + v[0] * lead_s, e + v[1] * lead_s))
        return la, lo, p.alt_amsl_m + v[2] * lead_s - home_alt_amsl_m

    @property
    def first_seq(self) -> int:
        """The first item flown: 1 on ArduPilot (item 0 = home), 0 on PX4."""
        return 0 if self.app.tracker.state.autopilot is Autopilot.PX4 else 1

    async def _fly(self, a: FlyGlide) -> None:
        app = self.app
        if self._blocked():
            return
        try:
            items = self._mission(a)
            gp = self.gp_of(a.plan)
            if abs(gp.best_glide_mps - self.switched_mps) > 0.1:  # the plan's speed to fly
                await glide_switch(app.link, app.tracker.state.autopilot, gp.best_glide_mps)
                self.switched_mps = gp.best_glide_mps
            await self.mc.upload(items)
            if self._blocked():
                return
            await self.mc.set_current(self.first_seq)
            self.seq = -1  # the old mission's MISSION_CURRENT no longer counts
            if app.tracker.state.mode != FlightMode.AUTO:
                await app.adapter.set_mode(FlightMode.AUTO)
            compare_items(items, await self.mc.download(), start=self.first_seq)
        except Exception as e:  # noqa: BLE001 - answered as a failed upload
            detail = f"{type(e).__name__}: {e}"
            app.journal.write("glide_mission", app.now(), ok=False, error=detail)
            app.post(dm.GlideUploaded(False, detail[:80]))
            return
        self.items, self.plan = items, a.plan
        self.gp = gp
        self.loiter_seq = loiter_index(items)
        self.land_seq = next(i for i, it in enumerate(items) if it.command == CMD_NAV_LAND)
        self._exit_sent = self._final_sent = False
        if a.plan is not None:
            self.aim = {"aim_latlon": self.latlon(touchdown_aim_ne_m(a.plan, app.cfg)),
                        "glide_path_latlon": self.latlon(a.plan.aim_ne_m),
                        "heading_deg": a.plan.landing.heading_deg,
                        "site_id": a.plan.landing.site.site_id}
        else:
            self.aim = {"aim_latlon": self.latlon(a.straight_ne_m), "heading_deg": None,
                        "site_id": ""}
        if app.stats.first_command_t_s is None:
            app.stats.first_command_t_s, app.stats.first_command = app.now(), "mission"
        app.journal.write("glide_mission", app.now(), ok=True, items=len(items),
                          loiter_seq=self.loiter_seq, land_seq=self.land_seq, **self.aim)
        app.post(dm.GlideUploaded(True, f"{len(items)} items"))

    async def _leave_loiter(self, a: LeaveLoiter) -> None:
        if self._blocked() or self.loiter_seq is None or self.seq > self.loiter_seq:
            return  # gone on by itself
        try:
            await self.mc.set_current(self.loiter_seq + 1)
        except Exception as e:  # noqa: BLE001 - retried at the next tick
            self._exit_sent = False
            self.app.journal.write("error", self.app.now(), where="leave loiter", error=str(e))

    # ------------------------------------------------------------------ the watch
    def tick(self, now: float) -> None:
        m = self.app.machine
        if m.state == State.MONITORING:
            if self.detector.fired is not None and m.trigger is None:
                self.reset()
            return
        if m.state not in GLIDING or self.plan is None and not self.items:
            return
        if self.land_seq is not None and self.seq >= self.land_seq and not self._final_sent:
            self._final_sent = True
            self.app.post(dm.GlideProgress("final", seq=self.seq))
            return
        if m.state == State.FINAL:
            self._final_speed(now)
            return
        if m.state != State.LOITERING or self._exit_sent or self.plan is None:
            return
        gs = self.glide_state()
        if gs is None or self.loiter_seq is None:
            return
        course = self.course_deg()
        # the turn toward the final waypoint (the way the firmware turns) at most
        # EXIT_MAX_TURN_DEG: long turns fly less like the model
        if self.seq > self.loiter_seq or loiter_exit_now(
                gs, course, self.plan, self.gp, margin_m=self.fw.exit_margin_m,
                max_turn_deg=EXIT_MAX_TURN_DEG, wp_radius_m=self.fw.wp_radius_m):
            self._exit_sent = True
            ex = exit_excess_m(gs, course, self.plan, self.gp, self.fw.wp_radius_m)
            self.app.post(dm.GlideProgress("exit", ex if math.isfinite(ex) else 0.0, self.seq))

    def _final_speed(self, now: float) -> None:
        """On the final, every FINAL_SPEED_PERIOD_S: the airspeed whose ground glide ratio
        brings the glide to the aim point from the actual state (:mod:`companion.glide_final`),
        written as the landing airspeed when it differs (ArduPlane: TECS_LAND_ARSPD, which
        TECS flies on NAV_LAND; PX4 not yet)."""
        if (self.plan is None or self._speed_busy or now - self._speed_t_s < FINAL_SPEED_PERIOD_S
                or self.app.tracker.state.autopilot is not Autopilot.ARDUPILOT
                or self._blocked()):
            return
        gs = self.glide_state()
        if gs is None:
            return
        self._speed_t_s = now
        v = final_speed_mps(gs, self.plan.aim_ne_m, self.plan.landing.heading_deg,
                            glide_params(self.app.cfg), self.fw.max_glide_mps, FINAL_PARAMS)
        if v is None or abs(v - self.switched_mps) < FINAL_PARAMS.deadband_mps:
            return
        self._speed_busy = True
        self._spawn("final-speed", self._set_speed(v, gs.height_agl_m))

    async def _set_speed(self, v_mps: float, height_m: float) -> None:
        try:
            got = await glide_switch(self.app.link, Autopilot.ARDUPILOT, v_mps)
            self.switched_mps = v_mps
            self.app.journal.write("glide_speed", self.app.now(), airspeed_mps=v_mps,
                                   height_m=height_m, params=got)
        except Exception as e:  # noqa: BLE001 - the glide flies on at the speed it has
            self.app.journal.write("glide_speed", self.app.now(), airspeed_mps=v_mps,
                                   error=f"{type(e).__name__}: {e}")
        finally:
            self._speed_busy = False

    def reset(self) -> None:
        """The next flight."""
        self.detector.reset()
        self.frame = None
        self.strip_alt_amsl_m = None
        self.items, self.plan, self.loiter_seq, self.land_seq = [], None, None, None


def attach(app: Any) -> GlideSupervisor | None:
    """The app's hook: a supervisor (its detector in the trigger monitor) for a fixed-wing."""
    if app.cfg.vehicle.kind != "fixed_wing":
        return None
    sup = GlideSupervisor(app)
    app.monitor.engine_out = sup.detector
    recorder = getattr(app, "recorder", None)
    if recorder is not None:  # every recorded selection: the strips' axes from their polygons
        record = recorder.record

        def record_and_axes(res: Any, purpose: Any, **extra: Any) -> None:
            sup.on_selection(res)
            record(res, purpose, **extra)

        setattr(recorder, "record", record_and_axes)  # noqa: B010 - the instance's hook
    return sup


def set_camera(app: Any, camera: Any) -> None:
    """Give a running app its camera (the scenarios make the world where the engine fails)."""
    app.camera = camera
    if getattr(app, "vision", None) is not None:
        app.vision.camera = camera
