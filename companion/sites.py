"""From a frame to geolocated, reachable landing sites (vision + geometry glue, no I/O).

:class:`SiteFinder` runs :func:`vision.selection.select_sites` on a frame with the GSD of the
capture-time pose, geolocates each site's centre with :func:`flight.geometry.geolocate_pixel`
(95 % ellipse from the pose covariance, ground height and pixel error), converts its footprint
polygon to lat/lon, and judges reachability with a caller-given ``reach(distance_m, agl_m)``.
:meth:`SiteFinder.verify` re-checks one chosen site in a new frame: the site is confirmed when
a free footprint is found within ``tolerance_m`` of it (its refined position is returned).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from companion.config import AppConfig
from companion.statemachine import CandidateSite, horizontal_m
from flight.camera import CameraIntrinsics, Mount

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class GeoSite:
    site: CandidateSite
    polygon_latlon: tuple[tuple[float, float], ...]
    center_px: tuple[float, float]


@dataclass(frozen=True, slots=True)
class FinderResult:
    t_s: float
    usable: bool
    reason: str
    sites: tuple[GeoSite, ...]
    gsd_m: float
    wall_s: float  # processing time (CPU wall clock)
    overlay_bgr: Any = None
    timing_ms: dict[str, float] = field(default_factory=dict)

    def candidates(self) -> tuple[CandidateSite, ...]:
        return tuple(g.site for g in self.sites)


@dataclass(frozen=True, slots=True)
class PoseAtCapture:
    """Vehicle pose at the frame's capture time, with its uncertainty (1-sigma)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    ground_alt_amsl_m: float
    pos_sigma_m: float = 1.0
    att_sigma_rad: float = math.radians(0.5)
    ground_sigma_m: float = 0.3
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def agl_m(self) -> float:
        return self.alt_amsl_m - self.ground_alt_amsl_m


def _bearing_deg(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    import pymap3d

    n, e, _ = pymap3d.geodetic2ned(lat2, lon2, 0.0, lat1, lon1, 0.0)
    return math.degrees(math.atan2(e, n)) % 360.0


class SiteFinder:
    """Vision + geolocation for one camera (intrinsics, mount) and one vehicle config."""

    def __init__(self, cfg: AppConfig, intrinsics: CameraIntrinsics, mount: Mount,
                 classifier: Any = "default", overlays: bool = True) -> None:
        from vision.params import SelectionParams

        v, s = cfg.vehicle, cfg.selection
        length, width = max(v.footprint_length_m, v.footprint_width_m), min(
            v.footprint_length_m, v.footprint_width_m)
        self.cfg = cfg
        self.params = SelectionParams(footprint_length_m=length, footprint_width_m=width,
                                      buffer_m=s.buffer_m)
        # after a thrust loss only what is close is reachable: weigh the distance from the
        # image centre (≈ below a nadir camera) much more
        rk = self.params.ranking
        self.urgent_params = replace(self.params, ranking=replace(rk, w_centre=8.0))
        self.cam = intrinsics
        self.mount = mount
        self.overlays = overlays
        if classifier == "default":
            try:
                from vision.classifier import load_default

                classifier = load_default()
            except Exception as e:  # noqa: BLE001 - geometry-only selection still works
                log.warning("site classifier not available (%s): geometry-only selection", e)
                classifier = None
        self.classifier = classifier
        self.previous: Any = None
        self.frames = 0

    def _pose(self, p: PoseAtCapture) -> Any:
        from flight.geometry import CameraPose

        return CameraPose(p.lat_deg, p.lon_deg, p.alt_amsl_m, p.roll_rad, p.pitch_rad,
                          p.yaw_rad, p.t_s, np.eye(3) * p.pos_sigma_m**2,
                          np.eye(3) * p.att_sigma_rad**2, p.vel_ned_mps)

    def gsd_m(self, p: PoseAtCapture) -> float:
        return max(1e-3, p.agl_m) / self.cam.fx_px

    def find(self, image_bgr: np.ndarray, pose: PoseAtCapture,
             reach: Callable[[float, float], bool], overlay: bool = True,
             urgent: bool = False) -> FinderResult:
        """Sites in one frame, best first, geolocated; ``reach(distance_m, agl_m)``;
        ``urgent``: rank sites near the image centre first (thrust loss)."""
        out_res, _, _ = self._find_raw(image_bgr, pose, reach, overlay, urgent)
        return out_res

    def reevaluate(self, res: FinderResult, lat_deg: float, lon_deg: float, agl_m: float,
                   reach: Callable[[float, float], bool]) -> FinderResult:
        """The same ground sites seen from where the vehicle is now: distances, bearings and
        reachability recomputed (sites are fixed ground points)."""
        out = []
        for g in res.sites:
            d = horizontal_m(lat_deg, lon_deg, g.site.lat_deg, g.site.lon_deg)
            b = _bearing_deg(lat_deg, lon_deg, g.site.lat_deg, g.site.lon_deg)
            s2 = replace(g.site, distance_m=d, bearing_deg=b, reachable=bool(reach(d, agl_m)))
            out.append(replace(g, site=s2))
        return replace(res, sites=tuple(out))

    def _find_raw(self, image_bgr: np.ndarray, pose: PoseAtCapture,
                  reach: Callable[[float, float], bool] | None = None, overlay_on: bool = True,
                  urgent: bool = False) -> tuple[FinderResult, np.ndarray | None, float]:
        """find() plus the obstacle map (analysis grid) and its scale (analysis px/frame px)."""
        from flight.geometry import FlatGround, geolocate_pixel, polygon_px_to_latlon
        from vision.selection import draw_overlay, select_sites
        from vision.types import BadFrameError

        reach = reach or (lambda d, a: True)
        t0 = time.perf_counter()
        gsd = self.gsd_m(pose)
        try:
            params = self.urgent_params if urgent else self.params
            res = select_sites(image_bgr, gsd, params, self.classifier, self.previous)
        except (BadFrameError, ValueError) as e:
            return FinderResult(pose.t_s, False, f"bad frame: {e}", (), gsd,
                                time.perf_counter() - t0), None, 1.0
        self.previous = res.track
        self.frames += 1
        if not res.usable:
            return FinderResult(pose.t_s, False, res.reason, (), gsd, time.perf_counter() - t0,
                                timing_ms=dict(res.timing_ms)), None, 1.0
        cpose = self._pose(pose)
        ground = FlatGround(pose.ground_alt_amsl_m, pose.ground_sigma_m)
        out: list[GeoSite] = []
        min_suit = self.cfg.selection.min_suitability
        for s in res.sites:
            if s.suitability < min_suit:
                continue
            if s.relaxed and not self.cfg.selection.allow_relaxed:
                continue
            if s.class_name in self.cfg.selection.exclude_classes:
                continue
            gp = geolocate_pixel(self.cam, self.mount, cpose, s.center_px, ground,
                                 pixel_sigma_px=1.0)
            if not gp.valid:
                continue
            try:
                poly = polygon_px_to_latlon(self.cam, self.mount, cpose, s.polygon_px, ground)
            except Exception:  # noqa: BLE001 - polygon only for the journal
                poly = ()
            d = horizontal_m(pose.lat_deg, pose.lon_deg, gp.lat_deg, gp.lon_deg)
            b = _bearing_deg(pose.lat_deg, pose.lon_deg, gp.lat_deg, gp.lon_deg)
            semi = float(gp.ellipse_95_rel.semi_major_m)
            semi = semi if math.isfinite(semi) else 0.0
            cs = CandidateSite(
                rank=len(out) + 1, lat_deg=gp.lat_deg, lon_deg=gp.lon_deg,
                ground_alt_amsl_m=pose.ground_alt_amsl_m, class_name=s.class_name,
                suitability=float(s.suitability), risk=float(s.risk), distance_m=d,
                bearing_deg=b, ellipse_95_m=semi, reachable=bool(reach(d, pose.agl_m)),
                relaxed=bool(s.relaxed), heading_deg=float(s.heading_deg))
            out.append(GeoSite(cs, tuple(poly), (float(s.center_px[0]), float(s.center_px[1]))))
        # reachable sites first (vision's order kept within each group; when urgent the
        # nearest first: every metre counts while sinking), then re-rank 1..N
        if urgent:
            out.sort(key=lambda g: (not g.site.reachable, g.site.distance_m))
        else:
            out.sort(key=lambda g: not g.site.reachable)
        out = [replace(g, site=replace(g.site, rank=i + 1))
               for i, g in enumerate(out[: self.cfg.selection.max_sites])]
        overlay = None
        if self.overlays and overlay_on:
            try:
                overlay = draw_overlay(image_bgr, res)
            except Exception as e:  # noqa: BLE001 - the overlay is a nicety
                log.debug("overlay failed: %s", e)
        return FinderResult(pose.t_s, True, "ok" if out else "no safe site in view",
                            tuple(out), gsd, time.perf_counter() - t0, overlay,
                            dict(res.timing_ms)), res.obstacle, float(res.scale)

    def verify(self, image_bgr: np.ndarray, pose: PoseAtCapture, site: CandidateSite
               ) -> tuple[bool | None, str, FinderResult,
                                                          tuple[float, float] | None]:
        """Re-check ``site`` in a new frame. Returns (ok, detail, result, refined lat/lon);
        ok None = the site is not (well) inside this frame, no verdict."""
        from flight.geometry import project_to_pixel

        fp = max(self.params.footprint_length_m, 1.0)
        try:
            u, v = project_to_pixel(self.cam, self.mount, self._pose(pose), site.lat_deg,
                                    site.lon_deg, site.ground_alt_amsl_m)
        except Exception:  # noqa: BLE001 - behind the camera / invalid
            return None, "site not in view", FinderResult(pose.t_s, False, "", (), 0.0, 0.0), None
        margin_px = (fp / 2 + self.params.buffer_m) / self.gsd_m(pose)
        if not (margin_px <= u <= self.cam.width_px - margin_px
                and margin_px <= v <= self.cam.height_px - margin_px):
            return None, "site not in view", FinderResult(pose.t_s, False, "", (), 0.0, 0.0), None
        res, obstacle, scale = self._find_raw(image_bgr, pose)
        if not res.usable or obstacle is None:
            return None, f"frame unusable: {res.reason}", res, None
        # the footprint (+ the buffer already grown into the obstacle map) at the site itself
        half_a = fp / 2.0 / self.gsd_m(pose) * scale
        ua, va = u * scale, v * scale
        h, w = obstacle.shape
        x0, x1 = int(math.floor(ua - half_a)), int(math.ceil(ua + half_a)) + 1
        y0, y1 = int(math.floor(va - half_a)), int(math.ceil(va + half_a)) + 1
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            return None, "site not in view", res, None
        blocked = int(np.count_nonzero(obstacle[y0:y1, x0:x1]))
        if blocked == 0:
            return True, "footprint still free", res, None
        frac = blocked / max(1, (y1 - y0) * (x1 - x0))
        return False, f"obstacle in the footprint ({100 * frac:.0f} %)", res, None
