"""Site patch features: HSV mean/variance/median (9) + a Gabor bank (mean and median of each
response magnitude) + 2 per-frame-normalised colour features.

After the site classification stage of Mejias/Fitzgerald's forced-landing site selection.
Gabor responses are computed for all patches at once in the frequency domain (one FFT per
patch, one inverse FFT per filter), so the cost is a few small FFTs per candidate.
Per-frame normalisation: the Gabor input is the patch grey divided by the frame's grey std,
and two features are patch S and V relative to the frame medians, so a darker or flatter
camera or area does not shift every feature.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import scipy.fft as sfft

from vision.params import FeatureParams
from vision.sectioning import median_u16


@dataclass(frozen=True, slots=True)
class FrameStats:
    """Frame-level statistics used to normalise patch features."""

    gray_std: float  # [grey]
    s_median: float  # [0-255]
    v_median: float  # [0-255]


def frame_stats(frame_bgr: np.ndarray) -> FrameStats:
    """Statistics of a (h, w, 3) uint8 frame from a strided subsample of ~5000 px (cheap)."""
    step = max(1, int(np.sqrt(frame_bgr.shape[0] * frame_bgr.shape[1] / 5000.0)))
    sub = np.ascontiguousarray(frame_bgr[::step, ::step])
    hsv = cv2.cvtColor(sub, cv2.COLOR_BGR2HSV)
    gray = cv2.cvtColor(sub, cv2.COLOR_BGR2GRAY)
    return FrameStats(
        gray_std=max(1.0, float(gray.std())),
        s_median=median_u16(hsv[:, :, 1]),
        v_median=max(1.0, median_u16(hsv[:, :, 2])),
    )


def n_features(params: FeatureParams) -> int:
    return 9 + 2 + 9 + 2 * params.n_frequencies * params.n_gabor_orientations


def feature_weights(params: FeatureParams) -> np.ndarray:
    """(F,) weights applied after z-scoring (before PCA): colour and context 1, Gabor
    ``params.gabor_weight`` (56 correlated texture features would otherwise dominate PCA)."""
    w = np.ones(n_features(params), np.float32)
    w[20:] = params.gabor_weight
    return w


def _hsv_stats(patches_bgr: np.ndarray) -> np.ndarray:
    """(N, 9) H, S, V mean; variance; median, scaled to [0, 1]."""
    n, p = patches_bgr.shape[:2]
    m = p * p
    flat = np.ascontiguousarray(patches_bgr.reshape(n * p, p, 3))
    hsv8 = cv2.cvtColor(flat, cv2.COLOR_BGR2HSV).reshape(n, m, 3)
    scale = np.array([180.0, 255.0, 255.0], np.float32)
    # exact mean, variance and median (mean of the two middle values, as np.median) of the
    # uint8 values from per-row histograms: one bincount instead of sorting every row
    rows = np.ascontiguousarray(hsv8.transpose(0, 2, 1)).reshape(n * 3, m).astype(np.int64)
    rows += (np.arange(n * 3, dtype=np.int64) * 256)[:, None]
    hist = np.bincount(rows.ravel(), minlength=n * 3 * 256).reshape(n * 3, 256)
    levels = np.arange(256, dtype=np.float64)
    mean64 = hist @ levels / m
    var64 = np.maximum(hist @ (levels * levels) / m - mean64 * mean64, 0.0)
    cdf = hist.cumsum(axis=1)
    lower = (cdf > (m - 1) // 2).argmax(axis=1)
    upper = (cdf > m // 2).argmax(axis=1)
    mean = mean64.reshape(n, 3).astype(np.float32)
    var = var64.reshape(n, 3).astype(np.float32)
    med = (0.5 * (lower + upper)).reshape(n, 3).astype(np.float32)
    return np.concatenate([mean / scale, var / scale**2, med / scale], axis=1)


def site_features(
    frame_bgr: np.ndarray, centers_xy: np.ndarray, side_px: float, stats: FrameStats,
    params: FeatureParams,
) -> np.ndarray:
    """(N, F) features of the sites centred at ``centers_xy`` (N, 2) with patch side
    ``side_px`` (frame px): the patch itself plus colour statistics of a context window
    ``params.context_factor`` times larger (roofs and roads sit among shadows and kerbs)."""
    centers = np.asarray(centers_xy, float).reshape(-1, 2)
    patches = extract_patches(frame_bgr, centers, side_px, params.patch_px)
    ctx = extract_patches(frame_bgr, centers, side_px * params.context_factor, params.context_px)
    return patch_features(patches, stats, params, _hsv_stats(ctx))


@lru_cache(maxsize=8)
def gabor_bank(params: FeatureParams) -> np.ndarray:
    """(n_f * n_o, P, P) float32 one-sided Gabor transfer functions on the FFT grid."""
    p = params.gabor_px
    fy, fx = np.meshgrid(np.fft.fftfreq(p), np.fft.fftfreq(p), indexing="ij")
    out = []
    for i in range(params.n_frequencies):
        f = params.f_max_cyc_px / params.f_ratio**i
        sig = params.bandwidth * f
        for j in range(params.n_gabor_orientations):
            th = np.pi * j / params.n_gabor_orientations
            u = fx * np.cos(th) + fy * np.sin(th)
            v = -fx * np.sin(th) + fy * np.cos(th)
            out.append(np.exp(-((u - f) ** 2 + v**2) / (2.0 * sig**2)))
    return np.asarray(out, np.float32)


def extract_patches(
    frame_bgr: np.ndarray, centers_xy: np.ndarray, side_px: float, patch_px: int
) -> np.ndarray:
    """(N, P, P, 3) uint8 square patches of side ``side_px`` centred at ``centers_xy`` (N, 2),
    resampled to ``patch_px``; the frame is reflected at its borders."""
    h, w = frame_bgr.shape[:2]
    n = len(centers_xy)
    out = np.empty((n, patch_px, patch_px, 3), np.uint8)
    side = max(2, int(round(side_px)))
    for i, (cx, cy) in enumerate(np.asarray(centers_xy, float)):
        x0 = int(round(cx - side / 2.0))
        y0 = int(round(cy - side / 2.0))
        x1, y1 = x0 + side, y0 + side
        if x0 >= 0 and y0 >= 0 and x1 <= w and y1 <= h:
            roi = frame_bgr[y0:y1, x0:x1]
        else:
            roi = cv2.copyMakeBorder(
                frame_bgr[max(0, y0) : min(h, y1), max(0, x0) : min(w, x1)],
                max(0, -y0), max(0, y1 - h), max(0, -x0), max(0, x1 - w), cv2.BORDER_REFLECT,
            )
        interp = cv2.INTER_AREA if side > patch_px else cv2.INTER_LINEAR
        out[i] = cv2.resize(roi, (patch_px, patch_px), interpolation=interp)
    return out


def patch_features(
    patches_bgr: np.ndarray, stats: FrameStats, params: FeatureParams,
    context_stats: np.ndarray | None = None,
) -> np.ndarray:
    """(N, n_features) float32 features of (N, P, P, 3) uint8 patches.

    Order: H, S, V mean; H, S, V variance; H, S, V median (all scaled to [0, 1]);
    S and V mean relative to the frame medians; context H, S, V mean/var/median (zeros when
    ``context_stats`` is None); Gabor log(1 + mean), log(1 + median) per filter.
    """
    n, p = patches_bgr.shape[0], patches_bgr.shape[1]
    if n == 0:
        return np.zeros((0, n_features(params)), np.float32)
    if p != params.patch_px:
        raise ValueError(f"patches: want side {params.patch_px}, got {p}")
    flat = np.ascontiguousarray(patches_bgr.reshape(n * p, p, 3))
    hsv9 = _hsv_stats(patches_bgr)
    mean = hsv9[:, :3]
    ctx = np.zeros((n, 9), np.float32) if context_stats is None else context_stats
    rel = np.stack(
        [mean[:, 1] * 255.0 - stats.s_median, mean[:, 2] * 255.0 / stats.v_median], axis=1
    )
    rel[:, 0] /= 255.0
    g = params.gabor_px
    gray_full = cv2.cvtColor(flat, cv2.COLOR_BGR2GRAY).reshape(n, p, p)
    if g != p:
        gray_full = cv2.resize(
            gray_full.reshape(n * p, p), (g, g * n), interpolation=cv2.INTER_AREA
        ).reshape(n, g, g)
    gray = gray_full.astype(np.float32)
    gray -= gray.mean(axis=(1, 2), keepdims=True)
    gray /= stats.gray_std
    bank = gabor_bank(params)
    spec = sfft.fft2(gray, workers=1)
    resp = sfft.ifft2(spec[:, None] * bank[None], workers=1)
    mag = np.abs(resp).reshape(n, bank.shape[0], g * g)
    g_mean = np.log1p(mag.mean(axis=2))
    half = (g * g) // 2
    g_med = np.log1p(np.partition(mag, half, axis=2)[:, :, half])
    return np.concatenate([hsv9, rel, ctx, g_mean, g_med], axis=1).astype(np.float32)
