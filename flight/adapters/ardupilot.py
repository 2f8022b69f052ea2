"""ArduPilot adapters: :class:`ArduPilotCopter` (and :class:`ArduPilotPlane`).

What real ArduPilot honours (``BEHAVIOUR.md``, Copter 4.7.0-dev):

- modes by DO_SET_MODE (param1 1 = custom, param2 custom_mode); GUIDED is refused (FAILED,
  "Mode change to GUIDED failed: requires position") without a position, e.g. after GPS loss —
  raised as :class:`CommandRejected` with that text in ``detail``;
- NAV_TAKEOFF as COMMAND_LONG, param7 = altitude above home, in GUIDED and armed;
- DO_REPOSITION only as COMMAND_INT (COMMAND_LONG is UNSUPPORTED), param2 = 1 CHANGE_MODE
  (→ GUIDED), frame GLOBAL_RELATIVE_ALT_INT (the frame the real vehicle was flown with), lat/lon
  degE7; ``param1`` speed is ignored, so a ground speed is sent as DO_CHANGE_SPEED;
- SET_POSITION_TARGET_GLOBAL_INT works only in GUIDED (:meth:`goto_setpoint`);
- NAV_LAND / DO_SET_MODE LAND land where the vehicle is: land on a site by repositioning first
  (:meth:`AdapterBase.land_at`).
"""

from __future__ import annotations

import logging
import math

from flight.adapters.base import AdapterBase
from flight.errors import CommandRejected, LinkTimeout, NotSupported, PilotInControl
from flight.link import mavlink
from flight.state import ardupilot_custom_mode
from flight.telemetry import FlightMode

log = logging.getLogger(__name__)

#: streams the companion needs, Hz (ArduPilot sends almost nothing until asked)
ARDUPILOT_STREAMS_HZ: dict[str, float] = {
    "ATTITUDE": 10, "GLOBAL_POSITION_INT": 10, "LOCAL_POSITION_NED": 5, "GPS_RAW_INT": 5,
    "SYS_STATUS": 2, "BATTERY_STATUS": 2, "EKF_STATUS_REPORT": 2, "EXTENDED_SYS_STATE": 2,
    "HOME_POSITION": 0.5, "VFR_HUD": 5, "SERVO_OUTPUT_RAW": 5, "SYSTEM_TIME": 1,
    "DISTANCE_SENSOR": 5, "RANGEFINDER": 5,
}


class ArduPilotCopter(AdapterBase):
    """ArduCopter (see module docstring)."""

    streams_hz = ARDUPILOT_STREAMS_HZ

    def _vtype(self) -> int:
        return self.state.vehicle_type or mavlink.MAV_TYPE_QUADROTOR

    def _recent_text(self, since_s: float) -> str:
        texts = [s.text for s in self.tracker.statustexts if s.t_s >= since_s - 0.05]
        return "; ".join(texts[-3:])

    async def configure_streams(self, rates_hz: dict[str, float] | None = None) -> dict[str, str]:
        """REQUEST_DATA_STREAM(ALL, 2 Hz), then SET_MESSAGE_INTERVAL per stream, then request
        AUTOPILOT_VERSION and HOME_POSITION. Returns {message: ACK result}."""
        self.link.request_data_stream_all(2)
        return await super().configure_streams(rates_hz)

    async def set_mode(self, mode: FlightMode) -> None:
        """DO_SET_MODE and wait for the HEARTBEAT to show it (3 s)."""
        custom = ardupilot_custom_mode(mode, self._vtype())
        cur = self.state.mode
        self._expect(mode, cur, commanded=mode)
        t0 = self.link.now_s()
        try:
            await self._long(mavlink.MAV_CMD_DO_SET_MODE,
                             (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom),
                             f"mode {mode.value} ({custom})")
        except CommandRejected as exc:
            await self.link.clock.sleep(0.05)  # the firmware's reason arrives with the ACK
            exc.detail = self._recent_text(t0)
            raise CommandRejected(exc.result, exc.command, exc.want, exc.detail) from None
        await self.wait_mode(mode, 3.0)
        self._expect(mode)

    async def takeoff(self, alt_rel_m: float, wait: bool = True) -> None:
        """Wait until ready to arm (:meth:`arm_when_ready`, bounded by ``ready_timeout_s``),
        GUIDED, arm, NAV_TAKEOFF to ``alt_rel_m`` above home; waits until within 1 m."""
        if not (math.isfinite(alt_rel_m) and 1.0 <= alt_rel_m <= 1000.0):
            raise ValueError(f"alt_rel_m = {alt_rel_m!r} outside 1..1000")

        async def guided() -> None:  # refused ("requires position") until the EKF has one
            if self.state.mode is not FlightMode.GUIDED:
                await self.set_mode(FlightMode.GUIDED)

        if self.state.armed:
            await guided()
        else:
            await self.arm_when_ready(self.ready_timeout_s, self.ready_progress, guided)
        self._expect(FlightMode.GUIDED)
        await self._long(mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, alt_rel_m),
                         f"takeoff to {alt_rel_m:.1f} m")
        if wait:
            await self.wait_altitude(alt_rel_m, 1.0, timeout_s=alt_rel_m / 1.0 + 30.0)

    def _rel_frame(self, alt_amsl_m: float) -> tuple[int, float]:
        home = self.state.home
        if home is not None:
            return mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, alt_amsl_m - home.alt_amsl_m
        return mavlink.MAV_FRAME_GLOBAL_INT, alt_amsl_m

    async def reposition(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
        ground_speed_mps: float | None = None,
    ) -> None:
        """DO_REPOSITION (COMMAND_INT, CHANGE_MODE → GUIDED). FAILED without a position."""
        self._check_target(lat_deg, lon_deg, alt_amsl_m)
        frame, z = self._rel_frame(alt_amsl_m)
        cur = self.state.mode
        self._expect(FlightMode.GUIDED, cur, commanded=FlightMode.GUIDED)
        t0 = self.link.now_s()
        try:
            await self._int(
                mavlink.MAV_CMD_DO_REPOSITION, frame,
                (-1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan),
                int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), z,
                f"reposition to {lat_deg:.7f},{lon_deg:.7f} at {alt_amsl_m:.1f} m AMSL",
            )
        except CommandRejected as exc:
            await self.link.clock.sleep(0.05)
            raise CommandRejected(exc.result, exc.command, exc.want,
                                  self._recent_text(t0)) from None
        self._expect(FlightMode.GUIDED)
        if ground_speed_mps is not None:
            await self.set_speed(ground_speed_mps)

    async def set_speed(self, ground_speed_mps: float) -> None:
        """DO_CHANGE_SPEED (ground speed) for the following GUIDED targets."""
        if not (math.isfinite(ground_speed_mps) and 0.1 <= ground_speed_mps <= 50):
            raise ValueError(f"ground_speed_mps = {ground_speed_mps!r} outside 0.1..50")
        await self._long(mavlink.MAV_CMD_DO_CHANGE_SPEED, (1, ground_speed_mps, -1, 0),
                         f"ground speed {ground_speed_mps:.1f} m/s", check=False)

    def goto_setpoint(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (position only, type_mask 0x0FF8). Honoured only in
        GUIDED; no ACK (watch the position). Refused after a pilot took over."""
        self._check_target(lat_deg, lon_deg, alt_amsl_m)
        if self.modes.commands_blocked:
            raise PilotInControl("position setpoint", self.state.mode_name)
        frame, z = self._rel_frame(alt_amsl_m)
        sysid, compid = self.link.target_ids()
        self.link.send(self.link.mav.set_position_target_global_int_encode(
            int(self.link.now_s() * 1000) & 0xFFFFFFFF, sysid, compid, frame, 0x0FF8,
            int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), z, 0, 0, 0, 0, 0, 0, 0, 0))

    async def land_here(self) -> None:
        """LAND mode: descends where it is and disarms after touchdown."""
        await self.set_mode(FlightMode.LAND)

    async def hold(self) -> None:
        """GUIDED and a reposition to the current position (BRAKE is not in every build)."""
        pos = self.state.position
        if pos is None:
            raise LinkTimeout("a position to hold", 0.0, "no GLOBAL_POSITION_INT yet")
        await self.reposition(pos.lat_deg, pos.lon_deg, pos.alt_amsl_m)


class ArduPilotPlane(ArduPilotCopter):
    """ArduPlane: NAV_LAND is UNSUPPORTED (BEHAVIOUR.md); DO_REPOSITION makes it circle the
    point. Glide landings (mission upload) are a later issue."""

    async def takeoff(self, alt_rel_m: float, wait: bool = True) -> None:
        await self.set_mode(FlightMode.TAKEOFF)
        await self.arm()
        if wait:
            await self.wait_altitude(alt_rel_m, 5.0, timeout_s=120.0)

    async def land_here(self) -> None:
        raise NotSupported("ArduPlane has no NAV_LAND: a landing needs a mission (later issue)")

    async def land_at(self, lat_deg: float, lon_deg: float, alt_amsl_m: float | None = None,
                      tolerance_m: float = 0.5, timeout_s: float | None = None) -> float:
        raise NotSupported("ArduPlane land_at: glide landing by mission is not implemented yet")
