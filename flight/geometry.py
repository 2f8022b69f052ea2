"""Collinearity geometry: pixel <-> ground for a camera on a vehicle.

Collinearity equations (e.g. Kraus, *Photogrammetry* vol. 1, ch. 4; McGlone (ed.), *Manual of
Photogrammetry*, 6th ed., ch. 3): a ground point ``X`` (NED), the camera centre ``C`` and the
image point are collinear, ``x_cam ~ R_ned_from_cam^T (X - C)``, then pinhole + OpenCV
distortion (:mod:`flight.camera`). Inverse: the pixel's ray ``C + t * R_ned_from_cam @ ray_cam``
intersected with the ground.

Ground models (all heights WGS84 ellipsoidal / the autopilot's AMSL, m):

* :class:`FlatGround` — the surface of constant height ``alt_amsl_m`` (e.g. home altitude);
  the ellipsoid's curvature is included (quadratic in range, see
  :meth:`flight.geodesy.LocalFrame.curvature_drop_m`), so the intersection's geodetic height is
  ``alt_amsl_m`` to ~1e-6 m.
* :class:`AglGround` — flat ground ``agl_m`` below the vehicle reference point (rangefinder;
  the caller tilt-compensates the slant range). Vehicle height error is common-mode with it.
* :class:`ElevationGround` — a height raster on a local NED grid, intersected by ray marching
  (half-cell steps) and Brent refinement to 1e-9 m.

Stable high-level API for the companion app: :func:`geolocate_pixel` (point + GSD + 95 %
ellipse, never raises on geometry, flags ``valid=False`` with a ``reason``),
:func:`project_to_pixel`, :func:`image_footprint`, :func:`polygon_px_to_latlon`.
:class:`CameraPose` is built by :mod:`flight.posebuffer` from the fusion output and the
autopilot attitude at capture time. The pose, the ground models and the errors are
:mod:`flight.geometry_models` (re-exported here).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from flight.camera import (
    CameraIntrinsics,
    Mount,
    pixels_from_normalized,
    r_ned_from_cam,
    rays_cam_from_pixels,
    rot_body_to_ned,
)
from flight.errors import TelemetryInvalid
from flight.geodesy import LocalFrame, r_frame_from_local_ned
from flight.geometry_models import (
    AglGround,
    CameraPose,
    ElevationGround,
    FlatGround,
    GeometryError,
    Ground,
    PointBehindCamera,
    RayMissesGround,
)
from flight.uncertainty import Ellipse, ellipse_from_cov, unscented_transform

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]

DEFAULT_MAX_RANGE_M = 2000.0
_MIN_DESCENT = 1e-9  # |ray down component| below this counts as parallel to the ground




@dataclass(frozen=True, slots=True)
class _Ctx:
    """Working frame and vehicle position in it for one pose + ground."""

    frame: LocalFrame
    veh_ned: F64
    m_radius: float
    n_radius: float
    r_frame_from_veh: F64  # vehicle-local NED -> frame NED (identity for flat grounds)


def _context(pose: CameraPose, ground: Ground) -> _Ctx:
    if isinstance(ground, ElevationGround):
        frame = ground.frame
        veh = frame.to_ned(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
        rot = r_frame_from_local_ned(frame, pose.lat_deg, pose.lon_deg)
    else:
        frame = LocalFrame(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
        veh = np.zeros(3)
        rot = np.eye(3)
    m, n = frame.radii_m()
    return _Ctx(frame, veh, m, n, rot)


def _drop(ctx: _Ctx, n: F64 | float, e: F64 | float) -> F64 | float:
    return n * n / (2.0 * ctx.m_radius) + e * e / (2.0 * ctx.n_radius)  # type: ignore[operator]


def _intersect_flat(ctx: _Ctx, o: F64, r: F64, ground_down_m: float, max_range_m: float) -> float:
    """Smallest t > 0 with o_d + t r_d = D + drop(o_ne + t r_ne) (quadratic, stable form)."""
    mr, nr = ctx.m_radius, ctx.n_radius
    a = -(r[0] * r[0] / (2 * mr) + r[1] * r[1] / (2 * nr))
    b = r[2] - (o[0] * r[0] / mr + o[1] * r[1] / nr)
    c = o[2] - ground_down_m - (o[0] * o[0] / (2 * mr) + o[1] * o[1] / (2 * nr))
    if c >= 0.0:
        raise RayMissesGround(f"camera is not above the ground (height above it {-c:.3f} m)")
    if b <= _MIN_DESCENT:
        dep = math.degrees(math.asin(max(-1.0, min(1.0, float(r[2])))))
        raise RayMissesGround(
            f"ray at or above the horizon / parallel to the ground (depression {dep:.4f} deg)"
        )
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        raise RayMissesGround("ray passes over the horizon (earth curvature)")
    t = 2.0 * c / (-b - math.sqrt(disc))
    if not (t > 0.0 and math.isfinite(t)):
        raise RayMissesGround(f"no forward intersection (t = {t})")
    if t > max_range_m:
        raise RayMissesGround(f"intersection at range {t:.1f} m beyond max_range_m={max_range_m}")
    return float(t)


def _intersect_raster(
    ground: ElevationGround, ctx: _Ctx, o: F64, r: F64, dh: float, max_range_m: float
) -> float:
    """Ray marching in half-cell steps, then Brent's method on the bracketing step."""
    from scipy.optimize import brentq

    alt0 = ctx.frame.alt0_m

    def g(t: F64 | float) -> F64:
        p_n = o[0] + np.asarray(t) * r[0]
        p_e = o[1] + np.asarray(t) * r[1]
        terrain_down = alt0 - (ground.height_at(p_n, p_e) + dh) + _drop(ctx, p_n, p_e)
        return np.asarray(o[2] + np.asarray(t) * r[2] - terrain_down)

    g0 = float(g(0.0))
    if not math.isfinite(g0):
        raise RayMissesGround("camera is outside the elevation raster")
    if g0 >= 0.0:
        raise RayMissesGround(f"camera is not above the terrain ({-g0:.3f} m)")
    step = 0.5 * ground.cell_m
    t_lo = 0.0
    chunk = 256
    while t_lo < max_range_m:
        ts: F64 = np.asarray(t_lo + step * np.arange(1, chunk + 1), dtype=np.float64)
        gs = g(ts)
        hit = np.flatnonzero(gs >= 0.0)
        nan = np.flatnonzero(~np.isfinite(gs))
        if hit.size and (not nan.size or hit[0] < nan[0]):
            k = int(hit[0])
            a = t_lo if k == 0 else float(ts[k - 1])
            b = float(ts[k])
            t = float(brentq(lambda s: float(g(s)), a, b, xtol=1e-10, rtol=1e-14))
            if t > max_range_m:
                break
            return t
        if nan.size:
            raise RayMissesGround("ray leaves the elevation raster before meeting the terrain")
        t_lo = float(ts[-1])
    raise RayMissesGround(f"no terrain intersection within max_range_m={max_range_m}")


def _ray_ground(
    cam: CameraIntrinsics,
    mount: Mount,
    ground: Ground,
    ctx: _Ctx,
    x: F64,
    max_range_m: float,
) -> tuple[F64, float]:
    """Ground point (NED in ctx.frame) and range for the perturbable input vector
    x = [veh_n, veh_e, veh_d, roll, pitch, yaw, dh_ground, dt_sync, px_x, px_y]
    (vehicle position absolute in ctx.frame; dt_sync already multiplied into position by
    the caller's closure)."""
    r_nb = ctx.r_frame_from_veh @ rot_body_to_ned(x[3], x[4], x[5])
    r_nc = r_nb @ mount.r_body_from_cam()
    origin = x[:3] + r_nb @ np.asarray(mount.lever_arm_m)
    ray = r_nc @ rays_cam_from_pixels(cam, x[8:10])[0]
    if isinstance(ground, FlatGround):
        d = ctx.frame.alt0_m - (ground.alt_amsl_m + x[6])
        t = _intersect_flat(ctx, origin, ray, d, max_range_m)
    elif isinstance(ground, AglGround):
        d = x[2] + ground.agl_m - x[6]
        t = _intersect_flat(ctx, origin, ray, d, max_range_m)
    else:
        t = _intersect_raster(ground, ctx, origin, ray, float(x[6]), max_range_m)
    return origin + t * ray, t


def _nominal_x(pose: CameraPose, ctx: _Ctx, px: tuple[float, float]) -> F64:
    return np.array([*ctx.veh_ned, pose.roll_rad, pose.pitch_rad, pose.yaw_rad, 0.0, 0.0,
                     float(px[0]), float(px[1])], dtype=np.float64)


def intersect_pixel_ned(
    cam: CameraIntrinsics,
    mount: Mount,
    pose: CameraPose,
    px: tuple[float, float],
    ground: Ground,
    *,
    max_range_m: float = DEFAULT_MAX_RANGE_M,
) -> tuple[LocalFrame, F64, float]:
    """Low-level pixel -> ground: ``(frame, point_ned (3,), range_m)``; raises
    :class:`RayMissesGround` / TelemetryInvalid. ``frame`` is the pose's own local frame for
    flat grounds and the raster's frame for :class:`ElevationGround`."""
    if not (math.isfinite(px[0]) and math.isfinite(px[1])):
        raise TelemetryInvalid(f"pixel must be finite, got {px}")
    ctx = _context(pose, ground)
    p, t = _ray_ground(cam, mount, ground, ctx, _nominal_x(pose, ctx, px), max_range_m)
    return ctx.frame, p, t


def intersect_pixel(
    cam: CameraIntrinsics, mount: Mount, pose: CameraPose, px: tuple[float, float],
    ground: Ground, *, max_range_m: float = DEFAULT_MAX_RANGE_M,
) -> tuple[float, float, float]:
    """Pixel -> ``(lat_deg, lon_deg, alt_m)`` on the ground; raises on a miss."""
    frame, p, _ = intersect_pixel_ned(cam, mount, pose, px, ground, max_range_m=max_range_m)
    return frame.to_geodetic(p)


def project_to_pixel(
    cam: CameraIntrinsics, mount: Mount, pose: CameraPose,
    lat_deg: float, lon_deg: float, alt_m: float,
) -> tuple[float, float]:
    """Ground -> distorted pixel (collinearity). Raises :class:`PointBehindCamera`."""
    frame = LocalFrame(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
    p = frame.to_ned(lat_deg, lon_deg, alt_m)
    return project_ned_to_pixel(cam, mount, pose, p, frame)


def project_ned_to_pixel(
    cam: CameraIntrinsics, mount: Mount, pose: CameraPose, point_ned: npt.ArrayLike,
    frame: LocalFrame,
) -> tuple[float, float]:
    """NED point in ``frame`` -> distorted pixel. Raises :class:`PointBehindCamera`."""
    r_nb = r_frame_from_local_ned(frame, pose.lat_deg, pose.lon_deg) @ rot_body_to_ned(
        pose.roll_rad, pose.pitch_rad, pose.yaw_rad)
    veh = frame.to_ned(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
    origin = veh + r_nb @ np.asarray(mount.lever_arm_m)
    r_nc = r_nb @ mount.r_body_from_cam()
    pc = r_nc.T @ (np.asarray(point_ned, dtype=np.float64).reshape(3) - origin)
    if not pc[2] > 1e-9:
        raise PointBehindCamera(f"point is behind the camera (z_cam = {pc[2]:.3f} m)")
    uv = pixels_from_normalized(cam, pc[:2] / pc[2])[0]
    return float(uv[0]), float(uv[1])


@dataclass(frozen=True, slots=True)
class GroundPoint:
    """Result of :func:`geolocate_pixel`.

    lat_deg/lon_deg/alt_amsl_m: the ground point (NaN when invalid); t_s: pose time;
    cov_ne_m2: 2x2 absolute horizontal covariance (m^2, north/east) — includes the pose's own
    position error; ellipse_95: its 95 % ellipse. cov_ne_rel_m2 / ellipse_95_rel: the error of
    the point *relative to the vehicle position estimate the pose came from* (what matters when
    the autopilot is commanded in its own GPS-based frame — see bench/geolocation.py);
    offset_ne_m: point minus vehicle position (m); gsd_m: sqrt of the ground area one pixel
    covers (m); range_m: camera-to-point distance (m); valid / reason.
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    t_s: float
    cov_ne_m2: tuple[tuple[float, float], tuple[float, float]]
    ellipse_95: Ellipse
    cov_ne_rel_m2: tuple[tuple[float, float], tuple[float, float]]
    ellipse_95_rel: Ellipse
    offset_ne_m: tuple[float, float]
    gsd_m: float
    range_m: float
    valid: bool
    reason: str = ""

    @classmethod
    def invalid(cls, t_s: float, reason: str) -> GroundPoint:
        nan = math.nan
        e = Ellipse(nan, nan, nan)
        c = ((nan, nan), (nan, nan))
        return cls(nan, nan, nan, t_s, c, e, c, e, (nan, nan), nan, nan, False, reason)


def _tup2(c: F64) -> tuple[tuple[float, float], tuple[float, float]]:
    return ((float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1])))


def geolocate_pixel(
    cam: CameraIntrinsics,
    mount: Mount,
    pose: CameraPose,
    px: tuple[float, float],
    ground: Ground,
    *,
    pixel_sigma_px: float = 1.0,
    time_sync_sigma_s: float = 0.0,
    vel_ned_mps: tuple[float, float, float] | None = None,
    max_range_m: float = DEFAULT_MAX_RANGE_M,
) -> GroundPoint:
    """Pixel -> ground point with GSD and uncertainty (the companion's entry point).

    Errors propagated by the unscented transform (:mod:`flight.uncertainty`): pose position
    (``pose.cov_pos_ned_m2``), attitude (``pose.cov_att_rad2``), ground height (``sigma_m``),
    time sync (``time_sync_sigma_s`` x velocity — ``vel_ned_mps`` or ``pose.vel_ned_mps``) and
    pixel (``pixel_sigma_px`` isotropic). Inputs are assumed mutually independent.
    Never raises for geometry: a ray that misses the ground, a non-finite pixel or a pixel
    outside the image returns ``valid=False`` with ``reason``.
    """
    if not (math.isfinite(pixel_sigma_px) and pixel_sigma_px >= 0):
        raise ValueError(f"pixel_sigma_px must be finite and >= 0, got {pixel_sigma_px}")
    if not (math.isfinite(time_sync_sigma_s) and time_sync_sigma_s >= 0):
        raise ValueError(f"time_sync_sigma_s must be finite and >= 0, got {time_sync_sigma_s}")
    try:
        pxf = (float(px[0]), float(px[1]))
    except (TypeError, ValueError, IndexError):
        return GroundPoint.invalid(pose.t_s, f"pixel must be two numbers, got {px!r}")
    if not (math.isfinite(pxf[0]) and math.isfinite(pxf[1])):
        return GroundPoint.invalid(pose.t_s, f"pixel not finite: {pxf}")
    if not (-0.5 <= pxf[0] <= cam.width_px - 0.5 and -0.5 <= pxf[1] <= cam.height_px - 0.5):
        return GroundPoint.invalid(
            pose.t_s, f"pixel {pxf} outside the {cam.width_px}x{cam.height_px} image"
        )
    vel = np.asarray(pose.vel_ned_mps if vel_ned_mps is None else vel_ned_mps, dtype=np.float64)
    if vel.shape != (3,) or not np.all(np.isfinite(vel)):
        return GroundPoint.invalid(pose.t_s, f"vel_ned_mps not 3 finite values: {vel_ned_mps}")
    try:
        ctx = _context(pose, ground)
    except (TelemetryInvalid, GeometryError) as exc:
        return GroundPoint.invalid(pose.t_s, str(exc))
    x0 = _nominal_x(pose, ctx, pxf)
    try:
        p0, rng = _ray_ground(cam, mount, ground, ctx, x0, max_range_m)
    except GeometryError as exc:
        return GroundPoint.invalid(pose.t_s, str(exc))

    def fn(x: F64) -> F64:
        xx = x.copy()
        xx[:3] = xx[:3] + vel * x[7]
        return _ray_ground(cam, mount, ground, ctx, xx, max_range_m * 1.5)[0][:2]

    cov = np.zeros((10, 10))
    cov[:3, :3] = pose.cov_pos_ned_m2
    cov[3:6, 3:6] = pose.cov_att_rad2
    cov[6, 6] = ground.sigma_m**2
    cov[7, 7] = time_sync_sigma_s**2
    cov[8, 8] = cov[9, 9] = pixel_sigma_px**2
    try:
        _, c_abs, cross = unscented_transform(fn, x0, cov)
    except GeometryError as exc:
        return GroundPoint.invalid(pose.t_s, f"uncertainty: a sigma point misses the ground ({exc})")
    # relative to the vehicle's position estimate: error of (point - vehicle) in NE
    p_ne = cov[:2, :2]
    c_rel = c_abs - cross[:2, :].T - cross[:2, :] + p_ne
    c_rel = 0.5 * (c_rel + c_rel.T)
    try:
        gsd = _gsd(cam, mount, ground, ctx, x0, p0, max_range_m * 1.5)
    except GeometryError:
        gsd = math.nan
    lat, lon, alt = ctx.frame.to_geodetic(p0)
    off = p0[:2] - ctx.veh_ned[:2]
    return GroundPoint(
        lat, lon, alt, pose.t_s, _tup2(c_abs), ellipse_from_cov(c_abs), _tup2(c_rel),
        ellipse_from_cov(c_rel), (float(off[0]), float(off[1])), gsd, rng, True, "",
    )


def _gsd(cam: CameraIntrinsics, mount: Mount, ground: Ground, ctx: _Ctx, x0: F64, p0: F64,
         max_range_m: float) -> float:
    xu = x0.copy()
    xu[8] += 0.5
    xv = x0.copy()
    xv[9] += 0.5
    xu2 = x0.copy()
    xu2[8] -= 0.5
    xv2 = x0.copy()
    xv2[9] -= 0.5
    du = _ray_ground(cam, mount, ground, ctx, xu, max_range_m)[0] - \
        _ray_ground(cam, mount, ground, ctx, xu2, max_range_m)[0]
    dv = _ray_ground(cam, mount, ground, ctx, xv, max_range_m)[0] - \
        _ray_ground(cam, mount, ground, ctx, xv2, max_range_m)[0]
    return float(math.sqrt(np.linalg.norm(np.cross(du, dv))))


def gsd_at_pixel(cam: CameraIntrinsics, mount: Mount, pose: CameraPose, px: tuple[float, float],
                 ground: Ground, *, max_range_m: float = DEFAULT_MAX_RANGE_M) -> float:
    """Ground sample distance (m/px) at a pixel: sqrt of the ground area of the 1x1 px cell
    centred on it (central differences). Raises :class:`RayMissesGround`."""
    ctx = _context(pose, ground)
    x0 = _nominal_x(pose, ctx, px)
    p0, _ = _ray_ground(cam, mount, ground, ctx, x0, max_range_m)
    return _gsd(cam, mount, ground, ctx, x0, p0, max_range_m)


@dataclass(frozen=True, slots=True)
class Footprint:
    """Image footprint on the ground: polygon of (lat_deg, lon_deg) vertices following the
    image border clockwise from the top-left corner; ``clipped`` when some border rays miss the
    ground within max_range_m (those vertices are placed at max_range_m horizontally along the
    ray's azimuth, so the polygon is a bounded under-statement of what is visible)."""

    polygon_latlon: tuple[tuple[float, float], ...]
    clipped: bool


def image_footprint(
    cam: CameraIntrinsics, mount: Mount, pose: CameraPose, ground: Ground,
    *, n_per_edge: int = 8, max_range_m: float = 500.0,
) -> Footprint:
    """Ground footprint of the whole image (border sampled with ``n_per_edge`` >= 1 points
    per edge, so distortion bends the edges correctly)."""
    if n_per_edge < 1:
        raise ValueError(f"n_per_edge must be >= 1, got {n_per_edge}")
    w, h = cam.width_px - 0.5, cam.height_px - 0.5
    s = np.linspace(0.0, 1.0, n_per_edge + 1)[:-1]
    border = (
        [(-0.5 + (w + 0.5) * a, -0.5) for a in s]
        + [(w, -0.5 + (h + 0.5) * a) for a in s]
        + [(w - (w + 0.5) * a, h) for a in s]
        + [(-0.5, h - (h + 0.5) * a) for a in s]
    )
    ctx = _context(pose, ground)
    r_nb = ctx.r_frame_from_veh @ rot_body_to_ned(pose.roll_rad, pose.pitch_rad, pose.yaw_rad)
    r_nc = r_nb @ mount.r_body_from_cam()
    out: list[tuple[float, float]] = []
    clipped = False
    for u, v in border:
        x0 = _nominal_x(pose, ctx, (u, v))
        try:
            p, _ = _ray_ground(cam, mount, ground, ctx, x0, max_range_m)
        except GeometryError:
            clipped = True
            ray = r_nc @ rays_cam_from_pixels(cam, (u, v))[0]
            hz = math.hypot(ray[0], ray[1])
            if hz < 1e-12:
                continue
            origin = ctx.veh_ned + r_nb @ np.asarray(mount.lever_arm_m)
            p = origin + np.array([ray[0] / hz * max_range_m, ray[1] / hz * max_range_m, 0.0])
        lat, lon, _ = ctx.frame.to_geodetic(p)
        out.append((lat, lon))
    return Footprint(tuple(out), clipped)


def polygon_px_to_latlon(
    cam: CameraIntrinsics, mount: Mount, pose: CameraPose, polygon_px: npt.ArrayLike,
    ground: Ground, *, max_range_m: float = DEFAULT_MAX_RANGE_M,
) -> tuple[tuple[float, float], ...]:
    """Site polygon (N, 2) px -> ((lat_deg, lon_deg), ...). Raises :class:`RayMissesGround`
    naming the first vertex whose ray misses."""
    pts = np.asarray(polygon_px, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(pts)):
        raise TelemetryInvalid("polygon vertices must be finite")
    ctx = _context(pose, ground)
    out = []
    for i, (u, v) in enumerate(pts):
        try:
            p, _ = _ray_ground(cam, mount, ground, ctx, _nominal_x(pose, ctx, (u, v)), max_range_m)
        except RayMissesGround as exc:
            raise RayMissesGround(f"polygon vertex {i} ({u:.1f}, {v:.1f}) px: {exc}") from exc
        lat, lon, _ = ctx.frame.to_geodetic(p)
        out.append((lat, lon))
    return tuple(out)


def camera_rotation(pose: CameraPose, mount: Mount) -> F64:
    """Camera -> NED rotation (3x3) of a pose and mount."""
    return r_ned_from_cam(pose.roll_rad, pose.pitch_rad, pose.yaw_rad, mount)
