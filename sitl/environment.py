"""What the simulated airframes fly in and on: the wind (mean + first-order Gauss-Markov gusts,
seeded) and the lithium battery (open-circuit voltage curve, sag under load, forced
voltage / drain for failure injection). Pure, deterministic ``step(dt_s, ...)``.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from flight.validation import check_range


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


@dataclass(frozen=True, slots=True)
class WindParams:
    """Mean wind plus first-order Gauss-Markov gusts (Dryden-like, one time constant).

    mean_ned_mps: mean wind velocity (direction the air moves), each component in [-40, 40].
    gust_std_mps: standard deviation of each horizontal gust component, [0, 15].
    gust_tau_s: gust correlation time, [0.1, 60].
    """

    mean_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0
    gust_tau_s: float = 3.0

    def __post_init__(self) -> None:
        for i, c in enumerate(self.mean_ned_mps):
            check_range(f"WindParams.mean_ned_mps[{i}]", c, -40.0, 40.0)
        check_range("WindParams.gust_std_mps", self.gust_std_mps, 0.0, 15.0)
        check_range("WindParams.gust_tau_s", self.gust_tau_s, 0.1, 60.0)


class Wind:
    """Wind at the vehicle: ``mean + gust``; gusts evolve as an Ornstein-Uhlenbeck process."""

    def __init__(self, params: WindParams, rng: random.Random) -> None:
        self.params = params
        self._rng = rng
        self._gust = [0.0, 0.0, 0.0]

    @property
    def ned_mps(self) -> tuple[float, float, float]:
        m = self.params.mean_ned_mps
        g = self._gust
        return (m[0] + g[0], m[1] + g[1], m[2] + 0.3 * g[2])

    def step(self, dt_s: float) -> None:
        p = self.params
        if p.gust_std_mps <= 0.0:
            return
        a = math.exp(-dt_s / p.gust_tau_s)
        s = p.gust_std_mps * math.sqrt(1.0 - a * a)
        for i in range(3):
            self._gust[i] = a * self._gust[i] + s * self._rng.gauss(0.0, 1.0)


# --------------------------------------------------------------------------- battery


@dataclass(frozen=True, slots=True)
class BatteryParams:
    """Lithium pack.

    cells: series cells, [1, 14]. capacity_mah: [100, 100000].
    v_full_cell / v_empty_cell: open-circuit volts per cell at 100 % / 0 %, [2.5, 4.5].
    r_internal_ohm: pack internal resistance (sag = I * R), [0, 1].
    idle_current_a: draw when armed at zero throttle, [0, 50].
    hover_current_a: draw at hover throttle, [0, 500].
    """

    cells: int = 3
    capacity_mah: float = 3300.0
    v_full_cell: float = 4.2
    v_empty_cell: float = 3.3
    r_internal_ohm: float = 0.0
    idle_current_a: float = 0.5
    hover_current_a: float = 28.0

    def __post_init__(self) -> None:
        check_range("BatteryParams.cells", self.cells, 1, 14)
        check_range("BatteryParams.capacity_mah", self.capacity_mah, 100.0, 100000.0)
        check_range("BatteryParams.v_full_cell", self.v_full_cell, 2.5, 4.5)
        check_range("BatteryParams.v_empty_cell", self.v_empty_cell, 2.5, self.v_full_cell)
        check_range("BatteryParams.r_internal_ohm", self.r_internal_ohm, 0.0, 1.0)
        check_range("BatteryParams.idle_current_a", self.idle_current_a, 0.0, 50.0)
        check_range("BatteryParams.hover_current_a", self.hover_current_a, 0.0, 500.0)


class Battery:
    """Coulomb counting, linear open-circuit voltage vs charge, sag ``I * R``.

    Failure hooks: ``forced_voltage_v`` pins the terminal voltage (like ArduPilot's
    SIM_BATT_VOLTAGE), ``drain_rate_pct_s`` removes extra charge per second, ``step_drop``
    removes a fraction of charge at once.
    """

    def __init__(self, params: BatteryParams) -> None:
        self.params = params
        self.consumed_mah = 0.0
        self.extra_used_frac = 0.0
        self.current_a = 0.0
        self.forced_voltage_v: float | None = None
        self.drain_rate_pct_s = 0.0

    @property
    def remaining_frac(self) -> float:
        used = self.consumed_mah / self.params.capacity_mah + self.extra_used_frac
        return _clamp(1.0 - used, 0.0, 1.0)

    @property
    def ocv_v(self) -> float:
        p = self.params
        return p.cells * (p.v_empty_cell + (p.v_full_cell - p.v_empty_cell) * self.remaining_frac)

    @property
    def voltage_v(self) -> float:
        if self.forced_voltage_v is not None:
            return self.forced_voltage_v
        return max(0.0, self.ocv_v - self.current_a * self.params.r_internal_ohm)

    @property
    def cell_voltage_v(self) -> float:
        return self.voltage_v / self.params.cells

    def step_drop(self, frac: float) -> None:
        self.extra_used_frac = _clamp(self.extra_used_frac + frac, 0.0, 1.0)

    def step(self, dt_s: float, current_a: float) -> None:
        self.current_a = max(0.0, current_a)
        self.consumed_mah += self.current_a * dt_s / 3.6
        if self.drain_rate_pct_s > 0.0:
            self.step_drop(self.drain_rate_pct_s / 100.0 * dt_s)

