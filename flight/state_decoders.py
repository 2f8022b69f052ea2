"""What each telemetry message means for the :class:`flight.telemetry.VehicleState`: position,
attitude, GPS, battery, estimator, landed state, home, rangefinder, servos, VFR_HUD, wind, RPM,
the sim's truth, firmware version. MAVLink encodings (degE7, mm, cm, cdeg, mV, cA) are
converted here; a non-finite or out-of-range value is counted (``_bad``) and never reaches the
snapshot. A mixin of :class:`flight.state.StateTracker` (which owns the fields, the clock and the
event streams: HEARTBEAT, STATUSTEXT, TIMESYNC).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from flight import decoding as ekf  # the EKF_* estimator status flags
from flight.decoding import _f, firmware_version_string
from flight.mode_tables import normalise_mode
from flight.telemetry import (
    Attitude,
    Autopilot,
    Battery,
    BatteryChargeState,
    EstimatorHealth,
    GpsInfo,
    Home,
    LandedState,
    LocalPosition,
    Position,
    Rpm,
    ServoOutputs,
    SimTruth,
    Wind,
)

_U16_MAX = 65535


def _euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of a unit quaternion (w, x, y, z), ZYX."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class _FieldDecoders:
    """One ``_<message>(msg, t_s)`` per decoded message that only sets snapshot fields."""

    if TYPE_CHECKING:  # provided by StateTracker
        _f: dict[str, Any]
        _battery_source: str

        def _set(self, t_s: float, **kw: Any) -> None: ...
        def _stamp(self, boot_ms: Any, t_s: float) -> float: ...
        def _stamp_us(self, usec: Any, t_s: float) -> float: ...
        def _bad(self, what: str) -> None: ...

    def _global_position(self, msg: Any, t_s: float) -> None:
        lat, lon = _f(msg.lat), _f(msg.lon)
        if lat is None or lon is None or abs(lat) > 90e7 or abs(lon) > 180e7:
            return self._bad("GLOBAL_POSITION_INT lat/lon")
        if lat == 0 and lon == 0:
            return  # no position estimate yet
        alt, rel = _f(msg.alt), _f(msg.relative_alt)
        if alt is None or rel is None:
            return self._bad("GLOBAL_POSITION_INT alt")
        hdg = None if msg.hdg == _U16_MAX else msg.hdg / 100.0
        pos = Position(
            t_s=self._stamp(msg.time_boot_ms, t_s), lat_deg=lat / 1e7, lon_deg=lon / 1e7,
            alt_amsl_m=alt / 1000.0, alt_rel_m=rel / 1000.0,
            vel_ned_mps=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0), heading_deg=hdg,
        )
        self._set(t_s, position=pos)

    def _local_position(self, msg: Any, t_s: float) -> None:
        vals = [_f(v) for v in (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)]
        if any(v is None for v in vals):
            return self._bad("LOCAL_POSITION_NED")
        x, y, z, vx, vy, vz = (float(v) for v in vals)  # type: ignore[arg-type]
        self._set(t_s, local_position=LocalPosition(
            self._stamp(msg.time_boot_ms, t_s), (x, y, z), (vx, vy, vz)))

    def _attitude(self, msg: Any, t_s: float) -> None:
        vals = [_f(v) for v in (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)]
        if any(v is None for v in vals[:3]):
            return self._bad("ATTITUDE")
        r, p, y = (float(v) for v in vals[:3])  # type: ignore[arg-type]
        rates = tuple(v if v is not None else 0.0 for v in vals[3:])
        prev = self._f.get("attitude")
        q = prev.quat_wxyz if prev is not None else None
        self._set(t_s, attitude=Attitude(self._stamp(msg.time_boot_ms, t_s), r, p, y,
                                         rates, q))  # type: ignore[arg-type]

    def _attitude_quaternion(self, msg: Any, t_s: float) -> None:
        q = [_f(v) for v in (msg.q1, msg.q2, msg.q3, msg.q4)]
        if any(v is None for v in q):
            return self._bad("ATTITUDE_QUATERNION")
        w, x, y, z = (float(v) for v in q)  # type: ignore[arg-type]
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if n < 0.5:
            return self._bad("ATTITUDE_QUATERNION norm")
        w, x, y, z = w / n, x / n, y / n, z / n
        roll, pitch, yaw = _euler(w, x, y, z)
        rates = tuple(_f(v) or 0.0 for v in (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        self._set(t_s, attitude=Attitude(self._stamp(msg.time_boot_ms, t_s), roll, pitch, yaw,
                                         rates, (w, x, y, z)))  # type: ignore[arg-type]

    def _sim_state(self, msg: Any, t_s: float) -> None:
        """ArduPilot SITL's truth (lat/lon in degrees; newer builds also send *_int degE7)."""
        lat, lon = _f(msg.lat), _f(msg.lon)
        li, lo = getattr(msg, "lat_int", 0), getattr(msg, "lon_int", 0)
        if li or lo:
            lat, lon = li / 1e7, lo / 1e7
        vals = [lat, lon, _f(msg.alt), _f(msg.roll), _f(msg.pitch), _f(msg.yaw),
                _f(msg.vn), _f(msg.ve), _f(msg.vd)]
        if any(v is None for v in vals):
            return self._bad("SIM_STATE")
        la, lg, alt, r, p, y, vn, ve, vd = (float(v) for v in vals)  # type: ignore[arg-type]
        if abs(la) > 90 or abs(lg) > 180:
            return self._bad("SIM_STATE lat/lon")
        self._set(t_s, sim_truth=SimTruth(la, lg, alt, r, p, y, t_s=t_s, vel_ned_mps=(vn, ve, vd),
                                                   source="SIM_STATE"))

    def _hil_state_quaternion(self, msg: Any, t_s: float) -> None:
        """PX4 SIH's ground truth (degE7, mm, cm/s, attitude quaternion)."""
        q = [_f(v) for v in msg.attitude_quaternion]
        lat, lon, alt = _f(msg.lat), _f(msg.lon), _f(msg.alt)
        if any(v is None for v in (*q, lat, lon, alt)) or (lat == 0 and lon == 0):
            return self._bad("HIL_STATE_QUATERNION")
        w, x, y, z = (float(v) for v in q)  # type: ignore[arg-type]
        roll, pitch, yaw = _euler(w, x, y, z)
        vel = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
        self._set(t_s, sim_truth=SimTruth(lat / 1e7, lon / 1e7, alt / 1000.0,  # type: ignore[operator]
                                          roll, pitch, yaw, t_s=t_s, vel_ned_mps=vel,
                                          source="HIL_STATE_QUATERNION"))

    def _gps(self, msg: Any, t_s: float) -> None:
        lat = _f(msg.lat)
        lon = _f(msg.lon)
        ok = lat is not None and lon is not None and (lat != 0 or lon != 0)
        gps = GpsInfo(
            t_s=self._stamp_us(msg.time_usec, t_s), fix_type=int(msg.fix_type),
            satellites=int(msg.satellites_visible) if msg.satellites_visible != 255 else 0,
            eph_m=None if msg.eph == _U16_MAX else msg.eph / 100.0,
            epv_m=None if msg.epv == _U16_MAX else msg.epv / 100.0,
            lat_deg=lat / 1e7 if ok and lat is not None else None,
            lon_deg=lon / 1e7 if ok and lon is not None else None,
            alt_amsl_m=msg.alt / 1000.0 if ok else None,
        )
        self._set(t_s, gps=gps)

    def _sys_status(self, msg: Any, t_s: float) -> None:
        kw: dict[str, Any] = {
            "sensors_present": int(msg.onboard_control_sensors_present),
            "sensors_enabled": int(msg.onboard_control_sensors_enabled),
            "sensors_health": int(msg.onboard_control_sensors_health),
        }
        v = None if msg.voltage_battery == _U16_MAX else msg.voltage_battery / 1000.0
        if v is not None:
            prev: Battery | None = self._f.get("battery")
            if prev is None or self._battery_source != "BATTERY_STATUS":
                cur = None if msg.current_battery == -1 else msg.current_battery / 100.0
                rem = None if msg.battery_remaining < 0 else float(msg.battery_remaining)
                kw["battery"] = Battery(t_s, v, cur, rem, BatteryChargeState.UNDEFINED)
                self._battery_source = "SYS_STATUS"
        self._set(t_s, **kw)

    def _battery_status(self, msg: Any, t_s: float) -> None:
        if msg.id != 0:
            return  # battery 1 only (the one the failsafes use)
        cells_mv = [c for c in msg.voltages if c != _U16_MAX]
        ext = [c for c in getattr(msg, "voltages_ext", ()) if c not in (0, _U16_MAX)]
        cells_mv += ext
        if not cells_mv:
            prev: Battery | None = self._f.get("battery")
            volt = prev.voltage_v if prev is not None else math.nan
            cells: tuple[float, ...] = ()
        else:
            volt = sum(cells_mv) / 1000.0
            # one value above 5 V is the pack voltage (ArduPilot/PX4 without cell sensing)
            cells = tuple(c / 1000.0 for c in cells_mv) if max(cells_mv) <= 5000 else ()
        try:
            cs = BatteryChargeState(int(msg.charge_state))
        except ValueError:
            cs = BatteryChargeState.UNDEFINED
        cur = None if msg.current_battery == -1 else msg.current_battery / 100.0
        rem = None if msg.battery_remaining < 0 else float(msg.battery_remaining)
        consumed = None if msg.current_consumed < 0 else float(msg.current_consumed)
        self._battery_source = "BATTERY_STATUS"
        self._set(t_s, battery=Battery(t_s, volt, cur, rem, cs, cells, consumed))

    def _ekf(self, msg: Any, t_s: float) -> None:
        flags = int(msg.flags)
        variances = [_f(v) for v in (msg.velocity_variance, msg.pos_horiz_variance,
                                     msg.pos_vert_variance, msg.compass_variance)]
        att, vel, pos = bool(flags & ekf.EKF_ATTITUDE), bool(flags & ekf.EKF_VELOCITY_HORIZ), bool(
            flags & ekf.EKF_POS_HORIZ_ABS)
        const_pos = bool(flags & ekf.EKF_CONST_POS_MODE)
        var_ok = all(v is None or v < 1.0 for v in variances)
        ok = att and vel and pos and not const_pos and var_ok and not flags & ekf.EKF_UNINITIALIZED
        self._set(t_s, estimator=EstimatorHealth(
            t_s, ok, flags, pos and not const_pos, vel, att, *variances))

    def _estimator_status(self, msg: Any, t_s: float) -> None:
        flags = int(msg.flags)
        ratios = [_f(v) for v in (msg.vel_ratio, msg.pos_horiz_ratio, msg.pos_vert_ratio,
                                  msg.mag_ratio)]
        att, vel, pos = bool(flags & ekf.EKF_ATTITUDE), bool(flags & ekf.EKF_VELOCITY_HORIZ), bool(
            flags & ekf.EKF_POS_HORIZ_ABS)
        # PX4 sets CONST_POS_MODE whenever it sits on the ground: not a fault there
        var_ok = all(v is None or v < 1.0 for v in ratios)
        ok = att and vel and pos and var_ok and not flags & ekf.EKF_GPS_GLITCH
        self._set(t_s, estimator=EstimatorHealth(
            self._stamp_us(msg.time_usec, t_s), ok, flags, pos, vel, att,
            *ratios))

    def _ext_sys_state(self, msg: Any, t_s: float) -> None:
        try:
            ls = LandedState(int(msg.landed_state))
        except ValueError:
            ls = LandedState.UNDEFINED
        self._set(t_s, landed_state=ls)

    def _home(self, msg: Any, t_s: float) -> None:
        lat, lon, alt = _f(msg.latitude), _f(msg.longitude), _f(msg.altitude)
        if lat is None or lon is None or alt is None or abs(lat) > 90e7 or abs(lon) > 180e7:
            return self._bad("HOME_POSITION")
        self._set(t_s, home=Home(t_s, lat / 1e7, lon / 1e7, alt / 1000.0))

    def _distance_sensor(self, msg: Any, t_s: float) -> None:
        if msg.orientation != 25:  # MAV_SENSOR_ROTATION_PITCH_270 = downward
            return
        d = msg.current_distance / 100.0
        lo, hi = msg.min_distance / 100.0, msg.max_distance / 100.0
        val = d if (hi <= 0 or lo <= d <= hi) else None
        self._set(t_s, rangefinder_m=val, rangefinder_t_s=self._stamp(msg.time_boot_ms, t_s))

    def _rangefinder(self, msg: Any, t_s: float) -> None:
        d = _f(msg.distance)
        if d is None or d < 0:
            return self._bad("RANGEFINDER")
        self._set(t_s, rangefinder_m=d, rangefinder_t_s=t_s)

    def _servo(self, msg: Any, t_s: float) -> None:
        if msg.port != 0:
            return
        pwm = tuple(int(getattr(msg, f"servo{i}_raw", 0) or 0) for i in range(1, 17))
        self._set(t_s, servo=ServoOutputs(self._stamp_us(msg.time_usec, t_s), pwm))

    def _vfr_hud(self, msg: Any, t_s: float) -> None:
        self._set(t_s, throttle_pct=_f(msg.throttle), airspeed_mps=_f(msg.airspeed),
                  groundspeed_mps=_f(msg.groundspeed), climb_mps=_f(msg.climb))

    def _current_mode(self, msg: Any, t_s: float) -> None:
        ap = self._f.get("autopilot", Autopilot.UNKNOWN)
        mode, name = normalise_mode(ap, self._f.get("vehicle_type", 0), msg.intended_custom_mode)
        self._set(t_s, intended_mode=mode, intended_mode_raw=int(msg.intended_custom_mode),
                  standard_mode=int(msg.standard_mode))

    def _autopilot_version(self, msg: Any, t_s: float) -> None:
        custom = bytes(msg.flight_custom_version).split(b"\x00", 1)[0].decode("ascii", "replace")
        self._set(t_s, firmware_version=firmware_version_string(int(msg.flight_sw_version)),
                  firmware_custom=custom, capabilities=int(msg.capabilities))


    def _wind(self, msg: Any, t_s: float) -> None:
        d, v, vz = _f(msg.direction), _f(msg.speed), _f(msg.speed_z)
        if d is None or v is None or v < 0 or v > 100:
            return self._bad("WIND")
        self._set(t_s, wind=Wind(t_s, d % 360.0, v, -(vz or 0.0), "WIND"))

    def _wind_cov(self, msg: Any, t_s: float) -> None:
        wn, we, wd = _f(msg.wind_x), _f(msg.wind_y), _f(msg.wind_z)
        if wn is None or we is None or math.hypot(wn, we) > 100:
            return self._bad("WIND_COV")
        from_deg = math.degrees(math.atan2(-we, -wn)) % 360.0
        self._set(t_s, wind=Wind(self._stamp_us(msg.time_usec, t_s), from_deg,
                                 math.hypot(wn, we), wd or 0.0, "WIND_COV"))

    def _esc_telemetry(self, msg: Any, t_s: float) -> None:
        rpm = tuple(float(r) for r in msg.rpm)
        if any(r < 0 for r in rpm):
            return self._bad("ESC_TELEMETRY_1_TO_4")
        self._set(t_s, esc_rpm=Rpm(t_s, rpm, "ESC_TELEMETRY"))

    def _efi_status(self, msg: Any, t_s: float) -> None:
        r = _f(msg.rpm)
        if r is None or r < 0:
            return self._bad("EFI_STATUS")
        self._set(t_s, engine_rpm=Rpm(t_s, (r,), "EFI_STATUS"))

    def _rpm(self, msg: Any, t_s: float) -> None:
        r1, r2 = _f(msg.rpm1), _f(msg.rpm2)
        vals = tuple(max(0.0, r) for r in (r1, r2) if r is not None)  # -1 = sensor unhealthy
        if not vals:
            return self._bad("RPM")
        self._set(t_s, engine_rpm=Rpm(t_s, vals, "RPM"))


