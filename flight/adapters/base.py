"""The :class:`AutopilotAdapter` protocol and the behaviour both firmwares share.

An adapter turns intentions ("land at this lat/lon") into what the firmware really honours
(``../shared/data/sitl/BEHAVIOUR.md``) and confirms them from telemetry. All methods are
``async``, use the link's injected clock (simulated time under :func:`sitl.vtime.run`) and
raise typed errors: :class:`CommandRejected` (the autopilot said no), :class:`LinkTimeout`
(nothing, or not the expected state, came back in time), :class:`NotSupported`.

Pilot override: the modes each command leads to are expected (:func:`flight.modes.command_modes`);
every other armed mode change is attributed by the one :class:`flight.modes.ModeAttributor`
(the autopilot's failsafe only with the firmware's own evidence; otherwise a pilot). After a
pilot change ``is_pilot_in_control()`` stays True and **every command is refused here**
(:class:`flight.errors.PilotInControl`) — whatever the caller asks — until
:meth:`AdapterBase.release_to_companion` (an operator asked again, or the next flight). While
a change is still being attributed (its failsafe text may follow), commands wait for it.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Awaitable, Callable
from typing import Any, Protocol, runtime_checkable

from flight.adapters.ready import arm_when_ready, wait_ready
from flight.errors import CommandRejected, LinkTimeout, NotSupported, PilotInControl
from flight.geodesy import distance_m
from flight.link import MavLink, mavlink
from flight.modes import ModeAttribution, ModeAttributor, ModeCause
from flight.readiness import ReadinessParams, UnmetCheck, unmet_checks
from flight.state import StateTracker
from flight.telemetry import FlightMode, LandedState, VehicleState
from flight.validation import check_range

log = logging.getLogger(__name__)



@runtime_checkable
class AutopilotAdapter(Protocol):
    """What the companion may ask of any autopilot."""

    link: MavLink
    tracker: StateTracker
    modes: ModeAttributor

    @property
    def state(self) -> VehicleState: ...

    async def set_mode(self, mode: FlightMode) -> None: ...
    async def arm(self) -> None: ...
    async def disarm(self, force: bool = False) -> None: ...
    async def takeoff(self, alt_rel_m: float, wait: bool = True) -> None: ...
    async def reposition(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
        ground_speed_mps: float | None = None,
    ) -> None: ...
    async def wait_arrival(
        self, lat_deg: float, lon_deg: float, tolerance_m: float = 0.5,
        timeout_s: float | None = None,
    ) -> float: ...
    async def land_at(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float | None = None,
        tolerance_m: float = 0.5, timeout_s: float | None = None,
    ) -> float: ...
    async def land_here(self) -> None: ...
    async def hold(self) -> None: ...
    async def deploy_parachute(self) -> None: ...
    async def wait_disarmed(self, timeout_s: float = 120.0) -> VehicleState: ...
    def is_pilot_in_control(self) -> bool: ...
    def release_to_companion(self, reason: str) -> None: ...

    @property
    def last_commanded_mode(self) -> FlightMode | None: ...


class AdapterBase:
    """Shared machinery. Subclasses implement the firmware-specific commands."""

    streams_hz: dict[str, float] = {}  # message name -> rate the app asks for (per firmware)

    def __init__(self, link: MavLink, tracker: StateTracker | None = None) -> None:
        self.link = link
        self.tracker = tracker or StateTracker().attach(link)
        self.cmd = link.commands
        self._last_commanded: FlightMode | None = None
        self.modes = ModeAttributor().attach(self.tracker)
        self.acks: list[Any] = []  # every CommandAck, for reports
        self.stream_acks: dict[str, str] = {}
        # set by make_adapter once the streams are configured: a link that comes back (the
        # autopilot rebooted, the TCP/serial link was reopened) gets them requested again —
        # a rebooted ArduPilot streams nothing on a port until asked
        self.restream_on_regain = False
        self.restreams = 0
        self._link_was_lost = False
        self._restream_task: asyncio.Task[None] | None = None
        if hasattr(link, "add_link_listener"):
            link.add_link_listener(self._on_link_event)

    def _on_link_event(self, ev: Any) -> None:
        if ev.lost:
            self._link_was_lost = True
            return
        if not (self._link_was_lost and self.restream_on_regain):
            return
        self._link_was_lost = False
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        if self._restream_task is None or self._restream_task.done():
            self._restream_task = loop.create_task(self._restream(), name="adapter-restream")

    async def _restream(self) -> None:
        try:
            self.stream_acks = await self.configure_streams()
            self.restreams += 1
            log.warning("link regained: streams requested again (%s)",
                        ", ".join(f"{k} {v}" for k, v in sorted(self.stream_acks.items())))
        except Exception as exc:  # noqa: BLE001 - must never raise into the link
            log.warning("link regained but re-requesting the streams failed: %s", exc)

    # -- state -------------------------------------------------------------------------------

    @property
    def state(self) -> VehicleState:
        return self.tracker.state

    @property
    def last_commanded_mode(self) -> FlightMode | None:
        return self._last_commanded

    @property
    def overrides(self) -> list[ModeAttribution]:
        """Every armed mode change we did not command, attributed, since we first commanded."""
        return [a for a in self.modes.history if a.engaged and a.cause is not ModeCause.OURS]

    @property
    def last_override(self) -> ModeAttribution | None:
        ov = self.overrides
        return ov[-1] if ov else None

    def is_pilot_in_control(self) -> bool:
        """True from a pilot's mode change on, until :meth:`release_to_companion`."""
        return self.modes.pilot is not None

    def release_to_companion(self, reason: str) -> None:
        """An operator asked the companion again (or the vehicle disarmed): commands may go."""
        self.modes.release(reason)

    def _expect(self, *modes: FlightMode, commanded: FlightMode | None = None) -> None:
        """The modes the command about to go (or gone) may lead to; never clears a pilot's
        latch."""
        self.modes.expect(modes)
        self._last_commanded = commanded if commanded is not None else (modes[0] if modes else None)

    async def _gate(self, want: str) -> None:
        """Refuse every command after a pilot took over; wait while a mode change is still
        being attributed (its failsafe text may be a few hundred ms behind)."""
        m = self.modes
        if m.pending is not None and m.pilot is None:
            wait_s = m.params.text_after_s + 1.0
            try:
                await self.tracker.wait_for(lambda _s: m.pending is None, wait_s,
                                            "mode change attributed")
            except LinkTimeout:
                raise PilotInControl(want, self.state.mode_name,
                                     "mode change not attributed: assumed the pilot's") from None
        if m.pilot is not None:
            raise PilotInControl(want, m.pilot.change.new_name, m.pilot.why)

    # -- waiting -----------------------------------------------------------------------------

    async def wait_state(
        self, pred: Callable[[VehicleState], bool], timeout_s: float, want: str
    ) -> VehicleState:
        return await self.tracker.wait_for(pred, timeout_s, want)

    async def wait_mode(self, mode: FlightMode, timeout_s: float = 3.0) -> VehicleState:
        return await self.wait_state(lambda s: s.mode is mode, timeout_s, f"mode {mode.value}")

    async def wait_armed(self, armed: bool = True, timeout_s: float = 5.0) -> VehicleState:
        return await self.wait_state(lambda s: s.armed is armed, timeout_s,
                                     "armed" if armed else "disarmed")

    async def wait_disarmed(self, timeout_s: float = 120.0) -> VehicleState:
        return await self.wait_armed(False, timeout_s)

    async def wait_altitude(
        self, alt_rel_m: float, tolerance_m: float = 1.0, timeout_s: float = 60.0
    ) -> VehicleState:
        return await self.wait_state(
            lambda s: s.position is not None and abs(s.position.alt_rel_m - alt_rel_m) <= tolerance_m,
            timeout_s, f"relative altitude {alt_rel_m:.1f} ± {tolerance_m} m",
        )

    def distance_to(self, lat_deg: float, lon_deg: float) -> float:
        pos = self.state.position
        if pos is None:
            return math.inf
        return distance_m(pos.lat_deg, pos.lon_deg, lat_deg, lon_deg)

    async def wait_arrival(
        self, lat_deg: float, lon_deg: float, tolerance_m: float = 0.5,
        timeout_s: float | None = None, settle_speed_mps: float = 0.3,
    ) -> float:
        """Wait until within ``tolerance_m`` of the point and slower than ``settle_speed_mps``
        horizontally; returns the remaining distance. Timeout default: distance / 2 m/s + 20 s.
        Raises :class:`LinkTimeout` (with where we are) or, when a pilot takes over on the way,
        :class:`CommandRejected` with result ``PILOT_OVERRIDE``."""
        d0 = self.distance_to(lat_deg, lon_deg)
        if timeout_s is None:
            timeout_s = (d0 / 2.0 if math.isfinite(d0) else 60.0) + 20.0

        def arrived(s: VehicleState) -> bool:
            if self.is_pilot_in_control():
                return True
            p = s.position
            if p is None:
                return False
            vn, ve, _ = p.vel_ned_mps
            return (distance_m(p.lat_deg, p.lon_deg, lat_deg, lon_deg) <= tolerance_m
                    and math.hypot(vn, ve) <= settle_speed_mps)

        await self.wait_state(arrived, timeout_s,
                              f"arrival within {tolerance_m} m of {lat_deg:.7f},{lon_deg:.7f}")
        if self.is_pilot_in_control():
            raise CommandRejected("PILOT_OVERRIDE", "reposition", "arrival",
                                  f"pilot switched to {self.state.mode_name}")
        return self.distance_to(lat_deg, lon_deg)

    # -- readiness (wait like a ground station before arming; see flight/adapters/ready.py) --

    readiness_params: ReadinessParams | None = None  # None = ReadinessParams()
    #: how long takeoff waits for readiness and retries ARM (a cold real ArduCopter needs ≈ 44 s)
    ready_timeout_s: float = 120.0
    #: called by takeoff while waiting: ``progress(unmet_checks, waited_s)`` (the CLI prints it)
    ready_progress: Callable[[list[UnmetCheck], float], None] | None = None
    arm_attempts: int = 0  # ARM commands sent by arm_when_ready, for reports

    def unmet_checks(self) -> list[UnmetCheck]:
        """The readiness checks the current state fails (:func:`flight.readiness.unmet_checks`)."""
        return unmet_checks(self.state, self.readiness_params)

    async def wait_ready(self, timeout_s: float, progress: Any = None) -> VehicleState:
        """See :func:`flight.adapters.ready.wait_ready`."""
        return await wait_ready(self, timeout_s, progress)

    async def arm_when_ready(self, timeout_s: float = 120.0, progress: Any = None,
                             before_arm: Callable[[], Awaitable[None]] | None = None) -> int:
        """See :func:`flight.adapters.ready.arm_when_ready`."""
        return await arm_when_ready(self, timeout_s, progress, before_arm)

    # -- common commands ---------------------------------------------------------------------

    async def _long(self, cmd: int, params: tuple[float, ...], want: str, **kw: Any) -> Any:
        await self._gate(want)
        ack = await self.cmd.command_long(cmd, params, want=want, **kw)
        self.acks.append(ack)
        return ack

    async def _int(self, cmd: int, frame: int, params: tuple[float, ...], x: int, y: int,
                   z: float, want: str, **kw: Any) -> Any:
        await self._gate(want)
        ack = await self.cmd.command_int(cmd, frame, params, x, y, z, want=want, **kw)
        self.acks.append(ack)
        return ack

    async def arm(self) -> None:
        if self.state.armed:
            return
        await self._long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), "arm")
        await self.wait_armed(True, 5.0)

    async def disarm(self, force: bool = False) -> None:
        await self._long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, 21196 if force else 0), "disarm")
        await self.wait_armed(False, 5.0)

    async def deploy_parachute(self) -> None:
        """MAV_CMD_DO_PARACHUTE RELEASE. Raises :class:`CommandRejected` when the firmware has
        no parachute configured (UNSUPPORTED/DENIED)."""
        self._expect(*FlightMode, commanded=FlightMode.OTHER)
        await self._long(mavlink.MAV_CMD_DO_PARACHUTE, (mavlink.PARACHUTE_RELEASE,),
                         "parachute release", retries=1)

    def _check_target(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> None:
        for name, v, lo, hi in (("lat_deg", lat_deg, -90, 90), ("lon_deg", lon_deg, -180, 180),
                                ("alt_amsl_m", alt_amsl_m, -500, 10000)):
            check_range(name, float(v), lo, hi)

    async def land_at(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float | None = None,
        tolerance_m: float = 0.5, timeout_s: float | None = None,
    ) -> float:
        """Reposition over the point (at ``alt_amsl_m``, default the current altitude), confirm
        arrival within ``tolerance_m`` and settled, then land in place (both firmwares ignore a
        NAV_LAND lat/lon). Returns the horizontal error at the moment the land was commanded."""
        if alt_amsl_m is None:
            pos = self.state.position
            if pos is None:
                raise LinkTimeout("a position to land from", 0.0, "no GLOBAL_POSITION_INT yet")
            alt_amsl_m = pos.alt_amsl_m
        await self.reposition(lat_deg, lon_deg, alt_amsl_m)
        err = await self.wait_arrival(lat_deg, lon_deg, tolerance_m, timeout_s)
        await self.land_here()
        return err

    async def wait_landed(self, timeout_s: float = 120.0) -> VehicleState:
        return await self.wait_state(
            lambda s: not s.armed or s.landed_state is LandedState.ON_GROUND, timeout_s, "landed")

    # -- to be provided by subclasses ------------------------------------------------------

    async def configure_streams(self, rates_hz: dict[str, float] | None = None) -> dict[str, str]:
        """SET_MESSAGE_INTERVAL per stream of ``streams_hz`` (or ``rates_hz``), then request
        AUTOPILOT_VERSION and HOME_POSITION. Returns {message: ACK result or "TIMEOUT"}."""
        out: dict[str, str] = {}
        for name, hz in (rates_hz or self.streams_hz).items():
            try:
                ack = await self.cmd.set_message_interval(name, hz, timeout_s=0.5, retries=1,
                                                          check=False)
                out[name] = ack.result_name
            except LinkTimeout:
                out[name] = "TIMEOUT"
        for msg in ("AUTOPILOT_VERSION", "HOME_POSITION"):
            try:
                ack = await self.cmd.command_long(
                    mavlink.MAV_CMD_REQUEST_MESSAGE, (getattr(mavlink, f"MAVLINK_MSG_ID_{msg}"),),
                    want=f"request {msg}", timeout_s=0.5, retries=1, check=False)
                out[f"REQUEST_{msg}"] = ack.result_name
            except LinkTimeout:
                out[f"REQUEST_{msg}"] = "TIMEOUT"
        return out

    async def set_mode(self, mode: FlightMode) -> None:
        raise NotSupported(f"{type(self).__name__}.set_mode")

    async def takeoff(self, alt_rel_m: float, wait: bool = True) -> None:
        raise NotSupported(f"{type(self).__name__}.takeoff")

    async def hold(self) -> None:
        raise NotSupported(f"{type(self).__name__}.hold")

    async def reposition(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
        ground_speed_mps: float | None = None,
    ) -> None:
        raise NotSupported(f"{type(self).__name__}.reposition")

    async def land_here(self) -> None:
        raise NotSupported(f"{type(self).__name__}.land_here")

