"""ArduCopter 4.7 as observed in the real SITL recordings (``../shared/data/sitl/BEHAVIOUR.md``):
its modes, GUIDED / LOITER / LAND / RTL flight, the thrust-loss and battery failsafes (on
:class:`sitl.ardupilot.ArduPilotBase`)."""

from __future__ import annotations

import math
from typing import Any

from sitl.ardupilot import (
    COPTER_NEEDS_POS,
    ArduPilotBase,
)
from sitl.autopilot import M
from sitl.vehicle import CopterSetpoint


class ArduCopter(ArduPilotBase):
    MAV_TYPE = M.MAV_TYPE_QUADROTOR
    MODE_CHECKS_DISARMED = False
    # LOITER braking seen in pilot_override.tlog: 8.7 m/s to rest in 13 m
    LOITER_BRAKE_MPS2 = 3.5
    # AC_ATTITUDE_CONTROL_ANGLE_LIMIT_MIN: with the throttle saturated the lean angle limit
    # shrinks (acos(throttle / 0.8 max)) but never below 10° "so that vehicle can maintain
    # limited control" (libraries/AC_AttitudeControl)
    SATURATED_MIN_TILT_RAD = math.radians(10.0)

    def __init__(self, sim: Any) -> None:
        super().__init__(sim)
        self.goto: tuple[float, float, float] | None = None
        self.vel_target: tuple[float, float, float] | None = None
        self.vel_target_t = 0.0
        self.rtl_stage = ""
        self.rtl_t = 0.0
        self._ground_t: float | None = None
        self._landed_t: float | None = None
        self._hit_reported = 0
        self._thrust_counter = 0.0
        self._thrust_boost = False
        self._prop_unhealthy_until = 0.0
        self.chute = False

    # ------------------------------------------------------------ modes

    def mode_allowed(self, num: int) -> bool:
        return num != 3 or len(self.mission) > 1  # AUTO needs a mission (item 0 is home)

    def enter_mode(self, num: int) -> None:
        super().enter_mode(num)
        pos = self.est_pos_ned()
        v = self.truth_vel()
        # pilot position modes brake harder (LOIT_ACC_MAX) than waypoint navigation
        a = self.LOITER_BRAKE_MPS2 if num in (5, 16, 17) else self.p("WPNAV_ACCEL") / 100.0
        spd = math.hypot(v[0], v[1])
        stop = spd * spd / (2 * a) if spd > 0.1 else 0.0
        bn = pos[0] + (v[0] / spd * stop if spd > 0.1 else 0.0)
        be = pos[1] + (v[1] / spd * stop if spd > 0.1 else 0.0)
        self.hold_pos = (bn, be, pos[2])
        self.goto = None
        self.vel_target = None
        if num != 4:
            self.target_geo_echo = None
        if num in (6, 21):
            self.rtl_stage = "climb"
        if num != 4:
            self.takeoff_alt_d = None

    # ------------------------------------------------------------ commands

    def vehicle_command(self, command: int, params: list[float], msg: Any, is_int: bool,
                        frame: int | None) -> int | None:
        c = M
        if command == c.MAV_CMD_NAV_TAKEOFF:
            if is_int and frame != c.MAV_FRAME_GLOBAL_RELATIVE_ALT:
                return c.MAV_RESULT_DENIED
            if self.mode != 4 or not self.armed or not self.landed:
                return c.MAV_RESULT_FAILED
            alt = params[6]
            if not math.isfinite(alt) or alt <= 0:
                return c.MAV_RESULT_FAILED
            self.takeoff_alt_d = self.home_ned[2] - alt
            self.spool_until = self.t + 2.0
            if not self._yaw_aligned:  # EKF3 aligns yaw in flight a few seconds after liftoff
                self._yaw_aligned = True
                for imu in (0, 1):
                    self.say_at(self.t + 4.9, M.MAV_SEVERITY_INFO,
                                f"EKF3 IMU{imu} MAG0 in-flight yaw alignment complete")
            pos = self.est_pos_ned()
            self.hold_pos = (pos[0], pos[1], self.takeoff_alt_d)
            self.goto = None
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_DO_REPOSITION:
            if not is_int:
                return c.MAV_RESULT_UNSUPPORTED
            change = math.isfinite(params[1]) and (int(params[1]) & 1)
            if self.mode != 4 and not change:
                return c.MAV_RESULT_DENIED
            if not self.pos_ok:
                return c.MAV_RESULT_FAILED
            tgt = self._int_target(params, frame)
            if tgt is None:
                return c.MAV_RESULT_DENIED
            if self.mode != 4 and self.try_set_mode(4) != c.MAV_RESULT_ACCEPTED:
                return c.MAV_RESULT_FAILED
            if not self.armed or self.landed:
                return c.MAV_RESULT_FAILED
            self._set_goto(tgt)
            if math.isfinite(params[0]) and params[0] > 0:
                self.params["WPNAV_SPEED"] = params[0] * 100
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_NAV_LAND:
            return self.try_set_mode(9)
        if command == c.MAV_CMD_DO_PARACHUTE:
            if int(params[0]) in (0, 1):
                return c.MAV_RESULT_ACCEPTED
            if int(params[0]) == 2:
                if not int(self.p("CHUTE_ENABLED")):
                    self.statustext(M.MAV_SEVERITY_WARNING, "Parachute: not enabled")
                    return c.MAV_RESULT_FAILED
                if self.landed or self.agl_m() < self.p("CHUTE_ALT_MIN"):
                    self.statustext(M.MAV_SEVERITY_WARNING, "Parachute: Too low")
                    return c.MAV_RESULT_FAILED
                self.chute = True
                self.armed = False
                self.statustext(M.MAV_SEVERITY_INFO, "Parachute: Released")
                return c.MAV_RESULT_ACCEPTED
            return c.MAV_RESULT_DENIED
        return c.MAV_RESULT_UNSUPPORTED

    def _int_target(self, params: list[float], frame: int | None) -> tuple[float, float, float] | None:
        x, y, z = params[4], params[5], params[6]
        cur = self.est_pos_ned()
        if x == 0 and y == 0:
            n, e = cur[0], cur[1]
        else:
            lat, lon = x / 1e7, y / 1e7
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return None
            n, e, _ = self.geo_to_ned(lat, lon, 0.0)
        if not math.isfinite(z):
            d = cur[2]
        elif frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            d = self.sim.frame.alt0 - z
        elif frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            d = self.home_ned[2] - z
        elif frame in (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            d = self.sim.ground_d_m(n, e) - z
        else:
            return None
        return (n, e, d)

    def _set_goto(self, tgt: tuple[float, float, float]) -> None:
        self.goto = tgt
        self.vel_target = None
        self.takeoff_alt_d = None
        self.target_geo_echo = self.ned_to_geo(*tgt)

    def on_msg_SET_POSITION_TARGET_GLOBAL_INT(self, msg: Any) -> None:
        if not self._addressed_to_me(msg) or self.mode != 4 or not self.armed:
            return
        mask = msg.type_mask
        if not mask & 0x7:  # position used
            params = [0, 0, 0, 0, float(msg.lat_int), float(msg.lon_int), float(msg.alt)]
            tgt = self._int_target(params, msg.coordinate_frame)
            if tgt is not None and not self.landed:
                self._set_goto(tgt)
        elif not mask & 0x38:  # velocity only
            self.vel_target = (msg.vx, msg.vy, msg.vz)
            self.vel_target_t = self.t
            self.goto = None

    def on_msg_SET_POSITION_TARGET_LOCAL_NED(self, msg: Any) -> None:
        if not self._addressed_to_me(msg) or self.mode != 4 or not self.armed or self.landed:
            return
        mask = msg.type_mask
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            return
        if not mask & 0x7:
            self._set_goto((msg.x, msg.y, msg.z))
        elif not mask & 0x38:
            self.vel_target = (msg.vx, msg.vy, msg.vz)
            self.vel_target_t = self.t
            self.goto = None

    # ------------------------------------------------------------ failsafes

    def check_ekf(self) -> None:
        if self.pos_ok or not self.ekf_ready:
            self._pos_bad_t = None
            return
        if self._pos_bad_t is None:
            self._pos_bad_t = self.t
        if not self.ekf_failsafe and self.t - self._pos_bad_t >= 0.8 and self.armed:
            self.ekf_failsafe = True
            self.statustext(M.MAV_SEVERITY_CRITICAL, "EKF variance")
            self._recompute_critical()
            if not self.landed and self.mode in COPTER_NEEDS_POS:
                self.enter_mode(9)
                self.land_pause_until = self.t + 4.0
                self.statustext(M.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode")

    def check_thrust_loss(self, dt: float) -> None:
        c = self.sim.copter
        if c is None or not self.armed or self.landed or self._thrust_boost:
            self._thrust_counter = 0.0
            return
        s = c.s
        ok = (s.target_tilt_rad < math.radians(15.0) and s.throttle >= 0.9 and
              s.vel_ned_mps[2] > 0.0 and math.degrees(s.att_error_rad) < 30.0)
        if not ok:
            self._thrust_counter = 0.0
            return
        self._thrust_counter += dt
        if self._thrust_counter >= 1.0:
            self._thrust_counter = 0.0
            outs = s.motor_out
            lost = max(range(4), key=lambda i: outs[i])
            self.statustext(M.MAV_SEVERITY_EMERGENCY, f"Potential Thrust Loss ({lost + 1})")
            self._thrust_boost = True  # motors' thrust boost on: no repeat until a ground hit
            c.thrust_boost = True
            self.health_clear |= M.MAV_SYS_STATUS_SENSOR_PROPULSION
            self._prop_unhealthy_until = self.t + 4.5

    # ------------------------------------------------------------ guidance

    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.takeoff_alt_d is not None:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.mode == 9 or (self.mode in (6, 21) and self.rtl_stage == "land"):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def _land_speed(self, d: float) -> float:
        agl = self.sim.ground_d_m(*self.truth_pos()[:2]) - d
        if agl > self.p("LAND_ALT_LOW") / 100.0:
            hs = self.p("LAND_SPEED_HIGH")
            return (hs if hs > 0 else self.p("WPNAV_SPEED_DN")) / 100.0
        return self.p("LAND_SPEED") / 100.0

    def vehicle_update(self, dt: float) -> None:
        if self.t >= self._prop_unhealthy_until:
            self.health_clear &= ~M.MAV_SYS_STATUS_SENSOR_PROPULSION
        pos = self.est_pos_ned()
        vmax = self.p("WPNAV_SPEED") / 100.0
        up = self.p("WPNAV_SPEED_UP") / 100.0
        dn = self.p("WPNAV_SPEED_DN") / 100.0
        acc = 0.8 * self.p("WPNAV_ACCEL") / 100.0  # S-curve (jerk-limited) paths: effective
        hold = self.hold_pos or pos
        sp = CopterSetpoint("pos", hold, max_speed_h_mps=vmax, max_climb_mps=up,
                            max_descent_mps=dn, accel_h_mps2=acc)
        m = self.mode
        if not self.armed:
            sp = CopterSetpoint()
        elif self.landed and self.takeoff_alt_d is None:
            # on the ground armed: motors at spin-min, nothing lifts off
            sp = CopterSetpoint("land", (pos[0], pos[1], pos[2]), descent_mps=0.5)
        elif m == 4:
            if self.takeoff_alt_d is not None:
                if self.t < self.spool_until:
                    sp = CopterSetpoint("land", (pos[0], pos[1], pos[2]), descent_mps=0.3)
                else:
                    sp.pos_ned_m = hold
                    if pos[2] - self.takeoff_alt_d < 0.1:
                        self.takeoff_alt_d = None
                        self.hold_pos = (hold[0], hold[1], hold[2])
            elif self.vel_target is not None:
                if self.t - self.vel_target_t > 3.0:
                    self.vel_target = None
                    self.hold_pos = pos
                else:
                    sp = CopterSetpoint("vel", None, self.vel_target, vmax, up, dn, acc)
            elif self.goto is not None:
                sp.pos_ned_m = self.goto
        elif m in (5, 16, 17, 7, 2, 0, 1, 13, 11):
            # pilot modes: sticks from RC (centred = hold); throttle drives climb
            thr = self.rc_value(2)
            sp.accel_h_mps2 = self.LOITER_BRAKE_MPS2
            if m in (0, 1, 11, 13) and thr <= 1100:
                sp = CopterSetpoint("land", (hold[0], hold[1], pos[2]), descent_mps=2.5)
            else:
                climb = 0.0
                if abs(thr - 1500) > 50:
                    climb = (thr - 1500) / 450.0 * (self.p("PILOT_SPEED_UP") / 100.0)
                tgt_d = hold[2] - climb * dt
                if climb:
                    self.hold_pos = (hold[0], hold[1], tgt_d)
                sp.pos_ned_m = (hold[0], hold[1], tgt_d)
        elif m == 9 and self.t < self.land_pause_until:
            sp.pos_ned_m = (hold[0], hold[1], hold[2]) if self.pos_ok else None
            if sp.pos_ned_m is None:
                sp = CopterSetpoint("vel", None, (0.0, 0.0, 0.0), vmax, up, dn, acc)
        elif m == 9:
            sp = CopterSetpoint("land", (hold[0], hold[1], pos[2]) if self.pos_ok else None,
                                descent_mps=self._land_speed(pos[2]), accel_h_mps2=acc)
        elif m in (6, 21):
            sp = self._rtl(pos, sp)
        elif m == 3:
            res = self.mission_setpoint(pos, sp, self._land_speed)
            if res == "RTL":
                self.enter_mode(6)
            elif isinstance(res, CopterSetpoint):
                sp = res
        self.sp = sp

    def _rtl(self, pos: tuple[float, float, float], sp: CopterSetpoint) -> CopterSetpoint:
        rtl_d = min(self.home_ned[2] - self.p("RTL_ALT") / 100.0, pos[2])
        home = self.home_ned
        if self.rtl_stage == "climb":  # (already above RTL_ALT: a short start stage)
            self.rtl_alt_d = rtl_d
            self.rtl_stage = "start"
            self.rtl_t = self.t
        alt_d = getattr(self, "rtl_alt_d", rtl_d)
        if self.rtl_stage == "start":
            sp.pos_ned_m = (self.hold_pos or pos)[:2] + (alt_d,)
            if self.t - self.rtl_t >= 2.0:  # recorded: motion starts ~2 s after the switch
                self.rtl_stage = "return"
        elif self.rtl_stage == "return":
            sp.pos_ned_m = (home[0], home[1], alt_d)
            v = self.truth_vel()
            if math.hypot(pos[0] - home[0], pos[1] - home[1]) < 0.5 and abs(pos[2] - alt_d) < 1 \
                    and math.hypot(v[0], v[1]) < 0.3:
                self.rtl_stage = "loiter"
                self.rtl_t = self.t
        elif self.rtl_stage == "loiter":
            sp.pos_ned_m = (home[0], home[1], alt_d)
            if self.t - self.rtl_t >= self.p("RTL_LOIT_TIME") / 1000.0:
                self.rtl_stage = "land"
        else:
            sp = CopterSetpoint("land", (home[0], home[1], pos[2]),
                                descent_mps=self._land_speed(pos[2]))
        return sp

    def after_physics(self, dt: float) -> None:
        c = self.sim.copter
        assert c is not None
        s = c.s
        if self.chute and not s.on_ground:
            s.vel_ned_mps[2] = min(s.vel_ned_mps[2], 4.5)
            s.vel_ned_mps[0] *= 0.98
            s.vel_ned_mps[1] *= 0.98
        if s.impacts > self._hit_reported:
            self._hit_reported = s.impacts
            self.statustext(M.MAV_SEVERITY_INFO, f"SIM Hit ground at {s.last_impact_mps:f} m/s")
            self._thrust_boost = c.thrust_boost = False
        self.check_thrust_loss(dt)
        # land detector: ground contact with the controller not trying to climb, for 1.5 s
        wants_down = self.sp.kind == "land" or self.sp.kind == "idle" or (
            self.sp.pos_ned_m is not None and self.sp.pos_ned_m[2] >= s.pos_ned_m[2] - 0.05)
        # ... and the motors not saturated (a quad that lost thrust never "lands")
        if s.on_ground and (wants_down or not self.armed) and self.takeoff_alt_d is None and \
                (s.throttle < 0.9 or not self.armed):
            if self._ground_t is None:
                self._ground_t = self.t
            if not self.landed and self.t - self._ground_t >= 1.5:
                self.landed = True
                self._landed_t = self.t
        else:
            self._ground_t = None
            if self.landed and not s.on_ground:
                self.landed = False
        if self.armed and self.landed and self._landed_t is not None:
            delay = 0.4 if self.mode in (9, 6, 21, 3) else self.p("DISARM_DELAY")
            if delay > 0 and self.t - self._landed_t >= delay:
                self.do_disarm()
                self.goto = None
