"""Strip axes for the glide (pure): the long axis of a selector footprint, and a strip
turned toward the wind as far as the obstacle-free ground around it allows.

Frames: local north/east metres, headings in degrees true."""

from __future__ import annotations

import math

import numpy as np


def rotation_fits(length_m: float, width_m: float, margin_m: float, rot_deg: float) -> bool:
    """Does the strip ``length_m`` × ``width_m`` turned by ``rot_deg`` about its centre stay
    within ``margin_m`` of the footprint it was found free in (the selector's obstacle-free
    margin around it)? Its corners are checked: the distance to a convex rectangle is convex."""
    r = math.radians(rot_deg)
    c, s = math.cos(r), math.sin(r)
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        x, y = sx * length_m / 2, sy * width_m / 2
        xr, yr = c * x - s * y, s * x + c * y
        dx, dy = max(0.0, abs(xr) - length_m / 2), max(0.0, abs(yr) - width_m / 2)
        if math.hypot(dx, dy) > margin_m:
            return False
    return True


def into_wind_axis_deg(axis_deg: float, length_m: float, width_m: float, margin_m: float,
                       wind_ne_mps: tuple[float, float], max_crosswind_mps: float,
                       step_deg: float = 5.0) -> float:
    """The strip's axis turned toward the wind (the least turn that brings the crosswind to
    ``max_crosswind_mps`` − 1 m/s, as far as the free margin lets it; the selector's axis when
    that is good already or nothing fits)."""
    w = math.hypot(*wind_ne_mps)
    if w < 0.5:
        return axis_deg
    wind_axis = math.degrees(math.atan2(wind_ne_mps[1], wind_ne_mps[0])) % 180.0
    off_ok = math.degrees(math.asin(min(1.0, max(0.0, max_crosswind_mps - 1.0) / w)))

    def off(a: float) -> float:
        return abs((a - wind_axis + 90.0) % 180.0 - 90.0)

    if off(axis_deg) <= off_ok:
        return axis_deg
    d = (wind_axis - axis_deg + 90.0) % 180.0 - 90.0  # signed turn to the wind axis
    sgn = 1.0 if d >= 0 else -1.0
    best = axis_deg
    k = 1
    while k * step_deg <= abs(d) + 1e-9:
        rot = sgn * k * step_deg
        if not rotation_fits(length_m, width_m, margin_m, rot):
            break
        best = (axis_deg + rot) % 180.0
        if off(best) <= off_ok:
            break
        k += 1
    return best


def polygon_axis_deg(poly_ne_m: np.ndarray) -> float:
    """Heading (deg, [0, 180)) of the long axis of a footprint polygon (principal axis of its
    vertices, (N, 2) north/east m)."""
    c = poly_ne_m - poly_ne_m.mean(axis=0)
    w, v = np.linalg.eigh(c.T @ c)
    a = v[:, int(np.argmax(w))]
    return float(math.degrees(math.atan2(a[1], a[0])) % 180.0)
