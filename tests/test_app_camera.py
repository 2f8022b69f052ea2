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
