"""ArduPilot flavour (Copter 4.7 and Plane) as observed in the real SITL recordings
(``../shared/data/sitl/BEHAVIOUR.md``): HEARTBEAT encoding, ArduCopter/ArduPlane mode
numbers, streams only after REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL, command ACKs
(DO_REPOSITION only as COMMAND_INT, NAV_TAKEOFF COMMAND_INT frame 6 DENIED, GUIDED refused
without a position, NAV_LAND lands where it is; Plane has no NAV_LAND), failsafes with the
firmware's texts (battery BATT_FS_*, "Potential Thrust Loss (N)", EKF, GCS, radio), the SITL
``SIM_*`` failure parameters and the "SIM Hit ground at X m/s" text.
"""

from __future__ import annotations

import math
from typing import Any

from sitl.ardupilot_modes import COPTER_MODES, COPTER_NEEDS_POS, PLANE_MODES, STREAM_GROUPS
from sitl.ardupilot_telemetry import _ArduPilotTelemetry
from sitl.autopilot import M
from sitl.coldstart import ColdStart

__all__ = ["COPTER_MODES", "COPTER_NEEDS_POS", "PLANE_MODES", "STREAM_GROUPS", "ArduPilotBase"]

_FLAG_CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class ArduPilotBase(_ArduPilotTelemetry):
    """The ArduPilot flavour: identity, parameters, RC and modes, commands, arming, texts; the
    failsafes (:mod:`sitl.ardupilot_failsafes`) and message builders
    (:mod:`sitl.ardupilot_telemetry`) are mixed in."""


    MAV_AUTOPILOT = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    GPS_FIX_OK = 6
    MODES: dict[int, str] = COPTER_MODES
    BANNER: tuple[str, ...] = ("ArduCopter V4.7.0-dev (90700977)",
                               "7d1219c7c4c5404aaa1f6d2a48adfda4", "Frame: QUAD/PLUS")

    def __init__(self, sim: Any) -> None:
        super().__init__(sim)
        self.mode = 0
        self.mode_name = self.MODES[0]
        self.rc = [1500, 1500, 1000, 1500, 1800, 1000, 1000, 1800]
        self.rc_override: list[int] = [0] * 8
        self._rc_slot = self._mode_slot(self.rc[4])
        self._hb_next = 0.0
        self._later: list[tuple[float, int, str]] = []
        self._prearm_next = float("inf")
        self._yaw_aligned = False
        self._pos_bad_t: float | None = None
        self.spool_until = 0.0
        self.takeoff_alt_d: float | None = None
        self.target_geo_echo: tuple[float, float, float] | None = None
        defaults = {
            "SYSID_THISMAV": 1, "SYSID_MYGCS": 255, "FS_GCS_ENABLE": 0, "FS_GCS_TIMEOUT": 5,
            "FS_THR_ENABLE": 1, "FS_EKF_ACTION": 1, "FS_EKF_THRESH": 0.8, "FS_OPTIONS": 16,
            "BATT_MONITOR": 4, "BATT_CAPACITY": 3300, "BATT_LOW_VOLT": 10.5,
            "BATT_CRT_VOLT": 0, "BATT_LOW_MAH": 0, "BATT_CRT_MAH": 0, "BATT_FS_LOW_ACT": 0,
            "BATT_FS_CRT_ACT": 0, "BATT_LOW_TIMER": 10, "BATT_FS_VOLTSRC": 0,
            "RTL_ALT": 1500, "RTL_LOIT_TIME": 5000, "RTL_SPEED": 0, "WPNAV_SPEED": 1000,
            "WPNAV_SPEED_UP": 250, "WPNAV_SPEED_DN": 150, "WPNAV_ACCEL": 250, "LAND_SPEED": 50,
            "LAND_SPEED_HIGH": 0, "LAND_ALT_LOW": 1000, "PILOT_SPEED_UP": 250,
            "PILOT_SPEED_DN": 0, "DISARM_DELAY": 10, "FLTMODE_CH": 5, "FLTMODE1": 7,
            "FLTMODE2": 9, "FLTMODE3": 6, "FLTMODE4": 3, "FLTMODE5": 5, "FLTMODE6": 0,
            "CHUTE_ENABLED": 0, "CHUTE_ALT_MIN": 10, "ARMING_CHECK": 1, "TKOFF_ALT": 50,
            "WP_LOITER_RAD": 80, "THR_MAX": 100, "AIRSPEED_CRUISE": 22,
            "SIM_BATT_VOLTAGE": 12.6, "SIM_ENGINE_FAIL": 0, "SIM_ENGINE_MUL": 1,
            "SIM_GPS1_ENABLE": 1, "SIM_RC_FAIL": 0, "SIM_SPEEDUP": 1,
        }
        ints = {k for k in defaults if k not in ("FS_EKF_THRESH", "BATT_LOW_VOLT", "BATT_CRT_VOLT",
                                                  "SIM_BATT_VOLTAGE", "SIM_ENGINE_MUL",
                                                  "AIRSPEED_CRUISE")}
        for k, v in defaults.items():
            self.set_param_default(k, v, k in ints)
        self.home_q_yaw = math.radians(sim.config.home_yaw_deg)
        # a cold real boot (SimConfig.cold_start, sitl/coldstart.py): texts, EKF, GPS, home
        self.cold = ColdStart(sim.config.ekf_ready_s) if sim.config.cold_start else None
        self._cold_booted = False
        if self.cold is not None:
            self._later.extend(self.cold.texts(sim.config.home[2]))
            self._prearm_next = 30.0  # the periodic pre-arm report, every 30 s from boot

    # ---------------------------------------------------------------- identity

    def base_mode(self) -> int:
        bm = _FLAG_CUSTOM | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in self.GUIDED_LIKE:
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return bm

    GUIDED_LIKE = {3, 4, 6, 7, 9, 21}

    def system_status(self) -> int:
        if self.cold is not None and self.cold.booting(self.t):
            return M.MAV_STATE_BOOT
        if not self.armed:
            return M.MAV_STATE_STANDBY
        if self.failsafe_critical:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_STANDBY if self.landed else M.MAV_STATE_ACTIVE

    def send_heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(self.MAV_TYPE, self.MAV_AUTOPILOT, self.base_mode(),
                                            self.mode, self.system_status(), 3))

    # ---------------------------------------------------------------- params

    def encode_param(self, name: str) -> tuple[float, int]:
        if name in self.param_int:
            return float(int(self.params[name])), M.MAV_PARAM_TYPE_INT32
        return self.params[name], M.MAV_PARAM_TYPE_REAL32

    def gps_lost(self) -> None:
        self.gps_enabled = False
        self.gps_lost_t = self.t
        if self.armed:
            for imu in (0, 1):
                self.say_at(self.t + 15.14, M.MAV_SEVERITY_WARNING, f"EKF3 IMU{imu} stopped aiding")
            self.say_at(self.t + 22.2, M.MAV_SEVERITY_WARNING, "SmartRTL deactivated: bad position")

    def on_failure_start(self, f: Any) -> None:
        if f.kind == "gps_loss":
            self.gps_lost()
            return
        super().on_failure_start(f)

    def on_param_changed(self, name: str, value: float) -> None:
        if name in self.param_int:
            self.params[name] = float(int(value))
        b = self.sim.battery
        if name == "SIM_BATT_VOLTAGE":
            b.forced_voltage_v = value
        elif name in ("SIM_ENGINE_FAIL", "SIM_ENGINE_MUL"):
            self._apply_engine_params()
        elif name == "SIM_GPS1_ENABLE":
            if value == 0 and self.gps_enabled:
                self.gps_lost()
            elif value != 0:
                self.gps_enabled = True
                self.gps_lost_t = None
                self._later = [x for x in self._later if "aiding" not in x[2] and
                               "SmartRTL" not in x[2]]
        elif name == "SIM_RC_FAIL":
            if value == 0:
                self.rc_regained()
            else:
                self.rc_lost(throttle_950=(int(value) == 2))

    def _apply_engine_params(self) -> None:
        mask = int(self.p("SIM_ENGINE_FAIL"))
        mul = max(0.0, min(1.0, self.p("SIM_ENGINE_MUL")))
        sim = self.sim
        if sim.copter is not None:
            for i in range(4):
                want = mul if mask & (1 << i) else 1.0
                if sim.copter.motor_mul[i] != want:
                    sim.copter.set_motor_mul(i, want)
        elif sim.plane is not None:
            sim.plane.engine_mul = mul if mask & (1 << 2) else 1.0

    # ---------------------------------------------------------------- input

    def on_msg_HEARTBEAT(self, msg: Any) -> None:
        super().on_msg_HEARTBEAT(msg)

    def on_msg_REQUEST_DATA_STREAM(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        groups = list(STREAM_GROUPS) if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else [
            msg.req_stream_id]
        for g in groups:
            for name in STREAM_GROUPS.get(g, ()):
                if msg.start_stop == 0 or msg.req_message_rate == 0:
                    self.set_interval(name, None)
                else:
                    self.set_interval(name, 1.0 / msg.req_message_rate)

    def on_msg_SET_MODE(self, msg: Any) -> None:
        if msg.target_system not in (0, self.sim.config.sysid):
            return
        result = self.try_set_mode(int(msg.custom_mode), reason="GCS")
        self.ack(M.MAV_CMD_DO_SET_MODE, result, msg)

    def on_msg_RC_CHANNELS_OVERRIDE(self, msg: Any) -> None:
        if msg.get_srcSystem() != int(self.p("SYSID_MYGCS")):
            return
        vals = [msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw, msg.chan5_raw,
                msg.chan6_raw, msg.chan7_raw, msg.chan8_raw]
        for i, v in enumerate(vals):
            if v == 65535:
                continue
            self.rc_override[i] = v
        self._check_mode_switch()

    def rc_value(self, ch: int) -> int:
        o = self.rc_override[ch]
        return o if o else self.rc[ch]

    def _mode_slot(self, pwm: int) -> int:
        if pwm <= 1230:
            return 1
        if pwm <= 1360:
            return 2
        if pwm <= 1490:
            return 3
        if pwm <= 1620:
            return 4
        if pwm <= 1749:
            return 5
        return 6

    def _check_mode_switch(self) -> None:
        if not self.rc_ok:
            return
        ch = int(self.p("FLTMODE_CH")) - 1
        slot = self._mode_slot(self.rc_value(ch))
        if slot != self._rc_slot:
            self._rc_slot = slot
            self.try_set_mode(int(self.p(f"FLTMODE{slot}")), reason="RC")

    def rc_mode_switch(self, mode: str) -> None:
        """Pilot moves the mode switch to the slot whose FLTMODEn is ``mode`` (sticks
        centred, as in pilot_override.tlog)."""
        num = next((k for k, v in self.MODES.items() if v == mode), None)
        if num is None:
            return
        pwm_for_slot = {1: 1165, 2: 1295, 3: 1425, 4: 1555, 5: 1685, 6: 1815}
        for slot in range(1, 7):
            if int(self.p(f"FLTMODE{slot}")) == num:
                self.rc_override[:4] = [1500, 1500, 1500, 1500]
                self.rc_override[int(self.p("FLTMODE_CH")) - 1] = pwm_for_slot[slot]
                self._check_mode_switch()
                return

    # ---------------------------------------------------------------- modes

    def try_set_mode(self, num: int, reason: str = "GCS") -> int:
        if num not in self.MODES:
            return M.MAV_RESULT_FAILED
        if num == self.mode:
            return M.MAV_RESULT_ACCEPTED
        name = self.MODES[num]
        if num in self.NEEDS_POS and not self.pos_ok and (self.armed
                                                           or self.MODE_CHECKS_DISARMED):
            self.statustext(M.MAV_SEVERITY_WARNING,
                            f"Mode change to {name} failed: requires position")
            return M.MAV_RESULT_FAILED
        if not self.mode_allowed(num):
            self.statustext(M.MAV_SEVERITY_WARNING, f"Mode change to {name} failed")
            return M.MAV_RESULT_FAILED
        self.enter_mode(num)
        return M.MAV_RESULT_ACCEPTED

    NEEDS_POS = COPTER_NEEDS_POS
    # ArduCopter skips a mode's position check while disarmed (Copter::set_mode,
    # ignore_checks = !armed: "we rely on the arming check"); a cold boot accepts GUIDED
    MODE_CHECKS_DISARMED = True

    def mode_allowed(self, num: int) -> bool:
        return True

    def enter_mode(self, num: int) -> None:
        self.mode = num
        self.mode_name = self.MODES[num]

    # ---------------------------------------------------------------- commands

    def handle_command(self, command: int, params: list[float], msg: Any, is_int: bool,
                       frame: int | None) -> None:
        result = self.command_result(command, params, msg, is_int, frame)
        if result is not None:
            self.ack(command, result, msg)

    def command_result(self, command: int, params: list[float], msg: Any, is_int: bool,
                       frame: int | None) -> int | None:
        c = M
        if command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = self._msg_name(int(params[0]))
            if name is None:
                return c.MAV_RESULT_FAILED
            iv = params[1]
            self.set_interval(name, None if iv < 0 else (1.0 if iv == 0 else iv / 1e6))
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_REQUEST_MESSAGE:
            name = self._msg_name(int(params[0]))
            if name == "AUTOPILOT_VERSION":
                self.ack(command, c.MAV_RESULT_ACCEPTED, msg)
                self.emit_once(name)
                return None
            if name is None or not hasattr(self, "build_" + name):
                return c.MAV_RESULT_FAILED
            self.ack(command, c.MAV_RESULT_ACCEPTED, msg)
            self.emit_once(name)
            return None
        if command == c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.ack(command, c.MAV_RESULT_ACCEPTED, msg)
            self.emit_once("AUTOPILOT_VERSION")
            return None
        if command == c.MAV_CMD_GET_HOME_POSITION:
            self.ack(command, c.MAV_RESULT_ACCEPTED, msg)
            self.emit_once("HOME_POSITION")
            return None
        if command == c.MAV_CMD_DO_SEND_BANNER:
            self.ack(command, c.MAV_RESULT_ACCEPTED, msg)
            for line in self.BANNER:
                self.statustext(M.MAV_SEVERITY_INFO, line)
            return None
        if command == c.MAV_CMD_DO_SET_MODE:
            if not (int(params[0]) & _FLAG_CUSTOM):
                return c.MAV_RESULT_UNSUPPORTED
            return self.try_set_mode(int(params[1]))
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            return self.cmd_arm(params)
        if command == c.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.try_set_mode(self.RTL_MODE)
        if command == c.MAV_CMD_DO_CHANGE_SPEED:
            if params[1] > 0:
                self.params["WPNAV_SPEED"] = params[1] * 100
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_INJECT_FAILURE:
            return c.MAV_RESULT_UNSUPPORTED
        if command == c.MAV_CMD_DO_SET_MISSION_CURRENT:
            return self.set_mission_current(params[0])
        if command == c.MAV_CMD_MISSION_START:
            if len(self.mission) < 2:
                return c.MAV_RESULT_FAILED
            return self.try_set_mode(self.AUTO_MODE)
        return self.vehicle_command(command, params, msg, is_int, frame)

    AUTO_MODE = 3
    MISSION_ITEM0_IS_HOME = True

    RTL_MODE = 6

    def vehicle_command(self, command: int, params: list[float], msg: Any, is_int: bool,
                        frame: int | None) -> int | None:
        return M.MAV_RESULT_UNSUPPORTED

    def _msg_name(self, msg_id: int) -> str | None:
        cls = M.mavlink_map.get(msg_id)
        if cls is None:
            return None
        return str(cls.msgname)

    def arm_checks_ok(self) -> bool:
        return self.ekf_ready and self.gps_fix >= 3 and self._batt_level == 0

    def cmd_arm(self, params: list[float]) -> int:
        if params[0] == 1.0:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            if self.cold is not None and not self.ekf_ready:
                failing = self._cold_failures()
                for check in failing:
                    self.statustext(M.MAV_SEVERITY_CRITICAL, f"Arm: {check}")
                if failing:
                    return M.MAV_RESULT_FAILED
                self.do_arm()  # as the real one: a mode without position arms without one
                return M.MAV_RESULT_ACCEPTED
            if not self.arm_checks_ok():
                if not self.ekf_ready:
                    self.statustext(M.MAV_SEVERITY_CRITICAL, "PreArm: EKF3 waiting for GPS config data")
                elif self._batt_level:
                    self.statustext(M.MAV_SEVERITY_CRITICAL, "PreArm: Battery 1 low voltage failsafe")
                else:
                    self.statustext(M.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")
                return M.MAV_RESULT_FAILED
            if self.mode in self.NEEDS_POS and not self.pos_ok:
                return M.MAV_RESULT_FAILED
            self.do_arm()
            return M.MAV_RESULT_ACCEPTED
        if params[0] == 0.0:
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED
            if not self.landed and int(params[1]) != 21196:
                return M.MAV_RESULT_FAILED
            self.do_disarm()
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def do_arm(self) -> None:
        self.armed = True
        self.statustext(M.MAV_SEVERITY_INFO, "Arming motors")
        self.hold_pos = tuple(self.est_pos_ned())  # type: ignore[assignment]

    def do_disarm(self) -> None:
        self.armed = False
        self.statustext(M.MAV_SEVERITY_INFO, "Disarming motors")
        self.takeoff_alt_d = None
        self._prearm_next = self.t + 1.4

    def say_at(self, t_s: float, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for simulated time ``t_s`` (firmware texts with fixed delays)."""
        self._later.append((t_s, severity, text))

    def _say_due(self) -> None:
        if not self._later:
            return
        due = [x for x in self._later if x[0] <= self.t]
        if due:
            self._later = [x for x in self._later if x[0] > self.t]
            for _, sev, text in due:
                self.statustext(sev, text)

    def prearm_report(self) -> None:
        """ArduPilot repeats its failed pre-arm checks every 30 s while disarmed."""
        if self.armed or self.t < self._prearm_next:
            return
        self._prearm_next = self.t + 30.0
        if self.cold is not None and self._cold_failures():
            self.statustext(M.MAV_SEVERITY_CRITICAL, f"PreArm: {self._cold_failures()[0]}")
        elif self._batt_level:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "PreArm: Battery 1 low voltage failsafe")
            self.statustext(M.MAV_SEVERITY_CRITICAL, "PreArm: Battery failsafe")

    def _cold_failures(self) -> tuple[str, ...]:
        """The cold boot's failing arming checks now, for the current mode."""
        if self.cold is None:
            return ()
        return self.cold.arm_failures(self.t, self.mode in self.NEEDS_POS)

    def update_sensors(self, dt: float) -> None:
        super().update_sensors(dt)
        if (self.cold is not None and not self.ekf_ready and self.gps_enabled
                and self.cold.gps_fixed(self.t)):
            self.gps_fix, self.gps_sats = self.GPS_FIX_OK, 10  # fix long before the EKF uses it

    # ---------------------------------------------------------------- update

    def update_firmware(self, dt: float) -> None:
        if self.t >= self._hb_next:
            self._hb_next = self.t + 1.0
            self.send_heartbeat()
        self._say_due()
        if self.cold is not None and not self._cold_booted and not self.cold.booting(self.t):
            self._cold_booted = True  # "ArduPilot Ready": the boot ends in the default mode
            if not self.armed and self.mode != 0:
                self.enter_mode(0)
        self.prearm_report()
        self.check_battery()
        self.check_gcs()
        self.check_rc()
        self.check_ekf()
        self.vehicle_update(dt)

    def check_ekf(self) -> None:
        pass

    def vehicle_update(self, dt: float) -> None:
        pass
