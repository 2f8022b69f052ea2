"""Closed-loop scenario suite (it drives the app, so it lives in ``companion``): the simulator + a synthetic world + the companion app, on
virtual time, seeded, for both autopilot flavours — and its scoring.

Each run: a procedural world (:func:`sitl.world.generate_world`) centred on the SITL home; a
hover point chosen from the ground-truth labels to suit the scenario (mixed terrain with a
safe field in view; nothing safe in view for the search; ...); a *GCS* link (sysid 255) flies
the mission — arm, take off, fly to the hover point — while the *companion* link (245/191)
runs :class:`companion.app.ForcedLandingApp` from the start; the failure is injected at the
hover point; a director task adds the scenario's events (a car parks on the chosen site, the
pilot flips the mode switch mid-reposition, the link drops mid-descent, the camera dies).

Both links hang off the simulated autopilot, which routes packets between them (as ArduPilot
does between its serial ports): the companion sees the GCS heartbeat and a GCS can send
MAV_CMD_USER_1 to the companion.

Outcomes: ``landed`` (on the chosen site, via the descent with re-checks, or — after a thrust
loss — within 2 m of it), ``short_of_site`` (came down on the way), ``fallback`` (landed in
place: search exhausted, camera dead, no position, no reachable site), ``autopilot_landing``,
``secondary`` (parachute / land in place when not controllable), ``yielded``, ``timeout``.

Scores per run (:class:`ScenarioResult`): ``outcome``; ``touchdown_safe`` — the ground-truth
footprint at the *true* touchdown point is ≥ 95 % safe classes at touchdown time (moving
objects included); ``distance_to_site_m`` — touchdown (the vehicle's own estimate, the frame
the site was geolocated and flown in) to the chosen site; ``trigger_to_first_command_s``;
``crashed`` — an app task raised (caught, but counted) or the run itself failed; pilot
override: ``yield_latency_s`` from the mode change being decoded to standing down, and
``commands_after_yield``.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import dataclasses
import logging
import math
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion.app import ForcedLandingApp
from companion.camera_source import WorldSource
from companion.config import AppConfig, CameraConfig, LogConfig, SelectionConfig
from companion.journal import Journal, save_map
from companion.scenario_depth import render_heights, scene_of, score_touchdown, with_depth
from companion.scenario_events import _director, _failure_for, _touchdown_watch, _wait
from companion.scenario_specs import (
    ELEVATION_SCENARIOS,
    SAFE_FRACTION_MIN,
    SCENARIOS,
    ScenarioResult,
    ScenarioSpec,
    spec_of,
    summarise,
)
from companion.sim_links import app_links
from companion.statemachine import State, horizontal_m
from flight.camera import CameraIntrinsics, Mount
from flight.telemetry import FlightMode
from sitl import vtime
from sitl.run_params import RunParams
from sitl.sim import SimConfig, Simulator
from sitl.world import COARSE_CLASSES, SAFE_CLASSES, generate_world
from sitl.worlds import named_world, terrain_fn

log = logging.getLogger(__name__)

__all__ = ["ELEVATION_SCENARIOS", "SAFE_FRACTION_MIN", "SCENARIOS", "ScenarioResult",
           "ScenarioSpec", "choose_hover_point", "run_scenario", "run_scenario_async",
           "run_suite", "save_map", "spec_of", "summarise"]

# ---------------------------------------------------------------------- world + hover point
def _landable_distance(world: Any, footprint_m: float, buffer_m: float, step_m: float = 0.5
                       ) -> tuple[np.ndarray, float]:
    """Distance (m) from every cell of a ``step_m`` grid to the nearest centre of a fully safe
    ``footprint_m + 2·buffer_m`` square; also returns the grid step."""
    import cv2


    k = max(1, int(round(step_m / world.m_per_px)))
    lab = world.labels[::k, ::k]
    safe = np.isin(lab, list(SAFE_CLASSES)).astype(np.uint8)
    side = int(math.ceil((footprint_m + 2 * buffer_m) / (world.m_per_px * k)))
    land = cv2.erode(safe, np.ones((side, side), np.uint8))
    dist = cv2.distanceTransform((1 - land).astype(np.uint8), cv2.DIST_L2, 5)
    return dist * world.m_per_px * k, world.m_per_px * k


def choose_hover_point(world: Any, spec: ScenarioSpec, seed: int, footprint_m: float = 2.0,
                       buffer_m: float = 1.0, where: Callable[[Any, Any], Any] | None = None
                       ) -> tuple[float, float]:
    """(north_m, east_m) from the world origin: 35–110 m out, with the nearest landable
    footprint at a distance in ``spec.site_dist_m`` (seeded choice among the candidates);
    ``where(n, e)``: a boolean mask of the allowed hover points (an elevation scene's)."""
    dist, step = _landable_distance(world, footprint_m, buffer_m)
    h, w = dist.shape
    rows, cols = np.mgrid[0:h, 0:w]
    k = step / world.m_per_px
    n, e = world.px_to_ned(cols * k, rows * k)
    r = np.hypot(n, e)
    lo, hi = spec.site_dist_m
    allowed = where(n, e) if where is not None else True
    ok = (dist >= lo) & (dist <= hi) & (r >= 35) & (r <= 110) & allowed
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        ok = (dist >= lo * 0.5) & (dist <= hi * 1.5) & (r <= 130) & allowed
        idx = np.flatnonzero(ok)
    if idx.size == 0:
        raise RuntimeError(f"world has no hover point for {spec.name}")
    rng = np.random.default_rng(seed * 1009 + len(spec.name))
    i = int(rng.choice(idx))
    return float(n.flat[i]), float(e.flat[i])


_WORLDS: dict[tuple[int, tuple[float, ...]], Any] = {}


def _world(seed: int, home: tuple[float, ...]) -> Any:
    """The procedural world of a seed (generated once per process, ~1.3 s; each run gets its
    own copy: scenarios add moving objects)."""


    key = (seed, tuple(home))
    if key not in _WORLDS:
        if len(_WORLDS) >= 4:
            _WORLDS.pop(next(iter(_WORLDS)))
        _WORLDS[key] = generate_world(seed=seed, origin_lat_deg=home[0],
                                      origin_lon_deg=home[1], ground_alt_amsl_m=home[2],
                                      with_elevation=False)
    return copy.deepcopy(_WORLDS[key])


# ---------------------------------------------------------------------- one run
async def _fly_to(adapter: Any, autopilot: str, lat: float, lon: float, agl_m: float,
                  ground_alt: float) -> None:

    await adapter.wait_state(lambda st: st.position is not None and st.home is not None, 60.0,
                             "position and home")
    if autopilot == "ardupilot":
        await adapter.set_mode(FlightMode.GUIDED)
    await adapter.arm()
    await adapter.takeoff(agl_m)
    await adapter.reposition(lat, lon, ground_alt + agl_m)
    await adapter.wait_arrival(lat, lon, 1.0, 90.0)


async def run_scenario_async(name: str, autopilot: str = "ardupilot", seed: int = 1,
                             log_dir: str | Path | None = None,
                             camera_wh: tuple[int, int] = (1280, 720),
                             world: Any = None,
                             vehicle_config: dict[str, Any] | None = None,
                             params: RunParams | None = None,
                             depth: bool = True,
                             fusion_config: dict[str, Any] | None = None,
                             selection_config: dict[str, Any] | None = None) -> ScenarioResult:
    """One closed-loop run (call under :func:`sitl.vtime.run`); ``vehicle_config``: fields of
    the app's ``[vehicle]`` config to change (an A/B comparison); ``params``: sampled run
    dimensions over the scenario (:class:`sitl.run_params.RunParams`, a campaign's);
    ``depth``: an elevation scenario's vehicle has the DEM of its world (else mono only);
    ``fusion_config``: fields of ``[fusion]`` to change (e.g. ``refine_sites``);
    ``selection_config``: fields of ``[selection]`` to change (e.g. ``surroundings``)."""

    spec = spec_of(name)
    if name in GLIDE_CASES:  # fixed-wing engine out: companion.glide_run
        if autopilot not in spec.autopilots:
            raise ValueError(f"scenario {name}: autopilot {autopilot!r} not simulated; one of "
                             f"{spec.autopilots}")
        return await _glide_scenario(name, autopilot, seed, log_dir, camera_wh)
    rp = params or RunParams()
    if rp.failure_agl_m is not None or rp.max_sim_s is not None:
        spec = dataclasses.replace(spec, hover_agl_m=rp.failure_agl_m or spec.hover_agl_m,
                                   max_sim_s=rp.max_sim_s or spec.max_sim_s)
    wall0 = time.perf_counter()
    res = ScenarioResult(name, autopilot, seed, landing=spec.landing)
    log_path = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix=f"fl-{name}-"))
    log_path.mkdir(parents=True, exist_ok=True)
    res.log_dir = str(log_path)
    loop = asyncio.get_running_loop()


    # a light breeze with gusts (seeded): the landing has something to correct
    simcfg = SimConfig(autopilot=autopilot, seed=seed, wind=rp.wind(seed))
    home = simcfg.home
    scene = scene_of(spec.scene, seed, home) if spec.scene else None
    if scene is not None:  # issue 15: an elevation scene
        world = scene.world
        res.depth = depth
    if world is None:
        wseed = seed if rp.world_seed is None else rp.world_seed
        world = (_world(wseed, home) if rp.world == "procedural"
                 else named_world(rp.world, wseed, home))  # a campaign's named world
    sim = Simulator(simcfg)
    if world.elevation_m is not None:  # a DEM world: the vehicle's ground is its terrain
        sim.terrain_height_m = terrain_fn(world, sim.frame)
    cfg = AppConfig(camera=CameraConfig(width_px=camera_wh[0], height_px=camera_wh[1]),
                    selection=SelectionConfig(preselect_hz=0.5 if spec.preselect else 0.0),
                    log=LogConfig(log_dir=str(log_path)))
    if vehicle_config:
        cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle,
                                                                   **vehicle_config))
    if fusion_config:
        cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, **fusion_config))
    if selection_config:
        cfg = dataclasses.replace(cfg, selection=dataclasses.replace(cfg.selection,
                                                                     **selection_config))
    if scene is not None and depth:
        cfg = with_depth(cfg, world, log_path)
    fp = cfg.vehicle.footprint_length_m
    if scene is not None and scene.hover_ne_m is not None:
        n0, e0 = scene.hover_ne_m
    else:
        n0, e0 = choose_hover_point(world, spec, seed, fp, cfg.selection.buffer_m,
                                    None if scene is None else scene.hover_region)
    hover_lat, hover_lon = (float(x) for x in world.ned_to_latlon(n0, e0))
    res.notes.append(f"hover point {n0:.1f} m N {e0:.1f} m E of home at {spec.hover_agl_m:g} m")

    journal = Journal(log_path, cfg.log.max_overlays)
    app: ForcedLandingApp | None = None
    try:
        async with app_links(sim, autopilot, log_path) as (links, gcs_link, comp_link, gcs, comp):
            intr = CameraIntrinsics.from_fov(camera_wh[0], camera_wh[1], cfg.camera.hfov_deg)
            mount = Mount()

            def pose_fn(_t: float) -> tuple[float, float, float, float, float, float]:
                tr = sim.truth
                return (tr.lat_deg, tr.lon_deg, tr.alt_amsl_m, tr.roll_rad, tr.pitch_rad,
                        tr.yaw_rad)

            camera = WorldSource(world, intr, mount, pose_fn, cfg.camera.latency_s, seed,
                                 render_t_fn=lambda _t: sim.t_s)
            camera.stamp_error_fn = rp.stamp_error(seed)
            if scene is not None:
                render_heights(camera)

            def truth() -> dict[str, Any]:
                tr = sim.truth
                return {"lat_deg": tr.lat_deg, "lon_deg": tr.lon_deg, "alt_rel_m": tr.alt_rel_m,
                        "t_sim_s": tr.t_s}

            app_cfg = cfg
            if name == "autopilot_land":
                # the companion starts late, when the autopilot is already landing
                pass
            app = ForcedLandingApp(app_cfg, comp_link, comp, camera, journal, intrinsics=intr,
                                   mount=mount, vtime=True, truth_fn=truth)
            app_task = None
            if name != "autopilot_land":
                app_task = asyncio.create_task(app.run(), name="app")
            # above the ground at the hover point (= the home's altitude on a flat world)
            await _fly_to(gcs, autopilot, hover_lat, hover_lon, spec.hover_agl_m,
                          world.elevation_at(hover_lat, hover_lon))
            await asyncio.sleep(rp.failure_delay_s)
            t_fail = sim.t_s
            res.notes.append(f"failure at sim t={t_fail:.1f} s")
            fail = _failure_for(name, autopilot, t_fail, sim) + rp.failures(t_fail)
            for f in fail:
                sim.inject(f)
            if name == "camera_dead":
                camera.dead_after_t_s = loop.time()
            if name == "autopilot_land":
                await _wait(lambda: sim.truth.mode_name.upper().endswith("LAND"), 40.0)
                await asyncio.sleep(1.0)
                res.notes.append(f"autopilot in {sim.truth.mode_name} when the app starts")
                app_task = asyncio.create_task(app.run(), name="app")

            director = asyncio.create_task(_director(name, autopilot, app, sim, world, links,
                                                     res))
            events = [asyncio.create_task(rp.events(
                lambda: app is not None and app.machine.state == State.DESCENDING,
                lambda: setattr(camera, "dead_after_t_s", loop.time()), lambda: sim.t_s,
                res.notes))] if rp.combined else []
            touchdown = asyncio.create_task(_touchdown_watch(sim, app))
            deadline = loop.time() + spec.max_sim_s
            while loop.time() < deadline:
                if app_task is not None and app_task.done():
                    res.notes.append("app task ended early")
                    break
                st = app.machine.state
                if st == State.YIELDED and loop.time() - (app.stats.yield_t_s or 0) > 3.0:
                    break
                if touchdown.done() and st in (State.LANDED,) + (
                        (State.AUTOPILOT_LANDING, State.LANDING_IN_PLACE, State.SECONDARY,
                         State.DESCENDING, State.REPOSITIONING, State.FALLBACK)
                        if loop.time() - touchdown.result()[0] > 5.0 else ()):
                    break
                await asyncio.sleep(0.2)
            for t in (director, *events):
                t.cancel()
                with contextlib.suppress(BaseException):
                    await t
            td = touchdown.result() if touchdown.done() else None
            touchdown.cancel()
            app.stop()
            if app_task is not None:
                with contextlib.suppress(BaseException):
                    await asyncio.wait_for(app_task, 5.0)
            res.sim_s = sim.t_s
            # ---- scoring
            s = app.stats
            res.states = [x[1] for x in s.states]
            res.task_errors = s.task_errors
            app_died = (app_task is not None and app_task.done() and not app_task.cancelled()
                        and app_task.exception() is not None)
            res.crashed = s.task_errors > 0 or app_died
            res.trigger = f"{s.trigger.cause.value}: {s.trigger.detail}" if s.trigger else ""
            if s.trigger_t_s is not None and s.first_command_t_s is not None:
                res.trigger_to_first_command_s = s.first_command_t_s - s.trigger_t_s
            if s.trigger_t_s is not None and s.first_reposition_t_s is not None:
                res.trigger_to_reposition_s = s.first_reposition_t_s - s.trigger_t_s
                if s.trigger_wall_s is not None and s.first_command_wall_s is not None:
                    charged = s.charged_at_command_s - s.charged_at_trigger_s
                    res.trigger_to_reposition_real_s = (res.trigger_to_reposition_s - charged
                                                        + s.first_command_wall_s
                                                        - s.trigger_wall_s)
                    if s.first_command == "reposition":
                        res.trigger_to_first_command_s = res.trigger_to_reposition_real_s
            res.first_command = s.first_command
            res.preselected = s.preselected
            res.commands_after_yield = s.commands_after_yield
            if s.pilot_change_t_s is not None and s.yield_t_s is not None:
                res.yield_latency_s = s.yield_t_s - s.pilot_change_t_s
            res.repositions_after_trigger = sum(
                1 for r in journal.records
                if r.get("kind") == "command" and r.get("cmd") == "reposition")
            res.statustexts = [r["text"] for r in journal.records if r.get("kind") == "status"]
            if s.vision_wall_s:
                res.vision_ms_p50 = float(np.median(s.vision_wall_s) * 1e3)
            res.outcome = _outcome(app, td)
            if td is not None:
                t_td, lat, lon, speed = td
                res.touchdown_lat_deg, res.touchdown_lon_deg = lat, lon
                res.touchdown_speed_mps = speed
                cls = world.label_at(lat, lon, sim.t_s)
                res.touchdown_class = COARSE_CLASSES.get(cls, str(cls))
                frac = world.labels_in_footprint(lat, lon, fp, cfg.vehicle.footprint_width_m,
                                                 0.0, t_td).safe_fraction
                res.touchdown_safe_fraction = float(frac)
                res.touchdown_safe = bool(frac >= SAFE_FRACTION_MIN)
                if scene is not None:
                    score_touchdown(res, scene, lat, lon, fp, cfg.vehicle.footprint_width_m,
                                    t_td)
            site = app.machine.site
            tdv = s.touchdown
            if site is not None and res.outcome in ("landed", "short_of_site"):
                res.distance_to_site_m = (
                    horizontal_m(tdv["lat_deg"], tdv["lon_deg"], site.lat_deg, site.lon_deg)
                    if tdv is not None else _est_distance_to_site(app))
                res.site = {"rank": site.rank, "class": site.class_name,
                            "lat_deg": site.lat_deg, "lon_deg": site.lon_deg}
            res.ok = spec.survived(res.outcome, seed, rp != RunParams()) and not res.crashed
            if s.pilot_change_t_s is not None:  # on the wire: what the vehicle received
                res.commands_after_yield = max(res.commands_after_yield, sum(
                    1 for t, _ in links.comp_commands if t > s.pilot_change_t_s))
            if name in ("pilot_override", "pilot_after_rc_failsafe"):
                res.ok = res.ok and res.commands_after_yield == 0 and (
                    res.yield_latency_s is not None
                    and res.yield_latency_s <= 1.0 / cfg.autopilot.control_hz + 1e-6)
            if name == "gps_loss":
                fights = [r for r in journal.records
                          if r.get("kind") == "command" and r.get("cmd") == "reposition"]
                res.ok = res.ok and not fights
                if fights:
                    res.notes.append(f"{len(fights)} repositions sent without a position")
            if spec.landing and res.outcome == "landed":
                res.ok = res.ok and bool(res.touchdown_safe)
    except Exception as e:  # noqa: BLE001 - a broken run is scored as a crash, not raised
        res.crashed = True
        res.outcome = "error"
        res.notes.append(f"run failed: {type(e).__name__}: {e}")
        res.notes.append(traceback.format_exc(limit=6))
        log.exception("scenario %s/%s failed", name, autopilot)
        if app is not None:
            app.stop()
    finally:
        with contextlib.suppress(Exception):
            save_map(world, log_path, n0, e0, 70.0)
        journal.write("scenario", loop.time(), result={k: v for k, v in
                                                       dataclasses.asdict(res).items()
                                                       if k not in ("statustexts",)})
        journal.close()
    res.wall_s = time.perf_counter() - wall0
    return res


def _est_distance_to_site(app: Any) -> float | None:

    site, p = app.machine.site, app.tracker.state.position
    if site is None or p is None:
        return None
    return horizontal_m(p.lat_deg, p.lon_deg, site.lat_deg, site.lon_deg)


def _outcome(app: Any, td: Any) -> str:

    st = app.machine.state
    if st == State.YIELDED:
        return "yielded"
    seen = [x[1] for x in app.stats.states]
    if st == State.LANDED or td is not None:
        via = [s for s in seen if s not in ("LANDED", "MONITORING")]
        last = via[-1] if via else ""
        if last == "DESCENDING":
            return "landed"
        if last == "REPOSITIONING":
            # came down on the way (thrust loss): at the site or short of it
            d = _est_distance_to_site(app)
            return "landed" if d is not None and d <= 2.0 else "short_of_site"
        if last == "LANDING_IN_PLACE":
            return "fallback"
        if last == "AUTOPILOT_LANDING":
            return "autopilot_landing"
        if last == "SECONDARY":
            return "secondary"
        return "landed_" + last.lower() if last else "landed"
    return "timeout"


def run_scenario(name: str, autopilot: str = "ardupilot", seed: int = 1,
                 log_dir: str | Path | None = None,
                 camera_wh: tuple[int, int] = (1280, 720),
                 vehicle_config: dict[str, Any] | None = None,
                 params: RunParams | None = None, depth: bool = True,
                 fusion_config: dict[str, Any] | None = None,
                 selection_config: dict[str, Any] | None = None) -> ScenarioResult:
    """One run on virtual time (synchronous wrapper)."""

    return vtime.run(run_scenario_async(name, autopilot, seed, log_dir, camera_wh,
                                        vehicle_config=vehicle_config, params=params,
                                        depth=depth, fusion_config=fusion_config,
                                        selection_config=selection_config))


def run_suite(names: list[str] | None = None, autopilots: tuple[str, ...] = ("ardupilot", "px4"),
              seeds: tuple[int, ...] = (1,), log_root: str | Path | None = None,
              camera_wh: tuple[int, int] = (1280, 720)) -> list[ScenarioResult]:
    out = []
    for seed in seeds:
        for name in names or list(SCENARIOS):
            for ap in autopilots:
                if ap not in SCENARIOS[name].autopilots:
                    continue
                d = Path(log_root) / f"{name}-{ap}-{seed}" if log_root else None
                out.append(run_scenario(name, ap, seed, d, camera_wh))
    return out


# ---------------------------------------------------------------------- fixed-wing engine out
from companion.glide_run import CASES as GLIDE_CASES  # noqa: E402
from companion.glide_run import run_glide_async  # noqa: E402


async def _glide_scenario(name: str, autopilot: str, seed: int, log_dir: str | Path | None,
                          camera_wh: tuple[int, int]) -> ScenarioResult:
    wall0 = time.perf_counter()
    res = ScenarioResult(name, autopilot, seed)
    log_path = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix=f"fl-{name}-"))
    log_path.mkdir(parents=True, exist_ok=True)
    res.log_dir = str(log_path)
    try:
        await run_glide_async(res, name, autopilot, seed, log_path, camera_wh)
    except Exception as e:  # noqa: BLE001 - a broken run is scored as a crash, not raised
        res.crashed, res.outcome = True, "error"
        res.notes.append(f"run failed: {type(e).__name__}: {e}")
        res.notes.append(traceback.format_exc(limit=6))
        log.exception("scenario %s/%s failed", name, autopilot)
    res.wall_s = time.perf_counter() - wall0
    return res
