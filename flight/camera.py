"""Camera model and frame conventions shared by geolocation (``flight.geometry``) and the
synthetic camera (``sitl.camera``): both must use these functions so they agree exactly.

Frames
------
* NED: local North-East-Down about a reference point (metres).
* body FRD: x forward (nose), y right, z down. ``rot_body_to_ned(roll, pitch, yaw)`` is the
  ZYX (yaw-pitch-roll) Euler rotation, the autopilots' ATTITUDE convention.
* camera: x right, y down, z forward along the optical axis (OpenCV).
* Default mount: nadir, the top of the image toward the nose, so camera x = body y,
  camera y = -body x, camera z = body z (``R_BODY_FROM_CAM_NADIR``).
* Mount angles (:class:`Mount`) rotate the camera relative to that nadir default, expressed
  as ZYX Euler angles in the body frame: ``R_body_from_cam = R_zyx(yaw, pitch, roll) @
  R_BODY_FROM_CAM_NADIR``. A positive mount pitch tilts the optical axis toward the nose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]

R_BODY_FROM_CAM_NADIR: F64 = np.array(
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=np.float64
)


def rot_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> F64:
    """3x3 rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (maps body vectors into the parent)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ],
        dtype=np.float64,
    )


def rot_body_to_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> F64:
    """Body FRD -> NED rotation for an autopilot attitude (ZYX Euler, radians)."""
    return rot_zyx(roll_rad, pitch_rad, yaw_rad)


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics with OpenCV distortion ``(k1, k2, p1, p2, k3)``.

    fx_px, fy_px: focal lengths, px (> 0); cx_px, cy_px: principal point, px;
    width_px, height_px: image size, px (>= 2).
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "cx_px", "cy_px"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"CameraIntrinsics.{name} must be finite, got {v}")
        if self.fx_px <= 0 or self.fy_px <= 0:
            raise ValueError(f"CameraIntrinsics focal lengths must be > 0, got {self.fx_px}, {self.fy_px}")
        if self.width_px < 2 or self.height_px < 2:
            raise ValueError(f"CameraIntrinsics image size must be >= 2x2, got {self.width_px}x{self.height_px}")
        if len(self.dist) not in (4, 5, 8, 12, 14) or not all(math.isfinite(d) for d in self.dist):
            raise ValueError(f"CameraIntrinsics.dist must be 4/5/8/12/14 finite values, got {self.dist}")

    @classmethod
    def from_fov(cls, width_px: int, height_px: int, hfov_deg: float) -> CameraIntrinsics:
        """Square-pixel, centred, undistorted camera with horizontal FOV ``hfov_deg`` (0, 180)."""
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"hfov_deg must be in (0, 180), got {hfov_deg}")
        f = (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0, width_px, height_px)

    @property
    def K(self) -> F64:
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )

    @property
    def dist_array(self) -> F64:
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.dist)


@dataclass(frozen=True, slots=True)
class Mount:
    """Camera mount relative to the nadir default: ZYX Euler angles (rad) in the body frame
    and the lever arm from the vehicle's reference point to the camera centre (body FRD, m)."""

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    lever_arm_m: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        vals = (self.roll_rad, self.pitch_rad, self.yaw_rad, *self.lever_arm_m)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"Mount values must be finite, got {vals}")

    def r_body_from_cam(self) -> F64:
        return rot_zyx(self.roll_rad, self.pitch_rad, self.yaw_rad) @ R_BODY_FROM_CAM_NADIR


def r_ned_from_cam(roll_rad: float, pitch_rad: float, yaw_rad: float, mount: Mount) -> F64:
    """Camera -> NED rotation for a body attitude and a mount."""
    return rot_body_to_ned(roll_rad, pitch_rad, yaw_rad) @ mount.r_body_from_cam()


def normalized_from_pixels(cam: CameraIntrinsics, px: npt.ArrayLike) -> F64:
    """Undistorted normalised image coordinates ``(N, 2)`` of distorted pixels ``(N, 2)``."""
    pts = np.asarray(px, dtype=np.float64).reshape(-1, 1, 2)
    if cam.has_distortion:
        import cv2

        und = cv2.undistortPoints(
            pts, cam.K, cam.dist_array,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
        )
        return np.asarray(und.reshape(-1, 2), dtype=np.float64)
    p = pts.reshape(-1, 2)
    return np.stack(((p[:, 0] - cam.cx_px) / cam.fx_px, (p[:, 1] - cam.cy_px) / cam.fy_px), axis=1)


def pixels_from_normalized(cam: CameraIntrinsics, xy: npt.ArrayLike) -> F64:
    """Distorted pixels ``(N, 2)`` of normalised image coordinates ``(N, 2)`` (OpenCV model)."""
    n = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    x, y = n[:, 0], n[:, 1]
    if cam.has_distortion:
        d = list(cam.dist) + [0.0] * (5 - len(cam.dist)) if len(cam.dist) < 5 else list(cam.dist)
        k1, k2, p1, p2, k3 = d[:5]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        if len(cam.dist) >= 8:
            k4, k5, k6 = d[5:8]
            radial = radial / (1 + k4 * r2 + k5 * r2 * r2 + k6 * r2 * r2 * r2)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = xd, yd
    return np.stack((cam.fx_px * x + cam.cx_px, cam.fy_px * y + cam.cy_px), axis=1)


def rays_cam_from_pixels(cam: CameraIntrinsics, px: npt.ArrayLike) -> F64:
    """Unit rays ``(N, 3)`` in the camera frame through distorted pixels ``(N, 2)``."""
    n = normalized_from_pixels(cam, px)
    rays = np.concatenate((n, np.ones((n.shape[0], 1))), axis=1)
    return np.asarray(rays / np.linalg.norm(rays, axis=1, keepdims=True), dtype=np.float64)


def project_cam_points(cam: CameraIntrinsics, pts_cam: npt.ArrayLike) -> F64:
    """Pixels ``(N, 2)`` of points ``(N, 3)`` in the camera frame; NaN where z <= 0."""
    p = np.asarray(pts_cam, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = p[:, :2] / z[:, None]
    out = pixels_from_normalized(cam, xy)
    out[z <= 0] = np.nan
    return out
