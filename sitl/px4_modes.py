"""PX4 v1.16 identity tables as recorded (``../shared/data/sitl/px4/README.md``): the
custom_mode encoding (main mode in bits 16-23, AUTO sub mode in bits 24-31), the
CURRENT_MODE standard modes, and the Onboard-link default stream rates.
"""

from __future__ import annotations

MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
        "STABILIZED": 7}
AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
            "FOLLOW_TARGET": 8, "PRECLAND": 9}
STANDARD_MODE = {"AUTO.LOITER": 0, "AUTO.TAKEOFF": 8, "AUTO.LAND": 7, "POSCTL": 1,
                 "AUTO.RTL": 2, "OFFBOARD": 0, "AUTO.MISSION": 6}


def custom_mode(name: str) -> int:
    if name.startswith("AUTO."):
        return (MAIN["AUTO"] << 16) | (AUTO_SUB[name[5:]] << 24)
    return MAIN[name] << 16


def mode_from_custom(main: int, sub: int) -> str | None:
    for k, v in MAIN.items():
        if v == main:
            if k == "AUTO":
                for sk, sv in AUTO_SUB.items():
                    if sv == sub:
                        return "AUTO." + sk
                return None
            return k
    return None


# Onboard-mode default streams of PX4 v1.16 (Hz), measured on a fresh boot
DEFAULT_STREAMS = {
    "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0, "GLOBAL_POSITION_INT": 50.0,
    "HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "ALTITUDE": 10.0,
    "ATTITUDE_TARGET": 10.0, "POSITION_TARGET_LOCAL_NED": 10.0, "PING": 1.0,
    "DISTANCE_SENSOR": 10.0, "SERVO_OUTPUT_RAW": 10.0, "TIMESYNC": 10.0, "VFR_HUD": 10.0,
    "GPS_RAW_INT": 8.0, "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 5.0, "ESTIMATOR_STATUS": 1.0,
    "MISSION_CURRENT": 1.0, "SCALED_PRESSURE": 1.0, "SYSTEM_TIME": 1.0, "BATTERY_STATUS": 0.5,
    "CURRENT_MODE": 0.5, "HOME_POSITION": 0.5, "VIBRATION": 0.5,
    "POSITION_TARGET_GLOBAL_INT": 10.0,
}
