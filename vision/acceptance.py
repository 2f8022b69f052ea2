"""Geometric acceptance: where does the footprint fit, free of obstacles, at each heading?

A placement (centre pixel, heading) is a candidate when no obstacle pixel lies under the
rotated footprint rectangle. For heading ``t`` the obstacle map is rotated once so that
rectangles at ``t`` and ``t + 90`` deg are axis-aligned; an erosion of the free map with the
rectangle (separable min filter, the same answer as a summed-area table's zero counts) then
gives every placement at once.
Headings 0/90 use the unrotated map and are exact; rotated headings dilate the obstacles by
one pixel before nearest-neighbour resampling, so resampling can only reject, never accept.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True, slots=True)
class Acceptance:
    """Per-orientation feasibility on the analysis grid.

    ``feasible``: (n, h, w) bool; ``headings_deg``: (n,); ``labels``: (h, w) int32 connected
    candidate regions of the union (0 = none); ``n_regions``.
    """

    feasible: np.ndarray
    headings_deg: tuple[float, ...]
    labels: np.ndarray
    n_regions: int


def rect_size_px(length_px: float, width_px: float) -> tuple[int, int]:
    """Integer rectangle (length, width) in px covering the footprint (at least 1 px)."""
    return max(1, int(np.ceil(length_px - 1e-6))), max(1, int(np.ceil(width_px - 1e-6)))


def box_counts(sat: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Obstacle count of the ``rows x cols`` box centred at each pixel, from an integral image.

    ``sat``: (h+1, w+1) integral image. Box at centre (r, c) spans rows ``r - rows//2`` ...
    ``r - rows//2 + rows - 1``. Returns (h, w) int32; boxes leaving the grid get a huge count.
    """
    h, w = sat.shape[0] - 1, sat.shape[1] - 1
    out = np.full((h, w), np.iinfo(np.int32).max, np.int32)
    if rows > h or cols > w:
        return out
    r0, c0 = rows // 2, cols // 2
    s = sat
    vals = (
        s[rows:, cols:] - s[:-rows or None, cols:] - s[rows:, :-cols or None]
        + s[:-rows or None, :-cols or None]
    )
    out[r0 : r0 + h - rows + 1, c0 : c0 + w - cols + 1] = vals
    return out


def _free_boxes(free: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """(h, w) uint8 1 where the ``rows x cols`` box placed as in :func:`box_counts` (anchor
    ``rows // 2, cols // 2``) lies inside the image and holds only free pixels of the (h, w)
    uint8 0/1 map ``free``: an erosion with a rectangle (van Herk, separable), the same
    answer as ``box_counts(integral(1 - free)) == 0`` in a fraction of the time."""
    h, w = free.shape
    if rows > h or cols > w:
        return np.zeros((h, w), np.uint8)
    return cv2.erode(free, cv2.getStructuringElement(cv2.MORPH_RECT, (cols, rows)),
                     anchor=(cols // 2, rows // 2), borderType=cv2.BORDER_CONSTANT,
                     borderValue=0)


def _rotation(shape: tuple[int, int], angle_deg: float) -> tuple[np.ndarray, tuple[int, int]]:
    """Affine (2x3) rotating the image by ``angle_deg`` (counter-clockwise on screen) into a
    canvas that holds all of it, and the canvas size (w, h)."""
    h, w = shape
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle_deg, 1.0)
    cos, sin = abs(m[0, 0]), abs(m[0, 1])
    cw = int(np.ceil(w * cos + h * sin)) + 2
    ch = int(np.ceil(w * sin + h * cos)) + 2
    m[0, 2] += (cw - 1) / 2.0 - (w - 1) / 2.0
    m[1, 2] += (ch - 1) / 2.0 - (h - 1) / 2.0
    return m, (cw, ch)


def footprint_polygon(
    center_xy: tuple[float, float], length_px: float, width_px: float, heading_deg: float
) -> np.ndarray:
    """(4, 2) float corners (x, y) of the footprint rectangle; long axis at ``heading_deg``
    clockwise from image up."""
    t = np.deg2rad(heading_deg)
    ax = np.array([np.sin(t), -np.cos(t)])  # long axis direction (x, y)
    px = np.array([np.cos(t), np.sin(t)])  # short axis direction
    c = np.asarray(center_xy, float)
    hl, hw = length_px / 2.0, width_px / 2.0
    return np.array(
        [c + hl * ax + hw * px, c + hl * ax - hw * px, c - hl * ax - hw * px, c - hl * ax + hw * px]
    )


def feasibility(
    obstacle: np.ndarray, length_px: float, width_px: float, n_orientations: int
) -> Acceptance:
    """Per-orientation feasibility maps of a footprint ``length_px x width_px`` (analysis px).

    ``obstacle``: (h, w) uint8 0/1. Headings ``k * 180 / n`` deg, k = 0..n-1.
    """
    h, w = obstacle.shape
    L, W = rect_size_px(length_px, width_px)
    n = n_orientations
    headings = tuple(180.0 * k / n for k in range(n))
    feas = np.zeros((n, h, w), bool)
    half = n // 2
    dil = None
    for k in range(half):
        t = headings[k]
        if k == 0:
            free = (obstacle == 0).view(np.uint8)
            feas[0] = _free_boxes(free, L, W) > 0
            feas[half] = _free_boxes(free, W, L) > 0
            continue
        if dil is None:
            dil = cv2.dilate(obstacle, np.ones((3, 3), np.uint8))
        m, (cw, ch) = _rotation((h, w), t)
        rot = cv2.warpAffine(
            dil, m, (cw, ch), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
            borderValue=1,
        )
        free = (rot == 0).view(np.uint8)
        minv = cv2.invertAffineTransform(m)
        for idx, (rows, cols) in ((k, (L, W)), (k + half, (W, L))):
            ok = _free_boxes(free, rows, cols)
            back = cv2.warpAffine(
                ok, minv, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            feas[idx] = back > 0
    union = np.asarray(feas.any(axis=0), np.uint8)
    n_lab, labels = cv2.connectedComponents(union, connectivity=8, ltype=cv2.CV_32S)
    return Acceptance(feas, headings, labels, int(n_lab - 1))


def placement_center(r: int, c: int, length_px: float, width_px: float, k: int, n: int) -> tuple[
    float, float
]:
    """Exact rectangle centre (x, y) of the placement at pixel (r, c), orientation k of n.

    For the axis-aligned headings an even-sized box is centred half a pixel up/left of (r, c).
    """
    L, W = rect_size_px(length_px, width_px)
    if k == 0:
        rows, cols = L, W
    elif k == n // 2:
        rows, cols = W, L
    else:
        return float(c), float(r)
    return c - cols // 2 + (cols - 1) / 2.0, r - rows // 2 + (rows - 1) / 2.0
