"""From a frame to geolocated, reachable landing sites (vision + geometry glue, no I/O).

:class:`SiteFinder` runs :func:`vision.selection.select_sites` on a frame with the GSD of the
capture-time pose, geolocates every site centre and footprint vertex in one vectorised pass
(:func:`geolocate_flat`: flat ground, 95 % ellipse by first-order propagation of the attitude,
height, ground and pixel errors), merges them into a memory of ground sites seen in recent
frames (re-confirmation, class probabilities averaged over frames, occupied sites dropped),
ranks them (water/trees last, road/building probability penalised) and judges reachability
with a caller-given ``reach(north_m, east_m, agl_m)``. :meth:`SiteFinder.verify` re-checks one
chosen site in a new frame: confirmed when its footprint is free in the frame's obstacle map.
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
from companion.decision.model import CandidateSite
from companion.site_geo import FlatGeolocation, PoseAtCapture, geolocate_flat
from flight.camera import (
    CameraIntrinsics,
    Mount,
    project_cam_points,
    r_ned_from_cam,
    rot_body_to_ned,
)
from flight.geodesy import LocalFrame
from flight.geometry import CameraPose
from vision.classifier import load_default
from vision.params import CLASS_NAMES, SelectionParams
from vision.types import BadFrameError

log = logging.getLogger(__name__)

__all__ = ["FinderResult", "FlatGeolocation", "GeoSite", "PoseAtCapture", "SiteFinder",
           "geolocate_flat", "miss_m"]


def miss_m(site: CandidateSite, point_ne_m: tuple[float, float] | None) -> float:
    """Distance (m) from ``site`` to a ground point ``point_ne_m`` (north, east of the vehicle
    the site's distance and bearing are from; None: the vehicle itself)."""
    pn, pe = point_ne_m or (0.0, 0.0)
    b = math.radians(site.bearing_deg)
    return math.hypot(site.distance_m * math.cos(b) - pn, site.distance_m * math.sin(b) - pe)


@dataclass(frozen=True, slots=True)
class GeoSite:
    site: CandidateSite
    polygon_latlon: tuple[tuple[float, float], ...]
    center_px: tuple[float, float]
    t_s: float = math.nan  # issue 15: capture time of the frame center_px is in (NaN: unknown)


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
    overlay_png: bytes | None = None  # the overlay encoded in the worker (fast PNG)

    def candidates(self) -> tuple[CandidateSite, ...]:
        return tuple(g.site for g in self.sites)


MEMORY_MAX_SITES = 100  # ground sites remembered at most (the newest kept)


def _class_vector(probs: dict[str, float]) -> np.ndarray:
    return np.array([float(probs.get(c, 0.0)) for c in CLASS_NAMES])


@dataclass
class _Memo:
    """One ground site remembered across frames (mutable, private to :class:`SiteFinder`)."""

    n_m: float  # north/east of the memory origin (m)
    e_m: float
    lat_deg: float
    lon_deg: float
    ground_alt_amsl_m: float
    first_t_s: float
    last_t_s: float
    seen: int  # frames that found it free (detected, or its footprint free of obstacles)
    probs_sum: np.ndarray | None  # summed class probabilities (None = unclassified)
    suit_sum: float
    risk_sum: float
    missed_t_s: float  # last frame that had it in view and found an obstacle in it
    geo: GeoSite  # the latest observation (polygon, pixel, heading, ellipse)
    n_obs: int = 1  # detections (frames whose sites included it): the sums' count
    gsd_m: float = math.inf  # finest GSD of a detection from above lowalt_verify_agl_m
    detected_t_s: float = -math.inf  # last frame whose own selection found it


class SiteFinder:
    """Vision + geolocation for one camera (intrinsics, mount) and one vehicle config, with a
    memory of the ground sites seen in recent frames.

    Each frame: :func:`vision.selection.select_sites`, then :func:`geolocate_flat` for every
    site centre and footprint vertex at once, then the site memory: a detection within
    ``selection.memory_radius_m`` of a remembered site re-confirms it (class probabilities,
    suitability and risk averaged over the frames that saw it); a remembered site inside this
    frame but not found free is dropped from the candidates (occupied or spurious). Candidates
    are ranked by the companion's score — mean suitability x (1 - P(road or building)) x
    confirmation (``seen / confirm_frames``, capped) — in two tiers: sites most likely of a
    ``last_resort_classes`` class (water, trees) come after every other site and are marked
    ``last_resort`` (the state machine takes them only when nothing else is left). Sites whose
    averaged P(road or building) exceeds ``max_unsafe_prob`` are dropped.
    ``reach(north_m, east_m, agl_m)`` judges a site at that offset from the vehicle.
    """

    def __init__(self, cfg: AppConfig, intrinsics: CameraIntrinsics, mount: Mount,
                 classifier: Any = "default", overlays: bool = True) -> None:
        v, s = cfg.vehicle, cfg.selection
        length, width = max(v.footprint_length_m, v.footprint_width_m), min(
            v.footprint_length_m, v.footprint_width_m)
        self.cfg = cfg
        self.params = SelectionParams(footprint_length_m=length, footprint_width_m=width,
                                      buffer_m=s.buffer_m)
        self.params = replace(self.params, surround=replace(self.params.surround,
                                                            enabled=bool(s.surroundings)))
        # after a thrust loss only what is close is reachable: weigh the distance from the
        # image centre (≈ below a nadir camera) much more
        rk = self.params.ranking
        # ... and what lies around a site only ranks it (no rejection): landing wherever the
        # drift goes is the alternative
        self.urgent_params = replace(self.params, ranking=replace(rk, w_centre=8.0),
                                     surround=replace(self.params.surround, hard=False))
        self.cam = intrinsics
        self.mount = mount
        self.overlays = overlays
        if classifier == "default":
            try:
                classifier = load_default()
            except Exception as e:  # noqa: BLE001 - geometry-only selection still works
                log.warning("site classifier not available (%s): geometry-only selection", e)
                classifier = None
        self.classifier = classifier
        self.previous: Any = None
        self.frames = 0
        self._memory: list[_Memo] = []
        self._origin: tuple[float, float, float, float] | None = None  # lat, lon, M, N cos
        self._cls = CLASS_NAMES
        self._unsafe_idx = [i for i, c in enumerate(CLASS_NAMES) if c in ("road", "building")]
        self._last_idx = [i for i, c in enumerate(CLASS_NAMES) if c in s.last_resort_classes]
        self._blocked_fraction = 0.0

    # ------------------------------------------------------------------ frames and memory
    def _local(self, lat: Any, lon: Any) -> tuple[Any, Any]:
        """North/east (m) of the memory origin (equirectangular: < 1 cm error within 1 km)."""
        if self._origin is None:
            la0, lo0 = float(np.ravel(lat)[0]), float(np.ravel(lon)[0])
            m_r, n_r = LocalFrame(la0, lo0, 0.0).radii_m()
            self._origin = (la0, lo0, m_r, n_r * math.cos(math.radians(la0)))
        la0, lo0, mr, nr = self._origin
        return (np.radians(np.asarray(lat) - la0) * mr, np.radians(np.asarray(lon) - lo0) * nr)

    def _latlon(self, n_m: Any, e_m: Any) -> tuple[Any, Any]:
        assert self._origin is not None
        la0, lo0, mr, nr = self._origin
        return la0 + np.degrees(np.asarray(n_m) / mr), lo0 + np.degrees(np.asarray(e_m) / nr)

    def reset_memory(self) -> None:
        self._memory.clear()

    def gsd_m(self, p: PoseAtCapture) -> float:
        return max(1e-3, p.agl_m) / self.cam.fx_px

    def _pose(self, p: PoseAtCapture) -> Any:
        return CameraPose(p.lat_deg, p.lon_deg, p.alt_amsl_m, p.roll_rad, p.pitch_rad,
                          p.yaw_rad, p.t_s, np.eye(3) * p.pos_sigma_m**2,
                          np.eye(3) * p.att_sigma_rad**2, p.vel_ned_mps)

    def find(self, image_bgr: np.ndarray, pose: PoseAtCapture,
             reach: Callable[[float, float, float], bool], overlay: bool = True,
             urgent: bool = False, prefer_ne_m: tuple[float, float] | None = None,
             clearance_m: float = 0.0) -> FinderResult:
        """Sites from this frame and the memory, best first, geolocated;
        ``reach(north_m, east_m, agl_m)``; ``urgent``: rank sites near ``prefer_ne_m`` (the
        predicted touchdown, north/east of the vehicle; default: below it) first — after the
        free margin around them up to ``clearance_m`` (how far the touchdown may scatter),
        in whole metres."""
        out_res, _, _ = self._find_raw(image_bgr, pose, reach, overlay, urgent, prefer_ne_m,
                                       clearance_m)
        return out_res

    def reevaluate(self, res: FinderResult, lat_deg: float, lon_deg: float, agl_m: float,
                   reach: Callable[[float, float, float], bool], urgent: bool = False,
                   prefer_ne_m: tuple[float, float] | None = None,
                   clearance_m: float = 0.0) -> FinderResult:
        """The same ground sites seen from where the vehicle is now: distances, bearings and
        reachability recomputed (sites are fixed ground points), re-ranked."""
        n_v, e_v = self._local(lat_deg, lon_deg)
        out = []
        for g in res.sites:
            n_s, e_s = self._local(g.site.lat_deg, g.site.lon_deg)
            dn, de = float(n_s - n_v), float(e_s - e_v)
            s2 = replace(g.site, distance_m=math.hypot(dn, de),
                         bearing_deg=math.degrees(math.atan2(de, dn)) % 360.0,
                         reachable=bool(reach(dn, de, agl_m)))
            out.append(replace(g, site=s2))
        return replace(res, sites=self._order(out, urgent, prefer_ne_m, clearance_m))

    def _order(self, sites: list[GeoSite], urgent: bool,
               prefer_ne_m: tuple[float, float] | None,
               clearance_m: float = 0.0) -> tuple[GeoSite, ...]:
        """Reachable first; then other sites before last-resort ones; then by score over
        (1 + distance / ``distance_scale_m``) (urgent: by the free margin, capped at
        ``clearance_m`` and in whole metres, then the distance to the preferred point);
        ranks 1..N; at most ``max_sites``. Not urgent, the score is also scaled by the free
        margin credit (``margin_ref_m``, ``margin_weight``; the margin less the 95 % ellipse): more
        room beats a little nearer."""
        if urgent:
            cap = max(0.0, clearance_m)

            def key(g: GeoSite) -> tuple[Any, ...]:
                room = math.floor(min(g.site.free_margin_m, cap))
                return (not g.site.reachable, g.site.last_resort, -room,
                        miss_m(g.site, prefer_ne_m))
        else:
            sel = self.cfg.selection
            scale, ref, wm = sel.distance_scale_m, sel.margin_ref_m, sel.margin_weight

            def key(g: GeoSite) -> tuple[Any, ...]:
                # room beyond the geolocation ellipse: the margin that is really there
                free = g.site.free_margin_m - g.site.ellipse_95_m
                room = 1.0 + wm * min(max(0.0, free), ref) / ref
                return (not g.site.reachable, g.site.last_resort,
                        -g.site.score * room / (1.0 + g.site.distance_m / scale))
        ordered = sorted(sites, key=key)[: self.cfg.selection.max_sites]
        return tuple(replace(g, site=replace(g.site, rank=i + 1)) for i, g in enumerate(ordered))

    def _find_raw(self, image_bgr: np.ndarray, pose: PoseAtCapture,
                  reach: Callable[[float, float, float], bool] | None = None,
                  overlay_on: bool = True, urgent: bool = False,
                  prefer_ne_m: tuple[float, float] | None = None,
                  clearance_m: float = 0.0,
                  ) -> tuple[FinderResult, np.ndarray | None, float]:
        """find() plus the obstacle map (analysis grid) and its scale (analysis px/frame px)."""
        from vision.selection import draw_overlay, select_sites

        reach = reach or (lambda dn, de, a: True)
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
        timing = dict(res.timing_ms)
        if not res.usable:
            return FinderResult(pose.t_s, False, res.reason, (), gsd, time.perf_counter() - t0,
                                timing_ms=timing), None, 1.0
        t1 = time.perf_counter()
        sel = self.cfg.selection
        kept = [s for s in res.sites if not (s.relaxed and not sel.allow_relaxed)]
        # every centre and footprint vertex in one vectorised pass
        pix: list[tuple[float, float]] = []
        spans: list[tuple[int, int]] = []
        for s in kept:
            a = len(pix)
            pix.append((float(s.center_px[0]), float(s.center_px[1])))
            pix.extend((float(x), float(y)) for x, y in s.polygon_px)
            spans.append((a, len(pix)))
        geo = geolocate_flat(self.cam, self.mount, pose, np.asarray(pix).reshape(-1, 2))
        n_v, e_v = self._local(pose.lat_deg, pose.lon_deg)
        n_v, e_v = float(n_v), float(e_v)
        obs: list[tuple[float, float, Any, GeoSite]] = []
        for s, (a, b) in zip(kept, spans, strict=True):
            if not geo.valid[a]:
                continue
            dn, de = (float(x) for x in geo.ne_m[a])
            verts = geo.ne_m[a + 1:b]
            vn, ve = n_v + verts[:, 0], e_v + verts[:, 1]
            vla, vlo = self._latlon(vn, ve)
            poly = tuple((float(la), float(lo)) for la, lo, ok in
                         zip(vla, vlo, geo.valid[a + 1:b], strict=True) if ok)
            la, lo = self._latlon(n_v + dn, e_v + de)
            semi = float(geo.ellipse_95_rel_m[a])
            cs = CandidateSite(
                rank=0, lat_deg=float(la), lon_deg=float(lo),
                ground_alt_amsl_m=pose.ground_alt_amsl_m, class_name=s.class_name,
                suitability=float(s.suitability), risk=float(s.risk),
                distance_m=math.hypot(dn, de), bearing_deg=math.degrees(math.atan2(de, dn)) % 360,
                ellipse_95_m=semi if math.isfinite(semi) else 0.0, relaxed=bool(s.relaxed),
                heading_deg=float(s.heading_deg), free_margin_m=float(s.free_margin_m))
            obs.append((n_v + dn, e_v + de, s, GeoSite(cs, poly, (float(s.center_px[0]),
                                                                  float(s.center_px[1])), pose.t_s)))
        t2 = time.perf_counter()
        timing["geolocate"] = (t2 - t1) * 1e3
        cands = self._remember(obs, pose, (n_v, e_v), reach, res.obstacle, float(res.scale))
        out = self._order(cands, urgent, prefer_ne_m, clearance_m)
        t3 = time.perf_counter()
        timing["memory"] = (t3 - t2) * 1e3
        overlay = png = None
        if self.overlays and overlay_on:
            try:
                import cv2

                overlay = draw_overlay(image_bgr, res)
                ok, buf = cv2.imencode(".png", overlay, [cv2.IMWRITE_PNG_COMPRESSION, 1])
                png = buf.tobytes() if ok else None
            except Exception as e:  # noqa: BLE001 - the overlay is a nicety
                log.debug("overlay failed: %s", e)
            timing["overlay"] = (time.perf_counter() - t3) * 1e3
        return FinderResult(pose.t_s, True, "ok" if out else "no safe site in view",
                            out, gsd, time.perf_counter() - t0, overlay,
                            timing, png), res.obstacle, float(res.scale)

    def _in_view(self, pose: PoseAtCapture, dn: np.ndarray, de: np.ndarray,
                 margin_px: float) -> np.ndarray:
        """Which ground points (NE offsets from the vehicle, on the ground plane) project inside
        the frame with ``margin_px`` to spare."""
        r_nc = r_ned_from_cam(pose.roll_rad, pose.pitch_rad, pose.yaw_rad, self.mount)
        o = rot_body_to_ned(pose.roll_rad, pose.pitch_rad, pose.yaw_rad) @ np.asarray(
            self.mount.lever_arm_m, dtype=np.float64)
        pts = np.stack((dn, de, np.full_like(dn, pose.agl_m)), axis=1) - o
        uv = project_cam_points(self.cam, pts @ r_nc)  # rows: R^T p
        ok = np.all(np.isfinite(uv), axis=1)
        w, h = self.cam.width_px, self.cam.height_px
        with np.errstate(invalid="ignore"):
            ok &= (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - margin_px)
            ok &= (uv[:, 1] >= margin_px) & (uv[:, 1] <= h - margin_px)
        return ok

    def _remember(self, obs: list[tuple[float, float, Any, GeoSite]], pose: PoseAtCapture,
                  veh_ne: tuple[float, float], reach: Callable[[float, float, float], bool],
                  obstacle: np.ndarray | None, scale: float) -> list[GeoSite]:
        """Merge this frame's detections into the memory; the candidates it now supports."""
        sel = self.cfg.selection
        t = pose.t_s
        mem = [m for m in self._memory if t - m.last_t_s <= sel.memory_max_age_s]
        gsd_high = self.gsd_m(pose) if pose.agl_m >= sel.lowalt_verify_agl_m else math.inf
        matched: set[int] = set()
        for n, e, s, g in obs:
            best, best_d = -1, sel.memory_radius_m
            for i, m in enumerate(mem):
                if i in matched:
                    continue
                d = math.hypot(m.n_m - n, m.e_m - e)
                if d <= best_d:
                    best, best_d = i, d
            pv = _class_vector(s.class_probs) if s.class_probs else None
            if best < 0:
                mem.append(_Memo(n, e, g.site.lat_deg, g.site.lon_deg, g.site.ground_alt_amsl_m,
                                 t, t, 1, pv, float(s.suitability), float(s.risk), -math.inf,
                                 g, gsd_m=gsd_high, detected_t_s=t))
                matched.add(len(mem) - 1)
                continue
            m = mem[best]
            matched.add(best)
            m.gsd_m = min(m.gsd_m, gsd_high)
            w = 1.0 / (m.seen + 1)
            # position: the newest (closest, lowest) view geolocates best — a running mean
            # would drag it toward older, worse fixes; keep a light smoothing
            m.n_m, m.e_m = (1 - max(w, 0.5)) * m.n_m + max(w, 0.5) * n, \
                (1 - max(w, 0.5)) * m.e_m + max(w, 0.5) * e
            la, lo = self._latlon(m.n_m, m.e_m)
            m.lat_deg, m.lon_deg = float(la), float(lo)
            m.ground_alt_amsl_m = g.site.ground_alt_amsl_m
            m.seen += 1
            m.n_obs += 1
            m.last_t_s = t
            m.detected_t_s = t
            if pv is not None:
                m.probs_sum = pv if m.probs_sum is None else m.probs_sum + pv
            m.suit_sum += float(s.suitability)
            m.risk_sum += float(s.risk)
            m.geo = g
        # remembered sites in this frame but not among its sites: free or blocked footprint
        unmatched = [i for i in range(len(mem)) if i not in matched]
        if unmatched and obstacle is not None:
            fp_px = (max(self.params.footprint_length_m, 1.0) / 2 + self.params.buffer_m) / \
                self.gsd_m(pose)
            dn = np.array([mem[i].n_m - veh_ne[0] for i in unmatched])
            de = np.array([mem[i].e_m - veh_ne[1] for i in unmatched])
            inside = self._in_view(pose, dn, de, fp_px)  # one vectorised projection
            for i, ok, a, b in zip(unmatched, inside, dn, de, strict=True):
                if not ok:
                    continue
                free = self._footprint_free(pose, obstacle, scale, float(a), float(b))
                if free is True:
                    mem[i].seen += 1
                    mem[i].last_t_s = t
                elif free is False:
                    mem[i].missed_t_s = t
        self._memory = mem[-MEMORY_MAX_SITES:]
        # found occupied in this frame: neither it nor a remembered site close to it
        occupied = [(m.n_m, m.e_m) for m in self._memory
                    if m.missed_t_s >= m.last_t_s and m.missed_t_s == t]
        r_occ = sel.occupied_radius_m
        out: list[GeoSite] = []
        for m in self._memory:
            if m.missed_t_s >= m.last_t_s:
                continue  # the latest look at it did not find it free
            if m.detected_t_s < t and any(math.hypot(m.n_m - a, m.e_m - b) <= r_occ
                                          for a, b in occupied):
                continue  # only remembered (not found by this frame's selection), next to
                # a site occupied now: whatever took that one may be moving
            cs = self._summarise(m, veh_ne, pose.agl_m, reach)
            if cs is not None:
                out.append(replace(m.geo, site=cs))
        return out

    def _summarise(self, m: _Memo, veh_ne: tuple[float, float], agl_m: float,
                   reach: Callable[[float, float, float], bool]) -> CandidateSite | None:
        sel = self.cfg.selection
        suit = m.suit_sum / m.n_obs
        risk = m.risk_sum / m.n_obs
        if m.probs_sum is not None:
            probs = m.probs_sum / m.n_obs
            cls = self._cls[int(np.argmax(probs))]
            p_unsafe = float(probs[self._unsafe_idx].sum())
            p_last = float(probs[self._last_idx].sum())
        else:
            cls, p_unsafe, p_last = m.geo.site.class_name, 0.0, 0.0
        last = p_last >= sel.last_resort_prob or cls in sel.last_resort_classes
        if cls in sel.exclude_classes or p_unsafe > sel.max_unsafe_prob:
            return None
        if m.geo.site.relaxed and not sel.allow_relaxed:
            return None
        # last-resort sites skip the suitability gate (their class weight keeps them below
        # it by design); they are only taken when nothing else is left
        if suit < sel.min_suitability and not last:
            return None
        confirm = min(1.0, m.seen / sel.confirm_frames)
        score = suit * (1.0 - p_unsafe) * (0.55 + 0.45 * confirm)
        dn, de = m.n_m - veh_ne[0], m.e_m - veh_ne[1]
        return replace(m.geo.site, lat_deg=m.lat_deg, lon_deg=m.lon_deg,
                       ground_alt_amsl_m=m.ground_alt_amsl_m, class_name=cls,
                       suitability=float(suit), risk=float(risk),
                       distance_m=math.hypot(dn, de),
                       bearing_deg=math.degrees(math.atan2(de, dn)) % 360.0,
                       reachable=bool(reach(dn, de, agl_m)), last_resort=bool(last),
                       confirmations=m.seen, score=float(score))

    def verify(self, image_bgr: np.ndarray, pose: PoseAtCapture, site: CandidateSite
               ) -> tuple[bool | None, str, FinderResult, tuple[float, float] | None]:
        """Re-check ``site`` in a new frame. Returns (ok, detail, result, refined lat/lon);
        ok None = the site is not (well) inside this frame, no verdict. Refined: the
        remembered site's position after this frame, when it was re-detected within
        ``memory_radius_m``."""
        fp = max(self.params.footprint_length_m, 1.0)
        n_v, e_v = self._local(pose.lat_deg, pose.lon_deg)
        n_s, e_s = self._local(site.lat_deg, site.lon_deg)
        dn, de = float(n_s - n_v), float(e_s - e_v)
        margin_px = (fp / 2 + self.params.buffer_m) / self.gsd_m(pose)
        empty = FinderResult(pose.t_s, False, "", (), 0.0, 0.0)
        if not self._in_view(pose, np.array([dn]), np.array([de]), margin_px)[0]:
            return None, "site not in view", empty, None
        low = self.cfg.selection.lowalt_verify_agl_m
        memo = self._memo_at(n_s, e_s)
        if low > 0 and pose.agl_m < low and memo is not None and \
                memo.gsd_m > 1.2 * self.gsd_m(pose):
            return self._verify_low(image_bgr, pose, memo, dn, de)
        res, obstacle, scale = self._find_raw(image_bgr, pose)
        if not res.usable or obstacle is None:
            return None, f"frame unusable: {res.reason}", res, None
        free = self._footprint_free(pose, obstacle, scale, dn, de)
        if free is None:
            return None, "site not in view", res, None
        if free:
            return True, "footprint still free", res, self._refined((n_s, e_s), pose.t_s)
        frac = self._blocked_fraction
        return False, f"obstacle in the footprint ({100 * frac:.0f} %)", res, None

    def _memo_at(self, n_m: float, e_m: float) -> _Memo | None:
        """The remembered site nearest (n_m, e_m), within ``memory_radius_m``."""
        best: _Memo | None = None
        best_d = self.cfg.selection.memory_radius_m
        for m in self._memory:
            d = math.hypot(m.n_m - n_m, m.e_m - e_m)
            if d <= best_d:
                best, best_d = m, d
        return best

    def _verify_low(self, image_bgr: np.ndarray, pose: PoseAtCapture, memo: _Memo,
                    dn: float, de: float
                    ) -> tuple[bool | None, str, FinderResult, tuple[float, float] | None]:
        """Re-check below ``lowalt_verify_agl_m``. The close-up is a few metres across: a wall
        or the water a metre beside the footprint is out of view and the close-up looks
        featureless, so "free in this frame" is no confirmation on its own. The frame is
        area-resampled to the GSD the site was confirmed with from higher up (site memory)
        and checked there: an obstacle in the footprint rejects (something is there now);
        a free or featureless close-up passes only if the memory confirmed the site (seen
        free in ``confirm_frames`` frames with its surroundings in view), else no verdict."""
        import cv2

        from vision.selection import select_sites

        t0 = time.perf_counter()
        f = self.gsd_m(pose) / memo.gsd_m
        h, w = image_bgr.shape[:2]
        small = cv2.resize(image_bgr, (max(16, round(w * f)), max(16, round(h * f))),
                           interpolation=cv2.INTER_AREA)
        mem_cm = 100.0 * memo.gsd_m
        confirmed = memo.seen >= self.cfg.selection.confirm_frames and \
            memo.missed_t_s < memo.last_t_s
        memory = (f"site memory: seen free in {memo.seen} frames at up to {mem_cm:.1f} cm/px"
                  + ("" if confirmed else " (not confirmed)"))
        try:
            res = select_sites(small, memo.gsd_m, self.params, self.classifier)
        except (BadFrameError, ValueError) as e:
            return None, f"low altitude: bad frame ({e})", FinderResult(
                pose.t_s, False, str(e), (), memo.gsd_m, time.perf_counter() - t0), None
        out = FinderResult(pose.t_s, res.usable, res.reason, (), memo.gsd_m,
                           time.perf_counter() - t0, timing_ms=dict(res.timing_ms))
        free: bool | None = None
        if res.usable and res.obstacle is not None:
            free = self._footprint_free(pose, res.obstacle, float(res.scale) * f, dn, de)
            if free is None:
                return None, "site not in view", out, None
        if free is False:
            return False, (f"obstacle in the footprint at {mem_cm:.1f} cm/px "
                           f"({100 * self._blocked_fraction:.0f} %)"), out, None
        seen = "free" if free else f"no verdict ({res.reason})"
        if confirmed:
            return True, f"low altitude: close-up {seen}; {memory}", out, None
        return None, f"low altitude: close-up {seen}; {memory}", out, None

    def _footprint_free(self, pose: PoseAtCapture, obstacle: np.ndarray, scale: float,
                        dn: float, de: float) -> bool | None:
        """Is the footprint (square of the footprint length; the buffer is already grown into
        the obstacle map) at the ground point ``dn, de`` (m from the vehicle) free in this
        frame's obstacle map? None = not (fully) inside the frame."""
        fp = max(self.params.footprint_length_m, 1.0)
        u, v = self._pixel_of(pose, dn, de)
        if not (math.isfinite(u) and math.isfinite(v)):
            return None
        half_a = fp / 2.0 / self.gsd_m(pose) * scale
        ua, va = u * scale, v * scale
        h, w = obstacle.shape
        x0, x1 = int(math.floor(ua - half_a)), int(math.ceil(ua + half_a)) + 1
        y0, y1 = int(math.floor(va - half_a)), int(math.ceil(va + half_a)) + 1
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            return None
        blocked = int(np.count_nonzero(obstacle[y0:y1, x0:x1]))
        self._blocked_fraction = blocked / max(1, (y1 - y0) * (x1 - x0))
        return blocked == 0

    def _pixel_of(self, pose: PoseAtCapture, dn: float, de: float) -> tuple[float, float]:
        r_nc = r_ned_from_cam(pose.roll_rad, pose.pitch_rad, pose.yaw_rad, self.mount)
        o = rot_body_to_ned(pose.roll_rad, pose.pitch_rad, pose.yaw_rad) @ np.asarray(
            self.mount.lever_arm_m, dtype=np.float64)
        uv = project_cam_points(self.cam, (np.array([[dn, de, pose.agl_m]]) - o) @ r_nc)[0]
        return float(uv[0]), float(uv[1])

    def _refined(self, ne: tuple[Any, Any], t_s: float) -> tuple[float, float] | None:
        """The remembered position of ``site`` if this very frame re-detected it."""
        n, e = float(ne[0]), float(ne[1])
        best: _Memo | None = None
        best_d = self.cfg.selection.memory_radius_m
        for m in self._memory:
            d = math.hypot(m.n_m - n, m.e_m - e)
            if m.last_t_s == t_s and d <= best_d:
                best, best_d = m, d
        return (best.lat_deg, best.lon_deg) if best is not None else None
