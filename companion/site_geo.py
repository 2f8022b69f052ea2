"""Flat-ground geolocation of many pixels at once, with their 95 % uncertainty (pure numpy;
split out of :mod:`companion.sites`).

:class:`PoseAtCapture` is the vehicle pose at a frame's capture time with its 1-sigma
uncertainty; :func:`geolocate_flat` maps (N, 2) pixels to ground points north/east of the
vehicle and propagates attitude, height, ground and pixel errors to first order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flight.camera import CameraIntrinsics, Mount, rays_cam_from_pixels, rot_body_to_ned
from flight.geodesy import offset_latlon
from flight.geometry import CameraPose
from flight.pose import GeoPose


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseAtCapture(GeoPose):
    """Vehicle pose at the frame's capture time, with its uncertainty (1-sigma): the
    :class:`flight.pose.GeoPose` fields (positional), then these by keyword."""

    t_s: float
    ground_alt_amsl_m: float
    pos_sigma_m: float = 1.0
    att_sigma_rad: float = math.radians(0.5)
    ground_sigma_m: float = 0.3
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def agl_m(self) -> float:
        return self.alt_amsl_m - self.ground_alt_amsl_m


_CHI2_2_95 = -2.0 * math.log(0.05)  # 95 % of a 2-D Gaussian: semi-axis = sqrt(k * lambda)


@dataclass(frozen=True, slots=True)
class FlatGeolocation:
    """Batch result of :func:`geolocate_flat`: N pixels on flat ground at the pose.

    ``ne_m`` (N, 2): ground points north/east of the vehicle (m); ``valid`` (N,): the ray hits
    the ground within ``max_range_m``; ``ellipse_95_rel_m`` (N,): semi-major axis of the 95 %
    ellipse of the point *relative to the vehicle's own position estimate* (attitude, height,
    ground height and pixel errors; the autopilot flies in that same frame), NaN if invalid.
    """

    ne_m: np.ndarray
    valid: np.ndarray
    ellipse_95_rel_m: np.ndarray


def _ground_ne(cam: CameraIntrinsics, mount: Mount, roll: np.ndarray, pitch: np.ndarray,
               yaw: np.ndarray, height_m: np.ndarray, px: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """(K, N, 2) ground NE offsets and (K, N) ray range for K attitude/height variants of the
    same N pixels (``px`` (K, N, 2)): rays through the pixels, rotated to NED, cut with the
    plane ``height_m`` below the vehicle (tangent plane; the Earth's curvature drop at 100 m
    is < 1 mm)."""
    k, n = px.shape[0], px.shape[1]
    rays = rays_cam_from_pixels(cam, px.reshape(-1, 2)).reshape(k, n, 3)
    r_bc = mount.r_body_from_cam()
    lever = np.asarray(mount.lever_arm_m, dtype=np.float64)
    ne = np.empty((k, n, 2))
    rng = np.empty((k, n))
    for i in range(k):
        r_nb = rot_body_to_ned(float(roll[i]), float(pitch[i]), float(yaw[i]))
        o = r_nb @ lever
        r = rays[i] @ (r_nb @ r_bc).T  # (N, 3) NED
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (float(height_m[i]) - o[2]) / r[:, 2]
        t[r[:, 2] <= 1e-6] = np.inf
        ne[i] = o[:2] + t[:, None] * r[:, :2]
        rng[i] = t
    return ne, rng


def geolocate_flat(cam: CameraIntrinsics, mount: Mount, pose: PoseAtCapture, px: np.ndarray,
                   pixel_sigma_px: float = 1.0, max_range_m: float = 500.0) -> FlatGeolocation:
    """Pixels (N, 2) → flat-ground points in one vectorised pass, with their 95 % relative
    uncertainty by first-order propagation (central differences over roll, pitch, yaw, the
    vehicle's height, the ground height and the pixel; inputs independent).

    The same collinearity model as :func:`flight.geometry.geolocate_pixel` on
    :class:`flight.geometry.FlatGround` (which uses the unscented transform per pixel, ~7 ms
    each on a Pi-class core: too slow for every site of every frame at 10 fps).
    """
    pts = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    n = pts.shape[0]
    if n == 0:
        return FlatGeolocation(np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0))
    h = pose.agl_m
    # variants: nominal, then +/- for roll, pitch, yaw, height (vehicle down + ground), u, v
    da, dh, dp = 1e-4, 1e-3, 0.1
    deltas = [(0, 0, 0, 0, 0, 0)]
    for j, d in ((0, da), (1, da), (2, da), (3, dh), (4, dp), (5, dp)):
        for sgn in (1.0, -1.0):
            v = [0.0] * 6
            v[j] = sgn * d
            deltas.append(tuple(v))  # type: ignore[arg-type]
    dl = np.asarray(deltas)  # (K, 6)
    k = dl.shape[0]
    roll = pose.roll_rad + dl[:, 0]
    pitch = pose.pitch_rad + dl[:, 1]
    yaw = pose.yaw_rad + dl[:, 2]
    height = h + dl[:, 3]
    pxk = np.broadcast_to(pts, (k, n, 2)).copy()
    pxk[:, :, 0] += dl[:, 4][:, None]
    pxk[:, :, 1] += dl[:, 5][:, None]
    ne, rng = _ground_ne(cam, mount, roll, pitch, yaw, height, pxk)
    valid = np.isfinite(rng[0]) & (rng[0] > 0) & (rng[0] <= max_range_m) & (h > 0)
    valid &= np.all(np.isfinite(ne), axis=(0, 2))
    sig = np.array([pose.att_sigma_rad, pose.att_sigma_rad, pose.att_sigma_rad,
                    math.hypot(pose.pos_sigma_m, pose.ground_sigma_m), pixel_sigma_px,
                    pixel_sigma_px])
    steps = np.array([da, da, da, dh, dp, dp])
    with np.errstate(invalid="ignore"):
        jac = (ne[1::2] - ne[2::2]) / (2.0 * steps[:, None, None])  # (6, N, 2)
        js = jac * sig[:, None, None]
        cov = np.einsum("jni,jnk->nik", js, js)  # (N, 2, 2)
        tr = cov[:, 0, 0] + cov[:, 1, 1]
        det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
        lam = 0.5 * tr + np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
        semi = np.sqrt(_CHI2_2_95 * np.maximum(lam, 0.0))
    semi[~valid] = np.nan
    out_ne = ne[0].copy()
    out_ne[~valid] = np.nan
    return FlatGeolocation(out_ne, valid, semi)


# ---------------------------------------------------------------- site tracks' helpers
def camera_pose_of(p: Any) -> CameraPose:
    """A :class:`CameraPose` from a :class:`companion.sites.PoseAtCapture`."""
    return CameraPose(p.lat_deg, p.lon_deg, p.alt_amsl_m, p.roll_rad, p.pitch_rad, p.yaw_rad,
                      p.t_s, np.eye(3) * p.pos_sigma_m**2, np.eye(3) * p.att_sigma_rad**2,
                      tuple(p.vel_ned_mps))


def to_autopilot_frame(lat_deg: float, lon_deg: float, offset_ne_m: tuple[float, float]
                       ) -> tuple[float, float]:
    """An absolute (fused-frame) point moved by the autopilot's frame offset
    (:meth:`companion.capture_pose.CapturePose.frame_offset_ne_m`): what to command."""
    if offset_ne_m == (0.0, 0.0):
        return lat_deg, lon_deg
    return offset_latlon(lat_deg, lon_deg, offset_ne_m[0], offset_ne_m[1])


def fits_margin(ellipse_95_m: float, free_margin_m: float, buffer_m: float) -> bool:
    """A site may be flown to only if its 95 % ellipse fits the clear ground around its
    footprint (the buffer plus the obstacle-free margin): the margin grows with the ellipse."""
    return ellipse_95_m <= buffer_m + max(0.0, free_margin_m)
