"""Closed-loop fixed-wing engine-out scenario against the sitl ArduPlane (virtual time).

One run: take off to ``height_m``, loiter, kill the engine (SIM_ENGINE_MUL 0, SIM_ENGINE_FAIL 4
as in the real recordings); the app's pieces then act on telemetry only: the detector
(:mod:`companion.engine_out`) fires, the glide switch is written (:func:`flight.params.
glide_switch`), the approach is planned from the energy state (:mod:`companion.glide_plan`),
uploaded with read-back (:class:`flight.mission.MissionClient`), made current and flown in AUTO.
``strategy="naive"`` flies what the recordings' GCS did instead: THR_MAX left at 100, a
straight-in [DO_LAND_START, NAV_LAND] at the aim point. Measured: detection latency, touchdown
along/cross-track error from the aim point (along the landing heading), heading error,
vertical speed at touchdown, and whether it stopped on the strip.

This is a scenario runner (companion may use sitl); the app integration is elsewhere.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
from dataclasses import dataclass
from typing import Any

from companion.engine_out import EngineOutDetector
from companion.glide import GlideParams, GlideState, footprint, wind_estimate
from companion.glide_exit import exit_excess_m, loiter_exit_now
from companion.glide_plan import (
    StripParams,
    StripSite,
    choose,
    landing_for,
    to_glide_approach,
)
from flight.errors import LinkTimeout
from flight.geodesy import LocalFrame
from flight.link import LinkConfig, MavLink
from flight.mission import (
    MissionClient,
    compare_items,
    glide_mission,
    loiter_index,
    straight_in_mission,
)
from flight.params import glide_switch, set_param
from flight.state import StateTracker
from flight.telemetry import Autopilot
from sitl import vtime
from sitl.harness import sim_session
from sitl.sim import SimConfig
from sitl.vehicle import WindParams

log = logging.getLogger(__name__)

# the sitl airframe (fitted to ArduPlane SITL "plane"): 11 m/s (1 m/s above AIRSPEED_MIN),
# polar sink 0.00148 V³ + 4.08 / V = 2.34 m/s -> L/D 4.7
SITL_GLIDE = GlideParams(best_glide_mps=11.0, glide_ratio=4.7, bank_deg=25.0, reserve_m=10.0,
                         polar_a=0.00148, polar_b=4.08)
MAX_GLIDE_MPS = 16.0
WP_RADIUS_M = 50.0  # ArduPlane WP_RADIUS (plane.parm): a waypoint counts as reached this early


def speed_to_fly(gp: GlideParams, wind_mps: float) -> GlideParams:
    """Into a wind fly faster: best glide + half the wind speed (the pilots' rule), capped."""
    return gp.at_airspeed(min(MAX_GLIDE_MPS, gp.best_glide_mps + 0.5 * wind_mps))


@dataclass(frozen=True, slots=True)
class GlideScenario:
    """seed; height_m AGL at the failure [60, 800]; wind_mps [0, 15] from wind_from_deg;
    gust_mps std of gusts; site_frac: strip distance as a fraction of the still-air reach;
    strategy "app" | "naive"."""

    seed: int = 1
    height_m: float = 150.0
    wind_mps: float = 0.0
    wind_from_deg: float = 270.0
    gust_mps: float = 0.0
    site_frac: float = 0.35
    strategy: str = "app"


@dataclass(frozen=True, slots=True)
class GlideResult:
    scenario: GlideScenario
    detect_latency_s: float | None
    touchdown_along_err_m: float | None
    touchdown_cross_err_m: float | None
    touchdown_heading_err_deg: float | None
    touchdown_vspeed_mps: float | None
    stopped_on_strip: bool
    safe: bool
    laps: int | None
    planned_excess_m: float | None
    mission_items: int
    detail: str


def _ne(frame: LocalFrame, lat: float, lon: float) -> tuple[float, float]:
    v = frame.to_ned(lat, lon, frame.alt0_m)
    return float(v[0]), float(v[1])


@dataclass(frozen=True, slots=True)
class LoiterExit:
    """When the app left the loiter: time, height AGL, position (NE m), excess at the exit."""

    t_s: float
    height_m: float
    pos_ne_m: tuple[float, float]


async def watch_loiter_exit(link: MavLink, tr: StateTracker, mc: MissionClient, pl: Any,
                            frame: LocalFrame, strip_alt_amsl_m: float, gp: GlideParams,
                            loiter_seq: int, timeout_s: float) -> LoiterExit | None:
    """While the mission is on ``loiter_seq``, judge :func:`loiter_exit_now` on every
    snapshot and, when it says so, make the next item current (the app's loiter exit)."""
    seq = [loiter_seq]

    def on_msg(m: Any, _t: float) -> None:
        if m.get_type() == "MISSION_CURRENT" and m.get_srcSystem() == (link.target_ids()[0]):
            seq[0] = int(m.seq)

    link.add_listener(on_msg)
    sub = tr.subscribe(maxsize=8)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    try:
        while loop.time() < deadline:
            try:
                st = await sub.get(timeout_s=1.0)
            except LinkTimeout:
                continue
            if seq[0] > loiter_seq:
                return None  # the firmware left by itself
            pos = st.position
            if pos is None or st.attitude is None:
                continue
            ne = _ne(frame, pos.lat_deg, pos.lon_deg)
            course = math.degrees(math.atan2(pos.vel_ned_mps[1], pos.vel_ned_mps[0]))
            gs = GlideState(st.t_s, ne, pos.alt_amsl_m - strip_alt_amsl_m,
                            st.airspeed_mps or gp.best_glide_mps,
                            math.degrees(st.attitude.yaw_rad) % 360.0, wind_estimate(st) or (0, 0))
            if loiter_exit_now(gs, course, pl, gp, wp_radius_m=WP_RADIUS_M):
                log.info("loiter exit: excess %.1f m at %.1f m, course %.0f", exit_excess_m(gs, course, pl, gp, WP_RADIUS_M), gs.height_agl_m, course)
                await mc.set_current(loiter_seq + 1)
                return LoiterExit(st.t_s, gs.height_agl_m, ne)
        return None
    finally:
        sub.close()
        link.remove_listener(on_msg)


async def _run(sc: GlideScenario) -> GlideResult:
    rng = random.Random(sc.seed)
    wr = math.radians(sc.wind_from_deg)
    wind = (-sc.wind_mps * math.cos(wr), -sc.wind_mps * math.sin(wr), 0.0)
    cfg = SimConfig(vehicle="plane", plane_model="tecs", seed=sc.seed,
                    wind=WindParams(wind, sc.gust_mps, 3.0))
    async with sim_session(cfg) as s:
        link = MavLink(s.transport, LinkConfig())
        await link.start()
        tr = StateTracker().attach(link)
        await link.wait_target(10.0)
        link.request_data_stream_all(10)
        link.request_message_interval("HOME_POSITION", 1.0)
        await tr.wait_for(lambda st: st.home is not None and st.position is not None
                          and bool(st.ekf_ok) and (st.gps_fix or 0) >= 3, 60.0, "home, EKF ok")
        await set_param(link, "TKOFF_ALT", sc.height_m)
        await link.commands.command_long(176, (1, 13), want="TAKEOFF mode")
        await link.commands.command_long(400, (1,), want="arm")
        await tr.wait_for(lambda st: st.mode_raw == 12, 240.0, "loiter at the takeoff height")
        await asyncio.sleep(10.0 + 10.0 * rng.random())
        home = tr.state.home
        assert home is not None
        frame = LocalFrame(home.lat_deg, home.lon_deg, home.alt_amsl_m)
        det = EngineOutDetector()
        sub = tr.subscribe(maxsize=256)
        await set_param(link, "SIM_ENGINE_MUL", 0)
        t_fail = link.now_s()
        await set_param(link, "SIM_ENGINE_FAIL", 4)
        ev = None
        while ev is None:
            st = await sub.get(timeout_s=10.0)
            ev = det.update(st)
        sub.close()
        latency = ev.t_s - t_fail
        st = tr.state
        assert st.position is not None
        pos = _ne(frame, st.position.lat_deg, st.position.lon_deg)
        w_est = wind_estimate(st) or (0.0, 0.0)
        hdg = math.degrees(st.attitude.yaw_rad) if st.attitude else 0.0
        gs = GlideState(st.t_s, pos, st.position.alt_amsl_m - home.alt_amsl_m,
                        st.airspeed_mps or 11.0, hdg % 360.0, w_est)
        speeds = [SITL_GLIDE, speed_to_fly(SITL_GLIDE, math.hypot(*w_est))]
        gp = speeds[-1]
        gs = GlideState(gs.t_s, gs.pos_ne_m, gs.height_agl_m, gs.airspeed_mps, gs.heading_deg,
                        gs.wind_ne_mps)
        sp = StripParams()
        # the strip: inside the glide footprint (a random vertex, site_frac of the way out),
        # axis near the wind; the first of 20 seeded draws the planner can reach (else the
        # last one: "no reachable strip")
        fp = footprint(gs, gp)
        for attempt in range(20):
            vx = fp.vertices_ne_m[rng.randrange(len(fp.vertices_ne_m))]
            f = sc.site_frac * (0.93 ** attempt)
            centre = (pos[0] + f * (vx[0] - pos[0]), pos[1] + f * (vx[1] - pos[1]))
            axis = (sc.wind_from_deg + 180.0 + rng.uniform(-30.0, 30.0)) % 360.0
            site = StripSite("strip", centre, axis, 120.0, 25.0, 0.0)
            if any(choose(gs, [site], g, sp).plan is not None for g in speeds):
                break
        mc = MissionClient(link, timeout_s=1.0)
        laps = excess = None
        home_t = (home.lat_deg, home.lon_deg, home.alt_amsl_m)
        if sc.strategy == "app":
            # the speed (best glide, or faster into the wind) whose plan keeps more margin
            chs = [(choose(gs, [site], g, sp), g) for g in speeds]
            ch, gp = max(chs, key=lambda c: c[0].plan.margin_m if c[0].plan else -math.inf)
            await glide_switch(link, Autopilot.ARDUPILOT, gp.best_glide_mps)
            if ch.plan is None:
                return GlideResult(sc, latency, None, None, None, None, False, False, None,
                                   None, 0, f"no reachable strip: {ch.refused}")
            pl = ch.plan
            laps, excess = pl.laps, pl.excess_m
            aim, heading = pl.aim_ne_m, pl.landing.heading_deg
            items = glide_mission(to_glide_approach(pl, frame, home.alt_amsl_m, home.alt_amsl_m,
                                                    gp.best_glide_mps), home_t)
        else:
            ld = landing_for(site, gs.wind_ne_mps, sp)
            assert not isinstance(ld, str), ld
            aim, heading = ld.aim_ne_m, ld.heading_deg
            lat, lon, _ = frame.to_geodetic((aim[0], aim[1], 0.0))
            items = straight_in_mission(lat, lon, 0.0, home_t)
        await mc.upload(items)
        await mc.set_current(1)
        await link.commands.command_long(176, (1, 10), want="AUTO")
        compare_items(items, await mc.download(), start=1)  # read back once it is flying
        if sc.strategy == "app" and not pl.direct:
            li = loiter_index(items)
            assert li is not None
            await watch_loiter_exit(link, tr, mc, pl, frame, home.alt_amsl_m, gp, li, 400.0)
        await s.wait_until(lambda t: t.on_ground and math.hypot(*t.vel_ned_mps[:2]) < 0.5,
                           400.0, "stopped on the ground")
        truth = s.truth
        touch = s.sim.plane
        assert touch is not None
        # touchdown = first ground contact, from the history of truths
        first = next((h for h in s.sim._history if h.on_ground and h.t_s > t_fail), truth)
        u = (math.cos(math.radians(heading)), math.sin(math.radians(heading)))
        dn, de = first.pos_ned_m[0] - aim[0], first.pos_ned_m[1] - aim[1]
        along = dn * u[0] + de * u[1]
        cross = -dn * u[1] + de * u[0]
        herr = (math.degrees(first.yaw_rad) - heading + 180.0) % 360.0 - 180.0
        sn, se = truth.pos_ned_m[0] - site.centre_ne_m[0], truth.pos_ned_m[1] - site.centre_ne_m[1]
        au = (math.cos(math.radians(site.axis_deg)), math.sin(math.radians(site.axis_deg)))
        on_strip = (abs(sn * au[0] + se * au[1]) <= site.length_m / 2 and
                    abs(-sn * au[1] + se * au[0]) <= site.width_m / 2)
        vs = first.touchdown_speed_mps
        safe = on_strip and vs < 3.0
        await link.close()
        return GlideResult(sc, latency, along, cross, herr, vs, on_strip, safe, laps, excess,
                           len(items), f"touchdown {along:+.1f} m along, {cross:+.1f} m cross")


def run_scenario(sc: GlideScenario) -> GlideResult:
    """Run one scenario on virtual time (deterministic for its seed)."""
    return vtime.run(_run(sc))
