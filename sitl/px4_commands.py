"""PX4 v1.16 COMMAND_LONG / COMMAND_INT semantics as recorded (``BEHAVIOUR.md``): DO_SET_MODE
answered with two ACKs, SET_MESSAGE_INTERVAL (0 = the default rate), REQUEST_MESSAGE, arm /
disarm with PX4's texts (home moved to where it disarmed), NAV_TAKEOFF param7 AMSL,
DO_REPOSITION z taken as AMSL whatever the frame and flown in AUTO.LOITER (param2 = 0:
UNSUPPORTED yet flown), NAV_LAND, MISSION_START, RTL, INJECT_FAILURE (DENIED when
SYS_FAILURE_EN = 0). A mixin of :class:`sitl.px4.PX4`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from sitl.autopilot import M
from sitl.px4_failsafes import _PX4Failsafes
from sitl.px4_modes import DEFAULT_STREAMS


class _PX4Commands(_PX4Failsafes):
    """Command handling; mode and guidance state live on :class:`sitl.px4.PX4`."""

    if TYPE_CHECKING:  # provided by PX4
        intended: str
        takeoff_d: float | None
        goto: tuple[float, float, float] | None
        goto_yaw: float | None
        target_geo: tuple[float, float, float] | None
        _pending_mode: tuple[float, str] | None
        _keep_goto: bool
        _takeoff_reported: bool
        _mode_before_land: str | None

        def _do_set_mode(self, main: int, sub: int, msg: Any, command: int) -> None: ...
        def schedule_mode(self, name: str, delay_s: float, user: bool = True) -> None: ...
        def set_mode_now(self, name: str, user: bool = True) -> None: ...
        def mode_available(self, name: str) -> bool: ...

    def handle_command(self, command: int, params: list[float], msg: Any, is_int: bool,
                       frame: int | None) -> None:
        c = M
        if command == c.MAV_CMD_DO_SET_MODE:
            self._do_set_mode(int(params[1]) if math.isfinite(params[1]) else 0,
                              int(params[2]) if math.isfinite(params[2]) else 0, msg, command)
            return
        result = self._command(command, params, msg, is_int, frame)
        if result is not None:
            self.ack(command, result, msg)

    def _msg_name(self, msg_id: int) -> str | None:
        cls = M.mavlink_map.get(msg_id)
        return None if cls is None else str(cls.msgname)

    def _command(self, command: int, params: list[float], msg: Any, is_int: bool,
                 frame: int | None) -> int | None:
        c = M
        if command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = self._msg_name(int(params[0])) if math.isfinite(params[0]) else None
            if name is None:
                return c.MAV_RESULT_DENIED
            iv = params[1]
            if iv == 0:
                hz = DEFAULT_STREAMS.get(name)
                self.set_interval(name, None if hz is None else 1.0 / hz)
            else:
                self.set_interval(name, None if iv < 0 else iv / 1e6)
            return c.MAV_RESULT_ACCEPTED
        if command in (c.MAV_CMD_REQUEST_MESSAGE, c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                       c.MAV_CMD_GET_HOME_POSITION):
            if command == c.MAV_CMD_REQUEST_MESSAGE:
                name = self._msg_name(int(params[0])) if math.isfinite(params[0]) else None
            elif command == c.MAV_CMD_GET_HOME_POSITION:
                name = "HOME_POSITION"
            else:
                name = "AUTOPILOT_VERSION"
            if name is None or not hasattr(self, "build_" + name):
                return c.MAV_RESULT_UNSUPPORTED
            self.ack(command, c.MAV_RESULT_ACCEPTED, msg)
            self.emit_once(name)
            return None
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm(params)
        if command == c.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                return c.MAV_RESULT_TEMPORARILY_REJECTED
            alt = params[6]
            if not math.isfinite(alt):
                d = self.home_ned[2] - self.p("MIS_TAKEOFF_ALT")
            else:
                d = self.sim.frame.alt0 - alt
            self._start_takeoff(d)
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_DO_REPOSITION:
            return self._cmd_reposition(params, is_int)
        if command == c.MAV_CMD_NAV_LAND:
            if self.intended not in ("AUTO.LAND", "AUTO.TAKEOFF"):
                self._mode_before_land = self.intended
            self.user_takes_over()
            self.statustext(M.MAV_SEVERITY_INFO, "Landing at current position")
            self._start_land(delay_s=0.5)
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_DO_SET_MISSION_CURRENT:
            return self.set_mission_current(params[0])
        if command == c.MAV_CMD_MISSION_START:
            if not self.mode_available("AUTO.MISSION") or not self.armed:
                return c.MAV_RESULT_DENIED
            self.user_takes_over()
            self.schedule_mode("AUTO.MISSION", 0.2)
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.user_takes_over()
            self.schedule_mode("AUTO.RTL", 0.2)
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_INJECT_FAILURE:
            if int(self.p("SYS_FAILURE_EN")) == 0:
                return c.MAV_RESULT_DENIED
            unit, ftype = int(params[0]), int(params[1])
            if unit == c.FAILURE_UNIT_SYSTEM_BATTERY and ftype == c.FAILURE_TYPE_OFF:
                self.battery_off()
            elif unit == c.FAILURE_UNIT_SENSOR_GPS and ftype == c.FAILURE_TYPE_OFF:
                self.gps_enabled = False
                self.gps_lost_t = self.t
            elif unit == c.FAILURE_UNIT_SENSOR_GPS and ftype == c.FAILURE_TYPE_OK:
                self.gps_enabled = True
                self.gps_lost_t = None
            return c.MAV_RESULT_ACCEPTED
        return c.MAV_RESULT_UNSUPPORTED

    def _cmd_arm(self, params: list[float]) -> int:
        if params[0] == 1.0:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            if not self.ekf_ready or self.gps_fix < 3 or self._batt_level >= 2:
                self.statustext(M.MAV_SEVERITY_CRITICAL,
                                "Arming denied: Resolve system health failures first")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self.armed = True
            self.had_failsafe = False
            self.statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
            self.hold_pos = self.est_pos_ned()
            self._takeoff_reported = False
            return M.MAV_RESULT_ACCEPTED
        if params[0] == 0.0:
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED
            if not self.landed and int(params[1]) != 21196:
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self._disarm("Disarmed by external command")
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.statustext(M.MAV_SEVERITY_INFO, text)
        self.takeoff_d = None
        self.goto = None
        # after the disarm PX4 shows the mode the user had before landing (as recorded)
        back = self._mode_before_land or self.intended
        if back in ("AUTO.LAND", "AUTO.TAKEOFF", "AUTO.RTL"):
            back = "AUTO.LOITER"
        self.mode_name = self.intended = back
        self._mode_before_land = None
        self.failsafe_active = False
        self._fs_action_active = False
        self._of_loss_fs = False
        # PX4 moves home to where it disarmed
        pos = self.est_pos_ned()
        self.home_ned = pos
        self.home_geo = self.ned_to_geo(*pos)

    def _start_takeoff(self, target_d: float) -> None:
        self.takeoff_d = target_d
        self.schedule_mode("AUTO.TAKEOFF", 1.0)

    def _takeoff_pending(self) -> bool:
        """A takeoff is flying or about to start (its AUTO.TAKEOFF switch is scheduled): the
        vehicle may sit on the ground armed without that being a landing."""
        if self.takeoff_d is None:
            return False
        pend = self._pending_mode
        return self.mode_name == "AUTO.TAKEOFF" or (pend is not None and pend[1] == "AUTO.TAKEOFF")

    def _start_land(self, delay_s: float = 0.0) -> None:
        if delay_s > 0:
            self.schedule_mode("AUTO.LAND", delay_s)
        else:
            self.set_mode_now("AUTO.LAND")

    def _cmd_reposition(self, params: list[float], is_int: bool) -> int:
        if not self.pos_ok:
            return M.MAV_RESULT_FAILED
        cur = self.est_pos_ned()
        if is_int:
            lat, lon = params[4] / 1e7, params[5] / 1e7
            valid = not (params[4] == 0 and params[5] == 0)
        else:
            lat, lon = params[4], params[5]
            valid = math.isfinite(lat) and math.isfinite(lon)
        if valid:
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return M.MAV_RESULT_DENIED
            n, e, _ = self.geo_to_ned(lat, lon, 0.0)
        else:
            n, e = cur[0], cur[1]
        z = params[6]
        d = self.sim.frame.alt0 - z if math.isfinite(z) else cur[2]  # z is AMSL, any frame
        flags = int(params[1]) if math.isfinite(params[1]) else 0
        if self.armed and not self.landed:
            self.user_takes_over()
            if self.mode_name != "AUTO.LOITER":
                self.schedule_mode("AUTO.LOITER", 1.0 if self.mode_name == "AUTO.LAND" else 0.2)
                self._keep_goto = True
            self.goto = (n, e, d)
            self.goto_yaw = params[3] if math.isfinite(params[3]) else None
            self.target_geo = self.ned_to_geo(n, e, d)
        return M.MAV_RESULT_ACCEPTED if flags & 1 else M.MAV_RESULT_UNSUPPORTED

