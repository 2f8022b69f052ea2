"""Labelled worlds composed from real aerial textures (the held-out site-safety set).

The georeferenced orthophotos in ``../shared/data/aerial/georef`` have no per-pixel labels, so
the worlds are *composed*: every texture is a rectangle (centre, size, angle in source pixels)
hand-picked inside one surface of one orthophoto (:data:`CROPS`: a car park interior, a roof
top, open river water, ...), resampled to the world GSD, mirror-tiled (no seams) and pasted
through a drawn mask whose label is exact. Layouts (:data:`LAYOUTS`) are seeded: car parks,
roofs with cast shadows, river banks, hedges, tree rows over lawns, plazas, roads. Nothing of
the data is copied into the repository: crops are read from the shared folder at run time.

Split (documented, by source image for every hazard texture):

* ``tune``: hazards from the Manila drone orthophoto (``deepforest_5b90...4310``: river,
  car park full of cars, roofs, concrete lot, road, trees) and NEON OSBS pine canopy; safe
  ground from the upper-left of the Brazil field (``deepforest_5dded...23``, rows < 1100) and
  the left of the SJER grass (cols < 190). Seeds :data:`TUNE_SEEDS`.
* ``report``: hazards from the Dutch aerial tile (``deepforest_test_tiled``: river, flat and
  sheet roofs, car park with painted bays, road, trees, lawn, sand) and the Swiss lake
  (``detectree_swissimage_ref-img``); safe ground from the Brazil field's lower half
  (rows > 1300) and the SJER grass right of col 200. Seeds :data:`REPORT_SEEDS` (201-220)
  for the reported figure; :data:`DEV_SEEDS` (101-120) are report-split worlds whose failures
  were looked at while the selector was designed (the first round's figures were on them),
  so they are no longer a clean held-out set.

Safe ground textures share two source images between the splits (disjoint regions): there
are no other real bare-field/grass orthophotos in the shared data. Nothing is tuned on the
``report`` split. Class ids are :mod:`sitl.world`'s coarse ids.

:func:`score_site` scores a chosen footprint on the labels (the issue's definition: the
footprint on safe ground, not on a roof, footprint + 1 m touching no water, road, vehicle,
building, person or canopy).
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from sitl.world import (
    BARE_SOIL,
    BUILDING,
    GRASS,
    PERSON,
    ROAD,
    SAFE_CLASSES,
    TREES,
    VEHICLE,
    WATER,
    World,
)

log = logging.getLogger(__name__)

U8 = npt.NDArray[np.uint8]

WORLD_GSD_M = 0.1  # [m/px] world raster (the orthophotos' native 10 cm)
WORLD_SIZE_PX = (640, 360)  # (W, H): 64 x 36 m, what a 1280x720 80 deg camera sees from ~38 m
FRAME_GSD_M = 0.05  # [m/px] the evaluation frame: the world upsampled x2 (1280x720)
HAZARD_CLASSES: frozenset[int] = frozenset({WATER, ROAD, VEHICLE, BUILDING, PERSON, TREES})
TUNE_SEEDS = tuple(range(1, 21))
DEV_SEEDS = tuple(range(101, 121))  # report textures, looked at while designing (issue 16)
REPORT_SEEDS = tuple(range(201, 221))  # report textures, fresh layouts: the figure reported


@dataclass(frozen=True, slots=True)
class Crop:
    """A texture rectangle in one orthophoto: ``center_xy``/``size_wh`` in source px,
    ``angle_deg`` the crop's x axis counter-clockwise on screen; ``kind`` the surface."""

    source: str
    kind: str  # bare, grass, trees, water, road, parking, roof, plaza
    center_xy: tuple[float, float]
    size_wh: tuple[int, int]
    angle_deg: float
    split: str  # tune | report


KIND_LABEL = {
    "bare": BARE_SOIL, "grass": GRASS, "trees": TREES, "water": WATER, "road": ROAD,
    "parking": ROAD, "roof": BUILDING, "plaza": ROAD,
}
_MN = "deepforest_5b90f92da0d7280005fab355_4310.tif"
_BR = "deepforest_5dded5bc0140b80006d2e565_23.tif"
_SJ = "deepforest_2018_SJER_3_252000_4107000_image_477.tif"
_OS = "deepforest_OSBS_029.tif"
_NL = "deepforest_test_tiled.tif"
_CH = "detectree_swissimage_ref-img.tif"

CROPS: tuple[Crop, ...] = (
    # ---- tune
    Crop(_BR, "bare", (400, 1000), (600, 500), 0, "tune"),
    Crop(_BR, "bare", (1250, 350), (260, 420), 0, "tune"),
    Crop(_SJ, "grass", (95, 335), (180, 120), 0, "tune"),
    Crop(_MN, "water", (1000, 950), (600, 380), 0, "tune"),
    Crop(_MN, "water", (1200, 1250), (200, 150), 0, "tune"),
    Crop(_MN, "parking", (1750, 640), (460, 250), 30, "tune"),
    Crop(_MN, "roof", (1450, 294), (200, 120), 30, "tune"),
    Crop(_MN, "roof", (1617, 317), (110, 90), 30, "tune"),
    Crop(_MN, "roof", (450, 1425), (130, 80), -37, "tune"),
    Crop(_MN, "roof", (675, 1600), (150, 100), 33, "tune"),
    Crop(_MN, "plaza", (130, 1280), (140, 140), 0, "tune"),
    Crop(_MN, "plaza", (260, 1720), (180, 200), 0, "tune"),
    Crop(_MN, "road", (612, 1925), (420, 100), 27, "tune"),
    Crop(_MN, "trees", (420, 1270), (110, 110), 0, "tune"),
    Crop(_MN, "trees", (975, 1990), (170, 80), 0, "tune"),
    Crop(_OS, "trees", (200, 200), (380, 380), 0, "tune"),
    # ---- report
    Crop(_BR, "bare", (1000, 1720), (1400, 560), 0, "report"),
    Crop(_NL, "bare", (870, 200), (90, 90), 0, "report"),
    Crop(_SJ, "grass", (230, 360), (80, 70), 0, "report"),
    Crop(_NL, "grass", (742, 823), (100, 22), 40, "report"),
    Crop(_NL, "water", (200, 270), (320, 170), 0, "report"),
    Crop(_CH, "water", (450, 55), (780, 90), 0, "report"),
    Crop(_NL, "parking", (581, 861), (150, 80), 47, "report"),
    Crop(_NL, "roof", (230, 650), (90, 70), 0, "report"),
    Crop(_NL, "roof", (108, 900), (120, 60), -19, "report"),
    Crop(_NL, "roof", (50, 492), (70, 40), -15, "report"),
    Crop(_NL, "plaza", (575, 875), (120, 60), 47, "report"),
    Crop(_NL, "road", (819, 875), (200, 26), 40, "report"),
    Crop(_NL, "trees", (358, 650), (100, 100), 0, "report"),
    Crop(_NL, "trees", (927, 923), (90, 90), 0, "report"),
)

LAYOUTS: tuple[str, ...] = (
    "car_park", "roofs", "river_bank", "hedges", "tree_row", "plaza", "road_edge",
)


def data_dir() -> Path:
    """``$FORCEDLAND_SHARED_DATA/aerial/georef`` or ``../shared/data/aerial/georef`` of the
    repository root."""
    root = os.environ.get("FORCEDLAND_SHARED_DATA")
    base = Path(root) if root else Path(__file__).resolve().parents[2] / "shared" / "data"
    return base / "aerial" / "georef"


@lru_cache(maxsize=16)
def _source(path: str) -> tuple[U8, float]:
    """(image BGR, GSD m/px) of an orthophoto."""
    import rasterio

    with rasterio.open(path) as ds:
        data = ds.read()
        gsd = float(abs(ds.res[0]))
    img = np.ascontiguousarray(np.moveaxis(data[:3][::-1], 0, -1)).astype(np.uint8)
    return img, gsd


@lru_cache(maxsize=64)
def crop_texture(crop: Crop, directory: str | None = None, gsd_m: float = WORLD_GSD_M) -> U8:
    """The (h, w, 3) uint8 texture of ``crop`` resampled to ``gsd_m`` (read-only)."""
    path = Path(directory) if directory else data_dir()
    src, src_gsd = _source(str(path / crop.source))
    w, h = crop.size_wh
    # rotate the content by -angle about the crop centre (the crop's x axis -> horizontal)
    m = np.asarray(cv2.getRotationMatrix2D(
        (float(crop.center_xy[0]), float(crop.center_xy[1])), -float(crop.angle_deg), 1.0))
    m[:, 2] += np.array([w / 2.0, h / 2.0]) - np.array(crop.center_xy, float)
    tex = cv2.warpAffine(src, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    f = src_gsd / gsd_m
    out = np.asarray(cv2.resize(tex, (max(2, round(w * f)), max(2, round(h * f))),
                                interpolation=cv2.INTER_CUBIC if f > 1 else cv2.INTER_AREA),
                     np.uint8)
    out.setflags(write=False)
    return out


def crops(split: str, kind: str) -> tuple[Crop, ...]:
    if split not in ("tune", "report"):
        raise ValueError(f"split: want 'tune' or 'report', got {split!r}")
    return tuple(c for c in CROPS if c.split == split and c.kind == kind)


def _field(tex: U8, size_wh: tuple[int, int], angle_deg: float, rng: np.random.Generator
           ) -> U8:
    """A (H, W, 3) texture field: ``tex`` mirror-tiled, rotated by ``angle_deg``."""
    w, h = size_wh
    diag = int(math.ceil(math.hypot(w, h))) + 4
    th, tw = tex.shape[:2]
    oy, ox = int(rng.integers(0, th)), int(rng.integers(0, tw))
    big = cv2.copyMakeBorder(np.ascontiguousarray(tex), 0, 0, 0, 0, cv2.BORDER_REFLECT)
    ny, nx = diag // th + 3, diag // tw + 3
    tile = np.concatenate([big, big[::-1]], axis=0)
    tile = np.concatenate([tile, tile[:, ::-1]], axis=1)
    reps = np.tile(tile, (ny // 2 + 1, nx // 2 + 1, 1))[oy:oy + diag, ox:ox + diag]
    m = np.asarray(cv2.getRotationMatrix2D((diag / 2.0, diag / 2.0), float(angle_deg), 1.0),
                   np.float64)
    m[:, 2] += np.array([w / 2.0, h / 2.0]) - diag / 2.0
    return np.asarray(cv2.warpAffine(np.ascontiguousarray(reps), m, (w, h),
                                     flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT),
                      np.uint8)


class _Canvas:
    def __init__(self, split: str, rng: np.random.Generator, directory: str | None) -> None:
        self.split, self.rng, self.dir = split, rng, directory
        self.w, self.h = WORLD_SIZE_PX
        self.img = np.zeros((self.h, self.w, 3), np.uint8)
        self.lab = np.zeros((self.h, self.w), np.uint8)

    def tex(self, kind: str, angle_deg: float | None = None) -> U8:
        cs = crops(self.split, kind)
        c = cs[int(self.rng.integers(0, len(cs)))]
        ang = float(self.rng.uniform(0, 360)) if angle_deg is None else angle_deg
        return _field(crop_texture(c, self.dir), (self.w, self.h), ang, self.rng)

    def paste(self, mask: U8, kind: str, angle_deg: float | None = None,
              feather_px: float = 0.0) -> None:
        m = mask > 0
        if not m.any():
            return
        t = self.tex(kind, angle_deg)
        if feather_px > 0:
            a = cv2.GaussianBlur(m.astype(np.float32), (0, 0), feather_px)[:, :, None]
            a = np.where(m[:, :, None], np.maximum(a, 0.5), a * 0.0)
            self.img[:] = (a * t + (1 - a) * self.img).astype(np.uint8)
        else:
            self.img[m] = t[m]
        self.lab[m] = KIND_LABEL[kind]

    def shadow(self, mask: U8, shift_px: tuple[float, float], darkness: float = 0.55) -> None:
        """Darken the ground under ``mask`` shifted by ``shift_px`` (cast shadow; labels
        unchanged: shadowed ground is still ground)."""
        m = np.array([[1, 0, shift_px[0]], [0, 1, shift_px[1]]], np.float32)
        sh = cv2.warpAffine(mask, m, (self.w, self.h), flags=cv2.INTER_NEAREST) > 0
        sh &= mask == 0
        soft = cv2.GaussianBlur(sh.astype(np.float32), (0, 0), 1.2)[:, :, None]
        self.img[:] = (self.img * (1.0 - (1.0 - darkness) * soft)).astype(np.uint8)

    def base(self) -> None:
        kind = "bare" if self.rng.uniform() < 0.5 else "grass"
        self.paste(np.ones((self.h, self.w), np.uint8), kind)
        # a second safe surface in a soft-edged patch (fields are not uniform)
        other = "grass" if kind == "bare" else "bare"
        if self.rng.uniform() < 0.5:
            mask = self.blob((self.rng.uniform(0, self.w), self.rng.uniform(0, self.h)),
                             self.rng.uniform(60, 140))
            self.paste(mask, other, feather_px=4.0)

    def blob(self, centre: tuple[float, float], radius_px: float) -> U8:
        """A rounded irregular blob (tree crown, patch)."""
        n = 24
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        r = radius_px * (1.0 + 0.18 * np.convolve(
            np.r_[self.rng.normal(0, 1, n), self.rng.normal(0, 1, 2)], np.ones(3) / 3, "valid"))
        pts = np.stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)], axis=1)
        mask = np.zeros((self.h, self.w), np.uint8)
        cv2.fillPoly(mask, [np.round(pts * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
        return mask

    def rect(self, centre: tuple[float, float], size_px: tuple[float, float],
             angle_deg: float) -> U8:
        box = cv2.boxPoints(((float(centre[0]), float(centre[1])),
                             (float(size_px[0]), float(size_px[1])), float(angle_deg)))
        mask = np.zeros((self.h, self.w), np.uint8)
        cv2.fillPoly(mask, [np.round(box * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
        return mask

    def band(self, p0: tuple[float, float], p1: tuple[float, float], width_px: float) -> U8:
        mask = np.zeros((self.h, self.w), np.uint8)
        cv2.line(mask, (round(p0[0] * 16), round(p0[1] * 16)),
                 (round(p1[0] * 16), round(p1[1] * 16)), 1, max(1, round(width_px)),
                 cv2.LINE_8, 4)
        return mask

    def side_point(self) -> tuple[float, float]:
        return (float(self.rng.uniform(0.15, 0.85) * self.w),
                float(self.rng.uniform(0.15, 0.85) * self.h))


def _roof(cv: _Canvas, centre: tuple[float, float], size_px: tuple[float, float],
          angle_deg: float, sun: tuple[float, float]) -> None:
    mask = cv.rect(centre, size_px, angle_deg)
    height_px = cv.rng.uniform(25, 70)  # 2.5-7 m high: the shadow length at ~45 deg sun
    cv.shadow(mask, (sun[0] * height_px, sun[1] * height_px))
    cv.paste(mask, "roof", angle_deg=-angle_deg)
    # parapet / roof edge: a thin lighter rim
    rim = mask - cv2.erode(mask, np.ones((3, 3), np.uint8))
    cv.img[rim > 0] = np.clip(cv.img[rim > 0].astype(np.int16) + 35, 0, 255).astype(np.uint8)


def _layout(cv: _Canvas, name: str) -> None:
    rng = cv.rng
    w, h = cv.w, cv.h
    sun_a = rng.uniform(0, 2 * np.pi)
    sun = (math.cos(sun_a), math.sin(sun_a))
    if name == "car_park":
        c = (rng.uniform(0.3, 0.7) * w, rng.uniform(0.35, 0.65) * h)
        size = (rng.uniform(330, 560), rng.uniform(200, 320))
        ang = float(rng.uniform(-30, 30))
        cv.paste(cv.rect(c, size, ang), "parking", angle_deg=-ang)
        if rng.uniform() < 0.5:  # an access road
            y = float(rng.uniform(0.1, 0.9) * h)
            cv.paste(cv.band((0, y), (w, y + rng.uniform(-40, 40)), rng.uniform(50, 80)), "road")
    elif name == "roofs":
        for _ in range(int(rng.integers(4, 8))):
            ang = float(rng.uniform(-45, 45))
            _roof(cv, cv.side_point(), (rng.uniform(80, 180), rng.uniform(60, 130)), ang, sun)
    elif name == "river_bank":
        vertical = rng.uniform() < 0.5
        n = w if not vertical else h
        t = np.arange(n + 1, dtype=float)
        edge0 = rng.uniform(0.35, 0.6) * (h if not vertical else w)
        wav = edge0 + rng.uniform(8, 25) * np.sin(2 * np.pi * t / rng.uniform(200, 500)
                                                   + rng.uniform(0, 6))
        pts = (np.stack([t, wav], 1) if not vertical else np.stack([wav, t], 1))
        corner = [[w, 0], [0, 0]] if not vertical else [[0, h], [0, 0]]
        poly = np.concatenate([pts, np.array(corner, float)])
        if rng.uniform() < 0.5:  # water on the other side
            poly = np.concatenate([pts, np.array([[w, h], [0, h]] if not vertical
                                                 else [[w, h], [w, 0]], float)])
        mask = np.zeros((h, w), np.uint8)
        cv2.fillPoly(mask, [np.round(poly * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
        # a wet, darker bank strip (still ground) then the water
        wet = cv2.dilate(mask, np.ones((15, 15), np.uint8)) - mask
        cv.img[wet > 0] = (cv.img[wet > 0] * 0.75).astype(np.uint8)
        cv.paste(mask, "water", feather_px=1.0)
        if rng.uniform() < 0.5:  # bank vegetation
            for _ in range(int(rng.integers(1, 4))):
                ys, xs = np.nonzero(wet)
                i = int(rng.integers(0, len(ys)))
                cv.paste(cv.blob((float(xs[i]), float(ys[i])), rng.uniform(20, 40)), "trees")
    elif name == "hedges":
        for _ in range(int(rng.integers(2, 6))):
            p0 = cv.side_point()
            ang = rng.uniform(0, np.pi)
            ln = rng.uniform(200, 500)
            p1 = (p0[0] + ln * math.cos(ang), p0[1] + ln * math.sin(ang))
            mask = cv.band(p0, p1, rng.uniform(12, 25))
            cv.shadow(mask, (sun[0] * 15, sun[1] * 15))
            cv.paste(mask, "trees")
    elif name == "tree_row":
        for _ in range(int(rng.integers(1, 3))):
            p0 = cv.side_point()
            ang = rng.uniform(0, np.pi)
            step = rng.uniform(50, 90)
            for i in range(-5, 6):
                c = (p0[0] + i * step * math.cos(ang), p0[1] + i * step * math.sin(ang))
                mask = cv.blob(c, rng.uniform(20, 40))
                cv.shadow(mask, (sun[0] * 30, sun[1] * 30))
                cv.paste(mask, "trees", feather_px=1.5)
    elif name == "plaza":
        c = cv.side_point()
        ang = float(rng.uniform(-20, 20))
        cv.paste(cv.rect(c, (rng.uniform(260, 450), rng.uniform(180, 300)), ang), "plaza",
                 angle_deg=-ang)
        if rng.uniform() < 0.6:
            _roof(cv, (c[0] + rng.uniform(-60, 60), c[1] + rng.uniform(-40, 40)),
                  (rng.uniform(60, 110), rng.uniform(50, 90)), ang, sun)
    elif name == "road_edge":
        for _ in range(int(rng.integers(1, 3))):
            p0 = cv.side_point()
            ang = rng.uniform(0, np.pi)
            d = (math.cos(ang) * 800, math.sin(ang) * 800)
            mask = cv.band((p0[0] - d[0], p0[1] - d[1]), (p0[0] + d[0], p0[1] + d[1]),
                           rng.uniform(55, 90))
            cv.paste(mask, "road", angle_deg=-math.degrees(ang))
        if rng.uniform() < 0.5:  # a tree on the verge
            cv.paste(cv.blob(cv.side_point(), rng.uniform(20, 35)), "trees")
    else:
        raise ValueError(f"layout: want one of {LAYOUTS}, got {name!r}")


@dataclass(frozen=True, slots=True)
class LabelledWorld:
    """One composed world: ``image_bgr`` (H, W, 3) uint8 and ``labels`` (H, W) uint8 coarse
    ids at ``gsd_m``; ``name`` = ``<split>/<layout>/s<seed>``."""

    image_bgr: U8
    labels: U8
    gsd_m: float
    name: str
    layout: str
    seed: int
    split: str

    def frame(self, gsd_m: float = FRAME_GSD_M, noise_std_dn: float = 2.0) -> U8:
        """The world seen by a nadir camera at ``gsd_m`` (bilinear resample, seeded noise)."""
        f = self.gsd_m / gsd_m
        h, w = self.labels.shape
        img = cv2.resize(self.image_bgr, (round(w * f), round(h * f)),
                         interpolation=cv2.INTER_LINEAR)
        if noise_std_dn > 0:
            rng = np.random.default_rng(self.seed + 77)
            img = np.clip(img + rng.normal(0, noise_std_dn, img.shape), 0, 255)
        return np.asarray(img, np.uint8)

    def to_world(self, origin_lat_deg: float = 47.3977, origin_lon_deg: float = 8.5456,
                 ground_alt_amsl_m: float = 0.0) -> World:
        """As a :class:`sitl.world.World` (for the simulator and SITL runs)."""
        return World(image_bgr=self.image_bgr.copy(), labels=self.labels.copy(),
                     origin_lat_deg=origin_lat_deg, origin_lon_deg=origin_lon_deg,
                     m_per_px=self.gsd_m, ground_alt_amsl_m=ground_alt_amsl_m,
                     name=self.name.replace("/", "_"))


def compose(layout: str, seed: int, split: str, directory: str | None = None) -> LabelledWorld:
    """One seeded world of ``layout`` from the ``split``'s textures (see the module doc)."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout: want one of {LAYOUTS}, got {layout!r}")
    rng = np.random.default_rng([seed, LAYOUTS.index(layout), 0 if split == "tune" else 1])
    cv = _Canvas(split, rng, directory)
    cv.base()
    _layout(cv, layout)
    cv.img.setflags(write=False)
    cv.lab.setflags(write=False)
    return LabelledWorld(cv.img, cv.lab, WORLD_GSD_M, f"{split}/{layout}/s{seed}", layout, seed,
                         split)


def world_set(split: str, seeds: tuple[int, ...] | None = None,
              layouts: tuple[str, ...] = LAYOUTS, directory: str | None = None
              ) -> list[LabelledWorld]:
    """Every layout x seed of a split (default seeds: :data:`TUNE_SEEDS` / :data:`REPORT_SEEDS`;
    the report split's :data:`DEV_SEEDS` when asked)."""
    seeds = seeds or (TUNE_SEEDS if split == "tune" else REPORT_SEEDS)
    return [compose(lay, s, split, directory) for lay in layouts for s in seeds]


# ------------------------------------------------------------------------------- scoring


@dataclass(frozen=True, slots=True)
class SiteScore:
    """``safe``: footprint fully on safe ground and footprint + margin free of hazards;
    ``on_roof``: any building under the footprint; ``hazard_near``: the hazard classes within
    the margin (ids); ``truth``: the majority class under the footprint."""

    safe: bool
    on_roof: bool
    on_safe_ground: bool
    hazard_near: tuple[int, ...]
    truth: int


def score_site(labels: U8, polygon_xy: npt.ArrayLike, margin_px: float) -> SiteScore:
    """Score a footprint ``polygon_xy`` (4, 2) given in ``labels`` pixel coordinates; pixels
    beyond the raster count as unsafe."""
    h, w = labels.shape
    poly = np.asarray(polygon_xy, np.float64).reshape(4, 2)
    pad = int(math.ceil(margin_px)) + 2
    x0, y0 = (np.floor(poly.min(axis=0)).astype(int) - pad)
    x1, y1 = (np.ceil(poly.max(axis=0)).astype(int) + pad)
    roi_w, roi_h = x1 - x0 + 1, y1 - y0 + 1
    fp = np.zeros((roi_h, roi_w), np.uint8)
    cv2.fillPoly(fp, [np.round((poly - [x0, y0]) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    k = 2 * int(math.ceil(margin_px)) + 1
    ring = cv2.dilate(fp, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    lab = np.full((roi_h, roi_w), 255, np.uint8)
    sx0, sy0, sx1, sy1 = max(0, x0), max(0, y0), min(w, x1 + 1), min(h, y1 + 1)
    if sx1 > sx0 and sy1 > sy0:
        lab[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = labels[sy0:sy1, sx0:sx1]
    under = lab[fp > 0]
    near = lab[ring > 0]
    safe_lut = np.zeros(256, bool)
    safe_lut[list(SAFE_CLASSES)] = True
    on_safe = bool(len(under)) and bool(safe_lut[under].all())
    hz = tuple(sorted(int(c) for c in np.unique(near) if int(c) in HAZARD_CLASSES))
    vals, counts = np.unique(under, return_counts=True)
    truth = int(vals[int(np.argmax(counts))]) if len(vals) else 255
    return SiteScore(on_safe and not hz, bool((under == BUILDING).any()), on_safe, hz, truth)


def has_safe_placement(labels: U8, footprint_px: float, margin_px: float) -> bool:
    """Is there any axis-aligned square footprint of side ``footprint_px`` whose footprint +
    ``margin_px`` is all safe ground (the world offers a correct answer)?"""
    safe = np.isin(labels, list(SAFE_CLASSES)).astype(np.uint8)
    r = int(math.ceil(footprint_px / 2 + margin_px))
    er = cv2.erode(safe, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)),
                   borderValue=0)
    return bool(er.any())
