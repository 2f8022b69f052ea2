"""Frame sources for the companion: V4L2 device, GStreamer/RTSP/file URL (OpenCV), an image
folder, or ``world:PATH`` — a synthetic camera rendered from a world at the live pose.

Every source has ``async capture(after_t_s, timeout_s) -> Frame | None``: the first frame
captured at or after ``after_t_s`` (companion clock), or ``None`` when none came within
``timeout_s`` (the camera is dead). A frame carries its capture time (corrected by the
configured latency), so the pose used to geolocate it is the pose at capture time.

Spec strings (:func:`open_source`): ``/dev/video0`` or ``0`` (V4L2 index), ``rtsp://…``,
``http://…``, ``file.mp4``, a GStreamer pipeline ending in ``appsink`` (contains ``!``), a
directory of images, ``world:DIR_OR_YAML`` (see :func:`sitl.world.load_world`), ``none``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pymap3d

from flight.camera import CameraIntrinsics, Mount
from flight.telemetry import VehicleState

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame: capture time ``t_s`` (companion clock), BGR image (H, W, 3) uint8."""

    t_s: float
    image_bgr: np.ndarray
    seq: int
    # for synthetic frames: the pose the frame was rendered at (lat, lon, alt, r, p, y)
    render_pose: tuple[float, float, float, float, float, float] | None = None


class FrameSource(Protocol):
    intrinsics: CameraIntrinsics | None
    name: str

    async def capture(self, after_t_s: float, timeout_s: float) -> Frame | None: ...

    def close(self) -> None: ...


# (lat_deg, lon_deg, alt_amsl_m, roll_rad, pitch_rad, yaw_rad) at a companion time, or None
PoseFn = Callable[[float], tuple[float, float, float, float, float, float] | None]


Pose6 = tuple[float, float, float, float, float, float]  # lat, lon, alt AMSL, roll, pitch, yaw


def render_pose(st: VehicleState, t_s: float, max_truth_age_s: float = 1.0
                ) -> tuple[Pose6 | None, str]:
    """Where a synthetic camera beside a SITL looks from at ``t_s``: the simulator's truth
    (``VehicleState.sim_truth``: ArduPilot SIM_STATE, PX4 SIH HIL_STATE_QUATERNION) moved on
    by its velocity to ``t_s`` when it is at most ``max_truth_age_s`` old, so that the app's
    pose estimate, time alignment and geolocation errors show up; else the autopilot's own
    estimate (then geolocation looks perfect by construction). Returns (pose, "truth" /
    "estimate"), or (None, "") without a position."""
    tr = st.sim_truth
    if tr is not None and -0.05 <= t_s - tr.t_s <= max_truth_age_s:
        dt = t_s - tr.t_s
        vn, ve, vd = tr.vel_ned_mps
        lat, lon, alt = pymap3d.ned2geodetic(vn * dt, ve * dt, vd * dt, tr.lat_deg, tr.lon_deg,
                                             tr.alt_amsl_m)
        return (float(lat), float(lon), float(alt), tr.roll_rad, tr.pitch_rad,
                tr.yaw_rad), "truth"
    p, a = st.position, st.attitude
    if p is None or a is None:
        return None, ""
    return (p.lat_deg, p.lon_deg, p.alt_amsl_m, a.roll_rad, a.pitch_rad, a.yaw_rad), "estimate"


class WorldSource:
    """Synthetic camera: renders ``world`` at ``pose_fn(now)`` on request (pull model, so on
    virtual time only the frames the app asks for are rendered). ``dead_after_t_s``: from
    then on no frame is produced (camera-dead scenarios)."""

    def __init__(self, world: Any, intrinsics: CameraIntrinsics, mount: Mount, pose_fn: PoseFn,
                 latency_s: float = 0.0, seed: int = 0,
                 time_fn: Callable[[], float] | None = None,
                 render_t_fn: Callable[[float], float] | None = None) -> None:
        from sitl.camera import SyntheticCamera

        self.world = world
        self.intrinsics: CameraIntrinsics | None = intrinsics
        self.mount = mount
        self.cam = SyntheticCamera(world, intrinsics, mount, latency_s=0.0, seed=seed,
                                   render_labels=False)
        self.pose_fn = pose_fn
        self.latency_s = latency_s
        self.name = "world"
        self.dead_after_t_s = math.inf
        # error of the capture timestamps (s per frame: true minus assumed latency), or None
        self.stamp_error_fn: Callable[[], float] | None = None
        self._seq = 0
        self._time = time_fn
        self._render_t = render_t_fn or (lambda t: t)

    def _now(self) -> float:
        return self._time() if self._time else asyncio.get_running_loop().time()

    async def capture(self, after_t_s: float, timeout_s: float) -> Frame | None:
        now = self._now()
        if now < after_t_s:
            await asyncio.sleep(after_t_s - now)
            now = self._now()
        if now >= self.dead_after_t_s:
            await asyncio.sleep(timeout_s)
            return None
        pose = self.pose_fn(now)
        if pose is None:
            await asyncio.sleep(min(timeout_s, 0.1))
            return None
        cf = self.cam.render(self._render_t(now), *pose)
        self._seq += 1
        # the frame becomes available after the latency; its capture time is ``now``
        if self.latency_s > 0:
            await asyncio.sleep(self.latency_s)
        t_stamp = now + (self.stamp_error_fn() if self.stamp_error_fn is not None else 0.0)
        return Frame(t_stamp, cf.image_bgr, self._seq, pose)

    def close(self) -> None:
        pass


class OpenCvSource:
    """cv2.VideoCapture on a device index, URL, file or GStreamer pipeline, read by a thread
    that keeps the newest frame (a slow consumer never queues stale frames)."""

    def __init__(self, spec: str | int, latency_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        import cv2

        self.name = str(spec)
        self.latency_s = latency_s
        self.intrinsics: CameraIntrinsics | None = None
        self._clock = clock
        api = cv2.CAP_GSTREAMER if isinstance(spec, str) and "!" in spec else cv2.CAP_ANY
        self._cap = cv2.VideoCapture(spec, api)
        if not self._cap.isOpened():
            raise OSError(f"camera {spec!r}: cv2.VideoCapture could not open it")
        self._lock = threading.Lock()
        self._latest: Frame | None = None
        self._stop = threading.Event()
        self._seq = 0
        self._thread = threading.Thread(target=self._reader, name="camera-reader", daemon=True)
        self._thread.start()

    def _reader(self) -> None:
        fails = 0
        while not self._stop.is_set():
            ok, img = self._cap.read()
            t = self._clock() - self.latency_s
            if not ok or img is None:
                fails += 1
                time.sleep(min(0.5, 0.01 * fails))
                continue
            fails = 0
            self._seq += 1
            with self._lock:
                self._latest = Frame(t, img, self._seq)

    async def capture(self, after_t_s: float, timeout_s: float) -> Frame | None:
        deadline = self._clock() + timeout_s
        while True:
            with self._lock:
                f = self._latest
            if f is not None and f.t_s >= after_t_s:
                return f
            if self._clock() >= deadline:
                return None
            await asyncio.sleep(0.01)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._cap.release()


class FolderSource:
    """Images of a directory in name order, one per capture, looping; stamped ``now``."""

    def __init__(self, directory: str | Path, time_fn: Callable[[], float] | None = None) -> None:
        self.dir = Path(directory)
        self.files = sorted(p for p in self.dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise OSError(f"camera folder {self.dir}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self.name = str(self.dir)
        self.intrinsics: CameraIntrinsics | None = None
        self._i = 0
        self._time = time_fn

    async def capture(self, after_t_s: float, timeout_s: float) -> Frame | None:
        import cv2

        now = self._time() if self._time else asyncio.get_running_loop().time()
        if now < after_t_s:
            await asyncio.sleep(after_t_s - now)
            now = max(now, after_t_s)
        for _ in range(len(self.files)):
            p = self.files[self._i % len(self.files)]
            self._i += 1
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is not None:
                return Frame(now, img, self._i)
            log.warning("camera folder: cannot read %s", p)
        return None

    def close(self) -> None:
        pass


def open_source(spec: str, intrinsics: CameraIntrinsics, mount: Mount, pose_fn: PoseFn,
                latency_s: float = 0.0) -> FrameSource | None:
    """Build a source from a spec string (see module docstring); ``''``/``none`` → None."""
    spec = spec.strip()
    if spec in ("", "none"):
        return None
    if spec.startswith("world:"):
        from sitl.world import load_world

        world = load_world(spec[len("world:"):])
        return WorldSource(world, intrinsics, mount, pose_fn, latency_s)
    if spec.isdigit():
        src: FrameSource = OpenCvSource(int(spec), latency_s)
    elif Path(spec).is_dir():
        src = FolderSource(spec)
    else:
        src = OpenCvSource(spec, latency_s)
    src.intrinsics = intrinsics
    return src
