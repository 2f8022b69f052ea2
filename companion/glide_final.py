"""The glide path on the final, closed loop by airspeed (pure: energy in, speed out).

With the engine dead and the autopilot in its gliding mode (ArduPlane THR_MAX 0: TECS holds
the airspeed, not the height) the touchdown comes where the energy runs out, and the planned
one is only as good as the model and the wind estimate behind it (the sitl dev runs: 30–120 m
long or short at 10 m/s). The one control left is the airspeed: the ground glide ratio
``g(V) = (V − headwind) / sink(V)`` (sink from the airframe's polar). In still air it is best
at best glide and falls faster (high: fly faster, steeper); into a strong headwind it grows
with speed (the speed to fly: low, fly faster; high, slower). :func:`final_speed_mps` picks the
airspeed in [best glide, max] whose ``g`` matches the glide ratio that is left to the aim point,
measured now (height over the strip, distance along the landing line): it is judged from the
actual state on every call, not from the plan.

Frames: local NE metres, headings in degrees true; heights AGL at the strip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.glide import GlideParams, GlideState
from flight.validation import check_range


@dataclass(frozen=True, slots=True)
class FinalParams:
    """step_mps: airspeed grid step, m/s [0.1, 2]; min_height_m: below this the speed is
    left alone, m [0, 100] (16 m/s commanded at 21 m flared at 12.6 m and floated wings level
    44 m beside the strip: sitl dev seed 2); deadband_mps: a new speed only when it differs
    this much from the one flown, m/s [0, 5]."""

    step_mps: float = 0.25
    min_height_m: float = 30.0
    deadband_mps: float = 0.75

    def __post_init__(self) -> None:
        n = "FinalParams."
        check_range(n + "step_mps", self.step_mps, 0.1, 2.0)
        check_range(n + "min_height_m", self.min_height_m, 0.0, 100.0)
        check_range(n + "deadband_mps", self.deadband_mps, 0.0, 5.0)


def ground_glide_ratio(v_mps: float, headwind_mps: float, gp: GlideParams) -> float:
    """Ground distance per height at airspeed ``v_mps`` into ``headwind_mps`` (the polar's
    sink; without a polar, the sink at best glide scaled by (v / V_bg)³)."""
    return (v_mps - headwind_mps) / max(gp.sink_at_mps(v_mps), 1e-3)


def final_speed_mps(gs: GlideState, aim_ne_m: tuple[float, float], heading_deg: float,
                    gp: GlideParams, max_mps: float,
                    fp: FinalParams | None = None) -> float | None:
    """The airspeed (m/s, in [best glide, ``max_mps``]) whose ground glide ratio best matches
    the one left to ``aim_ne_m`` along ``heading_deg`` from ``gs``; None below
    ``min_height_m`` or past the aim point (leave the speed as it is)."""
    fp = fp or FinalParams()
    h = gs.height_agl_m
    u = (math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg)))
    dist = (aim_ne_m[0] - gs.pos_ne_m[0]) * u[0] + (aim_ne_m[1] - gs.pos_ne_m[1]) * u[1]
    if h < fp.min_height_m or dist <= 0.0:
        return None
    need = dist / h
    head = -(gs.wind_ne_mps[0] * u[0] + gs.wind_ne_mps[1] * u[1])
    v0 = gp.best_glide_mps
    n = max(0, int((max_mps - v0) / fp.step_mps + 1e-9))
    speeds = [v0 + i * fp.step_mps for i in range(n + 1)]
    return min(speeds, key=lambda v: abs(ground_glide_ratio(v, head, gp) - need))
