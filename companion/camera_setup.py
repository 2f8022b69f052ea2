"""The camera model from the configuration: intrinsics and mount (used by the app, ``forcedland
run`` and the scenario runner)."""

from __future__ import annotations

import math

from companion.config import AppConfig, ConfigError
from flight.camera import CameraIntrinsics, Mount, load_calibration


def camera_from_config(cfg: AppConfig) -> tuple[CameraIntrinsics, Mount]:
    """Intrinsics (OpenCV calibration file, or the FOV model) and mount from the configuration.
    An unreadable calibration file is refused (:class:`companion.config.ConfigError`)."""
    c = cfg.camera
    if c.calibration_file:
        try:
            intr = load_calibration(c.calibration_file)
        except Exception as e:  # noqa: BLE001 - any failure is a bad config value
            raise ConfigError("camera.calibration_file", c.calibration_file,
                              f"a readable OpenCV calibration file ({e})") from e
    else:
        intr = CameraIntrinsics.from_fov(c.width_px, c.height_px, c.hfov_deg)
    mount = Mount(math.radians(c.mount_roll_deg), math.radians(c.mount_pitch_deg),
                  math.radians(c.mount_yaw_deg))
    return intr, mount
