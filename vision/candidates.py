"""Candidate placements of a footprint on the analysis grid (the cascade's geometry stage).

From the acceptance maps (:mod:`vision.acceptance`): the most open feasible pixel per cell,
round-robin over connected candidate regions, the best orientation by boundary margin; plus the
helpers the cascade uses on them (set pixels under a footprint, the analysis-grid downscale,
the ORB + RANSAC homography between consecutive frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from vision.acceptance import footprint_polygon, placement_center
from vision.params import SelectionParams

__all__ = ["Candidate", "analysis_factor", "downscale", "estimate_homography", "polygon_count",
           "polygon_fraction", "sample_candidates"]


@dataclass(slots=True)
class Candidate:
    r: int
    c: int
    k: int
    clearance_px: float
    margin_px: float
    center: tuple[float, float]  # frame px
    polygon: np.ndarray  # (4, 2) frame px
    reasons: list[str]
    rejected: bool = False
    probs: np.ndarray | None = None
    n_alt: int = 0
    surround: float = 0.0
    track_count: int = 0
    relaxed: bool = False
    homogeneity: float = 1.0  # min over the footprint's squares of P(pooled class)
    ring_risk: float = 0.0  # risk from what lies around it (vision.surroundings)
    cell_probs: np.ndarray | None = None  # (C,) cell-model posterior of the footprint


def analysis_factor(width_px: float, params: SelectionParams) -> int:
    return max(1, int(np.floor(width_px / params.analysis_footprint_px)))


def downscale(gray: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return gray
    h, w = gray.shape
    hh, ww = h // k, w // k
    return cv2.resize(gray[: hh * k, : ww * k], (ww, hh), interpolation=cv2.INTER_AREA)


def _block_argmax(value: np.ndarray, cell: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per ``cell x cell`` block, the (row, col, value) of the maximum (value > 0 only)."""
    h, w = value.shape
    nh, nw = -(-h // cell), -(-w // cell)
    pad = np.full((nh * cell, nw * cell), -1.0, np.float32)
    pad[:h, :w] = value
    blocks = pad.reshape(nh, cell, nw, cell).transpose(0, 2, 1, 3).reshape(nh, nw, cell * cell)
    idx = blocks.argmax(axis=2)
    best = np.take_along_axis(blocks, idx[:, :, None], axis=2)[:, :, 0]
    bi, bj = np.nonzero(best > 0)
    rows = bi * cell + idx[bi, bj] // cell
    cols = bj * cell + idx[bi, bj] % cell
    return rows, cols, best[bi, bj]


def estimate_homography(prev: np.ndarray, cur: np.ndarray) -> np.ndarray | None:
    orb = cv2.ORB_create(nfeatures=400)  # type: ignore[attr-defined]
    k1, d1 = orb.detectAndCompute(prev, None)
    k2, d2 = orb.detectAndCompute(cur, None)
    if d1 is None or d2 is None or len(k1) < 8 or len(k2) < 8:
        return None
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d1, d2)
    if len(matches) < 8:
        return None
    p1 = np.array([k1[m.queryIdx].pt for m in matches], np.float32)
    p2 = np.array([k2[m.trainIdx].pt for m in matches], np.float32)
    hom, inl = cv2.findHomography(p1, p2, cv2.RANSAC, 3.0)
    if hom is None or inl is None or int(inl.sum()) < 8:
        return None
    return hom


def _bbox(poly_a: np.ndarray, h: int, w: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1): the pixel box (end exclusive) around polygon ``poly_a`` (n, 2),
    clipped to an (h, w) raster; empty when x1 <= x0 or y1 <= y0."""
    x0 = max(0, int(np.floor(poly_a[:, 0].min())))
    y0 = max(0, int(np.floor(poly_a[:, 1].min())))
    x1 = min(w, int(np.ceil(poly_a[:, 0].max())) + 1)
    y1 = min(h, int(np.ceil(poly_a[:, 1].max())) + 1)
    return x0, y0, x1, y1


def polygon_count(mask: np.ndarray, poly_a: np.ndarray, sat: np.ndarray | None = None
                   ) -> int:
    """Set pixels of (h, w) bool ``mask`` whose centres lie inside the rectangle ``poly_a``
    (4, 2) (analysis px). ``sat``: the (h+1, w+1) integral image of ``mask``, when there is
    one: a bounding box with no set pixel answers 0 at once (the usual case)."""
    h, w = mask.shape
    c = poly_a.mean(axis=0)
    e1, e2 = poly_a[1] - poly_a[0], poly_a[2] - poly_a[1]
    l1, l2 = float(np.hypot(*e1)), float(np.hypot(*e2))
    x0, y0, x1, y1 = _bbox(poly_a, h, w)
    if x1 <= x0 or y1 <= y0:
        return 0
    if sat is not None and sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0] == 0:
        return 0
    ys, xs = np.nonzero(mask[y0:y1, x0:x1])
    if len(ys) == 0:
        return 0
    dx, dy = xs + x0 - c[0], ys + y0 - c[1]
    u1, u2 = e1 / max(l1, 1e-9), e2 / max(l2, 1e-9)
    inside = (np.abs(dx * u1[0] + dy * u1[1]) <= l1 / 2) & (
        np.abs(dx * u2[0] + dy * u2[1]) <= l2 / 2
    )
    return int(np.count_nonzero(inside))


def polygon_fraction(mask: np.ndarray, poly_a: np.ndarray) -> float:
    """Fraction of the pixels of (h, w) bool ``mask`` set under polygon ``poly_a``."""
    h, w = mask.shape
    x0, y0, x1, y1 = _bbox(poly_a, h, w)
    if x1 <= x0 or y1 <= y0:
        return 0.0
    roi = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(roi, [np.round((poly_a - [x0, y0]) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    n = int(roi.sum())
    return float(np.count_nonzero(mask[y0:y1, x0:x1] & (roi > 0))) / max(1, n)


@lru_cache(maxsize=32)
def _boundary_offsets(
    len_a: float, wid_a: float, n_or: int, headings_deg: tuple[float, ...]
) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Per orientation: the rectangle centre offset (2,) of the placement at pixel (0, 0) and
    (P, 2) xy offsets of points along the footprint's boundary (1 px apart), analysis px."""
    out = []
    for kk in range(n_or):
        cen0 = np.array(placement_center(0, 0, len_a, wid_a, kk, n_or))
        poly = footprint_polygon(tuple(cen0), len_a, wid_a, headings_deg[kk])
        pts = []
        for j in range(4):
            a, b = poly[j], poly[(j + 1) % 4]
            m = max(2, int(np.ceil(np.hypot(*(b - a)))) + 1)
            pts.append(a + np.linspace(0.0, 1.0, m)[:, None] * (b - a))
        off = np.concatenate(pts)
        cen0.flags.writeable = False
        off.flags.writeable = False
        out.append((cen0, off))
    return tuple(out)


def sample_candidates(sec, acc, len_a, wid_a, k, length_px, width_px, p) -> list[Candidate]:
    """Sample placements: the most open feasible pixel per cell, best ``max_candidates``."""
    feas = acc.feasible
    union = feas.any(axis=0)
    if not union.any():
        return []
    h, w = sec.dist_px.shape
    # what lies beyond the image border is unseen: it counts as an obstacle for the margin
    border = np.minimum.outer(
        np.minimum(np.arange(h), np.arange(h)[::-1]), np.minimum(np.arange(w), np.arange(w)[::-1])
    ).astype(np.float32) + 1.0
    open_px = np.minimum(sec.dist_px, border)
    value = np.where(union, open_px + 1.0, 0.0).astype(np.float32)
    cell = max(2, int(round(p.acceptance.cell_factor * len_a)))
    rows, cols, vals = _block_argmax(value, cell)
    # diversity: round-robin over connected candidate regions (best region first), so one
    # large featureless area (water, a roof) cannot take every slot of the cascade
    region = acc.labels[rows, cols]
    by_value = np.argsort(-vals, kind="stable")
    rank_in_region = np.zeros(len(vals), int)
    seen: dict[int, int] = {}
    for i in by_value:
        reg = int(region[i])
        rank_in_region[i] = seen.get(reg, 0)
        seen[reg] = rank_in_region[i] + 1
    order = np.lexsort((-vals, rank_in_region))[: p.acceptance.max_candidates]
    n_or = feas.shape[0]
    order = order.astype(int)
    rr, cc = rows[order].astype(int), cols[order].astype(int)
    # boundary offsets of the footprint per orientation (min of the distance-to-edge field
    # over a convex obstacle-free footprint is reached on its boundary)
    margins = np.full((len(order), n_or), -1.0)
    centres_a = np.zeros((len(order), n_or, 2))
    offsets = _boundary_offsets(float(len_a), float(wid_a), n_or, tuple(acc.headings_deg))
    for kk in range(n_or):
        ok = feas[kk, rr, cc]
        if not ok.any():
            continue
        cen0, off = offsets[kk]
        qx = np.clip(np.round(cc[:, None] + off[None, :, 0]).astype(int), 0, w - 1)
        qy = np.clip(np.round(rr[:, None] + off[None, :, 1]).astype(int), 0, h - 1)
        mins = open_px[qy, qx].min(axis=1)
        margins[:, kk] = np.where(ok, mins, -1.0)
        centres_a[:, kk] = np.stack([cc, rr], axis=1) + cen0
    out: list[Candidate] = []
    best_k = np.argmax(margins, axis=1)
    idx = np.arange(len(order))
    cen_all = (centres_a[idx, best_k] + 0.5) * k - 0.5  # (n, 2) frame px
    corners = _corner_offsets(float(length_px), float(width_px), tuple(acc.headings_deg))
    polys = cen_all[:, None, :] + corners[best_k]  # (n, 4, 2), as footprint_polygon
    for i in range(len(order)):
        kk = int(best_k[i])
        if margins[i, kk] < 0:
            continue
        cen = (float(cen_all[i, 0]), float(cen_all[i, 1]))
        out.append(Candidate(int(rr[i]), int(cc[i]), kk, float(vals[order[i]] - 1.0),
                         float(margins[i, kk]), cen, polys[i], []))
    return out


@lru_cache(maxsize=32)
def _corner_offsets(length_px: float, width_px: float, headings_deg: tuple[float, ...]
                    ) -> np.ndarray:
    """(n_or, 4, 2) corner offsets from the centre of :func:`footprint_polygon` per heading."""
    out = np.array([footprint_polygon((0.0, 0.0), length_px, width_px, h) for h in headings_deg])
    out.flags.writeable = False
    return out
