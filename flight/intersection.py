"""Space intersection over frames: a ground point from >= 2 rays (one per frame), by weighted
least squares with outlier rejection, refined incrementally as frames arrive.

Each ray i (origin o_i, unit direction d_i, NED m in one :class:`flight.geodesy.LocalFrame`)
contributes the projector ``A_i = I - d_i d_i^T`` weighted by ``w_i = 1 / sigma_perp_i^2``, where
``sigma_perp_i^2 = (range_i * sigma_ang_i)^2 + sigma_origin_i^2`` is the ray's perpendicular
variance at the point (range from the current estimate). Normal equations
``(sum w_i A_i) X = sum w_i A_i o_i``; covariance ``(sum w_i A_i)^-1`` (Hartley & Zisserman,
*Multiple View Geometry*, §12 "midpoint"/linear-LS triangulation; McGlone (ed.), *Manual of
Photogrammetry*, §3.3 space intersection). Outliers: a ray whose squared perpendicular
distance / sigma_perp^2 exceeds chi2(2) at ``gate_probability`` is dropped, worst first,
while >= 2 rays remain.

Incremental (:class:`IncrementalIntersection`): earlier rays (poses) stay fixed; the
normal-equation sums are kept, a new ray is gated against the current estimate and its
predicted covariance before it is added. Common-mode pose errors (a GPS bias shared by all
frames) are not observable from the rays and are not in this covariance — add them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

from flight.camera import CameraIntrinsics, Mount, r_ned_from_cam, rays_cam_from_pixels
from flight.geodesy import LocalFrame, r_frame_from_local_ned
from flight.geometry import CameraPose, GeometryError

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class Ray:
    """origin_ned_m (3,), direction_ned (3,) (normalised here), sigma_ang_rad (> 0, angular
    1-sigma perpendicular to the ray, per axis), sigma_origin_m (>= 0, per axis), t_s."""

    origin_ned_m: F64
    direction_ned: F64
    sigma_ang_rad: float
    sigma_origin_m: float = 0.0
    t_s: float = 0.0

    def __post_init__(self) -> None:
        o = np.asarray(self.origin_ned_m, dtype=np.float64).reshape(3)
        d = np.asarray(self.direction_ned, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
            raise ValueError("Ray origin/direction must be finite")
        n = float(np.linalg.norm(d))
        if n < 1e-12:
            raise ValueError("Ray direction has zero norm")
        if not (math.isfinite(self.sigma_ang_rad) and self.sigma_ang_rad > 0):
            raise ValueError(f"Ray.sigma_ang_rad must be > 0, got {self.sigma_ang_rad}")
        if not (math.isfinite(self.sigma_origin_m) and self.sigma_origin_m >= 0):
            raise ValueError(f"Ray.sigma_origin_m must be >= 0, got {self.sigma_origin_m}")
        object.__setattr__(self, "origin_ned_m", o)
        object.__setattr__(self, "direction_ned", d / n)


@dataclass(frozen=True, slots=True)
class IntersectionResult:
    """point_ned_m (3,), cov_ned_m2 (3, 3), rays used / rejected (indices into the input),
    normalised residuals (chi2 with 2 dof each, one per used ray), condition number."""

    point_ned_m: F64
    cov_ned_m2: F64
    used: tuple[int, ...]
    rejected: tuple[int, ...]
    nres2: tuple[float, ...]
    cond: float


def _perp(ray: Ray, x: F64) -> tuple[F64, float]:
    """Perpendicular offset of x from the ray (3,) and the range along it."""
    v = x - ray.origin_ned_m
    t = float(v @ ray.direction_ned)
    return v - t * ray.direction_ned, t


def _var(ray: Ray, rng: float) -> float:
    return (max(rng, 0.0) * ray.sigma_ang_rad) ** 2 + ray.sigma_origin_m**2


def _solve(rays: Sequence[Ray], ranges: Sequence[float]) -> tuple[F64, F64, float]:
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for r, rng in zip(rays, ranges, strict=True):
        w = 1.0 / max(_var(r, rng), 1e-18)
        p = np.eye(3) - np.outer(r.direction_ned, r.direction_ned)
        a += w * p
        b += w * p @ r.origin_ned_m
    cond = float(np.linalg.cond(a))
    if not math.isfinite(cond) or cond > 1e12:
        raise GeometryError(f"rays are (nearly) parallel: normal matrix condition {cond:.3g}")
    x: F64 = np.asarray(np.linalg.solve(a, b), dtype=np.float64)
    cov: F64 = np.asarray(np.linalg.inv(a), dtype=np.float64)
    return x, cov, cond


def _initial_ranges(rays: Sequence[Ray]) -> list[float]:
    # unweighted solve (equal weights) to get ranges for the weights
    x, _, _ = _solve([Ray(r.origin_ned_m, r.direction_ned, 1.0, 0.0) for r in rays], [1.0] * len(rays))
    return [max(_perp(r, x)[1], 1e-3) for r in rays]


def triangulate(
    rays: Sequence[Ray], *, gate_probability: float = 0.999, iterations: int = 3
) -> IntersectionResult:
    """Weighted LS intersection of >= 2 rays with chi-square outlier rejection."""
    if len(rays) < 2:
        raise GeometryError(f"intersection needs at least 2 rays, got {len(rays)}")
    if not 0.5 < gate_probability < 1.0:
        raise ValueError(f"gate_probability must be in (0.5, 1), got {gate_probability}")
    gate = float(chi2.ppf(gate_probability, 2))
    idx = list(range(len(rays)))
    rejected: list[int] = []
    while True:
        use = [rays[i] for i in idx]
        ranges = _initial_ranges(use)
        for _ in range(iterations):
            x, cov, cond = _solve(use, ranges)
            ranges = [max(_perp(r, x)[1], 1e-3) for r in use]
        nres = [float(_perp(r, x)[0] @ _perp(r, x)[0]) / _var(r, rng) for r, rng in zip(use, ranges, strict=True)]
        worst = int(np.argmax(nres))
        if nres[worst] > gate and len(idx) > 2:
            rejected.append(idx.pop(worst))
            continue
        return IntersectionResult(x, cov, tuple(idx), tuple(rejected), tuple(nres), cond)


class IncrementalIntersection:
    """Site position refined as frames arrive; earlier rays stay fixed (their weights are set
    once, from the estimate when they were added). ``add`` returns whether the ray was
    accepted; before 2 rays are in, everything is accepted; afterwards a ray whose residual to
    the current estimate exceeds the chi2(2) gate of its predicted variance
    (sigma_perp^2 + the estimate's covariance across the ray) is rejected."""

    def __init__(self, gate_probability: float = 0.999, prior_range_m: float = 30.0) -> None:
        if not 0.5 < gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0.5, 1), got {gate_probability}")
        if not prior_range_m > 0:
            raise ValueError(f"prior_range_m must be > 0, got {prior_range_m}")
        self._gate = float(chi2.ppf(gate_probability, 2))
        self._prior_range = prior_range_m
        self._a = np.zeros((3, 3))
        self._b = np.zeros(3)
        self.rays: list[Ray] = []
        self.rejected: list[Ray] = []
        self._x: F64 | None = None
        self._cov: F64 | None = None

    def add(self, ray: Ray) -> bool:
        d = ray.direction_ned
        p = np.eye(3) - np.outer(d, d)
        if self._x is not None and self._cov is not None:
            off, rng = _perp(ray, self._x)
            if rng <= 0:
                self.rejected.append(ray)
                return False
            # 2-D residual in the plane perpendicular to the ray
            e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(d, e1)
            basis = np.stack((e1, e2))
            s = basis @ self._cov @ basis.T + np.eye(2) * _var(ray, rng)
            r2 = basis @ off
            if float(r2 @ np.linalg.solve(s, r2)) > self._gate:
                self.rejected.append(ray)
                return False
        else:
            rng = self._prior_range
        w = 1.0 / max(_var(ray, rng), 1e-18)
        self._a += w * p
        self._b += w * p @ ray.origin_ned_m
        self.rays.append(ray)
        if len(self.rays) == 2:  # re-weight the first two with ranges from a first solve
            x, _, _ = _solve(self.rays, _initial_ranges(self.rays))
            self._a = np.zeros((3, 3))
            self._b = np.zeros(3)
            for r in self.rays:
                w = 1.0 / max(_var(r, max(_perp(r, x)[1], 1e-3)), 1e-18)
                pr = np.eye(3) - np.outer(r.direction_ned, r.direction_ned)
                self._a += w * pr
                self._b += w * pr @ r.origin_ned_m
        if len(self.rays) >= 2:
            cond = float(np.linalg.cond(self._a))
            if math.isfinite(cond) and cond < 1e12:
                self._x = np.asarray(np.linalg.solve(self._a, self._b), dtype=np.float64)
                self._cov = np.asarray(np.linalg.inv(self._a), dtype=np.float64)
        return True

    @property
    def estimate(self) -> tuple[F64, F64] | None:
        """(point_ned_m, cov_ned_m2) once two non-parallel rays are in, else None."""
        if self._x is None or self._cov is None:
            return None
        return self._x.copy(), self._cov.copy()


def ray_from_pixel(
    cam: CameraIntrinsics, mount: Mount, pose: CameraPose, px: tuple[float, float],
    frame: LocalFrame, *, pixel_sigma_px: float = 1.0,
) -> Ray:
    """The pixel's ray in ``frame``: origin at the camera centre, isotropic angular sigma from
    the pose's attitude covariance (mean of its diagonal) and the pixel sigma over the focal
    length, origin sigma from the pose's position covariance (mean of its diagonal)."""
    if not (math.isfinite(px[0]) and math.isfinite(px[1])):
        raise ValueError(f"pixel must be finite, got {px}")
    rot = r_frame_from_local_ned(frame, pose.lat_deg, pose.lon_deg)
    r_nc = rot @ r_ned_from_cam(pose.roll_rad, pose.pitch_rad, pose.yaw_rad, mount)
    r_nb = r_nc @ mount.r_body_from_cam().T
    veh = frame.to_ned(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
    origin = veh + r_nb @ np.asarray(mount.lever_arm_m)
    d = r_nc @ rays_cam_from_pixels(cam, px)[0]
    f = 0.5 * (cam.fx_px + cam.fy_px)
    s_ang = math.sqrt(float(np.trace(pose.cov_att_rad2)) / 3.0 + (pixel_sigma_px / f) ** 2)
    s_org = math.sqrt(float(np.trace(pose.cov_pos_ned_m2)) / 3.0)
    return Ray(origin, d, max(s_ang, 1e-9), s_org, pose.t_s)


class TangentFrame:
    """The tracker's local frame: equirectangular NED about (lat0, lon0, height 0) with the
    WGS84 radii there (:meth:`flight.geodesy.LocalFrame.radii_m`). Within 1 km of the origin
    it differs from the exact tangent plane by < 1 cm horizontally and its vertical by
    < 0.01 deg — and it costs microseconds where pymap3d costs 0.1 ms per point."""

    def __init__(self, lat0_deg: float, lon0_deg: float) -> None:
        m_r, n_r = LocalFrame(lat0_deg, lon0_deg, 0.0).radii_m()
        self.lat0_deg, self.lon0_deg, self.alt0_m = lat0_deg, lon0_deg, 0.0
        self._m = m_r
        self._n = n_r * math.cos(math.radians(lat0_deg))

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> F64:
        return np.array([math.radians(lat_deg - self.lat0_deg) * self._m,
                         math.radians(lon_deg - self.lon0_deg) * self._n, self.alt0_m - alt_m])

    def to_geodetic(self, ned: npt.ArrayLike) -> tuple[float, float, float]:
        n, e, d = (float(x) for x in np.asarray(ned, dtype=np.float64).reshape(3))
        return (self.lat0_deg + math.degrees(n / self._m),
                self.lon0_deg + math.degrees(e / self._n), self.alt0_m - d)
