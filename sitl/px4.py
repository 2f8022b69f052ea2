"""PX4 v1.16 flavour (SIH quadrotor on the Onboard link) as observed in the real recordings
(``../shared/data/sitl/px4/README.md``, ``BEHAVIOUR.md``): custom_mode main mode in bits
16-23 and sub mode in bits 24-31, ~30 messages streamed by default at the firmware rates,
DO_SET_MODE answered with two ACKs, DO_REPOSITION z taken as AMSL whatever the frame and
flown in AUTO.LOITER (param2 = 0: UNSUPPORTED yet flown), NAV_TAKEOFF param7 AMSL,
SET_POSITION_TARGET_* only in OFFBOARD with COM_OF_LOSS_T, MAV_CMD_INJECT_FAILURE
(DENIED when SYS_FAILURE_EN = 0), the battery failsafe sequence with its texts and delays,
"Disarmed by landing" after COM_DISARM_LAND, HOME_POSITION moved to the landing spot.
"""

from __future__ import annotations

import logging
import math
import struct
from typing import Any

from sitl.autopilot import Firmware, M
from sitl.px4_commands import _PX4Commands
from sitl.px4_failsafes import _PX4Failsafes
from sitl.px4_modes import (
    AUTO_SUB,
    DEFAULT_STREAMS,
    MAIN,
    STANDARD_MODE,
    custom_mode,
    mode_from_custom,
)
from sitl.vehicle import CopterSetpoint

__all__ = ["AUTO_SUB", "DEFAULT_STREAMS", "MAIN", "PX4", "STANDARD_MODE", "custom_mode",
           "mode_from_custom"]

_SYS_PRESENT = 50348079
_SYS_ENABLED = 50413615
_SYS_HEALTH = 320915519
log = logging.getLogger(__name__)


class _PilotGcs:
    """Stands in for the pilot's DO_SET_MODE message (its sender ids address the ACKs)."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._ids = (sysid, compid)

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's names
        return self._ids[0]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._ids[1]


class PX4(_PX4Commands, _PX4Failsafes, Firmware):
    """The PX4 flavour: identity, parameters (ints bytewise), modes, set-point input,
    guidance and builders here; commands in :mod:`sitl.px4_commands`, failsafes in
    :mod:`sitl.px4_failsafes`, mode tables in :mod:`sitl.px4_modes`."""

    MAV_AUTOPILOT = M.MAV_AUTOPILOT_PX4
    MAV_TYPE = M.MAV_TYPE_QUADROTOR
    GPS_FIX_OK = 3
    # MPC_THR_XY_MARG = 0.3: thrust kept for horizontal control when the vertical demand
    # saturates (PositionControl: vertical first, then the margin) → tilt asin(0.3)
    SATURATED_MIN_TILT_RAD = math.asin(0.3)

    def __init__(self, sim: Any) -> None:
        super().__init__(sim)
        self.mode_name = "AUTO.LOITER"
        self.intended = "AUTO.LOITER"
        self._pending_mode: tuple[float, str] | None = None
        self._hb_next = 0.0
        self.goto: tuple[float, float, float] | None = None
        self.goto_yaw: float | None = None
        self.offboard_sp: tuple[str, tuple[float, float, float]] | None = None
        self.offboard_sp_t: float | None = None
        self.manual_t: float | None = None
        self.takeoff_d: float | None = None
        self._takeoff_reported = False
        self._ground_t: float | None = None
        self._landed_t: float | None = None
        self._landing_reported = False
        self.target_geo: tuple[float, float, float] | None = None
        defaults: dict[str, tuple[float, bool]] = {
            "SYS_FAILURE_EN": (1, True), "COM_LOW_BAT_ACT": (3, True),
            "COM_FAIL_ACT_T": (5.0, False), "BAT_LOW_THR": (0.15, False),
            "BAT_CRIT_THR": (0.07, False), "BAT_EMERGEN_THR": (0.05, False),
            "COM_OF_LOSS_T": (1.0, False), "COM_OBL_RC_ACT": (0, True),
            "NAV_DLL_ACT": (0, True), "COM_DL_LOSS_T": (10, True), "COM_RC_IN_MODE": (1, True),
            "NAV_RCL_ACT": (2, True), "COM_RC_LOSS_T": (0.5, False),
            "COM_POSCTL_NAVL": (0, True), "COM_DISARM_LAND": (2.0, False),
            "COM_ARM_BAT_MIN": (-1.0, False), "MIS_TAKEOFF_ALT": (2.5, False),
            "MPC_XY_CRUISE": (5.0, False), "MPC_XY_VEL_MAX": (12.0, False),
            "MPC_LAND_SPEED": (0.7, False), "MPC_LAND_ALT1": (10.0, False),
            "MPC_LAND_ALT2": (5.0, False), "MPC_Z_V_AUTO_UP": (3.0, False),
            "MPC_Z_V_AUTO_DN": (1.3, False), "MPC_TKO_SPEED": (1.5, False),
            "MPC_ACC_HOR": (3.0, False), "NAV_ACC_RAD": (2.0, False), "MAV_SYS_ID": (1, True),
            "BAT1_N_CELLS": (4, True), "BAT1_V_CHARGED": (4.05, False),
            "BAT1_V_EMPTY": (3.6, False), "SIM_BAT_DRAIN": (60.0, False),
            "SIM_BAT_MIN_PCT": (50.0, False), "RTL_RETURN_ALT": (60.0, False),
            "RTL_DESCEND_ALT": (30.0, False), "MPC_XY_VEL_MAX_OFF": (8.0, False),
        }
        for k, (v, is_int) in defaults.items():
            self.set_param_default(k, v, is_int)
        if sim.config.px4_default_streams:
            for name, hz in DEFAULT_STREAMS.items():
                self.set_interval(name, 1.0 / hz)

    # ------------------------------------------------------------ identity

    def base_mode(self) -> int:
        bm = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        name = self.mode_name
        if name.startswith("AUTO."):
            bm |= M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | \
                M.MAV_MODE_FLAG_AUTO_ENABLED
        elif name == "OFFBOARD":
            bm |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif name in ("POSCTL", "ALTCTL", "STABILIZED"):
            bm |= M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:
            bm |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    def system_status(self) -> int:
        if not self.armed:
            return M.MAV_STATE_UNINIT if self.had_failsafe else M.MAV_STATE_STANDBY
        if self.failsafe_active:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE

    def build_HEARTBEAT(self) -> Any:
        return self.mav.heartbeat_encode(self.MAV_TYPE, self.MAV_AUTOPILOT, self.base_mode(),
                                         custom_mode(self.mode_name), self.system_status(), 3)

    def statustext(self, severity: int, text: str) -> None:
        # PX4 v1.16 sends its event-derived texts with a trailing tab (as recorded)
        super().statustext(severity, text + "\t")

    # ------------------------------------------------------------ params (bytewise ints)

    def encode_param(self, name: str) -> tuple[float, int]:
        v = self.params[name]
        if name in self.param_int:
            f = struct.unpack("<f", struct.pack("<i", int(v)))[0]
            return f, M.MAV_PARAM_TYPE_INT32
        return v, M.MAV_PARAM_TYPE_REAL32

    def decode_param_value(self, name: str, raw: float, ptype: int) -> float:
        if ptype in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT32, M.MAV_PARAM_TYPE_INT8,
                     M.MAV_PARAM_TYPE_UINT8, M.MAV_PARAM_TYPE_INT16, M.MAV_PARAM_TYPE_UINT16):
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return float(raw)

    # ------------------------------------------------------------ mode handling

    def set_mode_now(self, name: str, user: bool = True) -> None:
        if name != "AUTO.TAKEOFF":
            # any other mode abandons a takeoff in progress or still to start (PX4 drops the
            # takeoff): the land detector must run again, or a later LAND never disarms
            self.takeoff_d = None
            if self._pending_mode is not None and self._pending_mode[1] == "AUTO.TAKEOFF":
                self._pending_mode = None
        if name == "AUTO.TAKEOFF" and self.mode_name != name:
            self._tko_climb_t = self.t + 3.3
            self._say_later(0.8, M.MAV_SEVERITY_INFO, "Takeoff detected")
            self._takeoff_reported = True
        self.mode_name = name
        if user:
            self.intended = name
        pos = self.est_pos_ned()
        if name in ("AUTO.LOITER", "POSCTL"):
            v = self.truth_vel()
            a = 0.8 * self.POSCTL_ACCEL_MPS2 if name == "POSCTL" else self.AUTO_ACCEL_MPS2
            spd = math.hypot(v[0], v[1])
            stop = spd * spd / (2 * a) if spd > 0.1 else 0.0
            self.hold_pos = (pos[0] + (v[0] / spd * stop if spd > 0.1 else 0.0),
                             pos[1] + (v[1] / spd * stop if spd > 0.1 else 0.0), pos[2])
            if not self._keep_goto:
                self.goto = None
        elif name == "AUTO.LAND":
            self.hold_pos = pos
            self.goto = None
        elif name == "AUTO.RTL":
            self.goto = None
            self.rtl_stage = "climb"

    def schedule_mode(self, name: str, delay_s: float, user: bool = True) -> None:
        self._pending_mode = (self.t + delay_s, name)
        self._keep_goto = False  # a reposition's pending switch to Hold is superseded
        if user:
            self.intended = name

    def mode_available(self, name: str) -> bool:
        if name == "POSCTL" or name == "ALTCTL":
            return self.manual_t is not None and self.t - self.manual_t < 1.0 and self.pos_ok
        if name == "OFFBOARD":
            return self.offboard_sp_t is not None and self.t - self.offboard_sp_t < 0.5
        if name == "AUTO.MISSION":
            return self.pos_ok and len(self.mission) > 0
        if name.startswith("AUTO.") and name != "AUTO.LAND":
            return self.pos_ok
        return True

    # ------------------------------------------------------------ input

    pilot_rc = False  # a pilot's sticks are live (rc_mode failure): manual input present
    pilot_gcs: tuple[int, int] = (255, 190)  # last MAV_TYPE_GCS heard (QGC's default ids)

    def rc_mode_switch(self, mode: str) -> None:
        """The pilot takes over (``rc_mode`` failure). PX4 SITL has no RC (COM_RC_IN_MODE 1):
        as in px4_pilot_override.tlog the pilot's ground station streams MANUAL_CONTROL
        (sticks centred) and sends DO_SET_MODE, answered with PX4's two COMMAND_ACKs addressed
        to that GCS; the mode changes 0.6 s later and POSCTL brakes and holds. ``mode``: PX4
        names (POSCTL, AUTO.LOITER, ...) or ArduPilot-style LOITER/POSHOLD/LAND/RTL/HOLD/AUTO
        mapped to POSCTL/POSCTL/AUTO.LAND/AUTO.RTL/AUTO.LOITER/AUTO.MISSION."""
        name = {"LOITER": "POSCTL", "POSITION": "POSCTL", "POSHOLD": "POSCTL", "LAND": "AUTO.LAND",
                "RTL": "AUTO.RTL", "HOLD": "AUTO.LOITER", "ALT_HOLD": "ALTCTL",
                "ALTITUDE": "ALTCTL", "AUTO": "AUTO.MISSION", "MISSION": "AUTO.MISSION",
                "STABILIZE": "STABILIZED"}.get(mode, mode)
        if name not in MAIN and not (name.startswith("AUTO.") and name[5:] in AUTO_SUB):
            log.warning("rc_mode: mode %r is not a PX4 mode; ignored", mode)
            return
        self.pilot_rc = True
        self.manual_t = self.t
        cm = custom_mode(name)
        self._do_set_mode((cm >> 16) & 0xFF, (cm >> 24) & 0xFF, _PilotGcs(*self.pilot_gcs),
                          command=M.MAV_CMD_DO_SET_MODE)

    def on_msg_MANUAL_CONTROL(self, msg: Any) -> None:
        if msg.target in (0, self.sim.config.sysid):
            self.manual_t = self.t

    def on_msg_SET_MODE(self, msg: Any) -> None:
        if msg.target_system not in (0, self.sim.config.sysid):
            return
        cm = int(msg.custom_mode)
        self._do_set_mode((cm >> 16) & 0xFF, (cm >> 24) & 0xFF, msg, command=M.MAV_CMD_DO_SET_MODE)

    def _do_set_mode(self, main: int, sub: int, msg: Any, command: int) -> None:
        self.ack(command, M.MAV_RESULT_ACCEPTED, msg)
        name = mode_from_custom(main, sub)
        if name is None:
            self.ack(command, M.MAV_RESULT_UNSUPPORTED, msg)
            return
        if not self.mode_available(name):
            human = {"POSCTL": "Position", "ALTCTL": "Altitude", "OFFBOARD": "Offboard"}.get(
                name, name.split(".")[-1].title())
            self.statustext(M.MAV_SEVERITY_CRITICAL,
                            f"Switching to {human} is currently not available")
            self.ack(command, M.MAV_RESULT_TEMPORARILY_REJECTED, msg)
            return
        self.ack(command, M.MAV_RESULT_ACCEPTED, msg)
        self.user_takes_over()
        if name == "AUTO.TAKEOFF":
            self._start_takeoff(self.home_ned[2] - self.p("MIS_TAKEOFF_ALT"))
            return
        if name == "AUTO.LAND":
            self._start_land()
            return
        if name == self.mode_name and self._pending_mode is None:
            self.intended = name
            return
        self.schedule_mode(name, {"OFFBOARD": 1.0, "POSCTL": 0.6}.get(name, 0.2))

    def on_msg_SET_POSITION_TARGET_GLOBAL_INT(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        mask = msg.type_mask
        if not mask & 0x7:
            lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
            n, e, _ = self.geo_to_ned(lat, lon, 0.0)
            if msg.coordinate_frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
                d = self.sim.frame.alt0 - msg.alt
            elif msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                                          M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
                d = self.sim.ground_d_m(n, e) - msg.alt
            else:
                d = self.home_ned[2] - msg.alt
            self.offboard_sp = ("pos", (n, e, d))
        elif not mask & 0x38:
            self.offboard_sp = ("vel", (msg.vx, msg.vy, msg.vz))
        else:
            return
        self.offboard_sp_t = self.t

    def on_msg_SET_POSITION_TARGET_LOCAL_NED(self, msg: Any) -> None:
        if not self._addressed_to_me(msg) or msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            return
        mask = msg.type_mask
        if not mask & 0x7:
            self.offboard_sp = ("pos", (msg.x, msg.y, msg.z))
        elif not mask & 0x38:
            self.offboard_sp = ("vel", (msg.vx, msg.vy, msg.vz))
        else:
            return
        self.offboard_sp_t = self.t

    def on_gcs_heartbeat(self, msg: Any) -> None:
        self.last_gcs_hb_t = self.t
        if msg.type == M.MAV_TYPE_GCS:
            self.pilot_gcs = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._dl_fs:
            self._dl_fs = False

    # ------------------------------------------------------------ update

    def update_firmware(self, dt: float) -> None:
        if self.t >= self._hb_next:
            self._hb_next = self.t + 1.0
            self.emit_once("HEARTBEAT")
        if self.pilot_rc and self.rc_ok:
            self.manual_t = self.t
        if self._pending_mode is not None and self.t >= self._pending_mode[0]:
            name = self._pending_mode[1]
            self._pending_mode = None
            self.set_mode_now(name, user=(name == self.intended))
            self._keep_goto = False
        self._run_timeline()
        self.check_battery()
        self._failsafe_action()
        self.check_offboard()
        self.check_datalink()
        self.check_rc_loss()
        self.check_position()
        self.vehicle_update(dt)

    _keep_goto = False
    # effective horizontal acceleration of PX4's jerk-limited auto trajectories, from the
    # recordings (40 m in 12.7 s); POSCTL brakes at ~2 m/s^2
    AUTO_ACCEL_MPS2 = 1.6
    POSCTL_ACCEL_MPS2 = 2.6  # brakes 4.5 m/s in ~5 m (px4_pilot_override.tlog)
    CRUISE_FACTOR = 0.82  # recorded repositions average ~4.1 m/s with MPC_XY_CRUISE 5
    _tko_climb_t = 0.0
    _mode_before_land: str | None = None

    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode_name == "AUTO.TAKEOFF":
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.mode_name == "AUTO.LAND" or (self.mode_name == "AUTO.RTL" and
                                             getattr(self, "rtl_stage", "") == "land"):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def _land_speed(self, d: float) -> float:
        agl = self.sim.ground_d_m(*self.truth_pos()[:2]) - d
        a1, a2 = self.p("MPC_LAND_ALT1"), self.p("MPC_LAND_ALT2")
        vfast, vslow = self.p("MPC_Z_V_AUTO_DN"), self.p("MPC_LAND_SPEED")
        if agl > a1:
            return vfast
        if agl < a2:
            return vslow
        frac = (agl - a2) / max(a1 - a2, 0.1)
        return vslow + (vfast - vslow) * frac * frac  # recorded: most of the slowing by 7 m

    def vehicle_update(self, dt: float) -> None:
        pos = self.est_pos_ned()
        cruise = self.CRUISE_FACTOR * self.p("MPC_XY_CRUISE")
        up, dn = self.p("MPC_Z_V_AUTO_UP"), self.p("MPC_Z_V_AUTO_DN")
        acc = self.AUTO_ACCEL_MPS2
        hold = self.hold_pos or pos
        sp = CopterSetpoint("pos", hold, max_speed_h_mps=cruise, max_climb_mps=up,
                            max_descent_mps=dn, accel_h_mps2=acc)
        name = self.mode_name
        if not self.armed:
            sp = CopterSetpoint()
        elif name == "AUTO.TAKEOFF" and self.takeoff_d is not None:
            if self.t < self._tko_climb_t:  # spool-up and ramp (recorded: climb 3.3 s later)
                sp = CopterSetpoint("land", pos, descent_mps=0.3)
            else:
                sp = CopterSetpoint("pos", (hold[0], hold[1], self.takeoff_d),
                                    max_climb_mps=self.p("MPC_TKO_SPEED"), max_descent_mps=dn,
                                    accel_h_mps2=acc, accel_v_mps2=0.4)
            if pos[2] - self.takeoff_d < 0.5:
                self.takeoff_d = None
                self.set_mode_now("AUTO.LOITER")
        elif self.landed and not self._takeoff_pending():
            sp = CopterSetpoint("land", pos, descent_mps=0.5)
        elif name == "AUTO.LOITER":
            if self.goto is not None:
                sp.pos_ned_m = self.goto
                sp.yaw_rad = self.goto_yaw
        elif name == "AUTO.LAND":
            sp = CopterSetpoint("land", (hold[0], hold[1], pos[2]) if self.pos_ok else None,
                                descent_mps=self._land_speed(pos[2]), accel_h_mps2=acc)
        elif name == "OFFBOARD":
            if self.offboard_sp is not None:
                kind, v = self.offboard_sp
                off_max = self.p("MPC_XY_VEL_MAX_OFF")
                if kind == "pos":
                    sp = CopterSetpoint("pos", v, max_speed_h_mps=off_max, max_climb_mps=up,
                                        max_descent_mps=dn, accel_h_mps2=4.0)
                else:
                    sp = CopterSetpoint("vel", None, v, off_max, up, dn, 4.0)
        elif name in ("POSCTL", "ALTCTL"):
            sp.accel_h_mps2 = self.POSCTL_ACCEL_MPS2
            if self.manual_t is None or self.t - self.manual_t > 0.5:
                # no manual control input: PX4 SIH sinks slowly in this state
                sp = CopterSetpoint("vel", None, (0.0, 0.0, 0.75), cruise, up, dn, acc)
        elif name == "AUTO.RTL":
            sp = self._rtl(pos, sp)
        elif name == "AUTO.MISSION":
            res = self.mission_setpoint(pos, sp, self._land_speed)
            if res == "RTL":
                self.set_mode_now("AUTO.RTL", user=False)
            elif res == "DONE":
                self.set_mode_now("AUTO.LOITER", user=False)
            elif isinstance(res, CopterSetpoint):
                sp = res
        self.sp = sp

    def _rtl(self, pos: tuple[float, float, float], sp: CopterSetpoint) -> CopterSetpoint:
        home = self.home_ned
        stage = getattr(self, "rtl_stage", "climb")
        ret_d = min(home[2] - self.p("RTL_RETURN_ALT"), pos[2])
        if stage == "climb":
            self.rtl_alt_d = ret_d
            self.rtl_stage = stage = "return"
        alt_d = getattr(self, "rtl_alt_d", ret_d)
        if stage == "return":
            sp.pos_ned_m = (home[0], home[1], alt_d)
            sp.max_speed_h_mps = self.p("MPC_XY_CRUISE")
            if math.hypot(pos[0] - home[0], pos[1] - home[1]) < 1.0:
                self.rtl_stage = "land"
            return sp
        return CopterSetpoint("land", (home[0], home[1], pos[2]),
                              descent_mps=self._land_speed(pos[2]))

    def after_physics(self, dt: float) -> None:
        c = self.sim.copter
        assert c is not None
        s = c.s
        if self.armed and not s.on_ground and not self._takeoff_reported:
            self._takeoff_reported = True
            self.statustext(M.MAV_SEVERITY_INFO, "Takeoff detected")
        wants_down = self.sp.kind in ("land", "idle") or (
            self.sp.pos_ned_m is not None and self.sp.pos_ned_m[2] >= s.pos_ned_m[2] - 0.05)
        if s.on_ground and wants_down and not self._takeoff_pending():
            if self._ground_t is None:
                self._ground_t = self.t
            if not self.landed and self.t - self._ground_t >= 4.8:  # SIH land detector
                self.landed = True
                self._landed_t = self.t
                if self.armed:
                    self.statustext(M.MAV_SEVERITY_INFO, "Landing detected")
        else:
            self._ground_t = None
            if self.landed and not s.on_ground:
                self.landed = False
        if self.armed and self.landed and self._landed_t is not None and \
                self.t - self._landed_t >= self.p("COM_DISARM_LAND") > 0:
            self._disarm("Disarmed by landing")

    # ------------------------------------------------------------ builders

    def build_AUTOPILOT_VERSION(self) -> Any:
        cv = [0, 0, 0, 108, 10, 99, 40, 121]
        return self.mav.autopilot_version_encode(59647, 17825792, 17825792, 101854463, 1, cv,
                                                 cv, [0] * 8, 0, 0, 5283920058631409231,
                                                 [0] * 18)

    def home_q(self) -> list[float]:
        return [1.0, 0.0, 0.0, 0.0]

    def build_SYS_STATUS(self) -> Any:
        b = self.sim.battery
        health = _SYS_HEALTH
        if not self.ekf_ready or self.gps_fix < 3 or self._batt_level >= 2:
            health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
        if not self.gps_enabled:
            health &= ~M.MAV_SYS_STATUS_SENSOR_GPS
        if self._batt_level:
            health &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY
        return self.mav.sys_status_encode(
            _SYS_PRESENT, _SYS_ENABLED, health, 137, int(b.voltage_v * 1000), -100,
            int(round(self._batt_est * 100)), 0, 0, 0, 0, 0, 0, 0, 0, 1)

    def build_BATTERY_STATUS(self) -> Any:
        b = self.sim.battery
        cs = (M.MAV_BATTERY_CHARGE_STATE_OK, M.MAV_BATTERY_CHARGE_STATE_LOW,
              M.MAV_BATTERY_CHARGE_STATE_CRITICAL, M.MAV_BATTERY_CHARGE_STATE_EMERGENCY)[
            self._batt_level]
        volts = [int(b.voltage_v * 1000)] + [65535] * 9
        return self.mav.battery_status_encode(0, 1, 1, 32767, volts, -100, 0, -1,
                                              int(round(self._batt_est * 100)), 0, cs,
                                              [0, 0, 0, 0], 0, 0)

    def build_ESTIMATOR_STATUS(self) -> Any:
        flags = 1023 if self.pos_ok else (1023 & ~(0x8 | 0x10 | 0x200))
        if not self.ekf_ready:
            flags = 0
        return self.mav.estimator_status_encode(self.time_usec, flags, 0.02, 0.036, 0.016, 0.14,
                                                0.001, float("nan"), 0.29, 0.31)

    def build_VFR_HUD(self) -> Any:
        v = self.truth_vel()
        alt = self.ned_to_geo(*self.est_pos_ned())[2]
        return self.mav.vfr_hud_encode(0.0, math.hypot(v[0], v[1]), int(self.heading_deg()),
                                       int(round(self.throttle() * 100)), alt, -v[2])

    def build_CURRENT_MODE(self) -> Any:
        return self.mav.current_mode_encode(STANDARD_MODE.get(self.mode_name, 0),
                                            custom_mode(self.mode_name),
                                            custom_mode(self.intended))

    def build_VIBRATION(self) -> Any:
        return self.mav.vibration_encode(self.time_usec, 0.01, 0.01, 0.01, 0, 0, 0)

    def build_ODOMETRY(self) -> Any:
        n, e, d = self.est_pos_ned()
        v = self.truth_vel()
        q = self.quaternion()
        nan = float("nan")
        cov = [nan] + [0.0] * 20
        return self.mav.odometry_encode(self.time_usec, M.MAV_FRAME_LOCAL_NED,
                                        M.MAV_FRAME_BODY_FRD, n, e, d, q, v[0], v[1], v[2],
                                        0.0, 0.0, 0.0, cov, cov, 0, 0, 0)

    def build_ALTITUDE(self) -> Any:
        n, e, d = self.est_pos_ned()
        amsl = self.sim.frame.alt0 - d
        return self.mav.altitude_encode(self.time_usec, amsl, amsl, self.home_ned[2] - d,
                                        -d, self.agl_m(), self.agl_m())

    def build_ATTITUDE_TARGET(self) -> Any:
        thr = self.throttle()
        return self.mav.attitude_target_encode(self.time_boot_ms, 0, self.quaternion(), 0.0, 0.0,
                                               0.0, thr)

    def build_POSITION_TARGET_LOCAL_NED(self) -> Any:
        sp = self.sp
        if not self.armed or sp.pos_ned_m is None:
            return None
        n, e, d = sp.pos_ned_m
        return self.mav.position_target_local_ned_encode(
            self.time_boot_ms, M.MAV_FRAME_LOCAL_NED, 0x0DF8, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)

    def build_PING(self) -> Any:
        self._ping_seq = (getattr(self, "_ping_seq", -1) + 1) & 0xFFFFFFFF
        return self.mav.ping_encode(self.time_usec, self._ping_seq, 0, 0)

    def build_POSITION_TARGET_GLOBAL_INT(self) -> Any:
        tgt = None
        if self.mode_name == "AUTO.LOITER" and self.goto is not None:
            tgt = self.target_geo
        elif self.mode_name == "OFFBOARD" and self.offboard_sp and self.offboard_sp[0] == "pos":
            tgt = self.ned_to_geo(*self.offboard_sp[1])
        if tgt is None:
            return None
        return self.mav.position_target_global_int_encode(
            self.time_boot_ms, M.MAV_FRAME_GLOBAL_INT, 0x0DF8, int(round(tgt[0] * 1e7)),
            int(round(tgt[1] * 1e7)), tgt[2], 0, 0, 0, 0, 0, 0, 0, 0)
