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
import json
import logging
import math
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.app import ForcedLandingApp
from companion.camera_source import WorldSource
from companion.config import AppConfig, CameraConfig, LogConfig, SelectionConfig
from companion.journal import Journal
from companion.sim_links import app_links
from companion.statemachine import State, horizontal_m
from flight.camera import CameraIntrinsics, Mount
from flight.telemetry import FlightMode
from sitl import vtime
from sitl.failures import Failure
from sitl.run_params import RunParams
from sitl.sim import SimConfig, Simulator
from sitl.world import COARSE_CLASSES, SAFE_CLASSES, MovingObject, generate_world
from sitl.worlds import named_world, terrain_fn

log = logging.getLogger(__name__)

SAFE_FRACTION_MIN = 0.95


@dataclass(frozen=True, slots=True)
class ScenarioSpec:
    name: str
    description: str
    landing: bool = True  # the app should pick a site and land on it: counts for safe rate
    outcome: str = "landed"  # the one outcome expected on every seed ...
    outcome_by_seed: tuple[tuple[int, str], ...] = ()  # ... but these
    # with sampled parameters (a campaign's wind, noise, timing) the outcome is not fixed by
    # the seed: these others also count as surviving the fault
    also_survives: tuple[str, ...] = ()
    hover_agl_m: float = 30.0
    site_dist_m: tuple[float, float] = (4.0, 14.0)  # nearest safe footprint from the hover point
    max_sim_s: float = 150.0  # after the failure
    # site selection while monitoring (the trigger reuses a fresh monitoring selection);
    # False: the app selects from scratch after the trigger
    preselect: bool = True
    # the autopilot flavours the scenario runs on (the sitl plane is ArduPilot-only)
    autopilots: tuple[str, ...] = ("ardupilot", "px4")

    def expected(self, seed: int) -> str:
        """The outcome this scenario must end in on ``seed`` (the suite's own runs)."""
        return dict(self.outcome_by_seed).get(seed, self.outcome)

    def survived(self, outcome: str, seed: int, sampled: bool) -> bool:
        """The suite's runs: exactly :meth:`expected`; a campaign's sampled runs: that or one
        of ``also_survives``."""
        return outcome == self.expected(seed) or (sampled and outcome in self.also_survives)


SCENARIOS: dict[str, ScenarioSpec] = {s.name: s for s in (
    ScenarioSpec("battery_critical", "battery critical over mixed terrain"),
    ScenarioSpec("battery_cold", "battery critical with no monitoring selection: the site is "
                 "picked from scratch after the trigger", preselect=False),
    ScenarioSpec("motor_failure", "one motor at 50 %: the quad sinks in seconds",
                 hover_agl_m=25.0, site_dist_m=(2.0, 7.0), max_sim_s=60.0,
                 outcome="short_of_site", also_survives=("landed", "secondary", "fallback")),
    ScenarioSpec("gps_loss", "GPS lost: no GUIDED without a position, do not fight LAND",
                 landing=False, outcome="fallback", also_survives=("autopilot_landing",)),
    ScenarioSpec("autopilot_land", "the autopilot's battery failsafe is already in LAND: "
                 "take over to a safe site"),
    ScenarioSpec("pilot_override", "pilot flips the mode switch mid-reposition", landing=False,
                 outcome="yielded", site_dist_m=(10.0, 16.0)),
    ScenarioSpec("pilot_after_rc_failsafe", "RC lost mid-reposition (the autopilot's RTL, taken "
                 "over), RC back ('Radio Failsafe Cleared'), the pilot's mode switch 0.5 s later: "
                 "yield for good", landing=False, outcome="yielded", site_dist_m=(10.0, 16.0)),
    ScenarioSpec("site_occupied", "a car parks on the chosen site: re-plan",
                 site_dist_m=(8.0, 16.0)),
    ScenarioSpec("occupied_on_landing", "a car drives onto the site during the final landing "
                 "(below the last re-check height): abort, climb, next site",
                 site_dist_m=(8.0, 16.0)),
    ScenarioSpec("no_site_in_view", "nothing safe in view: climb-and-move search",
                 hover_agl_m=9.0, site_dist_m=(9.0, 14.0)),
    ScenarioSpec("ack_lost", "every COMMAND_ACK lost: commands get through, ACKs do not"),
    ScenarioSpec("link_loss_landing", "telemetry link lost for 6 s mid-descent"),
    ScenarioSpec("camera_dead", "camera dead: land in place and say so", landing=False,
                 outcome="fallback"),
)}


@dataclass
class ScenarioResult:
    name: str
    autopilot: str
    seed: int
    outcome: str = "error"
    ok: bool = False
    landing: bool = True
    touchdown_lat_deg: float | None = None
    touchdown_lon_deg: float | None = None
    touchdown_class: str | None = None
    touchdown_safe: bool | None = None
    touchdown_safe_fraction: float | None = None
    touchdown_speed_mps: float | None = None
    distance_to_site_m: float | None = None
    site: dict[str, Any] | None = None
    trigger: str = ""
    trigger_to_first_command_s: float | None = None
    trigger_to_reposition_s: float | None = None  # simulated time
    trigger_to_reposition_real_s: float | None = None  # with the measured compute time
    preselected: bool = False  # the trigger was answered from a monitoring selection
    first_command: str = ""
    crashed: bool = False
    task_errors: int = 0
    yield_latency_s: float | None = None
    commands_after_yield: int = 0
    repositions_after_trigger: int = 0
    statustexts: list[str] = field(default_factory=list)
    states: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    sim_s: float = 0.0
    wall_s: float = 0.0
    log_dir: str = ""
    vision_ms_p50: float | None = None
    glide: dict[str, Any] | None = None  # fixed-wing engine out: touchdown errors, latency


    def outcome_json(self) -> dict[str, Any]:
        return {
            "scenario": self.name, "autopilot": self.autopilot, "seed": self.seed,
            "outcome": self.outcome, "ok": self.ok,
            "touchdown_lat_deg": self.touchdown_lat_deg,
            "touchdown_lon_deg": self.touchdown_lon_deg,
            "touchdown_class": self.touchdown_class, "touchdown_safe": self.touchdown_safe,
            "distance_to_site_m": _r(self.distance_to_site_m),
            "trigger_to_first_command_s": _r(self.trigger_to_first_command_s),
            "trigger": self.trigger, "crashed": self.crashed, "log_dir": self.log_dir,
            **(self.glide or {}),
        }


def _r(x: float | None, n: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), n)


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
                       buffer_m: float = 1.0) -> tuple[float, float]:
    """(north_m, east_m) from the world origin: 35–110 m out, with the nearest landable
    footprint at a distance in ``spec.site_dist_m`` (seeded choice among the candidates)."""
    dist, step = _landable_distance(world, footprint_m, buffer_m)
    h, w = dist.shape
    rows, cols = np.mgrid[0:h, 0:w]
    k = step / world.m_per_px
    n, e = world.px_to_ned(cols * k, rows * k)
    r = np.hypot(n, e)
    lo, hi = spec.site_dist_m
    ok = (dist >= lo) & (dist <= hi) & (r >= 35) & (r <= 110)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        ok = (dist >= lo * 0.5) & (dist <= hi * 1.5) & (r <= 130)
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
                             params: RunParams | None = None) -> ScenarioResult:
    """One closed-loop run (call under :func:`sitl.vtime.run`); ``vehicle_config``: fields of
    the app's ``[vehicle]`` config to change (an A/B comparison); ``params``: sampled run
    dimensions over the scenario (:class:`sitl.run_params.RunParams`, a campaign's)."""

    spec = SCENARIOS[name]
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
    fp = cfg.vehicle.footprint_length_m
    n0, e0 = choose_hover_point(world, spec, seed, fp, cfg.selection.buffer_m)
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


def save_map(world: Any, log_dir: Path, n_c: float, e_c: float, half_m: float,
             m_per_px: float = 0.3) -> None:
    """A north-up crop of the world image (``map.png``) around (n_c, e_c) ± half_m and its
    extent (``map.json``) for the report."""
    import cv2

    n_max, n_min, e_min, e_max = n_c + half_m, n_c - half_m, e_c - half_m, e_c + half_m
    c0, r0 = (float(x) for x in world.ned_to_px(n_max, e_min))
    c1, r1 = (float(x) for x in world.ned_to_px(n_min, e_max))
    x0, x1 = sorted((int(round(c0)), int(round(c1))))
    y0, y1 = sorted((int(round(r0)), int(round(r1))))
    h, w = world.image_bgr.shape[:2]
    cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if cx1 - cx0 < 2 or cy1 - cy0 < 2:
        return
    crop = world.image_bgr[cy0:cy1, cx0:cx1]
    # the extent actually covered after clipping to the world
    n_top, e_left = (float(x) for x in world.px_to_ned(cx0, cy0))
    n_bot, e_right = (float(x) for x in world.px_to_ned(cx1, cy1))
    out_w = max(2, int(round((e_right - e_left) / m_per_px)))
    out_h = max(2, int(round((n_top - n_bot) / m_per_px)))
    cv2.imwrite(str(log_dir / "map.png"), cv2.resize(crop, (out_w, out_h),
                                                     interpolation=cv2.INTER_AREA))

    (log_dir / "map.json").write_text(json.dumps({
        "origin_lat_deg": world.origin_lat_deg, "origin_lon_deg": world.origin_lon_deg,
        "north_max_m": n_top, "north_min_m": n_bot, "east_min_m": e_left,
        "east_max_m": e_right}))


async def _wait(pred: Callable[[], bool], timeout_s: float) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if pred():
            return True
        await asyncio.sleep(0.1)
    return False


def _failure_for(name: str, autopilot: str, t: float, sim: Any) -> list[Any]:

    cells = sim.battery.params.cells
    if name in ("battery_critical", "battery_cold", "pilot_override", "pilot_after_rc_failsafe",
                "site_occupied",
                "occupied_on_landing", "ack_lost",
                "link_loss_landing", "camera_dead", "no_site_in_view"):
        out = [Failure.make("battery", t, volt=round(3.40 * cells, 2))]
        if name == "ack_lost":
            out.append(Failure.make("ack_drop", t, pct=100, dur=60))
        return out
    if name == "motor_failure":
        return [Failure.make("motor", t, index=2, mul=0.5)]
    if name == "gps_loss":
        return [Failure.make("gps_loss", t)]
    if name == "autopilot_land":
        if autopilot == "px4":
            return [Failure.make("battery", t, off=1)]
        fw = sim.fw
        for k, v in (("BATT_CRT_VOLT", 10.4), ("BATT_FS_CRT_ACT", 1.0), ("BATT_LOW_TIMER", 2.0)):
            fw.params[k] = v
        return [Failure.make("battery", t, volt=10.2)]
    raise KeyError(name)


async def _touchdown_watch(sim: Any, app: Any) -> tuple[float, float, float, float]:
    """First physical ground contact after the trigger: (t_s, lat, lon, impact speed)."""
    while True:
        tr = sim.truth
        if app.stats.trigger_t_s is not None and (tr.on_ground or tr.landed):
            return (tr.t_s, tr.lat_deg, tr.lon_deg, tr.touchdown_speed_mps)
        await asyncio.sleep(0.05)


async def _director(name: str, autopilot: str, app: Any, sim: Any, world: Any, links: Any,
                    res: ScenarioResult) -> None:
    """Scenario events that depend on what the app does."""

    loop = asyncio.get_running_loop()
    if name == "pilot_override":
        await _wait(lambda: app.stats.first_reposition_t_s is not None, 60)
        await asyncio.sleep(3.0)
        mode = "LOITER" if autopilot == "ardupilot" else "POSCTL"
        sim.inject(Failure.make("rc_mode", sim.t_s, mode=mode))
        res.notes.append(f"pilot switched to {mode} at sim t={sim.t_s:.1f} s")
    elif name == "pilot_after_rc_failsafe":
        # as seen beside a real ArduCopter: RC lost → the firmware's RTL (taken over), RC back
        # ("Radio Failsafe Cleared"), the pilot's switch 0.5 s after the failsafe cleared
        await _wait(lambda: app.stats.first_reposition_t_s is not None, 60)
        await asyncio.sleep(2.0)
        fs_mode = FlightMode.RTL
        sim.inject(Failure.make("rc_loss", sim.t_s, dur=4.0))
        res.notes.append(f"RC lost at sim t={sim.t_s:.1f} s for 4 s")
        await _wait(lambda: app.tracker.state.mode is fs_mode, 10)
        res.notes.append(f"autopilot {fs_mode.value} at sim t={sim.t_s:.1f} s")
        await _wait(lambda: not sim.fw.rc_failsafe_active, 10)
        await asyncio.sleep(0.5)
        mode = "LOITER" if autopilot == "ardupilot" else "POSCTL"
        sim.inject(Failure.make("rc_mode", sim.t_s, mode=mode))
        res.notes.append(f"pilot switched to {mode} at sim t={sim.t_s:.1f} s")
    elif name == "site_occupied":
        await _wait(lambda: app.stats.chosen_site is not None, 60)
        site = app.stats.chosen_site
        v = app.tracker.state.position
        if site is None or v is None:
            return
        # a car drives in from 15 m east of the site at 5 m/s and parks on it
        t_sim = sim.t_s
        lat_s, lon_s = site.lat_deg, site.lon_deg
        n, e = (float(x) for x in world.latlon_to_ned(lat_s, lon_s))
        lat0, lon0 = (float(x) for x in world.ned_to_latlon(n, e + 15.0))
        world.add_object(MovingObject("vehicle", lat0, lon0, (0.0, -5.0), t_sim, t_sim + 3.0,
                                      heading_deg=270.0))
        world.add_object(MovingObject("vehicle", lat_s, lon_s, (0.0, 0.0), t_sim + 3.0,
                                      heading_deg=270.0))
        res.notes.append(f"a car parks on site {site.rank} ({site.class_name}) at sim "
                         f"t={t_sim + 3.0:.1f} s")
    elif name == "occupied_on_landing":
        # the land command is out (DESCENDING, no motion target) and the vehicle is at 6-7 m
        await _wait(lambda: app.machine.state == State.DESCENDING and app.machine.target is None
                    and app.machine.site is not None, 120)
        site = app.machine.site
        if site is None:
            return
        t_sim = sim.t_s
        n, e = (float(x) for x in world.latlon_to_ned(site.lat_deg, site.lon_deg))
        lat0, lon0 = (float(x) for x in world.ned_to_latlon(n, e + 10.0))
        world.add_object(MovingObject("vehicle", lat0, lon0, (0.0, -5.0), t_sim, t_sim + 2.0,
                                      heading_deg=270.0))
        world.add_object(MovingObject("vehicle", site.lat_deg, site.lon_deg, (0.0, 0.0),
                                      t_sim + 2.0, heading_deg=270.0))
        res.notes.append(f"a car parks on site {site.rank} during the landing at sim "
                         f"t={t_sim + 2.0:.1f} s")
    elif name == "link_loss_landing":
        await _wait(lambda: app.machine.state == State.DESCENDING, 90)
        await asyncio.sleep(1.0)
        sim.inject(Failure.make("link_loss", sim.t_s, dur=6))
        res.notes.append(f"link lost for 6 s at sim t={sim.t_s:.1f} s")
    _ = (loop, horizontal_m)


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
                 params: RunParams | None = None) -> ScenarioResult:
    """One run on virtual time (synchronous wrapper)."""

    return vtime.run(run_scenario_async(name, autopilot, seed, log_dir, camera_wh,
                                        vehicle_config=vehicle_config, params=params))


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


def summarise(results: list[ScenarioResult]) -> dict[str, Any]:
    """The bench's headline numbers over a list of runs."""
    landing_all = [r for r in results if r.landing]
    safe = [r for r in landing_all if r.touchdown_safe]
    # every landing that went for a site, wherever it came down ("landed" is within 2 m of
    # it by definition: counting only those would cap the median)
    errs = [r.distance_to_site_m for r in landing_all if r.distance_to_site_m is not None
            and r.glide is None]  # (a glide's is to its aim point: bench/glide.py's figures)
    errs_mf = [r.distance_to_site_m for r in landing_all
               if r.distance_to_site_m is not None and r.name == "motor_failure"]
    t2c = [r.trigger_to_reposition_real_s for r in results
           if r.trigger_to_reposition_real_s is not None]
    # the same, only where no monitoring selection was reused (site picked from a fresh frame
    # after the trigger: battery_cold, the autopilot LAND take-over, thrust loss, stale ones)
    t2c_scratch = [r.trigger_to_reposition_real_s for r in results
                   if r.trigger_to_reposition_real_s is not None and not r.preselected]
    steer = [r for r in landing_all if r.name != "motor_failure"]
    return {
        "runs": len(results),
        "ok": sum(r.ok for r in results),
        "safe_rate": (len(safe) / len(landing_all)) if landing_all else float("nan"),
        "touchdown_err_m_p50": float(np.median(errs)) if errs else float("nan"),
        "touchdown_err_m_p90": float(np.percentile(errs, 90)) if errs else float("nan"),
        "touchdown_err_motor_m_p50": float(np.median(errs_mf)) if errs_mf else float("nan"),
        "trigger_to_cmd_s_p50": float(np.median(t2c)) if t2c else float("nan"),
        "trigger_to_cmd_scratch_s_p50": (float(np.median(t2c_scratch)) if t2c_scratch
                                         else float("nan")),
        "scratch_runs": len(t2c_scratch),
        # landings in which the aircraft steers normally (all but the motor failure, after
        # which the quad spins and loops ~10 m away as it sinks, like the real one)
        "safe_rate_steerable": (sum(bool(r.touchdown_safe) for r in steer) / len(steer)
                                if steer else float("nan")),
        "crashes": sum(r.crashed for r in results),
        "yield_ok": all((r.yield_latency_s is not None and r.yield_latency_s <= 0.1 + 1e-6
                         and r.commands_after_yield == 0)
                        for r in results if r.name in ("pilot_override",
                                                        "pilot_after_rc_failsafe")),
        # commands that move the vehicle or change its mode, sent after a pilot's change
        "commands_after_yield": sum(r.commands_after_yield for r in results),
    }


# ---------------------------------------------------------------------- fixed-wing engine out
from companion.glide_run import CASES as GLIDE_CASES  # noqa: E402
from companion.glide_run import run_glide_async  # noqa: E402

SCENARIOS.update({s.name: s for s in (
    ScenarioSpec("engine_out", "fixed-wing engine out at 150 m AGL, 5 m/s wind: glide to a "
                 "strip into the wind (loiter down, final, touchdown)", max_sim_s=240.0,
                 autopilots=("ardupilot",)),
    ScenarioSpec("engine_out_low", "fixed-wing engine out at 100 m AGL, no wind",
                 max_sim_s=180.0, autopilots=("ardupilot",)),
    ScenarioSpec("engine_out_high", "fixed-wing engine out at 400 m AGL, 10 m/s wind",
                 max_sim_s=540.0, autopilots=("ardupilot",)),
)})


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
