"""The one view of the vehicle the decision core sees: :func:`observe` turns a
:class:`flight.telemetry.VehicleState` into the state machine's :class:`Vehicle`, the same for
the live app and ``forcedland replay``."""

from __future__ import annotations

import math

from companion.config import AppConfig
from companion.decision.model import Vehicle
from flight.telemetry import LandedState, VehicleState


def ground_alt_m(st: VehicleState) -> float | None:
    """Ground (home) altitude AMSL, m: HOME_POSITION, else position minus relative altitude."""
    if st.home is not None:
        return st.home.alt_amsl_m
    if st.position is not None:
        return st.position.alt_amsl_m - st.position.alt_rel_m
    return None


def position_ok(st: VehicleState, cfg: AppConfig) -> bool:
    """A usable horizontal position: a fix of at least ``triggers.gps_min_fix`` (when GPS is
    reported) and the estimator's horizontal position flag (when reported)."""
    if st.position is None:
        return False
    if st.gps is not None and st.gps.fix_type < cfg.triggers.gps_min_fix:
        return False
    return not (st.estimator is not None and not st.estimator.pos_horiz_ok)


def observe(st: VehicleState, cfg: AppConfig, own_landed: bool = False) -> Vehicle | None:
    """The vehicle as the decision core sees it (None without a position). ``own_landed``: the
    app's own touchdown detector (an autopilot may never report ON_GROUND)."""
    p = st.position
    if p is None:
        return None
    g = ground_alt_m(st)
    agl = p.alt_amsl_m - g if g is not None else p.alt_rel_m
    gs = st.groundspeed_mps
    if gs is None or not math.isfinite(gs):
        gs = math.hypot(p.vel_ned_mps[0], p.vel_ned_mps[1])
    landed = st.landed_state == LandedState.ON_GROUND or own_landed
    return Vehicle(p.lat_deg, p.lon_deg, p.alt_amsl_m, agl, gs, st.mode, st.armed, landed,
                   position_ok(st, cfg))
