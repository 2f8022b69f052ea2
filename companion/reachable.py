"""Can the vehicle get to a site? A frozen snapshot of what that takes, made on the control
loop and handed to the vision worker (which never reads the app's mutable state).

Battery (or any trigger that leaves the aircraft steerable): the flight time to the site and
down to it, plus the margin, within the time left. Thrust loss: within the reach of the
touchdown predicted from the sink and drift in the telemetry (:mod:`companion.reach`), else
within the prior sink rate × speed circle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.reach import DriftPrediction


@dataclass(frozen=True, slots=True)
class ReachSnapshot:
    t_s: float  # when it was taken (companion clock)
    urgent: bool  # thrust loss: the drift model decides
    drift: DriftPrediction | None
    time_left_s: float  # flight time budget left, s (inf: no budget)
    cruise_speed_mps: float
    max_descent_rate_mps: float
    time_margin_s: float
    motor_failure_sink_mps: float
    motor_failure_speed_mps: float

    def reaches(self, north_m: float, east_m: float, agl_m: float) -> bool:
        """A site ``north_m, east_m`` of the vehicle, which is ``agl_m`` above it."""
        dist_m = math.hypot(north_m, east_m)
        if self.urgent:
            if self.drift is not None:
                return self.drift.reaches(north_m, east_m)
            t_air = max(0.0, agl_m) / self.motor_failure_sink_mps
            return dist_m <= self.motor_failure_speed_mps * t_air
        need = dist_m / self.cruise_speed_mps + max(0.0, agl_m) / self.max_descent_rate_mps
        return need + self.time_margin_s <= self.time_left_s
