"""Trigger monitor: pure rules over :class:`flight.telemetry.VehicleState` snapshots.

``TriggerMonitor.update(inputs)`` is called with every new snapshot (any rate) and returns the
:class:`TriggerEvent` s that fired at that instant. No clock, no I/O: time is ``inputs.t_s``,
so the same monitor runs live, in the simulator and over a recorded .tlog (``forcedland replay``).

Rules (each debounced; a rule fires once, then re-arms after its condition has been clear for
``REARM_S``; a higher severity of the same rule fires again at once):

- **battery**: per-cell voltage (cells from config or inferred from the first voltage seen),
  remaining %, BATTERY_STATUS.charge_state, the autopilot's own battery texts
  ("Battery 1 is critical", PX4 "Emergency battery level", ...).
- **thrust loss**: ArduPilot "Potential Thrust Loss (N)" / PX4 motor-failure texts (EMERGENCY),
  or a motor output saturated while the vehicle sinks (fires ≈0.5 s after a motor failure,
  well before the autopilot's own text, which comes ≈3 s later — BEHAVIOUR.md).
- **GPS loss / EKF unhealthy**: fix type below ``gps_min_fix``; estimator horizontal
  position not OK; "EKF variance"/"EKF Failsafe" texts.
- **GCS link lost**: the GCS heartbeat (when the companion sees it) older than
  ``gcs_timeout_s``, or the autopilot's "GCS Failsafe" text.
- **autopilot link lost**: the autopilot's own heartbeat older than ``link_timeout_s``.
- **geofence**: distance from home / height above home beyond the configured fence, or the
  autopilot's fence breach text.
- **operator request**: MAV_CMD_USER_1 to our component or ``forcedland trigger``.
- **autopilot failsafe**: the autopilot switched to LAND/RTL on its own, as the one mode
  attribution (:mod:`flight.modes`) decided from the firmware's evidence and passed in
  ``inputs.autopilot_failsafe``. LAND is CRITICAL (it will land wherever it is), RTL is
  WARNING (it flies home).
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass

import pymap3d

from companion.config import TriggerConfig
from companion.engine_out import EngineOutDetector
from flight.modes import ModeAttribution
from flight.telemetry import BatteryChargeState, FlightMode, LandedState, VehicleState

REARM_S = 5.0  # a fired rule re-arms after its condition has been clear this long


class Cause(enum.Enum):
    BATTERY = "battery"
    THRUST_LOSS = "thrust_loss"
    GPS_LOSS = "gps_loss"
    EKF_UNHEALTHY = "ekf_unhealthy"
    GCS_LOST = "gcs_lost"
    LINK_LOST = "link_lost"
    GEOFENCE = "geofence"
    OPERATOR = "operator"
    AUTOPILOT_FAILSAFE = "autopilot_failsafe"
    ENGINE_OUT = "engine_out"  # fixed-wing propulsion loss (companion.engine_out)


class Severity(enum.IntEnum):
    INFO = 0
    WARNING = 1
    CRITICAL = 2  # a forced landing starts at this level
    EMERGENCY = 3  # seconds count (thrust loss)


# What the GCS is told on a forced-landing trigger ("FL: battery critical — forced landing").
CAUSE_WORDS = {
    Cause.BATTERY: "battery critical",
    Cause.THRUST_LOSS: "thrust loss",
    Cause.GPS_LOSS: "GPS lost",
    Cause.EKF_UNHEALTHY: "EKF unhealthy",
    Cause.GCS_LOST: "GCS link lost",
    Cause.LINK_LOST: "autopilot link lost",
    Cause.GEOFENCE: "geofence breach",
    Cause.OPERATOR: "operator request",
    Cause.AUTOPILOT_FAILSAFE: "autopilot failsafe",
    Cause.ENGINE_OUT: "engine out",
}


@dataclass(frozen=True, slots=True)
class TriggerEvent:
    t_s: float
    cause: Cause
    severity: Severity
    detail: str


@dataclass(frozen=True, slots=True)
class TriggerInputs:
    """What the monitor looks at, at time ``t_s`` (companion clock)."""

    t_s: float
    state: VehicleState
    gcs_heartbeat_t_s: float | None = None  # None = the companion does not see a GCS
    operator_request: str | None = None  # reason text when a request arrived since last time
    # the last armed mode change the one attribution (flight.modes) gave to the autopilot's
    # failsafe, since the previous update (None: none)
    autopilot_failsafe: ModeAttribution | None = None


_BATT_CRIT_TEXT = re.compile(
    r"battery \d* ?is critical|emergency battery|battery.*emergency|critical battery", re.I)
_BATT_LOW_TEXT = re.compile(r"battery \d* ?is low|low battery", re.I)
_THRUST_TEXT = re.compile(r"thrust loss|motor\s*\d*\s*fail|esc\s*\d*\s*fail|motor failure", re.I)
_EKF_TEXT = re.compile(r"ekf variance|ekf failsafe", re.I)
_GCS_TEXT = re.compile(r"gcs failsafe(?! cleared)", re.I)
_FENCE_TEXT = re.compile(r"fence breach|geofence (violated|breach)|outside fence", re.I)


class _Debounce:
    """Condition must hold ``hold_s``; fires once; re-arms after clear for ``REARM_S``."""

    __slots__ = ("hold_s", "since_t", "fired", "clear_since_t")

    def __init__(self, hold_s: float) -> None:
        self.hold_s = hold_s
        self.since_t: float | None = None
        self.fired = False
        self.clear_since_t: float | None = None

    def update(self, cond: bool, t_s: float) -> bool:
        if cond:
            self.clear_since_t = None
            if self.since_t is None:
                self.since_t = t_s
            if not self.fired and t_s - self.since_t >= self.hold_s - 1e-9:
                self.fired = True
                return True
            return False
        self.since_t = None
        if self.fired:
            if self.clear_since_t is None:
                self.clear_since_t = t_s
            elif t_s - self.clear_since_t >= REARM_S:
                self.fired = False
                self.clear_since_t = None
        return False


def airborne(state: VehicleState) -> bool:
    """Armed and not reported on the ground."""
    return state.armed and state.landed_state != LandedState.ON_GROUND


def infer_cells(pack_v: float) -> int:
    """Series cell count from a (near full) LiPo pack voltage: ceil(V / 4.25 V)."""
    if not math.isfinite(pack_v) or pack_v <= 0:
        return 0
    return max(1, math.ceil(pack_v / 4.25))


class TriggerMonitor:
    """Stateful (debounce) but pure: ``update(inputs) -> list[TriggerEvent]``."""

    def __init__(self, cfg: TriggerConfig, motor_count: int = 4, battery_cells: int = 0,
                 engine_out: EngineOutDetector | None = None) -> None:
        """``engine_out``: a fixed-wing's engine-failure detector (its ENGINE_OUT rule); with
        it the multicopter motor-saturation rule is off (a plane's throttle servo sits at full
        in every climb)."""
        self.cfg = cfg
        self.engine_out = engine_out
        self.motor_count = motor_count
        self.cells = battery_cells
        c = cfg
        self._d = {
            "batt_low": _Debounce(c.battery_debounce_s),
            "batt_crit": _Debounce(c.battery_debounce_s),
            "sat": _Debounce(c.thrust_debounce_s),
            "gps": _Debounce(c.gps_debounce_s),
            "ekf": _Debounce(c.gps_debounce_s),
            "gcs": _Debounce(0.0),
            "link": _Debounce(0.0),
            "fence": _Debounce(0.5),
        }
        self._seen_texts: dict[tuple[float, str], float] = {}
        self.events: list[TriggerEvent] = []  # every event fired so far (bounded by use)

    # -- helpers -------------------------------------------------------------------------
    def _new_texts(self, state: VehicleState, t_s: float) -> list[tuple[int, str, float]]:
        out = []
        for st in state.statustexts:
            key = (st.t_s, st.text)
            if key in self._seen_texts:
                continue
            self._seen_texts[key] = t_s
            out.append((st.severity, st.text, st.t_s))
        if len(self._seen_texts) > 256:
            keep = {(x.t_s, x.text) for x in state.statustexts}
            self._seen_texts = {k: v for k, v in self._seen_texts.items() if k in keep}
        return out

    def cell_voltage_v(self, state: VehicleState) -> float | None:
        b = state.battery
        if b is None:
            return None
        cells = [v for v in b.cell_voltages_v if math.isfinite(v) and 0.5 < v < 5.0]
        if len(cells) >= 2:
            return min(cells)
        v = b.voltage_v
        if not math.isfinite(v) or v <= 0:
            return None
        if self.cells == 0:
            self.cells = infer_cells(v)
        return v / self.cells if self.cells else None

    # -- the rules -----------------------------------------------------------------------
    def update(self, inp: TriggerInputs) -> list[TriggerEvent]:
        s, t, c = inp.state, inp.t_s, self.cfg
        out: list[TriggerEvent] = []

        def fire(cause: Cause, sev: Severity, detail: str) -> None:
            out.append(TriggerEvent(t, cause, sev, detail))

        texts = self._new_texts(s, t)
        air = airborne(s)
        cell_v = self.cell_voltage_v(s)  # also infers the cell count on the ground

        # autopilot link
        hb_age = None if s.heartbeat_t_s is None else t - s.heartbeat_t_s
        if self._d["link"].update(hb_age is not None and hb_age > c.link_timeout_s, t):
            fire(Cause.LINK_LOST, Severity.WARNING,
                 f"no autopilot heartbeat for {hb_age:.1f} s")

        if not air:
            return self._done(out)

        # battery
        b = s.battery
        crit_reasons, low_reasons = [], []
        if cell_v is not None:
            if cell_v <= c.cell_critical_v:
                crit_reasons.append(f"{cell_v:.2f} V/cell")
            elif cell_v <= c.cell_low_v:
                low_reasons.append(f"{cell_v:.2f} V/cell")
        if b is not None:
            if b.remaining_pct is not None and 0 <= b.remaining_pct <= c.remaining_critical_pct:
                crit_reasons.append(f"{b.remaining_pct:.0f} % left")
            if b.charge_state in (BatteryChargeState.CRITICAL, BatteryChargeState.EMERGENCY,
                                  BatteryChargeState.FAILED):
                crit_reasons.append(f"charge_state {b.charge_state.name}")
            elif b.charge_state == BatteryChargeState.LOW:
                low_reasons.append("charge_state LOW")
        ap_crit = b is not None and b.charge_state in (
            BatteryChargeState.CRITICAL, BatteryChargeState.EMERGENCY, BatteryChargeState.FAILED)
        batt_text_crit = [x for _, x, _ in texts if _BATT_CRIT_TEXT.search(x)]
        if ap_crit and b is not None and not batt_text_crit:
            # the autopilot has already debounced its own charge_state: no extra delay
            batt_text_crit = [f"charge_state {b.charge_state.name}"]
        batt_text_low = [x for _, x, _ in texts if _BATT_LOW_TEXT.search(x)]
        if batt_text_crit and not self._d["batt_crit"].fired:
            self._d["batt_crit"].fired = True
            fire(Cause.BATTERY, Severity.CRITICAL, f"autopilot: {batt_text_crit[0]}")
        elif self._d["batt_crit"].update(bool(crit_reasons), t):
            fire(Cause.BATTERY, Severity.CRITICAL, ", ".join(crit_reasons))
        if not self._d["batt_crit"].fired:
            if batt_text_low and not self._d["batt_low"].fired:
                self._d["batt_low"].fired = True
                fire(Cause.BATTERY, Severity.WARNING, f'autopilot: "{batt_text_low[0]}"')
            elif self._d["batt_low"].update(bool(low_reasons), t):
                fire(Cause.BATTERY, Severity.WARNING, ", ".join(low_reasons))

        # thrust / motor loss
        thrust_texts = [x for _, x, _ in texts if _THRUST_TEXT.search(x)]
        if thrust_texts:
            fire(Cause.THRUST_LOSS, Severity.EMERGENCY, f'autopilot: "{thrust_texts[0]}"')
            self._d["sat"].fired = True
        sat_detail = self._saturation(s) if self.engine_out is None else None
        if self.engine_out is not None:
            eo = self.engine_out.update(s)
            if eo is not None:
                fire(Cause.ENGINE_OUT, Severity.EMERGENCY, f"{eo.source}: {eo.detail}")
        if self._d["sat"].update(sat_detail is not None, t) and sat_detail:
            fire(Cause.THRUST_LOSS, Severity.EMERGENCY, sat_detail)

        # GPS / EKF
        g = s.gps
        gps_bad = g is not None and g.fix_type < c.gps_min_fix
        if self._d["gps"].update(gps_bad, t) and g is not None:
            fire(Cause.GPS_LOSS, Severity.CRITICAL,
                 f"GPS fix {g.fix_type}, {g.satellites} satellites")
        e = s.estimator
        ekf_texts = [x for _, x, _ in texts if _EKF_TEXT.search(x)]
        ekf_bad = e is not None and not e.pos_horiz_ok
        if ekf_texts and not self._d["ekf"].fired:
            self._d["ekf"].fired = True
            fire(Cause.EKF_UNHEALTHY, Severity.CRITICAL, f'autopilot: "{ekf_texts[0]}"')
        elif self._d["ekf"].update(ekf_bad, t) and e is not None:
            fire(Cause.EKF_UNHEALTHY, Severity.CRITICAL,
                 f"estimator horizontal position not OK (flags 0x{e.flags:x})")

        # GCS link
        gcs_sev = Severity.CRITICAL if c.gcs_loss_forced_landing else Severity.WARNING
        gcs_texts = [x for _, x, _ in texts if _GCS_TEXT.search(x)]
        gcs_age = None if inp.gcs_heartbeat_t_s is None else t - inp.gcs_heartbeat_t_s
        if gcs_texts and not self._d["gcs"].fired:
            self._d["gcs"].fired = True
            fire(Cause.GCS_LOST, gcs_sev, f'autopilot: "{gcs_texts[0]}"')
        elif self._d["gcs"].update(gcs_age is not None and gcs_age > c.gcs_timeout_s, t):
            fire(Cause.GCS_LOST, gcs_sev, f"no GCS heartbeat for {gcs_age:.1f} s")

        # geofence
        fence_detail = self._fence(s)
        fence_texts = [x for _, x, _ in texts if _FENCE_TEXT.search(x)]
        if fence_texts and not self._d["fence"].fired:
            self._d["fence"].fired = True
            fire(Cause.GEOFENCE, Severity.CRITICAL, f'autopilot: "{fence_texts[0]}"')
        elif self._d["fence"].update(fence_detail is not None, t) and fence_detail:
            fire(Cause.GEOFENCE, Severity.CRITICAL, fence_detail)

        # operator
        if inp.operator_request is not None:
            fire(Cause.OPERATOR, Severity.CRITICAL, inp.operator_request or "operator request")

        # the autopilot's own failsafe mode change
        fs = inp.autopilot_failsafe
        if fs is not None and fs.change.new in (FlightMode.LAND, FlightMode.RTL):
            sev = Severity.CRITICAL if fs.change.new == FlightMode.LAND else Severity.WARNING
            fire(Cause.AUTOPILOT_FAILSAFE, sev,
                 f"autopilot switched to {fs.change.new.value} ({fs.why})")
        return self._done(out)

    def _done(self, out: list[TriggerEvent]) -> list[TriggerEvent]:
        self.events.extend(out)
        if len(self.events) > 1000:
            del self.events[:-1000]
        return out

    def _saturation(self, s: VehicleState) -> str | None:
        if s.servo is None:
            return None
        motors = s.servo.pwm_us[: self.motor_count]
        if not motors:
            return None
        top = max(motors)
        climb = s.climb_mps
        if climb is None and s.position is not None:
            climb = -s.position.vel_ned_mps[2]
        if climb is None or not math.isfinite(climb):
            return None
        if top >= self.cfg.thrust_saturation_pwm_us and climb < -self.cfg.thrust_descent_mps:
            idx = motors.index(top) + 1
            return f"motor {idx} saturated at {top} us while sinking {-climb:.1f} m/s"
        return None

    def _fence(self, s: VehicleState) -> str | None:
        c = self.cfg
        p, h = s.position, s.home
        if p is None:
            return None
        if c.fence_max_alt_m > 0 and p.alt_rel_m > c.fence_max_alt_m:
            return f"{p.alt_rel_m:.0f} m above home > fence {c.fence_max_alt_m:.0f} m"
        if c.fence_radius_m > 0 and h is not None:
            n, e, _ = pymap3d.geodetic2ned(p.lat_deg, p.lon_deg, h.alt_amsl_m,
                                           h.lat_deg, h.lon_deg, h.alt_amsl_m)
            d = math.hypot(n, e)
            if d > c.fence_radius_m:
                return f"{d:.0f} m from home > fence {c.fence_radius_m:.0f} m"
        return None
