"""Issue 15 beside the real ArduCopter SITL (``../shared/firmware``): site error of the
geolocated vs the true position of the same ground point, latest attitude vs capture-time
fused pose + multi-frame refinement.

The truth is the firmware's own simulator state (SIM_STATE, 20 Hz). Ground points on a 10 m
grid at the home height (SITL's flat ground) are "detected" in a 1280x720, 80 deg nadir camera
at their projection from the SIM_STATE pose (+1 px noise) every 4th SIM_STATE (5 Hz); the
frame is handed over 50 ms (of firmware time) later, stamped with its exposure time. Latest:
the latest ATTITUDE and GLOBAL_POSITION_INT extrapolated to the frame time; refined: the
companion's CapturePose (fusion + slerp) into SiteTracks. The vehicle flies in GUIDED at 3 m/s
while yawing at 0.5 rad/s (29 deg/s) at 25 m. Clock: every message is stamped with the newest
``time_boot_ms`` seen (the firmware's clock; the run is at speedup 4).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from tests.firmware_sitl import requires_firmware, start_firmware

pytestmark = requires_firmware

SPEEDUP = 4.0
GUIDED = 4
LATENCY_S = 0.05


def test_site_error_latest_vs_refined_on_real_arducopter(capsys: Any) -> None:
    from pymavlink import mavutil

    from companion.capture_pose import CapturePose
    from companion.site_tracks import Detection, SiteTracks
    from companion.sites import PoseAtCapture, geolocate_flat
    from flight.camera import CameraIntrinsics, Mount, project_cam_points, r_ned_from_cam
    from flight.geodesy import LocalFrame
    from flight.state import StateTracker

    cam, mount = CameraIntrinsics.from_fov(1280, 720, 80.0), Mount(0.0, 0.0, 0.0)
    rng = np.random.default_rng(15)
    with start_firmware("arducopter", speedup=SPEEDUP) as fw:
        mav = mavutil.mavlink_connection(fw.gcs_url.replace("tcpout://", "tcp:"),
                                         source_system=255, source_component=190)
        m = mavutil.mavlink
        tracker, cap = StateTracker(target_sysid=1), CapturePose()
        tracks: SiteTracks | None = None
        clock = {"t": 0.0, "hb": 0.0}
        frame: list[LocalFrame] = []
        grid: list[np.ndarray] = []
        pending: list[tuple[float, list[tuple[int, float, float]]]] = []
        err: dict[str, list[float]] = {"latest": [], "refined": []}
        n_truth = [0]

        def interval(name: str, hz: float) -> None:
            mav.mav.command_long_send(1, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                      getattr(m, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz,
                                      0, 0, 0, 0, 0)

        def process(t_exp: float, dets: list[tuple[int, float, float]]) -> None:
            nonlocal tracks
            st = tracker.state
            p, a = st.position, st.attitude
            cp = cap.at(t_exp)
            if p is None or a is None or cp is None or not dets:
                return
            f = frame[0]
            g = f.alt0_m
            dt = max(-0.5, min(0.5, t_exp - p.t_s))
            la, lo, al = f.to_geodetic(np.add(f.to_ned(p.lat_deg, p.lon_deg, p.alt_amsl_m),
                                              np.multiply(p.vel_ned_mps, dt)))
            latest = PoseAtCapture(la, lo, al, a.roll_rad, a.pitch_rad, a.yaw_rad, t_s=t_exp,
                                   ground_alt_amsl_m=g)
            px = np.array([(u, v) for _, u, v in dets])
            truth = grid[0][[i for i, _, _ in dets]]
            geo = geolocate_flat(cam, mount, latest, px)
            vn, ve, _ = f.to_ned(la, lo, g)
            for k in np.flatnonzero(geo.valid):
                err["latest"].append(float(np.hypot(vn + geo.ne_m[k, 0] - truth[k, 0],
                                                    ve + geo.ne_m[k, 1] - truth[k, 1])))
            tracks = tracks or SiteTracks(cam, mount)
            est = tracks.update(cp, [Detection((u, v), g) for _, u, v in dets],
                                cap.position_cov_ne_m2())
            for e, tru in zip(est, truth, strict=True):
                if e is not None:
                    n, ee, _ = f.to_ned(e.lat_deg, e.lon_deg, g)
                    err["refined"].append(float(np.hypot(n - tru[0], ee - tru[1])))

        def on_sim_state(msg: Any) -> None:
            n_truth[0] += 1
            if not frame:
                frame.append(LocalFrame(msg.lat_int / 1e7 if msg.lat_int else msg.lat,
                                        msg.lon_int / 1e7 if msg.lon_int else msg.lon,
                                        tracker.state.home.alt_amsl_m if tracker.state.home
                                        else msg.alt))
                g = np.arange(-120.0, 120.1, 10.0)
                gn, ge = np.meshgrid(g, g, indexing="ij")
                grid.append(np.stack((gn.ravel(), ge.ravel()), 1))
            if n_truth[0] % 4 or tracker.state.position is None:
                return
            f = frame[0]
            lat = msg.lat_int / 1e7 if msg.lat_int else msg.lat
            lon = msg.lon_int / 1e7 if msg.lon_int else msg.lon
            pn, pe, pd = f.to_ned(lat, lon, msg.alt)
            if -pd < 10.0:
                return
            r_nc = r_ned_from_cam(msg.roll, msg.pitch, msg.yaw, mount)
            pts = grid[0]
            rel = np.column_stack((pts[:, 0] - pn, pts[:, 1] - pe, np.full(len(pts), -pd)))
            uv = project_cam_points(cam, rel @ r_nc) + rng.normal(0.0, 1.0, (len(pts), 2))
            ok = np.all(np.isfinite(uv), 1) & (uv[:, 0] > 40) & (uv[:, 0] < 1240) & \
                (uv[:, 1] > 40) & (uv[:, 1] < 680)
            pending.append((clock["t"], [(int(i), float(uv[i, 0]), float(uv[i, 1]))
                                         for i in np.flatnonzero(ok)]))

        def pump(wall_s: float, until: Any = None) -> bool:
            end = time.monotonic() + wall_s
            while time.monotonic() < end:
                if time.monotonic() - clock["hb"] > 1.0 / SPEEDUP:
                    clock["hb"] = time.monotonic()
                    mav.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                msg = mav.recv_match(blocking=True, timeout=0.02)
                if msg is not None and msg.get_srcSystem() == 1:
                    tb = getattr(msg, "time_boot_ms", None)
                    if tb:
                        clock["t"] = max(clock["t"], tb / 1000.0)
                    if tracker.update(msg, clock["t"]):
                        cap.observe(tracker.state)
                    if msg.get_type() == "SIM_STATE" and tracker.state.armed:
                        on_sim_state(msg)
                while pending and pending[0][0] + LATENCY_S <= clock["t"]:
                    t_exp, dets = pending.pop(0)
                    process(t_exp, dets)
                if until is not None and until():
                    return True
            return until is None

        for name, hz in (("ATTITUDE", 25.0), ("GLOBAL_POSITION_INT", 10.0), ("SIM_STATE", 20.0),
                         ("GPS_RAW_INT", 5.0), ("HOME_POSITION", 1.0)):
            interval(name, hz)
        armed = False
        for _ in range(120):  # a cold ArduCopter arms ≈ 44 s after boot: retry like a GCS
            mav.mav.set_mode_send(1, 1, GUIDED)
            mav.mav.command_long_send(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                      0, 0)
            if pump(1.0, lambda: tracker.state.armed):
                armed = True
                break
        assert armed, f"never armed; {fw.log_tail(5)}"
        mav.mav.command_long_send(1, 1, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 25.0)
        assert pump(60, lambda: (tracker.state.position is not None
                                 and tracker.state.position.alt_rel_m > 24.0))
        t0 = clock["t"]
        while clock["t"] - t0 < 30.0:  # 3 m/s on a slow circle, yawing at 0.5 rad/s
            a = 0.1 * (clock["t"] - t0)
            mav.mav.set_position_target_local_ned_send(
                0, 1, 1, m.MAV_FRAME_LOCAL_NED, 0b0000_0111_1100_0111 & ~(1 << 11),
                0, 0, 0, 3.0 * math.cos(a), 3.0 * math.sin(a), 0, 0, 0, 0, 0, 0.5)
            pump(0.2 / SPEEDUP)
        assert n_truth[0] > 100, "no SIM_STATE from the firmware"
    lat_, ref = np.array(err["latest"]), np.array(err["refined"])
    with capsys.disabled():
        print(f"\nreal ArduCopter, {len(ref)} site observations: site_err_m latest "
              f"p50={np.median(lat_):.3f} p95={np.percentile(lat_, 95):.3f}; refined "
              f"p50={np.median(ref):.3f} p95={np.percentile(ref, 95):.3f}")
    assert len(ref) > 500
    assert np.median(ref) < np.median(lat_)
    assert np.percentile(ref, 95) < 2.0
