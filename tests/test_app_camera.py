"""companion.camera_source: spec parsing, the image-folder source, the world source, dead camera."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from companion.app import camera_from_config
from companion.camera_source import FolderSource, WorldSource, open_source
from companion.config import AppConfig, CameraConfig, ConfigError
from flight.camera import CameraIntrinsics, Mount


def test_open_source_none_and_folder(tmp_path) -> None:
    import cv2

    intr = CameraIntrinsics.from_fov(64, 48, 80.0)
    assert open_source("none", intr, Mount(), lambda t: None) is None
    assert open_source("", intr, Mount(), lambda t: None) is None
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")
    src = open_source(str(tmp_path), intr, Mount(), lambda t: None)
    assert isinstance(src, FolderSource) and src.intrinsics is intr

    async def grab():
        return [await src.capture(0.0, 1.0) for _ in range(4)]

    frames = asyncio.run(grab())
    assert [int(f.image_bgr[0, 0, 0]) for f in frames] == [0, 40, 80, 0]  # loops in name order


def test_empty_folder_refused(tmp_path) -> None:
    with pytest.raises(OSError, match="no images"):
        FolderSource(tmp_path)


def test_world_source_renders_at_pose_and_dies() -> None:
    from sitl.vtime import run
    from sitl.world import generate_world

    w = generate_world(seed=1, size_m=(60.0, 60.0), origin_lat_deg=-35.36,
                       origin_lon_deg=149.16, ground_alt_amsl_m=584.0, with_elevation=False)
    intr = CameraIntrinsics.from_fov(96, 64, 80.0)
    pose = (-35.36, 149.16, 604.0, 0.0, 0.0, 0.0)
    src = WorldSource(w, intr, Mount(), lambda t: pose, latency_s=0.03)

    async def main():
        f = await src.capture(1.0, 1.0)
        src.dead_after_t_s = 2.0
        await asyncio.sleep(1.0)
        g = await src.capture(0.0, 0.5)
        return f, g, asyncio.get_running_loop().time()

    f, g, t_end = run(main())
    assert f is not None and f.image_bgr.shape == (64, 96, 3) and f.t_s == pytest.approx(1.0)
    assert f.render_pose == pose
    assert g is None and t_end == pytest.approx(1.03 + 1.0 + 0.5)


def test_camera_from_config_fov_and_bad_calibration(tmp_path) -> None:
    intr, mount = camera_from_config(AppConfig(camera=CameraConfig(width_px=640, height_px=480,
                                                                   hfov_deg=90.0,
                                                                   mount_pitch_deg=10.0)))
    assert intr.fx_px == pytest.approx(320.0) and mount.pitch_rad == pytest.approx(math.radians(10))
    bad = tmp_path / "cam.yaml"
    bad.write_text("nonsense: [")
    with pytest.raises(ConfigError, match="camera.calibration_file"):
        camera_from_config(AppConfig(camera=CameraConfig(calibration_file=str(bad))))


def test_synthetic_camera_renders_at_the_simulator_truth_moved_to_the_capture_time() -> None:
    """ArduPilot SIM_STATE / PX4 HIL_STATE_QUATERNION decoded into ``sim_truth``; the render
    pose is the truth moved on by its velocity (0.2 s at 5 m/s north = 1.0 m), the autopilot's
    estimate only when the truth is missing or stale."""
    import pymap3d
    from pymavlink.dialects.v20 import ardupilotmega as m

    from companion.camera_source import render_pose
    from flight.state import StateTracker

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    tr = StateTracker()

    def feed(msg, t):
        (dec,) = m.MAVLink(None).parse_buffer(msg.pack(mav))
        tr.update(dec, t)

    feed(mav.heartbeat_encode(2, 3, 0x80, 4, 4, 3), 0.0)
    feed(mav.global_position_int_encode(0, int(-35.3632 * 1e7), int(149.1652 * 1e7), 624000,
                                        40000, 0, 0, 0, 0), 0.0)
    feed(mav.attitude_encode(0, 0.01, 0.02, 0.3, 0, 0, 0), 0.0)
    pose, src = render_pose(tr.state, 0.1)
    assert src == "estimate" and pose[:3] == pytest.approx((-35.3632, 149.1652, 624.0))
    feed(mav.sim_state_encode(1, 0, 0, 0, 0.05, -0.02, 0.31, 0, 0, 0, 0, 0, 0,
                              -35.36321, 149.16521, 625.5, 0, 0, 5.0, 0.0, 0.0,
                              -353632100, 1491652100), 1.0)  # degE7: float32 degrees are ~0.3 m
    st = tr.state
    assert st.sim_truth is not None and st.sim_truth.source == "SIM_STATE"
    pose, src = render_pose(st, 1.2)
    assert src == "truth"
    n, e, d = pymap3d.geodetic2ned(pose[0], pose[1], pose[2], -35.36321, 149.16521, 625.5)
    assert (n, e, d) == pytest.approx((1.0, 0.0, 0.0), abs=1e-3)
    assert pose[3:] == pytest.approx((0.05, -0.02, 0.31))
    assert render_pose(st, 2.5)[1] == "estimate"  # 1.5 s old: stale
    # PX4 SIH: HIL_STATE_QUATERNION (degE7, mm, cm/s)
    feed(mav.hil_state_quaternion_encode(0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0,
                                         int(47.3977 * 1e7), int(8.5456 * 1e7), 489000,
                                         0, 250, -100, 0, 0, 0, 0, 0), 3.0)
    t = tr.state.sim_truth
    assert t is not None and t.source == "HIL_STATE_QUATERNION"
    assert (t.lat_deg, t.lon_deg, t.alt_amsl_m, *t.vel_ned_mps) == pytest.approx(
        (47.3977, 8.5456, 489.0, 0.0, 2.5, -1.0))


def test_capture_pose_interpolates_to_the_frame_time() -> None:
    """Two position samples 0.1 s apart (5 m/s north) and two attitudes (yaw 0 → 0.2 rad): at
    the midpoint the pose is half-way in position and yaw; outside the bracket (beyond the
    allowed 0.1 s) there is no answer and the app falls back."""
    from companion.capture_pose import CapturePose
    from flight.telemetry import Attitude, Position, VehicleState

    cp = CapturePose()
    lat0, lon0 = -35.3632, 149.1652
    dlat = 0.5 / 111_000  # 0.5 m north
    for t, lat, yaw in ((0.0, lat0, 0.0), (0.1, lat0 + dlat, 0.2)):
        cp.observe(VehicleState(
            t_s=t, position=Position(t, lat, lon0, 624.0, 40.0, (5.0, 0.0, 0.0)),
            attitude=Attitude(t, 0.0, 0.0, yaw)))
    mid = cp.at(0.05)
    assert mid is not None
    assert mid.yaw_rad == pytest.approx(0.1, abs=1e-6)
    assert (mid.lat_deg - lat0) * 111_000 == pytest.approx(0.25, abs=0.01)
    assert cp.at(0.5) is None and cp.misses == 1
