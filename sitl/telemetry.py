"""The generic telemetry builders of the simulated firmwares: ``build_<MESSAGE>`` returns the
encoded message from the firmware's estimate and the simulator's truth (positions NED m, geodetic
deg/m AMSL, attitude rad, body specific force m/s^2, PWM us). Streams
(:meth:`Firmware.emit_streams`) call them by name; flavours override or add their own. A mixin of
:class:`sitl.autopilot.Firmware`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import all as mavlink

if TYPE_CHECKING:
    from sitl.sim import Simulator

M = mavlink


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class _TelemetryBuilders:
    """Common ``build_*`` messages; state and estimator live on :class:`Firmware`."""

    if TYPE_CHECKING:  # provided by Firmware
        sim: Simulator
        mav: Any
        armed: bool
        landed: bool
        boot_unix_s: float
        gps_fix: int
        gps_sats: int
        glitch_ne: tuple[float, float]
        gps_noise_ne: list[float]
        home_ned: tuple[float, float, float]
        home_geo: tuple[float, float, float]

        @property
        def t(self) -> float: ...
        @property
        def time_boot_ms(self) -> int: ...
        @property
        def time_usec(self) -> int: ...
        def est_pos_ned(self) -> tuple[float, float, float]: ...
        def truth_pos(self) -> list[float]: ...
        def truth_vel(self) -> list[float]: ...
        def ned_to_geo(self, n: float, e: float, d: float) -> tuple[float, float, float]: ...
        def attitude(self) -> tuple[float, float, float]: ...
        def heading_deg(self) -> float: ...
        def throttle(self) -> float: ...

    def build_GLOBAL_POSITION_INT(self) -> Any:
        n, e, d = self.est_pos_ned()
        lat, lon, alt = self.ned_to_geo(n, e, d)
        v = self.truth_vel()
        return self.mav.global_position_int_encode(
            self.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(alt * 1000),
            int((self.home_ned[2] - d) * 1000), int(v[0] * 100), int(v[1] * 100),
            int(v[2] * 100), int(self.heading_deg() * 100) % 36000)

    def build_LOCAL_POSITION_NED(self) -> Any:
        n, e, d = self.est_pos_ned()
        v = self.truth_vel()
        return self.mav.local_position_ned_encode(self.time_boot_ms, n, e, d, v[0], v[1], v[2])

    def build_ATTITUDE(self) -> Any:
        r, p, y = self.attitude()
        yr = self.sim.copter.s.yaw_rate_rad_s if self.sim.copter is not None else 0.0
        return self.mav.attitude_encode(self.time_boot_ms, r, p, _wrap_pi(y), 0.0, 0.0, yr)

    def quaternion(self) -> list[float]:
        r, p, y = self.attitude()
        cr, sr = math.cos(r / 2), math.sin(r / 2)
        cp, sp = math.cos(p / 2), math.sin(p / 2)
        cy, sy = math.cos(y / 2), math.sin(y / 2)
        return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]

    def build_ATTITUDE_QUATERNION(self) -> Any:
        q = self.quaternion()
        yr = self.sim.copter.s.yaw_rate_rad_s if self.sim.copter is not None else 0.0
        return self.mav.attitude_quaternion_encode(self.time_boot_ms, q[0], q[1], q[2], q[3],
                                                   0.0, 0.0, yr, [0.0, 0.0, 0.0, 0.0])

    def gps_geo(self) -> tuple[float, float, float]:
        tr = self.truth_pos()
        return self.ned_to_geo(tr[0] + self.glitch_ne[0] + self.gps_noise_ne[0],
                               tr[1] + self.glitch_ne[1] + self.gps_noise_ne[1], tr[2])

    def build_GPS_RAW_INT(self) -> Any:
        v = self.truth_vel()
        if self.gps_fix >= 2:
            lat, lon, alt = self.gps_geo()
            spd = math.hypot(v[0], v[1])
            cog = int(math.degrees(math.atan2(v[1], v[0])) % 360 * 100) if spd > 0.2 else 0
            return self.mav.gps_raw_int_encode(
                self.time_usec, self.gps_fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(alt * 1000), 121, 200, int(spd * 100), cog, self.gps_sats, int(alt * 1000),
                300, 300, 0, 0, 0)
        return self.mav.gps_raw_int_encode(self.time_usec, self.gps_fix, 0, 0, 0, 9999, 9999, 0,
                                           0, self.gps_sats, 0, 0, 0, 0, 0, 0)

    def build_SYSTEM_TIME(self) -> Any:
        return self.mav.system_time_encode(int((self.boot_unix_s + self.t) * 1e6),
                                           self.time_boot_ms)

    def build_HOME_POSITION(self) -> Any:
        lat, lon, alt = self.home_geo
        n, e, d = self.home_ned
        return self.mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                             int(alt * 1000), n, e, d, self.home_q(), 0.0, 0.0,
                                             0.0, self.time_usec)

    def home_q(self) -> list[float]:
        nan = float("nan")
        return [nan, nan, nan, nan]

    def build_EXTENDED_SYS_STATE(self) -> Any:
        return self.mav.extended_sys_state_encode(0, self.landed_state())

    def landed_state(self) -> int:
        return M.MAV_LANDED_STATE_ON_GROUND if self.landed else M.MAV_LANDED_STATE_IN_AIR

    def agl_m(self) -> float:
        tr = self.truth_pos()
        ground = self.sim.ground_d_m(tr[0], tr[1])
        return max(0.0, ground - tr[2])

    def build_DISTANCE_SENSOR(self) -> Any:
        r, p, _ = self.attitude()
        agl = self.agl_m() / max(0.2, math.cos(r) * math.cos(p))
        cm = int(min(agl, 100.0) * 100)
        return self.mav.distance_sensor_encode(self.time_boot_ms, 10, 10000, cm, 0, 0,
                                               M.MAV_SENSOR_ROTATION_PITCH_270, 0)

    def accel_body(self) -> tuple[float, float, float]:
        s = self.sim
        if s.copter is not None and not s.copter.s.on_ground:
            a = s.copter.s.acc_ned_mps2
            r, p, y = self.attitude()
            # specific force in NED then rotated to body (small-angle adequate)
            f = (a[0], a[1], a[2] - 9.80665)
            cy, sy = math.cos(y), math.sin(y)
            fx = f[0] * cy + f[1] * sy
            fy = -f[0] * sy + f[1] * cy
            cp, sp_ = math.cos(p), math.sin(p)
            cr, sr = math.cos(r), math.sin(r)
            bx = fx * cp - f[2] * sp_
            bz0 = fx * sp_ + f[2] * cp
            by = fy * cr + bz0 * sr
            bz = -fy * sr + bz0 * cr
            return bx, by, bz
        return 0.0, 0.0, -9.80665

    def build_HIGHRES_IMU(self) -> Any:
        ax, ay, az = self.accel_body()
        alt = self.ned_to_geo(*self.est_pos_ned())[2]
        return self.mav.highres_imu_encode(self.time_usec, ax, ay, az, 0.0, 0.0, 0.0, 0.2, 0.05,
                                           -0.4, 1013.25 - alt * 0.12, 0.0, alt, 25.0, 0x1FFF, 0)

    def build_SCALED_IMU(self) -> Any:
        ax, ay, az = self.accel_body()
        return self.mav.scaled_imu_encode(self.time_boot_ms, int(ax / 9.80665 * 1000),
                                          int(ay / 9.80665 * 1000), int(az / 9.80665 * 1000),
                                          0, 0, 0, 224, 80, -528, 2753)

    def build_RAW_IMU(self) -> Any:
        ax, ay, az = self.accel_body()
        return self.mav.raw_imu_encode(self.time_usec, int(ax / 9.80665 * 1000),
                                       int(ay / 9.80665 * 1000), int(az / 9.80665 * 1000),
                                       0, 0, 0, 224, 80, -528, 0, 2753)

    def build_SCALED_PRESSURE(self) -> Any:
        alt = self.ned_to_geo(*self.truth_pos())[2]
        press = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return self.mav.scaled_pressure_encode(self.time_boot_ms, press, 0.0, 2500, 0)

    def servo_pwm(self) -> list[int]:
        s = self.sim
        if s.copter is not None:
            if not self.armed:
                return [1000, 1000, 1000, 1000]
            return [int(1000 + 950 * min(1.0, o)) for o in s.copter.s.motor_out]
        return [1500, 1500, int(1000 + 1000 * self.throttle()), 1500]

    def build_SERVO_OUTPUT_RAW(self) -> Any:
        pwm = self.servo_pwm() + [0] * 12
        return self.mav.servo_output_raw_encode(self.time_usec & 0xFFFFFFFF, 0, *pwm[:16])

    def build_TIMESYNC(self) -> Any:
        return self.mav.timesync_encode(0, self.time_usec * 1000)
