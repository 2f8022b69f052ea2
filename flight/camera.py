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
from pathlib import Path

import numpy as np
import numpy.typing as npt

from flight.errors import TelemetryInvalid
from flight.validation import check_range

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
        check_range("hfov_deg", hfov_deg, 0.0, 180.0, lo_open=True, hi_open=True)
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


# --------------------------------------------------------------------------------------------
# Extensions (issue 5): rotations from quaternions, Euler extraction, gimbal angles, calibration
# files. Nothing above this line changes meaning.
# --------------------------------------------------------------------------------------------

# Camera axes expressed in a gimbal's FRD frame (gimbal x = optical axis, MAVLink gimbal
# convention): camera x = gimbal y, camera y = gimbal z, camera z = gimbal x.
R_GIMBAL_FROM_CAM: F64 = np.array(
    [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float64
)


def rot_from_quat_wxyz(q_wxyz: npt.ArrayLike) -> F64:
    """3x3 rotation of a quaternion ``(w, x, y, z)`` (Hamilton, maps child -> parent, like
    MAVLink ATTITUDE_QUATERNION body -> NED). Normalised here; raises
    :class:`flight.errors.TelemetryInvalid` for a non-finite or (near) zero-norm quaternion."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise TelemetryInvalid(f"quaternion must be 4 finite values (w, x, y, z), got {q.tolist()}")
    n = float(np.linalg.norm(q))
    if n < 1e-6:
        raise TelemetryInvalid(f"quaternion of (near) zero norm {n:.3g}: {q.tolist()}")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def euler_zyx_from_rot(r: npt.ArrayLike) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` rad of a rotation ``r = rot_zyx(roll, pitch, yaw)``; pitch in
    [-pi/2, pi/2], roll and yaw in (-pi, pi]. At pitch = +-90 deg roll is set to 0 (gimbal lock)."""
    m = np.asarray(r, dtype=np.float64)
    sp = -float(m[2, 0])
    pitch = math.asin(max(-1.0, min(1.0, sp)))
    if abs(sp) > 1.0 - 1e-12:
        return 0.0, pitch, math.atan2(-float(m[0, 1]), float(m[1, 1]))
    return (
        math.atan2(float(m[2, 1]), float(m[2, 2])),
        pitch,
        math.atan2(float(m[1, 0]), float(m[0, 0])),
    )


def euler_zyx_from_quat_wxyz(q_wxyz: npt.ArrayLike) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` rad of a quaternion (raises TelemetryInvalid like
    :func:`rot_from_quat_wxyz`)."""
    return euler_zyx_from_rot(rot_from_quat_wxyz(q_wxyz))


def mount_from_gimbal(
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Mount:
    """:class:`Mount` for gimbal angles relative to the vehicle body (MAVLink gimbal frame:
    x along the optical axis, ZYX Euler; pitch -90 deg = nadir, as MOUNT_STATUS /
    GIMBAL_DEVICE_ATTITUDE_STATUS in vehicle frame report them). Pitch -90, roll 0, yaw 0 gives
    the default nadir mount (image top toward the nose)."""
    r = rot_zyx(roll_rad, pitch_rad, yaw_rad) @ R_GIMBAL_FROM_CAM @ R_BODY_FROM_CAM_NADIR.T
    mr, mp, my = euler_zyx_from_rot(r)
    return Mount(mr, mp, my, lever_arm_m)


def mount_from_gimbal_quat_wxyz(
    q_wxyz: npt.ArrayLike,
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    *,
    earth_frame: bool = False,
    vehicle_yaw_rad: float = 0.0,
    vehicle_roll_rad: float = 0.0,
    vehicle_pitch_rad: float = 0.0,
) -> Mount:
    """:class:`Mount` from a GIMBAL_DEVICE_ATTITUDE_STATUS quaternion. With ``earth_frame``
    (the yaw-lock / earth-frame flag) the quaternion is gimbal -> NED and is brought into the
    body frame with the vehicle attitude at the same time."""
    r_parent_from_gimbal = rot_from_quat_wxyz(q_wxyz)
    if earth_frame:
        r_nb = rot_body_to_ned(vehicle_roll_rad, vehicle_pitch_rad, vehicle_yaw_rad)
        r_parent_from_gimbal = r_nb.T @ r_parent_from_gimbal
    r = r_parent_from_gimbal @ R_GIMBAL_FROM_CAM @ R_BODY_FROM_CAM_NADIR.T
    mr, mp, my = euler_zyx_from_rot(r)
    return Mount(mr, mp, my, lever_arm_m)


class CalibrationError(ValueError):
    """A camera calibration file is missing, unreadable or lacks a required node."""


def load_calibration(path: str | Path) -> CameraIntrinsics:
    """:class:`CameraIntrinsics` from an OpenCV calibration file (YAML/XML/JSON as
    ``cv2.FileStorage`` writes it; node names of OpenCV's calibration sample:
    ``camera_matrix`` (3x3), ``distortion_coefficients`` (4/5/8/12/14 values, optional),
    ``image_width``, ``image_height``). Raises :class:`CalibrationError` naming what is wrong."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"calibration file not found: {p}")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:  # malformed file
        raise CalibrationError(f"{p}: not a cv2.FileStorage YAML/XML/JSON file ({exc})") from exc
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{p}: cv2.FileStorage could not open it")
        node = fs.getNode("camera_matrix")
        if node.empty():
            raise CalibrationError(f"{p}: node 'camera_matrix' missing")
        k = node.mat()
        if k is None or np.asarray(k).shape != (3, 3):
            raise CalibrationError(f"{p}: camera_matrix must be a 3x3 matrix, got {k!r}")
        k = np.asarray(k, dtype=np.float64)
        dnode = fs.getNode("distortion_coefficients")
        dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
        if not dnode.empty():
            d = dnode.mat()
            if d is None:
                raise CalibrationError(f"{p}: distortion_coefficients is not a matrix")
            dist = tuple(float(v) for v in np.asarray(d, dtype=np.float64).reshape(-1))
        size = []
        for name in ("image_width", "image_height"):
            n = fs.getNode(name)
            if n.empty() or not n.isReal() and not n.isInt():
                raise CalibrationError(f"{p}: node '{name}' missing or not a number")
            size.append(int(round(n.real())))
    finally:
        fs.release()
    if abs(k[0, 1]) > 1e-9 or np.any(np.abs(k[2] - (0.0, 0.0, 1.0)) > 1e-9) or abs(k[1, 0]) > 1e-9:
        raise CalibrationError(f"{p}: camera_matrix must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {k.tolist()}")
    try:
        return CameraIntrinsics(
            float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), size[0], size[1], dist
        )
    except ValueError as exc:
        raise CalibrationError(f"{p}: {exc}") from exc


def save_calibration(path: str | Path, cam: CameraIntrinsics) -> None:
    """Write ``cam`` with the node names :func:`load_calibration` reads (format from suffix:
    .yaml/.yml, .json, .xml)."""
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", int(cam.width_px))
        fs.write("image_height", int(cam.height_px))
        fs.write("camera_matrix", cam.K)
        fs.write("distortion_coefficients", cam.dist_array.reshape(-1, 1))
    finally:
        fs.release()
