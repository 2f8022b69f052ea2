"""Painting the details of a generated world (split from :mod:`sitl.world.generate`):
furrows, lane markings, roofs, tree crowns, cars and people (:func:`_draw_details`) and the
cast shadows of buildings and trees (:func:`_cast_shadows`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt

from sitl.world.model import _ONE, _SHIFT, BARE_SOIL, BUILDING, F64, ROAD, TREES, U8

if TYPE_CHECKING:
    from sitl.world.generate import WorldGenParams


def _poly_px(pts_m: npt.ArrayLike, s: float) -> npt.NDArray[np.int32]:
    return np.round(np.asarray(pts_m, dtype=np.float64) * s * _ONE).astype(np.int32)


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
