"""Collinearity geometry: exact hand-built cases, round-trip property, ground models, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from flight.camera import CameraIntrinsics, Mount, mount_from_gimbal
from flight.errors import TelemetryInvalid
from flight.geodesy import LocalFrame
from flight.geometry import (
    AglGround,
    CameraPose,
    ElevationGround,
    FlatGround,
    PointBehindCamera,
    RayMissesGround,
    geolocate_pixel,
    gsd_at_pixel,
    image_footprint,
    intersect_pixel,
    intersect_pixel_ned,
    polygon_px_to_latlon,
    project_ned_to_pixel,
    project_to_pixel,
)

LAT, LON = 47.3977, 8.5456
CAM = CameraIntrinsics(800.0, 800.0, 320.0, 240.0, 640, 480)


def ned(pose: CameraPose, lat: float, lon: float, alt: float) -> np.ndarray:
    return LocalFrame(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m).to_ned(lat, lon, alt)


def test_nadir_principal_point_hits_straight_below() -> None:
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, 0.0)
    lat, lon, alt = intersect_pixel(CAM, Mount(), pose, (320.0, 240.0), FlatGround(500.0))
    p = ned(pose, lat, lon, alt)
    assert p == pytest.approx([0.0, 0.0, 30.0], abs=1e-6)
    assert alt == pytest.approx(500.0, abs=1e-6)


def test_nadir_image_top_is_toward_the_nose() -> None:
    # yaw 90 deg (nose east): a pixel 80 px above the centre lies 30 * 80 / 800 = 3 m east
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, math.pi / 2)
    lat, lon, alt = intersect_pixel(CAM, Mount(), pose, (320.0, 160.0), FlatGround(500.0))
    assert ned(pose, lat, lon, alt) == pytest.approx([0.0, 3.0, 30.0], abs=1e-6)
    # 80 px to the right of centre: 3 m to the right wing = south when the nose points east
    lat, lon, alt = intersect_pixel(CAM, Mount(), pose, (400.0, 240.0), FlatGround(500.0))
    assert ned(pose, lat, lon, alt) == pytest.approx([-3.0, 0.0, 30.0], abs=1e-6)


def test_roll_and_mount_pitch_shift_the_boresight() -> None:
    # roll right 45 deg (right wing down): the body's down axis, and the nadir boresight with
    # it, swings to the left -> 30 m west when the nose points north
    pose = CameraPose(LAT, LON, 530.0, math.radians(45.0), 0.0, 0.0)
    lat, lon, alt = intersect_pixel(CAM, Mount(), pose, (320.0, 240.0), FlatGround(500.0))
    assert ned(pose, lat, lon, alt) == pytest.approx([0.0, -30.0, 30.0], abs=1e-3)
    # mount pitched 45 deg toward the nose: 30 m ahead
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, 0.0)
    lat, lon, alt = intersect_pixel(CAM, Mount(pitch_rad=math.radians(45.0)), pose, (320.0, 240.0),
                                    FlatGround(500.0))
    assert ned(pose, lat, lon, alt) == pytest.approx([30.0, 0.0, 30.0], abs=1e-3)


def test_gimbal_pitch_minus_90_is_the_nadir_mount() -> None:
    m = mount_from_gimbal(0.0, -math.pi / 2, 0.0)
    np.testing.assert_allclose(m.r_body_from_cam(), Mount().r_body_from_cam(), atol=1e-12)
    m = mount_from_gimbal(0.0, math.radians(-45.0), 0.0)  # gimbal 45 deg down from forward
    assert m.pitch_rad == pytest.approx(math.radians(45.0))


def test_lever_arm_moves_the_point() -> None:
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, 0.0)
    lat, lon, alt = intersect_pixel(CAM, Mount(lever_arm_m=(0.2, -0.1, 0.05)), pose,
                                    (320.0, 240.0), FlatGround(500.0))
    assert ned(pose, lat, lon, alt) == pytest.approx([0.2, -0.1, 30.0], abs=1e-6)


def test_gsd_nadir_equals_range_over_focal() -> None:
    pose = CameraPose(LAT, LON, 540.0, 0.0, 0.0, 0.0)
    assert gsd_at_pixel(CAM, Mount(), pose, (320.0, 240.0), FlatGround(500.0)) == pytest.approx(
        40.0 / 800.0, rel=1e-6)
    gp = geolocate_pixel(CAM, Mount(), pose, (320.0, 240.0), AglGround(40.0))
    assert gp.valid and gp.gsd_m == pytest.approx(0.05, rel=1e-6)
    # tilted 60 deg: GSD grows (range 80 m and the oblique stretch 1/cos = 2 along one axis)
    pose = CameraPose(LAT, LON, 540.0, math.radians(60.0), 0.0, 0.0)
    g = gsd_at_pixel(CAM, Mount(), pose, (320.0, 240.0), FlatGround(500.0))
    assert g == pytest.approx(math.sqrt((80.0 / 800.0) * (80.0 / 800.0 * 2.0)), rel=1e-3)


def test_footprint_of_nadir_camera_is_the_expected_rectangle() -> None:
    pose = CameraPose(LAT, LON, 540.0, 0.0, 0.0, 0.0)
    cam = CameraIntrinsics.from_fov(640, 480, 90.0)  # half-width = range
    fp = image_footprint(cam, Mount(), pose, FlatGround(500.0), n_per_edge=1)
    assert not fp.clipped and len(fp.polygon_latlon) == 4
    pts = [ned(pose, lat, lon, 500.0)[:2] for lat, lon in fp.polygon_latlon]
    # top-left of the image is ahead (north) and left (west)
    assert pts[0] == pytest.approx([40.0 * 240 / 320, -40.0], abs=1e-3)
    assert pts[2] == pytest.approx([-40.0 * 240 / 320, 40.0], abs=1e-3)


def test_footprint_clipped_when_horizon_visible() -> None:
    pose = CameraPose(LAT, LON, 540.0, 0.0, 0.0, 0.0)
    fp = image_footprint(CAM, Mount(pitch_rad=math.radians(80.0)), pose, FlatGround(500.0),
                         max_range_m=300.0)
    assert fp.clipped
    d = [np.hypot(*ned(pose, lat, lon, 500.0)[:2]) for lat, lon in fp.polygon_latlon]
    assert max(d) == pytest.approx(300.0, rel=1e-3)


def test_polygon_px_to_latlon_and_missing_vertex() -> None:
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, 0.0)
    poly = polygon_px_to_latlon(CAM, Mount(), pose, [(240, 160), (400, 160), (400, 320)],
                                FlatGround(500.0))
    p = [ned(pose, lat, lon, 500.0)[:2] for lat, lon in poly]
    assert p[0] == pytest.approx([3.0, -3.0], abs=1e-6)
    assert p[2] == pytest.approx([-3.0, 3.0], abs=1e-6)
    with pytest.raises(RayMissesGround, match="vertex 1"):
        polygon_px_to_latlon(CAM, Mount(pitch_rad=math.radians(80.0)), pose,
                             [(320, 479), (320, 0)], FlatGround(500.0), max_range_m=500.0)


def test_ray_parallel_or_above_horizon_is_an_error_or_invalid() -> None:
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, 0.0)
    forward = Mount(pitch_rad=math.pi / 2)  # optical axis exactly horizontal
    with pytest.raises(RayMissesGround, match="horizon"):
        intersect_pixel(CAM, forward, pose, (320.0, 240.0), FlatGround(500.0))
    gp = geolocate_pixel(CAM, forward, pose, (320.0, 200.0), FlatGround(500.0))  # above
    assert not gp.valid and "horizon" in gp.reason and math.isnan(gp.lat_deg)
    gp = geolocate_pixel(CAM, Mount(), pose, (320.0, 240.0), FlatGround(600.0))  # below ground
    assert not gp.valid and "not above the ground" in gp.reason


def test_nan_inputs_are_typed_errors_or_flagged() -> None:
    with pytest.raises(TelemetryInvalid, match="roll_rad"):
        CameraPose(LAT, LON, 530.0, math.nan, 0.0, 0.0)
    with pytest.raises(TelemetryInvalid, match="cov_att"):
        CameraPose(LAT, LON, 530.0, 0, 0, 0, cov_att_rad2=np.full((3, 3), math.inf))
    with pytest.raises(TelemetryInvalid):
        CameraPose.from_quaternion(LAT, LON, 530.0, (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(TelemetryInvalid):
        FlatGround(math.nan)
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, 0.0)
    gp = geolocate_pixel(CAM, Mount(), pose, (math.nan, 3.0), FlatGround(500.0))
    assert not gp.valid and "not finite" in gp.reason
    gp = geolocate_pixel(CAM, Mount(), pose, (700.0, 3.0), FlatGround(500.0))
    assert not gp.valid and "outside" in gp.reason
    gp = geolocate_pixel(CAM, Mount(), pose, (3.0, 3.0), FlatGround(500.0),
                         vel_ned_mps=(math.nan, 0.0, 0.0))
    assert not gp.valid


def test_point_behind_camera() -> None:
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, 0.0)
    with pytest.raises(PointBehindCamera):
        project_to_pixel(CAM, Mount(), pose, LAT, LON, 560.0)


def test_quaternion_pose_matches_euler() -> None:
    half = math.radians(30.0) / 2  # yaw 30 deg
    p = CameraPose.from_quaternion(LAT, LON, 530.0, (math.cos(half), 0, 0, math.sin(half)))
    assert p.yaw_rad == pytest.approx(math.radians(30.0))
    assert p.roll_rad == pytest.approx(0.0, abs=1e-12)


def _bump_raster(frame: LocalFrame) -> ElevationGround:
    n = np.arange(-100, 101, 2.0)
    nn, ee = np.meshgrid(n, n, indexing="ij")
    h = 500.0 + 5.0 * np.exp(-((nn - 10.0) ** 2 + (ee + 5.0) ** 2) / 400.0) + 0.02 * nn
    return ElevationGround(frame, h, -100.0, -100.0, 2.0, sigma_m=0.5)


def test_elevation_ground_ray_marching_lands_on_the_terrain() -> None:
    frame = LocalFrame(LAT, LON, 500.0)
    eg = _bump_raster(frame)
    lat, lon, alt = frame.to_geodetic([0.0, 0.0, -40.0])
    pose = CameraPose(lat, lon, alt, 0.05, -0.1, 0.3)
    for px in [(320.0, 240.0), (10.0, 10.0), (600.0, 400.0)]:
        fr, p, rng = intersect_pixel_ned(CAM, Mount(), pose, px, eg)
        assert fr is frame
        terrain_down = 500.0 - float(eg.height_at(p[0], p[1])) + frame.curvature_drop_m(p[0], p[1])
        assert p[2] == pytest.approx(terrain_down, abs=1e-6)
        assert project_ned_to_pixel(CAM, Mount(), pose, p, frame) == pytest.approx(px, abs=1e-6)
    # flat raster == FlatGround
    flat = ElevationGround(frame, np.full((101, 101), 500.0), -100.0, -100.0, 2.0)
    a = intersect_pixel(CAM, Mount(), pose, (100.0, 50.0), flat)
    b = intersect_pixel(CAM, Mount(), pose, (100.0, 50.0), FlatGround(500.0))
    assert np.allclose(frame.to_ned(*a), frame.to_ned(*b), atol=1e-6)
    # leaving the raster is an error, not a silent number
    with pytest.raises(RayMissesGround, match="raster"):
        intersect_pixel(CAM, Mount(pitch_rad=math.radians(85.0)), pose, (320.0, 240.0), eg)


def test_ut_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    cov_p = np.diag([1.0, 0.5, 2.0])
    cov_a = np.diag([1e-4, 2e-4, 5e-4])
    pose = CameraPose(LAT, LON, 530.0, 0.1, -0.05, 0.4, cov_pos_ned_m2=cov_p, cov_att_rad2=cov_a)
    px = (100.0, 400.0)
    gp = geolocate_pixel(CAM, Mount(), pose, px, FlatGround(500.0, 0.3), pixel_sigma_px=2.0)
    assert gp.valid
    frame = LocalFrame(LAT, LON, 530.0)
    errs = []
    nominal = frame.to_ned(gp.lat_deg, gp.lon_deg, gp.alt_amsl_m)
    for _ in range(600):
        dp = rng.multivariate_normal(np.zeros(3), cov_p)
        da = rng.multivariate_normal(np.zeros(3), cov_a)
        lat, lon, alt = frame.to_geodetic(dp)
        pp = CameraPose(lat, lon, alt, 0.1 + da[0], -0.05 + da[1], 0.4 + da[2])
        q = (px[0] + rng.normal(0, 2.0), px[1] + rng.normal(0, 2.0))
        g = FlatGround(500.0 + rng.normal(0, 0.3))
        errs.append(frame.to_ned(*intersect_pixel(CAM, Mount(), pp, q, g))[:2] - nominal[:2])
    mc = np.cov(np.array(errs).T)
    ut = np.array(gp.cov_ne_m2)
    # 600 samples: sample variances within ~15 % of the truth
    assert np.diag(mc) == pytest.approx(np.diag(ut), rel=0.2)
    # relative covariance = absolute minus the (independent) horizontal position error
    rel = np.array(gp.cov_ne_rel_m2)
    assert np.diag(ut) - np.diag(rel) == pytest.approx([1.0, 0.5], rel=1e-4)  # curvature


def test_time_sync_error_adds_velocity_times_dt() -> None:
    pose = CameraPose(LAT, LON, 530.0, 0.0, 0.0, 0.0)
    gp = geolocate_pixel(CAM, Mount(), pose, (320.0, 240.0), FlatGround(500.0),
                         pixel_sigma_px=0.0, time_sync_sigma_s=0.02, vel_ned_mps=(10.0, 0.0, 0.0))
    c = np.array(gp.cov_ne_m2)
    assert c[0, 0] == pytest.approx((10.0 * 0.02) ** 2, rel=1e-6)
    assert c[1, 1] == pytest.approx(0.0, abs=1e-12)
    assert gp.ellipse_95.semi_major_m == pytest.approx(math.sqrt(5.991464547) * 0.2, rel=1e-6)
    assert gp.ellipse_95.orientation_deg == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    roll=st.floats(-0.5, 0.5), pitch=st.floats(-0.5, 0.5), yaw=st.floats(-math.pi, math.pi),
    m_roll=st.floats(-0.3, 0.3), m_pitch=st.floats(-0.3, 0.3), m_yaw=st.floats(-math.pi, math.pi),
    k1=st.floats(-0.2, 0.1), k2=st.floats(-0.05, 0.05), p1=st.floats(-1e-3, 1e-3),
    p2=st.floats(-1e-3, 1e-3), k3=st.floats(-0.01, 0.01),
    u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0), agl=st.floats(3.0, 300.0),
    ground_alt=st.floats(-50.0, 4000.0), lat=st.floats(-70.0, 70.0),
)
def test_project_intersect_round_trip(roll: float, pitch: float, yaw: float, m_roll: float,
                                      m_pitch: float, m_yaw: float, k1: float, k2: float,
                                      p1: float, p2: float, k3: float, u: float, v: float,
                                      agl: float, ground_alt: float, lat: float) -> None:
    cam = CameraIntrinsics(700.0, 710.0, 330.0, 235.0, 640, 480, (k1, k2, p1, p2, k3))
    mount = Mount(m_roll, m_pitch, m_yaw, (0.1, -0.05, 0.1))
    pose = CameraPose(lat, 8.0, ground_alt + agl, roll, pitch, yaw)
    px = (u * 639.0, v * 479.0)
    try:
        lat_g, lon_g, alt_g = intersect_pixel(cam, mount, pose, px, FlatGround(ground_alt),
                                              max_range_m=5000.0)
    except RayMissesGround:
        assume(False)
        return
    assert alt_g == pytest.approx(ground_alt, abs=1e-5)
    back = project_to_pixel(cam, mount, pose, lat_g, lon_g, alt_g)
    assert abs(back[0] - px[0]) < 1e-6 and abs(back[1] - px[1]) < 1e-6


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    roll=st.floats(-0.4, 0.4), pitch=st.floats(-0.4, 0.4), yaw=st.floats(-math.pi, math.pi),
    k1=st.floats(-0.2, 0.1), u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0),
    agl=st.floats(10.0, 60.0), amp=st.floats(0.0, 8.0), slope=st.floats(-0.1, 0.1),
)
def test_round_trip_over_elevation_raster(roll: float, pitch: float, yaw: float, k1: float,
                                          u: float, v: float, agl: float, amp: float,
                                          slope: float) -> None:
    frame = LocalFrame(LAT, LON, 500.0)
    n = np.arange(-150, 151, 3.0)
    nn, ee = np.meshgrid(n, n, indexing="ij")
    h = 500.0 + amp * np.sin(nn / 17.0) * np.cos(ee / 23.0) + slope * ee
    eg = ElevationGround(frame, h, -150.0, -150.0, 3.0)
    cam = CameraIntrinsics(700.0, 700.0, 320.0, 240.0, 640, 480, (k1, 0.0, 0.0, 0.0, 0.0))
    lat, lon, alt = frame.to_geodetic([0.0, 0.0, -agl - amp])
    pose = CameraPose(lat, lon, alt, roll, pitch, yaw)
    px = (u * 639.0, v * 479.0)
    try:
        _, p, _ = intersect_pixel_ned(cam, Mount(), pose, px, eg)
    except RayMissesGround:
        assume(False)
        return
    terrain_down = 500.0 - float(eg.height_at(p[0], p[1])) + frame.curvature_drop_m(p[0], p[1])
    assert abs(p[2] - terrain_down) < 1e-6
    back = project_ned_to_pixel(cam, Mount(), pose, p, frame)
    assert abs(back[0] - px[0]) < 1e-6 and abs(back[1] - px[1]) < 1e-6


def test_geolocate_over_elevation_raster_with_uncertainty() -> None:
    frame = LocalFrame(LAT, LON, 500.0)
    eg = _bump_raster(frame)
    lat, lon, alt = frame.to_geodetic([0.0, 0.0, -40.0])
    pose = CameraPose(lat, lon, alt, 0.0, 0.0, 0.0, cov_att_rad2=np.eye(3) * 1e-5)
    gp = geolocate_pixel(CAM, Mount(), pose, (320.0, 240.0), eg)
    assert gp.valid
    assert gp.alt_amsl_m == pytest.approx(float(eg.height_at(0.0, 0.0)), abs=1e-4)
    # a 0.5 m height sigma on a nadir ray moves nothing horizontally; attitude does
    c = np.array(gp.cov_ne_m2)
    rng = 40.0 - (gp.alt_amsl_m - 500.0)
    assert c[0, 0] == pytest.approx(rng**2 * 1e-5 + (rng / 800.0) ** 2, rel=0.02)
