"""Fixed-wing engine / propulsion loss from telemetry alone (pure, no clock, no I/O).

Neither ArduPlane nor PX4 notices a dead engine: ArduPlane just asks for more throttle and
bleeds airspeed (BEHAVIOUR.md, "ArduPlane engine-out glide": VFR_HUD.throttle ≥ 90 and servo3
2000 at +1.2–1.4 s, climb < −1 m/s at +0.5 s, airspeed < 18 m/s at +1.5 s). Two independent
signatures are watched, each debounced:

- **energy**: the throttle demand (VFR_HUD.throttle, or the throttle servo's PWM mapped to %,
  whichever is higher) is at least ``throttle_high_pct`` while the total specific energy
  ``E = h + v²/2g`` (h = altitude AMSL, v = airspeed, else groundspeed) falls faster than
  ``energy_loss_mps``. A healthy aircraft at high throttle gains energy (that is what the
  throttle is for); a normal descent, a commanded idle glide and a landing have the throttle
  low, so none of them fires. dE/dt is the least-squares slope of E over the last
  ``energy_window_s`` of position samples.
- **rpm**: ESC / engine rpm telemetry, when the vehicle sends it and it has been seen alive:
  the ratio rpm / throttle is learned while healthy; with the throttle demand at least
  ``rpm_throttle_min_pct``, rpm below ``rpm_dead_frac`` of what that ratio predicts is a
  stopped or wind-milling engine.

Only airborne fixed-wing vehicles are watched (``require_fixed_wing``). The detector fires once
(:class:`EngineOut`); :meth:`EngineOutDetector.reset` re-arms it.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

from flight.telemetry import FIXED_WING_TYPES, LandedState, VehicleState
from flight.validation import check_range

G_MPS2 = 9.80665
# what the detector reads: HEARTBEAT, GLOBAL_POSITION_INT, SERVO_OUTPUT_RAW, VFR_HUD,
# EXTENDED_SYS_STATE, EFI_STATUS, RPM, ESC_TELEMETRY_1_TO_4 (for a filtered tlog replay)
MESSAGE_IDS = frozenset({0, 33, 36, 74, 245, 225, 226, 11030})


@dataclass(frozen=True, slots=True)
class EngineOutParams:
    """Parameters of :class:`EngineOutDetector`.

    throttle_high_pct: throttle demand at/above which the aircraft must not lose energy,
      % [10, 100] (ArduPlane cruise trim 50 %, the failure drives it to 100 %).
    energy_loss_mps: specific-energy loss rate (m of energy height per s) that counts as
      losing energy, m/s [0.2, 20].
    energy_window_s: least-squares window of the energy slope, s [0.2, 5].
    energy_hold_s: how long both must hold before firing, s [0, 5].
    min_samples: position samples needed in the window, [3, 100].
    rpm_throttle_min_pct: throttle demand above which rpm must follow it, % [5, 100].
    rpm_dead_frac: rpm below this fraction of the learned rpm-per-throttle prediction is a
      dead engine, [0.01, 0.9].
    rpm_alive_min: rpm that proves the telemetry is real (learning starts), rev/min [1, 1e5].
    rpm_hold_s: debounce of the rpm signature, s [0, 5].
    throttle_servo: 1-based SERVO_OUTPUT_RAW channel of the throttle (0 = not used), [0, 16].
    pwm_min_us / pwm_max_us: throttle PWM for 0 % / 100 %, µs [500, 2500].
    require_fixed_wing: only watch MAV_TYPE fixed-wing / VTOL vehicles.
    use_rpm: watch rpm telemetry when it is sent (False: energy signature only).
    """

    throttle_high_pct: float = 65.0
    energy_loss_mps: float = 2.0
    energy_window_s: float = 1.0
    energy_hold_s: float = 0.3
    min_samples: int = 4
    rpm_throttle_min_pct: float = 30.0
    rpm_dead_frac: float = 0.3
    rpm_alive_min: float = 500.0
    rpm_hold_s: float = 0.3
    throttle_servo: int = 3
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    require_fixed_wing: bool = True
    use_rpm: bool = True

    def __post_init__(self) -> None:
        n = "EngineOutParams."
        check_range(n + "throttle_high_pct", self.throttle_high_pct, 10.0, 100.0)
        check_range(n + "energy_loss_mps", self.energy_loss_mps, 0.2, 20.0)
        check_range(n + "energy_window_s", self.energy_window_s, 0.2, 5.0)
        check_range(n + "energy_hold_s", self.energy_hold_s, 0.0, 5.0)
        check_range(n + "min_samples", self.min_samples, 3, 100)
        check_range(n + "rpm_throttle_min_pct", self.rpm_throttle_min_pct, 5.0, 100.0)
        check_range(n + "rpm_dead_frac", self.rpm_dead_frac, 0.01, 0.9)
        check_range(n + "rpm_alive_min", self.rpm_alive_min, 1.0, 1e5)
        check_range(n + "rpm_hold_s", self.rpm_hold_s, 0.0, 5.0)
        check_range(n + "throttle_servo", self.throttle_servo, 0, 16)
        check_range(n + "pwm_min_us", self.pwm_min_us, 500.0, 2500.0)
        check_range(n + "pwm_max_us", self.pwm_max_us, self.pwm_min_us + 1.0, 2500.0)


@dataclass(frozen=True, slots=True)
class EngineOut:
    """The detection: when, by which signature, and the numbers that made it fire."""

    t_s: float
    source: str  # "energy" or "rpm"
    throttle_pct: float
    energy_rate_mps: float | None  # dE/dt at firing (None if not yet measurable)
    rpm: float | None
    detail: str


def specific_energy_m(alt_m: float, speed_mps: float) -> float:
    """Total specific energy (energy height) h + v²/(2g), m."""
    return alt_m + speed_mps * speed_mps / (2.0 * G_MPS2)


def slope(samples: list[tuple[float, float]]) -> float | None:
    """Least-squares slope dy/dt of ``[(t, y), ...]`` (None with < 2 distinct times)."""
    n = len(samples)
    if n < 2:
        return None
    mt = sum(t for t, _ in samples) / n
    my = sum(y for _, y in samples) / n
    stt = sum((t - mt) ** 2 for t, _ in samples)
    if stt <= 1e-12:
        return None
    return sum((t - mt) * (y - my) for t, y in samples) / stt


class EngineOutDetector:
    """``update(state) -> EngineOut | None`` per snapshot; fires once (see module docstring)."""

    def __init__(self, params: EngineOutParams | None = None) -> None:
        self.p = params or EngineOutParams()
        self._energy: collections.deque[tuple[float, float]] = collections.deque()
        self._last_pos_t: float | None = None
        self._energy_since: float | None = None
        self._rpm_since: float | None = None
        self._rpm_per_pct: float | None = None  # learned while healthy, per new rpm sample
        self._last_rpm_t: float | None = None
        self.energy_rate_mps: float | None = None
        self.fired: EngineOut | None = None

    def reset(self) -> None:
        """Re-arm (after the pilot or a restart of the engine); keeps the learned rpm ratio."""
        self._energy.clear()
        self._last_pos_t = None
        self._energy_since = self._rpm_since = None
        self.fired = None

    def throttle_pct(self, s: VehicleState) -> float | None:
        """Throttle demand, %: max of VFR_HUD.throttle and the throttle servo's PWM."""
        vals: list[float] = []
        if s.throttle_pct is not None and math.isfinite(s.throttle_pct):
            vals.append(s.throttle_pct)
        ch = self.p.throttle_servo
        if ch and s.servo is not None and len(s.servo.pwm_us) >= ch:
            pwm = s.servo.pwm_us[ch - 1]
            if pwm > 0:
                span = self.p.pwm_max_us - self.p.pwm_min_us
                vals.append(max(0.0, min(100.0, 100.0 * (pwm - self.p.pwm_min_us) / span)))
        return max(vals) if vals else None

    @staticmethod
    def rpm(s: VehicleState) -> tuple[float, float] | None:
        """(t_s, highest rpm) reported (engine first, else ESC), None without rpm telemetry."""
        for r in (s.engine_rpm, s.esc_rpm):
            if r is not None and r.rpm:
                return r.t_s, max(r.rpm)
        return None

    def _watched(self, s: VehicleState) -> bool:
        if not s.armed or s.landed_state == LandedState.ON_GROUND:
            return False
        return not self.p.require_fixed_wing or s.vehicle_type in FIXED_WING_TYPES

    def _sample_energy(self, s: VehicleState) -> None:
        pos = s.position
        if pos is None or pos.t_s == self._last_pos_t:
            return
        v = s.airspeed_mps if s.airspeed_mps is not None else s.groundspeed_mps
        if v is None or not math.isfinite(v):
            return
        self._last_pos_t = pos.t_s
        self._energy.append((pos.t_s, specific_energy_m(pos.alt_amsl_m, v)))
        while self._energy and self._energy[0][0] < pos.t_s - self.p.energy_window_s - 1e-9:
            self._energy.popleft()
        self.energy_rate_mps = (slope(list(self._energy))
                                if len(self._energy) >= self.p.min_samples else None)

    def update(self, s: VehicleState) -> EngineOut | None:
        """Feed one snapshot (companion time ``s.t_s``); the detection at the instant it fires."""
        if self.fired is not None:
            return None
        if not self._watched(s):
            self._energy.clear()
            self._energy_since = self._rpm_since = None
            return None
        p, t = self.p, s.t_s
        self._sample_energy(s)
        thr = self.throttle_pct(s)
        rate = self.energy_rate_mps
        rpm_sample = self.rpm(s) if p.use_rpm else None
        rpm = None if rpm_sample is None else rpm_sample[1]

        # energy signature
        losing = (thr is not None and thr >= p.throttle_high_pct and rate is not None
                  and rate <= -p.energy_loss_mps)
        if losing:
            self._energy_since = t if self._energy_since is None else self._energy_since
            if t - self._energy_since >= p.energy_hold_s - 1e-9 and thr is not None:
                return self._fire(EngineOut(
                    t, "energy", thr, rate, rpm,
                    f"throttle {thr:.0f} % while energy falls {-(rate or 0.0):.1f} m/s"))
        else:
            self._energy_since = None

        # rpm signature
        if rpm_sample is not None and rpm is not None and thr is not None:
            dead = False
            if self._rpm_per_pct is not None and thr >= p.rpm_throttle_min_pct:
                dead = rpm < p.rpm_dead_frac * self._rpm_per_pct * thr
            if dead:
                self._rpm_since = t if self._rpm_since is None else self._rpm_since
                if t - self._rpm_since >= p.rpm_hold_s - 1e-9:
                    want = self._rpm_per_pct * thr if self._rpm_per_pct else 0.0
                    return self._fire(EngineOut(
                        t, "rpm", thr, rate, rpm,
                        f"rpm {rpm:.0f} at throttle {thr:.0f} % (healthy ≈ {want:.0f})"))
            else:
                self._rpm_since = None
                new = rpm_sample[0] != self._last_rpm_t
                self._last_rpm_t = rpm_sample[0]
                if new and rpm >= p.rpm_alive_min and thr >= max(5.0, 0.5 * p.rpm_throttle_min_pct):
                    k = rpm / thr
                    self._rpm_per_pct = k if self._rpm_per_pct is None else (
                        0.9 * self._rpm_per_pct + 0.1 * k)
        return None

    def _fire(self, ev: EngineOut) -> EngineOut:
        self.fired = ev
        return ev
