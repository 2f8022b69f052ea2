"""The messages the simulated ArduPilot builds its own way (HEARTBEAT, AUTOPILOT_VERSION, SYS_STATUS
with the failsafes' health bits, BATTERY_STATUS, EKF_STATUS_REPORT flags and variances, VFR_HUD,
RC_CHANNELS, SIMSTATE, VIBRATION, HOME_POSITION only once a cold boot set the EKF origin,
POSITION_TARGET_GLOBAL_INT echoing a reposition). A mixin of
:class:`sitl.ardupilot.ArduPilotBase`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from sitl.ardupilot_failsafes import _ArduPilotFailsafes
from sitl.autopilot import M

if TYPE_CHECKING:
    from sitl.coldstart import ColdStart

_SYS_PRESENT = 0x5371FC2F
_SYS_ENABLED = 0x52619C2F
_SYS_HEALTH = 0x57719C2F
_ZXY = M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL


class _ArduPilotTelemetry(_ArduPilotFailsafes):
    """``build_<MESSAGE>`` for the streams and requests; state lives on the flavour."""

    if TYPE_CHECKING:  # provided by ArduPilotBase
        cold: ColdStart | None
        target_geo_echo: tuple[float, float, float] | None

        def base_mode(self) -> int: ...
        def system_status(self) -> int: ...
        def rc_value(self, ch: int) -> int: ...
        def _cold_failures(self) -> tuple[str, ...]: ...

    def build_HEARTBEAT(self) -> Any:
        return self.mav.heartbeat_encode(self.MAV_TYPE, self.MAV_AUTOPILOT, self.base_mode(),
                                         self.mode, self.system_status(), 3)

    def build_AUTOPILOT_VERSION(self) -> Any:
        return self.mav.autopilot_version_encode(
            64495, 67567616, 0, 0, 0, [57, 48, 55, 48, 48, 57, 55, 55], [0] * 8, [0] * 8, 0, 0,
            0, [55, 100, 49, 50, 49, 57, 99, 55, 99, 52, 99, 53, 52, 48, 52, 97, 97, 0])

    def home_q(self) -> list[float]:
        nan = float("nan")
        return [nan, nan, nan, nan]

    def build_HOME_POSITION(self) -> Any:
        if self.cold is not None and not self.cold.home_set(self.t):
            return None  # no home until the EKF origin is set
        return super().build_HOME_POSITION()

    def sys_health(self) -> int:
        h = _SYS_HEALTH & ~self.health_clear
        if self.armed:
            h |= _ZXY
        cold_failing = self.cold is not None and bool(self._cold_failures())
        if cold_failing or (self.cold is None and not self.ekf_ready) or self._batt_level:
            h &= ~M.MAV_SYS_STATUS_PREARM_CHECK
        if not self.pos_ok and self.ekf_failsafe:
            h &= ~M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        return h

    def build_SYS_STATUS(self) -> Any:
        b = self.sim.battery
        en = _SYS_ENABLED | (_ZXY if self.armed else 0)
        return self.mav.sys_status_encode(
            _SYS_PRESENT, en, self.sys_health(), 0, int(b.voltage_v * 1000),
            int(b.current_a * 100), int(round(b.remaining_frac * 100)), 0, 0, 0, 0, 0, 0)

    def charge_state(self) -> int:
        return (M.MAV_BATTERY_CHARGE_STATE_OK, M.MAV_BATTERY_CHARGE_STATE_LOW,
                M.MAV_BATTERY_CHARGE_STATE_CRITICAL)[self._batt_level]

    def build_BATTERY_STATUS(self) -> Any:
        b = self.sim.battery
        volts = [int(b.voltage_v * 1000)] + [65535] * 9
        return self.mav.battery_status_encode(
            0, 0, 0, 32767, volts, int(b.current_a * 100), int(b.consumed_mah), 0,
            int(round(b.remaining_frac * 100)), 0, self.charge_state(), [0, 0, 0, 0], 0, 0)

    def ekf_flags(self) -> int:
        if not self.ekf_ready:
            return 0 if self.cold is None else self.cold.ekf_flags(self.t)
        if self.pos_ok:
            return 0x33F
        if self.gps_lost_t is not None and self.t - self.gps_lost_t > 15.3:
            return 0xA7
        return 0x25

    def build_EKF_STATUS_REPORT(self) -> Any:
        bad = not self.pos_ok
        return self.mav.ekf_status_report_encode(self.ekf_flags(), 0.003, 1.2 if bad else 0.0004,
                                                 0.0001, 0.03, 0.0, 0.0)

    def build_VFR_HUD(self) -> Any:
        v = self.truth_vel()
        alt = self.ned_to_geo(*self.est_pos_ned())[2]
        tr = self.sim.truth
        return self.mav.vfr_hud_encode(tr.airspeed_mps, math.hypot(v[0], v[1]),
                                       int(self.heading_deg()), int(round(self.throttle() * 100)),
                                       alt, -v[2])

    def build_RC_CHANNELS(self) -> Any:
        ch = [self.rc_value(i) for i in range(8)] + [0] * 10
        return self.mav.rc_channels_encode(self.time_boot_ms, 8, *ch, 255)

    def build_SIMSTATE(self) -> Any:
        tr = self.sim.truth
        return self.mav.simstate_encode(tr.roll_rad, tr.pitch_rad, tr.yaw_rad, 0.0, 0.0, -9.8,
                                        0.0, 0.0, 0.0, int(round(tr.lat_deg * 1e7)),
                                        int(round(tr.lon_deg * 1e7)))

    def build_VIBRATION(self) -> Any:
        return self.mav.vibration_encode(self.time_usec, 0.01, 0.01, 0.01, 0, 0, 0)

    def build_POSITION_TARGET_GLOBAL_INT(self) -> Any:
        if self.target_geo_echo is None:
            return None
        lat, lon, alt = self.target_geo_echo
        return self.mav.position_target_global_int_encode(
            self.time_boot_ms, 0, 0x0FF8, int(round(lat * 1e7)), int(round(lon * 1e7)), alt,
            0, 0, 0, 0, 0, 0, 0, 0)
