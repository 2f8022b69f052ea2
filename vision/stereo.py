"""Rectified stereo pair -> disparity -> depth -> point cloud (camera frame, metres).

Semi-global block matching (Hirschmüller 2008, ``cv2.StereoSGBM``) on a rectified pair;
depth ``z = f·b / d`` (pinhole, ``f`` = ``fx_px``, ``b`` = baseline, ``d`` = disparity px);
points ``X = (u - cx)·z/fx, Y = (v - cy)·z/fy, Z = z`` in the camera frame of
:mod:`flight.camera` (x right, y down, z forward). Invalid disparities are NaN in every
output and ``False`` in ``valid`` — never zero, so nothing downstream mistakes "unknown" for
"infinitely far" or "flat".
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from flight.camera import CameraIntrinsics

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
BoolA = npt.NDArray[np.bool_]

_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


class StereoInputError(ValueError):
    """A stereo input (image pair, disparity, intrinsics, baseline) is unusable; the message
    names what was wanted and what came back."""


@dataclass(frozen=True, slots=True)
class StereoParams:
    """``cv2.StereoSGBM`` parameters.

    min_disparity_px: smallest disparity searched, px, [-256, 256].
    num_disparities_px: disparity search range, px, multiple of 16 in [16, 512].
    block_size_px: matching block side, px, odd in [1, 15].
    p1_per_px2 / p2_per_px2: smoothness penalties per (channel · block_size²), P1 < P2, [0, 256].
    uniqueness_ratio_pct: best-match margin over the second best, %, [0, 100].
    speckle_window_px: max speckle region size to invalidate, px, [0, 10000] (0 = off).
    speckle_range_px: max disparity variation inside a connected component, px, [0, 64].
    disp12_max_diff_px: left-right consistency tolerance, px, [-1, 64] (-1 = off).
    pre_filter_cap: clip of the prefiltered image derivative, [1, 255].
    mode: "sgbm" | "sgbm_3way" (default, fastest on one core) | "hh" | "hh4".
    """

    min_disparity_px: int = 0
    num_disparities_px: int = 64
    block_size_px: int = 5
    p1_per_px2: int = 8
    p2_per_px2: int = 32
    uniqueness_ratio_pct: int = 10
    speckle_window_px: int = 100
    speckle_range_px: int = 2
    disp12_max_diff_px: int = 1
    pre_filter_cap: int = 63
    mode: str = "sgbm_3way"

    def __post_init__(self) -> None:
        def rng(name: str, lo: int, hi: int) -> None:
            v = getattr(self, name)
            if not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"StereoParams.{name} must be an int in [{lo}, {hi}], got {v!r}")

        rng("min_disparity_px", -256, 256)
        rng("num_disparities_px", 16, 512)
        if self.num_disparities_px % 16:
            raise ValueError(
                f"StereoParams.num_disparities_px must be a multiple of 16, got {self.num_disparities_px}"
            )
        rng("block_size_px", 1, 15)
        if self.block_size_px % 2 == 0:
            raise ValueError(f"StereoParams.block_size_px must be odd, got {self.block_size_px}")
        rng("p1_per_px2", 0, 256)
        rng("p2_per_px2", 0, 256)
        if self.p2_per_px2 <= self.p1_per_px2:
            raise ValueError(
                f"StereoParams.p2_per_px2 must be > p1_per_px2 ({self.p1_per_px2}), got {self.p2_per_px2}"
            )
        rng("uniqueness_ratio_pct", 0, 100)
        rng("speckle_window_px", 0, 10000)
        rng("speckle_range_px", 0, 64)
        rng("disp12_max_diff_px", -1, 64)
        rng("pre_filter_cap", 1, 255)
        if self.mode not in _MODES:
            raise ValueError(f"StereoParams.mode must be one of {sorted(_MODES)}, got {self.mode!r}")

    def matcher(self, channels: int = 1) -> cv2.StereoSGBM:
        b2 = channels * self.block_size_px**2
        return cv2.StereoSGBM.create(
            minDisparity=self.min_disparity_px,
            numDisparities=self.num_disparities_px,
            blockSize=self.block_size_px,
            P1=self.p1_per_px2 * b2,
            P2=self.p2_per_px2 * b2,
            disp12MaxDiff=self.disp12_max_diff_px,
            preFilterCap=self.pre_filter_cap,
            uniquenessRatio=self.uniqueness_ratio_pct,
            speckleWindowSize=self.speckle_window_px,
            speckleRange=self.speckle_range_px,
            mode=_MODES[self.mode],
        )


@dataclass(frozen=True, slots=True)
class StereoResult:
    """disparity_px, depth_m: (H, W) float32, NaN where invalid; points_cam_m: (H, W, 3)
    float32 camera-frame points, NaN where invalid; valid: (H, W) bool;
    valid_fraction: share of valid pixels in [0, 1]; t_s: capture time of the pair, s."""

    t_s: float
    disparity_px: F32
    depth_m: F32
    points_cam_m: F32
    valid: BoolA
    valid_fraction: float


def _as_gray_u8(img: npt.ArrayLike, name: str) -> npt.NDArray[np.uint8]:
    a = np.asarray(img)
    if a.size == 0 or a.ndim not in (2, 3):
        raise StereoInputError(f"{name}: wanted a non-empty (H, W) or (H, W, 3) image, got shape {a.shape}")
    if a.ndim == 3:
        if a.shape[2] == 1:
            a = a[:, :, 0]
        elif a.shape[2] in (3, 4):
            a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
        else:
            raise StereoInputError(f"{name}: wanted 1, 3 or 4 channels, got {a.shape[2]}")
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.number) or not np.all(np.isfinite(a)):
            raise StereoInputError(f"{name}: wanted finite numeric pixels, got dtype {a.dtype} with NaN/inf")
        a = np.clip(a, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)


def compute_disparity(
    left: npt.ArrayLike, right: npt.ArrayLike, params: StereoParams | None = None
) -> F32:
    """Disparity (H, W) float32 px of a rectified pair (left reference), NaN where SGBM
    found no valid match (including the left band of ``min_disparity + num_disparities``).

    Raises :class:`StereoInputError` on empty, mismatched, NaN or textureless (flat) images.
    """
    p = params or StereoParams()
    lg, rg = _as_gray_u8(left, "left"), _as_gray_u8(right, "right")
    if lg.shape != rg.shape:
        raise StereoInputError(f"left/right must have the same shape, got {lg.shape} and {rg.shape}")
    h, w = lg.shape
    if w <= p.min_disparity_px + p.num_disparities_px or h < p.block_size_px:
        raise StereoInputError(
            f"image {w}x{h} px too small for min_disparity+num_disparities="
            f"{p.min_disparity_px + p.num_disparities_px} px and block {p.block_size_px} px"
        )
    if int(lg.max()) == int(lg.min()) or int(rg.max()) == int(rg.min()):
        raise StereoInputError("left/right: wanted a textured image, got a constant (blank) frame")
    raw = p.matcher().compute(lg, rg)
    disp = raw.astype(np.float32) / 16.0
    disp[raw < (p.min_disparity_px * 16)] = np.nan
    if p.min_disparity_px <= 0:
        disp[disp <= 0] = np.nan  # zero disparity is infinitely far: no depth evidence
    return disp


def depth_from_disparity(disparity_px: npt.ArrayLike, fx_px: float, baseline_m: float) -> F32:
    """Depth z = f·b/d, m, (H, W) float32; NaN where d is NaN or <= 0."""
    if not (np.isfinite(fx_px) and fx_px > 0):
        raise StereoInputError(f"fx_px must be finite and > 0, got {fx_px}")
    if not (np.isfinite(baseline_m) and baseline_m > 0):
        raise StereoInputError(f"baseline_m must be finite and > 0, got {baseline_m}")
    d = np.asarray(disparity_px, dtype=np.float32)
    if d.ndim != 2 or d.size == 0:
        raise StereoInputError(f"disparity: wanted a non-empty (H, W) array, got shape {d.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.float32(fx_px * baseline_m) / d
    z[~(d > 0)] = np.nan
    return z


def point_cloud(depth_m: npt.ArrayLike, cam: CameraIntrinsics) -> F32:
    """Camera-frame points (H, W, 3) float32 m from depth (H, W) m along the optical axis.

    The pinhole model of ``cam`` without distortion (the pair is rectified); NaN where the
    depth is NaN or <= 0.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    if z.ndim != 2 or z.size == 0:
        raise StereoInputError(f"depth: wanted a non-empty (H, W) array, got shape {z.shape}")
    h, w = z.shape
    if (w, h) != (cam.width_px, cam.height_px):
        raise StereoInputError(
            f"depth is {w}x{h} px but the intrinsics are {cam.width_px}x{cam.height_px} px"
        )
    z = np.where(z > 0, z, np.float32(np.nan))
    u = (np.arange(w, dtype=np.float32) - np.float32(cam.cx_px)) / np.float32(cam.fx_px)
    v = (np.arange(h, dtype=np.float32) - np.float32(cam.cy_px)) / np.float32(cam.fy_px)
    pts = np.empty((h, w, 3), dtype=np.float32)
    np.multiply(z, u[None, :], out=pts[:, :, 0])
    np.multiply(z, v[:, None], out=pts[:, :, 1])
    pts[:, :, 2] = z
    return pts


def stereo_depth(
    left: npt.ArrayLike,
    right: npt.ArrayLike,
    cam: CameraIntrinsics,
    baseline_m: float,
    params: StereoParams | None = None,
    t_s: float = 0.0,
) -> StereoResult:
    """Rectified pair -> :class:`StereoResult` (disparity, depth, points, validity) stamped
    with the pair's capture time ``t_s``."""
    disp = compute_disparity(left, right, params)
    z = depth_from_disparity(disp, cam.fx_px, baseline_m)
    pts = point_cloud(z, cam)
    valid = np.isfinite(z)
    frac = float(valid.mean())
    log.debug("stereo: %.1f%% valid disparities", 100.0 * frac)
    return StereoResult(t_s, disp, z, pts, valid, frac)
