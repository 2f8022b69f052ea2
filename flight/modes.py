"""Who changed the flight mode: us, the autopilot's own failsafe, or a pilot.

The one mode attribution of the project: the adapter (live), the app (through the adapter) and
``forcedland replay`` all use :class:`ModeAttributor`, fed by the same
:class:`flight.state.StateTracker`. Rules (``../shared/data/sitl/BEHAVIOUR.md`` and the
recordings in ``../shared/data/sitl``):

- a change into a mode our last command leads to (:func:`command_modes`) is **ours**;
- a change is the **autopilot's failsafe** only with the firmware's own evidence for it: the
  new mode is one that firmware's failsafes select (:func:`failsafe_modes`: ArduCopter RTL /
  SMART_RTL / LAND / BRAKE, PX4 Hold / RTL / Land, and PX4's offboard-loss action out of
  OFFBOARD), *and* either HEARTBEAT.system_status rose to CRITICAL/EMERGENCY at that very
  heartbeat, or a failsafe STATUSTEXT that no earlier change used came up to
  ``text_before_s`` before it or ``text_after_s`` after it (ArduPilot sends "Battery
  Failsafe" / "GCS Failsafe" / "EKF Failsafe…" / "Radio Failsafe" in the same millisecond
  right *after* its mode heartbeat; PX4 sends "Failsafe activated" 0.1–0.7 s *before*), or —
  PX4 only — system_status rose to CRITICAL/EMERGENCY up to ``status_before_s`` before it and
  no earlier change used that rise: PX4 holds for COM_FAIL_ACT_T (5 s) before its failsafe
  action (battery: Hold, then Land), and on its onboard link (where a companion sits) it sends
  no STATUSTEXT at all (measured beside the real PX4 1.16 SIH), so the rise is its only word;
- texts that end a failsafe ("Radio Failsafe Cleared", "… restored", "… OK") never count;
- everything else is a **pilot** (RC mode switch, GCS): when in doubt, it is the pilot.

A change into a failsafe mode whose evidence has not come yet is *pending* for at most
``text_after_s`` (commands are held meanwhile: :attr:`ModeAttributor.commands_blocked`), then
decided. A pilot attribution latches: :attr:`ModeAttributor.pilot` stays set — whatever we
command afterwards — until :meth:`ModeAttributor.release` (an operator asked again, or the
vehicle disarmed: the next flight).
"""

from __future__ import annotations

import enum
import logging
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from flight.link import Subscription
from flight.state import ModeChange, StatusChange, StatusText
from flight.telemetry import FIXED_WING_TYPES, Autopilot, FlightMode
from flight.validation import check_range

log = logging.getLogger(__name__)

MAV_STATE_CRITICAL = 5
MAV_STATE_EMERGENCY = 6
_FAILSAFE_STATES = (MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY)


class Word(str, enum.Enum):
    """An enum whose members are their words: equal to, printed and journalled as the string
    (``f"{CommandKind.LAND}"`` is ``land``)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class ModeCause(Word):
    OURS = "ours"
    FAILSAFE = "failsafe"
    PILOT = "pilot"


class CommandKind(Word):
    """What the companion asks of the autopilot (for the modes it leads to)."""

    REPOSITION = "reposition"
    LAND = "land"
    PARACHUTE = "parachute"
    TAKEOFF = "takeoff"
    HOLD = "hold"


def command_modes(autopilot: Autopilot, kind: CommandKind) -> frozenset[FlightMode]:
    """The modes a command puts the vehicle in (BEHAVIOUR.md): ArduPilot flies a reposition in
    GUIDED, PX4 in Hold (AUTO.LOITER); both land in LAND; after a parachute anything goes."""
    px4 = autopilot is Autopilot.PX4
    if kind is CommandKind.REPOSITION:
        return frozenset({FlightMode.HOLD}) if px4 else frozenset({FlightMode.GUIDED})
    if kind is CommandKind.LAND:
        return frozenset({FlightMode.LAND})
    if kind is CommandKind.TAKEOFF:
        return (frozenset({FlightMode.TAKEOFF, FlightMode.HOLD}) if px4
                else frozenset({FlightMode.GUIDED}))
    if kind is CommandKind.HOLD:
        return frozenset({FlightMode.HOLD}) if px4 else frozenset({FlightMode.GUIDED})
    return frozenset(FlightMode)


def failsafe_modes(autopilot: Autopilot, vehicle_type: int, old: FlightMode
                   ) -> frozenset[FlightMode]:
    """Modes the firmware's own failsafes select (its defaults and documented actions)."""
    M = FlightMode
    if autopilot is Autopilot.PX4:
        modes = {M.HOLD, M.RTL, M.LAND}
        if old is M.OFFBOARD:  # COM_OBL_RC_ACT: position, altitude, manual, RTL, land, hold
            modes |= {M.POSITION, M.ALT_HOLD, M.MANUAL}
        return frozenset(modes)
    if autopilot is Autopilot.ARDUPILOT:
        if vehicle_type in FIXED_WING_TYPES:  # FS_SHORT_ACTN / FS_LONG_ACTN, RTL_AUTOLAND
            return frozenset({M.RTL, M.HOLD, M.CIRCLE, M.LAND, M.AUTO})
        return frozenset({M.RTL, M.LAND, M.HOLD})  # RTL, SMART_RTL, AUTO_RTL, LAND, BRAKE
    return frozenset()


_FAILSAFE_START = re.compile(
    r"fail-?safe|battery \d* ?is (low|critical)|low battery|critical battery|"
    r"emergency battery|ekf variance|geofence|fence breach", re.IGNORECASE)
_FAILSAFE_END = re.compile(
    r"\b(cleared|clear|restored|ok|regained|recovered|resolved|deactivated|ended|off)\b",
    re.IGNORECASE)


def is_failsafe_text(text: str) -> bool:
    """A STATUSTEXT that *starts* a failsafe ("Radio Failsafe", "Failsafe activated", "Battery
    1 is low …"); one that ends one ("Radio Failsafe Cleared") is not."""
    if text.startswith("FL:"):  # a companion's own words, never the firmware's evidence
        return False
    return bool(_FAILSAFE_START.search(text)) and not _FAILSAFE_END.search(text)


@dataclass(frozen=True, slots=True)
class AttributionParams:
    text_before_s: float = 2.0  # s, 0..10: a failsafe text this long before a change counts
    text_after_s: float = 0.3  # s, 0..2: ... and this long after it (the change is pending)
    # s, 0..30: PX4: a system_status rise this long before a change into a failsafe mode
    # counts (its failsafe delay COM_FAIL_ACT_T is 5 s by default)
    status_before_s: float = 6.0

    def __post_init__(self) -> None:
        check_range("AttributionParams.text_before_s", self.text_before_s, 0.0, 10.0)
        check_range("AttributionParams.text_after_s", self.text_after_s, 0.0, 2.0)
        check_range("AttributionParams.status_before_s", self.status_before_s, 0.0, 30.0)


@dataclass(frozen=True, slots=True)
class ModeAttribution:
    """An armed mode change and who made it; ``t_s`` is when it was decided."""

    t_s: float
    change: ModeChange
    cause: ModeCause
    why: str
    engaged: bool = True  # we had commanded (since the last release) when it was decided


class ModeAttributor:
    """The fold over the tracker's mode changes and texts (see module docstring)."""

    def __init__(self, params: AttributionParams | None = None) -> None:
        self.params = params or AttributionParams()
        self.expected: frozenset[FlightMode] = frozenset()
        self.engaged = False  # we have commanded since the last release
        self.pilot: ModeAttribution | None = None  # latched pilot attribution
        self.pending: ModeChange | None = None
        self.history: list[ModeAttribution] = []
        self._texts: list[StatusText] = []  # failsafe texts not yet used by a change
        self._rises: list[float] = []  # t_s of system_status rises not yet used by a change
        self._listeners: list[Callable[[ModeAttribution], None]] = []

    # -- wiring ----------------------------------------------------------------------------
    def attach(self, tracker: Any) -> ModeAttributor:
        """Feed from a :class:`flight.state.StateTracker` (live or replay alike)."""
        tracker.add_mode_listener(self.on_change)
        tracker.add_text_listener(self.on_text)
        tracker.add_status_listener(self.on_status)
        tracker.add_update_listener(self.poll)
        return self

    def add_listener(self, fn: Callable[[ModeAttribution], None]) -> None:
        """Call ``fn(attribution)`` synchronously at each decision."""
        self._listeners.append(fn)

    def subscribe(self, maxsize: int = 32) -> Subscription[ModeAttribution]:
        """Bounded queue of the decisions (for an asyncio task)."""
        sub: Subscription[ModeAttribution] = Subscription(
            maxsize, lambda s: self._listeners.remove(s.put) if s.put in self._listeners else None)
        self._listeners.append(sub.put)
        return sub

    # -- what we command -------------------------------------------------------------------
    def expect(self, modes: Iterable[FlightMode]) -> None:
        """Modes our command in flight may put the vehicle in (replaces the previous set)."""
        self.expected = frozenset(modes)
        self.engaged = True
        ch = self.pending
        if ch is not None and ch.new in self.expected:  # our command explains it after all
            self.pending = None
            self._decide(ch.t_s, ch, ModeCause.OURS, "commanded")

    def release(self, reason: str) -> None:
        """Clear the pilot latch: an operator asked again, or the next flight."""
        if self.pilot is not None:
            log.warning("pilot latch released: %s", reason)
        self.pilot = None
        self.pending = None
        self.engaged = False
        self.expected = frozenset()

    @property
    def commands_blocked(self) -> bool:
        """No command that moves the vehicle or changes its mode may be sent."""
        return self.pilot is not None or self.pending is not None

    # -- the fold --------------------------------------------------------------------------
    def on_text(self, text: StatusText) -> None:
        if not is_failsafe_text(text.text):
            return
        self._texts.append(text)
        self._texts = [s for s in self._texts if text.t_s - s.t_s <= self.params.text_before_s]
        ch = self.pending
        if ch is not None and text.t_s - ch.t_s <= self.params.text_after_s:
            self.pending = None
            self._texts.remove(text)
            self._decide(text.t_s, ch, ModeCause.FAILSAFE, f"failsafe text {text.text!r}")

    def on_status(self, sc: StatusChange) -> None:
        """A heartbeat's system_status changed: a rise into CRITICAL / EMERGENCY is kept as
        evidence (for ``status_before_s``) until a change uses it."""
        if sc.new in _FAILSAFE_STATES and (sc.old not in _FAILSAFE_STATES or sc.new > sc.old):
            self._rises = [r for r in self._rises if sc.t_s - r <= self.params.status_before_s]
            self._rises.append(sc.t_s)

    def poll(self, t_s: float) -> None:
        ch = self.pending
        if ch is not None and t_s - ch.t_s > self.params.text_after_s:
            self.pending = None
            self._decide(t_s, ch, ModeCause.PILOT,
                         f"no failsafe evidence within {self.params.text_after_s:.1f} s")

    def on_change(self, ch: ModeChange) -> None:
        first = self.pending
        if first is not None:  # a second change before the first was decided: not a failsafe
            self.pending = None
            self._decide(ch.t_s, first, ModeCause.PILOT, f"followed by {ch.new_name}")
        if not ch.armed or ch.new is FlightMode.UNKNOWN:
            return
        if self.engaged and ch.new in self.expected:
            self._decide(ch.t_s, ch, ModeCause.OURS, "commanded")
            return
        eligible = ch.new in failsafe_modes(ch.autopilot, ch.vehicle_type, ch.old)
        if not eligible:
            self._decide(ch.t_s, ch, ModeCause.PILOT, f"{ch.new_name} is no failsafe action")
            return
        rose = (ch.system_status in _FAILSAFE_STATES
                and ch.old_system_status not in _FAILSAFE_STATES)
        if rose:
            self._rises = [r for r in self._rises if r != ch.t_s]  # used by this change
            self._decide(ch.t_s, ch, ModeCause.FAILSAFE, "system_status rose to CRITICAL")
            return
        recent = [s for s in self._texts
                  if 0.0 <= ch.t_s - s.t_s <= self.params.text_before_s]
        if recent:
            self._texts.remove(recent[-1])
            self._decide(ch.t_s, ch, ModeCause.FAILSAFE, f"failsafe text {recent[-1].text!r}")
            return
        rises = [r for r in self._rises if 0.0 <= ch.t_s - r <= self.params.status_before_s]
        if rises and ch.autopilot is Autopilot.PX4 and ch.system_status in _FAILSAFE_STATES:
            self._rises.remove(rises[-1])
            self._decide(ch.t_s, ch, ModeCause.FAILSAFE,
                         f"system_status CRITICAL since {ch.t_s - rises[-1]:.1f} s "
                         "(PX4's failsafe delay)")
            return
        self.pending = ch  # ArduPilot's text follows its heartbeat: wait a moment

    def _decide(self, t_s: float, ch: ModeChange, cause: ModeCause, why: str) -> None:
        att = ModeAttribution(t_s, ch, cause, why, self.engaged)
        self.history.append(att)
        if cause is ModeCause.PILOT and self.engaged and self.pilot is None:
            self.pilot = att
        if cause is not ModeCause.OURS:
            log.log(logging.WARNING if self.engaged else logging.INFO, "mode %s -> %s: %s (%s)",
                    ch.old.value, ch.new_name, cause.value, why)
        for fn in self._listeners:
            try:
                fn(att)
            except Exception:  # noqa: BLE001 - a listener must not break the fold
                log.exception("mode-attribution listener failed")
