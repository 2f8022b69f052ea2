"""Synthetic camera: renders what a (nadir or tilted) camera on the vehicle sees of a
:class:`sitl.world.World` at a ground-truth pose.

All projection math is :mod:`flight.camera` (``rays_cam_from_pixels`` with distortion,
``r_ned_from_cam`` with the :class:`Mount`), so geolocation code using the same module agrees
with the renderer. Method: each pixel's undistorted normalised ray ``(x, y, 1)`` (cached per
camera) is rotated to NED and intersected with the ground; on flat ground that is a
homography ``world_px ~ G @ (x, y, 1)`` evaluated with ``cv2.perspectiveTransform`` and the
world is sampled with ``cv2.remap`` (bilinear image from an image pyramid level chosen by the
ground sample distance, nearest-neighbour labels). With elevation the ray is marched down
through the height field in steps of ``march_step_m`` and refined by bisection (height-field
ray casting, e.g. Musgrave 1988). Pixels whose ray misses the world get ``fill_bgr`` (label
255); rays at or above the horizon get ``sky_bgr`` (label 255).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from flight.camera import (
    CameraIntrinsics,
    Mount,
    r_ned_from_cam,
    rays_cam_from_pixels,
    rot_body_to_ned,
)
from flight.geodesy import LocalFrame
from flight.pose import GeoPose
from flight.validation import check_range
from sitl.world import UNLABELED, World

log = logging.getLogger(__name__)

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

_INVALID = -1.0e6  # map value for "no world here" (remap saturates it to the border)
_MIN_DOWN = 1e-6  # ray down-component below which the ray never meets the ground
_MIN_AGL_M = 0.05  # the camera is kept at least this high above the surface


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Sensor effects applied after rendering.

    noise_std_dn: Gaussian pixel noise std, digital numbers [0, 50]; gain: exposure gain
    [0, 4] (0 gives a black frame); blur_sigma_px: Gaussian defocus [0, 10] px;
    fill_bgr: colour where the ray misses the world; sky_bgr: colour above the horizon.
    """

    noise_std_dn: float = 0.0
    gain: float = 1.0
    blur_sigma_px: float = 0.0
    fill_bgr: tuple[int, int, int] = (96, 96, 96)
    sky_bgr: tuple[int, int, int] = (235, 206, 160)

    def __post_init__(self) -> None:
        for name, lo, hi in (("noise_std_dn", 0, 50), ("gain", 0, 4), ("blur_sigma_px", 0, 10)):
            check_range(f"SensorParams.{name}", getattr(self, name), lo, hi)
        for name in ("fill_bgr", "sky_bgr"):
            c = getattr(self, name)
            if len(c) != 3:
                raise ValueError(f"SensorParams.{name} must be 3 values in [0, 255], got {c}")
            for k, v in enumerate(c):
                check_range(f"SensorParams.{name}[{k}]", int(v), 0, 255)


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraFrame(GeoPose):
    """One rendered frame. ``t_s`` capture time (s, sim clock); ``available_t_s`` = t_s +
    latency; pose of the *vehicle* (lat/lon deg, alt AMSL m, roll/pitch/yaw rad) the frame
    was rendered from; image_bgr (H, W, 3) uint8; labels_gt (H, W) uint8 coarse class ids
    through the same pixel mapping (255 off-world/sky) or None; depth_m (H, W) float32
    z along the optical axis (m, inf where no ground) or None."""

    t_s: float
    image_bgr: U8
    intrinsics: CameraIntrinsics
    mount: Mount
    available_t_s: float
    seq: int = 0
    labels_gt: U8 | None = None
    depth_m: F32 | None = None


@dataclass(frozen=True, slots=True)
class StereoFrame:
    """A rectified stereo pair: the right camera is ``baseline_m`` along the left camera's +x."""

    left: CameraFrame
    right: CameraFrame
    baseline_m: float


@dataclass
class _Canvas:
    """A working copy of a world raster with dynamic objects drawn in (dirty-rect restore)."""

    base: npt.NDArray[np.uint8]
    work: npt.NDArray[np.uint8] | None = None
    dirty: list[tuple[int, int, int, int]] = field(default_factory=list)

    def prepare(self) -> npt.NDArray[np.uint8]:
        if self.work is None:
            self.work = self.base.copy()
        for x0, y0, x1, y1 in self.dirty:
            self.work[y0:y1, x0:x1] = self.base[y0:y1, x0:x1]
        self.dirty = []
        return self.work


class SyntheticCamera:
    """Pinhole camera (with distortion) on a mount, rendering a :class:`World`.

    world: the scene; intrinsics/mount: as in :mod:`flight.camera`; latency_s [0, 10]: delay
    from capture to availability (stamped in the frame); sensor: noise/gain/blur; seed: noise
    RNG; render_labels: also render ``labels_gt``; use_elevation: ray-march
    ``world.elevation_m`` (slower; default False = flat ground at the world datum, exactly
    the geometry of flat-ground geolocation); antialias: sample the image from the pyramid
    level matching the ground sample distance; march_step_m (0, 10]: height step of the
    elevation ray march.
    """

    def __init__(
        self,
        world: World,
        intrinsics: CameraIntrinsics,
        mount: Mount | None = None,
        latency_s: float = 0.0,
        sensor: SensorParams | None = None,
        seed: int = 0,
        render_labels: bool = True,
        use_elevation: bool = False,
        antialias: bool = True,
        march_step_m: float = 0.5,
    ) -> None:
        check_range("SyntheticCamera.latency_s", latency_s, 0, 10)
        check_range("SyntheticCamera.march_step_m", march_step_m, 0, 10, lo_open=True)
        if max(world.width_px, world.height_px) > 32000:
            raise ValueError(f"world too large for cv2.remap: {world.width_px}x{world.height_px} px")
        self.world = world
        self.intrinsics = intrinsics
        self.mount = mount if mount is not None else Mount()
        self.latency_s = float(latency_s)
        self.sensor = sensor if sensor is not None else SensorParams()
        self.render_labels = render_labels
        self.use_elevation = use_elevation
        self.antialias = antialias
        self.march_step_m = float(march_step_m)
        self._rng = np.random.default_rng(seed)
        self._seq = 0
        w, h = intrinsics.width_px, intrinsics.height_px
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        rays = rays_cam_from_pixels(intrinsics, np.stack((uu.ravel(), vv.ravel()), axis=1))
        xy = rays[:, :2] / rays[:, 2:3]
        self._xy: F32 = np.ascontiguousarray(xy.reshape(h, w, 2).astype(np.float32))
        edge = np.concatenate((self._xy[0], self._xy[-1], self._xy[:, 0], self._xy[:, -1]))
        self._edge_xy1: F64 = np.concatenate((edge, np.ones((edge.shape[0], 1))), axis=1).astype(np.float64)
        self._img_canvas: dict[int, _Canvas] = {}
        self._lab_canvas: _Canvas | None = None
        self._noise_bank: list[npt.NDArray[np.int16]] = []

    # -- public API -----------------------------------------------------------------------
    def render(
        self,
        t_s: float,
        lat_deg: float,
        lon_deg: float,
        alt_amsl_m: float,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        with_depth: bool = False,
    ) -> CameraFrame:
        """Render the frame captured at ``t_s`` from a vehicle pose (lat/lon deg, altitude
        AMSL m, ZYX attitude rad)."""
        pose = (lat_deg, lon_deg, alt_amsl_m, roll_rad, pitch_rad, yaw_rad)
        self._check_pose(t_s, pose)
        c_ned, r = self._camera_pose(pose)
        return self._render_from(t_s, pose, c_ned, r, with_depth)

    def render_depth(
        self, t_s: float, lat_deg: float, lon_deg: float, alt_amsl_m: float,
        roll_rad: float, pitch_rad: float, yaw_rad: float,
    ) -> F32:
        """Depth map (H, W) float32: z along the optical axis to the surface (elevation
        included when the world has one), m; inf where the ray meets no ground."""
        pose = (lat_deg, lon_deg, alt_amsl_m, roll_rad, pitch_rad, yaw_rad)
        self._check_pose(t_s, pose)
        c_ned, r = self._camera_pose(pose)
        _, _, depth = self._ground_maps(c_ned, r, self.world.elevation_m is not None, True)
        assert depth is not None
        return depth

    def render_stereo(
        self, t_s: float, lat_deg: float, lon_deg: float, alt_amsl_m: float,
        roll_rad: float, pitch_rad: float, yaw_rad: float, baseline_m: float = 0.12,
        with_depth: bool = False,
    ) -> StereoFrame:
        """Left frame at the camera, right frame ``baseline_m`` (0, 10] along the camera +x
        (a rectified pair: same intrinsics and orientation)."""
        check_range("render_stereo: baseline_m", baseline_m, 0, 10, lo_open=True)
        pose = (lat_deg, lon_deg, alt_amsl_m, roll_rad, pitch_rad, yaw_rad)
        self._check_pose(t_s, pose)
        c_ned, r = self._camera_pose(pose)
        left = self._render_from(t_s, pose, c_ned, r, with_depth)
        right = self._render_from(t_s, pose, c_ned + r[:, 0] * baseline_m, r, with_depth)
        return StereoFrame(left, right, float(baseline_m))

    def footprint_safe_fraction(
        self, lat_deg: float, lon_deg: float, length_m: float, width_m: float,
        heading_deg: float = 0.0, t_s: float | None = None,
    ) -> float:
        """Ground truth: share of safe-class pixels (grass, bare soil) in a ground rectangle."""
        return self.world.labels_in_footprint(
            lat_deg, lon_deg, length_m, width_m, heading_deg, t_s
        ).safe_fraction

    def camera_ned(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float,
        roll_rad: float, pitch_rad: float, yaw_rad: float,
    ) -> tuple[F64, F64]:
        """Camera centre in the world's local NED (m) and the camera->NED rotation."""
        return self._camera_pose((lat_deg, lon_deg, alt_amsl_m, roll_rad, pitch_rad, yaw_rad))

    # -- internals ------------------------------------------------------------------------
    @staticmethod
    def _check_pose(t_s: float, pose: tuple[float, ...]) -> None:
        names = ("lat_deg", "lon_deg", "alt_amsl_m", "roll_rad", "pitch_rad", "yaw_rad")
        if not math.isfinite(t_s):
            raise ValueError(f"render: t_s must be finite, got {t_s}")
        for n, v in zip(names, pose, strict=True):
            if not math.isfinite(v):
                raise ValueError(f"render: {n} must be finite, got {v}")
        check_range("render: lat_deg", pose[0], -90, 90)
        check_range("render: lon_deg", pose[1], -180, 180)

    def _camera_pose(self, pose: tuple[float, ...]) -> tuple[F64, F64]:
        lat, lon, alt, roll, pitch, yaw = pose
        w = self.world
        c = LocalFrame(w.origin_lat_deg, w.origin_lon_deg, w.ground_alt_amsl_m).to_ned(lat, lon, alt)
        lever = np.asarray(self.mount.lever_arm_m, dtype=np.float64)
        if lever.any():
            c = c + rot_body_to_ned(roll, pitch, yaw) @ lever
        return c, r_ned_from_cam(roll, pitch, yaw, self.mount)

    def _ground_maps(
        self, c_ned: F64, r: F64, use_elevation: bool, want_depth: bool
    ) -> tuple[F32, float, F32 | None]:
        """World pixel maps (H, W, 2) float32 at level 0 for the ray/ground intersections,
        the nadir-equivalent GSD (m/px) and optionally the depth (H, W)."""
        w = self.world
        a = w.px_from_ned_matrix()  # [col,row] = a @ [n, e, 1]
        elev = w.elevation_m if use_elevation else None
        h_max = float(elev.max()) if elev is not None else 0.0
        h_min = float(elev.min()) if elev is not None else 0.0
        agl = max(-float(c_ned[2]), h_min + _MIN_AGL_M)  # camera height above the datum
        # direction homography: U(px) = (a2 @ d_ne / d_down) with d = r @ (x, y, 1)
        a2 = a[:, :2]
        gdir = np.vstack((a2 @ r[:2, :], r[2:3, :]))  # 3x3
        c0 = a @ np.array([c_ned[0], c_ned[1], 1.0])  # world px below the camera centre
        down_edge = self._edge_xy1 @ r[2]
        horizon = bool(down_edge.min() <= _MIN_DOWN)
        den: F32 | None = None
        if horizon or want_depth or elev is not None:
            d3 = np.asarray(cv2.transform(self._xy, r[2:3, :].astype(np.float64)), np.float32)
            den = d3[:, :, 0] if d3.ndim == 3 else d3
        fx = self.intrinsics.fx_px
        gsd = agl / fx  # m per camera px at nadir
        if elev is None:
            g = np.diag([agl, agl, 1.0]) @ gdir
            g[:2] += np.outer(c0, g[2])  # translate: px = c0 + agl * U
            maps: F32 = np.asarray(cv2.perspectiveTransform(self._xy, g), np.float32)
            depth = None
            if want_depth:
                assert den is not None
                depth = np.where(den > _MIN_DOWN, agl / np.maximum(den, _MIN_DOWN), np.inf).astype(np.float32)
            if horizon:
                assert den is not None
                maps[den <= _MIN_DOWN] = _INVALID
            return maps, gsd, depth
        # elevation: px(h) = c0 + (agl - h) * U; march h from the top down, then bisect
        assert den is not None
        u = np.asarray(cv2.perspectiveTransform(self._xy, gdir), np.float32)  # garbage where den <= 0
        ok = den > _MIN_DOWN
        u[~ok] = 0.0
        c0_img = np.empty_like(u)
        c0_img[:] = c0.astype(np.float32)
        h_top = min(h_max, agl - _MIN_AGL_M)
        n_steps = max(1, int(math.ceil((h_top - h_min) / self.march_step_m)))
        hs = np.linspace(h_top, h_min, n_steps + 1)
        hit_hi = np.full(den.shape, h_min, np.float32)  # bracket: above-surface height
        hit_lo = np.full(den.shape, h_min, np.float32)  # on/below the surface
        pending = ok.copy()
        m = np.empty_like(u)
        for prev_h, hk in zip(hs[:-1], hs[1:], strict=True):
            cv2.scaleAdd(u, float(agl - hk), c0_img, m)
            ev = np.asarray(cv2.remap(elev, m, None, cv2.INTER_NEAREST,  # bracket only
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=0.0))
            hit = pending & (ev >= hk)
            hit_hi[hit] = prev_h
            hit_lo[hit] = hk
            pending &= ~hit
            if not pending.any():
                break
        for _ in range(5):  # bisection: keep lo on/below the surface, hi above
            mid = (hit_hi + hit_lo) * np.float32(0.5)
            scale = cv2.merge([agl - mid, agl - mid])
            m = np.asarray(cv2.add(cv2.multiply(u, scale), c0_img), np.float32)
            ev = np.asarray(cv2.remap(elev, m, None, cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=0.0))
            below = ev >= mid
            np.copyto(hit_lo, mid, where=below)
            np.copyto(hit_hi, mid, where=~below)
        h_hit = (hit_hi + hit_lo) * np.float32(0.5)
        d_img = agl - h_hit
        maps = np.asarray(cv2.add(cv2.multiply(u, cv2.merge([d_img, d_img])), c0_img), np.float32)
        maps[~ok] = _INVALID
        depth = None
        if want_depth:
            depth = np.where(ok, d_img / np.maximum(den, _MIN_DOWN), np.inf).astype(np.float32)
        return maps, gsd, depth

    def _render_from(
        self, t_s: float, pose: tuple[float, ...], c_ned: F64, r: F64, with_depth: bool
    ) -> CameraFrame:
        w = self.world
        use_el = self.use_elevation and w.elevation_m is not None
        maps, gsd, depth = self._ground_maps(c_ned, r, use_el, with_depth)
        level = 0
        if self.antialias:
            ratio = gsd / w.m_per_px
            level = max(0, int(math.floor(math.log2(ratio)))) if ratio >= 2 else 0
            level = min(level, w.max_pyramid_level)
        src = self._image_source(level, t_s)
        sensor = self.sensor
        maps_l = maps if level == 0 else maps * np.float32(2.0**-level)
        img: U8 = np.asarray(cv2.remap(
            src, maps_l, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
            borderValue=tuple(int(v) for v in sensor.fill_bgr)), np.uint8)
        sky = None
        if (maps[:, :, 0] == _INVALID).any():
            sky = maps[:, :, 0] == _INVALID
            img[sky] = sensor.sky_bgr
        labels = None
        if self.render_labels:
            labels = np.asarray(cv2.remap(
                self._label_source(t_s), maps, None, cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT, borderValue=UNLABELED), np.uint8)
        img = self._apply_sensor(img)
        self._seq += 1
        return CameraFrame(
            t_s=float(t_s), image_bgr=img, lat_deg=pose[0], lon_deg=pose[1], alt_amsl_m=pose[2],
            roll_rad=pose[3], pitch_rad=pose[4], yaw_rad=pose[5], intrinsics=self.intrinsics,
            mount=self.mount, available_t_s=float(t_s) + self.latency_s, seq=self._seq,
            labels_gt=labels, depth_m=depth,
        )

    def _image_source(self, level: int, t_s: float) -> U8:
        w = self.world
        base = w.pyramid_level(level)
        if not w.objects:
            return base
        cv = self._img_canvas.get(level)
        if cv is None:
            cv = self._img_canvas[level] = _Canvas(base)
        work = cv.prepare()
        cv.dirty = w.draw_objects(work, None, t_s, level=level)
        return work

    def _label_source(self, t_s: float) -> U8:
        w = self.world
        if not w.objects:
            return w.labels
        if self._lab_canvas is None:
            self._lab_canvas = _Canvas(w.labels)
        work = self._lab_canvas.prepare()
        self._lab_canvas.dirty = w.draw_objects(None, work, t_s)
        return work

    def _apply_sensor(self, img: U8) -> U8:
        s = self.sensor
        if s.gain != 1.0:
            img = np.asarray(cv2.convertScaleAbs(img, alpha=s.gain), np.uint8)
        if s.blur_sigma_px > 0:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), s.blur_sigma_px), np.uint8)
        if s.noise_std_dn > 0:
            if not self._noise_bank:
                for _ in range(8):
                    nz = self._rng.standard_normal(img.shape, dtype=np.float32) * s.noise_std_dn
                    self._noise_bank.append(np.round(nz).astype(np.int16))
            nz16 = self._noise_bank[int(self._rng.integers(len(self._noise_bank)))]
            img = np.asarray(cv2.add(img, nz16, dtype=cv2.CV_8U), np.uint8)
        return img
