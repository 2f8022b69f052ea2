"""Is the vehicle ready to arm? The checks a ground station shows before takeoff, as a pure
function of one :class:`VehicleState`: ``unmet_checks(state) -> [UnmetCheck, ...]`` (empty =
ready).

What a cold real firmware goes through (measured on ``../shared/firmware``, speed-up 1):

- ArduCopter 4.7.0-dev: HEARTBEAT ``MAV_STATE_BOOT`` until "ArduPilot Ready" (≈ 1 s); EKF flags
  0x400 (uninitialised) → 0 → 0xa7 (no absolute horizontal position) → 0x33f at ≈ 40 s; GPS 3D
  fix at ≈ 9 s; HOME_POSITION at ≈ 18 s; the SYS_STATUS pre-arm bit (present, unhealthy)
  turns healthy at ≈ 41 s; each ARM before that is answered FAILED with "Arm: …" texts ("Arm:
  AHRS: waiting for home", "Arm: Need Position Estimate", "Arm: Gyros inconsistent"), and every
  30 s a "PreArm: …" text repeats the first failing check.
- PX4 v1.16 SIH: ESTIMATOR_STATUS good ≈ 1.5 s after the first HEARTBEAT, ARM answered
  TEMPORARILY_REJECTED until then; it does not report the pre-arm bit in SYS_STATUS, so its
  texts ("Preflight Fail: …", "Arming denied: …") are the only pre-arm signal.

Checks (names are stable, for JSON): ``heartbeat``, ``booting``, ``gps``, ``ekf``, ``home``,
``sensors`` (gyro/accel/mag/baro/GPS present and enabled but unhealthy), ``prearm`` (the
SYS_STATUS pre-arm bit when the firmware reports it, else the firmware's recent pre-arm texts).
"""

from __future__ import annotations

from dataclasses import dataclass

from flight.link import mavlink
from flight.telemetry import StatusText, VehicleState
from flight.validation import check_range

#: texts with which the firmwares report a failed pre-arm/arming check
PREARM_PREFIXES = ("PreArm:", "Arm:", "Preflight Fail:", "Arming denied", "Preflight fail")

_CORE_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                 | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                 | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                 | mavlink.MAV_SYS_STATUS_SENSOR_GPS)
_PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK


@dataclass(frozen=True, slots=True)
class ReadinessParams:
    """min_gps_fix [2, 6]: GPS_FIX_TYPE needed (3 = 3D).
    quote_window_s [0, 120] s: pre-arm texts this recent are quoted as the reason of a failing
    SYS_STATUS pre-arm bit (ArduPilot repeats its PreArm texts every 30 s, hence 35 s).
    text_window_s [0, 60] s: where the firmware reports no pre-arm bit (PX4), a pre-arm failure
    text this recent counts as a failing check by itself.
    require_home: HOME_POSITION must have been received.
    """

    min_gps_fix: int = 3
    quote_window_s: float = 35.0
    text_window_s: float = 3.0
    require_home: bool = True

    def __post_init__(self) -> None:
        check_range("ReadinessParams.min_gps_fix", self.min_gps_fix, 2, 6)
        check_range("ReadinessParams.quote_window_s", self.quote_window_s, 0.0, 120.0)
        check_range("ReadinessParams.text_window_s", self.text_window_s, 0.0, 60.0)


@dataclass(frozen=True, slots=True)
class UnmetCheck:
    """One failing readiness check: ``name`` (see module docstring) and what was seen."""

    name: str
    detail: str

    def __str__(self) -> str:
        return f"{self.name}: {self.detail}"


def prearm_texts(state: VehicleState, window_s: float) -> list[StatusText]:
    """The firmware's pre-arm/arming failure texts of the last ``window_s`` s, oldest first,
    one per distinct text (its latest)."""
    latest: dict[str, StatusText] = {}
    for tx in state.statustexts:
        if state.t_s - tx.t_s <= window_s and tx.text.strip().startswith(PREARM_PREFIXES):
            latest[tx.text.strip()] = tx
    return sorted(latest.values(), key=lambda t: t.t_s)


def _sensor_names(bits: int) -> str:
    names = mavlink.enums["MAV_SYS_STATUS_SENSOR"]
    return ", ".join(names[b].name.replace("MAV_SYS_STATUS_SENSOR_", "")
                     for b in sorted(names) if b and bits & b)


def unmet_checks(state: VehicleState,
                 params: ReadinessParams | None = None) -> list[UnmetCheck]:
    """The readiness checks ``state`` fails, in the order a ground station lists them."""
    p = params or ReadinessParams()
    out: list[UnmetCheck] = []
    if state.heartbeat_t_s is None:
        return [UnmetCheck("heartbeat", "no HEARTBEAT from the autopilot yet")]
    if state.system_status == mavlink.MAV_STATE_BOOT:
        out.append(UnmetCheck("booting", "autopilot still booting (MAV_STATE_BOOT)"))
    gps = state.gps
    if gps is None:
        out.append(UnmetCheck("gps", "no GPS_RAW_INT yet"))
    elif gps.fix_type < p.min_gps_fix:
        out.append(UnmetCheck("gps", f"GPS fix type {gps.fix_type}, {gps.satellites} satellites "
                                     f"(need {p.min_gps_fix})"))
    est = state.estimator
    if est is None:
        out.append(UnmetCheck("ekf", "no EKF_STATUS_REPORT / ESTIMATOR_STATUS yet"))
    elif not est.ok:
        missing = [n for n, ok in (("attitude", est.attitude_ok),
                                   ("horizontal velocity", est.vel_horiz_ok),
                                   ("absolute position", est.pos_horiz_ok)) if not ok]
        why = "no " + ", ".join(missing) if missing else "variance high or not initialised"
        out.append(UnmetCheck("ekf", f"EKF not ready: {why} (flags 0x{est.flags:x})"))
    if p.require_home and state.home is None:
        out.append(UnmetCheck("home", "no HOME_POSITION yet (home not set)"))
    bad = state.sensors_present & state.sensors_enabled & ~state.sensors_health & _CORE_SENSORS
    if bad:
        out.append(UnmetCheck("sensors", f"unhealthy: {_sensor_names(bad)}"))
    if state.sensors_present & _PREARM_BIT:  # the firmware reports its pre-arm verdict
        if not state.sensors_health & _PREARM_BIT:
            quoted = "; ".join(t.text.strip() for t in prearm_texts(state, p.quote_window_s)[-3:])
            out.append(UnmetCheck("prearm", "pre-arm checks failing (SYS_STATUS)"
                                  + (f": {quoted}" if quoted else "")))
    elif not state.sensors_health & _PREARM_BIT:  # no verdict bit (PX4): its recent texts
        texts = prearm_texts(state, p.text_window_s)
        if texts:
            out.append(UnmetCheck("prearm", "; ".join(t.text.strip() for t in texts[-3:])))
    return out


def summary(unmet: list[UnmetCheck]) -> str:
    """One line: ``ekf: …; home: …`` (``ready`` when empty)."""
    return "; ".join(str(u) for u in unmet) if unmet else "ready"
