"""Worlds for the synthetic camera: a georeferenced aerial raster with an exact label mask,
optional elevation and dynamic objects (parked/moving vehicles, people).

Georeferencing (one convention for every world)
-----------------------------------------------
* ``origin_lat_deg/origin_lon_deg`` is the geodetic position of the image *centre*, pixel
  coordinate ``((W-1)/2, (H-1)/2)``; integer pixel coordinates are pixel centres (OpenCV).
* The image is a local tangent plane at ``ground_alt_amsl_m`` about the origin:
  ``m_per_px`` metres per pixel (square pixels) and ``heading_deg`` the bearing of the image
  up direction (decreasing row) clockwise from true north. Local NED offsets about the origin
  come from :func:`pymap3d.geodetic2ned` / :func:`pymap3d.ned2geodetic` (reference altitude
  ``ground_alt_amsl_m``).
* ``elevation_m`` (optional, float32 (H, W)) is the surface height in metres *above*
  ``ground_alt_amsl_m`` (a DSM relative to the world datum: 0 on open ground, roof height on
  buildings). :meth:`World.elevation_at` returns AMSL metres.
* Beyond the raster the ground continues flat at ``ground_alt_amsl_m`` with label 255.

Landing-safety policy (:func:`is_safe_class`): only grass (1) and bare soil (8) are safe;
unspecified vegetation (9) may hide trees, unlabeled (255) is unknown, both unsafe.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pymap3d

log = logging.getLogger(__name__)

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

OTHER, GRASS, TREES, WATER, ROAD, BUILDING, VEHICLE, PERSON, BARE_SOIL, VEGETATION = range(10)
UNLABELED = 255

COARSE_CLASSES: Mapping[int, str] = {
    0: "other",
    1: "grass",
    2: "trees",
    3: "water",
    4: "road",
    5: "building",
    6: "vehicle",
    7: "person",
    8: "bare_soil",
    9: "vegetation",
    255: "unlabeled",
}
SAFE_CLASSES: frozenset[int] = frozenset({GRASS, BARE_SOIL})

_SHIFT = 4  # sub-pixel bits for cv2 polygon drawing
_ONE = 1 << _SHIFT


def is_safe_class(class_id: int) -> bool:
    """True for classes a multicopter may land on: grass (1) and bare soil (8)."""
    return int(class_id) in SAFE_CLASSES


@dataclass(frozen=True, slots=True)
class MovingObject:
    """A dynamic object on the ground (label 6 vehicle or 7 person).

    kind: "vehicle" or "person"; lat0_deg/lon0_deg: position at ``t_start_s``;
    vel_ne_mps: ground velocity (north, east), m/s; present for ``t_start_s <= t <= t_end_s``
    (s, simulation time; ±inf allowed); size_m: (length, width) m, (0, 50], default 4.5x1.8 for a
    vehicle, 0.5x0.5 for a person; heading_deg: body heading from north (None: along the
    velocity, 0 when parked); color_bgr: body colour.
    """

    kind: str
    lat0_deg: float
    lon0_deg: float
    vel_ne_mps: tuple[float, float] = (0.0, 0.0)
    t_start_s: float = -math.inf
    t_end_s: float = math.inf
    size_m: tuple[float, float] | None = None
    heading_deg: float | None = None
    color_bgr: tuple[int, int, int] = (40, 40, 200)

    def __post_init__(self) -> None:
        if self.kind not in ("vehicle", "person"):
            raise ValueError(f"MovingObject.kind must be 'vehicle' or 'person', got {self.kind!r}")
        if not (math.isfinite(self.lat0_deg) and -90 <= self.lat0_deg <= 90):
            raise ValueError(f"MovingObject.lat0_deg must be in [-90, 90], got {self.lat0_deg}")
        if not (math.isfinite(self.lon0_deg) and -180 <= self.lon0_deg <= 180):
            raise ValueError(f"MovingObject.lon0_deg must be in [-180, 180], got {self.lon0_deg}")
        if len(self.vel_ne_mps) != 2 or not all(math.isfinite(v) for v in self.vel_ne_mps):
            raise ValueError(f"MovingObject.vel_ne_mps must be 2 finite m/s, got {self.vel_ne_mps}")
        if math.isnan(self.t_start_s) or math.isnan(self.t_end_s) or self.t_end_s < self.t_start_s:
            raise ValueError(
                f"MovingObject needs t_start_s <= t_end_s, got {self.t_start_s}, {self.t_end_s}"
            )
        if self.size_m is not None and (
            len(self.size_m) != 2 or not all(0 < s <= 50 for s in self.size_m)
        ):
            raise ValueError(f"MovingObject.size_m must be (length, width) in (0, 50] m, got {self.size_m}")
        if self.heading_deg is not None and not math.isfinite(self.heading_deg):
            raise ValueError(f"MovingObject.heading_deg must be finite, got {self.heading_deg}")

    @property
    def label(self) -> int:
        return VEHICLE if self.kind == "vehicle" else PERSON

    @property
    def length_width_m(self) -> tuple[float, float]:
        if self.size_m is not None:
            return self.size_m
        return (4.5, 1.8) if self.kind == "vehicle" else (0.5, 0.5)

    def active(self, t_s: float) -> bool:
        return self.t_start_s <= t_s <= self.t_end_s

    def heading_rad(self) -> float:
        if self.heading_deg is not None:
            return math.radians(self.heading_deg)
        vn, ve = self.vel_ne_mps
        return math.atan2(ve, vn) if (vn or ve) else 0.0


@dataclass(frozen=True, slots=True)
class FootprintLabels:
    """Label statistics of a ground rectangle: ``counts`` {class id: pixels}, ``n_px`` pixels,
    ``safe_fraction`` share of safe-class pixels (pixels off the world count as 255)."""

    counts: Mapping[int, int]
    n_px: int
    safe_fraction: float


@dataclass(frozen=True, slots=True)
class ObjectPose:
    """A dynamic object at one instant: local NED about the world origin (m), heading (rad)."""

    obj: MovingObject
    n_m: float
    e_m: float
    heading_rad: float


@dataclass(frozen=True, slots=True)
class Feature:
    """A static feature of a generated world: ``kind`` (building, lot, road, lake, tree, car,
    person, soil_field), its coarse ``class_id``, outline in world pixels ``polygon_px``
    ((N, 2) col, row; pixel centres at integers) and ``height_m`` above the datum."""

    kind: str
    class_id: int
    polygon_px: tuple[tuple[float, float], ...]
    height_m: float = 0.0


@dataclass(eq=False)
class World:
    """Georeferenced raster world (see the module docstring for conventions).

    image_bgr (H, W, 3) uint8; labels (H, W) uint8 coarse class ids; elevation_m (H, W)
    float32 metres above ``ground_alt_amsl_m`` or None. The arrays are made read-only.
    ``objects`` are the dynamic objects; add more with :meth:`add_object`.
    """

    image_bgr: U8
    labels: U8
    origin_lat_deg: float
    origin_lon_deg: float
    m_per_px: float
    heading_deg: float = 0.0
    ground_alt_amsl_m: float = 0.0
    elevation_m: F32 | None = None
    classes: Mapping[int, str] = field(default_factory=lambda: dict(COARSE_CLASSES))
    objects: list[MovingObject] = field(default_factory=list)
    name: str = ""
    features: list[Feature] = field(default_factory=list)
    m_per_px_row: float | None = None
    _obj_ne: list[tuple[float, float]] = field(default_factory=list, init=False, repr=False)
    _pyramid: list[U8] = field(default_factory=list, init=False, repr=False)
    version: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        img = np.ascontiguousarray(self.image_bgr)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"World.image_bgr must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
        h, w = img.shape[:2]
        if h < 2 or w < 2:
            raise ValueError(f"World.image_bgr must be at least 2x2, got {w}x{h}")
        lab = np.ascontiguousarray(self.labels)
        if lab.dtype != np.uint8 or lab.shape != (h, w):
            raise ValueError(f"World.labels must be ({h}, {w}) uint8, got {lab.shape} {lab.dtype}")
        if not (math.isfinite(self.origin_lat_deg) and -90 < self.origin_lat_deg < 90):
            raise ValueError(f"World.origin_lat_deg must be in (-90, 90), got {self.origin_lat_deg}")
        if not (math.isfinite(self.origin_lon_deg) and -180 <= self.origin_lon_deg <= 180):
            raise ValueError(f"World.origin_lon_deg must be in [-180, 180], got {self.origin_lon_deg}")
        if not (math.isfinite(self.m_per_px) and 0.001 <= self.m_per_px <= 1000):
            raise ValueError(f"World.m_per_px must be in [0.001, 1000] m, got {self.m_per_px}")
        if self.m_per_px_row is not None and not (
            math.isfinite(self.m_per_px_row) and 0.001 <= self.m_per_px_row <= 1000
        ):
            raise ValueError(f"World.m_per_px_row must be in [0.001, 1000] m or None, got {self.m_per_px_row}")
        if not math.isfinite(self.heading_deg):
            raise ValueError(f"World.heading_deg must be finite, got {self.heading_deg}")
        if not (math.isfinite(self.ground_alt_amsl_m) and -500 <= self.ground_alt_amsl_m <= 9000):
            raise ValueError(
                f"World.ground_alt_amsl_m must be in [-500, 9000] m, got {self.ground_alt_amsl_m}"
            )
        img.setflags(write=False)
        lab.setflags(write=False)
        self.image_bgr, self.labels = img, lab
        if self.elevation_m is not None:
            el = np.ascontiguousarray(self.elevation_m, dtype=np.float32)
            if el.shape != (h, w):
                raise ValueError(f"World.elevation_m must be ({h}, {w}), got {el.shape}")
            if not np.isfinite(el).all():
                raise ValueError("World.elevation_m must be finite everywhere (fill nodata first)")
            el.setflags(write=False)
            self.elevation_m = el
        objs, self.objects = list(self.objects), []
        for o in objs:
            self.add_object(o)
        self.version = 0

    # -- geometry -------------------------------------------------------------------------
    @property
    def width_px(self) -> int:
        return int(self.image_bgr.shape[1])

    @property
    def height_px(self) -> int:
        return int(self.image_bgr.shape[0])

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the raster, m."""
        return (self.width_px * self.m_per_px, self.height_px * self.m_per_px)

    @property
    def centre_px(self) -> tuple[float, float]:
        return ((self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)

    @property
    def m_per_px_y(self) -> float:
        """Row spacing, m (``m_per_px_row`` or, for square pixels, ``m_per_px``)."""
        return self.m_per_px if self.m_per_px_row is None else self.m_per_px_row

    def px_from_ned_matrix(self) -> F64:
        """2x3 affine ``[col, row]^T = A @ [n_m, e_m, 1]^T`` (local NED about the origin)."""
        h = math.radians(self.heading_deg)
        ch, sh = math.cos(h), math.sin(h)
        sx, sy = 1.0 / self.m_per_px, 1.0 / self.m_per_px_y
        cx, cy = self.centre_px
        return np.array([[-sh * sx, ch * sx, cx], [-ch * sy, -sh * sy, cy]], dtype=np.float64)

    def ned_to_px(self, n_m: npt.ArrayLike, e_m: npt.ArrayLike) -> tuple[Any, Any]:
        """World pixel (col, row) of local NED offsets (m) about the origin."""
        a = self.px_from_ned_matrix()
        n, e = np.asarray(n_m, dtype=np.float64), np.asarray(e_m, dtype=np.float64)
        return a[0, 0] * n + a[0, 1] * e + a[0, 2], a[1, 0] * n + a[1, 1] * e + a[1, 2]

    def px_to_ned(self, col: npt.ArrayLike, row: npt.ArrayLike) -> tuple[Any, Any]:
        """Local (north, east) m about the origin of world pixel (col, row)."""
        h = math.radians(self.heading_deg)
        cx, cy = self.centre_px
        r = (np.asarray(col, dtype=np.float64) - cx) * self.m_per_px
        u = (cy - np.asarray(row, dtype=np.float64)) * self.m_per_px_y
        return u * math.cos(h) - r * math.sin(h), u * math.sin(h) + r * math.cos(h)

    def latlon_to_ned(self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike) -> tuple[Any, Any]:
        n, e, _ = pymap3d.geodetic2ned(
            lat_deg, lon_deg, self.ground_alt_amsl_m,
            self.origin_lat_deg, self.origin_lon_deg, self.ground_alt_amsl_m,
        )
        return n, e

    def ned_to_latlon(self, n_m: npt.ArrayLike, e_m: npt.ArrayLike) -> tuple[Any, Any]:
        lat, lon, _ = pymap3d.ned2geodetic(
            n_m, e_m, 0.0, self.origin_lat_deg, self.origin_lon_deg, self.ground_alt_amsl_m
        )
        return lat, lon

    def latlon_to_px(self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike) -> tuple[Any, Any]:
        """World pixel (col, row) (float) of a geodetic position."""
        n, e = self.latlon_to_ned(lat_deg, lon_deg)
        return self.ned_to_px(n, e)

    def px_to_latlon(self, col: npt.ArrayLike, row: npt.ArrayLike) -> tuple[Any, Any]:
        """Geodetic (lat_deg, lon_deg) of world pixel (col, row)."""
        n, e = self.px_to_ned(col, row)
        return self.ned_to_latlon(n, e)

    def contains_px(self, col: float, row: float) -> bool:
        return -0.5 <= col < self.width_px - 0.5 and -0.5 <= row < self.height_px - 0.5

    # -- ground truth ---------------------------------------------------------------------
    def label_at(self, lat_deg: float, lon_deg: float, t_s: float | None = None) -> int:
        """Coarse class at a position (nearest pixel); 255 off the world. With ``t_s`` the
        dynamic objects present at that time cover the static labels (``None``: static only)."""
        n, e = self.latlon_to_ned(lat_deg, lon_deg)
        if t_s is not None:
            hit = self._object_label_at(float(n), float(e), t_s)
            if hit is not None:
                return hit
        col, row = self.ned_to_px(n, e)
        ci, ri = int(np.floor(float(col) + 0.5)), int(np.floor(float(row) + 0.5))
        if 0 <= ci < self.width_px and 0 <= ri < self.height_px:
            return int(self.labels[ri, ci])
        return UNLABELED

    def _object_label_at(self, n: float, e: float, t_s: float) -> int | None:
        found: int | None = None
        for p in self.objects_at(t_s):
            length, width = p.obj.length_width_m
            dn, de = n - p.n_m, e - p.e_m
            if p.obj.kind == "person":
                inside = dn * dn + de * de <= (width / 2) ** 2
            else:
                ch, sh = math.cos(p.heading_rad), math.sin(p.heading_rad)
                along, across = dn * ch + de * sh, -dn * sh + de * ch
                inside = abs(along) <= length / 2 and abs(across) <= width / 2
            if inside:
                found = p.obj.label  # later objects are drawn on top
        return found

    def elevation_at(self, lat_deg: float, lon_deg: float) -> float:
        """Surface altitude AMSL (m), bilinear in ``elevation_m``; the flat datum
        ``ground_alt_amsl_m`` where there is no elevation or off the raster."""
        if self.elevation_m is None:
            return self.ground_alt_amsl_m
        col, row = self.latlon_to_px(lat_deg, lon_deg)
        col, row = float(col), float(row)
        if not (0 <= col <= self.width_px - 1 and 0 <= row <= self.height_px - 1):
            return self.ground_alt_amsl_m
        c0, r0 = min(int(col), self.width_px - 2), min(int(row), self.height_px - 2)
        fc, fr = col - c0, row - r0
        q = self.elevation_m[r0 : r0 + 2, c0 : c0 + 2].astype(np.float64)
        top = q[0, 0] * (1 - fc) + q[0, 1] * fc
        bot = q[1, 0] * (1 - fc) + q[1, 1] * fc
        return self.ground_alt_amsl_m + float(top * (1 - fr) + bot * fr)

    def labels_in_footprint(
        self,
        lat_deg: float,
        lon_deg: float,
        length_m: float,
        width_m: float,
        heading_deg: float = 0.0,
        t_s: float | None = None,
    ) -> FootprintLabels:
        """Label counts inside a ground rectangle centred at (lat, lon), ``length_m`` along
        ``heading_deg`` (from north) by ``width_m`` across; dynamic objects at ``t_s``."""
        if not (length_m > 0 and width_m > 0):
            raise ValueError(f"footprint length_m/width_m must be > 0, got {length_m}, {width_m}")
        n0, e0 = self.latlon_to_ned(lat_deg, lon_deg)
        hd = math.radians(heading_deg)
        f = np.array([math.cos(hd), math.sin(hd)])
        s = np.array([-math.sin(hd), math.cos(hd)])
        corners = [
            np.array([float(n0), float(e0)]) + a * length_m / 2 * f + b * width_m / 2 * s
            for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))
        ]
        cols, rows = self.ned_to_px([c[0] for c in corners], [c[1] for c in corners])
        x0, y0 = int(np.floor(cols.min())) - 1, int(np.floor(rows.min())) - 1
        x1, y1 = int(np.ceil(cols.max())) + 2, int(np.ceil(rows.max())) + 2
        crop = np.full((y1 - y0, x1 - x0), UNLABELED, np.uint8)
        sx0, sy0 = max(x0, 0), max(y0, 0)
        sx1, sy1 = min(x1, self.width_px), min(y1, self.height_px)
        if sx1 > sx0 and sy1 > sy0:
            crop[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = self.labels[sy0:sy1, sx0:sx1]
        if t_s is not None:
            self.draw_objects(None, crop, t_s, origin_px=(x0, y0))
        # pixel centres inside the rectangle (half-open, so tilings count each pixel once)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        pn, pe = self.px_to_ned(xx, yy)
        dn, de = pn - float(n0), pe - float(e0)
        along = dn * f[0] + de * f[1]
        across = dn * s[0] + de * s[1]
        eps = 1e-9
        inside = (
            (along >= -length_m / 2 - eps) & (along < length_m / 2 - eps)
            & (across >= -width_m / 2 - eps) & (across < width_m / 2 - eps)
        )
        vals = crop[inside]
        if vals.size == 0:  # sub-pixel footprint: the centre pixel
            vals = np.array([self.label_at(lat_deg, lon_deg, t_s)], np.uint8)
        bc = np.bincount(vals, minlength=256)
        counts = {int(k): int(bc[k]) for k in np.flatnonzero(bc)}
        safe = sum(v for k, v in counts.items() if k in SAFE_CLASSES)
        return FootprintLabels(counts, int(vals.size), safe / vals.size)

    # -- dynamic objects ------------------------------------------------------------------
    def add_object(self, obj: MovingObject) -> None:
        """Add a dynamic object (e.g. a person walking into a landing site at ``t_start_s``)."""
        n, e = self.latlon_to_ned(obj.lat0_deg, obj.lon0_deg)
        self.objects.append(obj)
        self._obj_ne.append((float(n), float(e)))
        self.version += 1

    def objects_at(self, t_s: float) -> list[ObjectPose]:
        """Poses of the objects present at ``t_s`` (simulation seconds)."""
        out = []
        for obj, (n0, e0) in zip(self.objects, self._obj_ne, strict=True):
            if not obj.active(t_s):
                continue
            dt = 0.0 if math.isinf(obj.t_start_s) else t_s - obj.t_start_s
            vn, ve = obj.vel_ne_mps
            out.append(ObjectPose(obj, n0 + vn * dt, e0 + ve * dt, obj.heading_rad()))
        return out

    def draw_objects(
        self,
        image: U8 | None,
        labels: U8 | None,
        t_s: float,
        level: int = 0,
        origin_px: tuple[int, int] = (0, 0),
    ) -> list[tuple[int, int, int, int]]:
        """Draw the objects present at ``t_s`` into arrays whose pixel (0, 0) is world pixel
        ``origin_px`` of pyramid ``level`` (scale 2**-level). Returns the touched rectangles
        ``(x0, y0, x1, y1)`` in array pixels (clipped)."""
        rects: list[tuple[int, int, int, int]] = []
        arr = image if image is not None else labels
        if arr is None:
            return rects
        ah, aw = arr.shape[:2]
        sc = 2.0**-level
        a = self.px_from_ned_matrix()
        for p in self.objects_at(t_s):
            length, width = p.obj.length_width_m
            col, row = self.ned_to_px(p.n_m, p.e_m)
            cx, cy = float(col) * sc - origin_px[0], float(row) * sc - origin_px[1]
            rad = max(length, width) / self.m_per_px * sc
            if cx + rad < 0 or cy + rad < 0 or cx - rad > aw or cy - rad > ah:
                continue
            # nose and right unit vectors in array pixels
            fn, fe = math.cos(p.heading_rad), math.sin(p.heading_rad)
            fvec = np.array([a[0, 0] * fn + a[0, 1] * fe, a[1, 0] * fn + a[1, 1] * fe]) * sc
            svec = np.array([a[0, 0] * -fe + a[0, 1] * fn, a[1, 0] * -fe + a[1, 1] * fn]) * sc
            ctr = np.array([cx, cy])
            if p.obj.kind == "vehicle":
                body = _rect(ctr, fvec, svec, length, width)
                if labels is not None:
                    cv2.fillConvexPoly(labels, body, VEHICLE, cv2.LINE_8, _SHIFT)
                if image is not None:
                    col_bgr = tuple(int(c) for c in p.obj.color_bgr)
                    cv2.fillConvexPoly(image, body, col_bgr, cv2.LINE_8, _SHIFT)
                    glass = _rect(ctr + fvec * length * 0.18, fvec, svec, length * 0.2, width * 0.8)
                    cv2.fillConvexPoly(image, glass, (35, 30, 30), cv2.LINE_8, _SHIFT)
                    rear = _rect(ctr - fvec * length * 0.3, fvec, svec, length * 0.1, width * 0.75)
                    cv2.fillConvexPoly(image, rear, (45, 40, 40), cv2.LINE_8, _SHIFT)
            else:
                r_px = width / 2 / self.m_per_px * sc
                c_fix = tuple(int(v) for v in np.round(ctr * _ONE))
                r_fix = max(1, int(round(r_px * _ONE)))
                if labels is not None:
                    cv2.circle(labels, c_fix, r_fix, PERSON, -1, cv2.LINE_8, _SHIFT)  # type: ignore[call-overload]
                if image is not None:
                    col_bgr = tuple(int(c) for c in p.obj.color_bgr)
                    cv2.circle(image, c_fix, r_fix, col_bgr, -1, cv2.LINE_8, _SHIFT)  # type: ignore[call-overload]
                    cv2.circle(image, c_fix, max(1, r_fix // 2), (40, 50, 60), -1, cv2.LINE_8, _SHIFT)  # type: ignore[call-overload]
            x0, y0 = max(0, int(cx - rad) - 2), max(0, int(cy - rad) - 2)
            x1, y1 = min(aw, int(cx + rad) + 3), min(ah, int(cy + rad) + 3)
            if x1 > x0 and y1 > y0:
                rects.append((x0, y0, x1, y1))
        return rects

    # -- derived rasters ------------------------------------------------------------------
    @property
    def max_pyramid_level(self) -> int:
        """Deepest pyramid level kept (the smallest level is at least 8 px on a side)."""
        return max(0, int(math.floor(math.log2(min(self.width_px, self.height_px) / 8))))

    def pyramid_level(self, level: int) -> U8:
        """Image at pyramid ``level`` in [0, max_pyramid_level] (cv2.pyrDown ``level`` times;
        pixel i of level L is centred on level-0 pixel ``i * 2**L``). Cached."""
        if not 0 <= level <= self.max_pyramid_level:
            raise ValueError(f"pyramid level must be in [0, {self.max_pyramid_level}], got {level}")
        if level == 0:
            return self.image_bgr
        if not self._pyramid:
            self._pyramid.append(self.image_bgr)
        while len(self._pyramid) <= level:
            nxt: U8 = np.asarray(cv2.pyrDown(self._pyramid[-1]), dtype=np.uint8)
            nxt.setflags(write=False)
            self._pyramid.append(nxt)
        return self._pyramid[level]

    def with_origin(
        self, lat_deg: float, lon_deg: float, ground_alt_amsl_m: float | None = None
    ) -> World:
        """The same raster moved to a new centre (arrays shared, objects moved along)."""
        alt = self.ground_alt_amsl_m if ground_alt_amsl_m is None else ground_alt_amsl_m
        moved = replace(
            self, origin_lat_deg=lat_deg, origin_lon_deg=lon_deg, ground_alt_amsl_m=alt, objects=[]
        )
        for obj, (n, e) in zip(self.objects, self._obj_ne, strict=True):
            la, lo = moved.ned_to_latlon(n, e)
            moved.add_object(replace(obj, lat0_deg=float(la), lon0_deg=float(lo)))
        return moved


def _rect(ctr: F64, fvec: F64, svec: F64, length: float, width: float) -> npt.NDArray[np.int32]:
    """Fixed-point corners of an oriented rectangle (fvec/svec: pixels per metre)."""
    pts = [ctr + a * length / 2 * fvec + b * width / 2 * svec for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    return np.round(np.array(pts) * _ONE).astype(np.int32)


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


def _poly_px(pts_m: npt.ArrayLike, s: float) -> npt.NDArray[np.int32]:
    return np.round(np.asarray(pts_m, dtype=np.float64) * s * _ONE).astype(np.int32)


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


def _draw_details(
    image: U8, labels: U8, rng: np.random.Generator, s: float,
    furrows: list[tuple[F64, float]], roads: list[tuple[F64, F64]],
    buildings: list[tuple[F64, float, float, tuple[int, int, int]]],
    trees: list[tuple[float, float, float, float]],
    cars: list[tuple[F64, float, tuple[int, int, int]]],
    people: list[tuple[float, float, tuple[int, int, int]]],
    p: WorldGenParams, wm: float, hm: float, heading_deg: float = 0.0,
) -> None:
    h, w = labels.shape
    # furrows: darker parallel stripes every 0.8 m, only on the field's soil pixels
    for rect, ang in furrows:
        pts = rect * s
        x0, y0 = np.clip(np.floor(pts.min(0)).astype(int), 0, [w, h])
        x1, y1 = np.clip(np.ceil(pts.max(0)).astype(int), 0, [w, h])
        if x1 <= x0 or y1 <= y0:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        phase = (-(xx / s) * math.sin(ang) + (yy / s) * math.cos(ang)) / 0.8
        stripe = (np.sin(2 * np.pi * phase) * 14).astype(np.int16)
        sub16 = image[y0:y1, x0:x1].astype(np.int16)
        m = labels[y0:y1, x0:x1] == BARE_SOIL
        sub16[m] += stripe[m][:, None]
        image[y0:y1, x0:x1] = np.clip(sub16, 0, 255).astype(np.uint8)
    # lane markings: dashed centre line, solid edge lines (only over road pixels)
    mark = np.zeros((h, w), np.uint8)
    for pt, d in roads:
        nrm = np.array([-d[1], d[0]])
        far = 2 * (wm + hm)
        for off in (-(p.road_width_m / 2 - 0.35), p.road_width_m / 2 - 0.35):
            a_m, b_m = pt + nrm * off - d * far, pt + nrm * off + d * far
            cv2.line(mark, tuple(int(v) for v in _poly_px([a_m], s)[0]),
                     tuple(int(v) for v in _poly_px([b_m], s)[0]), 1,
                     max(1, int(round(0.15 * s))), cv2.LINE_8, _SHIFT)
        for k in np.arange(-far, far, 9.0):
            a_m, b_m = pt + d * k, pt + d * (k + 3.0)
            cv2.line(mark, tuple(int(v) for v in _poly_px([a_m], s)[0]),
                     tuple(int(v) for v in _poly_px([b_m], s)[0]), 1,
                     max(1, int(round(0.15 * s))), cv2.LINE_8, _SHIFT)
    mm = (mark > 0) & (labels == ROAD)
    image[mm] = (np.array([215, 220, 222], np.int16) + rng.integers(-12, 12, (int(mm.sum()), 1))).clip(0, 255)
    # roofs: two shaded halves along the ridge, ridge line, dark outline
    for rect, ang, _ht, col in buildings:
        ctr = rect.mean(0)
        f = np.array([math.cos(ang), math.sin(ang)])
        length = float(np.linalg.norm(rect[0] - rect[3]))
        width = float(np.linalg.norm(rect[0] - rect[1]))
        rv = np.array([-f[1], f[0]])
        half1 = np.array([ctr + a * length / 2 * f + b * width / 2 * rv for a, b in ((1, 0), (1, 1), (-1, 1), (-1, 0))])
        half2 = np.array([ctr + a * length / 2 * f + b * width / 2 * rv for a, b in ((1, 0), (1, -1), (-1, -1), (-1, 0))])
        bx0, by0 = np.floor(rect.min(0) * s).astype(int) - 2
        bx1, by1 = np.ceil(rect.max(0) * s).astype(int) + 3
        bx0, by0, bx1, by1 = max(bx0, 0), max(by0, 0), min(bx1, w), min(by1, h)
        sub = image[by0:by1, bx0:bx1]
        roof = sub.copy()
        o_m = np.array([bx0, by0]) / s
        c1 = tuple(int(min(255, v * 1.12)) for v in col)
        c2 = tuple(int(v * 0.78) for v in col)
        cv2.fillConvexPoly(roof, _poly_px(half1 - o_m, s), c1, cv2.LINE_8, _SHIFT)
        cv2.fillConvexPoly(roof, _poly_px(half2 - o_m, s), c2, cv2.LINE_8, _SHIFT)
        # roof tiles: fine stripes along the slope
        yy, xx = np.mgrid[by0:by1, bx0:bx1]
        along = (xx / s) * f[0] + (yy / s) * f[1]
        tiles = (np.sin(2 * np.pi * along / 0.35) * 6).astype(np.int16)
        roof = np.clip(roof.astype(np.int16) + tiles[:, :, None], 0, 255).astype(np.uint8)
        rl = (ctr - f * length / 2 - o_m, ctr + f * length / 2 - o_m)
        cv2.line(roof, tuple(int(v) for v in _poly_px([rl[0]], s)[0]),
                 tuple(int(v) for v in _poly_px([rl[1]], s)[0]), tuple(int(v * 0.55) for v in col),
                 max(1, int(round(0.2 * s))), cv2.LINE_8, _SHIFT)
        cv2.polylines(roof, [_poly_px(rect - o_m, s)], True, (45, 45, 50), max(1, int(round(0.25 * s))),
                      cv2.LINE_8, _SHIFT)
        m = labels[by0:by1, bx0:bx1] == BUILDING
        sub[m] = roof[m]
    # tree crowns: per-tree tint and radial shading (lit toward the sun, dark at the rim)
    az = math.radians(p.sun_azimuth_deg - heading_deg)  # sun bearing relative to image up
    for x, y, r, _ht in trees:
        x0, x1 = max(0, int((x - r) * s) - 1), min(w, int((x + r) * s) + 2)
        y0, y1 = max(0, int((y - r) * s) - 1), min(h, int((y + r) * s) + 2)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        dx, dy = (xx / s - x) / r, (yy / s - y) / r
        d2 = dx * dx + dy * dy
        lit = dx * math.sin(az) - dy * math.cos(az)  # toward the sun in image axes
        shade = (18 * lit - 30 * d2 + rng.uniform(-10, 10)).astype(np.int16)
        m = (labels[y0:y1, x0:x1] == TREES) & (d2 <= 1.0)
        sub = image[y0:y1, x0:x1].astype(np.int16)
        sub[m] += shade[m][:, None]
        image[y0:y1, x0:x1] = np.clip(sub, 0, 255).astype(np.uint8)
    # cars and people
    for rect, ang, col in cars:
        f = np.array([math.cos(ang), math.sin(ang)])
        rv = np.array([-f[1], f[0]])
        ctr = rect.mean(0)
        cv2.fillConvexPoly(image, _poly_px(rect, s), col, cv2.LINE_8, _SHIFT)
        glass = np.array([ctr + f * 4.5 * (0.18 + a * 0.1) + rv * 1.8 * b * 0.4 for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
        cv2.fillConvexPoly(image, _poly_px(glass, s), (35, 30, 30), cv2.LINE_8, _SHIFT)
    for x, y, col in people:
        ctr = tuple(int(v) for v in _poly_px([(x, y)], s)[0])
        cv2.circle(image, ctr, int(0.25 * s * _ONE), col, -1, cv2.LINE_8, _SHIFT)  # type: ignore[call-overload]
        cv2.circle(image, ctr, max(1, int(0.11 * s * _ONE)), (40, 50, 60), -1, cv2.LINE_8, _SHIFT)  # type: ignore[call-overload]


def _cast_shadows(
    image: U8, labels: U8, s: float,
    buildings: list[tuple[F64, float, float, tuple[int, int, int]]],
    trees: list[tuple[float, float, float, float]],
    p: WorldGenParams, heading_deg: float,
) -> None:
    """Darken the ground in the shadows of buildings and trees (roofs/crowns are lit)."""
    h, w = labels.shape
    shadow = np.zeros((h, w), np.uint8)
    # shadow direction: away from the sun; NE -> image (x right, y down) for this heading
    az = math.radians(p.sun_azimuth_deg + 180.0)
    hd = math.radians(heading_deg)
    dn, de = math.cos(az), math.sin(az)
    sx = -dn * math.sin(hd) + de * math.cos(hd)
    sy = -(dn * math.cos(hd) + de * math.sin(hd))
    k = 1.0 / math.tan(math.radians(p.sun_elevation_deg))
    for rect, _ang, ht, _c in buildings:
        pts = np.vstack((rect, rect + np.array([sx, sy]) * ht * k))
        hull = cv2.convexHull(_poly_px(pts, s))
        cv2.fillConvexPoly(shadow, hull, 1, cv2.LINE_8, _SHIFT)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    for x, y, r, ht in trees:
        circ = np.stack((x + r * np.cos(ang), y + r * np.sin(ang)), axis=1)
        off = np.array([sx, sy]) * ht * 0.7 * k
        pts = np.vstack((circ + off * 0.3, circ + off))
        cv2.fillConvexPoly(shadow, cv2.convexHull(_poly_px(pts, s)), 1, cv2.LINE_8, _SHIFT)
    ys, xs = np.nonzero(shadow)
    if ys.size:
        lab = labels[ys, xs]
        keep = (lab != BUILDING) & (lab != TREES)
        ys, xs = ys[keep], xs[keep]
        image[ys, xs] = (image[ys, xs].astype(np.uint16) * 140 // 256).astype(np.uint8)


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


# =========================================================================================
# Loading and saving
# =========================================================================================

SIDECAR_NAME = "world.yaml"


def save_world(world: World, directory: str | Path) -> Path:
    """Write ``image.png``, ``labels.png``, optional ``elevation.npy`` and the sidecar
    ``world.yaml`` into ``directory``; returns the sidecar path (``load_world`` reads it)."""
    import yaml

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(d / "image.png"), world.image_bgr):
        raise OSError(f"save_world: could not write {d / 'image.png'}")
    cv2.imwrite(str(d / "labels.png"), world.labels)
    meta: dict[str, Any] = {
        "image": "image.png",
        "labels": "labels.png",
        "origin_lat_deg": float(world.origin_lat_deg),
        "origin_lon_deg": float(world.origin_lon_deg),
        "origin": "image centre",
        "m_per_px": float(world.m_per_px),
        "m_per_px_row": None if world.m_per_px_row is None else float(world.m_per_px_row),
        "heading_deg": float(world.heading_deg),
        "ground_alt_amsl_m": float(world.ground_alt_amsl_m),
        "classes": {int(k): str(v) for k, v in world.classes.items()},
        "name": world.name,
    }
    if world.elevation_m is not None:
        np.save(d / "elevation.npy", world.elevation_m)
        meta["elevation"] = "elevation.npy"
        meta["elevation_reference"] = "metres above ground_alt_amsl_m"
    meta["objects"] = [
        {
            "kind": o.kind, "lat0_deg": o.lat0_deg, "lon0_deg": o.lon0_deg,
            "vel_ne_mps": list(o.vel_ne_mps), "t_start_s": o.t_start_s, "t_end_s": o.t_end_s,
            "size_m": list(o.size_m) if o.size_m else None, "heading_deg": o.heading_deg,
            "color_bgr": list(o.color_bgr),
        }
        for o in world.objects
    ]
    path = d / SIDECAR_NAME
    path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return path


def _read_raster(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> npt.NDArray[Any]:
    if path.suffix.lower() == ".npy":
        return np.asarray(np.load(path))
    arr = cv2.imread(str(path), flags)
    if arr is None:
        try:
            import rasterio

            with rasterio.open(path) as ds:
                data = ds.read()
            arr = data[0] if data.shape[0] == 1 else np.moveaxis(data[:3][::-1], 0, -1)
        except Exception as exc:  # noqa: BLE001 - reported with the path
            raise OSError(f"cannot read raster {path}: {exc}") from exc
    return np.asarray(arr)


def load_world(path: str | Path) -> World:
    """Load a world: a directory holding ``world.yaml``, a sidecar ``.yaml`` itself, an image
    with a same-stem ``.yaml`` beside it, or a bare GeoTIFF (:func:`load_geotiff`).

    Sidecar keys: image, origin_lat_deg, origin_lon_deg (image centre), m_per_px; optional
    labels (uint8 class-id PNG), elevation (.npy/.tif, m above ground_alt_amsl_m),
    heading_deg, ground_alt_amsl_m, classes {id: name}, objects (MovingObject fields).
    """
    import yaml

    p = Path(path)
    if p.is_dir():
        p = p / SIDECAR_NAME
    if p.suffix.lower() not in (".yaml", ".yml"):
        side = p.with_suffix(".yaml")
        if side.exists():
            p = side
        elif p.suffix.lower() in (".tif", ".tiff"):
            return load_geotiff(p)
        else:
            raise FileNotFoundError(f"load_world: no sidecar {side} for image {path}")
    if not p.exists():
        raise FileNotFoundError(f"load_world: {p} not found")
    meta = yaml.safe_load(p.read_text()) or {}
    missing = [k for k in ("image", "origin_lat_deg", "origin_lon_deg", "m_per_px") if k not in meta]
    if missing:
        raise ValueError(f"load_world: sidecar {p} lacks {missing}")
    base = p.parent
    img = _read_raster(base / meta["image"], cv2.IMREAD_COLOR)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = np.ascontiguousarray(img[:, :, :3]).astype(np.uint8)
    if meta.get("labels"):
        lab = _read_raster(base / meta["labels"], cv2.IMREAD_GRAYSCALE).astype(np.uint8)
    else:
        lab = np.full(img.shape[:2], UNLABELED, np.uint8)
    elev = None
    if meta.get("elevation"):
        elev = _read_raster(base / meta["elevation"]).astype(np.float32)
    classes = {int(k): str(v) for k, v in (meta.get("classes") or COARSE_CLASSES).items()}
    objs = [
        MovingObject(
            o["kind"], float(o["lat0_deg"]), float(o["lon0_deg"]), tuple(o.get("vel_ne_mps", (0, 0))),
            float(o.get("t_start_s", -math.inf)), float(o.get("t_end_s", math.inf)),
            tuple(o["size_m"]) if o.get("size_m") else None, o.get("heading_deg"),
            tuple(o.get("color_bgr", (40, 40, 200))),
        )
        for o in meta.get("objects") or []
    ]
    return World(
        image_bgr=img, labels=lab, origin_lat_deg=float(meta["origin_lat_deg"]),
        origin_lon_deg=float(meta["origin_lon_deg"]), m_per_px=float(meta["m_per_px"]),
        heading_deg=float(meta.get("heading_deg", 0.0)),
        ground_alt_amsl_m=float(meta.get("ground_alt_amsl_m", 0.0)), elevation_m=elev,
        classes=classes, objects=objs, name=str(meta.get("name", p.parent.name)),
        m_per_px_row=None if meta.get("m_per_px_row") is None else float(meta["m_per_px_row"]),
    )


def _georef(ds: Any) -> tuple[float, float, float, float, float | None]:
    """(lat, lon of the centre pixel, heading_deg, m_per_px, m_per_px_row or None) of an open
    rasterio dataset: the centre and steps along both raster axes go to WGS84 with
    ``rasterio.warp.transform`` and to local NED with pymap3d."""
    from rasterio.warp import transform as warp_transform

    if ds.crs is None:
        raise ValueError(f"{ds.name} has no CRS (not georeferenced)")
    h, w, tr = ds.height, ds.width, ds.transform
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    k = min(10.0, max(1.0, min(w, h) / 4))
    # pixel centres: (col + 0.5, row + 0.5) in the GDAL transform's corner convention
    cols = np.array([cx, cx, cx + k]) + 0.5
    rows = np.array([cy, cy - k, cy]) + 0.5
    xs, ys = tr @ (cols, rows)
    lons, lats = warp_transform(ds.crs, "EPSG:4326", list(xs), list(ys))
    n, e, _ = pymap3d.geodetic2ned(np.array(lats), np.array(lons), 0.0, lats[0], lons[0], 0.0)
    up_n, up_e = n[1] / k, e[1] / k
    rt_n, rt_e = n[2] / k, e[2] / k
    heading = math.degrees(math.atan2(up_e, up_n))
    mx, my = math.hypot(rt_n, rt_e), math.hypot(up_n, up_e)
    return float(lats[0]), float(lons[0]), heading, mx, None if abs(my / mx - 1) < 1e-9 else my


def load_dem(
    path: str | Path, ground_alt_amsl_m: float | None = None, buildings_geojson: str | Path | None = None
) -> World:
    """A DSM/DTM GeoTIFF (float, nodata filled with the minimum) as a :class:`World` with
    ``elevation_m`` = DEM - ``ground_alt_amsl_m`` (default: the DEM minimum), a grey hillshade
    image and labels 255 (or 5 inside the footprints of ``buildings_geojson``, any CRS the
    GeoJSON declares or WGS84)."""
    import rasterio

    p = Path(path)
    with rasterio.open(p) as ds:
        lat, lon, heading, mx, my = _georef(ds)
        dem = ds.read(1).astype(np.float64)
        nodata, tr, crs = ds.nodata, ds.transform, ds.crs
    bad = ~np.isfinite(dem) | ((dem == nodata) if nodata is not None else False)
    if bad.all():
        raise ValueError(f"load_dem: {p} has no valid cells")
    dem[bad] = dem[~bad].min()
    base = float(dem.min()) if ground_alt_amsl_m is None else float(ground_alt_amsl_m)
    gy, gx = np.gradient(dem, my or mx, mx)
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, gy)
    shade = np.cos(slope) * math.sin(math.radians(45)) + np.sin(slope) * math.cos(math.radians(45)) * np.cos(aspect - math.radians(315))
    grey = np.clip(shade * 200 + 30, 0, 255).astype(np.uint8)
    img = np.repeat(grey[:, :, None], 3, axis=2)
    lab = np.full(dem.shape, UNLABELED, np.uint8)
    if buildings_geojson is not None:
        import json

        from rasterio.features import rasterize
        from rasterio.warp import transform_geom

        gj = json.loads(Path(buildings_geojson).read_text())
        src_crs = (gj.get("crs") or {}).get("properties", {}).get("name", "EPSG:4326")
        geoms = [transform_geom(src_crs, crs, f["geometry"]) for f in gj.get("features", []) if f.get("geometry")]
        if geoms:
            mask = rasterize(geoms, out_shape=dem.shape, transform=tr, fill=0, default_value=1, dtype="uint8")
            lab[mask > 0] = BUILDING
    return World(
        image_bgr=img, labels=lab, origin_lat_deg=lat, origin_lon_deg=lon, m_per_px=mx,
        heading_deg=heading, ground_alt_amsl_m=base, elevation_m=(dem - base).astype(np.float32),
        name=p.stem, m_per_px_row=my,
    )


def open_world(spec: str) -> World:
    """A world from a CLI-style spec: ``generated[:SEED]`` (the procedural world) or a path
    accepted by :func:`load_world` (directory, sidecar YAML, image with sidecar, GeoTIFF)."""
    if spec == "generated" or spec.startswith("generated:"):
        seed_s = spec.partition(":")[2] or "0"
        try:
            seed = int(seed_s)
        except ValueError:
            raise ValueError(f"open_world: seed must be an integer, got {seed_s!r} in {spec!r}") from None
        return generate_world(seed)
    return load_world(spec)


def load_geotiff(
    path: str | Path,
    labels_path: str | Path | None = None,
    label_map: Mapping[int, int] | None = None,
    ground_alt_amsl_m: float = 0.0,
) -> World:
    """A georeferenced orthophoto (any projected/geographic CRS) as a :class:`World`.

    The CRS/transform are read with rasterio; the centre pixel and steps along the raster
    axes are transformed to WGS84 (``rasterio.warp.transform``) and then to local NED
    (pymap3d) to get ``heading_deg`` (grid convergence included), ``m_per_px`` (columns) and
    ``m_per_px_row`` (rows) as true ground distances (Mercator scale accounted for). The grid
    is then treated as affine about the centre (projection curvature over the tile ignored).
    Alpha 0 / nodata pixels get label 255. ``labels_path``: optional mask on the same grid,
    values mapped through ``label_map`` (unmapped values -> 255).
    """
    import rasterio

    p = Path(path)
    with rasterio.open(p) as ds:
        lat0, lon0, heading, m_per_px, m_per_px_row = _georef(ds)
        data = ds.read()
        nodata = ds.nodata
        h, w = ds.height, ds.width
        interp = list(ds.colorinterp)
    if data.dtype != np.uint8:
        lo, hi = np.percentile(data[:3], (1, 99))
        data = np.clip((data.astype(np.float64) - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
    if data.shape[0] >= 3:
        img = np.ascontiguousarray(np.moveaxis(data[:3][::-1], 0, -1))
    else:
        img = np.ascontiguousarray(np.repeat(data[0][:, :, None], 3, axis=2))
    invalid = np.zeros((h, w), bool)
    if rasterio.enums.ColorInterp.alpha in interp:
        invalid |= data[interp.index(rasterio.enums.ColorInterp.alpha)] == 0
    elif nodata is not None:
        invalid |= (data[: min(3, data.shape[0])] == nodata).all(axis=0)
    if labels_path is not None:
        raw = _read_raster(Path(labels_path), cv2.IMREAD_UNCHANGED)
        if raw.ndim == 3:
            raw = raw[:, :, 0]
        lab = _map_labels(raw, label_map)
    else:
        lab = np.full((h, w), UNLABELED, np.uint8)
    lab[invalid] = UNLABELED
    return World(
        image_bgr=img, labels=lab, origin_lat_deg=lat0, origin_lon_deg=lon0,
        m_per_px=m_per_px, heading_deg=heading, ground_alt_amsl_m=ground_alt_amsl_m,
        name=p.stem, m_per_px_row=m_per_px_row,
    )


def _map_labels(raw: npt.NDArray[Any], label_map: Mapping[int, int] | None) -> U8:
    if label_map is None:
        return np.asarray(raw, dtype=np.uint8).copy()
    lut = np.full(256, UNLABELED, np.uint8)
    for src, dst in label_map.items():
        lut[int(src)] = int(dst)
    return lut[np.asarray(raw, dtype=np.uint8)]


def load_labelled_tile(
    image_path: str | Path,
    mask_path: str | Path | None,
    origin_lat_deg: float,
    origin_lon_deg: float,
    m_per_px: float = 1.0,
    heading_deg: float = 0.0,
    ground_alt_amsl_m: float = 0.0,
    label_map: Mapping[int, int] | None = None,
) -> World:
    """A non-georeferenced labelled tile (e.g. the Dubai images + ``masks_coarse``) placed at
    the given origin (image centre) and scale (~1 m/px for Dubai; the GSD is undocumented)."""
    img = _read_raster(Path(image_path), cv2.IMREAD_COLOR)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = np.ascontiguousarray(img[:, :, :3]).astype(np.uint8)
    if mask_path is not None:
        raw = _read_raster(Path(mask_path), cv2.IMREAD_UNCHANGED)
        if raw.ndim == 3:
            raw = raw[:, :, 0]
        lab = _map_labels(raw, label_map)
        if lab.shape != img.shape[:2]:
            raise ValueError(f"load_labelled_tile: mask {lab.shape} does not match image {img.shape[:2]}")
    else:
        lab = np.full(img.shape[:2], UNLABELED, np.uint8)
    return World(
        image_bgr=img, labels=lab, origin_lat_deg=origin_lat_deg, origin_lon_deg=origin_lon_deg,
        m_per_px=m_per_px, heading_deg=heading_deg, ground_alt_amsl_m=ground_alt_amsl_m,
        name=Path(image_path).stem,
    )
