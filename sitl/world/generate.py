"""The procedural world generator: :func:`generate_world` from :class:`WorldGenParams` (a
seeded, labelled aerial scene with buildings, roads, trees, water, vehicles and people)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from sitl.world.model import (
    _ONE,
    _SHIFT,
    BARE_SOIL,
    BUILDING,
    F32,
    F64,
    GRASS,
    OTHER,
    PERSON,
    ROAD,
    TREES,
    U8,
    UNLABELED,
    VEHICLE,
    WATER,
    Feature,
    MovingObject,
    World,
)
from sitl.world.paint import _cast_shadows, _draw_details, _poly_px  # noqa: F401 (scenes)

log = logging.getLogger(__name__)

# =========================================================================================
# Procedural world generator
# =========================================================================================


@dataclass(frozen=True, slots=True)
class WorldGenParams:
    """Parameters of :func:`generate_world` (counts are per 300 m x 300 m, scaled by area).

    n_roads: straight roads [0, 6]; road_width_m [3, 20]; n_buildings [0, 200];
    building_size_m: (min, max) side m in [3, 60]; building_height_m: (min, max) in [2, 60];
    n_forests: tree clusters [0, 10]; n_trees_scattered [0, 2000]; tree_radius_m (min, max) in
    [0.5, 10]; n_lakes [0, 4]; n_soil_fields: bare-soil fields [0, 20]; n_parked [0, 500];
    n_people [0, 200]; n_moving_vehicles [0, 100]; n_walkers [0, 100];
    clear_radius_m: radius of the guaranteed open grass field at the centre [0, 200] m;
    sun_azimuth_deg [0, 360), sun_elevation_deg [10, 90]: for the cast shadows.
    """

    n_roads: int = 2
    road_width_m: float = 7.0
    n_buildings: int = 14
    building_size_m: tuple[float, float] = (8.0, 22.0)
    building_height_m: tuple[float, float] = (4.0, 14.0)
    n_forests: int = 2
    n_trees_scattered: int = 40
    tree_radius_m: tuple[float, float] = (1.5, 4.5)
    n_lakes: int = 1
    n_soil_fields: int = 3
    n_parked: int = 24
    n_people: int = 6
    n_moving_vehicles: int = 4
    n_walkers: int = 3
    clear_radius_m: float = 25.0
    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 50.0

    def __post_init__(self) -> None:
        ints = {
            "n_roads": (0, 6), "n_buildings": (0, 200), "n_forests": (0, 10),
            "n_trees_scattered": (0, 2000), "n_lakes": (0, 4), "n_soil_fields": (0, 20),
            "n_parked": (0, 500), "n_people": (0, 200), "n_moving_vehicles": (0, 100),
            "n_walkers": (0, 100),
        }
        for name, (lo, hi) in ints.items():
            v = getattr(self, name)
            if not (isinstance(v, int) and lo <= v <= hi):
                raise ValueError(f"WorldGenParams.{name} must be an int in [{lo}, {hi}], got {v!r}")
        rngs: dict[str, tuple[float, float]] = {
            "road_width_m": (3, 20), "clear_radius_m": (0, 200),
            "sun_elevation_deg": (10, 90), "sun_azimuth_deg": (0, 360),
        }
        for name, (flo, fhi) in rngs.items():
            v = getattr(self, name)
            if not (math.isfinite(v) and flo <= v <= fhi):
                raise ValueError(f"WorldGenParams.{name} must be in [{flo}, {fhi}], got {v}")
        pairs = {
            "building_size_m": (3, 60), "building_height_m": (2, 60), "tree_radius_m": (0.5, 10),
        }
        for name, (plo, phi) in pairs.items():
            a, b = getattr(self, name)
            if not (plo <= a <= b <= phi):
                raise ValueError(f"WorldGenParams.{name} must be (min, max) within [{plo}, {phi}], got {(a, b)}")


# base colours (BGR) and luminance-noise amplitudes (fine, medium, large) per class
_BASE_BGR = {
    OTHER: (110, 110, 110), GRASS: (62, 138, 88), TREES: (38, 82, 42), WATER: (86, 58, 32),
    ROAD: (72, 72, 74), BUILDING: (120, 120, 130), VEHICLE: (40, 40, 200),
    PERSON: (60, 60, 180), BARE_SOIL: (78, 112, 140),
}
_NOISE_AMP = {
    OTHER: (6, 6, 6), GRASS: (11, 7, 10), TREES: (10, 30, 6), WATER: (1.5, 1.5, 5),
    ROAD: (5, 3, 4), BUILDING: (4, 3, 2), VEHICLE: (2, 1, 0), PERSON: (2, 1, 0),
    BARE_SOIL: (9, 10, 14),
}


def _noise(rng: np.random.Generator, h: int, w: int, grain_px: float) -> F32:
    """Zero-mean, unit-ish std smooth noise of the given grain (px), (h, w) float32."""
    gh, gw = max(2, int(math.ceil(h / grain_px)) + 1), max(2, int(math.ceil(w / grain_px)) + 1)
    small = rng.standard_normal((gh, gw), dtype=np.float32)
    big = cv2.resize(small, (int(gw * grain_px), int(gh * grain_px)), interpolation=cv2.INTER_CUBIC)
    return np.ascontiguousarray(big[:h, :w])


def _rot_rect_m(cx: float, cy: float, length: float, width: float, ang: float) -> F64:
    """Corners (4, 2) in image metres (x right, y down) of a rectangle rotated by ``ang``."""
    c, s = math.cos(ang), math.sin(ang)
    f, r = np.array([c, s]), np.array([-s, c])
    ctr = np.array([cx, cy])
    return np.array(
        [ctr + a * length / 2 * f + b * width / 2 * r for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    )


def generate_world(
    seed: int = 0,
    size_m: tuple[float, float] = (300.0, 300.0),
    m_per_px: float = 0.1,
    origin_lat_deg: float = 47.397743,
    origin_lon_deg: float = 8.545594,
    ground_alt_amsl_m: float = 488.0,
    heading_deg: float = 0.0,
    params: WorldGenParams | None = None,
    with_elevation: bool = True,
) -> World:
    """Seeded procedural world: grass fields, bare-soil fields, a lake, straight roads with
    lane markings and cars, buildings with gable roofs and cast shadows, tree clusters,
    parked and moving vehicles, people — with exact labels (every label is drawn with the
    same polygon as its pixels). ``size_m`` = (width, height) of the raster, m, each in
    [10, 5000]; default origin is the PX4 SITL home (Zurich). Around 1 s for the default
    300 m x 300 m at 0.1 m/px. Elevation: building and tree heights above the datum.
    """
    p = params or WorldGenParams()
    if not (0.02 <= m_per_px <= 5.0):
        raise ValueError(f"generate_world: m_per_px must be in [0.02, 5], got {m_per_px}")
    if not all(10 <= s <= 5000 for s in size_m):
        raise ValueError(f"generate_world: size_m must be in [10, 5000] m each, got {size_m}")
    rng = np.random.default_rng(seed)
    s = 1.0 / m_per_px  # px per metre
    wm, hm = float(size_m[0]), float(size_m[1])
    w, h = int(round(wm * s)), int(round(hm * s))
    area_k = (wm * hm) / 90000.0

    def scaled(n: int) -> int:
        return int(round(n * area_k))

    cxm, cym = (w - 1) / 2 / s, (h - 1) / 2 / s  # image centre in metres
    clear_r = p.clear_radius_m

    def in_clear(x: float, y: float, margin: float = 0.0) -> bool:
        return (x - cxm) ** 2 + (y - cym) ** 2 < (clear_r + margin) ** 2

    labels = np.full((h, w), GRASS, np.uint8)
    elev = np.zeros((h, w), np.float32) if with_elevation else None
    grass_tint = np.zeros((h, w), np.uint8)  # per-field grass tint index

    # --- grass fields with different tints (large rectangles)
    for _ in range(scaled(6)):
        x, y = rng.uniform(0, wm), rng.uniform(0, hm)
        rect = _rot_rect_m(x, y, rng.uniform(40, 120), rng.uniform(30, 90), rng.uniform(0, math.pi))
        cv2.fillConvexPoly(grass_tint, _poly_px(rect, s), int(rng.integers(1, 4)), cv2.LINE_8, _SHIFT)

    # --- bare-soil fields (furrowed) and irregular bare patches
    furrows: list[tuple[F64, float]] = []
    for _ in range(scaled(p.n_soil_fields)):
        for _try in range(20):
            x, y = rng.uniform(0, wm), rng.uniform(0, hm)
            ln, wd = rng.uniform(30, 80), rng.uniform(20, 60)
            if not in_clear(x, y, max(ln, wd) / 2):
                break
        else:
            continue
        ang = rng.uniform(0, math.pi)
        rect = _rot_rect_m(x, y, ln, wd, ang)
        cv2.fillConvexPoly(labels, _poly_px(rect, s), BARE_SOIL, cv2.LINE_8, _SHIFT)
        furrows.append((rect, ang))
    blob = _noise(rng, h, w, 25.0 * s)
    bare = blob > 1.3
    if clear_r > 0:
        yy, xx = np.ogrid[:h, :w]
        bare &= ((xx / s - cxm) ** 2 + (yy / s - cym) ** 2) > clear_r**2
    labels[bare] = BARE_SOIL

    # --- lakes: noisy-radius polygons
    for _ in range(scaled(p.n_lakes) if p.n_lakes else 0):
        r0 = rng.uniform(15, 35)
        for _try in range(30):
            x, y = rng.uniform(r0, wm - r0), rng.uniform(r0, hm - r0)
            if not in_clear(x, y, r0 * 1.4):
                break
        else:
            continue
        k = np.arange(64)
        ph = rng.uniform(0, 2 * np.pi, 3)
        rad = r0 * (1 + 0.18 * np.sin(2 * np.pi * k / 64 * 2 + ph[0])
                    + 0.1 * np.sin(2 * np.pi * k / 64 * 3 + ph[1])
                    + 0.06 * np.sin(2 * np.pi * k / 64 * 5 + ph[2]))
        ang_k = 2 * np.pi * k / 64
        pts = np.stack((x + rad * np.cos(ang_k), y + rad * 0.7 * np.sin(ang_k)), axis=1)
        cv2.fillPoly(labels, [_poly_px(pts, s)], WATER, cv2.LINE_8, _SHIFT)

    # --- roads: straight, through the world, avoiding the clear zone
    roads: list[tuple[F64, F64]] = []  # (point on centreline m, unit direction)
    for i in range(p.n_roads):
        for _try in range(50):
            ang = rng.uniform(0, math.pi) if i else rng.choice([0.0, math.pi / 2]) + rng.uniform(-0.3, 0.3)
            d = np.array([math.cos(ang), math.sin(ang)])
            nrm = np.array([-d[1], d[0]])
            off = rng.uniform(-0.45, 0.45) * min(wm, hm)
            pt = np.array([cxm, cym]) + nrm * off
            if abs(off) > clear_r + p.road_width_m:
                break
        else:
            continue
        roads.append((pt, d))
        far = 2 * (wm + hm)
        a_m, b_m = pt - d * far, pt + d * far
        thick = max(1, int(round(p.road_width_m * s)))
        cv2.line(labels, tuple(int(v) for v in _poly_px([a_m], s)[0]),
                 tuple(int(v) for v in _poly_px([b_m], s)[0]), ROAD, thick, cv2.LINE_8, _SHIFT)

    def poly_free(poly_m: F64, allowed: tuple[int, ...], margin_px: int = 2) -> bool:
        pts = poly_m * s
        x0, y0 = np.floor(pts.min(0)).astype(int) - margin_px
        x1, y1 = np.ceil(pts.max(0)).astype(int) + margin_px
        if x0 < 0 or y0 < 0 or x1 >= w or y1 >= h:
            return False
        crop = labels[y0:y1, x0:x1]
        mask = np.zeros(crop.shape, np.uint8)
        cv2.fillConvexPoly(mask, _poly_px(poly_m - np.array([x0, y0]) / s, s), 1, cv2.LINE_8, _SHIFT)
        if margin_px:
            mask = np.asarray(cv2.dilate(mask, np.ones((2 * margin_px + 1,) * 2, np.uint8)), np.uint8)
        return bool(np.isin(crop[mask > 0], allowed).all())

    # --- buildings with paved yards / parking lots
    buildings: list[tuple[F64, float, float, tuple[int, int, int]]] = []
    lots: list[tuple[F64, float]] = []
    for _ in range(scaled(p.n_buildings)):
        for _try in range(40):
            if roads and rng.random() < 0.8:
                pt, d = roads[int(rng.integers(len(roads)))]
                along = rng.uniform(-0.7, 0.7) * max(wm, hm)
                side = rng.choice([-1.0, 1.0])
                ln, wd = rng.uniform(*p.building_size_m), rng.uniform(*p.building_size_m) * 0.8
                dist = p.road_width_m / 2 + rng.uniform(4, 14) + wd / 2
                nrm = np.array([-d[1], d[0]])
                c = pt + d * along + nrm * side * dist
                ang = math.atan2(d[1], d[0])
            else:
                c = np.array([rng.uniform(0, wm), rng.uniform(0, hm)])
                ln, wd = rng.uniform(*p.building_size_m), rng.uniform(*p.building_size_m) * 0.8
                ang = rng.uniform(0, math.pi)
            if in_clear(c[0], c[1], max(ln, wd)):
                continue
            rect = _rot_rect_m(c[0], c[1], ln, wd, ang)
            grown = _rot_rect_m(c[0], c[1], ln + 3, wd + 3, ang)
            if not poly_free(grown, (GRASS, BARE_SOIL)):
                continue
            cv2.fillConvexPoly(labels, _poly_px(rect, s), BUILDING, cv2.LINE_8, _SHIFT)
            height = float(rng.uniform(*p.building_height_m))
            if elev is not None:
                cv2.fillConvexPoly(elev, _poly_px(rect, s), height, cv2.LINE_8, _SHIFT)
            roof = [(60, 70, 160), (95, 95, 100), (60, 85, 120), (140, 140, 135), (70, 60, 110)]
            buildings.append((rect, ang, height, roof[int(rng.integers(len(roof)))]))
            # a paved parking lot beside some buildings
            if rng.random() < 0.5:
                f = np.array([math.cos(ang), math.sin(ang)])
                lc = c + f * (ln / 2 + 9.0)
                lot = _rot_rect_m(lc[0], lc[1], 14.0, max(wd, 10.0), ang)
                if poly_free(lot, (GRASS, BARE_SOIL), 1) and not in_clear(lc[0], lc[1], 10):
                    cv2.fillConvexPoly(labels, _poly_px(lot, s), ROAD, cv2.LINE_8, _SHIFT)
                    lots.append((lot, ang))
            break

    # --- trees: clusters and scattered
    trees: list[tuple[float, float, float, float]] = []  # x, y, radius, height (m)

    def place_tree(x: float, y: float) -> None:
        r = float(rng.uniform(*p.tree_radius_m))
        if in_clear(x, y, r + 2) or not (r < x < wm - r and r < y < hm - r):
            return
        x0, y0 = int((x - r) * s) - 1, int((y - r) * s) - 1
        x1, y1 = int((x + r) * s) + 2, int((y + r) * s) + 2
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            return
        yy, xx = np.ogrid[y0:y1, x0:x1]
        disk = (xx / s - x) ** 2 + (yy / s - y) ** 2 <= (r + 2 * m_per_px) ** 2
        if not np.isin(labels[y0:y1, x0:x1][disk], (GRASS, BARE_SOIL, TREES)).all():
            return
        ht = float(r * rng.uniform(1.6, 2.8))
        ctr = tuple(int(v) for v in _poly_px([(x, y)], s)[0])
        cv2.circle(labels, ctr, int(r * s * _ONE), TREES, -1, cv2.LINE_8, _SHIFT)  # type: ignore[call-overload]
        trees.append((x, y, r, ht))

    for _ in range(scaled(p.n_forests)):
        for _try in range(20):
            fx, fy = rng.uniform(20, wm - 20), rng.uniform(20, hm - 20)
            if not in_clear(fx, fy, 30):
                break
        fr = rng.uniform(15, 30)
        for _ in range(int(fr * fr * 0.12)):
            a, rr = rng.uniform(0, 2 * np.pi), fr * math.sqrt(rng.random())
            place_tree(fx + rr * math.cos(a), fy + rr * math.sin(a))
    for _ in range(scaled(p.n_trees_scattered)):
        if roads and rng.random() < 0.5:  # along a road
            pt, d = roads[int(rng.integers(len(roads)))]
            nrm = np.array([-d[1], d[0]])
            q = pt + d * rng.uniform(-0.7, 0.7) * max(wm, hm) + nrm * rng.choice([-1, 1]) * (
                p.road_width_m / 2 + rng.uniform(3, 6))
            place_tree(float(q[0]), float(q[1]))
        else:
            place_tree(rng.uniform(0, wm), rng.uniform(0, hm))
    if elev is not None and trees:
        for x, y, r, ht in trees:
            x0, x1 = max(0, int((x - r) * s) - 1), min(w, int((x + r) * s) + 2)
            y0, y1 = max(0, int((y - r) * s) - 1), min(h, int((y + r) * s) + 2)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            d2 = ((xx / s - x) ** 2 + (yy / s - y) ** 2) / (r * r)
            dome = (ht * np.sqrt(np.clip(1 - d2, 0, 1))).astype(np.float32)
            sub = elev[y0:y1, x0:x1]
            on_tree = labels[y0:y1, x0:x1] == TREES
            np.maximum(sub, np.where(on_tree, dome, 0), out=sub)

    # --- parked vehicles: in lots and along road edges; static people on grass
    cars: list[tuple[F64, float, tuple[int, int, int]]] = []
    car_cols = [(40, 40, 200), (200, 200, 205), (30, 30, 30), (160, 90, 30), (50, 160, 200),
                (210, 210, 210), (90, 90, 95), (30, 120, 40)]

    def place_car(c: F64, ang: float) -> None:
        rect = _rot_rect_m(float(c[0]), float(c[1]), 4.5, 1.8, ang)
        if not poly_free(rect, (ROAD,), 0):
            return
        cars.append((rect, ang, car_cols[int(rng.integers(len(car_cols)))]))
        cv2.fillConvexPoly(labels, _poly_px(rect, s), VEHICLE, cv2.LINE_8, _SHIFT)

    n_parked = scaled(p.n_parked)
    for lot, ang in lots:
        fv, rv = np.array([math.cos(ang), math.sin(ang)]), np.array([-math.sin(ang), math.cos(ang)])
        lot_c = lot.mean(0)
        for slot in range(-3, 4):
            if len(cars) >= n_parked:
                break
            if rng.random() < 0.6:
                place_car(lot_c + rv * slot * 2.6 + fv * rng.choice([-3.5, 3.5]), ang + math.pi / 2)
    while roads and len(cars) < n_parked:
        pt, d = roads[int(rng.integers(len(roads)))]
        nrm = np.array([-d[1], d[0]])
        c = pt + d * rng.uniform(-0.5, 0.5) * max(wm, hm) + nrm * rng.choice([-1, 1]) * (
            p.road_width_m / 2 - 1.1)
        before = len(cars)
        place_car(c, math.atan2(d[1], d[0]))
        if len(cars) == before and rng.random() < 0.05:
            break
    people: list[tuple[float, float, tuple[int, int, int]]] = []
    for _ in range(scaled(p.n_people)):
        for _try in range(30):
            x, y = rng.uniform(2, wm - 2), rng.uniform(2, hm - 2)
            if labels[int(y * s), int(x * s)] == GRASS and not in_clear(x, y, 2):
                col = ((30, 30, 200), (200, 60, 30), (30, 200, 230), (230, 230, 230))[int(rng.integers(4))]
                people.append((x, y, col))
                ctr = tuple(int(v) for v in _poly_px([(x, y)], s)[0])
                cv2.circle(labels, ctr, int(0.25 * s * _ONE), PERSON, -1, cv2.LINE_8, _SHIFT)  # type: ignore[call-overload]
                break

    # --- compose the image from the labels
    image = _compose(rng, labels, grass_tint, h, w, s)
    _draw_details(image, labels, rng, s, furrows, roads, buildings, trees, cars, people, p, wm, hm,
                  heading_deg)
    _cast_shadows(image, labels, s, buildings, trees, p, heading_deg)

    def tup(poly_m: F64) -> tuple[tuple[float, float], ...]:
        return tuple((float(x * s), float(y * s)) for x, y in poly_m)

    feats = [Feature("building", BUILDING, tup(r), ht) for r, _a, ht, _c in buildings]
    feats += [Feature("lot", ROAD, tup(r)) for r, _a in lots]
    feats += [Feature("soil_field", BARE_SOIL, tup(r)) for r, _a in furrows]
    feats += [Feature("car", VEHICLE, tup(r), 1.5) for r, _a, _c in cars]
    circ = np.stack((np.cos(np.linspace(0, 2 * np.pi, 16, endpoint=False)),
                     np.sin(np.linspace(0, 2 * np.pi, 16, endpoint=False))), axis=1)
    feats += [Feature("tree", TREES, tup(np.array([x, y]) + r * circ), ht) for x, y, r, ht in trees]
    feats += [Feature("person", PERSON, tup(np.array([x, y]) + 0.25 * circ), 1.7) for x, y, _c in people]
    world = World(
        image_bgr=image, labels=labels, origin_lat_deg=origin_lat_deg, origin_lon_deg=origin_lon_deg,
        m_per_px=m_per_px, heading_deg=heading_deg, ground_alt_amsl_m=ground_alt_amsl_m,
        elevation_m=elev, name=f"generated(seed={seed})", features=feats,
    )
    _add_moving(world, rng, roads, p, s, wm, hm, car_cols)
    world.version = 0
    return world


def _compose(rng: np.random.Generator, labels: U8, grass_tint: U8, h: int, w: int, s: float) -> U8:
    """Per-class base colour + luminance noise (fine, medium, large grain), via LUTs."""
    base = np.zeros((256, 3), np.uint8)
    amp = np.zeros((256, 3), np.float32)
    for k, bgr in _BASE_BGR.items():
        base[k] = bgr
        amp[k] = _NOISE_AMP[k]
    base[UNLABELED] = (128, 128, 128)
    # grass variants (tinted fields) use the spare ids 10..13 of the lookup key
    for i, tint in enumerate([(0, 0, 0), (-6, 8, -4), (10, -12, 6), (-10, -18, -2)]):
        base[10 + i] = np.clip(np.array(_BASE_BGR[GRASS]) + tint, 0, 255)
        amp[10 + i] = _NOISE_AMP[GRASS]
    key = np.where(labels == GRASS, grass_tint + 10, labels).astype(np.uint8)
    fine = cv2.GaussianBlur(rng.standard_normal((h, w), dtype=np.float32), (3, 3), 0.7)
    med = _noise(rng, h, w, max(2.0, 0.4 * s))
    large = _noise(rng, h, w, max(4.0, 12.0 * s))
    lum = np.zeros((h, w), np.float32)
    for j, field_ in enumerate((fine, med, large)):
        gain = 1.6 if j == 0 else 1.0
        a_j = cv2.LUT(key, (amp[:, j] * 8 * gain).clip(0, 255).astype(np.uint8)).astype(np.float32)
        lum += cv2.multiply(a_j, field_, scale=1 / 8)
    lum16 = lum.astype(np.int16)
    chans = [cv2.add(cv2.LUT(key, base[:, c].copy()), lum16, dtype=cv2.CV_8U) for c in range(3)]
    return np.asarray(cv2.merge(chans), dtype=np.uint8)


def _add_moving(
    world: World, rng: np.random.Generator, roads: list[tuple[F64, F64]], p: WorldGenParams,
    s: float, wm: float, hm: float, car_cols: list[tuple[int, int, int]],
) -> None:
    """Moving vehicles driving along the roads and people walking on open ground."""
    hd = math.radians(world.heading_deg)

    def img_dir_to_ne(dx: float, dy: float) -> tuple[float, float]:
        u, r = -dy, dx
        return u * math.cos(hd) - r * math.sin(hd), u * math.sin(hd) + r * math.cos(hd)

    diag = math.hypot(wm, hm)
    for i in range(p.n_moving_vehicles if roads else 0):
        pt, d = roads[i % len(roads)]
        sign = 1.0 if i % 2 == 0 else -1.0
        dd = d * sign
        nrm = np.array([-dd[1], dd[0]])
        start = pt - dd * diag / 2 + nrm * (p.road_width_m / 4)  # right-hand lane
        speed = float(rng.uniform(6, 14))
        vn, ve = img_dir_to_ne(float(dd[0]) * speed, float(dd[1]) * speed)
        lat, lon = world.px_to_latlon(start[0] * s, start[1] * s)
        t0 = float(rng.uniform(0, 40))
        world.add_object(MovingObject(
            "vehicle", float(lat), float(lon), (vn, ve), t0, t0 + diag / speed,
            color_bgr=car_cols[int(rng.integers(len(car_cols)))],
        ))
    for _ in range(p.n_walkers):
        for _try in range(30):
            x, y = rng.uniform(10, wm - 10), rng.uniform(10, hm - 10)
            if world.labels[int(y * s), int(x * s)] in (GRASS, BARE_SOIL):
                break
        a = rng.uniform(0, 2 * np.pi)
        sp = float(rng.uniform(0.8, 1.6))
        vn, ve = img_dir_to_ne(math.cos(a) * sp, math.sin(a) * sp)
        lat, lon = world.px_to_latlon(x * s, y * s)
        world.add_object(MovingObject(
            "person", float(lat), float(lon), (vn, ve), 0.0, 300.0, color_bgr=(40, 200, 230),
        ))
