"""Fixed-wing engine-out scenarios through the real app (issue 17), closed loop on virtual time.

A seeded procedural world 1.6 km square at 0.5 m/px (strips of 60 × 15 m are visible at
100–400 m AGL), the sitl plane (TECS model, ArduPilot flavour), a GCS link that takes off
(TAKEOFF mode to ``TKOFF_ALT``, then LOITER) and a companion link running
:class:`companion.app.ForcedLandingApp` with ``vehicle.kind = "fixed_wing"`` from the start.
After 10–20 s of loiter the engine dies (SIM_ENGINE_MUL 0, SIM_ENGINE_FAIL 4 — no text, no mode
change, as on the real ArduPlane); the app detects it, switches the autopilot to gliding, picks
a strip from the synthetic camera, plans, uploads and flies the approach.

Scored (besides the multicopter fields): detection latency (failure → trigger), touchdown
(first ground contact) along / cross-track error from the plan's aim point along its landing
heading, heading error, vertical speed, and the ground truth of what it rolled over:
``touchdown_safe`` = the rectangle from touchdown to the stop point (``ROLL_WIDTH_M`` wide) is
≥ 95 % safe classes and the touchdown slower than 3 m/s vertically.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import dataclasses
import math
import random
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.app import ForcedLandingApp
from companion.camera_source import WorldSource
from companion.config import AppConfig, CameraConfig, LogConfig, SelectionConfig, VehicleConfig
from companion.glide_supervisor import set_camera
from companion.journal import Journal, save_map
from companion.scenario_specs import ScenarioResult
from companion.sim_links import app_links
from companion.statemachine import State
from flight.camera import CameraIntrinsics, Mount
from flight.geodesy import horizontal_m
from flight.params import set_param
from sitl import vtime
from sitl.failures import Failure
from sitl.sim import SimConfig, Simulator
from sitl.vehicle import WindParams
from sitl.world import COARSE_CLASSES, generate_world

ROLL_WIDTH_M = 4.0  # wingspan + margin: the ground the roll-out covers across
SAFE_FRACTION_MIN = 0.95
WORLD_SIZE_M = 1600.0


@dataclass(frozen=True, slots=True)
class GlideCase:
    """height_m AGL of the engine failure [60, 800]; wind_mps [0, 15] (direction seeded)."""

    height_m: float = 150.0
    wind_mps: float = 0.0
    gust_mps: float = 0.0


CASES: dict[str, GlideCase] = {
    "engine_out": GlideCase(150.0, 5.0, 0.5),
    "engine_out_low": GlideCase(100.0, 0.0),
    "engine_out_high": GlideCase(400.0, 10.0, 1.0),
}

_WORLDS: dict[tuple[int, tuple[float, ...]], Any] = {}


def _world(seed: int, home: tuple[float, float, float]) -> Any:
    """The world of a seed centred at ``home`` (lat, lon, ground alt): where the engine fails
    (the plane's loiter after its take-off), so the whole glide is over it."""
    key = (seed, tuple(round(x, 5) for x in home))
    if key not in _WORLDS:
        if len(_WORLDS) >= 2:
            _WORLDS.pop(next(iter(_WORLDS)))
        _WORLDS[key] = generate_world(seed=seed, size_m=(WORLD_SIZE_M, WORLD_SIZE_M),
                                      m_per_px=0.5, origin_lat_deg=home[0],
                                      origin_lon_deg=home[1], ground_alt_amsl_m=home[2],
                                      with_elevation=False)

    return copy.deepcopy(_WORLDS[key])


def app_config(log_dir: Path, camera_wh: tuple[int, int] = (1280, 720)) -> AppConfig:
    """The fixed-wing app configuration of the scenarios (strip + run-out as the footprint)."""
    base = AppConfig()
    fw = base.fixed_wing
    return AppConfig(
        vehicle=VehicleConfig(kind="fixed_wing", footprint_length_m=fw.strip_length_m
                              + fw.runout_m, footprint_width_m=fw.strip_width_m,
                              cruise_speed_mps=fw.best_glide_mps),
        camera=CameraConfig(width_px=camera_wh[0], height_px=camera_wh[1]),
        # more sites than a copter's 5: the glide orders them itself (risk, reach in the
        # wind) and plans the best MAX_STRIPS (a 10 m/s run's five were all upwind)
        selection=SelectionConfig(preselect_hz=0.5, min_agl_m=20.0, max_sites=12),
        log=LogConfig(log_dir=str(log_dir)), fixed_wing=fw)


def _along_cross(aim_ne: tuple[float, float], heading_deg: float,
                 p_ne: tuple[float, float]) -> tuple[float, float]:
    u = (math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg)))
    dn, de = p_ne[0] - aim_ne[0], p_ne[1] - aim_ne[1]
    return dn * u[0] + de * u[1], -dn * u[1] + de * u[0]


async def run_glide_async(res: Any, name: str, autopilot: str, seed: int, log_path: Path,
                          camera_wh: tuple[int, int] = (1280, 720),
                          case: GlideCase | None = None) -> Any:
    """Fill ``res`` (:class:`companion.scenarios.ScenarioResult`) from one run (``case``:
    instead of the named one)."""
    case = case or CASES[name]
    rng = random.Random(seed * 7919 + len(name))
    wind_from = rng.uniform(0.0, 360.0)
    wr = math.radians(wind_from)
    wind = (-case.wind_mps * math.cos(wr), -case.wind_mps * math.sin(wr), 0.0)
    simcfg = SimConfig(autopilot=autopilot, vehicle="plane", plane_model="tecs", seed=seed,
                       wind=WindParams(wind, case.gust_mps, 3.0))
    home = simcfg.home
    world: Any = None
    sim = Simulator(simcfg)
    cfg = app_config(log_path, camera_wh)
    res.notes.append(f"engine out at {case.height_m:g} m AGL, wind {case.wind_mps:g} m/s from "
                     f"{wind_from:.0f} deg")
    journal = Journal(log_path, cfg.log.max_overlays)
    loop = asyncio.get_running_loop()
    app: ForcedLandingApp | None = None
    try:
        async with app_links(sim, autopilot, log_path) as (links, gcs_link, comp_link, gcs, comp):
            intr = CameraIntrinsics.from_fov(camera_wh[0], camera_wh[1], cfg.camera.hfov_deg)

            def pose_fn(_t: float) -> tuple[float, float, float, float, float, float]:
                tr = sim.truth
                return (tr.lat_deg, tr.lon_deg, tr.alt_amsl_m, tr.roll_rad, tr.pitch_rad,
                        tr.yaw_rad)

            def truth() -> dict[str, Any]:
                tr = sim.truth
                return {"lat_deg": tr.lat_deg, "lon_deg": tr.lon_deg, "alt_rel_m": tr.alt_rel_m,
                        "t_sim_s": tr.t_s}

            app = ForcedLandingApp(cfg, comp_link, comp, None, journal, intrinsics=intr,
                                   mount=Mount(), vtime=True, truth_fn=truth)
            app_task = asyncio.create_task(app.run(), name="app")
            await gcs.wait_state(lambda st: st.position is not None and st.home is not None
                                 and bool(st.ekf_ok) and (st.gps_fix or 0) >= 3, 60.0,
                                 "home, EKF ok")
            await set_param(gcs_link, "TKOFF_ALT", case.height_m)
            await gcs.takeoff(case.height_m, wait=False)
            await gcs.wait_state(lambda st: st.mode_raw == 12, 300.0, "loiter at height")
            # the world (and the camera over it) centred where the plane loiters
            tr0 = sim.truth
            world = _world(seed, (tr0.lat_deg, tr0.lon_deg, home[2]))
            set_camera(app, WorldSource(world, intr, Mount(), pose_fn, cfg.camera.latency_s, seed,
                                     render_t_fn=lambda _t: sim.t_s))
            centre = (tr0.lat_deg, tr0.lon_deg)
            await asyncio.sleep(10.0 + 10.0 * rng.random())
            t_fail = loop.time()
            sim.inject(Failure.make("engine", sim.t_s, mul=0.0))
            res.notes.append(f"engine failure at sim t={sim.t_s:.1f} s")
            deadline = loop.time() + 60.0 + case.height_m * 1.2
            stopped_since: float | None = None
            while loop.time() < deadline:
                if app_task.done():
                    res.notes.append("app task ended early")
                    break
                st = app.machine.state
                if st == State.YIELDED:
                    break
                tr = sim.truth
                if tr.on_ground and math.hypot(*tr.vel_ned_mps[:2]) < 0.3:
                    stopped_since = stopped_since or loop.time()
                    if st == State.LANDED or loop.time() - stopped_since > 8.0:
                        break
                else:
                    stopped_since = None
                await asyncio.sleep(0.2)
            app.stop()
            with contextlib.suppress(BaseException):
                await asyncio.wait_for(app_task, 5.0)
            _score(res, app, sim, world, cfg, t_fail, links)
            res.notes.append(f"world centred at the loiter {centre[0]:.6f}, {centre[1]:.6f}")
    finally:
        if world is not None:
            with contextlib.suppress(Exception):
                save_map(world, log_path, 0.0, 0.0, 750.0, m_per_px=2.0)
        journal.write("scenario", loop.time(), result={
            k: v for k, v in dataclasses.asdict(res).items() if k != "statustexts"})
        journal.close()
    return res


def _score(res: Any, app: Any, sim: Any, world: Any, cfg: AppConfig, t_fail: float,
           links: Any) -> None:
    s = app.stats
    res.sim_s = sim.t_s
    res.states = [x[1] for x in s.states]
    res.task_errors = s.task_errors
    res.crashed = s.task_errors > 0
    res.trigger = f"{s.trigger.cause.value}: {s.trigger.detail}" if s.trigger else ""
    res.statustexts = [r["text"] for r in app.journal.records if r.get("kind") == "status"]
    glide: dict[str, Any] = {"touchdown_along_err_m": None, "touchdown_cross_err_m": None,
                             "touchdown_heading_err_deg": None, "detect_latency_s": None,
                             "touchdown_vspeed_mps": None}
    if s.trigger_t_s is not None:
        glide["detect_latency_s"] = round(s.trigger_t_s - t_fail, 3)
        if s.first_command_t_s is not None:
            res.trigger_to_first_command_s = s.first_command_t_s - s.trigger_t_s
    res.first_command = s.first_command
    t_sim_fail = sim.t_s - (app.now() - t_fail)
    first = next((h for h in sim._history if h.on_ground and h.t_s > t_sim_fail), None)
    stop = sim.truth
    sup = app.glide
    if first is not None:
        res.touchdown_lat_deg, res.touchdown_lon_deg = first.lat_deg, first.lon_deg
        res.touchdown_speed_mps = first.touchdown_speed_mps
        glide["touchdown_vspeed_mps"] = round(first.touchdown_speed_mps, 2)
        cls = world.label_at(first.lat_deg, first.lon_deg, first.t_s)
        res.touchdown_class = COARSE_CLASSES.get(cls, str(cls))
        roll = horizontal_m(first.lat_deg, first.lon_deg, stop.lat_deg, stop.lon_deg)
        mid_la, mid_lo = (first.lat_deg + stop.lat_deg) / 2, (first.lon_deg + stop.lon_deg) / 2
        hdg = math.degrees(math.atan2(stop.pos_ned_m[1] - first.pos_ned_m[1],
                                      stop.pos_ned_m[0] - first.pos_ned_m[0]))
        frac = world.labels_in_footprint(mid_la, mid_lo, roll + ROLL_WIDTH_M, ROLL_WIDTH_M,
                                         hdg, stop.t_s).safe_fraction
        res.touchdown_safe_fraction = float(frac)
        res.touchdown_safe = bool(frac >= SAFE_FRACTION_MIN and first.touchdown_speed_mps < 3.0)
        glide["roll_m"] = round(roll, 1)
        aim = sup.aim if sup is not None else None
        if aim is not None and sup.frame is not None:
            t_ne = sup.ne(first.lat_deg, first.lon_deg)
            a_ne = sup.ne(*aim["aim_latlon"])
            res.distance_to_site_m = math.dist(t_ne, a_ne)
            if aim["heading_deg"] is not None:
                al, cr = _along_cross(a_ne, aim["heading_deg"], t_ne)
                herr = (math.degrees(first.yaw_rad) - aim["heading_deg"] + 180.0) % 360 - 180
                glide.update(touchdown_along_err_m=round(al, 2), touchdown_cross_err_m=round(cr, 2),
                             touchdown_heading_err_deg=round(herr, 2))
            res.site = {"id": aim["site_id"], "aim_lat_deg": aim["aim_latlon"][0],
                        "aim_lon_deg": aim["aim_latlon"][1], "heading_deg": aim["heading_deg"]}
    res.glide = glide
    st = app.machine.state
    seen = [x for x in res.states if x not in ("LANDED", "MONITORING")]
    if st == State.YIELDED:
        res.outcome = "yielded"
    elif first is None:
        res.outcome = "timeout"
    elif sup is not None and sup.plan is not None and seen and seen[-1] in ("FINAL", "APPROACH"):
        res.outcome = "landed"
    elif sup is not None and sup.aim is not None and sup.plan is None:
        res.outcome = "straight_ahead"
    else:
        res.outcome = "landed_" + (seen[-1].lower() if seen else "unplanned")
    res.ok = res.outcome == "landed" and bool(res.touchdown_safe) and not res.crashed
    res.commands_after_yield = s.commands_after_yield
    _ = (links, cfg, time)


def run_glide(case: GlideCase, seed: int, autopilot: str = "ardupilot",
              log_dir: str | Path | None = None) -> Any:
    """One run of ``case`` on virtual time (a :class:`companion.scenarios.ScenarioResult`)."""
    res = ScenarioResult("engine_out", autopilot, seed)
    path = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="fl-glide-"))
    path.mkdir(parents=True, exist_ok=True)
    res.log_dir = str(path)
    wall0 = time.perf_counter()
    try:
        vtime.run(run_glide_async(res, "engine_out", autopilot, seed, path, case=case))
    except Exception as e:  # noqa: BLE001 - a broken run is scored, not raised
        res.crashed, res.outcome = True, "error"
        res.notes.append(f"run failed: {type(e).__name__}: {e}")
    res.wall_s = time.perf_counter() - wall0
    return res
