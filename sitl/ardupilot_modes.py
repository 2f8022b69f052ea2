"""ArduCopter / ArduPlane mode numbers and the REQUEST_DATA_STREAM groups as the simulated
ArduPilot flavour (:mod:`sitl.ardupilot`) uses them."""

from __future__ import annotations

from sitl.autopilot import M

COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 16: "POSHOLD",
                17: "BRAKE", 21: "SMART_RTL"}
COPTER_NEEDS_POS = {3, 4, 5, 6, 7, 16, 17, 21}
PLANE_MODES = {0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 5: "FBWA", 6: "FBWB", 7: "CRUISE",
               10: "AUTO", 11: "RTL", 12: "LOITER", 13: "TAKEOFF", 15: "GUIDED"}

# REQUEST_DATA_STREAM groups (ArduPilot GCS_MAVLink stream tables, the messages simulated)
STREAM_GROUPS = {
    M.MAV_DATA_STREAM_RAW_SENSORS: ("RAW_IMU", "SCALED_PRESSURE"),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "POSITION_TARGET_GLOBAL_INT",
                                        "MISSION_CURRENT"),
    M.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW", "RC_CHANNELS"),
    M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "SIMSTATE"),
    M.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    M.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT",
                               "DISTANCE_SENSOR", "EXTENDED_SYS_STATE", "VIBRATION"),
}
