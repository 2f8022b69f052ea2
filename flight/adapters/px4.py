"""PX4 adapter (:class:`Px4`, multicopter; room for fixed-wing).

What real PX4 v1.16 honours (``BEHAVIOUR.md``):

- DO_SET_MODE (param1 1, param2 main mode, param3 sub mode) is answered **twice**: ACCEPTED,
  then the real result (e.g. TEMPORARILY_REJECTED for POSCTL without manual control) — the
  second ACK decides;
- NAV_TAKEOFF param7 is an **AMSL** altitude (home AMSL + wanted height); AUTO.TAKEOFF then
  AUTO.LOITER;
- DO_REPOSITION as COMMAND_INT, frame GLOBAL, param2 = 1 CHANGE_MODE, z **AMSL** (any frame's z
  is taken as AMSL), param4 yaw in radians (NaN = keep), param1 ground speed (-1 = default);
  the mode stays AUTO.LOITER (Hold) while it flies; it also pulls PX4 out of its own failsafe
  AUTO.LAND;
- SET_POSITION_TARGET_* is ignored outside OFFBOARD;
- NAV_LAND (lat/lon NaN) lands where it is: land on a site by repositioning first.
"""

from __future__ import annotations

import logging
import math

from flight.adapters.base import AdapterBase
from flight.errors import CommandRejected, LinkTimeout
from flight.link import mavlink
from flight.state import px4_custom_mode
from flight.telemetry import FlightMode

log = logging.getLogger(__name__)

#: streams the companion needs, Hz (PX4's Onboard link streams most of them by default)
PX4_STREAMS_HZ: dict[str, float] = {
    "ATTITUDE": 10, "ATTITUDE_QUATERNION": 10, "GLOBAL_POSITION_INT": 10,
    "LOCAL_POSITION_NED": 10, "GPS_RAW_INT": 5, "SYS_STATUS": 2, "BATTERY_STATUS": 2,
    "ESTIMATOR_STATUS": 2, "EXTENDED_SYS_STATE": 2, "HOME_POSITION": 0.5, "VFR_HUD": 5,
    "SERVO_OUTPUT_RAW": 5, "SYSTEM_TIME": 1, "DISTANCE_SENSOR": 5, "TIMESYNC": 1,
}


class Px4(AdapterBase):
    """PX4 multicopter (see module docstring)."""

    streams_hz = PX4_STREAMS_HZ

    def _home_amsl_m(self) -> float:
        st = self.state
        if st.home is not None:
            return st.home.alt_amsl_m
        if st.position is not None:
            return st.position.alt_amsl_m - st.position.alt_rel_m
        raise LinkTimeout("HOME_POSITION or GLOBAL_POSITION_INT", 0.0, "neither received yet")

    async def set_mode(self, mode: FlightMode) -> None:
        """DO_SET_MODE; the second ACK decides; then wait for the HEARTBEAT (3 s)."""
        main, sub = px4_custom_mode(mode)
        cur = self.state.mode
        self._expect(mode, cur, commanded=mode)
        t0 = self.link.now_s()
        try:
            await self._long(mavlink.MAV_CMD_DO_SET_MODE,
                             (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub),
                             f"mode {mode.value} ({main}.{sub})", acks=2)
        except CommandRejected as exc:
            await self.link.clock.sleep(0.05)
            texts = [s.text for s in self.tracker.statustexts if s.t_s >= t0 - 0.05]
            raise CommandRejected(exc.result, exc.command, exc.want, "; ".join(texts[-3:])) from None
        await self.wait_mode(mode, 3.0)
        self._expect(mode)

    async def takeoff(self, alt_rel_m: float, wait: bool = True) -> None:
        """Wait until ready to arm (:meth:`arm_when_ready`, bounded by ``ready_timeout_s``),
        arm, NAV_TAKEOFF to home AMSL + ``alt_rel_m``; waits for Hold within 1 m."""
        if not (math.isfinite(alt_rel_m) and 1.0 <= alt_rel_m <= 1000.0):
            raise ValueError(f"alt_rel_m = {alt_rel_m!r} outside 1..1000")
        self._expect(FlightMode.TAKEOFF, FlightMode.HOLD, self.state.mode,
                     commanded=FlightMode.TAKEOFF)
        await self.arm_when_ready(self.ready_timeout_s, self.ready_progress)
        amsl = self._home_amsl_m() + alt_rel_m
        await self._long(mavlink.MAV_CMD_NAV_TAKEOFF,
                         (0, 0, 0, math.nan, math.nan, math.nan, amsl),
                         f"takeoff to {alt_rel_m:.1f} m ({amsl:.1f} m AMSL)")
        self._expect(FlightMode.TAKEOFF, FlightMode.HOLD, commanded=FlightMode.TAKEOFF)
        if wait:  # PX4 ends its takeoff by switching to Hold (AUTO.LOITER) near the altitude
            t_sent = self.link.now_s()
            await self.wait_state(
                lambda s: s.mode is FlightMode.HOLD and s.heartbeat_t_s is not None
                and s.heartbeat_t_s > t_sent + 1.0 and s.position is not None
                and abs(s.position.alt_rel_m - alt_rel_m) <= 1.0,
                alt_rel_m / 1.0 + 30.0, f"Hold at {alt_rel_m:.1f} m after takeoff")

    async def reposition(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
        ground_speed_mps: float | None = None, yaw_rad: float = math.nan,
    ) -> None:
        """DO_REPOSITION COMMAND_INT frame GLOBAL, CHANGE_MODE, z AMSL; stays in Hold."""
        self._check_target(lat_deg, lon_deg, alt_amsl_m)
        speed = -1.0 if ground_speed_mps is None else float(ground_speed_mps)
        if ground_speed_mps is not None and not (0.1 <= speed <= 50):
            raise ValueError(f"ground_speed_mps = {ground_speed_mps!r} outside 0.1..50")
        self._expect(FlightMode.HOLD, self.state.mode, commanded=FlightMode.HOLD)
        await self._int(
            mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL,
            (speed, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, yaw_rad),
            int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), alt_amsl_m,
            f"reposition to {lat_deg:.7f},{lon_deg:.7f} at {alt_amsl_m:.1f} m AMSL",
        )
        self._expect(FlightMode.HOLD, commanded=FlightMode.HOLD)

    async def land_here(self) -> None:
        """NAV_LAND with NaN lat/lon: AUTO.LAND at the current position."""
        self._expect(FlightMode.LAND, self.state.mode, commanded=FlightMode.LAND)
        nan = math.nan
        await self._long(mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, nan, nan, nan, nan), "land here")
        await self.wait_mode(FlightMode.LAND, 3.0)
        self._expect(FlightMode.LAND)

    async def hold(self) -> None:
        await self.set_mode(FlightMode.HOLD)
