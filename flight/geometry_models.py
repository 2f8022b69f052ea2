"""The inputs of the collinearity geometry (:mod:`flight.geometry`): the vehicle pose at a
frame's capture time (:class:`CameraPose`, with its position / attitude covariance), the ground
models (:class:`FlatGround`, :class:`AglGround`, :class:`ElevationGround`) and the geometry
errors. Heights WGS84 ellipsoidal / the autopilot's AMSL, m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from flight.camera import euler_zyx_from_quat_wxyz
from flight.errors import FlightError, TelemetryInvalid
from flight.geodesy import LocalFrame
from flight.pose import GeoPose

F64 = npt.NDArray[np.float64]


class GeometryError(FlightError, ValueError):
    """A geometric computation has no valid answer for its inputs."""


class RayMissesGround(GeometryError):
    """The pixel's ray does not meet the ground (at/above the horizon, parallel to the ground,
    beyond ``max_range_m``, or off the elevation raster)."""


class PointBehindCamera(GeometryError):
    """A ground point projects behind the image plane (z_cam <= 0)."""


def _finite3x3(name: str, m: npt.ArrayLike | None) -> F64:
    a = np.zeros((3, 3)) if m is None else np.array(m, dtype=np.float64)
    if a.shape != (3, 3):
        raise ValueError(f"CameraPose.{name} must be 3x3, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise TelemetryInvalid(f"CameraPose.{name} must be finite, got {a.tolist()}")
    a = 0.5 * (a + a.T)
    if np.linalg.eigvalsh(a).min() < -1e-9 * max(1.0, float(np.abs(a).max())):
        raise ValueError(f"CameraPose.{name} must be positive semi-definite, got {a.tolist()}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True, eq=False)
class CameraPose(GeoPose):
    """Vehicle pose at a frame's capture time (the :class:`flight.pose.GeoPose` fields first).

    lat_deg, lon_deg, alt_amsl_m: vehicle reference point (WGS84; m); roll/pitch/yaw_rad:
    body FRD in NED, ZYX Euler (autopilot ATTITUDE); t_s: capture time (companion clock, s);
    cov_pos_ned_m2: 3x3 position covariance in NED (m^2); cov_att_rad2: 3x3 covariance of
    (roll, pitch, yaw) (rad^2); vel_ned_mps: vehicle velocity (m/s), used for time-sync error.
    Any non-finite value raises :class:`flight.errors.TelemetryInvalid`.
    """

    t_s: float = 0.0
    cov_pos_ned_m2: F64 = field(default_factory=lambda: np.zeros((3, 3)))
    cov_att_rad2: F64 = field(default_factory=lambda: np.zeros((3, 3)))
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_amsl_m", "roll_rad", "pitch_rad", "yaw_rad", "t_s"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise TelemetryInvalid(f"CameraPose.{name} must be finite, got {v}")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise TelemetryInvalid(f"CameraPose.lat_deg must be in [-90, 90], got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 360.0:
            raise TelemetryInvalid(f"CameraPose.lon_deg must be in [-180, 360], got {self.lon_deg}")
        if len(self.vel_ned_mps) != 3 or not all(math.isfinite(v) for v in self.vel_ned_mps):
            raise TelemetryInvalid(f"CameraPose.vel_ned_mps must be 3 finite values, got {self.vel_ned_mps}")
        object.__setattr__(self, "cov_pos_ned_m2", _finite3x3("cov_pos_ned_m2", self.cov_pos_ned_m2))
        object.__setattr__(self, "cov_att_rad2", _finite3x3("cov_att_rad2", self.cov_att_rad2))
        object.__setattr__(self, "vel_ned_mps", tuple(float(v) for v in self.vel_ned_mps))

    @classmethod
    def from_quaternion(
        cls,
        lat_deg: float,
        lon_deg: float,
        alt_amsl_m: float,
        q_wxyz: npt.ArrayLike,
        t_s: float = 0.0,
        cov_pos_ned_m2: npt.ArrayLike | None = None,
        cov_att_rad2: npt.ArrayLike | None = None,
        vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> CameraPose:
        """Pose from an ATTITUDE_QUATERNION (w, x, y, z) body -> NED; zero-norm or non-finite
        quaternions raise TelemetryInvalid."""
        r, p, y = euler_zyx_from_quat_wxyz(q_wxyz)
        return cls(lat_deg, lon_deg, alt_amsl_m, r, p, y, t_s,
                   np.zeros((3, 3)) if cov_pos_ned_m2 is None else np.asarray(cov_pos_ned_m2),
                   np.zeros((3, 3)) if cov_att_rad2 is None else np.asarray(cov_att_rad2),
                   vel_ned_mps)

    @classmethod
    def from_degrees(
        cls, lat_deg: float, lon_deg: float, alt_amsl_m: float,
        roll_deg: float, pitch_deg: float, yaw_deg: float, **kw: object,
    ) -> CameraPose:
        return cls(lat_deg, lon_deg, alt_amsl_m, math.radians(roll_deg),
                   math.radians(pitch_deg), math.radians(yaw_deg), **kw)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class FlatGround:
    """Ground of constant height. alt_amsl_m: finite (m); sigma_m: its 1-sigma error, >= 0 (m)."""

    alt_amsl_m: float
    sigma_m: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.alt_amsl_m):
            raise TelemetryInvalid(f"FlatGround.alt_amsl_m must be finite, got {self.alt_amsl_m}")
        if not (math.isfinite(self.sigma_m) and self.sigma_m >= 0.0):
            raise ValueError(f"FlatGround.sigma_m must be finite and >= 0, got {self.sigma_m}")


@dataclass(frozen=True, slots=True)
class AglGround:
    """Flat ground ``agl_m`` (> 0, m; tilt-compensated rangefinder) below the vehicle
    reference point; sigma_m (>= 0, m) its 1-sigma error."""

    agl_m: float
    sigma_m: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.agl_m) and self.agl_m > 0.0):
            raise TelemetryInvalid(f"AglGround.agl_m must be finite and > 0, got {self.agl_m}")
        if not (math.isfinite(self.sigma_m) and self.sigma_m >= 0.0):
            raise ValueError(f"AglGround.sigma_m must be finite and >= 0, got {self.sigma_m}")


@dataclass(frozen=True, slots=True, eq=False)
class ElevationGround:
    """Height raster on a local NED grid: ``heights_amsl_m[i, j]`` (finite, m) at
    north = north0_m + i * cell_m, east = east0_m + j * cell_m in ``frame``; bilinear in
    between; cell_m > 0 (m); sigma_m >= 0 (m) the 1-sigma height error."""

    frame: LocalFrame
    heights_amsl_m: F64
    north0_m: float
    east0_m: float
    cell_m: float
    sigma_m: float = 0.0

    def __post_init__(self) -> None:
        h = np.array(self.heights_amsl_m, dtype=np.float64)
        if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2:
            raise ValueError(f"ElevationGround.heights_amsl_m must be 2-D, >= 2x2, got {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError("ElevationGround.heights_amsl_m must be finite (fill voids first)")
        if not (math.isfinite(self.cell_m) and self.cell_m > 0):
            raise ValueError(f"ElevationGround.cell_m must be > 0, got {self.cell_m}")
        if not (math.isfinite(self.sigma_m) and self.sigma_m >= 0.0):
            raise ValueError(f"ElevationGround.sigma_m must be >= 0, got {self.sigma_m}")
        h.setflags(write=False)
        object.__setattr__(self, "heights_amsl_m", h)

    def height_at(self, north_m: npt.ArrayLike, east_m: npt.ArrayLike) -> F64:
        """Bilinear height (m); NaN outside the raster."""
        n = np.asarray(north_m, dtype=np.float64)
        e = np.asarray(east_m, dtype=np.float64)
        fi = (n - self.north0_m) / self.cell_m
        fj = (e - self.east0_m) / self.cell_m
        rows, cols = self.heights_amsl_m.shape
        inside = (fi >= 0) & (fi <= rows - 1) & (fj >= 0) & (fj <= cols - 1)
        i0 = np.clip(np.floor(fi).astype(int), 0, rows - 2)
        j0 = np.clip(np.floor(fj).astype(int), 0, cols - 2)
        a = np.clip(fi - i0, 0.0, 1.0)
        b = np.clip(fj - j0, 0.0, 1.0)
        h = self.heights_amsl_m
        val = ((1 - a) * (1 - b) * h[i0, j0] + a * (1 - b) * h[i0 + 1, j0]
               + (1 - a) * b * h[i0, j0 + 1] + a * b * h[i0 + 1, j0 + 1])
        return np.where(inside, val, np.nan)


Ground = FlatGround | AglGround | ElevationGround
