"""Space resection and mount calibration from GCPs; space intersection over frames."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from flight.camera import CameraIntrinsics, Mount
from flight.geodesy import LocalFrame
from flight.geometry import (
    AglGround,
    CameraPose,
    GeometryError,
    intersect_pixel_ned,
    project_to_pixel,
)
from flight.intersection import IncrementalIntersection, Ray, ray_from_pixel, triangulate
from flight.resection import (
    Gcp,
    GcpFrame,
    NotEnoughGcps,
    calibrate_mount,
    read_gcp_csv,
    resect_camera,
)

FRAME = LocalFrame(47.3977, 8.5456, 500.0)
# GCP layout: a 12 MP mapping camera (4000x3000, 80 deg HFOV, f = 2383 px, mild barrel
# distortion) 20 m above a calibration field with 16 surveyed targets laid out so they fill
# the frame in a 4x4 grid, on ground with 0-3 m relief (kerbs, a low wall, a car roof).
# With 0.5 px noise this gives attitude 1-sigma ~0.01 deg, position ~5 mm.
CAM12 = CameraIntrinsics(2383.4, 2383.4, 1999.5, 1499.5, 4000, 3000, (-0.05, 0.01, 0.0, 0.0, 0.0))


def _field(pose: CameraPose, mount: Mount, rng: np.random.Generator, agl: float,
           relief: float = 3.0) -> list[tuple[float, float, float]]:
    pts = []
    for u in np.linspace(0.08, 0.92, 4):
        for v in np.linspace(0.08, 0.92, 4):
            fr, p, _ = intersect_pixel_ned(CAM12, mount, pose, (u * 4000, v * 3000), AglGround(agl))
            lat, lon, alt = fr.to_geodetic(p)
            pts.append((lat, lon, alt + rng.uniform(0.0, relief)))
    return pts


def _observe(pose: CameraPose, mount: Mount, pts: list[tuple[float, float, float]],
             rng: np.random.Generator, sigma_px: float, frame_id: str = "0") -> list[Gcp]:
    out = []
    for lat, lon, alt in pts:
        x, y = project_to_pixel(CAM12, mount, pose, lat, lon, alt)
        out.append(Gcp(x + rng.normal(0, sigma_px), y + rng.normal(0, sigma_px), lat, lon, alt,
                       frame_id))
    return out


def test_resection_recovers_pose_within_005deg_005m() -> None:
    rng = np.random.default_rng(11)
    mount = Mount()
    worst_att, worst_pos = 0.0, 0.0
    for _trial in range(10):
        lat, lon, alt = FRAME.to_geodetic([rng.uniform(-5, 5), rng.uniform(-5, 5), -20.0])
        pose = CameraPose(lat, lon, alt, rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                          rng.uniform(-math.pi, math.pi))
        pts = _field(pose, mount, rng, 20.0)
        res = resect_camera(CAM12, _observe(pose, mount, pts, rng, 0.5), pixel_sigma_px=0.5)
        bp = res.body_pose(mount)
        d_att = [bp.roll_rad - pose.roll_rad, bp.pitch_rad - pose.pitch_rad,
                 (bp.yaw_rad - pose.yaw_rad + math.pi) % (2 * math.pi) - math.pi]
        d_pos = FRAME.to_ned(bp.lat_deg, bp.lon_deg, bp.alt_amsl_m) - FRAME.to_ned(lat, lon, alt)
        worst_att = max(worst_att, math.degrees(max(abs(a) for a in d_att)))
        worst_pos = max(worst_pos, float(np.linalg.norm(d_pos)))
        assert 0.3 < res.rms_px < 1.0  # 2-D rms of 0.5 px noise ~ 0.6 px
        assert res.residuals_px.shape == (16, 2)
        assert np.all(res.sigma_pos_m < 0.02) and np.all(np.degrees(res.sigma_att_rad) < 0.02)
    assert worst_att < 0.05
    assert worst_pos < 0.05


def test_resection_exact_without_noise_and_typed_errors() -> None:
    rng = np.random.default_rng(2)
    lat, lon, alt = FRAME.to_geodetic([0.0, 0.0, -25.0])
    pose = CameraPose(lat, lon, alt, 0.05, -0.03, 1.0)
    mount = Mount(0.01, 0.2, -0.02, (0.1, 0.0, 0.05))
    gcps = _observe(pose, mount, _field(pose, mount, rng, 25.0), rng, 0.0)
    bp = resect_camera(CAM12, gcps).body_pose(mount)
    assert (bp.roll_rad, bp.pitch_rad, bp.yaw_rad) == pytest.approx((0.05, -0.03, 1.0), abs=1e-9)
    with pytest.raises(NotEnoughGcps) as ei:
        resect_camera(CAM12, gcps[:3])
    assert ei.value.want == 4 and ei.value.got == 3
    line = [Gcp(100.0 * k, 100.0 * k, 47.3977 + 1e-5 * k, 8.5456 + 1e-5 * k, 500.0)
            for k in range(6)]
    with pytest.raises(GeometryError):
        resect_camera(CAM12, line)


def test_mount_calibration_from_three_frames_and_csv(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    true_mount = Mount(math.radians(0.8), math.radians(-1.5), math.radians(2.0))
    frames, rows = [], []
    for i in range(3):
        lat, lon, alt = FRAME.to_geodetic([3.0 * i, -2.0 * i, -20.0])
        pose = CameraPose(lat, lon, alt, 0.02 * i, -0.03, 0.7 * i)
        gcps = _observe(pose, true_mount, _field(pose, true_mount, rng, 20.0), rng, 0.5, f"img{i}")
        frames.append(GcpFrame(tuple(gcps), pose.roll_rad, pose.pitch_rad, pose.yaw_rad))
        for g in gcps:
            rows.append(f"img{i},{g.x_px:.4f},{g.y_px:.4f},{g.lat_deg:.10f},{g.lon_deg:.10f},"
                        f"{g.alt_m:.4f},{math.degrees(pose.roll_rad):.8f},"
                        f"{math.degrees(pose.pitch_rad):.8f},{math.degrees(pose.yaw_rad):.8f}")
    cal = calibrate_mount(CAM12, frames, pixel_sigma_px=0.5)
    got = (cal.mount.roll_rad, cal.mount.pitch_rad, cal.mount.yaw_rad)
    want = (true_mount.roll_rad, true_mount.pitch_rad, true_mount.yaw_rad)
    assert np.degrees(np.abs(np.subtract(got, want))).max() < 0.05
    assert max(cal.sigma_rad) < math.radians(0.02)
    p = tmp_path / "gcps.csv"
    p.write_text("frame,x_px,y_px,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg\n"
                 + "\n".join(rows) + "\n")
    read = read_gcp_csv(p)
    assert [len(f.gcps) for f in read] == [16, 16, 16]
    cal2 = calibrate_mount(CAM12, read)
    assert cal2.mount.yaw_rad == pytest.approx(cal.mount.yaw_rad, abs=math.radians(0.001))
    p.write_text("frame,x_px,y_px,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg\n"
                 + "\n".join(rows[:3]) + "\n")
    with pytest.raises(NotEnoughGcps, match="img0"):
        read_gcp_csv(p)


# ------------------------------------------------------------------ space intersection
def _noisy_ray(rng: np.random.Generator, origin: np.ndarray, target: np.ndarray,
               sigma_ang: float) -> Ray:
    d = target - origin
    d /= np.linalg.norm(d)
    e1 = np.cross(d, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    dn = d + rng.normal(0, sigma_ang) * e1 + rng.normal(0, sigma_ang) * e2
    return Ray(origin, dn, sigma_ang)


def test_five_noisy_rays_recover_the_point_within_its_covariance() -> None:
    """300 seeded trials: squared Mahalanobis error is chi2(3); 95 % coverage within its
    binomial 99.9 % band, mean within a 4-sigma band of 3."""
    rng = np.random.default_rng(42)
    target = np.array([10.0, -5.0, 0.0])
    d2 = []
    for _ in range(300):
        origins = [np.array([-40.0 + 15.0 * k, rng.uniform(-10, 10), -30.0 - rng.uniform(0, 5)])
                   for k in range(5)]
        rays = [_noisy_ray(rng, o, target, math.radians(0.3)) for o in origins]
        res = triangulate(rays)
        e = res.point_ned_m - target
        d2.append(float(e @ np.linalg.solve(res.cov_ned_m2, e)))
    d2a = np.array(d2)
    cover = float(np.mean(d2a <= chi2.ppf(0.95, 3)))
    band = 3.29 * math.sqrt(0.95 * 0.05 / 300)
    assert abs(cover - 0.95) < band
    assert abs(float(np.mean(d2a)) - 3.0) < 4.0 * math.sqrt(6.0 / 300)


def test_outlier_ray_is_rejected() -> None:
    rng = np.random.default_rng(1)
    target = np.array([0.0, 0.0, 0.0])
    rays = [_noisy_ray(rng, np.array([-30.0 + 12 * k, 5.0, -30.0]), target, 1e-3) for k in range(5)]
    rays.append(Ray(np.array([0.0, 20.0, -30.0]), np.array([0.0, -20.0, 35.0]), 1e-3))  # wrong
    res = triangulate(rays)
    assert res.rejected == (5,)
    assert np.linalg.norm(res.point_ned_m - target) < 0.1
    with pytest.raises(GeometryError, match="parallel"):
        triangulate([Ray(np.zeros(3), np.array([0, 0, 1.0]), 1e-3),
                     Ray(np.array([0, 0, -1.0]), np.array([0, 0, 1.0]), 1e-3)])
    with pytest.raises(GeometryError, match="at least 2"):
        triangulate(rays[:1])


def test_incremental_intersection_converges_and_gates() -> None:
    rng = np.random.default_rng(7)
    target = np.array([30.0, 2.0, 0.0])
    inc = IncrementalIntersection(prior_range_m=40.0)
    sizes = []
    for k in range(12):
        o = np.array([2.0 * k, 0.0, -30.0 + 0.5 * k])
        assert inc.add(_noisy_ray(rng, o, target, math.radians(0.2)))
        est = inc.estimate
        if k >= 1:
            assert est is not None
            sizes.append(float(np.trace(est[1])))
    assert sizes[-1] < 0.2 * sizes[0]  # uncertainty shrinks as frames arrive
    x, cov = inc.estimate  # type: ignore[misc]
    e = x - target
    assert float(e @ np.linalg.solve(cov, e)) < chi2.ppf(0.999, 3)
    assert not inc.add(Ray(np.array([24.0, 0.0, -24.0]), np.array([0.0, 1.0, 1.0]), 1e-3))
    assert len(inc.rejected) == 1 and len(inc.rays) == 12


def test_ray_from_pixel_passes_through_the_ground_point() -> None:
    lat, lon, alt = FRAME.to_geodetic([0.0, 0.0, -30.0])
    pose = CameraPose(lat, lon, alt, 0.1, 0.05, 0.4, cov_att_rad2=np.eye(3) * 1e-4)
    cam = CameraIntrinsics.from_fov(640, 480, 70.0)
    mount = Mount(lever_arm_m=(0.1, 0.0, 0.1))
    fr, p, rng_m = intersect_pixel_ned(cam, mount, pose, (100.0, 300.0), AglGround(30.0))
    ray = ray_from_pixel(cam, mount, pose, (100.0, 300.0), fr, pixel_sigma_px=1.0)
    assert np.linalg.norm(ray.origin_ned_m + rng_m * ray.direction_ned - p) < 1e-6
    assert ray.sigma_ang_rad == pytest.approx(math.sqrt(1e-4 + (1.0 / cam.fx_px) ** 2))
