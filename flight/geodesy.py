"""Local frames and horizontal distances — the one home of this kernel in the code base.

* :class:`LocalFrame`: WGS84 geodetic <-> local NED about a reference point, via :mod:`pymap3d`
  (exact ellipsoidal transforms through ECEF, not a flat-earth approximation). Round trip is
  better than 1 mm within tens of kilometres of the reference (tests/test_geo_geodesy.py).
* :class:`FlatEarthFrame`: the equirectangular approximation autopilot firmware uses near
  home (ArduPilot: a sphere of 6378100 m; PX4: 6371000 m), or with the WGS84 radii of
  curvature at the reference (off :class:`LocalFrame` by ~1 mm at 100 m, 9.4 cm at 1 km:
  quadratic in the distance, tests/test_geo_geodesy.py). The simulator
  converts as the firmware does; scalar methods take and return plain floats (physics loop).
* :func:`horizontal_m` (alias :func:`distance_m`) and :func:`offset_latlon`: distance and
  offset on the ellipsoid in the tangent plane at the first point, via :mod:`pymap3d`.

Units: degrees for lat/lon, metres for altitude (WGS84 ellipsoidal height — the autopilot's
``alt_amsl_m`` is used as-is; the geoid offset is common to every point we convert and cancels
in relative geometry) and NED coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pymap3d

from flight.errors import TelemetryInvalid
from flight.validation import check_range

F64 = npt.NDArray[np.float64]

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
_ELL = pymap3d.Ellipsoid.from_name("wgs84")


def _check_finite(**vals: float) -> None:
    for name, v in vals.items():
        if not math.isfinite(v):
            raise TelemetryInvalid(f"{name} must be finite, got {v}")


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """Local NED tangent frame at a WGS84 reference.

    lat0_deg in [-90, 90], lon0_deg in [-180, 360], alt0_m finite (ellipsoidal height, m).
    """

    lat0_deg: float
    lon0_deg: float
    alt0_m: float

    def __post_init__(self) -> None:
        _check_finite(lat0_deg=self.lat0_deg, lon0_deg=self.lon0_deg, alt0_m=self.alt0_m)
        check_range("LocalFrame.lat0_deg", self.lat0_deg, -90.0, 90.0)
        check_range("LocalFrame.lon0_deg", self.lon0_deg, -180.0, 360.0)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> F64:
        """NED position (3,) m of a geodetic point."""
        _check_finite(lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m)
        n, e, d = pymap3d.geodetic2ned(
            lat_deg, lon_deg, alt_m, self.lat0_deg, self.lon0_deg, self.alt0_m, ell=_ELL
        )
        return np.array([float(n), float(e), float(d)], dtype=np.float64)

    def to_geodetic(self, ned_m: npt.ArrayLike) -> tuple[float, float, float]:
        """``(lat_deg, lon_deg, alt_m)`` of a NED position (3,) m."""
        p = np.asarray(ned_m, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(p)):
            raise TelemetryInvalid(f"NED position must be finite, got {p.tolist()}")
        lat, lon, alt = pymap3d.ned2geodetic(
            p[0], p[1], p[2], self.lat0_deg, self.lon0_deg, self.alt0_m, ell=_ELL
        )
        return float(lat), float(lon), float(alt)

    def to_ned_many(self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_m: npt.ArrayLike) -> F64:
        """NED positions (N, 3) of N geodetic points (vectorised)."""
        lat = np.asarray(lat_deg, dtype=np.float64).reshape(-1)
        lon = np.asarray(lon_deg, dtype=np.float64).reshape(-1)
        alt = np.asarray(alt_m, dtype=np.float64).reshape(-1)
        if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon)) and np.all(np.isfinite(alt))):
            raise TelemetryInvalid("geodetic coordinates must be finite")
        n, e, d = pymap3d.geodetic2ned(
            lat, lon, alt, self.lat0_deg, self.lon0_deg, self.alt0_m, ell=_ELL
        )
        return np.stack((np.asarray(n), np.asarray(e), np.asarray(d)), axis=1).astype(np.float64)

    def to_geodetic_many(self, ned_m: npt.ArrayLike) -> F64:
        """``(N, 3)`` array of (lat_deg, lon_deg, alt_m) for NED positions (N, 3)."""
        p = np.asarray(ned_m, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(p)):
            raise TelemetryInvalid("NED positions must be finite")
        lat, lon, alt = pymap3d.ned2geodetic(
            p[:, 0], p[:, 1], p[:, 2], self.lat0_deg, self.lon0_deg, self.alt0_m, ell=_ELL
        )
        return np.stack((np.asarray(lat), np.asarray(lon), np.asarray(alt)), axis=1).astype(np.float64)

    def curvature_drop_m(self, north_m: float | F64, east_m: float | F64) -> float | F64:
        """How far (m, positive down) the ellipsoid surface of height ``alt0_m`` lies below the
        tangent plane at a horizontal offset: ``n^2 / (2 M) + e^2 / (2 N)`` (Euler's theorem on
        normal curvatures, M meridian and N prime-vertical radius at ``lat0``); 0.8 mm at 100 m,
        error of the formula ~1e-6 m at 300 m."""
        m, n = self.radii_m()
        return (  # type: ignore[no-any-return]
            np.asarray(north_m) ** 2 / (2.0 * m) + np.asarray(east_m) ** 2 / (2.0 * n)
        )

    def radii_m(self) -> tuple[float, float]:
        """Meridian and prime-vertical radii of curvature (M, N) in m at the reference,
        including the reference height."""
        s = math.sin(math.radians(self.lat0_deg))
        e2 = WGS84_F * (2.0 - WGS84_F)
        w = math.sqrt(1.0 - e2 * s * s)
        return WGS84_A_M * (1.0 - e2) / w**3 + self.alt0_m, WGS84_A_M / w + self.alt0_m


def r_ecef_from_ned(lat_deg: float, lon_deg: float) -> F64:
    """3x3 rotation taking NED vectors at (lat, lon) to ECEF."""
    sp, cp = math.sin(math.radians(lat_deg)), math.cos(math.radians(lat_deg))
    sl, cl = math.sin(math.radians(lon_deg)), math.cos(math.radians(lon_deg))
    return np.array(
        [[-sp * cl, -sl, -cp * cl], [-sp * sl, cl, -cp * sl], [cp, 0.0, -sp]], dtype=np.float64
    )


def r_frame_from_local_ned(frame: LocalFrame, lat_deg: float, lon_deg: float) -> F64:
    """Rotation taking vectors in the local NED at (lat, lon) into ``frame``'s NED axes
    (the tangent planes tilt by ~distance / R_earth: 1.6e-4 rad at 1 km)."""
    return r_ecef_from_ned(frame.lat0_deg, frame.lon0_deg).T @ r_ecef_from_ned(lat_deg, lon_deg)


@dataclass(frozen=True, slots=True)
class FlatEarthFrame:
    """Equirectangular NED about a reference: ``n = R_lat * dlat``, ``e = R_lon * dlon``,
    ``d = alt0_m - alt`` (angles in rad) — how the firmware converts near home.

    lat0_deg in [-90, 90], lon0_deg in [-180, 360], alt0_m finite (m); radius_m: sphere
    radius in [6.3e6, 6.4e6] m (``R_lat = r``, ``R_lon = r cos lat0``; ArduPilot 6378100,
    PX4 6371000), or None for the WGS84 meridian / prime-vertical radii at lat0 (height 0).
    """

    lat0_deg: float
    lon0_deg: float
    alt0_m: float
    radius_m: float | None = None
    m_per_rad_lat: float = field(init=False, repr=False)
    m_per_rad_lon: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        check_range("FlatEarthFrame.lat0_deg", self.lat0_deg, -90.0, 90.0)
        check_range("FlatEarthFrame.lon0_deg", self.lon0_deg, -180.0, 360.0)
        check_range("FlatEarthFrame.alt0_m", self.alt0_m, -1e5, 1e5)
        if self.radius_m is None:
            m_r, n_r = LocalFrame(self.lat0_deg, self.lon0_deg, 0.0).radii_m()
        else:
            check_range("FlatEarthFrame.radius_m", self.radius_m, 6.3e6, 6.4e6)
            m_r = n_r = self.radius_m
        object.__setattr__(self, "m_per_rad_lat", m_r)
        object.__setattr__(self, "m_per_rad_lon", n_r * math.cos(math.radians(self.lat0_deg)))

    @property
    def alt0(self) -> float:
        """= ``alt0_m`` (the name the simulator's firmware flavours read)."""
        return self.alt0_m

    def to_geodetic(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """``(lat_deg, lon_deg, alt_m)`` of the NED point ``(n, e, d)`` m."""
        return (self.lat0_deg + math.degrees(n / self.m_per_rad_lat),
                self.lon0_deg + math.degrees(e / self.m_per_rad_lon), self.alt0_m - d)

    def to_ned(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        """``(n, e, d)`` m of the geodetic point ``(lat_deg, lon_deg, alt_m)``."""
        return (math.radians(lat - self.lat0_deg) * self.m_per_rad_lat,
                math.radians(lon - self.lon0_deg) * self.m_per_rad_lon, self.alt0_m - alt)

    def to_ne_many(self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike) -> tuple[Any, Any]:
        """North and east (m), element-wise for arrays (any shape) of lat/lon (deg)."""
        return (np.radians(np.asarray(lat_deg) - self.lat0_deg) * self.m_per_rad_lat,
                np.radians(np.asarray(lon_deg) - self.lon0_deg) * self.m_per_rad_lon)

    def from_ne_many(self, north_m: npt.ArrayLike, east_m: npt.ArrayLike) -> tuple[Any, Any]:
        """Latitude and longitude (deg), element-wise for arrays of north/east (m)."""
        return (self.lat0_deg + np.degrees(np.asarray(north_m) / self.m_per_rad_lat),
                self.lon0_deg + np.degrees(np.asarray(east_m) / self.m_per_rad_lon))


def horizontal_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Horizontal distance (m) from point 1 to point 2 (deg) on the WGS84 ellipsoid: the
    north/east of point 2 in the tangent frame at point 1, both at height 0."""
    n, e, _ = pymap3d.geodetic2ned(lat2, lon2, 0.0, lat1, lon1, 0.0)
    return math.hypot(n, e)


distance_m = horizontal_m  # the name the adapters and the flight CLI use


def offset_latlon(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    """``(lat_deg, lon_deg)`` of the point ``north_m``/``east_m`` from (lat, lon) deg in the
    tangent frame there (height 0); the inverse of :func:`horizontal_m`'s offset."""
    la, lo, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, lat, lon, 0.0)
    return float(la), float(lo)
