"""Live geolocation, closed loop in the built-in simulator (issue 15): latest attitude vs the
capture-time fused pose vs fused + multi-frame refinement, in the same run.

Per seeded episode: a :class:`sitl.sim.Simulator` PX4 quadcopter in wind (mean 3-8 m/s from a
random direction, Gauss–Markov gusts 1 m/s / 3 s) with the autopilot's GPS-aided estimate
off by a Gauss–Markov error (``gps_noise`` failure: 1 m / 30 s — the controller flies on it,
GLOBAL_POSITION_INT reports it) and the reported attitude off by 0.5 deg / 3 s
(``att_noise``). The companion side is the app's own code: the MAVLink stream (ATTITUDE
25 Hz, GLOBAL_POSITION_INT 10 Hz, GPS_RAW_INT 5 Hz) decoded by :class:`flight.state.StateTracker`
into :class:`companion.capture_pose.CapturePose` (fusion + pose buffer), geolocation by
:func:`companion.sites.geolocate_flat`, refinement by :class:`companion.site_tracks.SiteTracks`.

After PREFLIGHT_S = 120 s on the ground (GPS error stationary, fusion converged), the vehicle
takes off to 30 m and searches for 40 s: legs at 4 m/s while the heading swings
±90 deg every 4 s (yaw rate limited to 30 deg/s). Ground sites are true points on a 12 m grid
(jittered); a 1280x720, 80 deg nadir camera exposes at 5 Hz; each site in view is detected at
its true projection from the *true* pose at exposure plus 1.5 px white noise; the frame is
delivered ``latency`` (30-80 ms, per episode) later stamped with the exposure time (5 ms
stamp error) and processed with the telemetry received by then:

* latest  — the latest attitude and the latest position extrapolated by its velocity to the
  frame time (``camera.capture_pose = false``: the app's fallback path);
* fused   — the capture-time pose (fused position, slerped attitude), single frame;
* refined — the fused pose's rays into the site tracks (incremental intersection).

Then the closed loop: the vehicle flies to the refined position of the best-seen track near
it, descends through 15 m and 6 m re-sending the refined position, and lands
(MAV_CMD_NAV_LAND at 2 m). touchdown_err_true_m: the true touchdown vs the true site.

Site errors are |estimate - true site| of every detection (refined: its track's estimate
after that frame); coverage95_refined: the share of refined estimates whose true site lies in
their 95 % ellipse. Each episode's errors are dominated by its one or two draws of the GPS
error (30 s correlation, 40 s search), so the coverage needs many episodes: BENCH_SEEDS
(default 3001-3024, 24 episodes, ``"a-b"`` or a list) in BENCH_WORKERS (default 2) processes.
Development used seeds 1-25 (the common-mode model: 2-25); 1001-1008 were the previous
round's report seeds and are no longer reported.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(_ROOT, "bench")
sys.path[:] = [_ROOT] + [p for p in sys.path if os.path.abspath(p or ".") not in (_ROOT, _BENCH)]

import numpy as np  # noqa: E402
import pymap3d  # noqa: E402
from pymavlink.dialects.v20 import all as mavlink  # noqa: E402

from companion.capture_pose import CapturePose  # noqa: E402
from companion.site_tracks import Detection, SiteTracks, to_autopilot_frame  # noqa: E402
from companion.sites import PoseAtCapture, geolocate_flat  # noqa: E402
from flight.camera import CameraIntrinsics, Mount, project_cam_points, r_ned_from_cam  # noqa: E402
from flight.state import StateTracker  # noqa: E402
from flight.telemetry import VehicleState  # noqa: E402
from flight.uncertainty import CHI2_2DOF_95, mahalanobis2  # noqa: E402
from sitl.failures import parse_failure  # noqa: E402
from sitl.harness import DirectLink  # noqa: E402
from sitl.sim import SimConfig, Simulator  # noqa: E402
from sitl.vehicle import CopterParams, WindParams  # noqa: E402

M = mavlink


def _seeds(text: str) -> list[int]:
    """``"3001-3024"`` or ``"2,3,5"`` (or both, comma-separated)."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    if not out:
        raise SystemExit(f"BENCH_SEEDS={text!r}: no seeds")
    return out


SEEDS = _seeds(os.environ.get("BENCH_SEEDS", "3001-3024"))
WORKERS = max(1, min(int(os.environ.get("BENCH_WORKERS", "2")), len(SEEDS)))
AGL_M = 30.0
CAM_HZ = 5.0
SEARCH_S = 40.0
PREFLIGHT_S = 120.0
PIXEL_SIGMA_PX = 1.5
STAMP_SIGMA_S = 0.005
CAM = CameraIntrinsics.from_fov(1280, 720, 80.0)
MOUNT = Mount(0.0, 0.0, 0.0)
STREAMS_HZ = {"ATTITUDE": 25.0, "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0,
              "HEARTBEAT": 1.0, "EXTENDED_SYS_STATE": 2.0}


def latest_pose(st: VehicleState, t_s: float, ground_alt_m: float) -> PoseAtCapture | None:
    """The app's fallback path (companion.app._pose_at with camera.capture_pose = false):
    the latest attitude, the latest position extrapolated by its velocity to ``t_s``."""
    p, att = st.position, st.attitude
    if p is None or att is None:
        return None
    dt = max(-0.5, min(0.5, t_s - p.t_s))
    vn, ve, vd = p.vel_ned_mps
    lat, lon, alt = pymap3d.ned2geodetic(vn * dt, ve * dt, vd * dt, p.lat_deg, p.lon_deg,
                                         p.alt_amsl_m)
    eph = st.gps.eph_m if st.gps is not None and st.gps.eph_m else 1.0
    return PoseAtCapture(float(lat), float(lon), float(alt), att.roll_rad, att.pitch_rad,
                         att.yaw_rad, t_s=t_s, ground_alt_amsl_m=ground_alt_m,
                         pos_sigma_m=min(5.0, max(0.3, eph)), vel_ned_mps=p.vel_ned_mps)


class Episode:
    def __init__(self, seed: int) -> None:
        self.seed = seed
        rng = self.rng = np.random.default_rng(seed)
        self.latency_s = float(rng.uniform(0.030, 0.080))
        wspd, wdir = float(rng.uniform(3.0, 8.0)), float(rng.uniform(0.0, 2 * math.pi))
        self.wind_mps = wspd
        wind = WindParams(mean_ned_mps=(wspd * math.cos(wdir), wspd * math.sin(wdir), 0.0),
                          gust_std_mps=1.0, gust_tau_s=3.0)
        self.sim = Simulator(SimConfig(
            autopilot="px4", seed=seed, wind=wind, px4_default_streams=False, ekf_ready_s=1.0,
            copter=CopterParams(yaw_rate_max_rad_s=math.radians(30.0))))
        self.sim.inject(parse_failure("gps_noise@0:sigma=1.0,tau=30"))
        self.sim.inject(parse_failure("att_noise@0:sigma=0.5,tau=3"))
        self.link = DirectLink(self.sim, sysid=245, compid=191, keep=False)
        self.tracker = StateTracker()
        self.cap = CapturePose()
        self.tracks = SiteTracks(CAM, MOUNT)
        self.ground_alt_m = self.sim.frame.alt0_m
        g = np.arange(-150.0, 150.01, 12.0)
        gn, ge = np.meshgrid(g, g, indexing="ij")
        self.sites_ne = np.stack((gn.ravel(), ge.ravel()), 1) + rng.uniform(-3, 3, (g.size**2, 2))
        self.pending: list[tuple[float, float, list[tuple[int, float, float]]]] = []
        self.next_exp = 0.0
        self.err: dict[str, list[float]] = {"latest": [], "fused": [], "refined": []}
        self.m2: list[float] = []
        self.track_truth: dict[int, dict[int, int]] = {}  # track id -> true site -> votes
        self.last_est: dict[int, tuple[float, float, int]] = {}  # track -> lat, lon, rays
        self.yaw_rates: list[float] = []
        self.pos_err: list[tuple[float, float]] = []
        self.pos_sig: list[float] = []

    # ---------------------------------------------------------------- plumbing
    def step(self, dt_s: float) -> None:
        for _ in range(max(1, round(dt_s / 0.01))):  # 10 ms ticks: frames handled on arrival
            for r in self.link.run(0.01, tick_s=0.01):
                if self.tracker.update(r.msg, r.t_s):
                    self.cap.observe(self.tracker.state)
            self._camera()
        self.yaw_rates.append(abs(self.sim.copter.s.yaw_rate_rad_s) if self.sim.copter else 0.0)

    def _camera(self) -> None:
        t = self.sim.t_s
        tr = self.sim.truth
        if self.next_exp and t >= self.next_exp and tr.height_agl_m > 5.0:
            self._expose(self.next_exp)
            self.next_exp += 1.0 / CAM_HZ
        while self.pending and self.pending[0][0] <= t:
            _, stamp, dets = self.pending.pop(0)
            self._process(stamp, dets)

    def _expose(self, t_exp: float) -> None:
        tr = self.sim.truth_at(t_exp)
        r_nc = r_ned_from_cam(tr.roll_rad, tr.pitch_rad, tr.yaw_rad, MOUNT)
        pn, pe, pd = tr.pos_ned_m
        rel = np.column_stack((self.sites_ne[:, 0] - pn, self.sites_ne[:, 1] - pe,
                               np.full(len(self.sites_ne), -pd)))
        uv = project_cam_points(CAM, rel @ r_nc)
        uv = uv + self.rng.normal(0.0, PIXEL_SIGMA_PX, uv.shape)
        m = 40.0
        ok = np.all(np.isfinite(uv), 1) & (uv[:, 0] > m) & (uv[:, 0] < CAM.width_px - m) & \
            (uv[:, 1] > m) & (uv[:, 1] < CAM.height_px - m)
        dets = [(int(i), float(uv[i, 0]), float(uv[i, 1])) for i in np.flatnonzero(ok)]
        stamp = t_exp + float(self.rng.normal(0.0, STAMP_SIGMA_S))
        self.pending.append((t_exp + self.latency_s, stamp, dets))

    def _ne(self, lat: float, lon: float) -> tuple[float, float]:
        n, e, _ = self.sim.frame.to_ned(lat, lon, self.ground_alt_m)
        return n, e

    def _process(self, stamp: float, dets: list[tuple[int, float, float]]) -> None:
        if not dets:
            return
        st = self.tracker.state
        px = np.array([(u, v) for _, u, v in dets])
        truth = self.sites_ne[[i for i, _, _ in dets]]
        la = latest_pose(st, stamp, self.ground_alt_m)
        cp = self.cap.at(stamp)
        if la is None or cp is None:
            return
        fused = PoseAtCapture(cp.lat_deg, cp.lon_deg, cp.alt_amsl_m, cp.roll_rad, cp.pitch_rad,
                              cp.yaw_rad, t_s=stamp, ground_alt_amsl_m=self.ground_alt_m,
                              vel_ned_mps=cp.vel_ned_mps)
        for name, pose in (("latest", la), ("fused", fused)):
            geo = geolocate_flat(CAM, MOUNT, pose, px)
            vn, ve = self._ne(pose.lat_deg, pose.lon_deg)
            for k in range(len(dets)):
                if geo.valid[k]:
                    en, ee = vn + geo.ne_m[k, 0], ve + geo.ne_m[k, 1]
                    self.err[name].append(math.hypot(en - truth[k, 0], ee - truth[k, 1]))
        c = self.cap.position_cov_ne_m2()
        tr = self.sim.truth_at(stamp)
        fn, fe = self._ne(cp.lat_deg, cp.lon_deg)
        self.pos_err.append((fn - tr.pos_ned_m[0], fe - tr.pos_ned_m[1]))
        if c is not None:
            self.pos_sig.append(math.sqrt(0.5 * (c[0, 0] + c[1, 1])))
        est = self.tracks.update(cp, [Detection((u, v), self.ground_alt_m) for _, u, v in dets],
                                 c)
        for (i, _, _), e, tru in zip(dets, est, truth, strict=True):
            if e is None:
                continue
            en, ee = self._ne(e.lat_deg, e.lon_deg)
            d = np.array([en - tru[0], ee - tru[1]])
            self.err["refined"].append(float(np.hypot(*d)))
            self.m2.append(mahalanobis2(d, e.cov_ne_m2))
            votes = self.track_truth.setdefault(e.track_id, {})
            votes[i] = votes.get(i, 0) + 1
            self.last_est[e.track_id] = (e.lat_deg, e.lon_deg, e.n_rays)

    # ---------------------------------------------------------------- flight
    def goto(self, n: float, e: float, alt_agl: float, yaw_rad: float | None) -> None:
        lat, lon, _ = self.sim.frame.to_geodetic(n, e, 0.0)
        self.goto_ll(lat, lon, alt_agl, yaw_rad)

    def goto_ll(self, lat: float, lon: float, alt_agl: float, yaw_rad: float | None) -> None:
        self.link.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1, 1, 0,
                              math.nan if yaw_rad is None else yaw_rad, int(round(lat * 1e7)),
                              int(round(lon * 1e7)), self.ground_alt_m + alt_agl)

    def run(self) -> dict[str, float]:
        for name, hz in STREAMS_HZ.items():
            self.link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                   float(getattr(M, f"MAVLINK_MSG_ID_{name}")), 1e6 / hz)
        # on the ground for PREFLIGHT_S: the simulated GPS error starts at 0 at boot and is
        # stationary only after a few correlation times (a real receiver's is at power-on);
        # the fusion converges over the same time, as it does while a real vehicle waits
        self.step(PREFLIGHT_S)
        self.link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.link.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                               self.ground_alt_m + AGL_M)
        t0 = self.sim.t_s
        while self.sim.truth.height_agl_m < AGL_M - 1.0 and self.sim.t_s - t0 < 60:
            self.step(0.1)
        self.next_exp = self.sim.t_s + 0.05
        # search: legs at 4 m/s, heading swinging +-90 deg every 4 s
        heading = float(self.rng.uniform(0, 2 * math.pi))
        t_end = self.sim.t_s + SEARCH_S
        swing = 1.0
        while self.sim.t_s < t_end:
            n, e, _ = self.sim.truth.pos_ned_m
            if math.hypot(n, e) > 80.0:
                heading = math.atan2(-e, -n) + float(self.rng.uniform(-0.5, 0.5))
            tn, te = n + 16.0 * math.cos(heading), e + 16.0 * math.sin(heading)
            self.goto(tn, te, AGL_M, (heading + swing * math.pi / 2) % (2 * math.pi))
            swing = -swing
            for _ in range(40):
                self.step(0.1)
        # the closed loop: the best-seen track near the vehicle
        v_ll = self.tracker.state.position
        assert v_ll is not None
        best, best_key = None, -math.inf
        for tid, (la, lo, n_rays) in self.last_est.items():
            d = math.hypot(*np.subtract(self._ne(la, lo), self._ne(v_ll.lat_deg, v_ll.lon_deg)))
            key = n_rays - d / 10.0
            if d < 25.0 and key > best_key:
                best, best_key = tid, key
        if best is None:
            return self._summary(math.nan, math.nan)
        for alt in (AGL_M, 15.0, 6.0, 2.0):
            # the command: the track's (fused-frame) site in the autopilot's frame now; re-sent
            # when it moves 0.2 m — a refined site or a drifting autopilot frame
            sent: tuple[float, float] | None = None
            t1 = self.sim.t_s
            while self.sim.t_s - t1 < 40.0:
                la, lo, _ = self.last_est[best]
                cla, clo = to_autopilot_frame(la, lo, self.cap.frame_offset_ne_m())
                if sent is None or math.hypot(*np.subtract(self._ne(cla, clo),
                                                           self._ne(*sent))) > 0.2:
                    sent = (cla, clo)
                    self.goto_ll(cla, clo, alt, None)
                self.step(0.1)
                tr = self.sim.truth
                p = self.tracker.state.position
                if p is None:
                    continue
                off = math.hypot(*np.subtract(self._ne(p.lat_deg, p.lon_deg), self._ne(*sent)))
                if abs(tr.height_agl_m - alt) < 0.3 and off < 0.3 and \
                        math.hypot(*tr.vel_ned_mps[:2]) < 0.3:
                    break
        self.link.command_long(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, 0)
        t1 = self.sim.t_s
        while self.sim.truth.height_agl_m > 0.05 and self.sim.t_s - t1 < 30.0:
            self.step(0.1)
        votes = self.track_truth[best]
        true_site = self.sites_ne[max(votes, key=lambda k: votes[k])]
        n, e, _ = self.sim.truth.pos_ned_m
        la, lo, _ = self.last_est[best]
        sn, se = self._ne(la, lo)
        return self._summary(math.hypot(n - true_site[0], e - true_site[1]),
                             math.hypot(sn - true_site[0], se - true_site[1]))

    def _summary(self, td: float, final: float) -> dict[str, float]:
        out = {f"p50_{k}": float(np.median(v)) if v else math.nan for k, v in self.err.items()}
        out["p95_refined"] = float(np.percentile(self.err["refined"], 95))
        out["cov95"] = float(np.mean(np.array(self.m2) <= CHI2_2DOF_95))
        out["touchdown"] = td
        out["final_site_err"] = final
        out["yaw_rate_max_dps"] = math.degrees(max(self.yaw_rates))
        out["fused_pos_rms"] = float(np.sqrt(np.mean(np.square(self.pos_err))))
        out["fused_pos_sig"] = float(np.sqrt(np.mean(np.square(self.pos_sig))))
        return out


def _episode(seed: int) -> tuple[dict[str, float], dict[str, list[float]], list[float], float,
                                   float]:
    """One episode (in a worker process): its summary, errors, Mahalanobis^2, wind, latency."""
    ep = Episode(seed)
    s = ep.run()
    return s, ep.err, ep.m2, ep.wind_mps, ep.latency_s


def main() -> int:
    w0 = time.perf_counter()
    all_err: dict[str, list[float]] = {"latest": [], "fused": [], "refined": []}
    m2: list[float] = []
    tds: list[float] = []
    print(f"seeds {SEEDS[0]}-{SEEDS[-1]} ({len(SEEDS)} episodes, {WORKERS} workers); PX4 sim "
          f"copter at {AGL_M:g} m, search {SEARCH_S:g} s, camera 1280x720 80 deg nadir "
          f"{CAM_HZ:g} Hz, pixel noise {PIXEL_SIGMA_PX} px, GPS GM 1 m / 30 s, attitude GM "
          "0.5 deg / 3 s")
    print(f"{'seed':>5s} {'wind':>5s} {'lat_ms':>6s} {'yaw_dps':>7s} {'n_obs':>6s} "
          f"{'p50_latest':>10s} {'p50_fused':>9s} {'p50_refined':>11s} {'cov95':>6s} "
          f"{'td_err_m':>8s} {'site_at_td':>10s} {'pos_rms':>7s} {'pos_sig':>7s}")
    with ProcessPoolExecutor(WORKERS, mp_context=multiprocessing.get_context("spawn")) as ex:
        for seed, (s, err, em2, wind, lat) in zip(SEEDS, ex.map(_episode, SEEDS),
                                                   strict=True):
            for k in all_err:
                all_err[k] += err[k]
            m2 += em2
            tds.append(s["touchdown"])
            print(f"{seed:5d} {wind:5.1f} {1e3 * lat:6.0f} "
                  f"{s['yaw_rate_max_dps']:7.1f} {len(err['refined']):6d} "
                  f"{s['p50_latest']:10.3f} {s['p50_fused']:9.3f} {s['p50_refined']:11.3f} "
                  f"{s['cov95']:6.3f} {s['touchdown']:8.3f} {s['final_site_err']:10.3f} "
                  f"{s['fused_pos_rms']:7.3f} {s['fused_pos_sig']:7.3f}", flush=True)
    p50 = {k: float(np.median(v)) for k, v in all_err.items()}
    p95r = float(np.percentile(all_err["refined"], 95))
    cov = float(np.mean(np.array(m2) <= CHI2_2DOF_95))
    td = float(np.nanmedian(tds))
    print(f"mean Mahalanobis^2 of the refined estimates (ideal 2): {np.mean(m2):.2f}, median "
          f"{np.median(m2):.2f} (ideal 1.39)")
    print(f"refined p50 {100 * (1 - p50['refined'] / p50['latest']):.0f} % below latest; "
          f"{len(all_err['refined'])} site observations, {len(SEEDS)} episodes, "
          f"{time.perf_counter() - w0:.0f} s wall")
    print(f"site_err_m_p50_latest={p50['latest']:.3f} site_err_m_p50_fused={p50['fused']:.3f} "
          f"site_err_m_p50_refined={p50['refined']:.3f} site_err_m_p95_refined={p95r:.3f} "
          f"coverage95_refined={cov:.3f} touchdown_err_true_m_p50={td:.3f} "
          f"seeds={SEEDS[0]}-{SEEDS[-1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
