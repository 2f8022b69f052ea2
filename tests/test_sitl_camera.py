"""sitl.camera: the renderer agrees with flight.camera's projection to sub-pixel accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.camera import CameraIntrinsics, Mount, project_cam_points, r_ned_from_cam
from sitl.camera import SensorParams, SyntheticCamera
from sitl.world import GRASS, PERSON, UNLABELED, MovingObject, World, generate_world

LAT0, LON0, ALT0 = 47.397743, 8.545594, 488.0
BG = 60


def marker_world(markers_px: list[tuple[int, int]], heading_deg: float = 0.0) -> World:
    """600 x 600 px at 0.1 m/px, uniform grey with 3x3 px white markers (label 5)."""
    img = np.full((600, 600, 3), BG, np.uint8)
    lab = np.full((600, 600), GRASS, np.uint8)
    for c, r in markers_px:
        img[r - 1 : r + 2, c - 1 : c + 2] = 255
        lab[r - 1 : r + 2, c - 1 : c + 2] = 5
    return World(img, lab, LAT0, LON0, 0.1, heading_deg, ALT0)


def expected_px(cam: SyntheticCamera, pose: tuple[float, ...], lat: float, lon: float) -> np.ndarray:
    """Pixel of a ground point through flight.camera (independent of the renderer's maps)."""
    w = cam.world
    c_ned, _ = cam.camera_ned(*pose)
    n, e = w.latlon_to_ned(lat, lon)
    r = r_ned_from_cam(pose[3], pose[4], pose[5], cam.mount)
    p_cam = r.T @ (np.array([float(n), float(e), 0.0]) - c_ned)
    return project_cam_points(cam.intrinsics, p_cam)[0]


def centroid(img: np.ndarray, near: np.ndarray, win: int = 12) -> np.ndarray:
    g = img[:, :, 0].astype(np.float64) - BG
    x0, y0 = int(near[0]) - win, int(near[1]) - win
    sub = np.clip(g[y0 : y0 + 2 * win + 1, x0 : x0 + 2 * win + 1], 0, None)
    yy, xx = np.mgrid[y0 : y0 + 2 * win + 1, x0 : x0 + 2 * win + 1]
    return np.array([(sub * xx).sum() / sub.sum(), (sub * yy).sum() / sub.sum()])


@pytest.mark.parametrize(
    ("dist", "mount", "att"),
    [
        ((0.0, 0.0, 0.0, 0.0, 0.0), Mount(), (0.0, 0.0, 0.0)),
        ((0.0, 0.0, 0.0, 0.0, 0.0), Mount(pitch_rad=0.3, lever_arm_m=(0.2, 0.0, 0.1)), (0.08, -0.05, 0.7)),
        ((-0.25, 0.08, 0.001, -0.002, 0.0), Mount(), (0.05, 0.1, -1.2)),
    ],
    ids=["nadir", "tilted-lever", "distorted"],
)
def test_marker_lands_where_flight_camera_projects_it(dist: tuple, mount: Mount, att: tuple) -> None:
    markers = [(300, 300), (380, 250), (240, 350)]
    w = marker_world(markers)
    intr = CameraIntrinsics(520.0, 520.0, 319.5, 239.5, 640, 480, dist)
    cam = SyntheticCamera(w, intr, mount, render_labels=True)
    lat, lon = w.px_to_latlon(300, 300)
    pose = (float(lat), float(lon), ALT0 + 25.0, *att)
    frame = cam.render(1.5, *pose)
    seen = 0
    for c, r in markers:
        la, lo = w.px_to_latlon(c, r)
        want = expected_px(cam, pose, float(la), float(lo))
        if not (15 < want[0] < 625 and 15 < want[1] < 465):
            continue
        got = centroid(frame.image_bgr, want)
        assert np.hypot(*(got - want)) < 0.5, (c, r, got, want)
        assert frame.labels_gt is not None
        assert frame.labels_gt[int(round(want[1])), int(round(want[0]))] == 5
        seen += 1
    assert seen >= 2


def test_nadir_gsd_and_frame_fields() -> None:
    w = marker_world([(300, 300), (400, 300)])  # 10 m apart, east-west
    intr = CameraIntrinsics.from_fov(640, 480, 60.0)
    cam = SyntheticCamera(w, intr, latency_s=0.08)
    lat, lon = w.px_to_latlon(350, 300)
    frame = cam.render(3.0, float(lat), float(lon), ALT0 + 40.0, 0.0, 0.0, 0.0)
    # nose north, image top = north: the two markers lie on the centre row, 10 m * fx / 40 m apart
    left = centroid(frame.image_bgr, np.array([319.5 - 10 * intr.fx_px / 80, 239.5]))
    right = centroid(frame.image_bgr, np.array([319.5 + 10 * intr.fx_px / 80, 239.5]))
    assert right[0] - left[0] == pytest.approx(10.0 * intr.fx_px / 40.0, abs=0.3)
    assert left[1] == pytest.approx(239.5, abs=0.3) and right[1] == pytest.approx(239.5, abs=0.3)
    assert frame.t_s == 3.0 and frame.available_t_s == pytest.approx(3.08)
    assert frame.image_bgr.shape == (480, 640, 3) and frame.image_bgr.dtype == np.uint8
    assert frame.labels_gt is not None and frame.labels_gt.shape == (480, 640)
    assert (frame.lat_deg, frame.alt_amsl_m, frame.intrinsics) == (float(lat), ALT0 + 40.0, intr)


def test_yaw_90_rotates_the_image() -> None:
    w = generate_world(5, size_m=(100.0, 100.0), m_per_px=0.1)
    intr = CameraIntrinsics.from_fov(400, 400, 60.0)
    cam = SyntheticCamera(w, intr, antialias=False)
    pose = (w.origin_lat_deg, w.origin_lon_deg, w.ground_alt_amsl_m + 30.0, 0.0, 0.0)
    f0 = cam.render(0.0, *pose, 0.0)
    f90 = cam.render(0.0, *pose, math.pi / 2)
    # yaw 90 (nose east): north, formerly at the top, is now at the left
    rot = np.rot90(f0.image_bgr, 1)
    assert np.abs(f90.image_bgr.astype(int) - rot.astype(int)).mean() < 0.5
    assert f0.labels_gt is not None and f90.labels_gt is not None
    assert np.mean(f90.labels_gt == np.rot90(f0.labels_gt, 1)) > 0.999
    assert np.abs(f90.image_bgr.astype(int) - f0.image_bgr.astype(int)).mean() > 5


def test_outside_world_fill_and_sky() -> None:
    w = marker_world([(300, 300)])
    intr = CameraIntrinsics.from_fov(320, 240, 60.0)
    sensor = SensorParams(fill_bgr=(1, 2, 3), sky_bgr=(200, 150, 100))
    cam = SyntheticCamera(w, intr, sensor=sensor)
    far_lat = LAT0 + 0.02  # ~2.2 km north of the 60 m world
    f = cam.render(0.0, far_lat, LON0, ALT0 + 30.0, 0.0, 0.0, 0.0)
    assert (f.image_bgr == (1, 2, 3)).all()
    assert f.labels_gt is not None and (f.labels_gt == UNLABELED).all()
    # optical axis horizontal toward the nose: the top half looks above the horizon
    level = SyntheticCamera(w, intr, Mount(pitch_rad=math.pi / 2), sensor=sensor)
    f = level.render(0.0, LAT0, LON0, ALT0 + 30.0, 0.0, 0.0, 0.0)
    assert (f.image_bgr[:100] == (200, 150, 100)).all()
    assert f.labels_gt is not None and (f.labels_gt[:100] == UNLABELED).all()
    assert not (f.image_bgr[200:] == (200, 150, 100)).all()


def test_dynamic_person_appears_at_its_time() -> None:
    w = marker_world([])
    intr = CameraIntrinsics.from_fov(320, 240, 60.0)
    cam = SyntheticCamera(w, intr)
    lat, lon = w.px_to_latlon(300, 300)
    w.add_object(MovingObject("person", float(lat), float(lon), (0.0, 0.0), 30.0, 60.0,
                              size_m=(0.8, 0.8), color_bgr=(0, 0, 255)))
    pose = (float(lat), float(lon), ALT0 + 15.0, 0.0, 0.0, 0.0)
    want = expected_px(cam, pose, float(lat), float(lon))
    r, c = int(round(want[1])), int(round(want[0]))
    before, during, after = (cam.render(t, *pose) for t in (29.0, 31.0, 61.0))
    assert before.labels_gt is not None and during.labels_gt is not None and after.labels_gt is not None
    assert before.labels_gt[r, c] == GRASS and after.labels_gt[r, c] == GRASS
    assert during.labels_gt[r, c] == PERSON
    assert tuple(during.image_bgr[r, c]) != tuple(before.image_bgr[r, c])
    assert np.array_equal(before.image_bgr, after.image_bgr)  # restored after it left
    assert cam.footprint_safe_fraction(float(lat), float(lon), 2.0, 2.0, 0.0, t_s=31.0) < 1.0
    assert cam.footprint_safe_fraction(float(lat), float(lon), 2.0, 2.0, 0.0, t_s=10.0) == 1.0


def block_world() -> World:
    """400 x 400 px at 0.1 m/px; a 10 m x 10 m block 8 m tall at the centre."""
    img = np.full((400, 400, 3), BG, np.uint8)
    lab = np.full((400, 400), GRASS, np.uint8)
    el = np.zeros((400, 400), np.float32)
    el[150:250, 150:250] = 8.0
    lab[150:250, 150:250] = 5
    img[150:250, 150:250] = 140
    img[199:202, 299:302] = 255  # ground marker 10 m east of the centre
    return World(img, lab, LAT0, LON0, 0.1, 0.0, ALT0, elevation_m=el)


def test_depth_and_elevation_render() -> None:
    w = block_world()
    intr = CameraIntrinsics.from_fov(320, 240, 70.0)
    cam = SyntheticCamera(w, intr, use_elevation=True, march_step_m=0.5)
    pose = (LAT0, LON0, ALT0 + 40.0, 0.0, 0.0, 0.0)
    depth = cam.render_depth(0.0, *pose)
    assert depth[120, 160] == pytest.approx(32.0, abs=0.05)  # roof: 40 - 8 m
    # a ground pixel away from the block: z = 40 m exactly (flat ground, nadir)
    assert depth[120, 300] == pytest.approx(40.0, abs=0.05)
    frame = cam.render(0.0, *pose)
    assert frame.labels_gt is not None
    # the roof edge at 5 m east of centre, 8 m up, is seen at fx * 5 / 32 px right of centre
    # (bilinear elevation softens the wall by half a world pixel: 0.05 m = 0.36 px here)
    row = frame.labels_gt[120]
    edge_col = np.flatnonzero(row == 5).max()
    assert abs(edge_col + 0.5 - (159.5 + intr.fx_px * 5.0 / 32.0)) <= 1.0
    flat = SyntheticCamera(w, intr).render(0.0, *pose)
    assert flat.labels_gt is not None
    edge_flat = np.flatnonzero(flat.labels_gt[120] == 5).max()
    assert abs(edge_flat + 0.5 - (159.5 + intr.fx_px * 5.0 / 40.0)) <= 1.0


def test_stereo_disparity_matches_depth() -> None:
    w = block_world()
    intr = CameraIntrinsics.from_fov(320, 240, 70.0)
    cam = SyntheticCamera(w, intr, use_elevation=True)
    pose = (LAT0, LON0, ALT0 + 40.0, 0.0, 0.0, 0.0)
    st = cam.render_stereo(0.0, *pose, baseline_m=0.5)
    la, lo = w.px_to_latlon(300, 200)
    want_l = expected_px(cam, pose, float(la), float(lo))
    got_l = centroid(st.left.image_bgr, want_l, win=6)
    got_r = centroid(st.right.image_bgr, want_l - np.array([intr.fx_px * 0.5 / 40.0, 0.0]), win=6)
    assert got_l[0] - got_r[0] == pytest.approx(intr.fx_px * 0.5 / 40.0, abs=0.3)
    assert got_l[1] == pytest.approx(got_r[1], abs=0.2)


def test_sensor_effects_and_bad_pose() -> None:
    w = marker_world([(300, 300)])
    intr = CameraIntrinsics.from_fov(160, 120, 60.0)
    pose = (LAT0, LON0, ALT0 + 20.0, 0.0, 0.0, 0.0)
    black = SyntheticCamera(w, intr, sensor=SensorParams(gain=0.0)).render(0.0, *pose)
    assert not black.image_bgr.any()
    a = SyntheticCamera(w, intr, sensor=SensorParams(noise_std_dn=5.0), seed=3).render(0.0, *pose)
    b = SyntheticCamera(w, intr, sensor=SensorParams(noise_std_dn=5.0), seed=3).render(0.0, *pose)
    clean = SyntheticCamera(w, intr).render(0.0, *pose)
    assert np.array_equal(a.image_bgr, b.image_bgr)
    diff = a.image_bgr.astype(float) - clean.image_bgr.astype(float)
    assert diff[40:80, 40:80].std() == pytest.approx(5.0, rel=0.15)
    cam = SyntheticCamera(w, intr)
    with pytest.raises(ValueError, match="alt_amsl_m"):
        cam.render(0.0, LAT0, LON0, math.nan, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="noise_std_dn"):
        SensorParams(noise_std_dn=-1.0)
    # below the ground (landed, bad altitude): clamped, still a frame
    f = cam.render(0.0, LAT0, LON0, ALT0 - 5.0, 0.0, 0.0, 0.0)
    assert f.image_bgr.shape == (120, 160, 3)
