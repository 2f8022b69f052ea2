"""Space resection: camera pose — or the camera mount (boresight) misalignment — from ground
control points (GCPs), by least squares on the collinearity equations.

Method (McGlone (ed.), *Manual of Photogrammetry*, 6th ed., §3.3 "space resection"; Kraus,
*Photogrammetry*, §4.1): start from ``cv2.solvePnP`` (SQPnP, Terzakis & Lourakis, ECCV 2020)
on the undistorted GCP pixels, then minimise the reprojection residuals in *pixels* through the
full distortion model with Levenberg–Marquardt (``scipy.optimize.least_squares(method="lm")``).
The parameter covariance is ``sigma^2 (J^T J)^-1`` with the a-priori pixel sigma (or the
a-posteriori one when none is given). Fewer than 4 GCPs raise :class:`NotEnoughGcps`.

Parameters: camera rotation as a rotation vector (world -> camera) and camera centre in a
local NED frame at the GCP centroid. Mount calibration: the three :class:`Mount` angles are
shared by all frames, each frame adds its camera centre; the body attitude of each frame is
the autopilot's (kept fixed).
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from flight.camera import (
    R_BODY_FROM_CAM_NADIR,
    CameraIntrinsics,
    Mount,
    euler_zyx_from_rot,
    normalized_from_pixels,
    project_cam_points,
    rot_body_to_ned,
    rot_zyx,
)
from flight.geodesy import LocalFrame, r_frame_from_local_ned
from flight.geometry import CameraPose, GeometryError

log = logging.getLogger(__name__)
F64 = npt.NDArray[np.float64]

MIN_GCPS = 4


class NotEnoughGcps(GeometryError):
    """Fewer GCPs than a resection needs (``want``) were given (``got``)."""

    def __init__(self, want: int, got: int, what: str = "resection") -> None:
        self.want = want
        self.got = got
        super().__init__(f"{what} needs at least {want} ground control points, got {got}")


@dataclass(frozen=True, slots=True)
class Gcp:
    """One ground control point seen in one frame: pixel (x_px, y_px, distorted, as in the
    image) and its WGS84 position (lat_deg, lon_deg, alt_m); ``frame_id`` groups points of
    the same image."""

    x_px: float
    y_px: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    frame_id: str = "0"

    def __post_init__(self) -> None:
        for name in ("x_px", "y_px", "lat_deg", "lon_deg", "alt_m"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"Gcp.{name} must be finite, got {v}")


@dataclass(frozen=True, slots=True)
class ResectionResult:
    """Camera pose from GCPs.

    frame: local NED frame (GCP centroid); r_ned_from_cam: 3x3; centre_ned_m: camera centre
    (3,); lat_deg/lon_deg/alt_m: camera centre in WGS84; residuals_px: (N, 2) observed minus
    projected; rms_px; cov: 6x6 covariance of (rotation vector (rad), centre (m)) — rotation
    perturbation in the camera frame; sigma_att_rad: 1-sigma of the camera rotation about its
    own axes (3,); sigma_pos_m: 1-sigma of the centre in NED (3,).
    """

    frame: LocalFrame
    r_ned_from_cam: F64
    centre_ned_m: F64
    lat_deg: float
    lon_deg: float
    alt_m: float
    residuals_px: F64
    rms_px: float
    cov: F64
    sigma_att_rad: F64
    sigma_pos_m: F64

    def body_pose(self, mount: Mount, t_s: float = 0.0) -> CameraPose:
        """Vehicle pose (body attitude, vehicle reference point) implied by this camera pose
        through ``mount``."""
        r_nb = self.r_ned_from_cam @ mount.r_body_from_cam().T  # in self.frame's axes
        veh = self.centre_ned_m - r_nb @ np.asarray(mount.lever_arm_m)
        lat, lon, alt = self.frame.to_geodetic(veh)
        # attitude is relative to the NED at the vehicle, not at the GCP centroid
        r_local = r_frame_from_local_ned(self.frame, lat, lon).T @ r_nb
        roll, pitch, yaw = euler_zyx_from_rot(r_local)
        return CameraPose(lat, lon, alt, roll, pitch, yaw, t_s)


def _rotvec_to_matrix(v: F64) -> F64:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_rotvec(v).as_matrix(), dtype=np.float64)


def _matrix_to_rotvec(r: F64) -> F64:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(r).as_rotvec(), dtype=np.float64)


def _check_gcps(gcps: Sequence[Gcp], cam: CameraIntrinsics) -> None:
    if len(gcps) < MIN_GCPS:
        raise NotEnoughGcps(MIN_GCPS, len(gcps))


def _frame_for(gcps: Sequence[Gcp]) -> LocalFrame:
    return LocalFrame(float(np.mean([g.lat_deg for g in gcps])),
                      float(np.mean([g.lon_deg for g in gcps])),
                      float(np.mean([g.alt_m for g in gcps])))


def _covariance(jac: F64, resid: F64, n_obs: int, n_par: int, pixel_sigma_px: float | None) -> F64:
    jtj = jac.T @ jac
    if np.linalg.cond(jtj) > 1e14:
        raise GeometryError("degenerate GCP layout: normal matrix is singular (collinear GCPs?)")
    if pixel_sigma_px is None:
        dof = max(n_obs - n_par, 1)
        s2 = float(resid @ resid) / dof
    else:
        s2 = pixel_sigma_px**2
    return np.asarray(np.linalg.inv(jtj) * s2, dtype=np.float64)


def resect_camera(
    cam: CameraIntrinsics,
    gcps: Sequence[Gcp],
    *,
    pixel_sigma_px: float | None = None,
    frame: LocalFrame | None = None,
) -> ResectionResult:
    """Camera pose from >= 4 GCPs of one image (see module docstring)."""
    import cv2
    from scipy.optimize import least_squares

    _check_gcps(gcps, cam)
    fr = frame or _frame_for(gcps)
    obj = fr.to_ned_many([g.lat_deg for g in gcps], [g.lon_deg for g in gcps],
                         [g.alt_m for g in gcps])
    img = np.array([[g.x_px, g.y_px] for g in gcps], dtype=np.float64)
    norm = normalized_from_pixels(cam, img)
    ok, rvec, tvec = cv2.solvePnP(obj.reshape(-1, 1, 3), norm.reshape(-1, 1, 2), np.eye(3), None,
                                  flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise GeometryError("cv2.solvePnP found no pose for these GCPs")
    r_cw = cv2.Rodrigues(rvec)[0]
    c0 = (-r_cw.T @ tvec).reshape(3)
    x0 = np.concatenate((rvec.reshape(3), c0))

    def resid(x: F64) -> F64:
        r = _rotvec_to_matrix(x[:3])
        pc = (obj - x[3:]) @ r.T
        if np.any(pc[:, 2] <= 0):
            return np.full(2 * len(gcps), 1e6)
        return np.asarray((project_cam_points(cam, pc) - img).reshape(-1), dtype=np.float64)

    sol = least_squares(resid, x0, method="lm", x_scale="jac", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    r_cw = _rotvec_to_matrix(sol.x[:3])
    centre = sol.x[3:].copy()
    res = sol.fun.reshape(-1, 2)
    cov = _covariance(sol.jac, sol.fun, sol.fun.size, 6, pixel_sigma_px)
    # express the rotation covariance about the camera's own axes: delta R_cw = exp([d]) R_cw,
    # small perturbations of the rotation vector map through the right Jacobian; numerically:
    jr = _rot_jacobian(sol.x[:3])
    cov_att = jr @ cov[:3, :3] @ jr.T
    lat, lon, alt = fr.to_geodetic(centre)
    return ResectionResult(
        fr, r_cw.T, centre, lat, lon, alt, -res, float(np.sqrt(np.mean(np.sum(res**2, axis=1)))),
        cov, np.sqrt(np.diag(cov_att)), np.sqrt(np.diag(cov[3:, 3:])),
    )


def _rot_jacobian(v: F64) -> F64:
    """d(small rotation about camera axes)/d(rotation vector) at v, by finite differences."""
    r0 = _rotvec_to_matrix(v)
    j = np.zeros((3, 3))
    h = 1e-7
    for k in range(3):
        dv = np.zeros(3)
        dv[k] = h
        dr = _rotvec_to_matrix(v + dv) @ r0.T  # world->cam perturbation on the left
        j[:, k] = _matrix_to_rotvec(dr) / h
    return j


@dataclass(frozen=True, slots=True)
class GcpFrame:
    """GCPs of one image plus the autopilot's body attitude (rad) at its capture."""

    gcps: tuple[Gcp, ...]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class MountCalibration:
    """Mount angles estimated from GCPs: ``mount`` (lever arm as given), 1-sigma of its
    roll/pitch/yaw (rad), reprojection rms (px) over all frames, per-frame residuals (N_i, 2)
    px and camera centres (NED m in ``frame``)."""

    mount: Mount
    sigma_rad: tuple[float, float, float]
    rms_px: float
    residuals_px: tuple[F64, ...]
    centres_ned_m: tuple[F64, ...]
    frame: LocalFrame


def calibrate_mount(
    cam: CameraIntrinsics,
    frames: Sequence[GcpFrame],
    *,
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    pixel_sigma_px: float | None = None,
) -> MountCalibration:
    """Boresight calibration: the :class:`Mount` angles that, with each frame's autopilot
    attitude, best reproject all GCPs (joint LM over 3 + 3 x frames parameters). Each frame
    needs >= 4 GCPs (:class:`NotEnoughGcps`)."""
    from scipy.optimize import least_squares

    if not frames:
        raise NotEnoughGcps(MIN_GCPS, 0, "mount calibration")
    for f in frames:
        if len(f.gcps) < MIN_GCPS:
            raise NotEnoughGcps(MIN_GCPS, len(f.gcps), f"mount calibration (frame {f.gcps[0].frame_id if f.gcps else '?'})")
    fr = _frame_for([g for f in frames for g in f.gcps])
    objs: list[F64] = []
    imgs: list[F64] = []
    r_nbs: list[F64] = []
    starts: list[tuple[F64, F64]] = []
    for f in frames:
        rs = resect_camera(cam, f.gcps, frame=fr)
        r_nb = r_frame_from_local_ned(fr, rs.lat_deg, rs.lon_deg) @ rot_body_to_ned(
            f.roll_rad, f.pitch_rad, f.yaw_rad)
        objs.append(fr.to_ned_many([g.lat_deg for g in f.gcps], [g.lon_deg for g in f.gcps],
                                   [g.alt_m for g in f.gcps]))
        imgs.append(np.array([[g.x_px, g.y_px] for g in f.gcps], dtype=np.float64))
        r_nbs.append(r_nb)
        starts.append((r_nb.T @ rs.r_ned_from_cam @ R_BODY_FROM_CAM_NADIR.T, rs.centre_ned_m))
    m0 = euler_zyx_from_rot(starts[0][0])
    x0 = np.concatenate([np.asarray(m0)] + [s[1] for s in starts])

    def resid(x: F64) -> F64:
        r_bc = rot_zyx(x[0], x[1], x[2]) @ R_BODY_FROM_CAM_NADIR
        out = []
        for i, (obj, img, r_nb) in enumerate(zip(objs, imgs, r_nbs, strict=True)):
            c = x[3 + 3 * i: 6 + 3 * i]
            pc = (obj - c) @ (r_nb @ r_bc)
            if np.any(pc[:, 2] <= 0):
                out.append(np.full(img.size, 1e6))
                continue
            out.append((project_cam_points(cam, pc) - img).reshape(-1))
        return np.concatenate(out)

    sol = least_squares(resid, x0, method="lm", x_scale="jac", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    cov = _covariance(sol.jac, sol.fun, sol.fun.size, sol.x.size, pixel_sigma_px)
    sizes = [img.shape[0] for img in imgs]
    res = np.split(-sol.fun.reshape(-1, 2), np.cumsum(sizes)[:-1])
    allr = sol.fun.reshape(-1, 2)
    return MountCalibration(
        Mount(float(sol.x[0]), float(sol.x[1]), float(sol.x[2]), lever_arm_m),
        (float(math.sqrt(cov[0, 0])), float(math.sqrt(cov[1, 1])), float(math.sqrt(cov[2, 2]))),
        float(np.sqrt(np.mean(np.sum(allr**2, axis=1)))),
        tuple(res),
        tuple(sol.x[3 + 3 * i: 6 + 3 * i].copy() for i in range(len(frames))),
        fr,
    )


GCP_CSV_COLUMNS = ("frame", "x_px", "y_px", "lat_deg", "lon_deg", "alt_m",
                   "roll_deg", "pitch_deg", "yaw_deg")


def read_gcp_csv(path: str | Path) -> list[GcpFrame]:
    """GCP file for ``forcedland calibrate-mount``: CSV with a header row and the columns
    ``frame, x_px, y_px, lat_deg, lon_deg, alt_m, roll_deg, pitch_deg, yaw_deg`` — one row
    per GCP observation; ``frame`` names the image; the body attitude (autopilot ATTITUDE at
    the capture, degrees) is repeated on every row of a frame (the first row's is used).
    Raises ValueError naming the row for a malformed value, :class:`NotEnoughGcps` for a frame
    with < 4 points."""
    p = Path(path)
    groups: dict[str, list[Gcp]] = {}
    att: dict[str, tuple[float, float, float]] = {}
    with p.open(newline="") as fh:
        rd = csv.DictReader(fh)
        missing = [c for c in GCP_CSV_COLUMNS if c not in (rd.fieldnames or [])]
        if missing:
            raise ValueError(f"{p}: missing columns {missing}; want {list(GCP_CSV_COLUMNS)}")
        for i, row in enumerate(rd, start=2):
            try:
                vals = {c: float(row[c]) for c in GCP_CSV_COLUMNS if c != "frame"}
                g = Gcp(vals["x_px"], vals["y_px"], vals["lat_deg"], vals["lon_deg"],
                        vals["alt_m"], row["frame"])
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{p} line {i}: {exc}") from exc
            groups.setdefault(row["frame"], []).append(g)
            att.setdefault(row["frame"], (math.radians(vals["roll_deg"]),
                                          math.radians(vals["pitch_deg"]),
                                          math.radians(vals["yaw_deg"])))
    if not groups:
        raise NotEnoughGcps(MIN_GCPS, 0, f"mount calibration ({p})")
    out = []
    for fid, gs in groups.items():
        if len(gs) < MIN_GCPS:
            raise NotEnoughGcps(MIN_GCPS, len(gs), f"mount calibration (frame {fid!r} in {p})")
        out.append(GcpFrame(tuple(gs), *att[fid]))
    return out
