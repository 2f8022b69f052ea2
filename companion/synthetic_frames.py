"""Labelled frames of the procedural worlds through the synthetic camera: the synthetic part of
the classifier's and the cell model's training sets (``forcedland train-classifier
--synthetic``, :mod:`companion.cell_training`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flight.camera import CameraIntrinsics, Mount
from sitl.camera import SyntheticCamera
from sitl.world import generate_world

SYNTH_SEED0 = 1000
"""First world seed of the synthetic training set (tests use seeds below it)."""


def render_synthetic_frames(
    seed: int, n_frames: int, agl_m: tuple[float, float] = (8.0, 30.0),
    size_wh: tuple[int, int] = (1280, 720), hfov_deg: float = 80.0,
) -> list[tuple[Any, Any, float, str]]:
    """Frames of the procedural world ``seed`` (sitl.world.generate_world, flat) through the
    synthetic camera: nadir (tilt <= 3 deg), random yaw, AGL uniform in ``agl_m``, centre
    within 110 m of the world centre. Returns [(image_bgr, labels_gt, gsd_m, frame_id)]."""
    world = generate_world(seed=seed, with_elevation=False)
    intr = CameraIntrinsics.from_fov(size_wh[0], size_wh[1], hfov_deg)
    cam = SyntheticCamera(world, intr, Mount(), seed=seed)
    rng = np.random.default_rng(seed + 7919)
    out = []
    for i in range(n_frames):
        n_m, e_m = rng.uniform(-110.0, 110.0, 2)
        agl = float(rng.uniform(*agl_m))
        roll, pitch = np.radians(rng.uniform(-3.0, 3.0, 2))
        yaw = float(rng.uniform(-math.pi, math.pi))
        lat, lon = (float(v) for v in world.ned_to_latlon(n_m, e_m))
        fr = cam.render(0.0, lat, lon, world.ground_alt_amsl_m + agl, float(roll), float(pitch),
                        yaw)
        out.append((fr.image_bgr, fr.labels_gt, agl / intr.fx_px, f"synth_s{seed}_f{i}"))
    return out
