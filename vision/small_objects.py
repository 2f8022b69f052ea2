"""Small-object check inside a candidate footprint, from integral images.

People, cars and posts too small for Canny at altitude show as local highlights or shadows
against the local background. For each test position (stride half an inner window) three
concentric windows are read from integral images: the inner window (the object), the echo
(guard) window that is excluded, and the background window; the ring between echo and
background gives the local mean and std. A detection when
``|mean_inner - mean_ring| > max(min_contrast, beta * std_ring)`` (the ratio test).

:func:`detection_map` runs the test at every pixel of the analysis grid once per frame (box
sums); :func:`vision.selection.select_sites` then counts the hits under each footprint.
:func:`detections_in_polygon` is the per-footprint form on a strided grid.
"""

from __future__ import annotations

import cv2
import numpy as np

from vision.params import SmallObjectParams


def window_sizes_px(gsd_m: float, params: SmallObjectParams) -> tuple[int, int, int]:
    """(inner, echo, background) window sides in px (odd-free integers, strictly growing)."""
    a = max(params.min_inner_px, int(round(params.object_size_m / gsd_m)))
    e = max(a + 2, int(round(a * params.echo_factor)))
    b = max(e + 2, int(round(a * params.background_factor)))
    return a, e, b


def integrals(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum and squared-sum integral images (h+1, w+1) float64 of a uint8 image."""
    s1, s2 = cv2.integral2(gray, sdepth=cv2.CV_64F, sqdepth=cv2.CV_64F)
    return s1, s2


def detection_map(gray: np.ndarray, gsd_m: float, params: SmallObjectParams) -> np.ndarray:
    """(h, w) bool: the ratio test at every pixel of the (h, w) uint8 image ``gray`` (GSD
    ``gsd_m``), windows centred on the pixel as in :func:`detections_in_polygon` (box sums
    from cv2.boxFilter, i.e. integral images; the frame is reflected at its borders). One
    pass per frame; a footprint is then checked by counting the set pixels under it."""
    a, e, b = window_sizes_px(gsd_m, params)
    g = gray.astype(np.float32)

    def box(img: np.ndarray, side: int) -> np.ndarray:
        return cv2.boxFilter(img, -1, (side, side), normalize=True,
                             borderType=cv2.BORDER_REFLECT)

    # window means; ring = background minus echo window: mean_r = (b^2 M_b - e^2 M_e) / n_r
    # (means of grey centred on its frame mean keep float32 variances exact enough)
    g -= np.float32(g.mean())
    n_e, n_b = float(e * e), float(b * b)
    n_r = n_b - n_e
    m_ring = (n_b * box(g, b) - n_e * box(g, e)) / np.float32(n_r)
    g2 = g * g
    q_ring = (n_b * box(g2, b) - n_e * box(g2, e)) / np.float32(n_r)
    var_ring = q_ring - m_ring * m_ring
    d = box(g, a) - m_ring
    d *= d  # squared contrast: |d| > max(c, beta std)  <=>  d^2 > max(c^2, beta^2 var)
    return (d > params.min_contrast**2) & (d > np.float32(params.beta**2) * var_ring)


def detections_in_polygon(
    gray: np.ndarray, polygon_xy: np.ndarray, gsd_m: float, params: SmallObjectParams,
    sums: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(K, 2) xy centres of small-object detections inside ``polygon_xy`` (4, 2) on the
    (h, w) uint8 image ``gray`` (frame px, GSD ``gsd_m``). ``sums``: :func:`integrals` of
    the whole image, computed once per frame (otherwise computed on the footprint's ROI)."""
    a, e, b = window_sizes_px(gsd_m, params)
    h, w = gray.shape
    poly = np.asarray(polygon_xy, np.float64)
    pad = b // 2 + 1
    x0 = max(0, int(np.floor(poly[:, 0].min())) - pad)
    y0 = max(0, int(np.floor(poly[:, 1].min())) - pad)
    x1 = min(w, int(np.ceil(poly[:, 0].max())) + pad + 1)
    y1 = min(h, int(np.ceil(poly[:, 1].max())) + pad + 1)
    if x1 - x0 < b or y1 - y0 < b:
        return np.zeros((0, 2))
    roi_h, roi_w = y1 - y0, x1 - x0
    step = max(1, a // 2)
    ys = np.arange(b // 2, roi_h - (b - b // 2) + 1, step)
    xs = np.arange(b // 2, roi_w - (b - b // 2) + 1, step)
    if len(ys) == 0 or len(xs) == 0:
        return np.zeros((0, 2))
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    # keep test centres inside the footprint (rectangle: |projection on each axis| < half side)
    c = poly.mean(axis=0) - [x0, y0]
    e1, e2 = poly[1] - poly[0], poly[2] - poly[1]
    l1, l2 = float(np.hypot(*e1)), float(np.hypot(*e2))
    u1, u2 = e1 / max(l1, 1e-9), e2 / max(l2, 1e-9)
    dx, dy = xx - c[0], yy - c[1]
    inside = (np.abs(dx * u1[0] + dy * u1[1]) <= l1 / 2) & (np.abs(dx * u2[0] + dy * u2[1]) <= l2 / 2)
    yy, xx = yy[inside], xx[inside]
    if len(yy) == 0:
        return np.zeros((0, 2))
    if sums is None:
        s1, s2 = integrals(gray[y0:y1, x0:x1])
    else:
        yy, xx = yy + y0, xx + x0
        s1, s2 = sums
        x0 = y0 = 0

    def box(sat: np.ndarray, side: int) -> np.ndarray:
        r0, c0 = yy - side // 2, xx - side // 2
        return sat[r0 + side, c0 + side] - sat[r0, c0 + side] - sat[r0 + side, c0] + sat[r0, c0]

    n_in, n_e, n_b = a * a, e * e, b * b
    m_in = box(s1, a) / n_in
    ring_n = n_b - n_e
    ring_s = box(s1, b) - box(s1, e)
    ring_q = box(s2, b) - box(s2, e)
    m_ring = ring_s / ring_n
    std_ring = np.sqrt(np.maximum(ring_q / ring_n - m_ring * m_ring, 0.0))
    hit = np.abs(m_in - m_ring) > np.maximum(params.min_contrast, params.beta * std_ring)
    return np.stack([xx[hit] + x0, yy[hit] + y0], axis=1).astype(float)
