"""Region sectioning: frame checks, Canny with frame-derived thresholds, line expansion.

After Mejias/Fitzgerald (forced-landing site selection from aerial video): edges delimit
regions; an edge pixel with another edge within the search radius marks every pixel within
``buffer`` of it as obstacle (line expansion); isolated single edge pixels are noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vision.params import SectioningParams
from vision.types import BadFrameError

MIN_SIDE_PX = 8


def check_frame(frame: object) -> np.ndarray:
    """Validate a BGR (h, w, 3) or grey (h, w) uint8 frame; return it as a contiguous array.

    Raises :class:`BadFrameError` for non-arrays, wrong dtype (NaN-filled floats included),
    wrong shape, or a side shorter than 8 px.
    """
    if not isinstance(frame, np.ndarray):
        raise BadFrameError("numpy.ndarray (h, w, 3) uint8 BGR", type(frame).__name__)
    if frame.size == 0:
        raise BadFrameError("a non-empty image", f"shape {frame.shape}")
    if frame.dtype != np.uint8:
        detail = f"dtype {frame.dtype}"
        if np.issubdtype(frame.dtype, np.floating):
            n_nan = int(np.count_nonzero(~np.isfinite(frame)))
            if n_nan:
                detail += f" with {n_nan} non-finite values"
        raise BadFrameError("dtype uint8 (BGR 0-255)", detail)
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    if frame.ndim not in (2, 3) or (frame.ndim == 3 and frame.shape[2] not in (3, 4)):
        raise BadFrameError("shape (h, w, 3) or (h, w)", f"shape {frame.shape}")
    if frame.ndim == 3 and frame.shape[2] == 4:
        frame = frame[:, :, :3]
    if min(frame.shape[:2]) < MIN_SIDE_PX:
        raise BadFrameError(f"both sides >= {MIN_SIDE_PX} px", f"shape {frame.shape}")
    return np.ascontiguousarray(frame)


def sorted_value_u16(values: np.ndarray, rank: float) -> float:
    """The value at (fractional, linearly interpolated) ``rank`` of the sorted non-negative
    integer array ``values`` (< 65536) from a histogram: equals ``np.sort(values)`` indexed /
    interpolated at ``rank`` (so ``np.median``/``np.percentile``) without sorting."""
    flat = np.asarray(values).ravel()
    cdf = np.bincount(flat).cumsum()
    lo = int(np.floor(rank))
    hi = min(lo + 1, flat.size - 1)
    v_lo = float(np.searchsorted(cdf, lo, side="right"))
    v_hi = float(np.searchsorted(cdf, hi, side="right"))
    return v_lo + (rank - lo) * (v_hi - v_lo)


def median_u16(values: np.ndarray) -> float:
    """``np.median`` of a non-negative integer array (< 65536), from a histogram."""
    n = np.asarray(values).size
    return 0.5 * (sorted_value_u16(values, (n - 1) // 2) + sorted_value_u16(values, n // 2))


def frame_unusable_reason(gray: np.ndarray, params: SectioningParams) -> str | None:
    """Return ``"frame unusable: ..."`` for black, saturated, featureless or broken frames."""
    sub = gray[::2, ::2] if gray.size > 40000 else gray
    mean = float(sub.mean())
    p99 = sorted_value_u16(sub, 0.99 * (sub.size - 1))  # = np.percentile(sub, 99)
    if mean < params.black_mean_max and p99 < params.black_p99_max:
        return f"frame unusable: black (mean {mean:.1f}, p99 {p99:.0f})"
    sat = float(np.count_nonzero(sub >= 250)) / sub.size
    if sat > params.saturated_frac_max:
        return f"frame unusable: saturated ({100 * sat:.0f} % of pixels >= 250)"
    std = float(sub.std())
    if std < params.featureless_std_max:
        return f"frame unusable: featureless (grey std {std:.2f}; broken sensor or lens cap?)"
    rows_const = float(np.mean(gray.max(axis=1) == gray.min(axis=1)))
    cols_const = float(np.mean(gray.max(axis=0) == gray.min(axis=0)))
    worst = max(rows_const, cols_const)
    if worst > params.broken_rows_frac_max:
        return f"frame unusable: broken ({100 * worst:.0f} % constant rows/columns, truncated?)"
    return None


@dataclass(frozen=True, slots=True)
class Sectioning:
    """Sectioning of one analysis-grid grey image (all (h, w)).

    ``edges`` uint8 0/255 Canny; ``seeds`` bool edge pixels kept by line expansion;
    ``obstacle`` uint8 0/1; ``dist_px`` float32 distance to the nearest seed (analysis px).
    """

    edges: np.ndarray
    seeds: np.ndarray
    obstacle: np.ndarray
    dist_px: np.ndarray
    thresholds: tuple[float, float]
    relaxed: bool


def canny_thresholds(
    dx: np.ndarray, dy: np.ndarray, params: SectioningParams, relaxed: bool = False
) -> tuple[float, float]:
    """(lo, hi) Canny thresholds from the median L1 gradient of the frame (subsampled)."""
    step = 2 if dx.size > 40000 else 1
    g = np.abs(dx[::step, ::step].astype(np.int32)) + np.abs(dy[::step, ::step].astype(np.int32))
    if params.flat_grad_max > 0:
        textured = g[g > params.flat_grad_max]
        # a frame that is nearly all flat keeps the plain median
        med = median_u16(textured) if textured.size >= 0.05 * g.size else median_u16(g)
    else:
        med = median_u16(g)
    k = params.relax_factor if relaxed else 1.0
    hi = min(params.hi_max * k, max(params.hi_min * k, params.hi_k * k * med))
    return params.lo_ratio * hi, hi


def section(
    gray: np.ndarray,
    buffer_px: float,
    params: SectioningParams,
    search_radius_px: float | None = None,
    relaxed: bool = False,
) -> Sectioning:
    """Canny + line expansion on an (h, w) uint8 analysis image.

    ``buffer_px``: obstacle radius around each kept edge pixel (buffer_m / GSD, analysis px);
    ``search_radius_px``: neighbour search radius (default ``buffer_px``, at least 1 px).
    """
    dx = cv2.Sobel(gray, cv2.CV_16S, 1, 0, ksize=3)
    dy = cv2.Sobel(gray, cv2.CV_16S, 0, 1, ksize=3)
    lo, hi = canny_thresholds(dx, dy, params, relaxed)
    edges = cv2.Canny(dx, dy, lo, hi)
    on = (edges > 0).astype(np.uint8)
    radius = max(1.0, buffer_px if search_radius_px is None else search_radius_px)
    if params.min_neighbours > 0:
        r = int(np.ceil(radius))
        counts = cv2.boxFilter(
            on, cv2.CV_16U, (2 * r + 1, 2 * r + 1), normalize=False,
            borderType=cv2.BORDER_CONSTANT,
        )
        seeds = (on > 0) & (counts > params.min_neighbours)
    else:
        seeds = on > 0
    src = np.where(seeds, 0, 255).astype(np.uint8)
    if seeds.any():
        dist = cv2.distanceTransform(src, cv2.DIST_L2, 5)
    else:
        dist = np.full(gray.shape, np.float32(1e6), np.float32)
    obstacle = (dist <= buffer_px + 1e-3).astype(np.uint8)
    return Sectioning(edges, seeds, obstacle, dist, (lo, hi), relaxed)
