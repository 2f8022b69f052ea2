"""Glide reach of a fixed-wing with no thrust (pure, no I/O): the ground it can still reach.

Model (the forced-landing paper's Fig. 1–2: altitude and wind decide the footprint). At the
best-glide airspeed ``V`` with still-air glide ratio ``G`` (L/D) the aircraft sinks at
``s = V / G``. In a steady wind ``w`` (air-mass velocity, north/east) a straight glide in
ground direction ``u`` has ground speed ``V_g(u) = w·u + sqrt(V² − (w×u)²)``, so with usable
height ``H`` it covers ``d(u) = V_g(u) · H / s``: the reachable set of straight glides is a disc
of radius ``G·H`` centred ``w·H/s`` downwind (shrinking as height is lost). Turning first to
``u`` costs height: a coordinated turn at bank ``φ`` has radius ``V²/(g tan φ)`` and sinks at
``s / cos(φ)^1.5`` (load factor ``n = 1/cos φ``, sink ∝ ``n^1.5``); the turn's displacement and
wind drift are included. A reserve (height kept for the approach pattern) is taken off first;
speed above the best-glide speed counts as height ``f (v² − V²)/2g`` (f = speed_excess_frac).

Public API: :class:`GlideParams`, :class:`GlideState`, :func:`glide_state_from` (from a
:class:`flight.telemetry.VehicleState`), :func:`wind_estimate`, :func:`footprint`
(:class:`Footprint` with ``contains``), :func:`height_needed_m`, :func:`reach_margin_m`,
:func:`ground_speed_mps`, :func:`turn` (height and displacement of a turn).
Frames: local north/east metres (``*_ne_m``), headings in degrees true, clockwise from north.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from flight.telemetry import VehicleState
from flight.validation import check_range

G_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class GlideParams:
    """Glide performance and planning margins (airframe data: set them from config).

    best_glide_mps: best-glide airspeed, m/s [3, 80].
    glide_ratio: still-air glide ratio L/D at that speed, [1.5, 60].
    bank_deg: bank angle of turns, deg [5, 60].
    reserve_m: height kept for the approach (not spent reaching), m [0, 500].
    n_vertices: vertices of the footprint polygon, [8, 720].
    max_wind_frac: wind above this fraction of the airspeed is clamped (no progress upwind is
      still representable: the footprint just drifts), [0.1, 0.99].
    speed_excess_frac: fraction of the energy of speed above best glide counted as height,
      [-3, 1]. ≤ 0 for a draggy airframe flown by a gliding TECS: the real ArduPlane SITL
      plane burnt its 16 → 11 m/s excess in drag (energy height 155 → 114 m in 9 s vs 21 m
      for the glide alone), the sitl plane its 17.9 → 11 m/s (after a 22 m/s cruise) 16 m more
      height than the glide at 11 m/s: the slowing-down costs height (about −1.5 ×).
    polar_a / polar_b: optional sink polar sink(V) = a V³ + b / V (SI; 0 = not known), used by
      :meth:`at_airspeed` to fly faster into a wind (speed to fly), [0, 1] / [0, 100].
    """

    best_glide_mps: float = 12.0
    glide_ratio: float = 4.5
    bank_deg: float = 30.0
    reserve_m: float = 30.0
    n_vertices: int = 72
    max_wind_frac: float = 0.95
    polar_a: float = 0.0
    polar_b: float = 0.0
    speed_excess_frac: float = 0.0

    def __post_init__(self) -> None:
        n = "GlideParams."
        check_range(n + "best_glide_mps", self.best_glide_mps, 3.0, 80.0)
        check_range(n + "glide_ratio", self.glide_ratio, 1.5, 60.0)
        check_range(n + "bank_deg", self.bank_deg, 5.0, 60.0)
        check_range(n + "reserve_m", self.reserve_m, 0.0, 500.0)
        check_range(n + "n_vertices", self.n_vertices, 8, 720)
        check_range(n + "max_wind_frac", self.max_wind_frac, 0.1, 0.99)
        check_range(n + "polar_a", self.polar_a, 0.0, 1.0)
        check_range(n + "polar_b", self.polar_b, 0.0, 100.0)
        check_range(n + "speed_excess_frac", self.speed_excess_frac, -3.0, 1.0)

    @property
    def has_polar(self) -> bool:
        return self.polar_a > 0.0 or self.polar_b > 0.0

    def sink_at_mps(self, airspeed_mps: float) -> float:
        """Straight-glide sink rate (m/s) at ``airspeed_mps``: the polar's; without one, the
        sink at best glide scaled by (V / V_bg)³."""
        v = airspeed_mps
        if self.has_polar:
            return self.polar_a * v ** 3 + self.polar_b / v
        return self.sink_mps * (v / self.best_glide_mps) ** 3

    def at_airspeed(self, airspeed_mps: float) -> GlideParams:
        """The same airframe flown at ``airspeed_mps``: its L/D from the polar (ValueError
        without one)."""
        if not self.has_polar:
            raise ValueError("GlideParams.at_airspeed: no polar (polar_a, polar_b) given")
        v = airspeed_mps
        ld = v / self.sink_at_mps(v)
        return replace(self, best_glide_mps=v, glide_ratio=max(1.5, min(60.0, ld)))

    @property
    def sink_mps(self) -> float:
        """Straight-glide sink rate at best-glide speed, m/s."""
        return self.best_glide_mps / self.glide_ratio

    @property
    def turn_radius_m(self) -> float:
        return self.best_glide_mps ** 2 / (G_MPS2 * math.tan(math.radians(self.bank_deg)))

    @property
    def turn_sink_mps(self) -> float:
        return self.sink_mps / math.cos(math.radians(self.bank_deg)) ** 1.5

    def turn_sink_at_radius_mps(self, radius_m: float) -> float:
        """Sink in a steady circle of ``radius_m`` at best-glide speed (bank from the radius)."""
        phi = math.atan(self.best_glide_mps ** 2 / (G_MPS2 * max(radius_m, 1e-3)))
        return self.sink_mps / math.cos(phi) ** 1.5


@dataclass(frozen=True, slots=True)
class GlideState:
    """Energy state of the aircraft, stamped ``t_s``: position (local NE, m), height above the
    terrain below (m), airspeed (m/s), heading of the air track (deg) and the wind (air-mass
    velocity NE, m/s)."""

    t_s: float
    pos_ne_m: tuple[float, float]
    height_agl_m: float
    airspeed_mps: float
    heading_deg: float
    wind_ne_mps: tuple[float, float] = (0.0, 0.0)


def wind_estimate(st: VehicleState) -> tuple[float, float] | None:
    """Air-mass velocity (north, east) m/s: the autopilot's WIND / WIND_COV, else ground
    velocity minus the air velocity along the heading (airspeed × (cos yaw, sin yaw)); None
    without the data."""
    if st.wind is not None:
        return st.wind.vel_ne_mps
    pos, att = st.position, st.attitude
    if pos is None or att is None or st.airspeed_mps is None:
        return None
    va = st.airspeed_mps
    return (pos.vel_ned_mps[0] - va * math.cos(att.yaw_rad),
            pos.vel_ned_mps[1] - va * math.sin(att.yaw_rad))


def glide_state_from(st: VehicleState, pos_ne_m: tuple[float, float],
                     terrain_amsl_m: float) -> GlideState | None:
    """A :class:`GlideState` from telemetry; ``pos_ne_m`` is the position in the caller's
    local frame, ``terrain_amsl_m`` the terrain height below. None without position/speed."""
    pos = st.position
    if pos is None:
        return None
    va = st.airspeed_mps if st.airspeed_mps is not None else st.groundspeed_mps
    if va is None:
        return None
    w = wind_estimate(st) or (0.0, 0.0)
    if st.attitude is not None:
        hdg = math.degrees(st.attitude.yaw_rad) % 360.0
    else:
        hdg = math.degrees(math.atan2(pos.vel_ned_mps[1] - w[1], pos.vel_ned_mps[0] - w[0]))
    return GlideState(st.t_s, pos_ne_m, pos.alt_amsl_m - terrain_amsl_m, va, hdg % 360.0, w)


def _clamp_wind(w: tuple[float, float], p: GlideParams) -> tuple[float, float]:
    sp = math.hypot(*w)
    lim = p.max_wind_frac * p.best_glide_mps
    return w if sp <= lim else (w[0] * lim / sp, w[1] * lim / sp)


def ground_speed_mps(course_deg: float, wind_ne_mps: tuple[float, float],
                     airspeed_mps: float) -> float:
    """Ground speed along ground course ``course_deg`` at ``airspeed_mps`` in wind (may be
    ≤ 0: no progress that way)."""
    c = math.radians(course_deg)
    ux, uy = math.cos(c), math.sin(c)
    along = wind_ne_mps[0] * ux + wind_ne_mps[1] * uy
    cross = wind_ne_mps[0] * uy - wind_ne_mps[1] * ux
    if abs(cross) >= airspeed_mps:
        return 0.0
    return along + math.sqrt(airspeed_mps ** 2 - cross ** 2)


def _wrap180(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


@dataclass(frozen=True, slots=True)
class Turn:
    """A turn at the params' bank from one heading to another (shorter way)."""

    angle_deg: float  # signed, + = right (clockwise)
    time_s: float
    height_m: float
    offset_ne_m: tuple[float, float]  # displacement over the ground, wind drift included


def turn(from_deg: float, to_deg: float, p: GlideParams,
         wind_ne_mps: tuple[float, float] = (0.0, 0.0), direction: int = 0) -> Turn:
    """Height lost and ground displacement turning from ``from_deg`` to ``to_deg``: the
    shorter way (``direction`` 0), or right (+1) / left (−1) whatever the angle (up to 360°:
    the way the autopilot's L1 law turns, :func:`companion.glide_plan.l1_turn_direction`)."""
    d = _wrap180(to_deg - from_deg)
    if direction > 0 and d < 0:
        d += 360.0
    elif direction < 0 and d > 0:
        d -= 360.0
    r = p.turn_radius_m
    t = math.radians(abs(d)) * r / p.best_glide_mps
    a0, a1 = math.radians(from_deg), math.radians(from_deg + d)
    if d >= 0:
        off = (r * (math.sin(a1) - math.sin(a0)), -r * (math.cos(a1) - math.cos(a0)))
    else:
        off = (-r * (math.sin(a1) - math.sin(a0)), r * (math.cos(a1) - math.cos(a0)))
    off = (off[0] + wind_ne_mps[0] * t, off[1] + wind_ne_mps[1] * t)
    return Turn(d, t, t * p.turn_sink_mps, off)


def usable_height_m(gs: GlideState, p: GlideParams) -> float:
    """Height available for reaching: AGL + speed excess as height − reserve (may be < 0)."""
    excess = p.speed_excess_frac * max(0.0, (gs.airspeed_mps ** 2 - p.best_glide_mps ** 2)
                                       / (2 * G_MPS2))
    return gs.height_agl_m + excess - p.reserve_m


@dataclass(frozen=True, slots=True)
class Footprint:
    """Reachable ground, stamped ``t_s``: polygon vertices (NE m, counter-clockwise is not
    promised; star-shaped about ``origin_ne_m``), the still-air radius ``G·H`` and the downwind
    shift of the straight-glide disc."""

    t_s: float
    origin_ne_m: tuple[float, float]
    vertices_ne_m: tuple[tuple[float, float], ...]
    usable_height_m: float
    radius_still_m: float
    drift_ne_m: tuple[float, float]

    def contains(self, pt_ne_m: tuple[float, float]) -> bool:
        """Point-in-polygon (ray casting)."""
        x, y = pt_ne_m
        inside = False
        v = self.vertices_ne_m
        for i in range(len(v)):
            (x1, y1), (x2, y2) = v[i], v[(i + 1) % len(v)]
            if (y1 > y) != (y2 > y):
                xi = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
                if x < xi:
                    inside = not inside
        return inside


def height_needed_m(gs: GlideState, target_ne_m: tuple[float, float], p: GlideParams,
                    with_turn: bool = True) -> float:
    """Height (m, reserve not included) to glide from ``gs`` to ``target_ne_m``: the turn onto
    the course, then straight (inf when the wind allows no progress)."""
    w = _clamp_wind(gs.wind_ne_mps, p)
    dn, de = target_ne_m[0] - gs.pos_ne_m[0], target_ne_m[1] - gs.pos_ne_m[1]
    h = 0.0
    if with_turn and math.hypot(dn, de) > 1e-6:
        course = math.degrees(math.atan2(de, dn))
        tr = turn(gs.heading_deg, _air_heading(course, w, p.best_glide_mps), p, w)
        h = tr.height_m
        dn, de = dn - tr.offset_ne_m[0], de - tr.offset_ne_m[1]
    dist = math.hypot(dn, de)
    if dist < 1e-6:
        return h
    vg = ground_speed_mps(math.degrees(math.atan2(de, dn)), w, p.best_glide_mps)
    if vg <= 1e-6:
        return math.inf
    return h + dist / vg * p.sink_mps


def reach_margin_m(gs: GlideState, target_ne_m: tuple[float, float], p: GlideParams) -> float:
    """Usable height left on arrival over ``target_ne_m`` (m; < 0: out of reach)."""
    return usable_height_m(gs, p) - height_needed_m(gs, target_ne_m, p)


def _air_heading(course_deg: float, w: tuple[float, float], va: float) -> float:
    """Heading through the air that makes good ``course_deg`` over the ground (wind triangle)."""
    c = math.radians(course_deg)
    cross = w[0] * math.sin(c) - w[1] * math.cos(c)
    wca = math.asin(max(-1.0, min(1.0, cross / va)))
    return (course_deg + math.degrees(wca)) % 360.0


def footprint(gs: GlideState, p: GlideParams) -> Footprint:
    """The reachable footprint from ``gs``: for each ground course the turn onto it, then a
    straight glide with what height is left."""
    w = _clamp_wind(gs.wind_ne_mps, p)
    hu = usable_height_m(gs, p)
    verts: list[tuple[float, float]] = []
    for i in range(p.n_vertices):
        course = 360.0 * i / p.n_vertices
        tr = turn(gs.heading_deg, _air_heading(course, w, p.best_glide_mps), p, w)
        h = hu - tr.height_m
        if h <= 0:
            # not even the turn fits: what the turn (cut short) reaches, scaled by height
            f = max(0.0, hu) / tr.height_m if tr.height_m > 0 else 0.0
            verts.append((gs.pos_ne_m[0] + f * tr.offset_ne_m[0],
                          gs.pos_ne_m[1] + f * tr.offset_ne_m[1]))
            continue
        d = ground_speed_mps(course, w, p.best_glide_mps) * h / p.sink_mps
        c = math.radians(course)
        verts.append((gs.pos_ne_m[0] + tr.offset_ne_m[0] + d * math.cos(c),
                      gs.pos_ne_m[1] + tr.offset_ne_m[1] + d * math.sin(c)))
    hpos = max(0.0, hu)
    return Footprint(gs.t_s, gs.pos_ne_m, tuple(verts), hu, p.glide_ratio * hpos,
                     (w[0] * hpos / p.sink_mps, w[1] * hpos / p.sink_mps))
