"""The companion app's supervisor: it feeds the decision core (:mod:`companion.statemachine`)
events, executes the actions it returns, and owns the asyncio tasks around it.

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
- ``gcs`` and ``operator``: GCS heartbeat age, MAV_CMD_USER_1 to our component
  (:mod:`companion.operator`).

The parts it dispatches to: :class:`companion.executor.CommandExecutor` (one motion command
at a time), :class:`companion.vision_worker.VisionWorker` (one vision job at a time, given a
frozen :class:`~companion.vision_worker.VisionSnapshot`, never the app),
:class:`companion.thrust_loss.ThrustLossGuidance` (drift prediction, aim-off, re-aim) and the
pure policies of :mod:`companion.policies` (touchdown detector, re-check / pre-select timing,
pre-selection reuse, re-send after a link loss, the response watch), which the per-tick watches
of :mod:`companion.app_watches` (a mixin) consult. Every decision goes to the
journal and to the GCS as STATUSTEXT.

Trigger → first command: a monitoring selection younger than ``preselect_max_age_s``
(:meth:`VisionWorker.answer_from_preselect`) answers a trigger at once, re-evaluated from where
the vehicle is now; without one (or after a thrust loss: centre-first, drift-aware) the site
comes from a fresh frame. On virtual time (``vtime=True``) the vision CPU time is charged to
the simulated clock; on a real loop it runs in a worker thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any

from companion import statemachine as sm
from companion.app_watches import _TickWatches
from companion.camera_setup import camera_from_config
from companion.camera_source import FrameSource
from companion.capture_pose import CaptureFusionParams
from companion.config import AppConfig
from companion.controllability import ControllabilityParams, ResponseCheck, assess
from companion.decision import model as dm
from companion.executor import COMMAND_KINDS, CommandExecutor, Motion
from companion.glide_supervisor import attach as attach_glide
from companion.journal import Journal
from companion.observe import observe
from companion.operator import MAV_CMD_USER_1, mavlink_requests
from companion.policies import (
    Touchdown,
)
from companion.reach import DriftPrediction
from companion.reachable import ReachSnapshot
from companion.site_tracks import AppSiteTracks
from companion.sites import SiteFinder
from companion.stats import AppStats, touchdown_data
from companion.thrust_loss import ThrustLossGuidance
from companion.triggers import Cause, Severity, TriggerInputs, TriggerMonitor
from companion.vision_worker import (
    Compute,
    FramePoses,
    SelectionRecorder,
    VisionSnapshot,
    VisionWorker,
)
from flight.adapters.base import AutopilotAdapter
from flight.camera import CameraIntrinsics, Mount
from flight.link import MavLink
from flight.modes import CommandKind, ModeAttribution, ModeCause
from flight.telemetry import VehicleState

log = logging.getLogger(__name__)

_COMMAND_KINDS = COMMAND_KINDS  # the name replay imported
ERROR_TEXT_PERIOD_S = 30.0  # at most one "internal error" STATUSTEXT per place per period
TRACK_PERIOD_S = 1.0  # a journal ``track`` record this often
MAV_TYPE_GCS = 6

__all__ = ["MAV_CMD_USER_1", "MAV_TYPE_GCS", "AppStats", "ForcedLandingApp", "camera_from_config"]


class ForcedLandingApp(_TickWatches):
    """The supervisor. ``await app.run()`` until ``app.stop()`` (or ``duration_s``)."""

    def __init__(self, cfg: AppConfig, link: MavLink, adapter: AutopilotAdapter,
                 camera: FrameSource | None, journal: Journal, *,
                 intrinsics: CameraIntrinsics | None = None, mount: Mount | None = None,
                 finder: SiteFinder | None = None, vtime: bool = False,
                 vtime_compute_s: float | None = 0.05,
                 truth_fn: Callable[[], dict[str, Any]] | None = None,
                 trace: Callable[[dict[str, Any]], None] | None = None) -> None:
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
        self.params = dm.MachineParams.from_config(cfg)
        self.monitor = TriggerMonitor(cfg.triggers, cfg.vehicle.motor_count,
                                      cfg.vehicle.battery_cells)
        self.ctl_params = ControllabilityParams(link_timeout_s=cfg.triggers.link_timeout_s)
        self.machine = sm.Machine()
        self.vtime = vtime
        self._compute = Compute(vtime, vtime_compute_s)
        self.truth_fn = truth_fn
        self.trace = trace  # every trigger, state change, action and mode change (replay)
        self.stats = AppStats()
        self.done = asyncio.Event()
        self._events: asyncio.Queue[Any] | None = None
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task[Any]] = []
        self._err_text_t: dict[str, float] = {}  # where -> last GCS error text t_s
        # inputs gathered between ticks
        self._gcs_t_s: float | None = None
        self._operator: str | None = None
        self._failsafe_attr: ModeAttribution | None = None  # for the trigger monitor
        # supervisor memory (the policies' state)
        self._silenced = False  # a pilot took over: nothing is sent until the next flight
        self._link_ok = True
        self._response: ResponseCheck | None = None
        self._touch = Touchdown()
        self._last_track_t = -math.inf
        self._last_recheck_t = -math.inf
        self._last_preselect_t = -math.inf
        # the parts
        self.thrust = ThrustLossGuidance(cfg.vehicle, cfg.vehicle.motor_count,
                                         cfg.triggers.thrust_saturation_pwm_us)
        self.executor = CommandExecutor(adapter, cfg.autopilot, journal, self.now, self.post)
        self.recorder = SelectionRecorder(journal, self.stats, self.now)
        self.vision = VisionWorker(
            cfg, camera, self.finder, FramePoses(self.tracker, cfg.camera.capture_pose,
                                                 CaptureFusionParams.from_config(cfg)),
            self.recorder, journal, now=self.now, post=self.post, status=self._status,
            compute=self._compute, snapshot=self.vision_snapshot,
            reverify_agl_m=self.params.reverify_agl_m[0], stopped=self._stop.is_set,
            on_error=self._error)
        # issue 15: one track per ground site over frames, fused capture-time poses, depth
        self.vision.tracks = AppSiteTracks.from_config(
            cfg, self.intrinsics, self.mount).bind(self.vision.poses.capture)
        self.glide = attach_glide(self)  # fixed-wing glide supervisor hook (issue 17)

    @property
    def camera_ok(self) -> bool:
        return self.vision.camera_ok

    # ------------------------------------------------------------------ lifecycle
    def now(self) -> float:
        # loop.time() is thread-safe (get_running_loop() would raise in a worker thread)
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
        self.journal.write("note", self.now(), text=self.vision.tracks.depth_note())  # issue 15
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
            for t in self._tasks + [x for x in (self.executor.task, self.vision.task) if x]:
                t.cancel()
            for t in self._tasks:
                with contextlib.suppress(BaseException):
                    await t
            self.journal.write("end", self.now(), state=self.machine.state,
                               task_errors=self.stats.task_errors)
            self.journal.flush()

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
        await mavlink_requests(self.link, self.request_operator)

    def request_operator(self, reason: str) -> None:
        """An operator asked for a forced landing (MAVLink or the local socket)."""
        self._operator = reason or "operator request"
        self.journal.write("operator", self.now(), reason=self._operator)

    # ------------------------------------------------------------------ context
    def _vehicle(self, st: VehicleState) -> dm.Vehicle | None:
        return observe(st, self.cfg, self._touch.landed)

    def _urgent(self) -> bool:
        tr = self.machine.trigger
        return tr is not None and tr.cause == Cause.THRUST_LOSS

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

    def drift_prediction(self) -> DriftPrediction | None:
        """Where the vehicle will come down if it cannot steer (thrust loss)."""
        st = self.tracker.state
        return self.thrust.prediction(st, self._vehicle(st))

    def reach_snapshot(self) -> ReachSnapshot:
        """What reachability needs, frozen now (:mod:`companion.reachable`)."""
        v, s = self.cfg.vehicle, self.cfg.selection
        now = self.now()
        urgent = self._urgent()
        return ReachSnapshot(now, urgent, self.drift_prediction() if urgent else None,
                             self._time_left(now), v.cruise_speed_mps, v.max_descent_rate_mps,
                             s.time_margin_s, v.motor_failure_sink_mps, v.motor_failure_speed_mps)

    def vision_snapshot(self) -> VisionSnapshot:
        """What a vision job may know, frozen now (the worker gets this, never the app)."""
        reach = self.reach_snapshot()
        return VisionSnapshot(reach.t_s, reach, reach.urgent, reach.drift)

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
            if self.trace is not None:
                self._trace_step(ctx.t_s, e, old.state, new.state, actions)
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

    def _trace_step(self, t: float, e: Any, old: sm.State, new: sm.State, actions: list[Any]
                    ) -> None:
        assert self.trace is not None
        if isinstance(e, sm.Trigger):
            self.trace({"t_s": t, "kind": "trigger", "cause": e.event.cause.value,
                        "severity": e.event.severity.name, "detail": e.event.detail})
        if new != old:
            self.trace({"t_s": t, "kind": "state", "from": old.value, "to": new.value})

    def _trace_action(self, t: float, a: Any, **extra: Any) -> None:
        if self.trace is not None:
            self.trace({"t_s": t, "kind": "action", **sm.action_to_dict(a), **extra})

    def _on_state(self, old: sm.State, new: sm.State, t: float) -> None:
        log.info("state %s -> %s", old.value, new.value)
        self.stats.states.append((t, new.value))
        self.journal.write("state", t, old=old, new=new, note=self.machine.note)
        if new == sm.State.TRIGGERED:
            self._silenced = False
            self._response = None
        if new == sm.State.LANDED:
            self._touchdown(t)
        if new in (sm.State.LANDED, sm.State.YIELDED):
            self.done.set()
        if new == sm.State.MONITORING:
            self._silenced = False
            self._touch = Touchdown(False, self._touch.still_since_s)
            self.done.clear()

    def _touchdown(self, t: float) -> None:
        p = self.tracker.state.position
        if p is None:
            return
        data = touchdown_data(p.lat_deg, p.lon_deg, self.machine.site, self.stats.states,
                              self._truth())
        self.stats.touchdown = {"t_s": t, "lat_deg": p.lat_deg, "lon_deg": p.lon_deg, **data}
        self.journal.touchdown(t, p.lat_deg, p.lon_deg, **data)

    def _truth(self) -> dict[str, Any] | None:
        """The simulator's truth (scenarios), None without it or when it fails."""
        if self.truth_fn is None:
            return None
        with contextlib.suppress(Exception):
            return self.truth_fn()
        return None

    # ------------------------------------------------------------------ actions
    def _status(self, text: str, severity: int) -> None:
        self._execute(dm.SendStatus(text, severity), self._ctx())

    def _execute(self, a: Any, ctx: sm.Context) -> Any:
        """Run one action; returns a follow-up event to dispatch at once (or None)."""
        if not isinstance(a, (dm.CheckControllability, *COMMAND_KINDS)):
            self._trace_action(ctx.t_s, a)  # (motion commands: as sent, in _command)
        if self.glide is not None and self.glide.handles(a):  # fixed-wing glide hook
            return self.glide.execute(a, ctx)
        if isinstance(a, dm.SendStatus):
            self.journal.write("status", ctx.t_s, text=a.text, severity=a.severity)
            try:
                self.link.send_statustext(a.text, a.severity)
            except Exception as e:  # noqa: BLE001
                log.warning("STATUSTEXT not sent: %s", e)
            return None
        if isinstance(a, dm.CheckControllability):
            v = assess(self.tracker.state, ctx.t_s, self.ctl_params)
            self.journal.write("controllability", ctx.t_s, ok=v.ok, detail=v.detail)
            return sm.Controllability(v.ok, v.detail)
        if isinstance(a, dm.RequestSelection):
            self._request_vision(a)
            return None
        if isinstance(a, dm.StopCommanding):
            # a pilot took over: nothing more is sent until the next flight; otherwise (the
            # autopilot's own LAND flies) only the command in flight is dropped
            if self.machine.state == sm.State.YIELDED:
                self._silenced = True
                self.stats.yield_t_s = ctx.t_s
            self.executor.cancel()
            self.vision.cancel()
            self.journal.write("yield", ctx.t_s, reason=a.reason)
            return None
        if isinstance(a, dm.ResumeCommanding):
            self._silenced = False
            self.adapter.release_to_companion(a.reason)
            self.journal.write("resume", ctx.t_s, reason=a.reason)
            return None
        if isinstance(a, (dm.Reposition, dm.LandHere, dm.DeployParachute)):
            self._command(a, ctx.t_s)
            return None
        log.warning("unknown action %r", a)
        return None

    def _command(self, a: Motion, t: float) -> None:
        """The one way out for a motion command. Nothing goes after a yield, nor once the
        adapter has attributed a change to a pilot (its latch is set at the heartbeat itself,
        before the state machine hears of it)."""
        if self._silenced or self.adapter.is_pilot_in_control():
            self.stats.commands_after_yield += int(self._silenced)
            why = "yielded" if self._silenced else "pilot in control"
            self.journal.write("suppressed", t, action=sm.action_to_dict(a), why=why)
            self._trace_action(t, a, suppressed=why)
            return
        self.executor.cancel()
        kind = COMMAND_KINDS[type(a)]
        if self.stats.first_command_t_s is None:
            self.stats.first_command_t_s = t
            self.stats.first_command = kind
        if kind is CommandKind.REPOSITION and self.stats.first_reposition_t_s is None:
            self.stats.first_reposition_t_s = t
            self.stats.first_command_wall_s = time.perf_counter()
            self.stats.charged_at_command_s = self._compute.charged_s
        if (isinstance(a, dm.Reposition) and a.purpose is dm.MotionPurpose.SITE
                and self._urgent() and self.cfg.vehicle.motor_failure_aim_off):
            st = self.tracker.state
            a, aim = self.thrust.aim_off(a, t, st, self._vehicle(st))
            if aim is not None:
                self.journal.write("aim", t, site_ne_m=aim.site_ne_m, aim_ne_m=aim.aim_ne_m,
                                   drift_ne_m=aim.drift_ne_m, spinning=aim.spinning)
        if kind is CommandKind.REPOSITION and self.machine.site is not None:
            self.stats.chosen_site = self.machine.site
            self.recorder.mark_chosen(self.machine.site)
        self.journal.write("command", t, cmd=kind, action=sm.action_to_dict(a),
                           state=self.machine.state)
        self._trace_action(t, a)
        if isinstance(a, dm.Reposition) and self._response is None and not self._urgent():
            # (after a thrust loss the vehicle is sluggish by nature: no response check)
            self._response = ResponseCheck(self.ctl_params)
            v = self._vehicle(self.tracker.state)
            if v is not None:
                self._response.start(t, sm.horizontal_m(v.lat_deg, v.lon_deg, a.lat_deg,
                                                        a.lon_deg))
        self.executor.send(a)

    # ------------------------------------------------------------------ mode changes
    def _on_mode_change(self, att: ModeAttribution) -> None:
        """One attributed mode change (decided in the adapter; this only routes it)."""
        t, ch = self.now(), att.change
        self.journal.write("mode", t, old=ch.old, new=ch.new, name=ch.new_name,
                           system_status=ch.system_status, who=att.cause.value, why=att.why)
        if att.cause is ModeCause.FAILSAFE:
            self._failsafe_attr = att
        if self.trace is not None and att.cause is not ModeCause.OURS:
            self.trace({"t_s": t, "kind": "mode", "who": att.cause.value, "mode": ch.new.value,
                        "why": att.why})
        if self.machine.state not in sm.ACTIVE or att.cause is ModeCause.OURS:
            return
        if att.cause is ModeCause.PILOT:
            self.stats.pilot_change_t_s = t
        self.post(sm.ModeChange(att.cause, ch.new))

    # ------------------------------------------------------------------ the tick
    def _tick(self) -> None:
        st = self.tracker.state
        now = self.now()
        self.thrust.sample(st)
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
                self.stats.charged_at_trigger_s = self._compute.charged_s
            self._dispatch(sm.Trigger(e))
        link_ok = self._ctx().link_ok
        if link_ok != self._link_ok:
            self._link_ok = link_ok
            self.journal.write("link", now, ok=link_ok)
            if link_ok and self.machine.state in sm.ACTIVE:
                self._resend_after_link()
        if now - self._last_track_t >= TRACK_PERIOD_S:
            self._last_track_t = now
            self._track(st, now)
        self._watch_response(st, now)
        self._watch_touchdown(st, now)
        self._maybe_recheck(now)
        self._maybe_reaim(now)
        self._maybe_preselect(now)
        if self.glide is not None:  # fixed-wing glide hook
            self.glide.tick(now)
        self._dispatch(sm.Tick())
