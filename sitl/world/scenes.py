"""Elevation scenes for the scenario suite (issue 15, "depth in the decision"): a seeded
procedural world (:func:`sitl.world.generate_world`, with its DSM) with one hazard stamped
50 m from the home at a seeded bearing, whose danger is in the heights, not the colours:

* ``roof_lawn``  — a flat 20 m x 14 m green roof 5 m up in a lawn: the roof is the lawn's
  grass texture (a thin coping at its rim, its cast shadow beside it); labelled building.
* ``steep_bank`` — a grassy bank rising 6 m over 12 m (27 deg, over the 12 deg footpad limit)
  across the lawn, away from the home; the ground beyond stays 6 m up. Its cells steeper
  than :data:`FOOTPAD_SLOPE_DEG` are labelled ``other`` (no class a multicopter may stand on);
  the texture stays the grass (shaded by the sun on the slope).
* ``hedge``      — a 1.2 m wide, 1.5 m tall line of bushes across the lawn (a green between
  grass and tree crowns, blotchy); labelled vegetation.
* ``hillside``   — the default world (trees, buildings, roads) on a 10 deg hillside rising
  away from the home from 5 m out (levelling off 30 m above the home): the hover point is
  where the ground is 12-22 m above the home altitude. Nothing is relabelled (10 deg is
  standable).

The lawn scenes clear 90 m around the home (the generator's clear zone) so the hazard sits
in grass; the hover point is over the hazard (``hover_ne_m``); for the hillside it is chosen
from the labels in :attr:`Scene.hover_region` (12-22 m up the slope).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from sitl.world.generate import (
    WorldGenParams,
    _cast_shadows,
    _noise,
    _poly_px,
    _rot_rect_m,
    generate_world,
)
from sitl.world.model import (
    _SHIFT,
    BARE_SOIL,
    BUILDING,
    GRASS,
    OTHER,
    VEGETATION,
    Feature,
    World,
)

SCENES = ("roof_lawn", "steep_bank", "hedge", "hillside")
FOOTPAD_SLOPE_DEG = 12.0  # steeper ground is labelled OTHER (the scoring's "not standable")
HAZARD_CLASS = {"roof_lawn": BUILDING, "steep_bank": OTHER, "hedge": VEGETATION}
ROOF_M = (20.0, 14.0, 5.0)  # length, width, height
BANK_M = (6.0, 12.0)  # rise, run
HEDGE_M = (1.2, 1.5, 120.0)  # width, height, length
HILL_DEG, HILL_START_M, HILL_TOP_M = 10.0, 5.0, 30.0
HILL_HOVER_M = (12.0, 22.0)  # the hover region: this high above the home
FEATURE_DIST_M = 50.0


@dataclass(frozen=True)
class Scene:
    """A scene's world and where to hover: ``hover_ne_m`` (north, east m from the home) or,
    when None, a point of ``hover_region(north_m, east_m) -> bool array`` chosen from the
    labels; ``hazard_class``: the label of the hazard (None: the hillside has none)."""

    kind: str
    world: World
    hover_ne_m: tuple[float, float] | None
    hazard_class: int | None
    hover_region: Callable[[Any, Any], Any] | None = None


def elevation_scene(kind: str, seed: int, origin_lat_deg: float, origin_lon_deg: float,
                    ground_alt_amsl_m: float) -> Scene:
    """The scene ``kind`` (one of :data:`SCENES`) of ``seed`` centred on the home."""
    if kind not in SCENES:
        raise ValueError(f"elevation_scene: kind {kind!r} unknown; want one of {SCENES}")
    p = WorldGenParams(clear_radius_m=25.0 if kind == "hillside" else 90.0)
    base = generate_world(seed=seed, origin_lat_deg=origin_lat_deg,
                          origin_lon_deg=origin_lon_deg, ground_alt_amsl_m=ground_alt_amsl_m,
                          params=p, with_elevation=True)
    assert base.elevation_m is not None
    img, lab = base.image_bgr.copy(), base.labels.copy()
    el = base.elevation_m.copy()
    rng = np.random.default_rng([seed, 1515, SCENES.index(kind)])
    bearing = float(rng.uniform(0.0, 2.0 * math.pi))
    un, ue = math.cos(bearing), math.sin(bearing)  # from the home toward the hazard
    s = 1.0 / base.m_per_px
    h, w = lab.shape
    cx, cy = (w - 1) / 2 / s, (h - 1) / 2 / s  # home in image metres (x right, y down)
    ux, uy = ue, -un  # the bearing in image axes
    fx, fy = cx + FEATURE_DIST_M * ux, cy + FEATURE_DIST_M * uy
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32) / np.float32(s)
    along = (xx - cx) * ux + (yy - cy) * uy  # m from the home toward the hazard
    feats = list(base.features)
    hover: tuple[float, float] | None = (FEATURE_DIST_M * un, FEATURE_DIST_M * ue)
    region: Callable[[Any, Any], Any] | None = None
    if kind == "roof_lawn":
        ln, wd, ht = ROOF_M
        ang = float(rng.uniform(0.0, math.pi))
        rect = _rot_rect_m(fx, fy, ln, wd, ang)
        poly = _poly_px(rect, s)
        cv2.fillConvexPoly(lab, poly, BUILDING, cv2.LINE_8, _SHIFT)
        cv2.fillConvexPoly(el, poly, ht, cv2.LINE_8, _SHIFT)
        _cast_shadows(img, lab, s, [(rect, ang, ht, (0, 0, 0))], [], p, base.heading_deg)
        cv2.polylines(img, [poly], True, (96, 104, 100), max(1, int(round(0.25 * s))),
                      cv2.LINE_8, _SHIFT)
        feats.append(Feature("green_roof", BUILDING, _tup(rect, s), ht))
    elif kind == "steep_bank":
        rise, run = BANK_M
        d = along - FEATURE_DIST_M
        bank = np.clip((d + run / 2) / run, 0.0, 1.0) * rise
        el += bank.astype(np.float32)
        steep = np.abs(d) < run / 2  # slope atan(rise / run) there
        if math.degrees(math.atan(rise / run)) > FOOTPAD_SLOPE_DEG:
            lab[steep & np.isin(lab, (GRASS, BARE_SOIL))] = OTHER
        # the slope faces the home: lit or shaded by the sun (Lambert, 50 deg sun)
        az = math.radians(p.sun_azimuth_deg)
        facing = -(math.cos(az) * un + math.sin(az) * ue) * math.sin(math.atan(rise / run))
        gain = 1.0 + 0.6 * facing
        sub = img[steep].astype(np.float32) * gain
        img[steep] = np.clip(sub, 0, 255).astype(np.uint8)
    elif kind == "hedge":
        wd, ht, ln = HEDGE_M
        across = (xx - fx) * (-uy) + (yy - fy) * ux  # along the hedge
        d = along - FEATURE_DIST_M
        wobble = 0.15 * np.sin(across / 3.1) + 0.1 * np.sin(across / 1.3)
        on = (np.abs(d - wobble) <= wd / 2) & (np.abs(across) <= ln / 2)
        lab[on] = VEGETATION
        bush = ht * (0.85 + 0.15 * np.cos(across / 0.9)) * np.sqrt(
            np.clip(1.0 - ((d - wobble) / (wd / 2)) ** 2, 0.0, 1.0))
        el[on] = np.maximum(el[on], bush[on].astype(np.float32))
        blot = _noise(rng, h, w, 0.5 * s) * 14.0 + _noise(rng, h, w, 2.0 * s) * 8.0
        col = np.array((48, 112, 62), np.float32)
        img[on] = np.clip(col[None, :] + blot[on][:, None], 0, 255).astype(np.uint8)
        rect = _rot_rect_m(fx, fy, ln, wd, math.atan2(ux, -uy))
        feats.append(Feature("hedge", VEGETATION, _tup(rect, s), ht))
    else:  # hillside
        hill = np.clip((along - HILL_START_M) * math.tan(math.radians(HILL_DEG)), 0.0,
                       HILL_TOP_M)
        el += hill.astype(np.float32)
        hover = None
        lo_m, hi_m = (HILL_START_M + z / math.tan(math.radians(HILL_DEG)) for z in HILL_HOVER_M)

        def in_band(n: Any, e: Any) -> Any:
            a = np.asarray(n) * un + np.asarray(e) * ue
            return (a >= lo_m) & (a <= hi_m)

        region = in_band
    world = World(image_bgr=img, labels=lab, origin_lat_deg=origin_lat_deg,
                  origin_lon_deg=origin_lon_deg, m_per_px=base.m_per_px,
                  heading_deg=base.heading_deg, ground_alt_amsl_m=ground_alt_amsl_m,
                  elevation_m=el, objects=list(base.objects), features=feats,
                  name=f"scene_{kind}(seed={seed})")
    return Scene(kind, world, hover, HAZARD_CLASS.get(kind), region)


def _tup(poly_m: Any, s: float) -> tuple[tuple[float, float], ...]:
    return tuple((float(x * s), float(y * s)) for x, y in poly_m)


def slope_deg_at(world: World, lat_deg: float, lon_deg: float, half_m: float = 1.0) -> float:
    """Ground truth: the steepest slope (deg) of the world's surface over ±``half_m`` around
    a point (central differences of ``elevation_m``; 0 without elevation)."""
    if world.elevation_m is None:
        return 0.0
    n, e = (float(x) for x in world.latlon_to_ned(lat_deg, lon_deg))
    hs = [world.elevation_at(*(float(v) for v in world.ned_to_latlon(n + dn, e + de)))
          for dn, de in ((half_m, 0.0), (-half_m, 0.0), (0.0, half_m), (0.0, -half_m))]
    g = math.hypot((hs[0] - hs[1]) / (2 * half_m), (hs[2] - hs[3]) / (2 * half_m))
    return math.degrees(math.atan(g))
