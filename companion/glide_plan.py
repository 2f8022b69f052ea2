"""Strip sites and the energy-managed glide approach (pure: energy in, path out).

**Strips.** A fixed-wing lands on a strip (``StripParams.width_m`` × ``length_m`` plus
``runout_m``); a candidate (:class:`StripSite`, from the vision stage) has a centre, an axis
and the length/width available along it. It can be landed either way along the axis: the way
with the larger headwind is taken, and it is refused above ``max_crosswind_mps`` or when too
short. :func:`rank_strips` orders the feasible ones by risk first (surface class and people,
``risk`` 0 best, binned), then reach margin, headwind, then length beyond the minimum.

**Approach** (:func:`plan_approach`, the pilots' high key / low key). Touchdown aim point ``A``
= the strip's near end + ``aim_margin_m``; a final leg of length ``L`` down the landing
heading ending at ``A``, starting at ``T`` where a loiter circle of radius ``r`` beside the
final line is tangent to it (circling so that at ``T`` the heading is the landing heading).
The aircraft glides from where it is to the circle (turn + straight to the tangent entry ``E``),
follows the arc to ``T``, spends ``N`` whole laps burning excess height, and leaves at ``T``
with exactly the height the final needs: ``L / G_f`` (``G_f`` the ground glide ratio on the
final, into the wind). ``L`` ∈ [``final_min_m``, ``final_max_m``] and ``N`` are chosen so the
height at ``T`` matches (the residual is ``excess_m``, kept ≥ 0 when possible: long beats
short). Lap and arc times are integrated over the ground circle in the wind (the autopilot
holds a ground circle). When even ``N = 0`` at the shortest final leaves no height the site is
out of reach (``margin_m`` < 0). :func:`choose` re-plans from the current energy state: the
best-ranked strip with a feasible plan, else the least-risk point straight ahead
(:func:`straight_ahead`).

Frames: local NE metres, headings in degrees true; heights AGL at the strip (flat strip).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

from companion.glide import GlideParams, GlideState, ground_speed_mps, turn, usable_height_m
from flight.geodesy import LocalFrame
from flight.mission import GlideApproach
from flight.validation import check_range

NE = tuple[float, float]


@dataclass(frozen=True, slots=True)
class StripParams:
    """Strip geometry and approach-planning parameters.

    width_m / length_m: landing footprint, m [2, 100] / [10, 2000].
    runout_m: extra length past the footprint for the roll-out, m [0, 1000].
    max_crosswind_mps: strips with more crosswind are refused, m/s [0, 30].
    aim_margin_m: glide-path aim point past the near end, m [-200, 500] (< 0: short of it —
      the float carries the touchdown onto the strip).
    float_headwind_s: the aim point moves this × the headwind (m/s) further down the strip
      (the float is shorter into the wind), s [0, 30]; the shift is capped at 60 m.
    final_min_m / final_max_m: final-leg length range, m [30, 3000].
    loiter_radius_m: smallest loiter circle radius (ArduPlane WP_LOITER_RAD), m [20, 1000];
      radii up to ``loiter_radius_max_m`` in ``n_radii`` steps are tried too (a lap's height
      changes with the radius: with the final length it fills the gaps between whole laps).
    max_laps: most loiter laps planned, [0, 50].
    exit_lead_deg: the loiter's target altitude is the height planned this far (arc) before
      ``T``, so the autopilot has reached it and leaves when lined up at ``T``, deg [0, 270].
    alt_tolerance_m: the autopilot counts the loiter altitude reached within this, m [0, 50].
    capture_deg: least arc from the entry to ``T`` (the autopilot must hold the circle before
      its laps and the heading check count), deg [0, 360].
    risk_bin: risk values within one bin rank equal, [0.01, 1].
    margin_bin_m: reach margins within one bin rank equal, m [1, 500].
    step_m: final-length search step, m [1, 100].
    final_wp_frac: the waypoint on the final sits this fraction of the final past ``T``
      (the landing line runs from it to the aim point), [0, 0.9].
    direct_max_turn_deg: a straight-in (no loiter) is planned only with turns up to this,
      deg [0, 180].
    """

    width_m: float = 15.0
    length_m: float = 40.0
    runout_m: float = 20.0
    max_crosswind_mps: float = 6.0
    aim_margin_m: float = 20.0
    float_headwind_s: float = 0.0
    final_min_m: float = 80.0
    final_max_m: float = 1200.0
    loiter_radius_m: float = 60.0
    loiter_radius_max_m: float = 160.0
    n_radii: int = 4
    max_laps: int = 10
    exit_lead_deg: float = 90.0
    alt_tolerance_m: float = 5.0
    capture_deg: float = 45.0
    risk_bin: float = 0.1
    margin_bin_m: float = 20.0
    step_m: float = 5.0
    direct_max_turn_deg: float = 60.0
    final_wp_frac: float = 0.3

    def __post_init__(self) -> None:
        n = "StripParams."
        check_range(n + "width_m", self.width_m, 2.0, 100.0)
        check_range(n + "length_m", self.length_m, 10.0, 2000.0)
        check_range(n + "runout_m", self.runout_m, 0.0, 1000.0)
        check_range(n + "max_crosswind_mps", self.max_crosswind_mps, 0.0, 30.0)
        check_range(n + "aim_margin_m", self.aim_margin_m, -200.0, 500.0)
        check_range(n + "float_headwind_s", self.float_headwind_s, 0.0, 30.0)
        check_range(n + "final_min_m", self.final_min_m, 30.0, 3000.0)
        check_range(n + "final_max_m", self.final_max_m, self.final_min_m, 3000.0)
        check_range(n + "loiter_radius_m", self.loiter_radius_m, 20.0, 1000.0)
        check_range(n + "loiter_radius_max_m", self.loiter_radius_max_m, self.loiter_radius_m,
                    2000.0)
        check_range(n + "n_radii", self.n_radii, 1, 10)
        check_range(n + "max_laps", self.max_laps, 0, 50)
        check_range(n + "exit_lead_deg", self.exit_lead_deg, 0.0, 270.0)
        check_range(n + "alt_tolerance_m", self.alt_tolerance_m, 0.0, 50.0)
        check_range(n + "capture_deg", self.capture_deg, 0.0, 360.0)
        check_range(n + "risk_bin", self.risk_bin, 0.01, 1.0)
        check_range(n + "margin_bin_m", self.margin_bin_m, 1.0, 500.0)
        check_range(n + "step_m", self.step_m, 1.0, 100.0)
        check_range(n + "direct_max_turn_deg", self.direct_max_turn_deg, 0.0, 180.0)
        check_range(n + "final_wp_frac", self.final_wp_frac, 0.0, 0.9)

    @property
    def min_length_m(self) -> float:
        return self.length_m + self.runout_m

    @property
    def radii_m(self) -> tuple[float, ...]:
        if self.n_radii == 1:
            return (self.loiter_radius_m,)
        step = (self.loiter_radius_max_m - self.loiter_radius_m) / (self.n_radii - 1)
        return tuple(self.loiter_radius_m + i * step for i in range(self.n_radii))


@dataclass(frozen=True, slots=True)
class StripSite:
    """A candidate strip: centre (NE m), axis heading (deg, either way), usable length and
    width along it (m), risk (0 = safest surface and no people … 1), an id for the caller,
    the free ground around it (m; counts as length beyond the minimum in the ranking)."""

    site_id: str
    centre_ne_m: NE
    axis_deg: float
    length_m: float
    width_m: float
    risk: float = 0.0
    free_margin_m: float = 0.0  # obstacle-free ground around it (vision), m: more run-out


@dataclass(frozen=True, slots=True)
class Landing:
    """A strip with its landing direction chosen: heading, aim point, wind components."""

    site: StripSite
    heading_deg: float
    near_end_ne_m: NE
    aim_ne_m: NE
    headwind_mps: float
    crosswind_mps: float


def _unit(deg: float) -> NE:
    r = math.radians(deg)
    return (math.cos(r), math.sin(r))


def _add(a: NE, b: NE, k: float = 1.0) -> NE:
    return (a[0] + k * b[0], a[1] + k * b[1])


def landing_for(site: StripSite, wind_ne_mps: NE, sp: StripParams) -> Landing | str:
    """The landing direction into the wind, or why the strip is refused (a string)."""
    if site.length_m < sp.min_length_m:
        return f"{site.site_id}: {site.length_m:.0f} m long < {sp.min_length_m:.0f} m needed"
    if site.width_m < sp.width_m:
        return f"{site.site_id}: {site.width_m:.0f} m wide < {sp.width_m:.0f} m needed"
    best: Landing | None = None
    for hdg in (site.axis_deg % 360.0, (site.axis_deg + 180.0) % 360.0):
        u = _unit(hdg)
        head = -(wind_ne_mps[0] * u[0] + wind_ne_mps[1] * u[1])
        cross = abs(wind_ne_mps[0] * u[1] - wind_ne_mps[1] * u[0])
        near = _add(site.centre_ne_m, u, -site.length_m / 2.0)
        aim = sp.aim_margin_m + min(60.0, sp.float_headwind_s * max(0.0, head))
        cand = Landing(site, hdg, near, _add(near, u, aim), head, cross)
        if best is None or head > best.headwind_mps + 1e-9:
            best = cand
    assert best is not None
    if best.crosswind_mps > sp.max_crosswind_mps:
        return (f"{site.site_id}: crosswind {best.crosswind_mps:.1f} m/s > "
                f"{sp.max_crosswind_mps:.1f} m/s")
    return best


@dataclass(frozen=True, slots=True)
class ApproachPlan:
    """An energy-matched approach, stamped ``t_s`` (heights AGL at the strip, m).

    loiter_centre_ne_m / loiter_radius_m / clockwise: the burn-off circle; laps: whole laps
    planned on it; loiter_alt_m: target altitude given to the loiter (reached ``exit_lead_deg``
    before ``T``); tangent_ne_m = ``T`` (leave the circle, heading = landing heading) at
    exit_height_m; final_wp_ne_m / final_wp_height_m: the waypoint on the final after ``T``;
    aim_ne_m: touchdown aim; final_m: ``|T A|``; excess_m: height left over at ``A`` (≥ 0:
    long); margin_m: height spare of the shortest approach (no laps, shortest final): < 0 =
    not reachable; path_ne_m: the planned ground path (for overlays and the report).
    """

    t_s: float
    landing: Landing
    loiter_centre_ne_m: NE
    loiter_radius_m: float
    clockwise: bool
    laps: int
    loiter_alt_m: float
    entry_ne_m: NE
    entry_height_m: float
    tangent_ne_m: NE
    exit_height_m: float
    final_wp_ne_m: NE
    final_wp_height_m: float
    aim_ne_m: NE
    final_m: float
    excess_m: float
    margin_m: float
    path_ne_m: tuple[NE, ...]
    direct: bool = False  # no loiter: straight to the final's start (laps = 0)
    lap_height_m: float = 0.0  # height one lap of the loiter costs
    final_glide_ratio: float = 0.0  # ground distance per height on the final

    @property
    def feasible(self) -> bool:
        return self.margin_m >= 0.0


def _tangent_entry(p0: NE, c: NE, r: float, cw: bool) -> NE | None:
    """Point on circle (c, r) where a straight line from ``p0`` joins it tangentially in the
    circling sense (None when ``p0`` is inside the circle)."""
    dx, dy = p0[0] - c[0], p0[1] - c[1]
    d = math.hypot(dx, dy)
    if d <= r:
        return None
    base = math.atan2(dy, dx)
    off = math.acos(r / d)
    # clockwise in NE (north = x, east = y) is increasing bearing, velocity at angle a is
    # course a + 90°: the line from p0 meets the circle along it at base + off
    ang = base + off if cw else base - off
    return (c[0] + r * math.cos(ang), c[1] + r * math.sin(ang))


def _bearing(c: NE, p: NE) -> float:
    """Angle of ``p`` about ``c`` (rad, atan2(east, north)); clockwise travel increases it."""
    return math.atan2(p[1] - c[1], p[0] - c[0])


def _arc_time_s(c: NE, r: float, a0: float, sweep: float, cw: bool, wind: NE, va: float,
                n: int = 36) -> float:
    """Time to fly ``sweep`` rad of the ground circle from angle ``a0`` in the wind."""
    if sweep <= 0:
        return 0.0
    k = max(1, int(math.ceil(n * sweep / (2 * math.pi))))
    seg = r * sweep / k
    t = 0.0
    sgn = 1.0 if cw else -1.0
    for i in range(k):
        a = a0 + sgn * sweep * (i + 0.5) / k
        course = math.degrees(a) + (90.0 if cw else -90.0)
        vg = ground_speed_mps(course, wind, va)
        t += seg / max(vg, 0.3)
    return t


def _plan_geometry(gs: GlideState, ld: Landing, L: float, cw: bool, gp: GlideParams,
                   r: float) -> tuple[NE, NE, NE, float, float, float] | None:
    """(centre, T, E, height at E, arc sweep E→T rad, arc start angle) for final length L and
    loiter radius r."""
    u = _unit(ld.heading_deg)
    right: NE = (-u[1], u[0])
    t_pt = _add(ld.aim_ne_m, u, -L)
    c = _add(t_pt, right, r if cw else -r)
    e = _tangent_entry(gs.pos_ne_m, c, r, cw)
    if e is None:
        return None
    w = gs.wind_ne_mps
    dn, de = e[0] - gs.pos_ne_m[0], e[1] - gs.pos_ne_m[1]
    course = math.degrees(math.atan2(de, dn))
    tr = turn(gs.heading_deg, course, gp, w)
    dist = math.hypot(e[0] - gs.pos_ne_m[0] - tr.offset_ne_m[0],
                      e[1] - gs.pos_ne_m[1] - tr.offset_ne_m[1])
    vg = ground_speed_mps(course, w, gp.best_glide_mps)
    if vg <= 0.3:
        return None
    h_e = usable_height_m(gs, gp) + gp.reserve_m - tr.height_m - dist / vg * gp.sink_mps
    a_e, a_t = _bearing(c, e), _bearing(c, t_pt)
    sweep = ((a_t - a_e) if cw else (a_e - a_t)) % (2 * math.pi)
    return c, t_pt, e, h_e, sweep, a_e


def plan_direct(gs: GlideState, ld: Landing, gp: GlideParams,
                sp: StripParams) -> ApproachPlan | None:
    """Straight-in without a loiter (low and close): turn toward ``T`` on the extended centre
    line, glide there, turn onto the final, final of length L; L chosen so the height matches
    (excess ≥ 0 preferred). None without progress into the wind."""
    w = gs.wind_ne_mps
    vg_f = ground_speed_mps(ld.heading_deg, w, gp.best_glide_mps)
    if vg_f <= 0.3:
        return None
    g_f = vg_f / gp.sink_mps
    u = _unit(ld.heading_deg)
    h0 = usable_height_m(gs, gp) + gp.reserve_m
    best: tuple[float, float, NE, float, float] | None = None
    margin = -math.inf
    n_steps = int((sp.final_max_m - sp.final_min_m) // sp.step_m) + 1
    for i in range(n_steps):
        L = sp.final_min_m + i * sp.step_m
        t_pt = _add(ld.aim_ne_m, u, -L)
        dn, de = t_pt[0] - gs.pos_ne_m[0], t_pt[1] - gs.pos_ne_m[1]
        if math.hypot(dn, de) < 2 * gp.turn_radius_m:
            continue  # too close to turn onto the final there
        course = math.degrees(math.atan2(de, dn))
        t1 = turn(gs.heading_deg, course, gp, w)
        dist = math.hypot(dn - t1.offset_ne_m[0], de - t1.offset_ne_m[1])
        vg = ground_speed_mps(course, w, gp.best_glide_mps)
        if vg <= 0.3:
            continue
        t2 = turn(course, ld.heading_deg, gp, w)
        if abs(t1.angle_deg) > sp.direct_max_turn_deg or abs(t2.angle_deg) > sp.direct_max_turn_deg:
            continue  # big turns fly differently from the model (and the waypoint radius)
        h_t = h0 - t1.height_m - dist / vg * gp.sink_mps - t2.height_m
        excess = h_t - L / g_f
        if i == 0:
            margin = excess
        score = excess if excess >= 0 else -2.0 * excess
        if best is None or score < best[0]:
            best = (score, L, t_pt, h_t, excess)
    if best is None:
        return None
    _s, L, t_pt, h_t, excess = best
    f_wp = _add(t_pt, u, sp.final_wp_frac * L)
    return ApproachPlan(
        t_s=gs.t_s, landing=ld, loiter_centre_ne_m=t_pt, loiter_radius_m=0.0, clockwise=True,
        laps=0, loiter_alt_m=h_t, entry_ne_m=t_pt, entry_height_m=h_t, tangent_ne_m=t_pt,
        exit_height_m=h_t, final_wp_ne_m=f_wp, final_wp_height_m=max(0.0, h_t - sp.final_wp_frac * L / g_f),
        aim_ne_m=ld.aim_ne_m, final_m=L, excess_m=excess, margin_m=margin,
        path_ne_m=(gs.pos_ne_m, t_pt, ld.aim_ne_m), direct=True, final_glide_ratio=g_f)


def plan_approach(gs: GlideState, ld: Landing, gp: GlideParams,
                  sp: StripParams) -> ApproachPlan | None:
    """The better of the loiter plan (:func:`plan_loiter`) and the straight-in
    (:func:`plan_direct`): the feasible one with the smaller excess; margin = the larger."""
    a, b = plan_loiter(gs, ld, gp, sp), plan_direct(gs, ld, gp, sp)
    if a is None or b is None:
        return a or b
    margin = max(a.margin_m, b.margin_m)

    def score(p: ApproachPlan) -> float:
        return p.excess_m if p.excess_m >= 0 else -2.0 * p.excess_m

    pick = min((a, b), key=score)
    return dataclasses.replace(pick, margin_m=margin)


def plan_loiter(gs: GlideState, ld: Landing, gp: GlideParams,
                sp: StripParams) -> ApproachPlan | None:
    """The energy-matched loiter approach to ``ld`` from ``gs`` (see module docstring); None
    when no geometry exists (the aircraft is inside every circle)."""
    w = gs.wind_ne_mps
    va = gp.best_glide_mps
    vg_f = ground_speed_mps(ld.heading_deg, w, va)
    if vg_f <= 0.3:
        return None
    g_f = vg_f / gp.sink_mps  # ground glide ratio on the final
    best: tuple[float, float, bool, int, float, tuple[NE, NE, NE, float, float, float],
                float] | None = None
    margin = -math.inf
    n_steps = int((sp.final_max_m - sp.final_min_m) // sp.step_m) + 1
    for r in sp.radii_m:
        s_r = gp.turn_sink_at_radius_mps(r)
        for cw in (True, False):
            h_lap = -1.0
            for i in range(n_steps):
                L = sp.final_min_m + i * sp.step_m
                geo = _plan_geometry(gs, ld, L, cw, gp, r)
                if geo is None:
                    continue
                c, _t, _e, h_e, sweep, a_e = geo
                h_arc = s_r * _arc_time_s(c, r, a_e, sweep, cw, w, va)
                if h_lap < 0:
                    h_lap = s_r * _arc_time_s(c, r, 0.0, 2 * math.pi, cw, w, va)
                need = L / g_f
                if i == 0 and r == sp.radii_m[0]:
                    margin = max(margin, h_e - h_arc - need)
                for n in range(sp.max_laps + 1):
                    excess = h_e - h_arc - n * h_lap - need
                    if n > 0 and excess < -h_lap:
                        break
                    if 360.0 * n + math.degrees(sweep) < sp.capture_deg:
                        continue  # T comes before the autopilot holds the circle
                    # prefer a small non-negative excess; a shortfall counts double
                    score = excess if excess >= 0 else -2.0 * excess
                    if best is None or score < best[0]:
                        best = (score, L, cw, n, r, geo, excess)
    if best is None:
        return None
    _score, L, cw, n, r, geo, excess = best
    s_r = gp.turn_sink_at_radius_mps(r)
    c, t_pt, e, h_e, sweep, a_e = geo
    h_arc = s_r * _arc_time_s(c, r, a_e, sweep, cw, w, va)
    h_lap = s_r * _arc_time_s(c, r, 0.0, 2 * math.pi, cw, w, va)
    h_t = h_e - h_arc - n * h_lap
    lead = math.radians(sp.exit_lead_deg)
    a_t = _bearing(c, t_pt)
    a_lead = a_t - lead if cw else a_t + lead
    h_lead = s_r * _arc_time_s(c, r, a_lead, lead, cw, w, va)
    u = _unit(ld.heading_deg)
    f_wp = _add(t_pt, u, sp.final_wp_frac * L)
    path = [gs.pos_ne_m, e]
    k = max(2, int(12 * sweep / math.pi))
    sgn = 1.0 if cw else -1.0
    path += [(c[0] + r * math.cos(a_e + sgn * sweep * j / k),
              c[1] + r * math.sin(a_e + sgn * sweep * j / k)) for j in range(1, k + 1)]
    path += [ld.aim_ne_m]
    return ApproachPlan(
        t_s=gs.t_s, landing=ld, loiter_centre_ne_m=c, loiter_radius_m=r, clockwise=cw,
        laps=n, loiter_alt_m=max(0.0, h_t + h_lead - sp.alt_tolerance_m), entry_ne_m=e,
        entry_height_m=h_e, tangent_ne_m=t_pt, exit_height_m=h_t, final_wp_ne_m=f_wp,
        final_wp_height_m=max(0.0, h_t - sp.final_wp_frac * L / g_f), aim_ne_m=ld.aim_ne_m, final_m=L,
        excess_m=excess, margin_m=margin, path_ne_m=tuple(path), lap_height_m=h_lap,
        final_glide_ratio=g_f)


@dataclass(frozen=True, slots=True)
class Choice:
    """What to do now, stamped ``t_s``: the plan to fly (None = straight ahead), the ranked
    feasible plans, the refused strips with why, and the straight-ahead touchdown point."""

    t_s: float
    plan: ApproachPlan | None
    ranked: tuple[ApproachPlan, ...]
    refused: tuple[str, ...]
    straight_ahead_ne_m: NE


def straight_ahead(gs: GlideState, gp: GlideParams) -> NE:
    """Where a straight glide on the present heading reaches the ground (reserve spent)."""
    h = max(0.0, usable_height_m(gs, gp) + gp.reserve_m)
    w = gs.wind_ne_mps
    u = _unit(gs.heading_deg)
    t = h / gp.sink_mps
    return (gs.pos_ne_m[0] + (gp.best_glide_mps * u[0] + w[0]) * t,
            gs.pos_ne_m[1] + (gp.best_glide_mps * u[1] + w[1]) * t)


def rank_key(pl: ApproachPlan, sp: StripParams) -> tuple[float, float, float, float]:
    """The fixed-wing order (issue 17): surface class and risk to people first (risk bin),
    then reach margin (margin bin, more first), wind alignment (headwind, more first), then
    length beyond the minimum (the free ground beyond both ends counts)."""
    site = pl.landing.site
    extra = site.length_m - sp.min_length_m + 2.0 * max(0.0, site.free_margin_m)
    return (math.floor(site.risk / sp.risk_bin), -math.floor(pl.margin_m / sp.margin_bin_m),
            -round(pl.landing.headwind_mps), -extra)


def rank_strips(gs: GlideState, sites: Sequence[StripSite], gp: GlideParams,
                sp: StripParams, min_margin_m: float = 0.0,
                keep_site: str = "") -> tuple[list[ApproachPlan], list[str]]:
    """(feasible plans best first, refusals with reasons). A strip other than ``keep_site``
    (the one in force) needs a reach margin of ``min_margin_m``."""
    plans: list[ApproachPlan] = []
    refused: list[str] = []
    for s in sites:
        ld = landing_for(s, gs.wind_ne_mps, sp)
        if isinstance(ld, str):
            refused.append(ld)
            continue
        pl = plan_approach(gs, ld, gp, sp)
        need = 0.0 if s.site_id == keep_site else min_margin_m
        if pl is None:
            refused.append(f"{s.site_id}: no approach geometry from here")
        elif not pl.feasible:
            refused.append(f"{s.site_id}: out of reach (margin {pl.margin_m:.0f} m)")
        elif pl.margin_m < need:
            refused.append(f"{s.site_id}: margin {pl.margin_m:.0f} m < {need:.0f} m for a "
                           "new strip")
        else:
            plans.append(pl)
    plans.sort(key=lambda pl: rank_key(pl, sp))
    return plans, refused


def choose(gs: GlideState, sites: Sequence[StripSite], gp: GlideParams,
           sp: StripParams, min_margin_m: float = 0.0, keep_site: str = "") -> Choice:
    """Re-plan from the present energy state: the best feasible strip (one other than
    ``keep_site`` with ``min_margin_m`` in reach), else straight ahead."""
    plans, refused = rank_strips(gs, sites, gp, sp, min_margin_m, keep_site)
    return Choice(gs.t_s, plans[0] if plans else None, tuple(plans), tuple(refused),
                  straight_ahead(gs, gp))


def to_glide_approach(pl: ApproachPlan, frame: LocalFrame, strip_alt_amsl_m: float,
                      home_alt_amsl_m: float, airspeed_mps: float | None,
                      loiter_item: str = "unlim") -> GlideApproach:
    """The plan in geodetic terms for :func:`flight.mission.glide_mission` (``frame``: the
    local NE frame of the plan; heights become relative to home). ``loiter_item``: "unlim"
    (NAV_LOITER_UNLIM: the app leaves it by setting the next item current when
    :func:`companion.glide_exit.loiter_exit_now` says so — the real ArduPlane's own exits were not dependable),
    "turns" (NAV_LOITER_TURNS of ``laps``) or "alt" (NAV_LOITER_TO_ALT at ``loiter_alt_m``)."""
    dh = strip_alt_amsl_m - home_alt_amsl_m

    def ll(p: NE) -> tuple[float, float]:
        lat, lon, _ = frame.to_geodetic((p[0], p[1], 0.0))
        return lat, lon

    c, wp, a = ll(pl.loiter_centre_ne_m), ll(pl.final_wp_ne_m), ll(pl.aim_ne_m)
    e = ll(pl.entry_ne_m)
    return GlideApproach(c[0], c[1], pl.loiter_alt_m + dh, pl.loiter_radius_m, pl.clockwise,
                         wp[0], wp[1], pl.final_wp_height_m + dh, a[0], a[1], dh, airspeed_mps,
                         loiter=not pl.direct, laps=pl.laps, loiter_item=loiter_item,
                         entry=(e[0], e[1], pl.entry_height_m + dh))
