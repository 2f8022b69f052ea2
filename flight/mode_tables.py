"""Flight-mode tables: ArduCopter / ArduPlane ``custom_mode`` numbers and PX4 main / sub
modes to the normalised :class:`flight.telemetry.FlightMode` and back (pure)."""

from __future__ import annotations

from flight.telemetry import FIXED_WING_TYPES, Autopilot, FlightMode

M = FlightMode
ARDUCOPTER_MODES: dict[int, tuple[str, FlightMode]] = {
    0: ("STABILIZE", M.STABILIZED), 1: ("ACRO", M.ACRO), 2: ("ALT_HOLD", M.ALT_HOLD),
    3: ("AUTO", M.AUTO), 4: ("GUIDED", M.GUIDED), 5: ("LOITER", M.POSITION), 6: ("RTL", M.RTL),
    7: ("CIRCLE", M.CIRCLE), 9: ("LAND", M.LAND), 11: ("DRIFT", M.OTHER), 13: ("SPORT", M.OTHER),
    14: ("FLIP", M.OTHER), 15: ("AUTOTUNE", M.OTHER), 16: ("POSHOLD", M.POSITION),
    17: ("BRAKE", M.HOLD), 18: ("THROW", M.OTHER), 19: ("AVOID_ADSB", M.OTHER),
    20: ("GUIDED_NOGPS", M.GUIDED), 21: ("SMART_RTL", M.RTL), 22: ("FLOWHOLD", M.POSITION),
    23: ("FOLLOW", M.OTHER), 24: ("ZIGZAG", M.OTHER), 25: ("SYSTEMID", M.OTHER),
    26: ("AUTOROTATE", M.OTHER), 27: ("AUTO_RTL", M.RTL), 28: ("TURTLE", M.OTHER),
}
ARDUPLANE_MODES: dict[int, tuple[str, FlightMode]] = {
    0: ("MANUAL", M.MANUAL), 1: ("CIRCLE", M.CIRCLE), 2: ("STABILIZE", M.STABILIZED),
    3: ("TRAINING", M.STABILIZED), 4: ("ACRO", M.ACRO), 5: ("FBWA", M.STABILIZED),
    6: ("FBWB", M.ALT_HOLD), 7: ("CRUISE", M.POSITION), 8: ("AUTOTUNE", M.OTHER),
    10: ("AUTO", M.AUTO), 11: ("RTL", M.RTL), 12: ("LOITER", M.HOLD), 13: ("TAKEOFF", M.TAKEOFF),
    14: ("AVOID_ADSB", M.OTHER), 15: ("GUIDED", M.GUIDED), 17: ("QSTABILIZE", M.STABILIZED),
    18: ("QHOVER", M.ALT_HOLD), 19: ("QLOITER", M.POSITION), 20: ("QLAND", M.LAND),
    21: ("QRTL", M.RTL), 22: ("QAUTOTUNE", M.OTHER), 23: ("QACRO", M.ACRO),
    24: ("THERMAL", M.OTHER), 25: ("LOITER_ALT_QLAND", M.LAND),
}
PX4_MAIN_MODES: dict[int, tuple[str, FlightMode]] = {
    1: ("MANUAL", M.MANUAL), 2: ("ALTCTL", M.ALT_HOLD), 3: ("POSCTL", M.POSITION),
    5: ("ACRO", M.ACRO), 6: ("OFFBOARD", M.OFFBOARD), 7: ("STABILIZED", M.STABILIZED),
    8: ("RATTITUDE", M.STABILIZED),
}
PX4_AUTO_SUB_MODES: dict[int, tuple[str, FlightMode]] = {
    1: ("AUTO.READY", M.HOLD), 2: ("AUTO.TAKEOFF", M.TAKEOFF), 3: ("AUTO.LOITER", M.HOLD),
    4: ("AUTO.MISSION", M.AUTO), 5: ("AUTO.RTL", M.RTL), 6: ("AUTO.LAND", M.LAND),
    7: ("AUTO.RTGS", M.RTL), 8: ("AUTO.FOLLOW_TARGET", M.OTHER), 9: ("AUTO.PRECLAND", M.LAND),
    10: ("AUTO.VTOL_TAKEOFF", M.TAKEOFF),
}
PX4_MAIN_AUTO = 4



def normalise_mode(autopilot: Autopilot, vehicle_type: int, custom_mode: int) -> tuple[FlightMode, str]:
    """(normalised mode, firmware name) of a HEARTBEAT/CURRENT_MODE ``custom_mode``."""
    if autopilot is Autopilot.PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        if main == PX4_MAIN_AUTO:
            name, mode = PX4_AUTO_SUB_MODES.get(sub, (f"AUTO.{sub}", M.OTHER))
            return mode, name
        name, mode = PX4_MAIN_MODES.get(main, (f"PX4_{main}.{sub}", M.UNKNOWN))
        return mode, name
    if autopilot is Autopilot.ARDUPILOT:
        table = ARDUPLANE_MODES if vehicle_type in FIXED_WING_TYPES else ARDUCOPTER_MODES
        name, mode = table.get(custom_mode, (f"MODE_{custom_mode}", M.OTHER))
        return mode, name
    return M.UNKNOWN, f"MODE_{custom_mode}"


def ardupilot_custom_mode(mode: FlightMode, vehicle_type: int = 2) -> int:
    """ArduPilot ``custom_mode`` for a normalised mode (first match in the table)."""
    table = ARDUPLANE_MODES if vehicle_type in FIXED_WING_TYPES else ARDUCOPTER_MODES
    prefer = {M.POSITION: "LOITER", M.STABILIZED: "STABILIZE", M.GUIDED: "GUIDED", M.RTL: "RTL",
              M.HOLD: "BRAKE" if table is ARDUCOPTER_MODES else "LOITER", M.LAND: "LAND"}
    for num, (name, m) in table.items():
        if m is mode and (mode not in prefer or prefer[mode] == name):
            return num
    raise ValueError(f"no ArduPilot mode for {mode.name} (vehicle type {vehicle_type})")


def px4_custom_mode(mode: FlightMode) -> tuple[int, int]:
    """PX4 (main mode, sub mode) for a normalised mode."""
    for sub, (_name, m) in PX4_AUTO_SUB_MODES.items():
        if m is mode and sub in (2, 3, 4, 5, 6):
            return PX4_MAIN_AUTO, sub
    for main, (_name, m) in PX4_MAIN_MODES.items():
        if m is mode:
            return main, 0
    raise ValueError(f"no PX4 mode for {mode.name}")
