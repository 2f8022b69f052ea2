"""Controllability check before committing to a forced landing (pure).

Two parts:

- :func:`assess` — a snapshot check of the autopilot's health and attitude tracking: the link
  is alive, the estimator reports a good attitude, the vehicle is not tumbling (tilt and body
  rates within limits) and, when a thrust loss is known, that it is not in free fall.
- :class:`ResponseCheck` — the response to the first motion command: within ``window_s`` of
  the command the vehicle must close on the target by ``min_progress_m`` or move toward it
  at ``min_speed_mps``; an aircraft that ignores its first command is not controllable.

Not controllable → the secondary system (parachute when fitted, else land in place).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight.telemetry import VehicleState
from flight.validation import check_range


@dataclass(frozen=True, slots=True)
class ControllabilityParams:
    """max_tilt_deg [10, 90]: |roll| or |pitch| above → tumbling; max_rate_dps [30, 2000]:
    body-rate magnitude above → tumbling; max_sink_mps [1, 50]: sink rate above → free fall;
    link_timeout_s [0.5, 60]: autopilot heartbeat age limit; window_s [1, 60] and
    min_progress_m [0.1, 50] / min_speed_mps [0.05, 20]: the first-command response."""

    max_tilt_deg: float = 60.0
    max_rate_dps: float = 250.0
    max_sink_mps: float = 8.0
    link_timeout_s: float = 2.0
    window_s: float = 5.0
    min_progress_m: float = 1.0
    min_speed_mps: float = 0.3

    def __post_init__(self) -> None:
        for name, lo, hi in (("max_tilt_deg", 10, 90), ("max_rate_dps", 30, 2000),
                             ("max_sink_mps", 1, 50), ("link_timeout_s", 0.5, 60),
                             ("window_s", 1, 60), ("min_progress_m", 0.1, 50),
                             ("min_speed_mps", 0.05, 20)):
            check_range(f"ControllabilityParams.{name}", getattr(self, name), lo, hi)


@dataclass(frozen=True, slots=True)
class Verdict:
    ok: bool
    detail: str


def assess(state: VehicleState, t_s: float, p: ControllabilityParams | None = None) -> Verdict:
    """Is the vehicle controllable enough to fly it to a site? (``t_s`` companion clock)."""
    p = p or ControllabilityParams()
    problems: list[str] = []
    if state.heartbeat_t_s is None or t_s - state.heartbeat_t_s > p.link_timeout_s or (
        state.link_lost
    ):
        problems.append("no autopilot link")
    est = state.estimator
    if est is not None and not est.attitude_ok:
        problems.append("attitude estimate bad")
    att = state.attitude
    if att is not None:
        vals = (att.roll_rad, att.pitch_rad, *att.rates_rps)
        if not all(math.isfinite(v) for v in vals):
            problems.append("attitude not finite")
        else:
            tilt = max(abs(math.degrees(att.roll_rad)), abs(math.degrees(att.pitch_rad)))
            if tilt > p.max_tilt_deg:
                problems.append(f"tilt {tilt:.0f} deg")
            rate = math.degrees(math.sqrt(sum(r * r for r in att.rates_rps)))
            if rate > p.max_rate_dps:
                problems.append(f"rates {rate:.0f} deg/s")
    climb = state.climb_mps
    if climb is None and state.position is not None:
        climb = -state.position.vel_ned_mps[2]
    if climb is not None and math.isfinite(climb) and -climb > p.max_sink_mps:
        problems.append(f"sinking {-climb:.1f} m/s")
    if problems:
        return Verdict(False, ", ".join(problems))
    return Verdict(True, "ok")


class ResponseCheck:
    """Watch the response to the first motion command (see module docstring)."""

    def __init__(self, p: ControllabilityParams | None = None) -> None:
        self.p = p or ControllabilityParams()
        self.t0_s: float | None = None
        self.d0_m = math.inf
        self.best_m = math.inf
        self.done = False

    def start(self, t_s: float, dist_m: float) -> None:
        if self.t0_s is None:
            self.t0_s, self.d0_m, self.best_m = t_s, dist_m, dist_m

    def update(self, t_s: float, dist_m: float, closing_speed_mps: float) -> bool | None:
        """None while undecided; True once it responds; False when the window passed without."""
        if self.t0_s is None or self.done:
            return None
        self.best_m = min(self.best_m, dist_m)
        if (self.d0_m - self.best_m >= self.p.min_progress_m
                or closing_speed_mps >= self.p.min_speed_mps or dist_m < self.p.min_progress_m):
            self.done = True
            return True
        if t_s - self.t0_s > self.p.window_s:
            self.done = True
            return False
        return None
