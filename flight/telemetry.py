"""Typed telemetry: frozen dataclasses in SI units, and the :class:`VehicleState` snapshot.

MAVLink integer encodings (degE7, mm, cdeg, cV, cA) are converted in the decoder
(:mod:`flight.state`), never here. Every field carries its unit in its name. A value the
autopilot has not sent (yet) is ``None`` or NaN, never a made-up number.

This module is the contract between ``flight`` (which fills it) and ``companion`` /
``sitl`` (which read it): add fields, do not rename them.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from flight.pose import GeoPose

# MAV_TYPE values of fixed-wing airframes: MAV_TYPE_FIXED_WING and the VTOLs
FIXED_WING_TYPES = frozenset({1, 19, 20, 21, 22, 23, 24, 25})


class FlightMode(enum.Enum):
    """Flight mode normalised across firmwares (the raw value is kept beside it)."""

    UNKNOWN = "UNKNOWN"
    MANUAL = "MANUAL"
    STABILIZED = "STABILIZED"
    ACRO = "ACRO"
    ALT_HOLD = "ALT_HOLD"
    POSITION = "POSITION"  # ArduPilot LOITER / PX4 POSCTL
    HOLD = "HOLD"  # PX4 AUTO.LOITER / ArduPilot BRAKE-like hold
    GUIDED = "GUIDED"  # ArduPilot GUIDED
    OFFBOARD = "OFFBOARD"  # PX4 OFFBOARD
    AUTO = "AUTO"  # mission
    TAKEOFF = "TAKEOFF"
    RTL = "RTL"
    LAND = "LAND"
    CIRCLE = "CIRCLE"
    OTHER = "OTHER"


class Autopilot(enum.Enum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    UNKNOWN = "unknown"


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class BatteryChargeState(enum.IntEnum):
    """MAV_BATTERY_CHARGE_STATE values."""

    UNDEFINED = 0
    OK = 1
    LOW = 2
    CRITICAL = 3
    EMERGENCY = 4
    FAILED = 5
    UNHEALTHY = 6
    CHARGING = 7


@dataclass(frozen=True, slots=True)
class Position:
    t_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    vel_ned_mps: tuple[float, float, float]
    heading_deg: float | None = None


@dataclass(frozen=True, slots=True)
class LocalPosition:
    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Attitude:
    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_rps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class SimTruth(GeoPose):
    """The simulator's own truth, when a SITL sends it: ArduPilot SITL ``SIM_STATE`` (asked for
    with SET_MESSAGE_INTERVAL), PX4 SIH ``HIL_STATE_QUATERNION`` (its ground-truth topics).
    Never sent by a real aircraft. The pose fields (positional) of :class:`GeoPose`, then these
    by keyword."""

    t_s: float  # companion arrival time
    vel_ned_mps: tuple[float, float, float]
    source: str  # "SIM_STATE" / "HIL_STATE_QUATERNION"


@dataclass(frozen=True, slots=True)
class GpsInfo:
    t_s: float
    fix_type: int  # GPS_FIX_TYPE (0 none, 1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed)
    satellites: int
    eph_m: float | None
    epv_m: float | None
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None


@dataclass(frozen=True, slots=True)
class Battery:
    t_s: float
    voltage_v: float
    current_a: float | None
    remaining_pct: float | None
    charge_state: BatteryChargeState = BatteryChargeState.UNDEFINED
    cell_voltages_v: tuple[float, ...] = ()
    consumed_mah: float | None = None


@dataclass(frozen=True, slots=True)
class EstimatorHealth:
    """EKF_STATUS_REPORT (ArduPilot) or ESTIMATOR_STATUS (PX4), normalised.

    ``ok`` is True when attitude, horizontal velocity and absolute horizontal position are
    all reported good and no variance exceeds 1.0 (the firmwares' own failsafe threshold).
    """

    t_s: float
    ok: bool
    flags: int
    pos_horiz_ok: bool
    vel_horiz_ok: bool
    attitude_ok: bool
    velocity_variance: float | None = None
    pos_horiz_variance: float | None = None
    pos_vert_variance: float | None = None
    compass_variance: float | None = None


@dataclass(frozen=True, slots=True)
class StatusText:
    t_s: float
    severity: int  # MAV_SEVERITY: 0 EMERGENCY ... 7 DEBUG
    text: str


@dataclass(frozen=True, slots=True)
class Home:
    t_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass(frozen=True, slots=True)
class ServoOutputs:
    t_s: float
    pwm_us: tuple[int, ...]  # servo1..servoN raw, 0 = unused


@dataclass(frozen=True, slots=True)
class Wind:
    """The autopilot's wind estimate (ArduPilot WIND / PX4 WIND_COV), normalised.

    ``from_deg`` is where the wind comes from (0..360, true), ``speed_mps`` its horizontal
    speed; :attr:`vel_ne_mps` is the air-mass velocity (where it blows to), north/east.
    """

    t_s: float
    from_deg: float
    speed_mps: float
    speed_down_mps: float = 0.0
    source: str = ""  # "WIND" or "WIND_COV"

    @property
    def vel_ne_mps(self) -> tuple[float, float]:
        r = math.radians(self.from_deg)
        return (-self.speed_mps * math.cos(r), -self.speed_mps * math.sin(r))


@dataclass(frozen=True, slots=True)
class Rpm:
    """Propulsion speed telemetry: one value per ESC / engine, rev/min (0 = stopped or not
    fitted). ``source``: "ESC_TELEMETRY" (ArduPilot ESC_TELEMETRY_1_TO_4), "EFI_STATUS" or
    "RPM" (ArduPilot RPM sensor)."""

    t_s: float
    rpm: tuple[float, ...]
    source: str = ""


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The latest known state of the vehicle, as one immutable snapshot stamped ``t_s``
    (companion clock). Built by :class:`flight.state.StateTracker`; ``None`` = never received.
    """

    t_s: float
    autopilot: Autopilot = Autopilot.UNKNOWN
    vehicle_type: int = 0  # MAV_TYPE
    sysid: int = 0
    compid: int = 0
    heartbeat_t_s: float | None = None
    armed: bool = False
    mode: FlightMode = FlightMode.UNKNOWN
    mode_raw: int = 0  # HEARTBEAT.custom_mode as sent
    system_status: int = 0  # MAV_STATE
    landed_state: LandedState = LandedState.UNDEFINED
    position: Position | None = None
    local_position: LocalPosition | None = None
    attitude: Attitude | None = None
    gps: GpsInfo | None = None
    battery: Battery | None = None
    estimator: EstimatorHealth | None = None
    home: Home | None = None
    rangefinder_m: float | None = None
    rangefinder_t_s: float | None = None
    servo: ServoOutputs | None = None
    throttle_pct: float | None = None  # VFR_HUD.throttle
    airspeed_mps: float | None = None
    groundspeed_mps: float | None = None
    climb_mps: float | None = None
    sensors_health: int = 0  # SYS_STATUS onboard_control_sensors_health bitmask
    sensors_present: int = 0
    sensors_enabled: int = 0
    statustexts: tuple[StatusText, ...] = field(default=())  # most recent last, bounded
    autopilot_time_offset_s: float | None = None  # companion_t = autopilot_boot_t + offset
    # --- added by the flight link (issue 3) ---
    mode_name: str = ""  # firmware's own mode name, e.g. "GUIDED", "AUTO.LOITER"
    base_mode: int = 0  # HEARTBEAT.base_mode
    intended_mode: FlightMode | None = None  # PX4 CURRENT_MODE.intended_custom_mode, normalised
    intended_mode_raw: int | None = None
    standard_mode: int | None = None  # CURRENT_MODE.standard_mode (MAV_STANDARD_MODE)
    last_statustext: StatusText | None = None
    link_lost: bool = False  # nothing from the autopilot for LinkConfig.link_loss_timeout_s
    time_sync_source: str = ""  # "timesync", "arrival" or "" (unmapped)
    firmware_version: str | None = None  # AUTOPILOT_VERSION.flight_sw_version, e.g. "4.7.0-dev"
    firmware_custom: str | None = None  # AUTOPILOT_VERSION.flight_custom_version (git hash)
    capabilities: int | None = None  # MAV_PROTOCOL_CAPABILITY bitmask
    autopilot_unix_time_s: float | None = None  # SYSTEM_TIME.time_unix_usec
    sim_truth: SimTruth | None = None  # a SITL's truth (never from a real aircraft)
    # --- added for the fixed-wing engine-out work (issue 17) ---
    wind: Wind | None = None  # WIND (ArduPilot) / WIND_COV (PX4)
    esc_rpm: Rpm | None = None  # ESC_TELEMETRY_1_TO_4
    engine_rpm: Rpm | None = None  # EFI_STATUS / RPM

    @property
    def ekf_ok(self) -> bool | None:
        """Estimator health (None before any EKF_STATUS_REPORT / ESTIMATOR_STATUS)."""
        return None if self.estimator is None else self.estimator.ok

    @property
    def gps_fix(self) -> int | None:
        return None if self.gps is None else self.gps.fix_type
