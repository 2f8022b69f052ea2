"""ArduPlane-like AUTO mission navigation for :class:`sitl.fixedwing.FixedWing` (pure logic).

What the real ArduPlane 4.7 does with the items of a glide landing (BEHAVIOUR.md; ArduPlane
``commands_logic.cpp``), as far as it matters here:

- AUTO with a fresh mission starts at item 1; DO_* items run at once: DO_LAND_START (a
  marker), DO_CHANGE_SPEED (p2 = airspeed, m/s; overrides AIRSPEED_CRUISE until the mode
  changes). "Mission: N <name>" is announced per item.
- NAV_WAYPOINT: track the line from the previous waypoint (or where AUTO started); done within
  WP_RADIUS or past the finish line; the height demand runs linearly along the leg.
- NAV_LOITER_TURNS: circle (p3 radius, negative = counter-clockwise) p1 whole turns counted
  from when the circle is held, then leave when lined up with the next waypoint.
- NAV_LOITER_TO_ALT: circle the centre at |p2| (0 → WP_LOITER_RAD; negative = counter-
  clockwise) with the item's altitude as demand. The altitude counts as reached only while on
  the circle and within ``alt_tolerance_m`` (5 m) of it — passing it before joining the circle
  does not count (glide_thr_max_0.tlog: never completed). Then (always, p1 is not stored by
  ArduPlane 4.7) the loiter is left when the ground course is within 10° of the bearing to
  the next waypoint.
- NAV_LAND: track the line from the previous waypoint to the land point (and beyond it), height
  on the glide slope from the previous waypoint's height down to the point; flare at
  LAND_FLARE_ALT or LAND_FLARE_SEC before touchdown (wings level, throttle 0, sink held);
  after touchdown and the roll-out the landing is complete and it disarms after
  LAND_DISARMDELAY.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sitl.fixedwing import FixedWing, FwSetpoint

CMD_WAYPOINT, CMD_LOITER_TO_ALT, CMD_LOITER_TURNS, CMD_LAND = 16, 31, 18, 21
CMD_LOITER_UNLIM = 17
CMD_LAND_START, CMD_CHANGE_SPEED = 189, 178
LOITER_ALT_TOL_M = 5.0  # the loiter altitude counts as reached within this (BEHAVIOUR.md)
NAV_CMDS = frozenset({CMD_WAYPOINT, CMD_LOITER_TO_ALT, CMD_LOITER_TURNS, CMD_LAND,
                      CMD_LOITER_UNLIM})
NAMES = {16: "WP", 31: "LoitAltitude", 18: "LoitTurns", 17: "LoitUnlim", 21: "Land", 189: "LandStart", 178: "ChangeSpeed"}


@dataclass
class NavState:
    """Mutable state of the AUTO navigation between steps."""

    current: int = 1
    prev_ne: tuple[float, float] | None = None
    prev_d: float | None = None
    speed_override_mps: float | None = None
    loiter_reached_alt: bool = False
    loiter_angle_rad: float = 0.0
    loiter_last_bearing: float | None = None
    land_started: bool = False
    flaring: bool = False
    touchdown_ne: tuple[float, float] | None = None
    complete: bool = False
    announced: set[int] = field(default_factory=set)


class PlaneNav:
    """``step(fw, items, params, item_ned, say) -> FwSetpoint`` for AUTO."""

    def __init__(self) -> None:
        self.s = NavState()

    def reset(self, current: int = 1) -> None:
        self.s = NavState(current=max(1, current))

    def jump(self, current: int, pos_ne: tuple[float, float], d: float,
             prev: tuple[tuple[float, float], float] | None = None) -> None:
        """DO_SET_MISSION_CURRENT in AUTO: start item ``current``, its leg from ``prev``
        ((NE, down) of the nav item that was in force: ArduPlane 4.7 cross-tracks from it,
        see :meth:`sitl.arduplane.ArduPlane.set_mission_current`), else from where the
        aircraft is."""
        speed = self.s.speed_override_mps
        p_ne = prev[0] if prev is not None else pos_ne  # the height demand: from here
        self.s = NavState(current=max(1, current), prev_ne=p_ne, prev_d=d,
                          speed_override_mps=speed)

    def _next_nav_ne(self, items: list[Any], after: int,
                     item_ned: Callable[[Any], tuple[float, float, float]]) -> tuple[float, float] | None:
        for it in items[after + 1:]:
            if it.command in (CMD_WAYPOINT, CMD_LAND, CMD_LOITER_TO_ALT, CMD_LOITER_TURNS,
                              CMD_LOITER_UNLIM):
                n, e, _ = item_ned(it)
                return (n, e)
        return None

    def _advance(self, fw: FixedWing) -> None:
        s = self.s
        s.prev_ne = (fw.pos_ned_m[0], fw.pos_ned_m[1]) if s.prev_ne is None else s.prev_ne
        s.current += 1
        s.loiter_reached_alt = False
        s.loiter_angle_rad = 0.0
        s.loiter_last_bearing = None

    def step(self, fw: FixedWing, items: list[Any], prm: Callable[[str], float],
             item_ned: Callable[[Any], tuple[float, float, float]],
             say: Callable[[str], None], base: FwSetpoint) -> FwSetpoint:
        s = self.s
        pos = (fw.pos_ned_m[0], fw.pos_ned_m[1])
        if s.prev_ne is None:
            s.prev_ne, s.prev_d = pos, fw.pos_ned_m[2]
        for _guard in range(len(items) + 2):
            if s.current >= len(items):
                base.kind, base.centre_ne_m = "loiter", s.prev_ne or pos
                return base
            it = items[s.current]
            if s.current not in s.announced:
                s.announced.add(s.current)
                say(f"Mission: {s.current} {NAMES.get(it.command, str(it.command))}")
            if it.command == CMD_LAND_START:
                s.current += 1
                continue
            if it.command == CMD_CHANGE_SPEED:
                if it.params[1] > 0:
                    s.speed_override_mps = it.params[1]
                s.current += 1
                continue
            if s.speed_override_mps is not None:
                base.airspeed_mps = s.speed_override_mps
            n, e, d = item_ned(it)
            if it.command == CMD_WAYPOINT:
                a = s.prev_ne or pos
                seg = math.hypot(n - a[0], e - a[1])
                along = ((pos[0] - a[0]) * (n - a[0]) + (pos[1] - a[1]) * (e - a[1])) / max(seg, 1e-6)
                if math.hypot(n - pos[0], e - pos[1]) < prm("WP_RADIUS") or along >= seg:
                    s.prev_ne, s.prev_d = (n, e), d
                    self._advance(fw)
                    continue
                f = max(0.0, min(1.0, along / max(seg, 1e-6)))
                d0 = s.prev_d if s.prev_d is not None else fw.pos_ned_m[2]
                base.kind, base.a_ne_m, base.b_ne_m = "line", a, (n, e)
                base.alt_d_m = d0 + f * (d - d0)
                return base
            if it.command == CMD_LOITER_UNLIM:
                rp = it.params[2]
                base.kind, base.centre_ne_m, base.clockwise = "loiter", (n, e), rp >= 0
                base.radius_m = abs(rp) or prm("WP_LOITER_RAD")
                base.alt_d_m = d
                return base
            if it.command in (CMD_LOITER_TO_ALT, CMD_LOITER_TURNS):
                turns = it.command == CMD_LOITER_TURNS
                rp = it.params[2] if turns else it.params[1]
                r = abs(rp) or prm("WP_LOITER_RAD")
                cw = rp >= 0
                dist = math.hypot(pos[0] - n, pos[1] - e)
                bearing = math.atan2(pos[1] - e, pos[0] - n)
                on_circle = abs(dist - r) < max(0.25 * r, 15.0)
                if on_circle:
                    if s.loiter_last_bearing is not None:
                        s.loiter_angle_rad += abs((bearing - s.loiter_last_bearing + math.pi)
                                                  % (2 * math.pi) - math.pi)
                    s.loiter_last_bearing = bearing
                if turns:
                    if s.loiter_angle_rad >= 2 * math.pi * int(it.params[0]) and (
                            on_circle or int(it.params[0]) == 0):
                        s.loiter_reached_alt = True  # the turns are done: now the heading
                elif (not s.loiter_reached_alt and on_circle and s.loiter_angle_rad > 0.01
                        and abs(fw.pos_ned_m[2] - d) < LOITER_ALT_TOL_M):
                    s.loiter_reached_alt = True
                done = False
                if s.loiter_reached_alt:
                    nxt = self._next_nav_ne(items, s.current, item_ned)
                    if nxt is None:
                        done = True
                    else:
                        course = math.atan2(fw.vel_ned_mps[1], fw.vel_ned_mps[0])
                        to_next = math.atan2(nxt[1] - pos[1], nxt[0] - pos[0])
                        done = abs((to_next - course + math.pi) % (2 * math.pi) - math.pi) \
                            <= math.radians(10.0)
                if done:
                    say("Loiter orbits complete" if turns else "Loiter to alt complete")
                    s.prev_ne, s.prev_d = pos, fw.pos_ned_m[2]
                    self._advance(fw)
                    continue
                base.kind, base.centre_ne_m, base.radius_m, base.clockwise = "loiter", (n, e), r, cw
                base.alt_d_m = d
                return base
            if it.command == CMD_LAND:
                land_spd = prm("TECS_LAND_ARSPD")
                base.airspeed_mps = land_spd if land_spd >= 0 else 0.5 * (
                    prm("AIRSPEED_MIN") + prm("AIRSPEED_CRUISE"))
                if s.speed_override_mps is not None and land_spd < 0:
                    base.airspeed_mps = s.speed_override_mps
                a = s.prev_ne or pos
                d0 = s.prev_d if s.prev_d is not None else fw.pos_ned_m[2]
                if not s.land_started:
                    s.land_started = True
                    say(f"Landing approach start at {-fw.pos_ned_m[2]:.1f}m")
                seg = max(math.hypot(n - a[0], e - a[1]), 1.0)
                along = ((pos[0] - a[0]) * (n - a[0]) + (pos[1] - a[1]) * (e - a[1])) / seg
                f = max(0.0, min(1.0, along / seg))
                ground = fw.ground_d_m
                hagl = ground - fw.pos_ned_m[2]
                sink = max(0.0, fw.vel_ned_mps[2])
                if not s.flaring and (hagl < prm("LAND_FLARE_ALT")
                                      or sink * prm("LAND_FLARE_SEC") > hagl):
                    s.flaring = True
                    say(f"Flare {hagl:.1f}m sink={sink:.2f} speed={fw.airspeed_mps:.1f}")
                if fw.on_ground and s.touchdown_ne is None:
                    s.touchdown_ne = pos
                if fw.on_ground and fw.ground_speed_roll_mps < 0.5:
                    s.complete = True
                base.kind, base.a_ne_m, base.b_ne_m = "line", a, (n, e)
                if along > seg:  # past the point: keep the line's heading
                    base.b_ne_m = (n + (n - a[0]) / seg * 500.0, e + (e - a[1]) / seg * 500.0)
                base.alt_d_m = d0 + f * (d - d0)
                if s.flaring:
                    base.kind = "flare"
                return base
            s.current += 1  # anything else is skipped
        return base
