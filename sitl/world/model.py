"""The world model for the synthetic camera: a georeferenced aerial raster with an exact label mask,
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
