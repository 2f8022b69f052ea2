"""The vision worker: one job at a time — a frame, the pose at its capture time, the site
finder (CPU work through ``compute``: a worker thread on a real loop, charged to the clock on
virtual time) — answering the machine with :class:`~companion.decision.model.Sites` /
:class:`~companion.decision.model.Verify` events through ``post``.

It never sees the app: it is given the camera, the finder, the frame poses, the journal and
four callables — ``post`` (an event to the machine), ``status`` (a STATUSTEXT), ``compute``
and ``snapshot``, which returns a frozen :class:`VisionSnapshot` (reachability, the drift
prediction) taken on the control loop when the frame is in; the CPU work only reads that.

Purposes: ``PRESELECT`` keeps the latest usable result (:attr:`VisionWorker.preselect`);
``SELECT`` ranks sites (after a thrust loss centre-first toward the predicted touchdown, and
best effort — :func:`companion.policies.best_effort` — when none is in reach); ``VERIFY``
passes at the first success of two frames; ``RECHECK`` (on the way) and ``WATCH`` (final
metres) fail only after two failed frames in a row (:class:`companion.policies.Debounce`).
"""

from __future__ import annotations

import asyncio
import functools
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import pymap3d

from companion.camera_source import Frame, FrameSource
from companion.capture_pose import CaptureFusionParams, CapturePose
from companion.config import AppConfig
from companion.decision.model import (
    MAV_SEVERITY_CRITICAL,
    CandidateSite,
    Purpose,
    RequestSelection,
    Sites,
    Vehicle,
    Verify,
)
from companion.journal import Journal
from companion.observe import ground_alt_m
from companion.policies import Debounce, best_effort
from companion.reach import DriftPrediction
from companion.reachable import ReachSnapshot
from companion.sites import FinderResult, PoseAtCapture, SiteFinder
from companion.stats import AppStats
from flight.geodesy import horizontal_m
from flight.state import StateTracker

PRESELECT_TASK = "fl-vision-preselect"
VERIFY_TRIES = 2  # frames a verification at a re-check height may take
VERIFY_RETRY_S = 0.3
CLOSE_TO_SITE_M = 10.0  # a re-check this close (or at the last re-check height) refines
SITE_IDS_KEPT = 500


@dataclass(frozen=True, slots=True)
class VisionSnapshot:
    """What a vision job may know of the app, frozen on the control loop at ``t_s``."""

    t_s: float
    reach: ReachSnapshot
    urgent: bool  # after a thrust loss: centre-first, drift-aware ranking
    drift: DriftPrediction | None  # the predicted touchdown (urgent only)


class Compute:
    """CPU work: in a worker thread on a real loop; on virtual time inline and charged to the
    simulated clock — ``nominal_s`` per call keeps runs deterministic (None: the measured wall
    time; ``charged_s`` sums it)."""

    def __init__(self, vtime: bool, nominal_s: float | None) -> None:
        self.vtime = vtime
        self.nominal_s = nominal_s
        self.charged_s = 0.0

    async def __call__(self, fn: Callable[[], Any]) -> Any:
        if self.vtime:
            t0 = time.perf_counter()
            out = fn()
            wall = time.perf_counter() - t0
            charge = wall if self.nominal_s is None else self.nominal_s
            self.charged_s += charge
            await asyncio.sleep(charge)
            return out
        return await asyncio.get_running_loop().run_in_executor(None, fn)


class FramePoses:
    """The pose at a frame's capture time: interpolated between the bracketing telemetry
    samples (:mod:`companion.capture_pose`), else the latest attitude with the position
    extrapolated by the velocity (``camera.capture_pose = false``, or no bracket)."""

    def __init__(self, tracker: StateTracker | None, use_capture_pose: bool,
                 fusion: CaptureFusionParams | None = None) -> None:
        self.tracker = tracker
        self.use_capture_pose = use_capture_pose
        self.capture = CapturePose(fusion=fusion)  # issue 15: position from the fusion filter
        if tracker is not None and hasattr(tracker, "add_update_listener"):
            tracker.add_update_listener(lambda _t: self.capture.observe(tracker.state))

    def at(self, t_s: float) -> PoseAtCapture | None:
        if self.tracker is None:
            return None
        st = self.tracker.state
        p, att = st.position, st.attitude
        g = ground_alt_m(st)
        if p is None or att is None or g is None:
            return None
        g = self.capture.ground_under(p.lat_deg, p.lon_deg, g)  # issue 15: a DEM's, not home's
        cp = self.capture.at(t_s) if self.use_capture_pose else None
        if cp is not None:
            sig = float(math.sqrt(max(0.0, (cp.cov_pos_ned_m2[0, 0] + cp.cov_pos_ned_m2[1, 1])
                                      / 2.0)))
            return PoseAtCapture(cp.lat_deg, cp.lon_deg, cp.alt_amsl_m, cp.roll_rad, cp.pitch_rad,
                                 cp.yaw_rad, t_s=t_s, ground_alt_amsl_m=g, pos_sigma_m=sig,
                                 vel_ned_mps=cp.vel_ned_mps)
        dt = max(-0.5, min(0.5, t_s - p.t_s))
        vn, ve, vd = p.vel_ned_mps
        lat, lon, alt = pymap3d.ned2geodetic(vn * dt, ve * dt, vd * dt, p.lat_deg, p.lon_deg,
                                             p.alt_amsl_m)
        eph = st.gps.eph_m if st.gps is not None and st.gps.eph_m else 1.0
        return PoseAtCapture(float(lat), float(lon), float(alt), att.roll_rad, att.pitch_rad,
                             att.yaw_rad, t_s=t_s, ground_alt_amsl_m=g,
                             pos_sigma_m=min(5.0, max(0.3, eph)), vel_ned_mps=p.vel_ned_mps)


class SelectionRecorder:
    """Every selection to the journal: its sites (ids kept to mark the chosen one), the
    overlay, a ``selection`` record; counted in the app's stats."""

    def __init__(self, journal: Journal, stats: AppStats, now: Callable[[], float]) -> None:
        self.journal = journal
        self.stats = stats
        self.now = now
        self.site_ids: dict[tuple[float, float], int] = {}

    def record(self, res: FinderResult, purpose: Purpose, **extra: Any) -> None:
        self.stats.selections += 1
        self.stats.vision_wall_s.append(res.wall_s)
        sites = [{"rank": g.site.rank, "lat_deg": g.site.lat_deg, "lon_deg": g.site.lon_deg,
                  "class_name": g.site.class_name, "suitability": g.site.suitability,
                  "risk": g.site.risk, "distance_m": g.site.distance_m,
                  "bearing_deg": g.site.bearing_deg, "ellipse_95_m": g.site.ellipse_95_m,
                  "reachable": g.site.reachable, "relaxed": g.site.relaxed,
                  "free_margin_m": g.site.free_margin_m,
                  "polygon_latlon": [list(x) for x in g.polygon_latlon],
                  "purpose": purpose} for g in res.sites]
        t = self.now()
        overlay = None
        if res.overlay_png is not None or res.overlay_bgr is not None:
            overlay = self.journal.save_overlay(
                t, res.overlay_png if res.overlay_png is not None else res.overlay_bgr, purpose)
        ids = self.journal.add_sites(t, sites, frame=overlay or "")
        for g, sid in zip(res.sites, ids, strict=False):
            self.site_ids[(round(g.site.lat_deg, 7), round(g.site.lon_deg, 7))] = sid
        del_n = len(self.site_ids) - SITE_IDS_KEPT
        if del_n > 0:
            for k in list(self.site_ids)[:del_n]:
                del self.site_ids[k]
        self.journal.write("selection", t, purpose=purpose, usable=res.usable,
                           reason=res.reason, gsd_m=res.gsd_m, wall_ms=res.wall_s * 1e3,
                           n_sites=len(sites), overlay=overlay, **extra)

    def wall(self, wall_s: float) -> None:
        """A selection not recorded (pre-selection): only its CPU time, the last 1000."""
        self.stats.vision_wall_s.append(wall_s)
        del self.stats.vision_wall_s[:-1000]

    def mark_chosen(self, site: CandidateSite) -> None:
        sid = self.site_ids.get((round(site.lat_deg, 7), round(site.lon_deg, 7)))
        if sid is not None:
            self.journal.mark_chosen(sid)


class VisionWorker:
    """Runs vision jobs (see the module docstring); ``camera_ok`` is what the last capture
    said."""

    def __init__(self, cfg: AppConfig, camera: FrameSource | None, finder: SiteFinder,
                 poses: FramePoses, recorder: SelectionRecorder, journal: Journal, *,
                 now: Callable[[], float], post: Callable[[Any], None],
                 status: Callable[[str, int], None],
                 compute: Callable[[Callable[[], Any]], Awaitable[Any]],
                 snapshot: Callable[[], VisionSnapshot], reverify_agl_m: float,
                 stopped: Callable[[], bool],
                 on_error: Callable[[str, BaseException], None]) -> None:
        self.cfg = cfg
        self.camera = camera
        self.finder = finder
        self.poses = poses
        self.recorder = recorder
        self.journal = journal
        self.now = now
        self.post = post
        self.status = status
        self.compute = compute
        self.snapshot = snapshot
        self.reverify_agl_m = reverify_agl_m  # the first re-check height, m AGL
        self.stopped = stopped
        self.camera_ok = True
        self.debounce = Debounce()
        self.preselect: tuple[float, FinderResult] | None = None  # (frame t_s, result)
        self.task: asyncio.Task[None] | None = None
        self.pending: RequestSelection | None = None
        self.on_error = on_error
        self.tracks: Any = None  # issue 15: companion.site_tracks.AppSiteTracks (app sets it)

    # ------------------------------------------------------------------ jobs
    def busy(self) -> bool:
        return self.task is not None and not self.task.done()

    def cancel(self) -> None:
        """Drop the job in flight and the one queued."""
        if self.task is not None and not self.task.done():
            self.task.cancel()
        self.pending = None

    def _start(self, req: RequestSelection, name: str | None = None) -> None:
        self.task = asyncio.create_task(self._job(req), name=name or f"fl-vision-{req.purpose}")

    def request(self, req: RequestSelection) -> None:
        """A job from the machine or the supervisor: a running pre-selection gives way; a
        re-check / watch is dropped while another job runs; anything else waits its turn."""
        if self.busy():
            assert self.task is not None
            if self.task.get_name() == PRESELECT_TASK:
                self.task.cancel()
                self.task = None
                self._start(req)
                return
            if req.purpose in (Purpose.RECHECK, Purpose.WATCH):
                return
            self.pending = req
            return
        self._start(req)

    def start_preselect(self) -> None:
        self._start(RequestSelection(Purpose.PRESELECT), PRESELECT_TASK)

    def answer_from_preselect(self, v: Vehicle, reaches: Callable[[float, float, float], bool],
                              t_s: float) -> bool:
        """At a trigger: answer the machine from the monitoring selection re-evaluated from
        where the vehicle ``v`` is now (the caller checked it is fresh,
        :func:`companion.policies.preselect_usable`). False (nothing posted) if no site is
        left; fresh frames confirm the site on the way."""
        assert self.preselect is not None
        taken_t_s, pre = self.preselect
        res = self.finder.reevaluate(pre, v.lat_deg, v.lon_deg, v.agl_m, reaches)
        if not res.sites:
            return False
        self.preselect = None
        self.recorder.record(res, Purpose.SELECT, preselected_age_s=t_s - taken_t_s)
        self.journal.write("note", t_s, text=(
            f"trigger answered from the monitoring selection ({t_s - taken_t_s:.1f} s old, "
            "re-evaluated from the current position); fresh frames re-check the site on the "
            "way and at each re-check height"))
        reason = "" if any(s.site.reachable for s in res.sites) else "no reachable site"
        self.post(Sites(res.candidates(), reason))
        return True

    async def _job(self, req: RequestSelection) -> None:
        try:
            await self.run_once(req)
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001 - a vision fault must not stop the landing
            self.on_error(f"vision {req.purpose}", e)
            if req.purpose is Purpose.SELECT:
                self.post(Sites((), f"vision error: {type(e).__name__}"))
            elif req.purpose is Purpose.VERIFY:
                self.post(Verify(True, "vision error — unverified"))
        finally:
            nxt, self.pending = self.pending, None
            if nxt is not None and not self.stopped():
                self._start(nxt)

    # ------------------------------------------------------------------ one job
    async def frame(self) -> Frame | None:
        if self.camera is None:
            self.camera_ok = False
            return None
        f = await self.camera.capture(self.now(), self.cfg.camera.dead_after_s)
        ok = f is not None
        if ok != self.camera_ok:
            self.camera_ok = ok
            self.journal.write("camera", self.now(), ok=ok)
            if not ok:
                self.status("FL: camera dead", MAV_SEVERITY_CRITICAL)
        return f

    def _unanswered(self, req: RequestSelection, why: str) -> None:
        if req.purpose is Purpose.SELECT:
            self.post(Sites((), why))
        elif req.purpose is Purpose.VERIFY:
            self.post(Verify(True, f"{why} — unverified"))

    async def run_once(self, req: RequestSelection) -> None:
        tries = VERIFY_TRIES if req.purpose is Purpose.VERIFY else 1
        min_agl = self.cfg.selection.min_agl_m
        for attempt in range(tries):
            frame = await self.frame()
            if frame is None:
                self._unanswered(req, "camera dead")
                return
            pose = self.poses.at(frame.t_s)
            if pose is None:
                if req.purpose is Purpose.SELECT:
                    self.post(Sites((), "no pose for the frame"))
                elif req.purpose is Purpose.VERIFY:
                    self.post(Verify(True, "no pose — unverified"))
                return
            if pose.agl_m < min_agl and req.purpose is not Purpose.SELECT:
                if req.purpose is not Purpose.WATCH:
                    self.post(Verify(True, f"below {min_agl:g} m — no check"))
                return
            if req.purpose is Purpose.PRESELECT:
                await self._preselect(frame, pose)
                return
            if req.purpose is Purpose.SELECT:
                await self._select(frame, pose)
                return
            if await self._verify(req, frame, pose, attempt == tries - 1):
                return
            await asyncio.sleep(VERIFY_RETRY_S)

    def _reach(self, snap: VisionSnapshot, pose: PoseAtCapture) -> Any:  # issue 15: depth
        return self.tracks.reach_with_depth(snap.reach.reaches, pose) if self.tracks else \
            snap.reach.reaches

    async def _preselect(self, frame: Frame, pose: PoseAtCapture) -> None:
        snap = self.snapshot()
        res = await self.compute(functools.partial(
            self.finder.find, frame.image_bgr, pose, self._reach(snap, pose), overlay=False))
        res = self.tracks.apply_frame(res, pose) if self.tracks else res  # issue 15
        self.recorder.wall(res.wall_s)
        if res.usable:
            self.preselect = (frame.t_s, res)

    async def _select(self, frame: Frame, pose: PoseAtCapture) -> None:
        snap = self.snapshot()
        urgent = snap.urgent
        prefer = None
        clearance = 0.0
        if urgent:
            pred = snap.drift
            if pred is not None:
                prefer = pred.drift_ne_m
                clearance = pred.scatter_m
                self.journal.write("drift", self.now(), lat_deg=pose.lat_deg,
                                   lon_deg=pose.lon_deg, t_air_s=pred.t_air_s,
                                   drift_ne_m=pred.drift_ne_m, radius_m=pred.radius_m,
                                   sink_mps=pred.sink_mps, saturated=pred.saturated,
                                   scatter_m=pred.scatter_m, steer_m=pred.steer_m,
                                   spinning=pred.spinning)
                self.status(f"FL: {pred.words()}", MAV_SEVERITY_CRITICAL)
        res = await self.compute(functools.partial(
            self.finder.find, frame.image_bgr, pose, self._reach(snap, pose), urgent=urgent,
            prefer_ne_m=prefer, clearance_m=clearance))
        res = self.tracks.apply_frame(res, pose) if self.tracks else res  # issue 15
        self.recorder.record(res, Purpose.SELECT)
        reason = res.reason if not res.sites else ""
        if urgent and res.sites and not any(s.site.reachable for s in res.sites):
            best = best_effort(res, prefer)
            if best is not None:
                res, note = best
                self.journal.write("note", self.now(), text=note)
                self.status("FL: no site in reach — best effort to nearest",
                            MAV_SEVERITY_CRITICAL)
        if res.sites and not any(s.site.reachable for s in res.sites):
            reason = "no reachable site"
        self.post(Sites(res.candidates(), reason))

    async def _verify(self, req: RequestSelection, frame: Frame, pose: PoseAtCapture,
                      last: bool) -> bool:
        """One frame of a verification / re-check / watch; True when the job is done."""
        assert req.site is not None
        site = req.site
        fsite = self.tracks.fused_frame(site) if self.tracks else site  # issue 15: fused frame
        out = await self.compute(functools.partial(self.finder.verify, frame.image_bgr, pose,
                                                   fsite))
        ok, detail, res, refined = out
        if self.tracks:  # issue 15: the track's refined position, in the autopilot's frame
            res = self.tracks.apply_frame(res, pose)
            refined = self.tracks.refined_frame(site, pose, refined) if refined else refined
        if res.sites or res.overlay_bgr is not None:
            self.recorder.record(res, req.purpose, site_rank=site.rank, ok=ok, detail=detail)
        self.journal.write("verify", self.now(), purpose=req.purpose, ok=ok, detail=detail,
                           site_rank=site.rank, agl_m=pose.agl_m)
        if req.purpose in (Purpose.WATCH, Purpose.RECHECK):
            if ok is None:
                return True
            self.debounce, fire = self.debounce.update(bool(ok))
            if req.purpose is Purpose.WATCH:
                # the final descent: only an obstacle matters (an OK would re-send the land)
                if fire:
                    self.post(Verify(False, f"{detail} during the landing"))
                return True
            if ok:
                close = pose.agl_m <= self.reverify_agl_m + 1.0 or \
                    horizontal_m(pose.lat_deg, pose.lon_deg, site.lat_deg,
                                 site.lon_deg) < CLOSE_TO_SITE_M
                r = refined if close and refined else (None, None)
                self.post(Verify(True, detail, r[0], r[1]))
            elif fire:
                self.post(Verify(False, detail))
            return True
        # verify at a re-check height: pass at the first success, fail after two failures
        if ok is True:
            self.post(Verify(True, detail, refined[0] if refined else None,
                             refined[1] if refined else None))
            return True
        if ok is None and last:
            self.post(Verify(True, f"{detail} — unverified"))
            return True
        if ok is False and last:
            self.post(Verify(False, detail))
            return True
        return False
