"""Leaving the glide loiter (pure): where the height left over at the aim point is what the
final needs, judged on every snapshot from the actual energy state, the way the real
ArduPlane flies it.

- :func:`l1_turn_direction` — which way ArduPlane's L1 turns onto the line from the loiter
  centre to the final waypoint after the app's DO_SET_MISSION_CURRENT (not always the
  shorter way: the real firmware turned 211° left where the bearing was 149° right).
- :func:`exit_excess_m` — the height left at the aim point leaving now (turn that way at the
  planned bank, glide to WP_RADIUS short of the final waypoint, straight to the aim point).
- :func:`exit_forecast` / :func:`best_exit_excess_m` — the exits open now and over the next
  lap on the circle actually flown; :func:`loiter_exit_now` — leave when none ahead is
  better (:func:`exit_score`: long once, short twice).

Frames: local NE metres, headings in degrees true; heights AGL at the strip.
"""

from __future__ import annotations

import dataclasses
import math

from companion.glide import GlideParams, GlideState, ground_speed_mps, turn, usable_height_m
from companion.glide_plan import NE, ApproachPlan, _arc_time_s, _bearing

K_L1_DAMPING = 0.75  # ArduPlane NAVL1_DAMPING default
L1_PERIOD_S = 15.0  # NAVL1_PERIOD of the ArduPlane SITL plane (plane.parm)


def l1_turn_direction(pos_ne_m: NE, course_deg: float, a_ne_m: NE, b_ne_m: NE,
                      groundspeed_mps: float, period_s: float = L1_PERIOD_S,
                      damping: float = K_L1_DAMPING) -> int:
    """Which way ArduPlane's L1 controller (``AP_L1_Control::update_waypoint``) turns to
    track the line ``a → b`` from ``pos`` flying ``course_deg``: +1 right, −1 left.

    Nu = Nu1 (cross-track capture, ≤ 45°) + Nu2 (velocity vs the line), *not* wrapped,
    then clamped to ±90°: with the line behind, the side of the line decides, not the shorter
    turn. That is what the real ArduPlane 4.7 did leaving the glide loiter: on
    DO_SET_MISSION_CURRENT it starts the next waypoint cross-tracking from the loiter centre
    (it clears ``next_wp_crosstrack`` only after the jump), and turned 211° left where the
    bearing was 149° right (CI run, 2 of the app's exits; tests/test_firmware_glide_app.py)."""
    c = math.radians(course_deg)
    vx, vy = groundspeed_mps * math.cos(c), groundspeed_mps * math.sin(c)
    l1 = max(0.1, damping * period_s * groundspeed_mps / math.pi)
    abx, aby = b_ne_m[0] - a_ne_m[0], b_ne_m[1] - a_ne_m[1]
    ab = math.hypot(abx, aby)
    ax, ay = pos_ne_m[0] - a_ne_m[0], pos_ne_m[1] - a_ne_m[1]
    if ab < 1e-6:
        bx, by = b_ne_m[0] - pos_ne_m[0], b_ne_m[1] - pos_ne_m[1]
        nu = math.atan2(vx * by - vy * bx, vx * bx + vy * by)
        return 1 if nu >= 0 else -1
    ux, uy = abx / ab, aby / ab
    d_a = math.hypot(ax, ay)
    along = ax * ux + ay * uy
    if d_a > l1 and along / max(d_a, 1.0) < -0.7071:  # behind A: fly to A
        tx, ty = -ax / d_a, -ay / d_a
        nu = math.atan2(vx * ty - vy * tx, vx * tx + vy * ty)
    elif along > ab + groundspeed_mps * 3.0:  # past B: head to B
        bx, by = b_ne_m[0] - pos_ne_m[0], b_ne_m[1] - pos_ne_m[1]
        nu = math.atan2(vx * by - vy * bx, vx * bx + vy * by)
    else:
        nu2 = math.atan2(vx * uy - vy * ux, vx * ux + vy * uy)
        xtrack = ax * uy - ay * ux
        nu1 = math.asin(max(-0.7071, min(0.7071, xtrack / l1)))
        nu = nu1 + nu2
    return 1 if max(-math.pi / 2, min(math.pi / 2, nu)) >= 0 else -1


def exit_excess_m(gs: GlideState, course_deg: float, pl: ApproachPlan, gp: GlideParams,
                  wp_radius_m: float = 0.0, l1_from_centre: bool = True) -> float:
    """Height left over at the aim point if the aircraft left the loiter now: turn toward the
    final waypoint — the way ArduPlane's L1 turns onto the line from the loiter centre to it
    (:func:`l1_turn_direction`; ``l1_from_centre`` False: the shorter way) —, glide until
    ``wp_radius_m`` short of it (where the autopilot takes it as reached: ArduPlane
    WP_RADIUS), then straight to the aim point (m; < 0: short)."""
    f, a = pl.final_wp_ne_m, pl.aim_ne_m
    brg = math.degrees(math.atan2(f[1] - gs.pos_ne_m[1], f[0] - gs.pos_ne_m[0]))
    way = _exit_way(gs, course_deg, pl) if l1_from_centre else 0
    tr = turn(course_deg, brg, gp, gs.wind_ne_mps, direction=way)
    vg = ground_speed_mps(brg, gs.wind_ne_mps, gp.best_glide_mps)
    if vg <= 0.3 or pl.final_glide_ratio <= 0:
        return -math.inf
    p0 = (gs.pos_ne_m[0] + tr.offset_ne_m[0], gs.pos_ne_m[1] + tr.offset_ne_m[1])  # turn done
    d = math.dist(p0, f)
    k = max(0.0, d - wp_radius_m) / d if d > 1e-6 else 0.0
    sw = (p0[0] + k * (f[0] - p0[0]), p0[1] + k * (f[1] - p0[1]))
    h = usable_height_m(gs, gp) + gp.reserve_m
    need = (tr.height_m + math.dist(p0, sw) / vg * gp.sink_mps
            + math.dist(sw, a) / pl.final_glide_ratio)
    return h - need


def joining_excess_m(gs: GlideState, pl: ApproachPlan, gp: GlideParams) -> float:
    """Height left at the aim point flying ``pl`` from here while still on the way to its
    loiter: the plan's excess, plus what the height at its entry point (turn there, glide
    straight) differs from the plan's (m; −inf: no progress toward the entry)."""
    e = pl.entry_ne_m
    dn, de = e[0] - gs.pos_ne_m[0], e[1] - gs.pos_ne_m[1]
    h = usable_height_m(gs, gp) + gp.reserve_m
    if math.hypot(dn, de) < 1.0:
        return pl.excess_m + h - pl.entry_height_m
    course = math.degrees(math.atan2(de, dn))
    tr = turn(gs.heading_deg, course, gp, gs.wind_ne_mps)
    vg = ground_speed_mps(course, gs.wind_ne_mps, gp.best_glide_mps)
    if vg <= 0.3:
        return -math.inf
    dist = math.hypot(dn - tr.offset_ne_m[0], de - tr.offset_ne_m[1])
    h_e = h - tr.height_m - dist / vg * gp.sink_mps
    return pl.excess_m + h_e - pl.entry_height_m


FLIP_GUARD_DEG = 15.0  # an exit is no exit where the L1 way differs this much of course away


def _exit_way(gs: GlideState, course_deg: float, pl: ApproachPlan) -> int:
    """The way the autopilot turns toward the final waypoint (+1 right, −1 left, 0 the
    shorter): within 90° of the bearing it converges the shorter way; beyond, the L1 law on
    the line from the loiter centre decides (:func:`l1_turn_direction`)."""
    if pl.direct:
        return 0
    f = pl.final_wp_ne_m
    brg = math.degrees(math.atan2(f[1] - gs.pos_ne_m[1], f[0] - gs.pos_ne_m[0]))
    if abs((brg - course_deg + 180.0) % 360.0 - 180.0) <= 90.0:
        return 0
    return l1_turn_direction(gs.pos_ne_m, course_deg, pl.loiter_centre_ne_m, f,
                             max(gs.airspeed_mps, 1.0))


def _exit_turn_deg(gs: GlideState, course_deg: float, pl: ApproachPlan) -> float:
    """The turn (deg, ≥ 0) the autopilot flies toward the final waypoint leaving now; inf
    next to where the L1 way flips (the way at ``FLIP_GUARD_DEG`` more or less course
    differs: which way the firmware goes, and the height it costs, is a coin toss there)."""
    f = pl.final_wp_ne_m
    brg = math.degrees(math.atan2(f[1] - gs.pos_ne_m[1], f[0] - gs.pos_ne_m[0]))
    way = _exit_way(gs, course_deg, pl)
    if way == 0:
        return abs((brg - course_deg + 180.0) % 360.0 - 180.0)
    if any(_exit_way(gs, course_deg + d, pl) not in (0, way)
           for d in (-FLIP_GUARD_DEG, FLIP_GUARD_DEG)):
        return math.inf
    return (brg - course_deg) % 360.0 if way > 0 else (course_deg - brg) % 360.0


def exit_score(excess_m: float, margin_m: float) -> float:
    """Cost of leaving with ``excess_m`` when ``margin_m`` is the aim: long counts once,
    short (below the aim) twice."""
    return excess_m - margin_m if excess_m >= margin_m else 2.0 * (margin_m - excess_m)


def exit_forecast(gs: GlideState, course_deg: float, pl: ApproachPlan, gp: GlideParams,
                  max_turn_deg: float = 150.0, wp_radius_m: float = 0.0,
                  step_deg: float = 5.0) -> list[tuple[int, float]]:
    """The loiter exits open now (k = 0) and over the next lap: ``[(k, excess_m)]`` for the
    aircraft flown ahead ``k × step_deg`` on the plan's circle (about its centre at the
    aircraft's distance, within [r, 2r]; height lost at that circle's sink, in the wind),
    excess = :func:`exit_excess_m` there; points whose turn toward the final waypoint (the
    firmware's way) exceeds ``max_turn_deg`` are no exit and left out."""
    out: list[tuple[int, float]] = []
    if pl.direct:
        return out
    if _exit_turn_deg(gs, course_deg, pl) <= max_turn_deg:
        out.append((0, exit_excess_m(gs, course_deg, pl, gp, wp_radius_m)))
    c, r, cw = pl.loiter_centre_ne_m, max(pl.loiter_radius_m, 1.0), pl.clockwise
    # on the circle the aircraft actually flies (the real ArduPlane held ~55 m for 40 m)
    r = min(2.0 * r, max(r, math.dist(gs.pos_ne_m, c)))
    va = gp.best_glide_mps
    s_r = gp.turn_sink_at_radius_mps(r)
    a0 = _bearing(c, gs.pos_ne_m)
    sgn = 1.0 if cw else -1.0
    n = max(1, int(round(360.0 / step_deg)))
    step = math.radians(step_deg)
    t = 0.0
    for k in range(1, n + 1):
        ang = a0 + sgn * step * k
        t += _arc_time_s(c, r, ang - sgn * step, step, cw, gs.wind_ne_mps, va, n=1)
        pos = (c[0] + r * math.cos(ang), c[1] + r * math.sin(ang))
        crs = (math.degrees(ang) + (90.0 if cw else -90.0)) % 360.0
        g2 = dataclasses.replace(gs, pos_ne_m=pos, heading_deg=crs, airspeed_mps=va,
                                 height_agl_m=gs.height_agl_m - s_r * t, t_s=gs.t_s + t)
        if g2.height_agl_m <= 0.0:
            break
        if _exit_turn_deg(g2, crs, pl) <= max_turn_deg:
            out.append((k, exit_excess_m(g2, crs, pl, gp, wp_radius_m)))
    return out


def best_exit_excess_m(gs: GlideState, course_deg: float, pl: ApproachPlan,
                       gp: GlideParams, max_turn_deg: float = 150.0,
                       wp_radius_m: float = 0.0) -> float:
    """The most height the plan in force can still bring to the aim point from the loiter
    (the best exit now or over the next lap, :func:`exit_forecast`; −inf: none open)."""
    fc = exit_forecast(gs, course_deg, pl, gp, max_turn_deg, wp_radius_m)
    return max((e for _k, e in fc), default=-math.inf)


def expected_exit_excess_m(gs: GlideState, course_deg: float, pl: ApproachPlan,
                           gp: GlideParams, margin_m: float = 1.0,
                           max_turn_deg: float = 150.0, wp_radius_m: float = 0.0) -> float:
    """The height the plan in force will bring to the aim point: the excess at the exit
    :func:`loiter_exit_now` will take (the best-scoring one now or over the next lap;
    −inf: none open). Far from ``margin_m`` either way, the plan no longer fits the energy:
    a fresh plan to the same strip is due."""
    fc = exit_forecast(gs, course_deg, pl, gp, max_turn_deg, wp_radius_m)
    if not fc:
        return -math.inf
    return min(fc, key=lambda ke: exit_score(ke[1], margin_m))[1]


def loiter_exit_now(gs: GlideState, course_deg: float, pl: ApproachPlan, gp: GlideParams,
                    margin_m: float = 1.0, max_turn_deg: float = 150.0,
                    wp_radius_m: float = 0.0, step_deg: float = 5.0,
                    hysteresis_m: float = 0.5) -> bool:
    """Leave the loiter now? The app's energy-managed exit, judged from the actual state on
    every snapshot (the firmware's own loiter exits are not relied on).

    Leave when an exit is open now (:func:`exit_forecast`) and no exit over the next lap
    scores better (:func:`exit_score` of the height left at the aim point against
    ``margin_m``: long once, short twice; by more than ``hysteresis_m``). So the exit comes
    where the excess runs down to ``margin_m``; where that would happen with no exit open
    (or a lap's height beyond it), at the best open point before — a little long rather
    than a lap short (the CI run that circled on at +13 m and left at −23 m); and short
    now with a better-placed exit ahead (a smaller turn), it waits for that one."""
    fc = exit_forecast(gs, course_deg, pl, gp, max_turn_deg, wp_radius_m, step_deg)
    if not fc or fc[0][0] != 0:
        return False
    if not on_circle(gs, course_deg, pl):  # still joining it: the forecast does not apply
        return fc[0][1] <= margin_m
    now = exit_score(fc[0][1], margin_m)
    return all(exit_score(e, margin_m) >= now - hysteresis_m for _k, e in fc[1:])


def on_circle(gs: GlideState, course_deg: float, pl: ApproachPlan,
              tol_deg: float = 25.0) -> bool:
    """Established on the loiter (within a quarter radius, ≥ 15 m, of the circle; course
    within ``tol_deg`` of its tangent): where :func:`exit_forecast`'s future is the one that
    will be flown. Joining it (from the entry, or across it), an exit that looks good now
    can be one the forecast has no counterpart for (a sitl run left at +27 m there)."""
    c, r = pl.loiter_centre_ne_m, pl.loiter_radius_m
    d = math.dist(gs.pos_ne_m, c)
    if abs(d - r) > max(15.0, 0.25 * r) and not r <= d <= 2.0 * r:
        return False
    ang = _bearing(c, gs.pos_ne_m)
    tangent = math.degrees(ang) + (90.0 if pl.clockwise else -90.0)
    return abs((course_deg - tangent + 180.0) % 360.0 - 180.0) <= tol_deg
