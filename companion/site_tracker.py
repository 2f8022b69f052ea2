"""Site refinement over frames: the same ground site seen in several frames is one track whose
position comes from an incremental multi-ray intersection (pure; no I/O, no clocks).

Each detection is a ray from the camera centre at the capture-time pose through the site's
pixel. A track keeps the normal equations of the weighted least-squares point closest to its
rays (the linear triangulation of Hartley & Zisserman, *Multiple View Geometry*, 2nd ed.,
§12.2, accumulated incrementally as in the rover bundle adjustment of Di, Xu, Wang & Li,
"Photogrammetric processing of rover imagery of the 2003 Mars Exploration Rover mission",
ISPRS J. 2008: each new image adds its rays to the normal matrix; earlier ones stay), plus a
ground-height prior (flat ground at the pose's ground height, or the DEM under the site) so
that near-parallel rays from a slowly moving camera still give a well-conditioned point:

    A = sum_i w_i (I - d_i d_i^T) + e_d e_d^T / s_g^2,   b = sum_i w_i (I - d_i d_i^T) o_i + ...
    x = A^-1 b,  w_i = 1 / (r_i^2 s_ang^2 + s_rel^2)

Errors are split in two: the part that differs from frame to frame (pixel noise, the white
part of the attitude and position error) is in the ray weights and averages down as views add
up; the part common to all the track's frames (the correlated GPS error of the fused position,
the slowly varying attitude error) does not average down and is added to the reported
covariance as ``cov_common = P_pos,ne g(T / tau_pos) + r^2 s_c^2 I``. Both are Gauss–Markov
processes: the mean of one (variance ``s^2``, correlation time ``tau``) over a track whose rays
span T has variance ``s^2 g(T / tau)``, ``g(x) = 2 (x - 1 + e^-x) / x^2`` (1 for one view,
~2 tau / T for long tracks; Gelb 1974 §4.8). The fused position's error follows the GPS error
(``pos_tau_s``, the fusion's ``gps_tau_s``: 30 s, so a 10 s track keeps ~90 % of ``P_pos``).
The attitude error (variance ``s_a^2 = s_att,white^2 + s_att,common^2``, ``att_tau_s``) is in
the ray weights as ``s_att,white^2 / n``: ``s_c^2`` is the rest of ``s_a^2 g``. The 95 % ellipse
is from the sum. A new ray whose perpendicular miss of the current point exceeds the chi2(2) gate of its
predicted variance is an outlier (counted, not used). Tracks unseen for ``max_age_s`` end.

The app's use of it (refined positions into a FinderResult, ellipse vs margin, the DEM's
checks) is :class:`companion.site_tracks.AppSiteTracks`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

from flight.camera import CameraIntrinsics, Mount, r_ned_from_cam, rays_cam_from_pixels
from flight.geometry import CameraPose
from flight.intersection import TangentFrame
from flight.uncertainty import Ellipse, ellipse_from_cov
from flight.validation import check_range

F64 = npt.NDArray[np.float64]
_ED = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, slots=True)
class TrackParams:
    """Parameters of :class:`SiteTracks`.

    assoc_radius_m: a detection within this of a track's point is that track, (0, 50] m.
    gate_probability: chi2(2) outlier gate of a new ray, (0.5, 1).
    pixel_sigma_px: 1-sigma of a site centre in the image, (0, 50] px.
    att_white_sigma_rad: attitude error that differs between frames, [0, 0.1] rad.
    att_common_sigma_rad: attitude error common to a track's frames, [0, 0.1] rad.
    rel_pos_sigma_m: position error that differs between frames, (0, 10] m.
    ground_sigma_m: 1-sigma of the ground-height prior, (0, 100] m.
    min_ray_dt_s: rays of one track closer in time than this are not added, [0, 10] s.
    max_age_s: a track unseen this long ends, (0, 3600] s.
    max_tracks: tracks kept at most (oldest dropped), [1, 10000].
    forget_tau_s: the rays' information decays with this time constant (older views carry
      an older fused-position error), (0, 1e6] s.
    alias_radius_m: a track's caller position (its alias) follows a new detection's only
      within this (the caller's own "same site" radius), (0, 50] m.
    att_tau_s: correlation time of the attitude error, (0, 1e4] s.
    pos_tau_s: correlation time of the fused position's error (the GPS's), (0, 1e4] s.
    """

    assoc_radius_m: float = 1.5
    gate_probability: float = 0.999
    pixel_sigma_px: float = 1.5
    att_white_sigma_rad: float = math.radians(0.35)
    att_common_sigma_rad: float = math.radians(0.35)
    rel_pos_sigma_m: float = 0.15
    ground_sigma_m: float = 0.5
    min_ray_dt_s: float = 0.2
    max_age_s: float = 60.0
    max_tracks: int = 200
    forget_tau_s: float = 10.0
    alias_radius_m: float = 1.5
    att_tau_s: float = 3.0
    pos_tau_s: float = 30.0

    def __post_init__(self) -> None:
        check_range("TrackParams.assoc_radius_m", self.assoc_radius_m, 0.0, 50.0, lo_open=True)
        check_range("TrackParams.gate_probability", self.gate_probability, 0.5, 1.0,
                    lo_open=True, hi_open=True)
        check_range("TrackParams.pixel_sigma_px", self.pixel_sigma_px, 0.0, 50.0, lo_open=True)
        check_range("TrackParams.att_white_sigma_rad", self.att_white_sigma_rad, 0.0, 0.1)
        check_range("TrackParams.att_common_sigma_rad", self.att_common_sigma_rad, 0.0, 0.1)
        check_range("TrackParams.rel_pos_sigma_m", self.rel_pos_sigma_m, 0.0, 10.0, lo_open=True)
        check_range("TrackParams.ground_sigma_m", self.ground_sigma_m, 0.0, 100.0, lo_open=True)
        check_range("TrackParams.min_ray_dt_s", self.min_ray_dt_s, 0.0, 10.0)
        check_range("TrackParams.max_age_s", self.max_age_s, 0.0, 3600.0, lo_open=True)
        check_range("TrackParams.max_tracks", self.max_tracks, 1, 10000)
        check_range("TrackParams.forget_tau_s", self.forget_tau_s, 0.0, 1e6, lo_open=True)
        check_range("TrackParams.alias_radius_m", self.alias_radius_m, 0.0, 50.0, lo_open=True)
        check_range("TrackParams.att_tau_s", self.att_tau_s, 0.0, 1e4, lo_open=True)
        check_range("TrackParams.pos_tau_s", self.pos_tau_s, 0.0, 1e4, lo_open=True)


@dataclass(frozen=True, slots=True)
class Detection:
    """One site in one frame: its centre pixel (u, v) and its ground height (m AMSL: the flat
    assumption's, or the DEM's under the site). ``alias_ne_m``: where the caller's own
    (single-view, flat-ground) geolocation put it, in the tracker's frame — remembered so the
    caller's later mention of that position finds this track (:meth:`SiteTracks.lookup`)."""

    center_px: tuple[float, float]
    ground_alt_amsl_m: float
    alias_ne_m: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class SiteEstimate:
    """A track's refined site at ``t_s``: point in the tracker's ``frame`` (NED m), horizontal
    covariance (2, 2) m^2 with the common-mode part included, its 95 % ellipse, the rays used
    and rejected."""

    track_id: int
    t_s: float
    point_ned_m: tuple[float, float, float]
    cov_ne_m2: F64
    ellipse: Ellipse
    n_rays: int
    n_rejected: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass
class _Track:
    tid: int
    a: F64  # the rays' normal matrix (3, 3), decayed with forget_tau_s
    b: F64
    g_down: float  # the ground prior's down coordinate (m)
    x: F64
    cov: F64
    n: int
    rejected: int
    last_ray_t: float
    last_seen_t: float
    alias_ne: tuple[float, float] | None = None
    ne: tuple[float, float] = (math.nan, math.nan)  # x[:2] as floats (fast association)
    first_ray_t: float = math.nan


class SiteTracks:
    """Tracks of ground sites over frames (see the module docstring). Not thread-safe: one
    owner (the vision worker) calls :meth:`update`; it returns frozen :class:`SiteEstimate`."""

    def __init__(self, cam: CameraIntrinsics, mount: Mount, params: TrackParams | None = None
                 ) -> None:
        self.cam, self.mount = cam, mount
        self.params = params or TrackParams()
        self.frame: TangentFrame | None = None
        self._tracks: list[_Track] = []
        self._next_id = 1
        self._gate = float(chi2.ppf(self.params.gate_probability, 2))
        self.outliers = 0

    def _rays(self, pose: CameraPose, px: Sequence[tuple[float, float]]) -> tuple[F64, F64]:
        """Camera centre (3,) and unit rays (N, 3) of ``px`` in ``frame`` (its NED axes taken
        for the pose's local NED: < 0.01 deg apart within 1 km)."""
        assert self.frame is not None
        r_nc = r_ned_from_cam(pose.roll_rad, pose.pitch_rad, pose.yaw_rad, self.mount)
        r_nb = r_nc @ self.mount.r_body_from_cam().T
        o = self.frame.to_ned(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m) + r_nb @ np.asarray(
            self.mount.lever_arm_m, dtype=np.float64)
        d = rays_cam_from_pixels(self.cam, np.asarray(px, dtype=np.float64).reshape(-1, 2))
        d = d @ r_nc.T
        return o, d / np.linalg.norm(d, axis=1, keepdims=True)

    def _ray(self, pose: CameraPose, px: tuple[float, float]) -> tuple[F64, F64]:
        o, d = self._rays(pose, [px])
        return o, d[0]

    def _ang2(self) -> float:
        p = self.params
        f = 0.5 * (self.cam.fx_px + self.cam.fy_px)
        return p.att_white_sigma_rad**2 + (p.pixel_sigma_px / f) ** 2

    def update(self, pose: CameraPose, detections: Sequence[Detection],
               cov_pos_ne_m2: npt.ArrayLike | None = None) -> list[SiteEstimate | None]:
        """Add one frame's detections (rays from ``pose``); returns the estimate of each
        detection's track, in the order of ``detections`` (None: the ray does not meet the
        ground). ``cov_pos_ne_m2``: the fused position's horizontal covariance at this frame
        (the common-mode part; default: the pose's)."""
        p = self.params
        if self.frame is None:
            self.frame = TangentFrame(pose.lat_deg, pose.lon_deg)
        t = pose.t_s
        self._tracks = [k for k in self._tracks if t - k.last_seen_t <= p.max_age_s]
        cpos = np.asarray(cov_pos_ne_m2 if cov_pos_ne_m2 is not None
                          else pose.cov_pos_ned_m2[:2, :2], dtype=np.float64).reshape(2, 2)
        used: set[int] = set()
        out: list[SiteEstimate | None] = []
        s_ang2 = self._ang2()
        if not detections:
            return out
        o, rays = self._rays(pose, [det.center_px for det in detections])
        for det, d in zip(detections, rays, strict=True):
            x0 = self._ground_point(o, d, det.ground_alt_amsl_m)
            if x0 is None:
                out.append(None)
                continue
            g_down = float(x0[2])
            trk = self._associate(x0, used)
            if trk is None:
                trk = self._new_track(g_down, t)
            used.add(trk.tid)
            a = det.alias_ne_m
            if a is not None and (trk.alias_ne is None or math.hypot(
                    a[0] - trk.alias_ne[0], a[1] - trk.alias_ne[1]) <= p.alias_radius_m):
                trk.alias_ne = a  # the caller's site moved a little (its own smoothing)
            self._add_ray(trk, o, d, s_ang2, t)
            trk.last_seen_t = t
            out.append(self._estimate(trk, o, cpos, t))
        if len(self._tracks) > p.max_tracks:
            self._tracks = self._tracks[-p.max_tracks:]
        return out

    def _ground_point(self, o: F64, d: F64, ground_alt_amsl_m: float) -> F64 | None:
        assert self.frame is not None
        g_down = -(ground_alt_amsl_m - self.frame.alt0_m)
        if d[2] <= 1e-3:
            return None
        rng0 = (g_down - o[2]) / d[2]
        if not (math.isfinite(rng0) and rng0 > 0):
            return None
        return o + rng0 * d

    def single_view_ne(self, pose: CameraPose, px: tuple[float, float],
                       ground_alt_amsl_m: float) -> tuple[float, float] | None:
        """Where the pixel's ray from ``pose`` meets the ground height (NE m in ``frame``)."""
        if self.frame is None:
            self.frame = TangentFrame(pose.lat_deg, pose.lon_deg)
        o, d = self._ray(pose, px)
        x0 = self._ground_point(o, d, ground_alt_amsl_m)
        return None if x0 is None else (float(x0[0]), float(x0[1]))

    def terrain_point(self, pose: CameraPose, px: tuple[float, float], h0_amsl_m: float,
                      height_fn: Callable[[float, float], float | None],
                      iterations: int = 20, tol_m: float = 0.02) -> F64 | None:
        """The pixel's ray from ``pose`` cut with the terrain ``height_fn(lat, lon)`` (m AMSL,
        None = unknown) by fixed-point iteration from the height ``h0_amsl_m``: intersect with
        the level plane at h, look the terrain up there, repeat (converges where the terrain
        slope is below the ray's elevation; a half step damps the oscillation on steep
        ground). NED point in ``frame`` or None."""
        if self.frame is None:
            self.frame = TangentFrame(pose.lat_deg, pose.lon_deg)
        o, d = self._ray(pose, px)
        return self.terrain_cut(o, d, h0_amsl_m, height_fn, iterations, tol_m)

    def terrain_cut(self, o: F64, d: F64, h0_amsl_m: float,
                    height_fn: Callable[[float, float], float | None],
                    iterations: int = 20, tol_m: float = 0.02) -> F64 | None:
        """:meth:`terrain_point` for the ray ``o + r d`` (``frame`` NED, unit ``d``)."""
        assert self.frame is not None
        h, x = h0_amsl_m, None
        for i in range(iterations):
            x = self._ground_point(o, d, h)
            if x is None:
                return None
            lat, lon, _ = self.frame.to_geodetic(x)
            hn = height_fn(float(lat), float(lon))
            if hn is None or not math.isfinite(hn):
                return x if i else None
            if abs(hn - h) < tol_m:
                return self._ground_point(o, d, hn)
            h = hn if i < 5 else 0.5 * (h + hn)
        return x

    def lookup(self, north_m: float, east_m: float, pose: CameraPose,
               cov_pos_ne_m2: npt.ArrayLike | None = None) -> SiteEstimate | None:
        """The estimate of the track nearest (north, east) within ``assoc_radius_m`` (no ray
        added), its common-mode covariance taken at ``pose``."""
        k = self._associate(np.array([north_m, east_m, 0.0]), set(), alias=True)
        if k is None or k.n == 0 or self.frame is None:
            return None
        o, _ = self._ray(pose, (self.cam.cx_px, self.cam.cy_px))
        cpos = np.asarray(cov_pos_ne_m2 if cov_pos_ne_m2 is not None
                          else pose.cov_pos_ned_m2[:2, :2], dtype=np.float64).reshape(2, 2)
        return self._estimate(k, o, cpos, pose.t_s)

    def alias_of(self, north_m: float, east_m: float) -> tuple[float, float] | None:
        """The caller's own position (``Detection.alias_ne_m``) of the track nearest
        (north, east) within ``assoc_radius_m``."""
        k = self._associate(np.array([north_m, east_m, 0.0]), set(), alias=True)
        return None if k is None else k.alias_ne

    def _associate(self, x0: F64, used: set[int], alias: bool = False) -> _Track | None:
        best, best_d = None, self.params.assoc_radius_m
        x0n, x0e = float(x0[0]), float(x0[1])
        for k in self._tracks:
            if k.tid in used:
                continue
            dd = math.hypot(k.ne[0] - x0n, k.ne[1] - x0e)
            if alias and k.alias_ne is not None:
                dd = min(dd, math.hypot(k.alias_ne[0] - x0n, k.alias_ne[1] - x0e))
            if dd <= best_d:
                best, best_d = k, dd
        return best

    def _new_track(self, g_down: float, t: float) -> _Track:
        k = _Track(self._next_id, np.zeros((3, 3)), np.zeros(3), g_down,
                   np.array([0.0, 0.0, g_down]), np.eye(3) * 1e6, 0, 0, -math.inf, t)
        self._next_id += 1
        self._tracks.append(k)
        return k

    def _add_ray(self, k: _Track, o: F64, d: F64, s_ang2: float, t: float) -> None:
        p = self.params
        proj = np.eye(3) - np.outer(d, d)
        if k.n == 0:  # first ray: the point is where it meets the ground prior
            rng = max(float((k.x[2] - o[2]) / d[2]), 1e-3)
        else:
            v = k.x - o
            rng = float(v @ d)
            if rng <= 0:
                k.rejected += 1
                self.outliers += 1
                return
            if t - k.last_ray_t < p.min_ray_dt_s:
                return  # nearly the same view: its errors are not independent
            # residual in the plane perpendicular to the ray vs its predicted variance
            e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            basis = np.stack((e1, np.cross(d, e1)))
            var = rng * rng * s_ang2 + p.rel_pos_sigma_m**2
            s = basis @ k.cov @ basis.T + np.eye(2) * var
            r2 = basis @ (v - rng * d)
            if float(r2 @ np.linalg.solve(s, r2)) > self._gate:
                k.rejected += 1
                self.outliers += 1
                return
        w = 1.0 / (rng * rng * s_ang2 + p.rel_pos_sigma_m**2)
        lam = math.exp(-(t - k.last_ray_t) / p.forget_tau_s) if k.n else 1.0
        k.a = lam * k.a + w * proj
        k.b = lam * k.b + w * proj @ o
        sg2 = p.ground_sigma_m**2
        a = k.a + np.outer(_ED, _ED) / sg2
        b = k.b + _ED * k.g_down / sg2
        k.x = np.asarray(np.linalg.solve(a, b), dtype=np.float64)
        k.cov = np.asarray(np.linalg.inv(a), dtype=np.float64)
        k.ne = (float(k.x[0]), float(k.x[1]))
        k.n += 1
        k.last_ray_t = t
        if k.n == 1:
            k.first_ray_t = t

    def _mean_factor(self, k: _Track, tau_s: float) -> float:
        """g(T / tau): the variance of a Gauss–Markov error's mean over the track's views
        relative to its own (module doc)."""
        span = min(k.last_ray_t - k.first_ray_t, 2.0 * self.params.forget_tau_s)  # older fade
        x = max(0.0, span) / tau_s if k.n > 1 else 0.0
        return 1.0 if x < 1e-6 else 2.0 * (x - 1.0 + math.exp(-x)) / (x * x)

    def _att_common2(self, k: _Track) -> float:
        """The attitude error variance (rad^2) common to the track's views (module doc)."""
        p = self.params
        sw2 = p.att_white_sigma_rad**2
        g = self._mean_factor(k, p.att_tau_s)
        return max(0.0, (sw2 + p.att_common_sigma_rad**2) * g - sw2 / max(1, k.n))

    def _estimate(self, k: _Track, o: F64, cpos: F64, t: float) -> SiteEstimate:
        assert self.frame is not None
        rng = float(np.linalg.norm(k.x - o))
        common = cpos * self._mean_factor(k, self.params.pos_tau_s) + np.eye(2) * (
            rng * rng * self._att_common2(k))
        cov = 0.5 * (k.cov[:2, :2] + k.cov[:2, :2].T) + common
        lat, lon, alt = self.frame.to_geodetic(k.x)
        return SiteEstimate(k.tid, t, (float(k.x[0]), float(k.x[1]), float(k.x[2])), cov,
                            ellipse_from_cov(cov, 0.95), k.n, k.rejected, float(lat), float(lon),
                            float(alt))
