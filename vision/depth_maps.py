"""The four per-pixel map metrics of the depth method (step 1 of :mod:`vision.depth_metrics`):
flatness (Canny on the disparity, distance to the nearest depth edge), depth variance along
gravity, inclination (normal-scatter PCA) and steepness (normal to gravity), computed on a
``stride_px`` grid from least-squares inverse-depth planes and returned at full resolution;
and the input checks of the method's entry points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from flight.camera import CameraIntrinsics
from vision.depth_params import DepthInputError, DepthMetricParams

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
BoolA = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class MapMetrics:
    """Full-resolution (H, W) float32 maps in [0, 1] (1 = good); 0 where ``valid`` is False."""

    flatness: F32
    depth_variance: F32
    inclination: F32
    steepness: F32
    valid: BoolA

# ---------------------------------------------------------------------------------------------
# helpers


def _box_mean(x: F32, w: F32, k: int) -> tuple[F32, F32]:
    """NaN-free weighted box mean: (box(w·x)/box(w), box(w)) with window k."""
    num = cv2.boxFilter(x * w, cv2.CV_32F, (k, k), borderType=cv2.BORDER_REFLECT)
    den = cv2.boxFilter(w, cv2.CV_32F, (k, k), borderType=cv2.BORDER_REFLECT)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.asarray(num / den, dtype=np.float32)
    return out, np.asarray(den, dtype=np.float32)


def max_eigenvalue_sym3(
    a11: F32, a22: F32, a33: F32, a12: F32, a13: F32, a23: F32
) -> F32:
    """Largest eigenvalue of symmetric 3x3 matrices given element-wise (closed form,
    Smith 1961); arrays of any common shape."""
    q = (a11 + a22 + a33) / 3.0
    p1 = a12 * a12 + a13 * a13 + a23 * a23
    b11, b22, b33 = a11 - q, a22 - q, a33 - q
    p2 = b11 * b11 + b22 * b22 + b33 * b33 + 2.0 * p1
    p = np.sqrt(np.maximum(p2, 0.0) / 6.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(p > 1e-12, 1.0 / p, 0.0).astype(np.float32)
    c11, c22, c33 = b11 * inv, b22 * inv, b33 * inv
    c12, c13, c23 = a12 * inv, a13 * inv, a23 * inv
    det = c11 * (c22 * c33 - c23 * c23) - c12 * (c12 * c33 - c23 * c13) + c13 * (c12 * c23 - c22 * c13)
    phi = np.arccos(np.clip(det * 0.5, -1.0, 1.0)) / 3.0
    return np.asarray(q + 2.0 * p * np.cos(phi), dtype=np.float32)


def _check_rotation(r: npt.ArrayLike) -> F64:
    rr = np.asarray(r, dtype=np.float64)
    if rr.shape != (3, 3) or not np.all(np.isfinite(rr)):
        raise DepthInputError(f"r_ned_from_cam: wanted a finite 3x3 rotation, got shape {rr.shape}")
    if not np.allclose(rr @ rr.T, np.eye(3), atol=1e-6) or np.linalg.det(rr) < 0:
        raise DepthInputError("r_ned_from_cam: wanted a proper rotation (R·Rᵀ = I, det = +1)")
    return rr


def _check_depth(depth_m: npt.ArrayLike, cam: CameraIntrinsics) -> F32:
    z = np.asarray(depth_m, dtype=np.float32)
    if z.ndim != 2 or z.size == 0:
        raise DepthInputError(f"depth_m: wanted a non-empty (H, W) array, got shape {z.shape}")
    h, w = z.shape
    if (w, h) != (cam.width_px, cam.height_px):
        raise DepthInputError(f"depth_m is {w}x{h} px but the intrinsics are {cam.width_px}x{cam.height_px} px")
    return z


def _check_disp(disparity_px: npt.ArrayLike, shape: tuple[int, ...]) -> F32:
    d = np.asarray(disparity_px, dtype=np.float32)
    if d.shape != shape:
        raise DepthInputError(f"disparity_px: wanted shape {shape} like the depth, got {d.shape}")
    return d


def checked_inputs(
    depth_m: npt.ArrayLike, cam: CameraIntrinsics, r_ned_from_cam: npt.ArrayLike,
    disparity_px: npt.ArrayLike | None,
) -> tuple[F32, F64, F32 | None]:
    """(depth (H, W) float32, rotation 3x3 float64, disparity (H, W) float32 or None), each
    checked (:class:`DepthInputError` naming what was wrong)."""
    z = _check_depth(depth_m, cam)
    r = _check_rotation(r_ned_from_cam)
    d = None if disparity_px is None else _check_disp(disparity_px, z.shape)
    return z, r, d

# ---------------------------------------------------------------------------------------------
# metrics


@dataclass(frozen=True, slots=True)
class Grid:
    """Stride-grid intermediates reused by the score and the clustering (channels separate)."""

    pts: tuple[F32, F32, F32]  # smoothed camera points (h, w) each, NaN invalid
    n_cam: tuple[F32, F32, F32]  # unit normals, camera frame, toward the camera, 0 invalid
    n_ned: tuple[F32, F32, F32]  # unit normals, NED, 0 invalid
    valid: BoolA  # (h, w)
    metrics: tuple[F32, F32, F32, F32]  # flatness, variance, inclination, steepness on the grid


def grid_metrics(
    depth_m: F32,
    cam: CameraIntrinsics,
    r_ned_from_cam: F64,
    params: DepthMetricParams,
    disparity_px: F32 | None,
) -> Grid:
    p = params
    s = int(p.stride_px)
    z = np.ascontiguousarray(depth_m[::s, ::s])
    valid0 = np.isfinite(z) & (z > 0)
    h, w = z.shape
    wv = valid0.astype(np.float32)
    z0 = np.where(valid0, z, np.float32(0)).astype(np.float32)
    if p.smooth_px > 1:
        zs, _ = _box_mean(z0, wv, int(p.smooth_px))
    else:
        zs = z0.copy()
    zs[~valid0] = np.nan
    u = (np.arange(0, cam.width_px, s, dtype=np.float32) - np.float32(cam.cx_px)) / np.float32(cam.fx_px)
    v = (np.arange(0, cam.height_px, s, dtype=np.float32) - np.float32(cam.cy_px)) / np.float32(cam.fy_px)
    px = zs * u[None, :]
    py = zs * v[:, None]
    pz = zs

    # normals: least-squares plane of the inverse depth over normal_window_px. For any plane
    # n·X = 1 the inverse depth is linear in normalised image coordinates, ρ = n·(x, y, 1),
    # so the windowed LS gradient (A, B) and mean give n = (A, B, ρ̄ - A·x - B·y) exactly on
    # planes and averaged over the window on noisy stereo.
    nw = int(p.normal_window_px)
    m = nw // 2
    with np.errstate(divide="ignore", invalid="ignore"):
        rho0 = np.where(valid0, np.float32(1.0) / z, np.float32(0)).astype(np.float32)
    rho_mean, rho_cnt = _box_mean(rho0, valid0.astype(np.float32), nw)
    rho_f = np.where(valid0, rho0, np.nan_to_num(rho_mean)).astype(np.float32)
    ramp = (np.arange(-m, m + 1, dtype=np.float32) / np.float32(sum(i * i for i in range(-m, m + 1))))
    box = np.full(nw, 1.0 / nw, dtype=np.float32)
    d_u = cv2.sepFilter2D(rho_f, cv2.CV_32F, ramp, box, borderType=cv2.BORDER_REFLECT)
    d_v = cv2.sepFilter2D(rho_f, cv2.CV_32F, box, ramp, borderType=cv2.BORDER_REFLECT)
    big_a = d_u * np.float32(cam.fx_px / s)  # ∂ρ/∂x_normalised
    big_b = d_v * np.float32(cam.fy_px / s)
    big_c = rho_mean - big_a * u[None, :] - big_b * v[:, None]
    norm = np.sqrt(big_a * big_a + big_b * big_b + big_c * big_c)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.float32(-1.0) / norm  # n·X = 1 points away from the camera: flip
    with np.errstate(invalid="ignore"):
        valid = valid0 & np.isfinite(inv) & (rho_cnt >= np.float32(p.min_window_valid))
    if m > 0:  # the reflected border would bias the gradient toward level
        valid[:m, :] = False
        valid[-m:, :] = False
        valid[:, :m] = False
        valid[:, -m:] = False
    inv = np.where(valid, inv, np.float32(0)).astype(np.float32)
    with np.errstate(invalid="ignore"):
        nx = np.nan_to_num(big_a * inv, nan=0.0)
        ny = np.nan_to_num(big_b * inv, nan=0.0)
        nz = np.nan_to_num(big_c * inv, nan=0.0)
    wv = valid.astype(np.float32)
    r = r_ned_from_cam.astype(np.float32)
    n_ned = tuple(
        (r[i, 0] * nx + r[i, 1] * ny + r[i, 2] * nz).astype(np.float32) for i in range(3)
    )

    # flatness: Canny on the (smoothed) disparity with the scale-free edge strength
    # f·|∇d|/d (= f·|∇z|/z: tan of the depth change per pixel footprint; a step edge is >> 1,
    # a 45° surface seen along its normal is 1); invalid pixels count as edges
    if disparity_px is not None:
        dd = disparity_px[::s, ::s]
        dv = np.isfinite(dd) & (dd > 0)
        dsm, _ = _box_mean(np.where(dv, dd, np.float32(0)).astype(np.float32), dv.astype(np.float32),
                           int(p.smooth_px))
        dsm[~dv] = np.nan
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            dsm = np.float32(1.0) / zs
    dfin = np.isfinite(dsm) & (dsm > 0)
    d0 = np.where(dfin, dsm, np.float32(0)).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_d = np.where(dfin, np.float32(100.0 * cam.fx_px / s / 8.0) / d0, np.float32(0))
    gx = cv2.Sobel(d0, cv2.CV_32F, 1, 0, ksize=3) * inv_d
    gy = cv2.Sobel(d0, cv2.CV_32F, 0, 1, ksize=3) * inv_d
    dx16 = np.clip(np.nan_to_num(gx), -32000, 32000).astype(np.int16)
    dy16 = np.clip(np.nan_to_num(gy), -32000, 32000).astype(np.int16)
    edges = cv2.Canny(dx16, dy16, 100.0 * p.canny_low, 100.0 * p.canny_high, L2gradient=True)
    not_edge = ((edges == 0) & dfin).astype(np.uint8)
    if not_edge.all():
        flat = np.ones((h, w), dtype=np.float32)
    else:
        dist = cv2.distanceTransform(not_edge, cv2.DIST_L2, 3)
        flat = np.minimum(dist * np.float32(s / p.flatness_saturation_px), np.float32(1.0))

    # depth variance along gravity (the NED down coordinate of the smoothed points)
    wk = int(p.window_px)
    height = r[2, 0] * px + r[2, 1] * py + r[2, 2] * pz
    height = np.where(valid, height, np.float32(0)).astype(np.float32)
    m1, cnt = _box_mean(height, wv, wk)
    m2, _ = _box_mean(height * height, wv, wk)
    std2 = np.maximum(m2 - m1 * m1, np.float32(0))
    var_score = np.exp(-std2 * np.float32(1.0 / p.depth_std_scale_m**2))

    # inclination: windowed normal scatter matrix, 1 - max eigenvalue / trace
    a11, _ = _box_mean(nx * nx, wv, wk)
    a22, _ = _box_mean(ny * ny, wv, wk)
    a33, _ = _box_mean(nz * nz, wv, wk)
    a12, _ = _box_mean(nx * ny, wv, wk)
    a13, _ = _box_mean(nx * nz, wv, wk)
    a23, _ = _box_mean(ny * nz, wv, wk)
    with np.errstate(divide="ignore", invalid="ignore"):
        tr = a11 + a22 + a33
        lam = max_eigenvalue_sym3(a11, a22, a33, a12, a13, a23)
        kappa = np.clip(np.float32(1.0) - lam / tr, 0.0, 1.0)
    incl = np.exp(-np.square(kappa * np.float32(1.0 / p.curvature_scale)))

    # steepness: angle of the normal to "up" (-z NED)
    theta = np.arccos(np.clip(-n_ned[2], -1.0, 1.0))
    steep = np.exp(-np.square(theta * np.float32(1.0 / math.radians(p.steepness_scale_deg))))

    with np.errstate(invalid="ignore"):
        valid &= cnt >= np.float32(p.min_window_valid)
    out = []
    for metric in (flat, var_score, incl, steep):
        out.append(np.where(valid & np.isfinite(metric), metric, np.float32(0)).astype(np.float32))
    return Grid(
        (px, py, pz),
        (nx.astype(np.float32), ny.astype(np.float32), nz.astype(np.float32)),
        (n_ned[0], n_ned[1], n_ned[2]),
        valid,
        (out[0], out[1], out[2], out[3]),
    )


def upsample(a: npt.NDArray[np.generic], s: int, h: int, w: int) -> npt.NDArray[np.generic]:
    """Nearest-neighbour (block) upsampling of a stride-``s`` grid to (h, w)."""
    if s == 1:
        return a
    src: npt.NDArray[np.generic] = a.view(np.uint8) if a.dtype == np.bool_ else a
    big = np.asarray(
        cv2.resize(src, (a.shape[1] * s, a.shape[0] * s), interpolation=cv2.INTER_NEAREST)  # type: ignore[arg-type]
    )[:h, :w]
    return big.view(np.bool_) if a.dtype == np.bool_ else big


def full_metrics(g: Grid, p: DepthMetricParams, shape: tuple[int, ...]) -> MapMetrics:
    h, w = shape
    s = int(p.stride_px)
    f, v, i, st = (upsample(m, s, h, w) for m in g.metrics)
    return MapMetrics(f, v, i, st, upsample(g.valid, s, h, w))  # type: ignore[arg-type]


def compute_metrics(
    depth_m: npt.ArrayLike,
    cam: CameraIntrinsics,
    r_ned_from_cam: npt.ArrayLike,
    params: DepthMetricParams | None = None,
    disparity_px: npt.ArrayLike | None = None,
) -> MapMetrics:
    """The four map metrics at full resolution (see module docstring).

    depth_m: (H, W) m along the optical axis, NaN/<=0 invalid; r_ned_from_cam: 3x3 camera ->
    NED rotation (:func:`flight.camera.r_ned_from_cam` with the vehicle attitude);
    disparity_px: (H, W) px for the edges (1/depth when None: the edge strength is scale-free).
    """
    p = params or DepthMetricParams()
    z, r, d = checked_inputs(depth_m, cam, r_ned_from_cam, disparity_px)
    g = grid_metrics(z, cam, r, p, d)
    return full_metrics(g, p, z.shape)
