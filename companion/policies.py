"""The supervisor's policies as pure functions (no I/O, no clock, no asyncio): what the app
used to decide in line between the table's steps — a best-effort re-rank after a thrust loss,
the re-check debounce, its own touchdown detector, when to re-check / watch / pre-select, when
a monitoring selection may answer a trigger, what to re-send once the link is back, and the
closing speed the response watch judges. The supervisor (:mod:`companion.app`) calls these and
only executes what they return; ``tests/test_policies.py`` holds them to numbers."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import pymap3d

from companion.decision.model import (
    COMMANDING,
    Awaiting,
    LandHere,
    Machine,
    Purpose,
    Reposition,
    State,
)
from companion.sites import FinderResult, miss_m
from flight.geodesy import horizontal_m
from flight.telemetry import FlightMode

# ------------------------------------------------------------------ thrust loss: best effort


def best_effort(res: FinderResult, prefer_ne_m: tuple[float, float] | None
                ) -> tuple[FinderResult, str] | None:
    """After a thrust loss with no site within the predicted reach: landing in place is where
    the drift goes anyway, so go for the ordinary (not last-resort) site nearest the predicted
    touchdown ``prefer_ne_m`` (north, east of the vehicle, m) instead. Returns the re-ranked
    result — that site first, marked reachable, the rest renumbered — and the journal note;
    None when there is no ordinary site."""
    ordinary = [g for g in res.sites if not g.site.last_resort]
    if not ordinary:
        return None
    best = min(ordinary, key=lambda g: miss_m(g.site, prefer_ne_m))
    rest = [g for g in res.sites if g is not best]
    chosen = dataclasses.replace(best, site=dataclasses.replace(best.site, reachable=True))
    sites = tuple(dataclasses.replace(g, site=dataclasses.replace(g.site, rank=i + 1))
                  for i, g in enumerate([chosen, *rest]))
    note = (f"no site within the predicted reach: best effort toward the {best.site.class_name} "
            f"site {miss_m(best.site, prefer_ne_m):.1f} m from the predicted touchdown")
    return dataclasses.replace(res, sites=sites), note


# ------------------------------------------------------------------ re-check debounce


@dataclass(frozen=True, slots=True)
class Debounce:
    """Consecutive failed checks: ``need`` in a row fire once (and start the count again); a
    success clears it. One count for the re-checks on the way and the watch of the final
    descent (as they alternate only at the DESCENDING boundary)."""

    fails: int = 0
    need: int = 2

    def update(self, ok: bool) -> tuple[Debounce, bool]:
        """The next count and whether this check fires (the ``need``-th failure in a row)."""
        if ok:
            return dataclasses.replace(self, fails=0), False
        n = self.fails + 1
        if n >= self.need:
            return dataclasses.replace(self, fails=0), True
        return dataclasses.replace(self, fails=n), False


# ------------------------------------------------------------------ touchdown detector

TOUCHDOWN_STILL_S = 3.0  # still this long on the ground = landed
TOUCHDOWN_AGL_M = 1.5  # below this above home
TOUCHDOWN_VZ_MPS = 0.15  # |vertical speed| below
TOUCHDOWN_GS_MPS = 0.3  # ground speed below
AIRBORNE_AGAIN_AGL_M = 2.0  # above this after a detected touchdown: flying again


@dataclass(frozen=True, slots=True)
class Touchdown:
    """The app's own land detector for the landing phases: still (|vertical| < 0.15 m/s,
    ground speed < 0.3 m/s) below 1.5 m above home for 3 s. An autopilot may never report
    ON_GROUND — ArduPilot with saturated motors after a thrust loss does not — and the
    touchdown must still be recorded. ``landed`` feeds :func:`companion.observe.observe`."""

    landed: bool = False
    still_since_s: float | None = None

    def update(self, t_s: float, agl_m: float, vel_ned_mps: tuple[float, float, float],
               active: bool) -> tuple[Touchdown, bool]:
        """The next detector state and whether a touchdown was detected just now. ``active``:
        the machine is in a landing phase (:data:`companion.decision.model.ACTIVE`)."""
        if self.landed:
            if agl_m > AIRBORNE_AGAIN_AGL_M:  # airborne again (the next flight)
                return dataclasses.replace(self, landed=False), False
            return self, False
        if not active:
            return dataclasses.replace(self, still_since_s=None), False
        vn, ve, vd = vel_ned_mps
        still = abs(vd) < TOUCHDOWN_VZ_MPS and math.hypot(vn, ve) < TOUCHDOWN_GS_MPS and \
            agl_m < TOUCHDOWN_AGL_M
        if not still:
            return dataclasses.replace(self, still_since_s=None), False
        if self.still_since_s is None:
            return dataclasses.replace(self, still_since_s=t_s), False
        if t_s - self.still_since_s >= TOUCHDOWN_STILL_S:
            return dataclasses.replace(self, landed=True), True
        return self, False


# ------------------------------------------------------------------ when to look again

RECHECK_PERIOD_S = 2.0  # fresh frames on the way to the site
WATCH_PERIOD_S = 1.0  # the footprint watch of the final descent
WATCH_MIN_MARGIN_M = 0.5  # the watch stops this far above selection.min_agl_m
PRESELECT_MIN_MARGIN_M = 2.0  # no pre-selection below min_agl_m + this


def recheck_due(m: Machine, t_s: float, last_t_s: float, agl_m: float | None,
                min_agl_m: float) -> Purpose | None:
    """Which look, if any, is due now (the caller has checked that a site is chosen, the
    camera works and no vision job runs): a ``RECHECK`` every 2 s on the way to the site; a
    ``WATCH`` of the footprint every 1 s in the final descent (no re-check height pending)
    down to ``min_agl_m`` + 0.5 m. ``last_t_s``: the last one sent; ``agl_m``: None without a
    position."""
    if m.state == State.REPOSITIONING:
        return Purpose.RECHECK if t_s - last_t_s >= RECHECK_PERIOD_S else None
    if m.state != State.DESCENDING or m.target is not None:
        return None  # between re-check heights the re-checks themselves do the job
    if agl_m is None or agl_m < min_agl_m + WATCH_MIN_MARGIN_M:
        return None
    return Purpose.WATCH if t_s - last_t_s >= WATCH_PERIOD_S else None


def preselect_due(hz: float, state: State, t_s: float, last_t_s: float, flying: bool,
                  agl_m: float | None, min_agl_m: float) -> bool:
    """A monitoring selection is due: ``hz`` > 0, monitoring, ``flying`` (armed, not on the
    ground), a period since the last, and at least ``min_agl_m`` + 2 m up (the caller checks
    the camera and that no vision job runs)."""
    if hz <= 0 or state != State.MONITORING or not flying:
        return False
    if t_s - last_t_s < 1.0 / hz:
        return False
    return agl_m is not None and agl_m >= min_agl_m + PRESELECT_MIN_MARGIN_M


def preselect_usable(taken_t_s: float | None, t_s: float, max_age_s: float, urgent: bool,
                     position_ok: bool) -> bool:
    """At a trigger, may the monitoring selection taken at ``taken_t_s`` answer (re-evaluated
    from where the vehicle is now)? Only if younger than ``max_age_s``, not after a thrust loss
    (``urgent``: that needs a fresh, centre-first, drift-aware ranking) and with a position."""
    if taken_t_s is None or t_s - taken_t_s > max_age_s:
        return False
    return not urgent and position_ok


# ------------------------------------------------------------------ link back


def resend_after_link(m: Machine, mode: FlightMode | None) -> Reposition | LandHere | None:
    """The link is back while landing: the command to send again — the machine's target while
    commanding, or the land if one was awaited and the autopilot is not in LAND — or None."""
    if m.target is not None and m.state in COMMANDING:
        return m.target
    if m.state in (State.LANDING_IN_PLACE, State.DESCENDING) and mode != FlightMode.LAND and \
            m.awaiting == Awaiting.COMMAND:
        return LandHere("link back")
    return None


# ------------------------------------------------------------------ response watch


def closing(lat_deg: float, lon_deg: float, target_lat_deg: float, target_lon_deg: float,
            vel_ned_mps: tuple[float, float, float]) -> tuple[float, float]:
    """Distance to the target (m) and the speed toward it (m/s, negative: moving away) of a
    vehicle at ``lat_deg, lon_deg`` flying ``vel_ned_mps`` — what
    :class:`companion.controllability.ResponseCheck` judges."""
    d = horizontal_m(lat_deg, lon_deg, target_lat_deg, target_lon_deg)
    n, e, _ = pymap3d.geodetic2ned(target_lat_deg, target_lon_deg, 0, lat_deg, lon_deg, 0)
    vn, ve, _vd = vel_ned_mps
    return d, (vn * n + ve * e) / max(1e-6, math.hypot(n, e))
