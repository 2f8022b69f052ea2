"""ArduPlane 4.7 (``../shared/data/sitl/plane/README.md``): its modes, the fixed-wing model's
parameters, TAKEOFF / GUIDED loiter / AUTO missions and no NAV_LAND (on
:class:`sitl.ardupilot.ArduPilotBase`)."""

from __future__ import annotations

import math
from typing import Any

from sitl.ardupilot import (
    PLANE_MODES,
    ArduPilotBase,
)
from sitl.autopilot import M
from sitl.fixedwing import FixedWing, FwSetpoint
from sitl.plane_nav import NAV_CMDS, PlaneNav
from sitl.vehicle import PlaneSetpoint

# ArduPlane parameters the fixed-wing model uses (plane.parm / firmware defaults, plane/README.md)
FW_DEFAULTS = {"AIRSPEED_MIN": 10.0, "AIRSPEED_MAX": 30.0, "TECS_LAND_ARSPD": -1.0,
               "TECS_PITCH_MAX": 15.0, "PTCH_LIM_MIN_DEG": -20.0, "WP_RADIUS": 50,
               "LAND_FLARE_ALT": 3.0, "LAND_FLARE_SEC": 3.0, "LAND_DISARMDELAY": 20,
               "THR_MIN": 0}
FW_INT_PARAMS = {"WP_RADIUS", "LAND_DISARMDELAY", "THR_MIN"}


class ArduPlane(ArduPilotBase):
    MAV_TYPE = M.MAV_TYPE_FIXED_WING
    MODES = PLANE_MODES
    NEEDS_POS = {1, 10, 11, 12, 13, 15}
    GUIDED_LIKE = {10, 11, 12, 13, 15}
    RTL_MODE = 11
    BANNER = ("ArduPlane V4.7.0-dev (90700977)", "7d1219c7c4c5404aaa1f6d2a48adfda4")

    MISSION_REQUEST_LEGACY = True  # BEHAVIOUR.md: MISSION_REQUEST (id 40), never _INT

    def __init__(self, sim: Any) -> None:
        super().__init__(sim)
        self.target_ne = (0.0, 0.0)
        self.target_d = -100.0
        self.took_off = False
        self._hit_reported = 0
        self._land_slope: float | None = None
        self.nav = PlaneNav()
        self._fw_landed_t: float | None = None
        for k, v in FW_DEFAULTS.items():
            self.set_param_default(k, v, k in FW_INT_PARAMS)

    def on_mission_received(self) -> None:
        self.statustext(M.MAV_SEVERITY_INFO, "Flight plan received")

    def set_mission_current(self, seq: float) -> int:
        # ArduPlane 4.7 starts the new item before it clears next_wp_crosstrack
        # (GCS_MAVLINK_Plane::handle_command_do_set_mission_current): the new leg
        # cross-tracks from the location of the nav item in force (e.g. the loiter centre)
        old = self.nav.s.current
        prev = None
        if self.mode == 10 and 0 < old < len(self.mission) and \
                self.mission[old].command in NAV_CMDS:
            n, e, d = self.item_ned(self.mission[old])
            prev = ((n, e), d)  # (the height demand still runs from the aircraft)
        res = super().set_mission_current(seq)
        p = self.sim.plane
        if res == M.MAV_RESULT_ACCEPTED and self.mode == 10 and isinstance(p, FixedWing):
            self.nav.jump(self.mission_current, (p.pos_ned_m[0], p.pos_ned_m[1]), p.pos_ned_m[2],
                          prev)
        return res

    AUTO_MODE = 10

    def mode_allowed(self, num: int) -> bool:
        return num != 10 or len(self.mission) > 1

    def enter_mode(self, num: int) -> None:
        super().enter_mode(num)
        p = self.sim.plane
        assert p is not None
        if num == 10:
            self.nav.reset(self.mission_current or 1)
            self.mission_current = self.nav.s.current
        if num in (12, 1):
            self.target_ne = (p.pos_ned_m[0], p.pos_ned_m[1])
            self.target_d = p.pos_ned_m[2]
        elif num == 11:
            self.target_ne = (self.home_ned[0], self.home_ned[1])
            self.target_d = min(p.pos_ned_m[2], -100.0)

    def _auto_plane(self, p: Any) -> float:
        """ArduPlane AUTO: waypoints, then a NAV_LAND flown as a straight glide at the point
        (THR_MAX 0 for a dead engine); returns the loiter radius to use."""
        while 0 < self.mission_current < len(self.mission) or self.mission_current == 0:
            if self.mission_current == 0:
                self.mission_current = 1
                continue
            it = self.mission[self.mission_current]
            n, e, d = self.item_ned(it)
            if it.command == M.MAV_CMD_NAV_WAYPOINT:
                if math.hypot(p.pos_ned_m[0] - n, p.pos_ned_m[1] - e) < 30.0:
                    self.mission_current += 1
                    continue
                self.target_ne, self.target_d = (n, e), d
                return 1.0
            if it.command == M.MAV_CMD_NAV_LAND:
                # glide slope from where the approach started (the real one reports it:
                # 112 m at 800 m -> 8 deg); the height target follows the slope to the point
                ground = self.sim.ground_d_m(n, e)
                dist = math.hypot(p.pos_ned_m[0] - n, p.pos_ned_m[1] - e)
                if self._land_slope is None:
                    self._land_slope = max(0.02, (ground - p.pos_ned_m[2]) / max(dist, 1.0))
                self.target_ne = (n, e)
                self.target_d = ground - dist * self._land_slope
                return 1.0
            self.mission_current += 1
        return self.p("WP_LOITER_RAD")

    def vehicle_command(self, command: int, params: list[float], msg: Any, is_int: bool,
                        frame: int | None) -> int | None:
        c = M
        if command == c.MAV_CMD_NAV_LAND:
            return c.MAV_RESULT_UNSUPPORTED
        if command == c.MAV_CMD_DO_REPOSITION:
            if not is_int:
                return c.MAV_RESULT_UNSUPPORTED
            change = math.isfinite(params[1]) and (int(params[1]) & 1)
            if self.mode != 15 and not change:
                return c.MAV_RESULT_DENIED
            if not self.pos_ok:
                return c.MAV_RESULT_FAILED
            lat, lon = params[4] / 1e7, params[5] / 1e7
            n, e, _ = self.geo_to_ned(lat, lon, 0.0)
            z = params[6]
            if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
                d = self.sim.frame.alt0 - z
            else:
                d = self.home_ned[2] - z
            if self.mode != 15:
                self.enter_mode(15)
            self.target_ne, self.target_d = (n, e), d
            return c.MAV_RESULT_ACCEPTED
        if command == c.MAV_CMD_NAV_TAKEOFF:
            return c.MAV_RESULT_FAILED
        return c.MAV_RESULT_UNSUPPORTED

    def do_arm(self) -> None:
        self.armed = True
        self.statustext(M.MAV_SEVERITY_INFO, "Throttle armed")

    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode == 13:
            return M.MAV_LANDED_STATE_TAKEOFF
        return M.MAV_LANDED_STATE_IN_AIR

    def _update_fixedwing(self, dt: float, p: FixedWing) -> None:
        """sitl.fixedwing airframe: TECS/L1 inner loops, AUTO by :class:`PlaneNav`."""
        if self.armed and self.mode == 13 and p.on_ground and not self.took_off:
            self.took_off = True
            p.launch(p.ground_d_m - 1.0, 18.0)
            self.landed = False
            hd = p.heading_rad
            self.target_ne = (p.pos_ned_m[0] + 2000 * math.cos(hd),
                              p.pos_ned_m[1] + 2000 * math.sin(hd))
            self.target_d = self.home_ned[2] - self.p("TKOFF_ALT")
        if self.mode == 13 and not p.on_ground and p.pos_ned_m[2] - self.target_d < 2.0:
            self.enter_mode(12)
        thr_max = self.p("THR_MAX") / 100.0
        sp = FwSetpoint(
            kind="loiter" if self.armed and not p.on_ground else "idle",
            centre_ne_m=self.target_ne, alt_d_m=self.target_d,
            radius_m=self.p("WP_LOITER_RAD") * (1.9 if self.mode == 15 else 1.0),
            airspeed_mps=self.p("AIRSPEED_CRUISE"), min_airspeed_mps=self.p("AIRSPEED_MIN"),
            gliding=thr_max <= 0.0, thr_max=thr_max, pitch_min_deg=self.p("PTCH_LIM_MIN_DEG"),
            pitch_max_deg=self.p("TECS_PITCH_MAX"))
        if self.mode == 13:
            sp.kind, sp.a_ne_m, sp.b_ne_m = "line", (0.0, 0.0), self.target_ne
        if self.mode == 10 and self.armed:
            sp = self.nav.step(p, self.mission, self.p, self.item_ned,
                               lambda t: self.statustext(M.MAV_SEVERITY_INFO, t), sp)
            self.mission_current = min(self.nav.s.current, max(0, len(self.mission) - 1))
        if not self.armed:
            sp.kind = "idle"
            sp.thr_max = 0.0
        if p.engine_mul < 1.0 and sp.kind != "idle" and not sp.gliding:
            pass  # TECS keeps asking (the throttle demand runs to thr_max by itself)
        p.ground_d_m = self.sim.ground_d_m(p.pos_ned_m[0], p.pos_ned_m[1])
        p.step(dt, sp, self.sim.wind.ned_mps)
        if p.impacts > self._hit_reported:
            self._hit_reported = p.impacts
            self.statustext(M.MAV_SEVERITY_INFO, f"SIM Hit ground at {p.last_impact_mps:f} m/s")
        if p.on_ground and self.took_off and p.ground_speed_roll_mps < 0.5:
            if self._fw_landed_t is None:
                self._fw_landed_t = self.t
            if not self.landed and self.t - self._fw_landed_t >= 7.7:
                self.landed = True  # BEHAVIOUR.md: ON_GROUND 7.7-10.3 s after contact
            if (self.armed and self.mode == 10 and self.nav.s.complete and
                    self.t - self._fw_landed_t >= self.p("LAND_DISARMDELAY")):
                self.do_disarm()
                self.statustext(M.MAV_SEVERITY_INFO, "Auto disarmed")
        self.sim.battery.step(dt, 15.0 * p.throttle if self.armed else 0.0)

    def update_plane(self, dt: float) -> None:
        p = self.sim.plane
        assert p is not None
        if isinstance(p, FixedWing):
            self._update_fixedwing(dt, p)
            return
        if self.armed and self.mode == 13 and p.on_ground and not self.took_off:
            self.took_off = True
            p.launch(-0.5, p.p.cruise_airspeed_mps * 0.8)
            self.landed = False
            hd = p.heading_rad
            self.target_ne = (p.pos_ned_m[0] + 2000 * math.cos(hd), p.pos_ned_m[1] +
                              2000 * math.sin(hd))
            self.target_d = self.home_ned[2] - self.p("TKOFF_ALT")
        if self.mode == 13 and not p.on_ground and p.pos_ned_m[2] - self.target_d < 2.0:
            self.enter_mode(12)
        spd = self.p("AIRSPEED_CRUISE")
        kind = "fly" if self.armed and not p.on_ground else "idle"
        radius = self.p("WP_LOITER_RAD") * (1.9 if self.mode == 15 else 1.0)
        if self.mode == 10:
            radius = self._auto_plane(p)
        sp = PlaneSetpoint(kind, self.target_ne, self.target_d, radius, spd)
        thr_max = self.p("THR_MAX") / 100.0
        p.step(dt, sp, self.sim.wind.ned_mps)
        p.throttle = min(p.throttle, thr_max) if kind == "fly" else 0.0
        if p.engine_mul < 1.0 and kind == "fly" and p.pos_ned_m[2] > self.target_d - 5:
            p.throttle = min(1.0, thr_max)  # autopilot keeps commanding full throttle
        p.ground_d_m = self.sim.ground_d_m(p.pos_ned_m[0], p.pos_ned_m[1])
        if p.impacts > self._hit_reported:
            self._hit_reported = p.impacts
            self.statustext(M.MAV_SEVERITY_INFO, f"SIM Hit ground at {p.last_impact_mps:f} m/s")
        if p.on_ground and self.took_off:
            self.landed = True
        self.sim.battery.step(dt, 15.0 * p.throttle if self.armed else 0.0)
