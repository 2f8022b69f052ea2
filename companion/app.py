"""The companion app: asyncio orchestration of link, state, triggers, camera, vision,
geolocation, the state machine and the adapter commands.

Tasks (all guarded: an exception is logged, journalled, told to the GCS and the task restarts —
the app never dies mid-flight):

- the link owner (:class:`flight.link.MavLink`, started by the caller) and the
  :class:`flight.state.StateTracker` decoding into :class:`VehicleState`;
- ``control``: every ``1/control_hz`` s runs the trigger monitor over the latest state and ticks
  the state machine; in between it handles events at once (vision results, command outcomes,
  mode changes — a pilot mode change is handled the moment its HEARTBEAT is decoded);
- ``modes``: mode changes as the adapter's one :class:`flight.modes.ModeAttributor` attributes
  them (ours / the autopilot's failsafe / a pilot); after a pilot's the adapter itself refuses
  every command until an operator asks again;
- ``gcs`` and ``operator``: GCS heartbeat age, MAV_CMD_USER_1 to our component;
- one vision worker (frames at capture-time pose → sites → geolocation → reachability);
- one command task at a time (a new motion command cancels the one in flight).

The state machine (:mod:`companion.statemachine`) decides; this module only executes its
actions and feeds it events. Every decision goes to the journal and to the GCS as STATUSTEXT.

Trigger → first command: while monitoring, a selection runs every ``1/preselect_hz`` s; at a
trigger a monitoring selection younger than ``preselect_max_age_s`` is re-evaluated from where
the vehicle is now (distances, reachability) and answers at once — the first reposition goes
out within the control cycle — and fresh frames re-check the site on the way and at every
re-check height (journal: a ``note`` and the ``selection`` record's ``preselected_age_s``).
Without one (or after a thrust loss, which needs a centre-first, drift-aware ranking) the site
comes from a fresh frame. ``bench/scenarios.py`` reports both figures.

Reachability (:class:`companion.reachable.ReachSnapshot`, frozen for the vision worker): battery — flight time to the site and down
within the time budget; thrust loss — within the reach circle around the touchdown predicted
from the sink and drift in the telemetry (:mod:`companion.reach`), otherwise land in place.

On virtual time (:func:`sitl.vtime.run`, ``vtime=True``) the vision CPU time is charged to the
simulated clock (the vehicle keeps flying while the companion thinks); on a real loop the vision
(selection, geolocation, overlay drawing and PNG encoding) runs in a worker thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import functools
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import pymap3d

from companion import statemachine as sm
from companion.camera_source import Frame, FrameSource
from companion.capture_pose import CaptureFusionParams, CapturePose
from companion.config import AppConfig, ConfigError
from companion.controllability import ControllabilityParams, ResponseCheck, assess
from companion.depth import load_depth
from companion.journal import Journal
from companion.observe import ground_alt_m, observe, position_ok
from companion.reach import (
    DriftPrediction,
    ThrustLossParams,
    estimate_kinematics,
    predict_touchdown,
)
from companion.reachable import ReachSnapshot
from companion.site_tracks import AppSiteTracks
from companion.sites import FinderResult, PoseAtCapture, SiteFinder, miss_m
from companion.triggers import (
    Cause,
    Severity,
    TriggerEvent,
    TriggerInputs,
    TriggerMonitor,
)
from flight.camera import CameraIntrinsics, Mount, load_calibration
from flight.errors import CommandRejected, LinkTimeout, NotSupported
from flight.modes import CommandKind, ModeAttribution, ModeCause
from flight.telemetry import FlightMode, LandedState, VehicleState

log = logging.getLogger(__name__)

_COMMAND_KINDS = {sm.Reposition: CommandKind.REPOSITION, sm.LandHere: CommandKind.LAND,
                  sm.DeployParachute: CommandKind.PARACHUTE}
ERROR_TEXT_PERIOD_S = 30.0  # at most one "internal error" STATUSTEXT per place per period

MAV_CMD_USER_1 = 31010
MAV_TYPE_GCS = 6


def camera_from_config(cfg: AppConfig) -> tuple[CameraIntrinsics, Mount]:
    """Intrinsics (OpenCV calibration file, or the FOV model) and mount from the configuration.
    An unreadable calibration file is refused (:class:`companion.config.ConfigError`)."""
    c = cfg.camera
    if c.calibration_file:
        try:
            intr = load_calibration(c.calibration_file)
        except Exception as e:  # noqa: BLE001 - any failure is a bad config value
            raise ConfigError("camera.calibration_file", c.calibration_file,
                              f"a readable OpenCV calibration file ({e})") from e
    else:
        intr = CameraIntrinsics.from_fov(c.width_px, c.height_px, c.hfov_deg)
    mount = Mount(math.radians(c.mount_roll_deg), math.radians(c.mount_pitch_deg),
                  math.radians(c.mount_yaw_deg))
    return intr, mount


@dataclass
class AppStats:
    """What happened, for the scenario scoring and the demo summary."""

    task_errors: int = 0
    errors: list[str] = field(default_factory=list)
    trigger: TriggerEvent | None = None
    trigger_t_s: float | None = None
    first_command_t_s: float | None = None
    first_command: str = ""
    first_reposition_t_s: float | None = None
    # wall-clock CPU time of the chain trigger → first command (on virtual time the vision
    # is charged as a nominal duration; this is what it really took on this machine)
    trigger_wall_s: float | None = None
    first_command_wall_s: float | None = None
    charged_at_trigger_s: float = 0.0
    charged_at_command_s: float = 0.0
    yield_t_s: float | None = None
    pilot_change_t_s: float | None = None
    commands_after_yield: int = 0
    touchdown: dict[str, Any] | None = None
    chosen_site: sm.CandidateSite | None = None
    states: list[tuple[float, str]] = field(default_factory=list)
    selections: int = 0
    vision_wall_s: list[float] = field(default_factory=list)
    # the trigger was answered from the monitoring selection (not a fresh frame)
    preselected: bool = False


class ForcedLandingApp:
    """The orchestrator. ``await app.run()`` until ``app.stop()`` (or ``duration_s``)."""

    def __init__(self, cfg: AppConfig, link: Any, adapter: Any, camera: FrameSource | None,
                 journal: Journal, *, intrinsics: CameraIntrinsics | None = None,
                 mount: Mount | None = None, finder: SiteFinder | None = None,
                 vtime: bool = False, vtime_compute_s: float | None = 0.05,
                 truth_fn: Callable[[], dict[str, Any]] | None = None) -> None:
        self.cfg = cfg
        self.link = link
        self.adapter = adapter
        self.tracker = adapter.tracker
        self.camera = camera
        self.journal = journal
        intr, mnt = camera_from_config(cfg)
        self.intrinsics = intrinsics or (camera.intrinsics if camera and camera.intrinsics
                                         else intr)
        self.mount = mount or mnt
        self.finder = finder or SiteFinder(cfg, self.intrinsics, self.mount,
                                           overlays=cfg.log.overlays)
        self.params = sm.MachineParams.from_config(cfg)
        self.monitor = TriggerMonitor(cfg.triggers, cfg.vehicle.motor_count,
                                      cfg.vehicle.battery_cells)
        self.ctl_params = ControllabilityParams(link_timeout_s=cfg.triggers.link_timeout_s)
        vc = cfg.vehicle
        self.reach_params = ThrustLossParams(
            prior_sink_mps=vc.motor_failure_sink_mps, drag_time_s=vc.drag_time_s,
            saturated_lean_deg=vc.motor_failure_lean_deg,
            speed_mps=vc.motor_failure_speed_mps)
        self._vel_samples: deque[tuple[float, float, float, float]] = deque(maxlen=40)
        self._drift_cache: tuple[Any, DriftPrediction | None] | None = None
        self._site_reposition: Any = None  # the site (not aimed-off) reposition, thrust loss
        self._last_aim_t = -math.inf
        self.machine = sm.Machine()
        self.vtime = vtime
        # on virtual time: the vision CPU time charged to the simulated clock — a fixed nominal
        # value keeps runs deterministic (None = the measured wall time)
        self.vtime_compute_s = vtime_compute_s
        self._preselect: tuple[float, FinderResult] | None = None
        self._charged_s = 0.0  # nominal compute time charged to the virtual clock so far
        self._last_preselect_t = -math.inf
        self.truth_fn = truth_fn
        self.stats = AppStats()
        self._err_text_t: dict[str, float] = {}  # where -> last GCS error text t_s
        self.camera_ok = True
        self.done = asyncio.Event()
        self._events: asyncio.Queue[Any] | None = None
        self._stop = asyncio.Event()
        self._cmd_task: asyncio.Task[None] | None = None
        self._vision_task: asyncio.Task[None] | None = None
        self._vision_pending: sm.RequestSelection | None = None
        self._gcs_t_s: float | None = None
        self._operator: str | None = None
        self._failsafe_attr: ModeAttribution | None = None  # for the trigger monitor
        self._last_track_t = -math.inf
        self._last_recheck_t = -math.inf
        self._recheck_fails = 0
        self._response: ResponseCheck | None = None
        self._link_ok = True
        self._silenced = False
        self._tasks: list[asyncio.Task[Any]] = []
        self._site_ids: dict[tuple[float, float], int] = {}  # journal id of each site listed
        self._still_since: float | None = None
        self._own_landed = False
        # issue 15: the capture-time pose's position from the fusion filter, and one track per
        # ground site over frames (companion.site_tracks); depth (DEM) in companion.depth
        self._capture = CapturePose(fusion=CaptureFusionParams.from_config(cfg))
        self._depth = load_depth(cfg)
        self._tracks = AppSiteTracks.from_config(cfg, self.intrinsics, self.mount, self._depth)
        if self.tracker is not None and hasattr(self.tracker, "add_update_listener"):
            self.tracker.add_update_listener(lambda _t: self._capture.observe(self.tracker.state))

    # ------------------------------------------------------------------ lifecycle
    def now(self) -> float:
        # loop.time() is thread-safe; the site finder calls back into here from its worker
        # thread (run_in_executor), where get_running_loop() would raise.
        loop = getattr(self, "_loop", None)
        if loop is None:
            loop = self._loop = asyncio.get_running_loop()
        return float(loop.time())

    def stop(self) -> None:
        self._stop.set()

    async def run(self, duration_s: float | None = None) -> None:
        self._loop = asyncio.get_running_loop()
        self._events = asyncio.Queue(maxsize=512)
        self.journal.write("start", self.now(), config_vehicle=self.cfg.vehicle,
                           autopilot=self.tracker.state.autopilot,
                           table=sm.describe_table())
        self._depth_note()  # issue 15: say once whether depth evidence is used
        specs: list[tuple[str, Callable[[], Awaitable[None]]]] = [
            ("control", self._control), ("modes", self._modes), ("gcs", self._gcs),
            ("operator", self._operator_cmds)]
        self._tasks = [asyncio.create_task(self._guarded(n, f), name=f"fl-{n}") for n, f in specs]
        try:
            if duration_s is None:
                await self._stop.wait()
            else:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), duration_s)
        finally:
            for t in self._tasks + [x for x in (self._cmd_task, self._vision_task) if x]:
                t.cancel()
            for t in self._tasks:
                with contextlib.suppress(BaseException):
                    await t
            self.journal.write("end", self.now(), state=self.machine.state,
                               task_errors=self.stats.task_errors)
            self.journal.flush()

    def _depth_note(self) -> None:
        """Issue 15: whether the decision has depth evidence (a DEM), said once at start."""
        text = self._depth.describe() if self._depth is not None else (
            "FL: no depth (no DEM): flat ground assumed")
        self.journal.write("note", self.now(), text=text)
        with contextlib.suppress(Exception):
            self.link.send_statustext(text[:50], 6)

    async def _guarded(self, name: str, fn: Callable[[], Awaitable[None]]) -> None:
        backoff = 0.1
        while not self._stop.is_set():
            try:
                await fn()
                return
            except asyncio.CancelledError:
                raise
            except Exception as e:  # noqa: BLE001 - never crash mid-flight
                self._error(name, e)
                await asyncio.sleep(backoff)
                backoff = min(2.0, backoff * 2)

    def _error(self, where: str, e: BaseException) -> None:
        self.stats.task_errors += 1
        msg = f"{where}: {type(e).__name__}: {e}"
        self.stats.errors.append(msg)
        log.error("internal error in %s", where, exc_info=e)
        with contextlib.suppress(Exception):
            self.journal.write("error", self.now(), where=where, error=msg)
            text = f"FL: internal error ({where}) — continuing"[:50]
            # journal every one; tell the GCS the first time and then at most every 30 s per
            # place, so a persistent fault does not flood the link with STATUSTEXT
            last = self._err_text_t.get(where, -math.inf)
            if self.now() - last >= ERROR_TEXT_PERIOD_S:
                self._err_text_t[where] = self.now()
                self.journal.write("status", self.now(), text=text, severity=3)
                self.link.send_statustext(text, 3)

    def post(self, ev: Any) -> None:
        if self._events is None:
            return
        try:
            self._events.put_nowait(ev)
        except asyncio.QueueFull:
            log.warning("event queue full: dropped %s", type(ev).__name__)

    # ------------------------------------------------------------------ tasks
    async def _control(self) -> None:
        assert self._events is not None
        period = 1.0 / self.cfg.autopilot.control_hz
        next_tick = self.now()
        while True:
            timeout = max(0.0, next_tick - self.now())
            ev = None
            with contextlib.suppress(TimeoutError):
                ev = await asyncio.wait_for(self._events.get(), timeout)
            if ev is not None:
                self._safe_dispatch(ev)
            if self.now() >= next_tick - 1e-9:
                next_tick = self.now() + period
                try:
                    self._tick()
                except Exception as e:  # noqa: BLE001
                    self._error("tick", e)

    async def _modes(self) -> None:
        sub = self.adapter.modes.subscribe(maxsize=32)
        try:
            while True:
                self._on_mode_change(await sub.get())
        finally:
            sub.close()

    async def _gcs(self) -> None:
        sub = self.link.subscribe("HEARTBEAT", maxsize=16)
        try:
            while True:
                msg = await sub.get()
                if getattr(msg, "type", None) == MAV_TYPE_GCS:
                    self._gcs_t_s = self.now()
        finally:
            sub.close()

    async def _operator_cmds(self) -> None:
        sub = self.link.subscribe_commands_to_me({MAV_CMD_USER_1})
        try:
            while True:
                msg = await sub.get()
                with contextlib.suppress(Exception):
                    self.link.commands.ack(msg, 0)  # MAV_RESULT_ACCEPTED
                src = f"{msg.get_srcSystem()}/{msg.get_srcComponent()}"
                self.request_operator(f"MAV_CMD_USER_1 from {src}")
        finally:
            sub.close()

    def request_operator(self, reason: str) -> None:
        """An operator asked for a forced landing (MAVLink or the local socket)."""
        self._operator = reason or "operator request"
        self.journal.write("operator", self.now(), reason=self._operator)

    # ------------------------------------------------------------------ context
    def _ground_alt(self, st: VehicleState) -> float | None:
        return ground_alt_m(st)

    def _vehicle(self, st: VehicleState) -> sm.Vehicle | None:
        return observe(st, self.cfg, self._own_landed)

    def _watch_touchdown(self, st: VehicleState, now: float) -> None:
        """Our own land detector for the landing phases: still (vertical < 0.15 m/s, ground
        speed < 0.3 m/s) below 1.5 m above home for 3 s. An autopilot may never report
        ON_GROUND — ArduPilot with saturated motors after a thrust loss does not — and the
        touchdown must still be recorded (journal, GeoJSON, "FL: landed")."""
        p = st.position
        if p is None:
            return
        g = self._ground_alt(st)
        agl = p.alt_amsl_m - g if g is not None else p.alt_rel_m
        if self._own_landed:
            if agl > 2.0:  # airborne again (the next flight)
                self._own_landed = False
            return
        if self.machine.state not in sm.ACTIVE:
            self._still_since = None
            return
        vn, ve, vd = p.vel_ned_mps
        still = abs(vd) < 0.15 and math.hypot(vn, ve) < 0.3 and agl < 1.5
        if not still:
            self._still_since = None
            return
        if self._still_since is None:
            self._still_since = now
        elif now - self._still_since >= 3.0:
            self._own_landed = True
            self.journal.write("note", now, text=(
                "touchdown detected from telemetry (still on the ground for 3 s); the "
                f"autopilot reports {st.landed_state.name if st.landed_state else 'nothing'}"))

    def _position_ok(self, st: VehicleState) -> bool:
        return position_ok(st, self.cfg)

    def _time_left(self, now: float) -> float:
        tr = self.machine.trigger
        if tr is not None and tr.cause == Cause.BATTERY:
            return self.cfg.vehicle.critical_flight_time_s - (now - tr.t_s)
        return math.inf

    def _ctx(self) -> sm.Context:
        st = self.tracker.state
        now = self.now()
        hb_ok = st.heartbeat_t_s is not None and now - st.heartbeat_t_s <= \
            self.cfg.triggers.link_timeout_s and not st.link_lost
        return sm.Context(now, self.params, self._vehicle(st), hb_ok, self.camera_ok,
                          self._time_left(now))

    def reach_snapshot(self) -> ReachSnapshot:
        """What reachability needs, frozen now (:mod:`companion.reachable`): the vision worker
        gets this, never the app."""
        v, s = self.cfg.vehicle, self.cfg.selection
        now = self.now()
        urgent = self._urgent()
        return ReachSnapshot(now, urgent, self.drift_prediction() if urgent else None,
                             self._time_left(now), v.cruise_speed_mps, v.max_descent_rate_mps,
                             s.time_margin_s, v.motor_failure_sink_mps, v.motor_failure_speed_mps)

    def _saturated(self, st: VehicleState) -> bool:
        if st.servo is None:
            return False
        outs = st.servo.pwm_us[: self.cfg.vehicle.motor_count]
        return bool(outs) and max(outs) >= self.cfg.triggers.thrust_saturation_pwm_us

    def drift_prediction(self) -> DriftPrediction | None:
        """Where the vehicle will come down if it cannot steer (thrust loss), from the last
        0.6 s of velocity telemetry; cached per telemetry sample."""
        st = self.tracker.state
        v = self._vehicle(st)
        if v is None or not self._vel_samples:
            return None
        key = (self._vel_samples[-1][0], round(v.agl_m, 2))
        if self._drift_cache is not None and self._drift_cache[0] == key:
            return self._drift_cache[1]
        k = estimate_kinematics(list(self._vel_samples), 0.6)
        yaw_rate = st.attitude.rates_rps[2] if st.attitude is not None else 0.0
        pred = None if k is None else predict_touchdown(
            k, v.agl_m, self._saturated(st), self.reach_params,
            yaw_rate if math.isfinite(yaw_rate) else 0.0)
        self._drift_cache = (key, pred)
        return pred

    # ------------------------------------------------------------------ dispatch
    def _safe_dispatch(self, ev: Any) -> None:
        try:
            self._dispatch(ev)
        except Exception as e:  # noqa: BLE001
            self._error(f"dispatch {type(ev).__name__}", e)

    def _dispatch(self, ev: Any) -> None:
        pending: deque[Any] = deque([ev])
        while pending:
            e = pending.popleft()
            old = self.machine
            ctx = self._ctx()
            new, actions = sm.step(old, ctx, e)
            self.machine = new
            if not isinstance(e, sm.Tick) or actions or new.state != old.state:
                self.journal.write("event", ctx.t_s, event=type(e).__name__,
                                   data=e if not isinstance(e, sm.Sites) else {
                                       "n_sites": len(e.sites), "reason": e.reason})
            if new.state != old.state:
                self._on_state(old.state, new.state, ctx.t_s)
            for a in actions:
                follow = self._execute(a, ctx)
                if follow is not None:
                    pending.append(follow)

    def _on_state(self, old: sm.State, new: sm.State, t: float) -> None:
        log.info("state %s -> %s", old.value, new.value)
        self.stats.states.append((t, new.value))
        self.journal.write("state", t, old=old, new=new, note=self.machine.note)
        if new == sm.State.TRIGGERED:
            self._silenced = False
            self._response = None
        if new == sm.State.LANDED:
            self._touchdown(t)
        if new in (sm.State.LANDED,) or (new == sm.State.YIELDED):
            self.done.set()
        if new == sm.State.MONITORING:
            self._silenced = False
            self._own_landed = False
            self.done.clear()

    def _touchdown(self, t: float) -> None:
        st = self.tracker.state
        p = st.position
        if p is None:
            return
        site = self.machine.site
        data: dict[str, Any] = {"via": self.stats.states[-2][1] if len(self.stats.states) > 1
                                else ""}
        if site is not None:
            data["site_rank"] = site.rank
            data["site_class"] = site.class_name
            data["distance_to_site_m"] = sm.horizontal_m(p.lat_deg, p.lon_deg, site.lat_deg,
                                                         site.lon_deg)
        if self.truth_fn is not None:
            with contextlib.suppress(Exception):
                data["truth"] = self.truth_fn()
        self.stats.touchdown = {"t_s": t, "lat_deg": p.lat_deg, "lon_deg": p.lon_deg, **data}
        self.journal.touchdown(t, p.lat_deg, p.lon_deg, **data)

    # ------------------------------------------------------------------ actions
    def _execute(self, a: Any, ctx: sm.Context) -> Any:
        """Run one action; returns a follow-up event to dispatch at once (or None)."""
        if isinstance(a, sm.SendStatus):
            self.journal.write("status", ctx.t_s, text=a.text, severity=a.severity)
            try:
                self.link.send_statustext(a.text, a.severity)
            except Exception as e:  # noqa: BLE001
                log.warning("STATUSTEXT not sent: %s", e)
            return None
        if isinstance(a, sm.CheckControllability):
            v = assess(self.tracker.state, ctx.t_s, self.ctl_params)
            self.journal.write("controllability", ctx.t_s, ok=v.ok, detail=v.detail)
            return sm.Controllability(v.ok, v.detail)
        if isinstance(a, sm.RequestSelection):
            self._request_vision(a)
            return None
        if isinstance(a, sm.StopCommanding):
            # a pilot took over: nothing more is sent until the next flight; otherwise (the
            # autopilot's own LAND flies) only the command in flight is dropped
            if self.machine.state == sm.State.YIELDED:
                self._silenced = True
                self.stats.yield_t_s = ctx.t_s
            for t in (self._cmd_task, self._vision_task):
                if t is not None and not t.done():
                    t.cancel()
            self._vision_pending = None
            self.journal.write("yield", ctx.t_s, reason=a.reason)
            return None
        if isinstance(a, sm.ResumeCommanding):
            self._silenced = False
            self.adapter.release_to_companion(a.reason)
            self.journal.write("resume", ctx.t_s, reason=a.reason)
            return None
        if isinstance(a, (sm.Reposition, sm.LandHere, sm.DeployParachute)):
            self._command(a, ctx.t_s)
            return None
        log.warning("unknown action %r", a)
        return None

    def _command(self, a: Any, t: float) -> None:
        """The one way out for a motion command. Nothing goes after a yield, nor once the
        adapter has attributed a change to a pilot (its latch is set at the heartbeat itself,
        before the state machine hears of it)."""
        if self._silenced or self.adapter.is_pilot_in_control():
            self.stats.commands_after_yield += int(self._silenced)
            self.journal.write("suppressed", t, action=sm.action_to_dict(a),
                               why="yielded" if self._silenced else "pilot in control")
            return
        if self._cmd_task is not None and not self._cmd_task.done():
            self._cmd_task.cancel()
        kind = _COMMAND_KINDS[type(a)]
        if self.stats.first_command_t_s is None:
            self.stats.first_command_t_s = t
            self.stats.first_command = kind
        if kind is CommandKind.REPOSITION and self.stats.first_reposition_t_s is None:
            self.stats.first_reposition_t_s = t
            self.stats.first_command_wall_s = time.perf_counter()
            self.stats.charged_at_command_s = self._charged_s
        if (kind is CommandKind.REPOSITION and a.purpose is sm.MotionPurpose.SITE and self._urgent()
                and self.cfg.vehicle.motor_failure_aim_off):
            a = self._aim_off(a, t)
        if kind is CommandKind.REPOSITION and self.machine.site is not None:
            self.stats.chosen_site = self.machine.site
            site = self.machine.site
            sid = self._site_ids.get((round(site.lat_deg, 7), round(site.lon_deg, 7)))
            if sid is not None:
                self.journal.mark_chosen(sid)
        self.journal.write("command", t, cmd=kind, action=sm.action_to_dict(a),
                           state=self.machine.state)
        if kind is CommandKind.REPOSITION and self._response is None and not self._urgent():
            # (after a thrust loss the vehicle is sluggish by nature: no response check)
            self._response = ResponseCheck(self.ctl_params)
            v = self._vehicle(self.tracker.state)
            if v is not None:
                self._response.start(t, sm.horizontal_m(v.lat_deg, v.lon_deg, a.lat_deg,
                                                        a.lon_deg))
        self._cmd_task = asyncio.create_task(self._run_command(kind, a), name=f"fl-cmd-{kind}")

    def _best_effort(self, res: FinderResult, prefer: tuple[float, float] | None
                     ) -> FinderResult:
        """After a thrust loss with no site within the predicted reach: landing in place is
        where the drift goes anyway, so go for the ordinary site nearest the predicted
        touchdown instead (aimed off and re-aimed like any other) and say so."""
        ordinary = [g for g in res.sites if not g.site.last_resort]
        if not ordinary:
            return res
        best = min(ordinary, key=lambda g: miss_m(g.site, prefer))
        rest = [g for g in res.sites if g is not best]
        chosen = dataclasses.replace(best, site=dataclasses.replace(best.site, reachable=True))
        sites = tuple(dataclasses.replace(g, site=dataclasses.replace(g.site, rank=i + 1))
                      for i, g in enumerate([chosen, *rest]))
        self.journal.write("note", self.now(), text=(
            f"no site within the predicted reach: best effort toward the {best.site.class_name} "
            f"site {miss_m(best.site, prefer):.1f} m from the predicted touchdown"))
        self._execute(sm.SendStatus("FL: no site in reach — best effort to nearest",
                                    sm.MAV_SEVERITY_CRITICAL), self._ctx())
        return dataclasses.replace(res, sites=sites)

    def _aim_off(self, a: Any, t: float) -> Any:
        """After a thrust loss the vehicle wanders while it sinks: send it to the site aimed
        off by the predicted drift (:meth:`DriftPrediction.aim`), so that the drift carries it
        onto the site; the machine's target stays the site itself."""
        self._site_reposition = a
        self._last_aim_t = t
        pred = self.drift_prediction()
        v = self._vehicle(self.tracker.state)
        if pred is None or v is None or not pred.saturated:
            return a
        dn, de, _ = pymap3d.geodetic2ned(a.lat_deg, a.lon_deg, 0.0, v.lat_deg, v.lon_deg, 0.0)
        an, ae = pred.aim(float(dn), float(de))
        la, lo = sm.offset_latlon(v.lat_deg, v.lon_deg, an, ae)
        self.journal.write("aim", t, site_ne_m=(float(dn), float(de)), aim_ne_m=(an, ae),
                           drift_ne_m=pred.drift_ne_m, spinning=pred.spinning)
        return dataclasses.replace(a, lat_deg=la, lon_deg=lo)

    async def _run_command(self, kind: CommandKind, a: Any) -> None:
        ap = self.cfg.autopilot
        timeout = ap.command_timeout_s * (ap.command_retries + 1) + 3.5
        t0 = self.now()
        ok, result, detail = True, "ACCEPTED", ""
        try:
            if kind is CommandKind.REPOSITION:
                coro = self.adapter.reposition(a.lat_deg, a.lon_deg, a.alt_amsl_m)
            elif kind is CommandKind.LAND:
                coro = self.adapter.land_here()
            else:
                coro = self.adapter.deploy_parachute()
            await asyncio.wait_for(coro, timeout)
        except asyncio.CancelledError:
            self.journal.write("ack", self.now(), cmd=kind, result="CANCELLED")
            raise
        except CommandRejected as e:
            ok, result, detail = False, e.result, (e.detail or str(e))
        except (LinkTimeout, TimeoutError) as e:
            ok, result, detail = False, "TIMEOUT", str(e)
        except NotSupported as e:
            ok, result, detail = False, "UNSUPPORTED", str(e)
        except Exception as e:  # noqa: BLE001 - reported as a failed command, not a crash
            ok, result, detail = False, "ERROR", f"{type(e).__name__}: {e}"
        self.journal.write("ack", self.now(), cmd=kind, result=result, detail=detail,
                           latency_s=self.now() - t0)
        self.post(sm.CommandDone(kind, ok, result, detail))

    # ------------------------------------------------------------------ mode changes
    def _on_mode_change(self, att: ModeAttribution) -> None:
        """One attributed mode change (decided in the adapter; this only routes it)."""
        t, ch = self.now(), att.change
        self.journal.write("mode", t, old=ch.old, new=ch.new, name=ch.new_name,
                           system_status=ch.system_status, who=att.cause.value, why=att.why)
        if att.cause is ModeCause.FAILSAFE:
            self._failsafe_attr = att
        if self.machine.state not in sm.ACTIVE or att.cause is ModeCause.OURS:
            return
        if att.cause is ModeCause.PILOT:
            self.stats.pilot_change_t_s = t
        self.post(sm.ModeChange(att.cause, ch.new))

    # ------------------------------------------------------------------ the tick
    def _tick(self) -> None:
        st = self.tracker.state
        now = self.now()
        p = st.position
        if p is not None and (not self._vel_samples or p.t_s > self._vel_samples[-1][0]):
            vn, ve, vd = p.vel_ned_mps
            if all(math.isfinite(x) for x in (p.t_s, vn, ve, vd)):
                self._vel_samples.append((p.t_s, vn, ve, vd))
        op, self._operator = self._operator, None
        fs, self._failsafe_attr = self._failsafe_attr, None
        events = self.monitor.update(TriggerInputs(now, st, self._gcs_t_s, op, fs))
        for e in events:
            self.journal.write("trigger", now, cause=e.cause, severity=e.severity,
                               detail=e.detail)
            if e.severity >= Severity.CRITICAL and self.stats.trigger is None and \
                    self.machine.state == sm.State.MONITORING:
                self.stats.trigger, self.stats.trigger_t_s = e, now
                self.stats.trigger_wall_s = time.perf_counter()
                self.stats.charged_at_trigger_s = self._charged_s
            self._dispatch(sm.Trigger(e))
        link_ok = self._ctx().link_ok
        if link_ok != self._link_ok:
            self._link_ok = link_ok
            self.journal.write("link", now, ok=link_ok)
            if link_ok and self.machine.state in sm.ACTIVE:
                self._resend_after_link()
        if now - self._last_track_t >= 1.0:
            self._last_track_t = now
            self._track(st, now)
        self._watch_response(st, now)
        self._watch_touchdown(st, now)
        self._maybe_recheck(now)
        self._maybe_reaim(now)
        self._maybe_preselect(now)
        self._dispatch(sm.Tick())

    def _maybe_reaim(self, now: float) -> None:
        """After a thrust loss, while going for a site: every ``motor_failure_reaim_s`` the
        drift is predicted afresh from the latest telemetry and the aimed-off reposition sent
        again (closed loop; bench/thrust_loss.py: touchdown 2.2 m from the goal p50, 5.2 m
        with a single aim, 8.2 m sent straight there, 6.9 m holding where it was)."""
        vc = self.cfg.vehicle
        if (vc.motor_failure_reaim_s <= 0.0 or not vc.motor_failure_aim_off or self._silenced
                or not self._urgent() or self.machine.state != sm.State.REPOSITIONING
                or self._site_reposition is None or now - self._last_aim_t < vc.motor_failure_reaim_s):
            return
        v = self._vehicle(self.tracker.state)
        if v is None or v.landed or v.agl_m < 1.0 or not self._ctx().link_ok:
            return
        self._command(self._site_reposition, now)

    def _track(self, st: VehicleState, now: float) -> None:
        p = st.position
        if p is None:
            return
        data: dict[str, Any] = {"lat_deg": p.lat_deg, "lon_deg": p.lon_deg,
                                "alt_rel_m": p.alt_rel_m, "mode": st.mode,
                                "state": self.machine.state}
        if st.battery is not None:
            data["battery_v"] = st.battery.voltage_v
        if self.truth_fn is not None:
            with contextlib.suppress(Exception):
                data["truth"] = self.truth_fn()
        self.journal.write("track", now, **data)

    def _resend_after_link(self) -> None:
        m = self.machine
        if self._silenced:
            return
        self.journal.write("note", self.now(), text="link back: re-sending the last command")
        if m.target is not None and m.state in sm.COMMANDING:
            self._command(m.target, self.now())
        elif m.state in (sm.State.LANDING_IN_PLACE, sm.State.DESCENDING) and \
                self.tracker.state.mode != FlightMode.LAND and m.awaiting == "command":
            self._command(sm.LandHere("link back"), self.now())

    def _watch_response(self, st: VehicleState, now: float) -> None:
        r = self._response
        m = self.machine
        if r is None or r.done or m.target is None or m.state not in sm.COMMANDING:
            return
        v = self._vehicle(st)
        if v is None or st.position is None:
            return
        tg = m.target
        d = sm.horizontal_m(v.lat_deg, v.lon_deg, tg.lat_deg, tg.lon_deg)
        n, e, _ = pymap3d.geodetic2ned(tg.lat_deg, tg.lon_deg, 0, v.lat_deg, v.lon_deg, 0)
        vn, ve, _vd = st.position.vel_ned_mps
        closing = (vn * n + ve * e) / max(1e-6, math.hypot(n, e))
        if not self._ctx().link_ok:
            return
        res = r.update(now, d, closing)
        if res is False:
            self.journal.write("controllability", now, ok=False,
                               detail="no response to the first command")
            self._dispatch(sm.Controllability(False, "no response to first command"))

    # ------------------------------------------------------------------ vision
    def _maybe_recheck(self, now: float) -> None:
        """Fresh frames on the way to the site (every 2 s) and, once the landing itself is
        under way, a watch over the footprint (every 1 s) down to ``min_agl_m``: two frames in
        a row with an obstacle in it abort the landing (climb, next site)."""
        m = self.machine
        if m.site is None or not self.camera_ok:
            return
        if self._vision_task is not None and not self._vision_task.done():
            return
        if m.state == sm.State.REPOSITIONING:
            if now - self._last_recheck_t < 2.0:
                return
            self._last_recheck_t = now
            self._request_vision(sm.RequestSelection(sm.Purpose.RECHECK, m.site))
            return
        if m.state != sm.State.DESCENDING or m.target is not None:
            return  # between re-check heights the re-checks themselves do the job
        v = self._vehicle(self.tracker.state)
        if v is None or v.agl_m < self.cfg.selection.min_agl_m + 0.5:
            return
        if now - self._last_recheck_t < 1.0:
            return
        self._last_recheck_t = now
        self._request_vision(sm.RequestSelection(sm.Purpose.WATCH, m.site))

    def _request_vision(self, req: sm.RequestSelection) -> None:
        if req.purpose is sm.Purpose.SELECT and self._use_preselect():
            return
        if self._vision_task is not None and not self._vision_task.done():
            if self._vision_task.get_name() == "fl-vision-preselect":
                self._vision_task.cancel()
                self._vision_task = None
                self._vision_task = asyncio.create_task(self._vision(req),
                                                        name=f"fl-vision-{req.purpose}")
                return
            if req.purpose in (sm.Purpose.RECHECK, sm.Purpose.WATCH):
                return
            self._vision_pending = req
            return
        self._vision_task = asyncio.create_task(self._vision(req), name=f"fl-vision-{req.purpose}")

    def _use_preselect(self) -> bool:
        """At a trigger: the monitoring selection, if fresh, answers at once (re-evaluated from
        where the vehicle is now); a fresh frame confirms the site on the way."""
        pre = self._preselect
        now = self.now()
        if pre is None or now - pre[0] > self.cfg.selection.preselect_max_age_s:
            return False
        if self._urgent():
            return False  # ranked for reachability in seconds: a fresh, centre-first selection
        v = self._vehicle(self.tracker.state)
        if v is None or not v.position_ok:
            return False
        res = self.finder.reevaluate(pre[1], v.lat_deg, v.lon_deg, v.agl_m,
                                     self.reach_snapshot().reaches)
        self.stats.preselected = True
        if not res.sites:
            return False
        self._preselect = None
        self._record_selection(res, sm.Purpose.SELECT, preselected_age_s=now - pre[0])
        self.journal.write("note", now, text=(
            f"trigger answered from the monitoring selection ({now - pre[0]:.1f} s old, "
            "re-evaluated from the current position); fresh frames re-check the site on the "
            "way and at each re-check height"))
        reason = "" if any(s.site.reachable for s in res.sites) else "no reachable site"
        self.post(sm.Sites(res.candidates(), reason))
        return True

    def _urgent(self) -> bool:
        tr = self.machine.trigger
        return tr is not None and tr.cause == Cause.THRUST_LOSS

    def _maybe_preselect(self, now: float) -> None:
        hz = self.cfg.selection.preselect_hz
        if hz <= 0 or self.machine.state != sm.State.MONITORING or self.camera is None:
            return
        st = self.tracker.state
        if not st.armed or st.landed_state == LandedState.ON_GROUND:
            return
        if self._vision_task is not None and not self._vision_task.done():
            return
        if now - self._last_preselect_t < 1.0 / hz:
            return
        v = self._vehicle(st)
        if v is None or v.agl_m < self.cfg.selection.min_agl_m + 2.0:
            return
        self._last_preselect_t = now
        self._vision_task = asyncio.create_task(self._vision(sm.RequestSelection(sm.Purpose.PRESELECT)),
                                                name="fl-vision-preselect")

    def _pose_at(self, t_s: float) -> PoseAtCapture | None:
        """The pose at a frame's capture time: interpolated between the bracketing samples
        (:mod:`companion.capture_pose`), else the latest attitude with the position
        extrapolated by the velocity (``camera.capture_pose = false``, or no bracket)."""
        st = self.tracker.state
        p, att = st.position, st.attitude
        g = self._ground_alt(st)
        if p is None or att is None or g is None:
            return None
        cp = self._capture.at(t_s) if self.cfg.camera.capture_pose else None
        if cp is not None:
            sig = float(math.sqrt(max(0.0, (cp.cov_pos_ned_m2[0, 0] + cp.cov_pos_ned_m2[1, 1])
                                      / 2.0)))
            return PoseAtCapture(t_s, cp.lat_deg, cp.lon_deg, cp.alt_amsl_m, cp.roll_rad,
                                 cp.pitch_rad, cp.yaw_rad, g, pos_sigma_m=sig,
                                 vel_ned_mps=cp.vel_ned_mps)
        dt = max(-0.5, min(0.5, t_s - p.t_s))
        vn, ve, vd = p.vel_ned_mps
        lat, lon, alt = pymap3d.ned2geodetic(vn * dt, ve * dt, vd * dt, p.lat_deg, p.lon_deg,
                                             p.alt_amsl_m)
        eph = st.gps.eph_m if st.gps is not None and st.gps.eph_m else 1.0
        return PoseAtCapture(t_s, float(lat), float(lon), float(alt), att.roll_rad,
                             att.pitch_rad, att.yaw_rad, g, pos_sigma_m=min(5.0, max(0.3, eph)),
                             vel_ned_mps=p.vel_ned_mps)

    async def _vision(self, req: sm.RequestSelection) -> None:
        try:
            await self._vision_once(req)
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001 - a vision fault must not stop the landing
            self._error(f"vision {req.purpose}", e)
            if req.purpose is sm.Purpose.SELECT:
                self.post(sm.Sites((), f"vision error: {type(e).__name__}"))
            elif req.purpose is sm.Purpose.VERIFY:
                self.post(sm.Verify(True, "vision error — unverified"))
        finally:
            nxt, self._vision_pending = self._vision_pending, None
            if nxt is not None and not self._stop.is_set():
                self._vision_task = asyncio.create_task(self._vision(nxt),
                                                        name=f"fl-vision-{nxt.purpose}")

    async def _frame(self) -> Frame | None:
        if self.camera is None:
            self.camera_ok = False
            return None
        f = await self.camera.capture(self.now(), self.cfg.camera.dead_after_s)
        ok = f is not None
        if ok != self.camera_ok:
            self.camera_ok = ok
            self.journal.write("camera", self.now(), ok=ok)
            if not ok:
                self._execute(sm.SendStatus("FL: camera dead", sm.MAV_SEVERITY_CRITICAL),
                              self._ctx())
        return f

    async def _compute(self, fn: Callable[[], Any]) -> Any:
        """Run CPU work: in a thread on a real loop; inline + charged to the clock on vtime."""
        if self.vtime:
            t0 = time.perf_counter()
            out = fn()
            wall = time.perf_counter() - t0
            charge = wall if self.vtime_compute_s is None else self.vtime_compute_s
            self._charged_s += charge
            await asyncio.sleep(charge)
            return out
        return await asyncio.get_running_loop().run_in_executor(None, fn)

    async def _vision_once(self, req: sm.RequestSelection) -> None:
        tries = 2 if req.purpose is sm.Purpose.VERIFY else 1
        for attempt in range(tries):
            frame = await self._frame()
            if frame is None:
                if req.purpose is sm.Purpose.SELECT:
                    self.post(sm.Sites((), "camera dead"))
                elif req.purpose is sm.Purpose.VERIFY:
                    self.post(sm.Verify(True, "camera dead — unverified"))
                return
            pose = self._pose_at(frame.t_s)
            if pose is None:
                if req.purpose is sm.Purpose.SELECT:
                    self.post(sm.Sites((), "no pose for the frame"))
                elif req.purpose is sm.Purpose.VERIFY:
                    self.post(sm.Verify(True, "no pose — unverified"))
                return
            if pose.agl_m < self.cfg.selection.min_agl_m and req.purpose is not sm.Purpose.SELECT:
                if req.purpose is not sm.Purpose.WATCH:
                    self.post(sm.Verify(True,
                                        f"below {self.cfg.selection.min_agl_m:g} m — no check"))
                return
            if req.purpose is sm.Purpose.PRESELECT:
                img = frame.image_bgr
                res = await self._compute(functools.partial(
                    self.finder.find, img, pose, self.reach_snapshot().reaches, overlay=False))
                res = self._tracks.apply(res, pose, self._capture.position_cov_ne_m2(),
                                         self._capture.frame_offset_ne_m())  # issue 15
                self.stats.vision_wall_s.append(res.wall_s)
                del self.stats.vision_wall_s[:-1000]
                if res.usable:
                    self._preselect = (frame.t_s, res)
                return
            if req.purpose is sm.Purpose.SELECT:
                img = frame.image_bgr
                urgent = self._urgent()
                prefer = None
                clearance = 0.0
                if urgent:
                    pred = self.drift_prediction()
                    if pred is not None:
                        prefer = pred.drift_ne_m
                        clearance = pred.scatter_m
                        self.journal.write("drift", self.now(), lat_deg=pose.lat_deg,
                                           lon_deg=pose.lon_deg, t_air_s=pred.t_air_s,
                                           drift_ne_m=pred.drift_ne_m, radius_m=pred.radius_m,
                                           sink_mps=pred.sink_mps, saturated=pred.saturated,
                                           scatter_m=pred.scatter_m, steer_m=pred.steer_m,
                                           spinning=pred.spinning)
                        self._execute(sm.SendStatus(f"FL: {pred.words()}",
                                                    sm.MAV_SEVERITY_CRITICAL), self._ctx())
                res = await self._compute(functools.partial(
                    self.finder.find, img, pose, self.reach_snapshot().reaches, urgent=urgent,
                    prefer_ne_m=prefer, clearance_m=clearance))
                res = self._tracks.apply(res, pose, self._capture.position_cov_ne_m2(),
                                         self._capture.frame_offset_ne_m())  # issue 15
                self._record_selection(res, sm.Purpose.SELECT)
                reason = res.reason if not res.sites else ""
                if urgent and res.sites and not any(s.site.reachable for s in res.sites):
                    res = self._best_effort(res, prefer)
                if res.sites and not any(s.site.reachable for s in res.sites):
                    reason = "no reachable site"
                self.post(sm.Sites(res.candidates(), reason))
                return
            assert req.site is not None
            site = req.site
            img = frame.image_bgr
            out = await self._compute(functools.partial(  # issue 15: in the fused frame
                self.finder.verify, img, pose,
                self._tracks.fused_site(site, self._capture.frame_offset_ne_m())))
            ok, detail, res, refined = out
            res = self._tracks.apply(res, pose, self._capture.position_cov_ne_m2(),
                                     self._capture.frame_offset_ne_m())  # issue 15
            if refined:  # issue 15: re-detected in this frame -> its track's refined position
                refined = self._tracks.refined(site, pose, refined,
                                               self._capture.position_cov_ne_m2(),
                                               self._capture.frame_offset_ne_m())
            if res.sites or res.overlay_bgr is not None:
                self._record_selection(res, req.purpose, site_rank=site.rank, ok=ok,
                                       detail=detail)
            self.journal.write("verify", self.now(), purpose=req.purpose, ok=ok, detail=detail,
                               site_rank=site.rank, agl_m=pose.agl_m)
            if req.purpose is sm.Purpose.WATCH:
                # the final descent: only an obstacle matters (an OK would re-send the land)
                if ok is None:
                    return
                if ok:
                    self._recheck_fails = 0
                    return
                self._recheck_fails += 1
                if self._recheck_fails >= 2:
                    self._recheck_fails = 0
                    self.post(sm.Verify(False, f"{detail} during the landing"))
                return
            if req.purpose is sm.Purpose.RECHECK:
                if ok is None:
                    return
                if ok:
                    self._recheck_fails = 0
                    close = pose.agl_m <= self.params.reverify_agl_m[0] + 1.0 or \
                        sm.horizontal_m(pose.lat_deg, pose.lon_deg, site.lat_deg,
                                        site.lon_deg) < 10.0
                    r = refined if close and refined else (None, None)
                    self.post(sm.Verify(True, detail, r[0], r[1]))
                    return
                self._recheck_fails += 1
                if self._recheck_fails >= 2:
                    self._recheck_fails = 0
                    self.post(sm.Verify(False, detail))
                return
            # verify at a re-check height: pass at the first success, fail after two failures
            if ok is True:
                self.post(sm.Verify(True, detail, refined[0] if refined else None,
                                    refined[1] if refined else None))
                return
            if ok is None and attempt == tries - 1:
                self.post(sm.Verify(True, f"{detail} — unverified"))
                return
            if ok is False and attempt == tries - 1:
                self.post(sm.Verify(False, detail))
                return
            await asyncio.sleep(0.3)

    def _record_selection(self, res: FinderResult, purpose: sm.Purpose, **extra: Any) -> None:
        self.stats.selections += 1
        self.stats.vision_wall_s.append(res.wall_s)
        sites = [{"rank": g.site.rank, "lat_deg": g.site.lat_deg, "lon_deg": g.site.lon_deg,
                  "class_name": g.site.class_name, "suitability": g.site.suitability,
                  "risk": g.site.risk, "distance_m": g.site.distance_m,
                  "bearing_deg": g.site.bearing_deg, "ellipse_95_m": g.site.ellipse_95_m,
                  "reachable": g.site.reachable, "relaxed": g.site.relaxed,
                  "free_margin_m": g.site.free_margin_m,
                  "polygon_latlon": [list(x) for x in g.polygon_latlon],
                  "purpose": purpose} for g in res.sites]
        t = self.now()
        overlay = None
        if res.overlay_png is not None or res.overlay_bgr is not None:
            overlay = self.journal.save_overlay(
                t, res.overlay_png if res.overlay_png is not None else res.overlay_bgr, purpose)
        ids = self.journal.add_sites(t, sites, frame=overlay or "")
        for g, sid in zip(res.sites, ids, strict=False):
            self._site_ids[(round(g.site.lat_deg, 7), round(g.site.lon_deg, 7))] = sid
        del_n = len(self._site_ids) - 500
        if del_n > 0:
            for k in list(self._site_ids)[:del_n]:
                del self._site_ids[k]
        self.journal.write("selection", t, purpose=purpose, usable=res.usable,
                           reason=res.reason, gsd_m=res.gsd_m, wall_ms=res.wall_s * 1e3,
                           n_sites=len(sites), overlay=overlay, **extra)
