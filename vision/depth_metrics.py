"""Depth map metrics, Bayesian landing score, clustering and the width check.

After the stereo landing-site detection method (map metrics + Bayesian three-class score,
e.g. Mittal, Mohan, Valada & Burgard, "Vision-based autonomous UAV navigation and landing
for urban search and rescue", 2019):

1. Per-pixel map metrics in [0, 1] (1 = good):

   * flatness — Canny on the disparity (edge strength ``f·|∇d|/d``, scale-free so the
     same threshold works at any range), distance to the nearest depth edge, min–max
     normalised over the fixed range ``[0, flatness_saturation_px]``;
   * depth variance — windowed std of the depth *along gravity* (height; a tilted camera
     then does not see level ground as varying) -> ``exp(-(std/depth_std_scale_m)²)``;
   * inclination — local PCA of the surface normals: ``κ = 1 - λ_max / trace`` of the
     windowed normal scatter matrix (the principal-curvature spread against the dominant
     eigenvalue) -> ``exp(-(κ/curvature_scale)²)``;
   * steepness — angle θ between the surface normal and gravity, using the camera-to-NED
     rotation from the vehicle attitude -> ``exp(-(θ/steepness_scale_deg)²)``.

   Surface normals come from windowed least-squares planes of the inverse depth (exact on
   planes: ρ = 1/z is linear in normalised image coordinates), which keeps SGBM's sub-pixel
   noise off the normals. The fixed normalisation ranges (instead of per-frame min–max) keep scores comparable
   between frames: a per-frame min–max would rate the least-bad pixel of an all-rough frame
   as perfect.
2. Naive-Bayes classification into appropriate / risky / not appropriate with truncated
   exponential likelihoods ``p(m | c) ∝ exp(rate_c · m)`` on [0, 1] for each metric, then the
   Bayes decision with costs ``Kn > Kr > 1``: the landing score
   ``S = P(A) / (P(A) + Kr·P(R) + Kn·P(N))`` and ``S > 0.5`` <=> landing has lower expected
   cost than not landing.
3. Candidates (S > 0.5) clustered by region growing on position + normal (4-neighbours join
   when their 3D distance and normal angle are small; connected components); the biggest
   cluster's centroid is the site; its convex-hull area on the horizontal plane must be
   ``>= width_factor × vehicle_area_m2`` or the verdict is "not wide enough -> move".

Metrics are computed on a ``stride_px`` grid and the maps returned at full resolution.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from flight.camera import CameraIntrinsics
from flight.validation import check_range

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
BoolA = npt.NDArray[np.bool_]


class DepthInputError(ValueError):
    """A depth/disparity input is unusable (empty, wrong shape, wrong rotation); the message
    names what was wanted and what came back."""


class DepthVerdict(enum.Enum):
    OK = "ok"
    NOT_WIDE_ENOUGH = "not wide enough -> move"
    NO_CANDIDATES = "no candidate pixels"
    NO_DEPTH_EVIDENCE = "no depth evidence"


@dataclass(frozen=True, slots=True)
class DepthMetricParams:
    """Map metric, score and clustering parameters.

    stride_px: metric grid decimation, px, [1, 8]; the window defaults are tuned for a
        160-px-wide grid (4 for 640x480 — :meth:`for_image` picks it from the width).
    smooth_px: box window smoothing the depth (points) and disparity (edges), grid px, odd, [1, 31].
    normal_window_px: window of the least-squares inverse-depth plane giving the normals (on
        the stride grid), odd, [3, 31].
    window_px: window for depth variance and normal PCA (on the stride grid), odd, [3, 63].
    min_window_valid: minimum valid share in a window, else the metrics there are 0, (0, 1].
    canny_low / canny_high: Canny hysteresis thresholds on the edge strength f·|∇d|/d of the
        smoothed disparity (1/z when only depth is given), dimensionless (tan of the depth
        change per pixel footprint), 0 < low < high <= 100.
    flatness_saturation_px: distance to an edge rated fully flat, full-resolution px, [1, 1000].
    depth_std_scale_m: height std at which depth variance scores exp(-1), m, (0, 10].
    curvature_scale: normal-scatter κ scoring exp(-1), dimensionless, (0, 1].
    steepness_scale_deg: normal-to-gravity angle scoring exp(-1), deg, (0, 90].
    rate_appropriate / rate_risky / rate_not: exponential likelihood rates per class, 1/unit
        metric, each in [-50, 50], rate_appropriate > rate_risky > rate_not.
    prior_appropriate / prior_risky / prior_not: class priors, > 0 (normalised internally).
    cost_risky (Kr) / cost_not (Kn): cost ratios of landing on risky / not-appropriate
        ground vs not landing on appropriate ground, Kn > Kr > 1.
    candidate_threshold: landing score threshold, (0, 1) (0.5 = Bayes decision).
    cluster_dist_m: max 3D distance of joined neighbours beyond 2 grid spacings, m, (0, 100].
    cluster_angle_deg: max normal angle of joined neighbours, deg, (0, 90].
    vehicle_area_m2: vehicle footprint area, m², (0, 1000].
    width_factor: required hull area / vehicle area, [1, 100] (2 per the method).
    min_valid_fraction: share of valid depth in the frame below which there is no depth
        evidence, (0, 1].
    """

    stride_px: int = 4
    smooth_px: int = 5
    normal_window_px: int = 11
    window_px: int = 9
    min_window_valid: float = 0.6
    canny_low: float = 3.0
    canny_high: float = 6.0
    flatness_saturation_px: float = 20.0
    depth_std_scale_m: float = 0.1
    curvature_scale: float = 0.03
    steepness_scale_deg: float = 10.0
    rate_appropriate: float = 10.0
    rate_risky: float = 2.0
    rate_not: float = -6.0
    prior_appropriate: float = 1.0
    prior_risky: float = 1.0
    prior_not: float = 1.0
    cost_risky: float = 2.0
    cost_not: float = 10.0
    candidate_threshold: float = 0.5
    cluster_dist_m: float = 0.3
    cluster_angle_deg: float = 10.0
    vehicle_area_m2: float = 1.0
    width_factor: float = 2.0
    min_valid_fraction: float = 0.2

    @classmethod
    def for_image(cls, width_px: int, **overrides: float) -> DepthMetricParams:
        """Defaults scaled to the image width: the windows are tuned for a 160-px-wide metric
        grid (``stride_px`` = width / 160: 4 for 640x480, 2 for 320x240), which keeps their
        footprint a fixed share of the image and SGBM noise on the normals in check."""
        stride = int(min(8, max(1, round(width_px / 160))))
        return cls(**{"stride_px": stride, **overrides})  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        def rng(name: str, lo: float, hi: float, lo_open: bool = False) -> None:
            check_range(f"DepthMetricParams.{name}", getattr(self, name), lo, hi, lo_open)

        rng("stride_px", 1, 8)
        for name, lo, hi in (("smooth_px", 1, 31), ("window_px", 3, 63), ("normal_window_px", 3, 31)):
            rng(name, lo, hi)
            if int(getattr(self, name)) % 2 == 0:
                raise ValueError(f"DepthMetricParams.{name} must be odd, got {getattr(self, name)}")
        rng("min_window_valid", 0.0, 1.0, True)
        rng("canny_low", 0.0, 100.0, True)
        rng("canny_high", 0.0, 100.0, True)
        if self.canny_high <= self.canny_low:
            raise ValueError(
                f"DepthMetricParams.canny_high must be > canny_low ({self.canny_low}), got {self.canny_high}"
            )
        rng("flatness_saturation_px", 1.0, 1000.0)
        rng("depth_std_scale_m", 0.0, 10.0, True)
        rng("curvature_scale", 0.0, 1.0, True)
        rng("steepness_scale_deg", 0.0, 90.0, True)
        for name in ("rate_appropriate", "rate_risky", "rate_not"):
            rng(name, -50.0, 50.0)
        if not self.rate_appropriate > self.rate_risky > self.rate_not:
            raise ValueError(
                "DepthMetricParams rates must satisfy rate_appropriate > rate_risky > rate_not, got "
                f"{self.rate_appropriate}, {self.rate_risky}, {self.rate_not}"
            )
        for name in ("prior_appropriate", "prior_risky", "prior_not"):
            rng(name, 0.0, 1e6, True)
        rng("cost_risky", 1.0, 1e6, True)
        rng("cost_not", 1.0, 1e6, True)
        if self.cost_not <= self.cost_risky:
            raise ValueError(
                f"DepthMetricParams.cost_not (Kn) must be > cost_risky (Kr={self.cost_risky}), "
                f"got {self.cost_not}"
            )
        rng("candidate_threshold", 0.0, 1.0, True)
        if self.candidate_threshold >= 1.0:
            raise ValueError(f"DepthMetricParams.candidate_threshold must be < 1, got {self.candidate_threshold}")
        rng("cluster_dist_m", 0.0, 100.0, True)
        rng("cluster_angle_deg", 0.0, 90.0, True)
        rng("vehicle_area_m2", 0.0, 1000.0, True)
        rng("width_factor", 1.0, 100.0)
        rng("min_valid_fraction", 0.0, 1.0, True)


@dataclass(frozen=True, slots=True)
class MapMetrics:
    """Full-resolution (H, W) float32 maps in [0, 1] (1 = good); 0 where ``valid`` is False."""

    flatness: F32
    depth_variance: F32
    inclination: F32
    steepness: F32
    valid: BoolA


@dataclass(frozen=True, slots=True)
class DepthSite:
    """The biggest candidate cluster.

    center_px: (col, row) pixel centroid; center_cam_m: mean 3D point, camera frame, m;
    normal_ned: mean unit surface normal in NED (pointing up, z < 0); hull_area_m2: convex-hull
    area of the cluster on the horizontal plane, m²; hull_px: (K, 2) convex hull, px;
    n_points: cluster size on the stride grid.
    """

    center_px: tuple[float, float]
    center_cam_m: tuple[float, float, float]
    normal_ned: tuple[float, float, float]
    hull_area_m2: float
    hull_px: F64
    n_points: int


@dataclass(frozen=True, slots=True)
class DepthAssessment:
    """Result of :func:`assess_depth`, stamped with the frame time ``t_s``.

    evidence: False when the frame holds too little valid depth (then every map is zero and
    there is no site); score, p_appropriate/p_risky/p_not: (H, W) float32; candidates: (H, W)
    bool (score > threshold and valid); site: the biggest cluster or None; verdict/reason:
    what to do and why.
    """

    t_s: float
    evidence: bool
    valid_fraction: float
    metrics: MapMetrics
    score: F32
    p_appropriate: F32
    p_risky: F32
    p_not: F32
    candidates: BoolA
    site: DepthSite | None
    verdict: DepthVerdict
    reason: str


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


# ---------------------------------------------------------------------------------------------
# metrics


@dataclass(frozen=True, slots=True)
class _Grid:
    """Stride-grid intermediates reused by the score and the clustering (channels separate)."""

    pts: tuple[F32, F32, F32]  # smoothed camera points (h, w) each, NaN invalid
    n_cam: tuple[F32, F32, F32]  # unit normals, camera frame, toward the camera, 0 invalid
    n_ned: tuple[F32, F32, F32]  # unit normals, NED, 0 invalid
    valid: BoolA  # (h, w)
    metrics: tuple[F32, F32, F32, F32]  # flatness, variance, inclination, steepness on the grid


def _grid_metrics(
    depth_m: F32,
    cam: CameraIntrinsics,
    r_ned_from_cam: F64,
    params: DepthMetricParams,
    disparity_px: F32 | None,
) -> _Grid:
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
    return _Grid(
        (px, py, pz),
        (nx.astype(np.float32), ny.astype(np.float32), nz.astype(np.float32)),
        (n_ned[0], n_ned[1], n_ned[2]),
        valid,
        (out[0], out[1], out[2], out[3]),
    )


def _upsample(a: npt.NDArray[np.generic], s: int, h: int, w: int) -> npt.NDArray[np.generic]:
    """Nearest-neighbour (block) upsampling of a stride-``s`` grid to (h, w)."""
    if s == 1:
        return a
    src: npt.NDArray[np.generic] = a.view(np.uint8) if a.dtype == np.bool_ else a
    big = np.asarray(
        cv2.resize(src, (a.shape[1] * s, a.shape[0] * s), interpolation=cv2.INTER_NEAREST)  # type: ignore[arg-type]
    )[:h, :w]
    return big.view(np.bool_) if a.dtype == np.bool_ else big


def _log_norm(rate: float) -> float:
    """log of the normaliser of exp(rate·m) on [0, 1]: log(rate / (e^rate - 1))."""
    if abs(rate) < 1e-9:
        return 0.0
    return math.log(rate / math.expm1(rate))


def bayes_score(
    metrics: tuple[npt.NDArray[np.floating], ...], params: DepthMetricParams
) -> tuple[F32, F32, F32, F32]:
    """Landing score and class posteriors from metric maps in [0, 1].

    Returns (score, P(A), P(R), P(N)), each shaped like the metrics, float32. Naive Bayes with
    truncated exponential likelihoods per metric; ``score = P(A)/(P(A)+Kr·P(R)+Kn·P(N))``.
    """
    p = params
    total = np.zeros_like(np.asarray(metrics[0], dtype=np.float32))
    for m in metrics:
        total += np.clip(np.asarray(m, dtype=np.float32), 0.0, 1.0)
    nm = len(metrics)
    logs = []
    for rate, prior in (
        (p.rate_appropriate, p.prior_appropriate),
        (p.rate_risky, p.prior_risky),
        (p.rate_not, p.prior_not),
    ):
        logs.append(np.float32(nm * _log_norm(rate) + math.log(prior)) + np.float32(rate) * total)
    mx = np.maximum(np.maximum(logs[0], logs[1]), logs[2])
    ea, er, en = (np.exp(x - mx) for x in logs)
    z = ea + er + en
    pa, pr, pn = ea / z, er / z, en / z
    score = ea / (ea + np.float32(p.cost_risky) * er + np.float32(p.cost_not) * en)
    return (
        score.astype(np.float32),
        pa.astype(np.float32),
        pr.astype(np.float32),
        pn.astype(np.float32),
    )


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
    z = _check_depth(depth_m, cam)
    r = _check_rotation(r_ned_from_cam)
    d = None if disparity_px is None else _check_disp(disparity_px, z.shape)
    g = _grid_metrics(z, cam, r, p, d)
    return _full_metrics(g, p, z.shape)


def landing_score(
    depth_m: npt.ArrayLike,
    cam: CameraIntrinsics,
    r_ned_from_cam: npt.ArrayLike,
    params: DepthMetricParams | None = None,
    disparity_px: npt.ArrayLike | None = None,
) -> tuple[MapMetrics, F32]:
    """Map metrics and the landing score (H, W) float32 (0 where invalid), without the
    clustering — the per-frame cost of :func:`assess_depth` before the site search."""
    p = params or DepthMetricParams()
    z = _check_depth(depth_m, cam)
    r = _check_rotation(r_ned_from_cam)
    d = None if disparity_px is None else _check_disp(disparity_px, z.shape)
    g = _grid_metrics(z, cam, r, p, d)
    score = bayes_score(g.metrics, p)[0]
    score = np.where(g.valid, score, np.float32(0)).astype(np.float32)
    h, w = z.shape
    return _full_metrics(g, p, (h, w)), _upsample(score, int(p.stride_px), h, w)  # type: ignore[return-value]


def _check_disp(disparity_px: npt.ArrayLike, shape: tuple[int, ...]) -> F32:
    d = np.asarray(disparity_px, dtype=np.float32)
    if d.shape != shape:
        raise DepthInputError(f"disparity_px: wanted shape {shape} like the depth, got {d.shape}")
    return d


def _full_metrics(g: _Grid, p: DepthMetricParams, shape: tuple[int, ...]) -> MapMetrics:
    h, w = shape
    s = int(p.stride_px)
    f, v, i, st = (_upsample(m, s, h, w) for m in g.metrics)
    return MapMetrics(f, v, i, st, _upsample(g.valid, s, h, w))  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# clustering and the width check


def _cluster(
    g: _Grid, cand: BoolA, p: DepthMetricParams, grid_px_per_m_at_1m: float
) -> tuple[npt.NDArray[np.int32], int]:
    """Region growing on position + normal: labels (h, w) (-1 = not a candidate), count.

    4-neighbours join when their normals differ by <= cluster_angle_deg and their 3D
    distance is <= cluster_dist_m + 2 grid spacings at their range (so far-away ground,
    sampled sparsely, does not fall apart into single pixels)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    h, w = cand.shape
    idx = np.arange(h * w).reshape(h, w)
    cos_max = math.cos(math.radians(p.cluster_angle_deg))
    rows, cols = [], []
    px, py, pz = g.pts
    nx, ny, nz = g.n_cam
    for sa, sb in (
        ((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
        ((slice(0, -1), slice(None)), (slice(1, None), slice(None))),
    ):
        d2 = (px[sa] - px[sb]) ** 2 + (py[sa] - py[sb]) ** 2 + (pz[sa] - pz[sb]) ** 2
        dot = nx[sa] * nx[sb] + ny[sa] * ny[sb] + nz[sa] * nz[sb]
        lim = np.float32(p.cluster_dist_m) + np.float32(2.0 / grid_px_per_m_at_1m) * pz[sa]
        with np.errstate(invalid="ignore"):
            ok = cand[sa] & cand[sb] & (d2 <= lim * lim) & (dot >= cos_max)
        rows.append(idx[sa][ok])
        cols.append(idx[sb][ok])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    graph = coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(h * w, h * w))
    n_comp, lab = connected_components(graph, directed=False)
    labels = np.where(cand, lab.reshape(h, w), -1).astype(np.int32)
    return labels, int(n_comp)


def _biggest_site(
    g: _Grid, labels: npt.NDArray[np.int32], s: int, r_ned: F64, p: DepthMetricParams
) -> DepthSite | None:
    """Centroid, normal and horizontal convex-hull area of the biggest cluster.

    The hull uses the cluster's boundary pixels only (same hull, far fewer points). When the
    centroid falls outside the cluster (a ring around an obstacle), the site moves to the
    cluster pixel farthest from the cluster's border — never onto a non-candidate pixel.
    """
    from scipy.spatial import ConvexHull, QhullError

    lab = labels[labels >= 0]
    if lab.size == 0:
        return None
    best = int(np.argmax(np.bincount(lab)))
    mask = (labels == best).astype(np.uint8)
    n_pts = int(mask.sum())
    inner = np.asarray(cv2.erode(mask, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0))
    border = mask & (inner == 0)
    br, bc = np.nonzero(border)
    px_, py_, pz_ = (c[br, bc].astype(np.float64) for c in g.pts)
    ned = np.stack((px_, py_, pz_), axis=1) @ r_ned.T
    hull_area = 0.0
    if br.size >= 3:
        try:
            hull_area = float(ConvexHull(ned[:, :2]).volume)
        except QhullError:
            hull_area = 0.0
    bpx = np.stack((bc * s, br * s), axis=1).astype(np.float32)
    hull_px = cv2.convexHull(bpx).reshape(-1, 2).astype(np.float64)
    rr, cc = np.nonzero(mask)
    crow, ccol = float(rr.mean()), float(cc.mean())
    ir, ic = int(round(crow)), int(round(ccol))
    if not mask[ir, ic]:
        dist = cv2.distanceTransform(np.pad(mask, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        ir, ic = (int(v) for v in np.unravel_index(int(np.argmax(dist)), dist.shape))
        crow, ccol = float(ir), float(ic)
    sel = mask.astype(bool)
    nrm = np.array([float(c[sel].mean()) for c in g.n_ned])
    nrm /= max(float(np.linalg.norm(nrm)), 1e-12)
    return DepthSite(
        center_px=(ccol * s, crow * s),
        center_cam_m=(float(g.pts[0][ir, ic]), float(g.pts[1][ir, ic]), float(g.pts[2][ir, ic])),
        normal_ned=(float(nrm[0]), float(nrm[1]), float(nrm[2])),
        hull_area_m2=hull_area,
        hull_px=hull_px,
        n_points=n_pts,
    )


def assess_depth(
    depth_m: npt.ArrayLike,
    cam: CameraIntrinsics,
    r_ned_from_cam: npt.ArrayLike,
    params: DepthMetricParams | None = None,
    disparity_px: npt.ArrayLike | None = None,
    t_s: float = 0.0,
) -> DepthAssessment:
    """Metrics, Bayesian landing score, clustering and the width check for one depth frame.

    Returns a :class:`DepthAssessment`; with too little valid depth (``min_valid_fraction``)
    the result says ``evidence=False`` / ``NO_DEPTH_EVIDENCE`` and carries no site — never a
    site on missing data.
    """
    p = params or DepthMetricParams()
    z = _check_depth(depth_m, cam)
    r = _check_rotation(r_ned_from_cam)
    d = None if disparity_px is None else _check_disp(disparity_px, z.shape)
    h, w = z.shape
    valid_frac = float(np.mean(np.isfinite(z) & (z > 0)))
    if valid_frac < p.min_valid_fraction:
        return _no_evidence(t_s, valid_frac, (h, w), f"valid depth {100 * valid_frac:.1f}% < "
                            f"{100 * p.min_valid_fraction:.1f}% of the frame")
    g = _grid_metrics(z, cam, r, p, d)
    if not g.valid.any():
        return _no_evidence(t_s, valid_frac, (h, w), "no pixel with a fully valid metric window")
    score, pa, pr, pn = bayes_score(g.metrics, p)
    score = np.where(g.valid, score, 0).astype(np.float32)
    cand = g.valid & (score > np.float32(p.candidate_threshold))
    s = int(p.stride_px)
    site = None
    if cand.any():
        labels, _ = _cluster(g, cand, p, cam.fx_px / p.stride_px)
        site = _biggest_site(g, labels, s, r, p)
    up = lambda a: _upsample(a, s, h, w)  # noqa: E731
    metrics = _full_metrics(g, p, (h, w))
    need = p.width_factor * p.vehicle_area_m2
    if site is None:
        verdict, reason = DepthVerdict.NO_CANDIDATES, f"no pixel with landing score > {p.candidate_threshold}"
    elif site.hull_area_m2 < need:
        verdict = DepthVerdict.NOT_WIDE_ENOUGH
        reason = f"biggest cluster hull {site.hull_area_m2:.2f} m² < {need:.2f} m² -> move"
    else:
        verdict, reason = DepthVerdict.OK, f"hull {site.hull_area_m2:.2f} m² >= {need:.2f} m²"
    return DepthAssessment(
        t_s=t_s,
        evidence=True,
        valid_fraction=valid_frac,
        metrics=metrics,
        score=up(score),  # type: ignore[arg-type]
        p_appropriate=up(np.where(g.valid, pa, 0).astype(np.float32)),  # type: ignore[arg-type]
        p_risky=up(np.where(g.valid, pr, 0).astype(np.float32)),  # type: ignore[arg-type]
        p_not=up(np.where(g.valid, pn, 1).astype(np.float32)),  # type: ignore[arg-type]
        candidates=up(cand),  # type: ignore[arg-type]
        site=site,
        verdict=verdict,
        reason=reason,
    )


def _no_evidence(t_s: float, frac: float, shape: tuple[int, int], why: str) -> DepthAssessment:
    zf = np.zeros(shape, dtype=np.float32)
    zb = np.zeros(shape, dtype=bool)
    log.info("depth: no depth evidence (%s)", why)
    return DepthAssessment(
        t_s=t_s,
        evidence=False,
        valid_fraction=frac,
        metrics=MapMetrics(zf, zf, zf, zf, zb),
        score=zf,
        p_appropriate=zf,
        p_risky=zf,
        p_not=np.ones(shape, dtype=np.float32),
        candidates=zb,
        site=None,
        verdict=DepthVerdict.NO_DEPTH_EVIDENCE,
        reason=f"no depth evidence: {why}",
    )
