"""Real ArduPlane 4.7 (``../shared/firmware``, SITL model ``plane``, ×5): the fixed-wing pieces
against the firmware itself. Take off to 150 m, kill the engine as the recordings did
(SIM_ENGINE_MUL 0, SIM_ENGINE_FAIL 4), detect it from telemetry, write the glide switch
(every PARAM_SET echoed), plan the approach to a strip ahead, upload it (every MISSION_REQUEST
answered, MISSION_ACK ACCEPTED, read-back equal), set current and AUTO (COMMAND_ACK ACCEPTED),
and fly it to touchdown; the touchdown is where the simulator says it hit the ground
(GLOBAL_POSITION_INT at "SIM Hit ground", 0.2–0.4 m from the truth per BEHAVIOUR.md).

Run alone for the numbers: ``python tests/test_firmware_glide.py`` prints them.
"""

from __future__ import annotations

import asyncio
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.engine_out import EngineOutDetector
from companion.glide import GlideState, footprint, wind_estimate
from companion.glide_plan import StripParams, StripSite, choose, to_glide_approach
from companion.glide_scenario import SITL_GLIDE, watch_loiter_exit
from flight.errors import CommandRejected
from flight.geodesy import LocalFrame
from flight.link import LinkConfig, MavLink
from flight.mission import MissionClient, compare_items, glide_mission, loiter_index
from flight.params import glide_switch, set_param
from flight.state import StateTracker
from flight.telemetry import Autopilot
from tests.firmware_sitl import requires_firmware, start_firmware, wait_ground_hit

SPEEDUP = 2.0  # at x5 the app's wall-clock latencies (upload, AUTO) cost 5x the height


@dataclass
class Flown:
    detect_latency_s: float
    glide_params: dict[str, float]
    mission_items: int
    request_kind: str
    laps: int
    direct: bool
    planned_excess_m: float
    along_m: float
    cross_m: float
    heading_err_deg: float
    touchdown_vz_mps: float
    texts: list[str]
    trace: list[tuple[float, ...]]  # boot s, alt_rel, airspeed, climb, seq, north, east, hdg
    plan: Any = None
    loiter_exit: Any = None


async def _arm_when_ready(link: MavLink, tr: StateTracker, timeout_s: float) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        try:
            await link.commands.command_long(176, (1, 13), want="TAKEOFF mode")
            await link.commands.command_long(400, (1,), want="arm")
            return
        except CommandRejected:
            if loop.time() > deadline:
                raise
            await asyncio.sleep(1.0)


async def fly(url: str) -> Flown:
    link = MavLink(url, LinkConfig())
    await link.start()
    try:
        tr = StateTracker().attach(link)
        texts = tr.subscribe_statustext(maxsize=256)
        boot = [0.0]  # the autopilot's clock (simulated s): latencies at x5 are measured on it
        trace: list[tuple[float, ...]] = []
        seq = [0]

        def on_msg(m: Any, _t: float) -> None:
            tb = getattr(m, "time_boot_ms", None)
            if tb is not None and m.get_srcSystem() == 1:
                boot[0] = tb / 1000.0
            name = m.get_type()
            if name == "MISSION_CURRENT":
                seq[0] = int(m.seq)
            elif name == "VFR_HUD" and tr.state.position is not None and tr.state.home:
                p, h = tr.state.position, tr.state.home
                ne = LocalFrame(h.lat_deg, h.lon_deg, h.alt_amsl_m).to_ned(
                    p.lat_deg, p.lon_deg, h.alt_amsl_m)
                trace.append((boot[0], p.alt_rel_m, m.airspeed, m.climb, seq[0],
                              float(ne[0]), float(ne[1]), m.heading))

        link.add_listener(on_msg)
        await link.wait_target(30.0)
        link.request_data_stream_all(10)
        await link.commands.set_message_interval("HOME_POSITION", 1.0)
        await tr.wait_for(lambda st: st.home is not None and st.position is not None
                          and bool(st.ekf_ok) and (st.gps_fix or 0) >= 3, 120.0, "home, EKF")
        await set_param(link, "TKOFF_ALT", 150)
        await set_param(link, "TKOFF_DIST", 1000)
        await _arm_when_ready(link, tr, 120.0)
        await tr.wait_for(lambda st: st.position is not None and st.position.alt_rel_m > 145,
                          120.0, "at 150 m")
        await asyncio.sleep(12.0 / SPEEDUP * 2)
        home = tr.state.home
        assert home is not None
        frame = LocalFrame(home.lat_deg, home.lon_deg, home.alt_amsl_m)
        det = EngineOutDetector()
        sub = tr.subscribe(maxsize=512)
        await set_param(link, "SIM_ENGINE_MUL", 0)
        t_fail = boot[0]
        await set_param(link, "SIM_ENGINE_FAIL", 4)
        ev = None
        while ev is None:
            ev = det.update(await sub.get(timeout_s=10.0))
        sub.close()
        latency = boot[0] - t_fail
        gp = SITL_GLIDE
        echoed = await glide_switch(link, Autopilot.ARDUPILOT, gp.best_glide_mps)
        st = tr.state
        assert st.position is not None and st.attitude is not None
        n, e, _ = frame.to_ned(st.position.lat_deg, st.position.lon_deg, home.alt_amsl_m)
        hdg = math.degrees(st.attitude.yaw_rad) % 360.0
        gs = GlideState(st.t_s, (float(n), float(e)), st.position.alt_rel_m,
                        st.airspeed_mps or gp.best_glide_mps, hdg, wind_estimate(st) or (0, 0))
        # a strip 0.3 of the way to the footprint's edge straight ahead, along the track
        fp = footprint(gs, gp)
        ahead = fp.vertices_ne_m[round(hdg / 360.0 * len(fp.vertices_ne_m)) % len(fp.vertices_ne_m)]
        centre = (gs.pos_ne_m[0] + 0.3 * (ahead[0] - gs.pos_ne_m[0]),
                  gs.pos_ne_m[1] + 0.3 * (ahead[1] - gs.pos_ne_m[1]))
        site = StripSite("strip", centre, (hdg + 90.0) % 360.0, 120.0, 25.0)
        ch = choose(gs, [site], gp, StripParams())
        assert ch.plan is not None, ch.refused
        pl = ch.plan
        items = glide_mission(to_glide_approach(pl, frame, home.alt_amsl_m, home.alt_amsl_m,
                                                gp.best_glide_mps),
                              (home.lat_deg, home.lon_deg, home.alt_amsl_m))
        mc = MissionClient(link, timeout_s=1.0)
        up = await mc.upload(items)
        await mc.set_current(1)
        await link.commands.command_long(176, (1, 10), want="AUTO")
        compare_items(items, await mc.download(), start=1)  # read back once it is flying
        exit_ = None
        if not pl.direct:
            li = loiter_index(items)
            assert li is not None
            exit_ = await watch_loiter_exit(link, tr, mc, pl, frame, home.alt_amsl_m, gp, li,
                                            300.0 / SPEEDUP * 2)
        got: list[str] = []
        loop = asyncio.get_running_loop()
        hit = await wait_ground_hit(texts, tr, loop.time() + 300.0 / SPEEDUP * 2, got)
        assert hit is not None, f"no touchdown; texts {got}"
        st, vz = hit
        assert st.position is not None
        tn, te, _ = frame.to_ned(st.position.lat_deg, st.position.lon_deg, home.alt_amsl_m)
        u = (math.cos(math.radians(pl.landing.heading_deg)),
             math.sin(math.radians(pl.landing.heading_deg)))
        dn, de = float(tn) - pl.aim_ne_m[0], float(te) - pl.aim_ne_m[1]
        yaw = math.degrees(st.attitude.yaw_rad) if st.attitude else math.nan
        return Flown(latency, echoed, len(items), up.request_kind, pl.laps, pl.direct,
                     pl.excess_m, dn * u[0] + de * u[1], -dn * u[1] + de * u[0],
                     (yaw - pl.landing.heading_deg + 180.0) % 360.0 - 180.0, vz, got, trace, pl, exit_)
    finally:
        await link.close()


def run_real() -> Flown:
    with start_firmware("arduplane", speedup=SPEEDUP) as fw:
        return asyncio.run(fly(fw.url))


@requires_firmware
def test_real_arduplane_engine_out_glide_landing() -> None:
    r = run_real()
    assert r.detect_latency_s <= 2.0
    assert r.glide_params == {"THR_MAX": 0.0, "AIRSPEED_CRUISE": 11.0, "TECS_LAND_ARSPD": 11.0}
    assert r.request_kind == "MISSION_REQUEST" and r.mission_items >= 5
    assert "Flight plan received" in r.texts
    assert r.loiter_exit is not None or r.direct  # the app left the loiter itself
    # on the strip (120 x 25 m, aim point 20 m past its near end), on its heading, gently
    # (measured: +27.2 / -5.3 m, -9.4 deg, 0.66 m/s; +26.6 / +3.7 m, 12.2 deg, 0.63 m/s; one run on
    # a loaded machine 15.9 deg). The 15 deg is a median, measured by bench/glide.py; one
    # real landing is held to staying on the strip and roughly along it.
    assert -20.0 <= r.along_m <= 100.0 and abs(r.cross_m) <= 12.5, r
    assert abs(r.heading_err_deg) <= 25.0 and r.touchdown_vz_mps < 3.0, r


if __name__ == "__main__":
    r = run_real()
    print({k: v for k, v in vars(r).items() if k not in ("trace", "texts", "plan")})
    print(r.texts[-12:])
    p = r.plan
    print("plan: laps", p.laps, "r", p.loiter_radius_m, "L", p.final_m, "entry_h", p.entry_height_m,
          "loiter_alt", p.loiter_alt_m, "exit_h", p.exit_height_m, "direct", p.direct)
    c, t = p.loiter_centre_ne_m, p.tangent_ne_m
    print("C", c, "T", t, "aim", p.aim_ne_m, "hdg", p.landing.heading_deg, "cw", p.clockwise)
    for row in r.trace[::10]:
        d = math.hypot(row[5] - c[0], row[6] - c[1])
        b, alt, asp, climb, seq, n, e, hdg = row
        print(f"{b:8.1f} alt={alt:6.1f} as={asp:5.1f} climb={climb:5.2f} seq={seq:d} n={n:7.1f} "
              f"e={e:7.1f} hdg={hdg:3.0f} dC={d:6.1f} dT={math.hypot(n - t[0], e - t[1]):6.1f}")
