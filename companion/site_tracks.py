"""The app's site refinement over frames: :class:`AppSiteTracks` puts each site's refined
position and 95 % ellipse (from the multi-ray tracks of :mod:`companion.site_tracker`) into a
:class:`FinderResult`, moves it into the autopilot's frame, and marks sites whose ellipse
exceeds their free margin (buffer + obstacle-free ground) as not reachable: the state machine
does not fly to them. With a DEM the ground height under each site is the terrain's and the
depth checks (slope / roughness / step) refuse sites before they can be chosen.

The tracker's names (:class:`SiteTracks`, :class:`TrackParams`, :class:`Detection`,
:class:`SiteEstimate`) are re-exported here, where their callers import them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.depth import load_depth
from companion.site_geo import camera_pose_of, fits_margin, to_autopilot_frame
from companion.site_tracker import Detection, SiteEstimate, SiteTracks, TrackParams
from flight.camera import CameraIntrinsics, Mount
from flight.geodesy import horizontal_m
from flight.intersection import TangentFrame

__all__ = ["AppSiteTracks", "Detection", "SiteEstimate", "SiteTracks", "TrackParams",
           "camera_pose_of", "fits_margin", "to_autopilot_frame"]


class AppSiteTracks:
    """The app's use of :class:`SiteTracks` (one owner: the app's event loop; inputs are frozen
    results and poses). ``enabled`` False: results pass through unchanged.
    ``ground_alt_fn(lat, lon)``: ground height under a point (a DEM), None = the site's own."""

    def __init__(self, cam: CameraIntrinsics, mount: Mount, params: TrackParams | None,
                 buffer_m: float, enabled: bool = True,
                 ground_alt_fn: Callable[[float, float], float | None] | None = None,
                 site_check_fn: Callable[[float, float], str | None] | None = None) -> None:
        self.tracks = SiteTracks(cam, mount, params)
        self.buffer_m = buffer_m
        self.enabled = enabled
        self.ground_alt_fn = ground_alt_fn
        self.site_check_fn = site_check_fn  # depth: None = fit, else why not
        self.refused = 0  # sites marked not reachable for an ellipse larger than their margin
        self.refused_depth: dict[str, int] = {}  # reason -> count
        self.depth: Any = None
        self.capture: Any = None

    @classmethod
    def from_config(cls, cfg: Any, cam: CameraIntrinsics, mount: Mount, depth: Any = "load"
                    ) -> AppSiteTracks:
        """From ``[fusion]``; ``depth`` (a :class:`companion.depth.DemDepth`, None, or "load":
        ``[terrain] dem_file``, a bad file raising ConfigError) gives the ground height under
        each site and its slope / roughness / step checks."""
        if isinstance(depth, str):
            depth = load_depth(cfg)
        f = cfg.fusion
        p = TrackParams(assoc_radius_m=min(f.track_radius_m, cfg.selection.memory_radius_m),
                        pixel_sigma_px=f.pixel_sigma_px,
                        alias_radius_m=cfg.selection.memory_radius_m,
                        pos_tau_s=f.gps_tau_s)
        fp = max(cfg.vehicle.footprint_length_m, cfg.vehicle.footprint_width_m)
        check = None if depth is None else (
            lambda la, lo: depth.check_site(la, lo, fp))  # noqa: E731
        # a DEM's checks run on the tracks: a configured DEM turns them on
        out = cls(cam, mount, p, cfg.selection.buffer_m, f.refine_sites or depth is not None,
                  None if depth is None else depth.height_at, check)
        out.depth = depth
        return out

    def bind(self, capture: Any) -> AppSiteTracks:
        """Take the fused position covariance and the autopilot's frame offset from
        ``capture`` (a :class:`companion.capture_pose.CapturePose`) in the ``*_frame`` calls;
        give it the DEM (the vehicle's own height above the ground under it, not home)."""
        self.capture = capture
        if self.ground_alt_fn is not None and hasattr(capture, "terrain_fn"):
            capture.terrain_fn = self.ground_alt_fn
        return self

    def depth_note(self) -> str:
        """What the decision has for depth (said once at start)."""
        if self.depth is None:
            return "FL: no depth (no DEM): flat ground assumed"
        return str(self.depth.describe())

    def _fusion(self) -> tuple[Any, tuple[float, float]]:
        c = self.capture
        if c is None:
            return None, (0.0, 0.0)
        return c.position_cov_ne_m2(), c.frame_offset_ne_m()

    def apply_frame(self, res: Any, pose: Any) -> Any:
        """:meth:`apply` with the bound capture pose's covariance and frame offset."""
        cov, off = self._fusion()
        return self.apply(res, pose, cov, off)

    def refined_frame(self, site: Any, pose: Any, fallback: tuple[float, float] | None
                      ) -> tuple[float, float] | None:
        """:meth:`refined` with the bound capture pose's covariance and frame offset."""
        cov, off = self._fusion()
        return self.refined(site, pose, fallback, cov, off)

    def fused_frame(self, site: Any) -> Any:
        """The site as the finder knows it: :meth:`fused_site` with the bound capture pose's
        frame offset, then — when a track holds it — the finder's own last position of it
        (its site memory is keyed by that, not by the refined point)."""
        fs = self.fused_site(site, self._fusion()[1])
        tr = self.tracks
        if not self.enabled or tr.frame is None:
            return fs
        sn, se, _ = tr.frame.to_ned(fs.lat_deg, fs.lon_deg, 0.0)
        alias = tr.alias_of(float(sn), float(se))
        if alias is None:
            return fs
        la, lo, _ = tr.frame.to_geodetic((alias[0], alias[1], 0.0))
        return replace(fs, lat_deg=float(la), lon_deg=float(lo))

    def reach_with_depth(self, reaches: Callable[[float, float, float], bool], pose: Any
                         ) -> Callable[[float, float, float], bool]:
        """The finder's ``reach(dn, de, agl)`` also needing the depth checks where the flat
        point (dn, de) of ``pose`` really is (ray cut with the DEM): refused sites then do not
        crowd fit ones out of the finder's ``max_sites`` (a green roof filling the view)."""
        check, height = self.site_check_fn, self.ground_alt_fn
        if check is None or height is None:
            return reaches
        tr = self.tracks
        cp = camera_pose_of(pose)
        if tr.frame is None:
            tr.frame = TangentFrame(pose.lat_deg, pose.lon_deg)
        frame = tr.frame
        o, _ = tr._ray(cp, (tr.cam.cx_px, tr.cam.cy_px))
        vn, ve, _ = frame.to_ned(pose.lat_deg, pose.lon_deg, 0.0)
        g_down = -(pose.ground_alt_amsl_m - frame.alt0_m)

        def fn(dn: float, de: float, agl_m: float) -> bool:
            if not reaches(dn, de, agl_m):
                return False
            d = np.array([vn + dn, ve + de, g_down]) - o
            x = tr.terrain_cut(o, d / np.linalg.norm(d), pose.ground_alt_amsl_m, height)
            la, lo, _ = frame.to_geodetic(x if x is not None else (vn + dn, ve + de, 0.0))
            return check(float(la), float(lo)) is None
        return fn

    def _depth_ok(self, lat: float, lon: float) -> bool:
        if self.site_check_fn is None:
            return True
        why = self.site_check_fn(lat, lon)
        if why is not None:
            key = why.split(" ")[1] if " " in why else why
            self.refused_depth[key] = self.refused_depth.get(key, 0) + 1
        return why is None

    def _ground(self, lat: float, lon: float, default: float) -> float:
        h = self.ground_alt_fn(lat, lon) if self.ground_alt_fn is not None else None
        return float(h) if h is not None and math.isfinite(h) else float(default)

    def apply(self, res: Any, pose: Any, cov_pos_ne_m2: npt.ArrayLike | None = None,
              offset_ne_m: tuple[float, float] = (0.0, 0.0)) -> Any:
        """``res`` (a FinderResult geolocated with the fused ``pose``) with each site at its
        track's refined position and 95 % ellipse, moved into the autopilot's frame by
        ``offset_ne_m`` (what the state machine commands). A site detected in this frame (its
        centre pixel's ray from ``pose`` lands within the association radius of it) adds a
        ray; a remembered site takes its track's estimate; sites whose ellipse does not fit
        their margin are marked not reachable and ranked after the reachable ones; sites the
        depth checks refuse are dropped (no later re-ranking or best effort can choose them)."""
        sites = getattr(res, "sites", ())
        if not sites:
            return res
        if not self.enabled:
            return self._shifted(res, offset_ne_m)  # (the depth checks are in _shifted too)
        cp = camera_pose_of(pose)
        tr = self.tracks
        if tr.frame is None:
            tr.frame = TangentFrame(pose.lat_deg, pose.lon_deg)
        frame = tr.frame
        dets: list[Detection] = []
        det_idx: list[int] = []
        est: list[SiteEstimate | None] = [None] * len(sites)
        for i, g in enumerate(sites):
            sn, se, _ = frame.to_ned(g.site.lat_deg, g.site.lon_deg, 0.0)
            # detected in this frame: its pixel is from this frame (a remembered site keeps
            # the pixel of the frame that last found it: that pixel seen from this pose is
            # another ground point) and the finder's own (flat) view of it lands on it
            sv = tr.single_view_ne(cp, g.center_px, g.site.ground_alt_amsl_m) \
                if _this_frame(g, pose.t_s) else None
            if sv is not None and math.hypot(sv[0] - sn, sv[1] - se) <= tr.params.assoc_radius_m:
                h = g.site.ground_alt_amsl_m
                if self.ground_alt_fn is not None:  # depth: the terrain under the ray
                    x = tr.terrain_point(cp, g.center_px, h, self.ground_alt_fn)
                    if x is not None:
                        h = frame.alt0_m - float(x[2])
                dets.append(Detection(g.center_px, h, (float(sn), float(se))))
                det_idx.append(i)
            else:
                est[i] = tr.lookup(float(sn), float(se), cp, cov_pos_ne_m2)
        for i, e in zip(det_idx, tr.update(cp, dets, cov_pos_ne_m2), strict=True):
            est[i] = e
        out = []
        for g, e in zip(sites, est, strict=True):
            if e is None:
                if self._depth_ok(g.site.lat_deg, g.site.lon_deg):
                    la, lo = to_autopilot_frame(g.site.lat_deg, g.site.lon_deg, offset_ne_m)
                    out.append(replace(g, site=replace(g.site, lat_deg=la, lon_deg=lo)))
                continue
            if not self._depth_ok(e.lat_deg, e.lon_deg):
                continue  # not a candidate (a later re-evaluation must not revive it)
            semi = e.ellipse.semi_major_m
            vn, ve, _ = frame.to_ned(pose.lat_deg, pose.lon_deg, 0.0)
            dn, de = e.point_ned_m[0] - vn, e.point_ned_m[1] - ve
            ok = fits_margin(semi, g.site.free_margin_m, self.buffer_m)
            self.refused += int(g.site.reachable and not ok)
            la, lo = to_autopilot_frame(e.lat_deg, e.lon_deg, offset_ne_m)
            s2 = replace(g.site, lat_deg=la, lon_deg=lo, ellipse_95_m=semi,
                         distance_m=horizontal_m(pose.lat_deg, pose.lon_deg, e.lat_deg,
                                                 e.lon_deg),
                         bearing_deg=math.degrees(math.atan2(de, dn)) % 360.0,
                         reachable=g.site.reachable and ok,
                         ground_alt_amsl_m=self._ground(e.lat_deg, e.lon_deg,
                                                        g.site.ground_alt_amsl_m))
            out.append(replace(g, site=s2))
        return replace(res, sites=self._ranked(out))

    def _shifted(self, res: Any, offset_ne_m: tuple[float, float]) -> Any:
        out = []
        for g in res.sites:
            if self._depth_ok(g.site.lat_deg, g.site.lon_deg):
                la, lo = to_autopilot_frame(g.site.lat_deg, g.site.lon_deg, offset_ne_m)
                out.append(replace(g, site=replace(g.site, lat_deg=la, lon_deg=lo)))
        return replace(res, sites=self._ranked(out))

    @staticmethod
    def _ranked(out: list[Any]) -> tuple[Any, ...]:
        order = sorted(range(len(out)), key=lambda i: not out[i].site.reachable)
        return tuple(replace(out[i], site=replace(out[i].site, rank=r + 1))
                     for r, i in enumerate(order))

    @staticmethod
    def fused_site(site: Any, offset_ne_m: tuple[float, float]) -> Any:
        """A commanded (autopilot-frame) CandidateSite moved back into the fused frame the
        finder geolocates in."""
        la, lo = to_autopilot_frame(site.lat_deg, site.lon_deg,
                                    (-offset_ne_m[0], -offset_ne_m[1]))
        return replace(site, lat_deg=la, lon_deg=lo)

    def refined(self, site: Any, pose: Any, fallback: tuple[float, float] | None,
                cov_pos_ne_m2: npt.ArrayLike | None = None,
                offset_ne_m: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float] | None:
        """The refined (lat, lon) of ``site`` (a commanded CandidateSite, autopilot frame)
        from its track, else ``fallback`` (the finder's own, fused frame); in the autopilot's
        frame."""
        tr = self.tracks
        e = None
        if self.enabled and tr.frame is not None:
            fs = self.fused_site(site, offset_ne_m)
            sn, se, _ = tr.frame.to_ned(fs.lat_deg, fs.lon_deg, 0.0)
            e = tr.lookup(float(sn), float(se), camera_pose_of(pose), cov_pos_ne_m2)
        if e is not None:
            return to_autopilot_frame(e.lat_deg, e.lon_deg, offset_ne_m)
        if fallback is None:
            return None
        return to_autopilot_frame(fallback[0], fallback[1], offset_ne_m)


def _this_frame(g: Any, t_s: float) -> bool:
    """Whether the GeoSite ``g``'s centre pixel is from the frame captured at ``t_s`` (its
    ``t_s``; a GeoSite without one — NaN — is taken as this frame's)."""
    t = getattr(g, "t_s", math.nan)
    return bool(math.isnan(t) or abs(t - t_s) < 1e-6)
