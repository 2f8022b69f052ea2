"""Decode the MAVLink stream into one current :class:`flight.telemetry.VehicleState`.

Public API
----------
``StateTracker(target_sysid=None, target_compid=None, statustext_max=64)``
    ``tracker.update(msg, t_s) -> bool`` decodes one pymavlink message that arrived at companion
    time ``t_s`` (True when it changed the state); ``tracker.state`` is the latest frozen
    snapshot. ``tracker.attach(link)`` feeds it from a :class:`flight.link.MavLink` (and marks
    ``link_lost``). Change notification: ``tracker.subscribe(maxsize=1)`` is a bounded
    drop-oldest queue of snapshots, one per decoded update (maxsize 1 = always the freshest);
    ``await tracker.wait_for(pred, timeout_s, want)`` returns the first snapshot for which
    ``pred(state)`` holds (:class:`LinkTimeout` otherwise); ``tracker.subscribe_statustext()``
    gives the autopilot's STATUSTEXTs (chunks reassembled), ``tracker.subscribe_mode_changes()``
    every HEARTBEAT mode change as :class:`ModeChange`; ``tracker.statustexts`` the last ones.
``normalise_mode(autopilot, vehicle_type, custom_mode) -> (FlightMode, name)``
    ArduCopter / ArduPlane / PX4 ``custom_mode`` → normalised mode and firmware mode name.
``ardupilot_custom_mode(mode, vehicle_type)`` / ``px4_custom_mode(mode)``
    The reverse, used by the adapters.
``tracker.time``
    The :class:`flight.clock.TimeMapper` (autopilot boot time → companion clock) fed from every
    message's ``time_boot_ms``/``time_usec`` and TIMESYNC; re-exported here as ``TimeMapper``.

Units: MAVLink encodings (degE7, mm, cm, cdeg, mV, cA) are converted here (the per-message
field decoders: :mod:`flight.state_decoders`). Non-finite or
out-of-range values never reach the snapshot: the field keeps its previous value and
``invalid_values`` counts the rejection.
"""

from __future__ import annotations

import asyncio
import collections
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from flight.clock import TimeMapper
from flight.decoding import (
    EKF_ATTITUDE,
    EKF_CONST_POS_MODE,
    EKF_GPS_GLITCH,
    EKF_POS_HORIZ_ABS,
    EKF_UNINITIALIZED,
    EKF_VELOCITY_HORIZ,
    _f,
    _text,
    firmware_version_string,
)
from flight.errors import LinkTimeout
from flight.mode_tables import (
    ARDUCOPTER_MODES,
    ARDUPLANE_MODES,
    PX4_AUTO_SUB_MODES,
    PX4_MAIN_AUTO,
    PX4_MAIN_MODES,
    ardupilot_custom_mode,
    normalise_mode,
    px4_custom_mode,
)
from flight.state_decoders import _FieldDecoders
from flight.subscription import Subscription
from flight.telemetry import Autopilot, FlightMode, StatusText, VehicleState
from flight.tlog_decode import tlog_messages

log = logging.getLogger(__name__)

@dataclass(frozen=True, slots=True)
class StatusChange:
    """HEARTBEAT.system_status (MAV_STATE) changed from ``old`` to ``new`` at ``t_s``."""

    t_s: float
    old: int
    new: int


@dataclass(frozen=True, slots=True)
class ModeChange:
    """A HEARTBEAT mode change seen by the tracker."""

    t_s: float
    old: FlightMode
    new: FlightMode
    old_raw: int
    new_raw: int
    new_name: str
    system_status: int
    armed: bool
    old_system_status: int = -1  # MAV_STATE of the heartbeat before (-1: none)
    autopilot: Autopilot = Autopilot.UNKNOWN
    vehicle_type: int = 0  # MAV_TYPE


class StateTracker(_FieldDecoders):
    """Keeps a :class:`VehicleState` current from decoded messages (see module docstring); what
    each message means for the fields is :mod:`flight.state_decoders`."""

    def __init__(
        self,
        target_sysid: int | None = None,
        target_compid: int | None = None,
        statustext_max: int = 64,
    ) -> None:
        self.target_sysid = target_sysid
        self.target_compid = target_compid
        self._f: dict[str, Any] = {"t_s": 0.0}
        self._snapshot: VehicleState | None = None
        self._texts: collections.deque[StatusText] = collections.deque(maxlen=statustext_max)
        self._chunks: dict[int, list[str]] = {}
        self.time = TimeMapper()
        self.decoded = 0
        self.ignored = 0
        self.invalid_values = 0
        self.mode_changes: collections.deque[ModeChange] = collections.deque(maxlen=64)
        self._state_subs: list[Any] = []
        self._text_subs: list[Any] = []
        self._mode_subs: list[Any] = []
        self._mode_listeners: list[Callable[[ModeChange], None]] = []
        self._text_listeners: list[Callable[[StatusText], None]] = []
        self._status_listeners: list[Callable[[StatusChange], None]] = []
        self._update_listeners: list[Callable[[float], None]] = []
        self._waiters: list[tuple[Callable[[VehicleState], bool], asyncio.Future[VehicleState]]] = []
        self._link: Any = None
        self._hb_count = 0
        self._battery_source = ""
        self.version = 0
        self._handlers: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._heartbeat,
            "GLOBAL_POSITION_INT": self._global_position,
            "LOCAL_POSITION_NED": self._local_position,
            "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "GPS_RAW_INT": self._gps,
            "SYS_STATUS": self._sys_status,
            "BATTERY_STATUS": self._battery_status,
            "EKF_STATUS_REPORT": self._ekf,
            "ESTIMATOR_STATUS": self._estimator_status,
            "EXTENDED_SYS_STATE": self._ext_sys_state,
            "HOME_POSITION": self._home,
            "DISTANCE_SENSOR": self._distance_sensor,
            "RANGEFINDER": self._rangefinder,
            "SERVO_OUTPUT_RAW": self._servo,
            "VFR_HUD": self._vfr_hud,
            "STATUSTEXT": self._statustext,
            "SYSTEM_TIME": self._system_time,
            "TIMESYNC": self._timesync,
            "CURRENT_MODE": self._current_mode,
            "AUTOPILOT_VERSION": self._autopilot_version,
            "SIM_STATE": self._sim_state,
            "HIL_STATE_QUATERNION": self._hil_state_quaternion,
            "WIND": self._wind,
            "WIND_COV": self._wind_cov,
            "ESC_TELEMETRY_1_TO_4": self._esc_telemetry,
            "EFI_STATUS": self._efi_status,
            "RPM": self._rpm,
        }

    # -- wiring ------------------------------------------------------------------------------

    def attach(self, link: Any) -> StateTracker:
        """Decode every message of ``link`` (a :class:`flight.link.MavLink`)."""
        self._link = link
        if self.target_sysid is None and link.config.target_sysid is not None:
            self.target_sysid = link.config.target_sysid
        link.add_listener(self.update)
        link.add_link_listener(self._on_link_event)
        return self

    def _on_link_event(self, ev: Any) -> None:
        self._set(ev.t_s, link_lost=bool(ev.lost))
        self._changed()

    def subscribe(self, maxsize: int = 1) -> Any:
        """Bounded drop-oldest queue of snapshots, one per decoded update."""
        sub: Subscription[VehicleState] = Subscription(
            maxsize, lambda s: self._state_subs.remove(s) if s in self._state_subs else None
        )
        self._state_subs.append(sub)
        return sub

    def subscribe_statustext(self, maxsize: int = 64) -> Any:
        """Bounded queue of :class:`StatusText` from the autopilot (reassembled chunks)."""
        sub: Subscription[StatusText] = Subscription(
            maxsize, lambda s: self._text_subs.remove(s) if s in self._text_subs else None
        )
        self._text_subs.append(sub)
        return sub

    def subscribe_mode_changes(self, maxsize: int = 16) -> Any:
        sub: Subscription[ModeChange] = Subscription(
            maxsize, lambda s: self._mode_subs.remove(s) if s in self._mode_subs else None
        )
        self._mode_subs.append(sub)
        return sub

    def add_mode_listener(self, fn: Callable[[ModeChange], None]) -> None:
        """Call ``fn(ModeChange)`` synchronously at the HEARTBEAT that shows a new mode."""
        self._mode_listeners.append(fn)

    def add_status_listener(self, fn: Callable[[StatusChange], None]) -> None:
        """Call ``fn(StatusChange)`` synchronously at the HEARTBEAT whose system_status
        (MAV_STATE) differs from the one before (before the mode listeners of that heartbeat)."""
        self._status_listeners.append(fn)

    def add_text_listener(self, fn: Callable[[StatusText], None]) -> None:
        """Call ``fn(StatusText)`` synchronously for each complete STATUSTEXT of the autopilot
        component itself (not a companion's or a gimbal's that shares its system id)."""
        self._text_listeners.append(fn)

    def add_update_listener(self, fn: Callable[[float], None]) -> None:
        """Call ``fn(t_s)`` after every decoded message (a clock for time-outs that follows
        the messages: the same live and in replay)."""
        self._update_listeners.append(fn)

    def _notify(self, fns: list[Callable[[Any], None]], arg: Any) -> None:
        for fn in fns:
            try:
                fn(arg)
            except Exception:  # noqa: BLE001 - a listener must not break decoding
                log.exception("tracker listener failed")

    async def wait_for(
        self, pred: Callable[[VehicleState], bool], timeout_s: float, want: str = "state"
    ) -> VehicleState:
        """Return the first snapshot (now or later) for which ``pred`` holds."""
        st = self.state
        if pred(st):
            return st
        fut: asyncio.Future[VehicleState] = asyncio.get_running_loop().create_future()
        entry = (pred, fut)
        self._waiters.append(entry)
        try:
            async with asyncio.timeout(timeout_s):
                return await fut
        except TimeoutError:
            raise LinkTimeout(want, timeout_s, _describe(self.state)) from None
        finally:
            if entry in self._waiters:
                self._waiters.remove(entry)

    # -- state -------------------------------------------------------------------------------

    @property
    def state(self) -> VehicleState:
        if self._snapshot is None:
            f = self._f
            f["statustexts"] = tuple(self._texts)
            f["autopilot_time_offset_s"] = self.time.offset_s()
            f["time_sync_source"] = self.time.source
            self._snapshot = VehicleState(**f)
        return self._snapshot

    @property
    def statustexts(self) -> tuple[StatusText, ...]:
        return tuple(self._texts)

    def _set(self, t_s: float, **kw: Any) -> None:
        self._f.update(kw)
        self._f["t_s"] = t_s
        self._snapshot = None

    def _stamp(self, boot_ms: Any, t_s: float) -> float:
        """Companion time of an autopilot ``time_boot_ms`` sample (arrival if unmapped)."""
        b = _f(boot_ms)
        if b is None or b <= 0:
            return t_s
        boot_s = b / 1000.0
        self.time.observe(boot_s, t_s)
        mapped = self.time.to_companion(boot_s)
        return t_s if mapped is None or mapped > t_s + 0.5 else min(mapped, t_s)

    def _stamp_us(self, usec: Any, t_s: float) -> float:
        u = _f(usec)
        if u is None or u <= 0 or u > 1e13:  # > 115 days since boot: a Unix time, not boot time
            return t_s
        return self._stamp(u / 1000.0, t_s)

    def _bad(self, what: str) -> None:
        self.invalid_values += 1
        log.debug("invalid value in %s", what)

    def update(self, msg: Any, t_s: float) -> bool:
        """Decode ``msg`` that arrived at ``t_s``. Never raises for bad content."""
        name = msg.get_type()
        h = self._handlers.get(name)
        if h is None:
            self.ignored += 1
            return False
        src = msg.get_srcSystem()
        if name not in ("HEARTBEAT",):
            tsys = self.target_sysid or self._f.get("sysid") or None
            if tsys is not None and src != tsys:
                self.ignored += 1
                return False
        try:
            h(msg, t_s)
        except Exception:  # noqa: BLE001 - a malformed field must not kill the link
            self.invalid_values += 1
            log.exception("decoding %s failed", name)
            return False
        self.decoded += 1
        self._changed()
        if self._update_listeners:
            self._notify(self._update_listeners, t_s)
        return True

    def _changed(self) -> None:
        self.version += 1
        if not (self._state_subs or self._waiters):
            return
        st = self.state
        for sub in self._state_subs:
            sub.put(st)
        if self._waiters:
            for pred, fut in list(self._waiters):
                if not fut.done():
                    try:
                        ok = pred(st)
                    except Exception:  # noqa: BLE001
                        ok = False
                    if ok:
                        fut.set_result(st)

    # -- the event and clock messages (the rest: flight/state_decoders.py) --------------------

    def _is_target_heartbeat(self, msg: Any) -> bool:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.target_sysid is not None:
            return src == self.target_sysid and (
                self.target_compid is None or comp == self.target_compid
            )
        if msg.type in (6, 18, 26, 27, 30, 5) or msg.autopilot == 8:  # GCS, companion, gimbal...
            return False
        known = self._f.get("sysid")
        if known:
            return src == known and comp == self._f.get("compid")
        return True

    def _heartbeat(self, msg: Any, t_s: float) -> None:
        if not self._is_target_heartbeat(msg):
            return
        ap = {3: Autopilot.ARDUPILOT, 12: Autopilot.PX4}.get(msg.autopilot, Autopilot.UNKNOWN)
        mode, name = normalise_mode(ap, msg.type, msg.custom_mode)
        armed = bool(msg.base_mode & 0x80)
        f = self._f
        old_mode, old_raw = f.get("mode", FlightMode.UNKNOWN), f.get("mode_raw", 0)
        old_status = int(f.get("system_status", -1) if self._hb_count else -1)
        self._set(
            t_s, autopilot=ap, vehicle_type=msg.type, sysid=msg.get_srcSystem(),
            compid=msg.get_srcComponent(), heartbeat_t_s=t_s, armed=armed, mode=mode,
            mode_raw=int(msg.custom_mode), mode_name=name, system_status=int(msg.system_status),
            base_mode=int(msg.base_mode),
        )
        if self._hb_count and old_status != msg.system_status:
            self._notify(self._status_listeners,
                         StatusChange(t_s, old_status, int(msg.system_status)))
        if self._hb_count and old_raw != msg.custom_mode:
            ch = ModeChange(t_s, old_mode, mode, old_raw, int(msg.custom_mode), name,
                            int(msg.system_status), armed, old_status, ap, int(msg.type))
            self.mode_changes.append(ch)
            for sub in self._mode_subs:
                sub.put(ch)
            self._notify(self._mode_listeners, ch)
        self._hb_count += 1

    def _statustext(self, msg: Any, t_s: float) -> None:
        chunk = _text(msg.text)
        sid = int(getattr(msg, "id", 0) or 0)
        if sid:
            parts = self._chunks.setdefault(sid, [])
            parts.append(chunk)
            if len(chunk) >= 50 and len(parts) < 8:
                return  # more chunks follow
            chunk = "".join(self._chunks.pop(sid))
        st = StatusText(t_s, int(msg.severity), chunk.strip())
        self._texts.append(st)
        for sub in self._text_subs:
            sub.put(st)
        self._set(t_s, last_statustext=st)
        if self._text_listeners and msg.get_srcComponent() == self._f.get("compid"):
            self._notify(self._text_listeners, st)

    def _system_time(self, msg: Any, t_s: float) -> None:
        self._stamp(msg.time_boot_ms, t_s)
        unix = _f(msg.time_unix_usec)
        self._set(t_s, autopilot_unix_time_s=(unix / 1e6) if unix else None)

    def _timesync(self, msg: Any, t_s: float) -> None:
        if msg.tc1 == 0:
            return  # a request from the autopilot (the link answers it)
        sent = msg.ts1 / 1e9  # our requests carry companion-clock nanoseconds in ts1
        if not 0 <= t_s - sent < 1.0:
            return  # not an answer to one of our recent requests
        self.time.observe_timesync(sent, msg.tc1 / 1e9, t_s)
        self._set(t_s)


def _describe(st: VehicleState) -> str:
    pos = st.position
    p = f"rel_alt {pos.alt_rel_m:.1f} m" if pos else "no position"
    return f"mode {st.mode.value} ({st.mode_name}), armed {st.armed}, {p}"


def replay_tlog(path: Any, tracker: StateTracker | None = None, msg_ids: Any = None) -> Any:
    """Feed a .tlog through a :class:`StateTracker`; yields ``(t_s, msg, state)`` after each
    decoded message (``msg_ids`` as in :func:`tlog_messages`)."""
    tr = tracker or StateTracker()
    for t_s, m in tlog_messages(path, msg_ids):
        if tr.update(m, t_s):
            yield t_s, m, tr.state


__all__ = [
    "ARDUCOPTER_MODES", "ARDUPLANE_MODES", "EKF_ATTITUDE", "EKF_CONST_POS_MODE",
    "EKF_GPS_GLITCH", "EKF_POS_HORIZ_ABS", "EKF_UNINITIALIZED", "EKF_VELOCITY_HORIZ",
    "PX4_AUTO_SUB_MODES", "PX4_MAIN_AUTO", "PX4_MAIN_MODES", "ModeChange", "StateTracker",
    "TimeMapper", "ardupilot_custom_mode", "firmware_version_string", "normalise_mode",
    "px4_custom_mode", "replay_tlog", "tlog_messages",
]
