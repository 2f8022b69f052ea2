"""Parameter writes with echo check, and the fixed-wing glide switch built on them.

``await set_param(link, name, value)`` sends PARAM_SET (REAL32; ArduPilot converts to the
parameter's own type, PX4's float parameters take it as is) and waits for the PARAM_VALUE echo of
that name; an echo with another value raises :class:`ParamRejected`, silence after the retries
:class:`flight.errors.LinkTimeout`.

``await glide_switch(link, autopilot, best_glide_mps)`` — what makes the firmware glide on a dead
engine instead of holding height with throttle it does not have:

- ArduPlane (BEHAVIOUR.md, plane/README.md: ``AP_TECS`` ``is_gliding = ... || throttle_max == 0``):
  ``THR_MAX = 0`` puts TECS into gliding mode (pitch controls airspeed only); on its own it keeps
  the AIRSPEED_CRUISE target (22 m/s), which a dead airframe can only hold by diving at the pitch
  limit (3 m per m instead of 4.5–5.7). So the airspeed targets go to best glide as well:
  ``AIRSPEED_CRUISE`` (cruise / loiter / waypoints) and ``TECS_LAND_ARSPD`` (the landing
  approach, else (AIRSPEED_MIN + AIRSPEED_CRUISE)/2). The mission also carries DO_CHANGE_SPEED.
- PX4 fixed-wing: ``FW_THR_MAX = 0`` and ``FW_AIRSPD_TRIM`` = best glide (not yet checked
  against the real PX4).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from flight.errors import FlightError, LinkTimeout
from flight.telemetry import Autopilot

if TYPE_CHECKING:
    from flight.link import MavLink

PARAM_TYPE_REAL32 = 9


class ParamRejected(FlightError):
    """The echo of a PARAM_SET carried another value: ``want`` / ``got``."""

    def __init__(self, name: str, want: float, got: float) -> None:
        self.name, self.want, self.got = name, want, got
        super().__init__(f"PARAM_SET {name}: wanted {want:g}, vehicle has {got:g}")


async def set_param(link: MavLink, name: str, value: float, timeout_s: float = 1.0,
                    retries: int = 3, tol: float = 1e-3) -> float:
    """Set ``name`` to ``value`` and return the echoed value (see module docstring)."""
    if not math.isfinite(value):
        raise ValueError(f"set_param {name}: value must be finite, got {value}")
    if not 0 < len(name) <= 16:
        raise ValueError(f"set_param: name must be 1-16 characters, got {name!r}")
    sysid, compid = link.target_ids()
    with link.subscribe("PARAM_VALUE", maxsize=64) as sub:
        for _attempt in range(retries + 1):
            link.send(link.mav.param_set_encode(sysid, compid, name.encode(), float(value),
                                                PARAM_TYPE_REAL32))
            deadline = link.clock.now_s() + timeout_s
            while (remaining := deadline - link.clock.now_s()) > 0:
                try:
                    m = await sub.get(timeout_s=remaining)
                except LinkTimeout:
                    break
                pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                if pid.rstrip("\x00") != name:
                    continue
                got = float(m.param_value)
                if abs(got - value) > tol * max(1.0, abs(value)):
                    raise ParamRejected(name, value, got)
                return got
    raise LinkTimeout(f"PARAM_VALUE echo of {name}={value:g}", timeout_s * (retries + 1))


def glide_params(autopilot: Autopilot, best_glide_mps: float) -> list[tuple[str, float]]:
    """The parameter writes of the glide switch for ``autopilot`` (in order)."""
    if autopilot is Autopilot.ARDUPILOT:
        return [("THR_MAX", 0.0), ("AIRSPEED_CRUISE", best_glide_mps),
                ("TECS_LAND_ARSPD", best_glide_mps)]
    if autopilot is Autopilot.PX4:
        return [("FW_THR_MAX", 0.0), ("FW_AIRSPD_TRIM", best_glide_mps)]
    raise ValueError(f"glide switch: unknown autopilot {autopilot}")


async def glide_switch(link: MavLink, autopilot: Autopilot, best_glide_mps: float,
                       timeout_s: float = 1.0) -> dict[str, float]:
    """Write the glide parameters; returns {name: echoed value}."""
    out: dict[str, float] = {}
    for name, value in glide_params(autopilot, best_glide_mps):
        out[name] = await set_param(link, name, value, timeout_s=timeout_s)
    return out
