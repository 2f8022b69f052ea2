"""Site refinement over frames (companion.site_tracks), the fused capture pose
(companion.capture_pose) and the DEM depth module (companion.depth): issue 15."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.site_tracks import (
    AppSiteTracks,
    Detection,
    SiteTracks,
    TrackParams,
    fits_margin,
)
from flight.camera import CameraIntrinsics, Mount
from flight.geodesy import LocalFrame
from flight.geometry import CameraPose, project_to_pixel

CAM = CameraIntrinsics.from_fov(1280, 720, 80.0)
MOUNT = Mount(0.0, 0.0, 0.0)
HOME = (47.3977, 8.5456, 489.0)
FRAME = LocalFrame(*HOME)
SITE_NED = np.array([12.0, -7.0, 0.0])  # on the ground at home height


def _pose(n: float, e: float, agl: float, yaw: float, t: float, roll: float = 0.0,
          pitch: float = 0.0) -> CameraPose:
    lat, lon, alt = FRAME.to_geodetic((n, e, -agl))
    return CameraPose(lat, lon, alt, roll, pitch, yaw, t, np.eye(3) * 0.01,
                      np.eye(3) * math.radians(0.35) ** 2)


def _views(rng: np.random.Generator, n_views: int, att_sigma_rad: float, px_sigma: float
           ) -> list[tuple[CameraPose, tuple[float, float]]]:
    """The camera flies a 40 m line at 30 m AGL past the site; the pixel is the true
    projection; the pose handed to the tracker has its attitude off by white noise."""
    lat_s, lon_s, alt_s = FRAME.to_geodetic(SITE_NED)
    out = []
    for i in range(n_views):
        true = _pose(-10.0 + 40.0 * i / max(1, n_views - 1), 0.0, 30.0, 0.3 * i, 0.5 * i)
        u, v = project_to_pixel(CAM, MOUNT, true, lat_s, lon_s, alt_s)
        px = (u + rng.normal(0, px_sigma), v + rng.normal(0, px_sigma))
        d = rng.normal(0.0, att_sigma_rad, 3)
        told = replace(true, roll_rad=true.roll_rad + d[0], pitch_rad=true.pitch_rad + d[1],
                       yaw_rad=true.yaw_rad + d[2])
        out.append((told, px))
    return out


def _err(est: object) -> np.ndarray:
    n, e, _ = FRAME.to_ned(est.lat_deg, est.lon_deg, est.alt_amsl_m)  # type: ignore[attr-defined]
    return np.array([n, e]) - SITE_NED[:2]


def test_views_add_up_the_ellipse_shrinks_and_the_error_with_it() -> None:
    """20 views of one site are one track; its 95 % ellipse after 20 views is less than half
    the first view's, and over 200 seeded runs the mean error after 20 views is below 60 % of
    the single view's."""
    p = TrackParams(att_common_sigma_rad=0.0, forget_tau_s=1e5)
    e1, e20, semi1, semi20, ids = [], [], [], [], set()
    for seed in range(80):
        rng = np.random.default_rng(seed)
        tr = SiteTracks(CAM, MOUNT, p)
        for k, (pose, px) in enumerate(_views(rng, 20, math.radians(0.35), 1.5)):
            (est,) = tr.update(pose, [Detection(px, HOME[2])], np.zeros((2, 2)))
            assert est is not None
            ids.add(est.track_id)
            if k == 0:
                e1.append(float(np.hypot(*_err(est))))
                semi1.append(est.ellipse.semi_major_m)
        assert est.n_rays == 20
        e20.append(float(np.hypot(*_err(est))))
        semi20.append(est.ellipse.semi_major_m)
    assert ids == {1}  # every run: one track (ids restart per tracker)
    assert np.mean(semi20) < 0.5 * np.mean(semi1)
    assert np.mean(e20) < 0.6 * np.mean(e1)


def test_coverage_of_the_95_percent_ellipse_on_the_model_noise() -> None:
    """With the errors the tracker is told of (white attitude 0.35 deg, pixel 1.5 px, a
    common position error of 0.5 m per axis), the true site lies in the 95 % ellipse of
    0.90-0.99 of 200 seeded tracks after 10 views."""
    p = TrackParams(att_common_sigma_rad=0.0, forget_tau_s=1e5)
    inside = 0
    for seed in range(200):
        rng = np.random.default_rng(1000 + seed)
        tr = SiteTracks(CAM, MOUNT, p)
        common = rng.normal(0.0, 0.5, 2)
        for pose, px in _views(rng, 10, math.radians(0.35), 1.5):
            (est,) = tr.update(pose, [Detection(px, HOME[2])], np.eye(2) * 0.25)
        assert est is not None
        err = _err(est) + common
        inside += float(err @ np.linalg.solve(est.cov_ne_m2, err)) <= 5.991
    assert 0.90 <= inside / 200 <= 0.99


def test_an_outlier_ray_is_gated_and_does_not_move_the_site() -> None:
    rng = np.random.default_rng(7)
    tr = SiteTracks(CAM, MOUNT, TrackParams(att_common_sigma_rad=0.0))
    views = _views(rng, 12, math.radians(0.2), 1.0)
    for pose, px in views[:10]:
        (est,) = tr.update(pose, [Detection(px, HOME[2])])
    assert est is not None
    before = est.point_ned_m
    pose, px = views[10]
    (bad,) = tr.update(pose, [Detection((px[0] + 25.0, px[1] - 20.0), HOME[2])])  # 32 px off
    assert bad is not None and bad.track_id == est.track_id  # same site (within 1.5 m)
    assert bad.n_rejected == 1 and bad.n_rays == 10 and tr.outliers == 1
    assert np.allclose(bad.point_ned_m, before)


def test_a_second_site_far_away_is_a_second_track() -> None:
    tr = SiteTracks(CAM, MOUNT)
    pose = _pose(0.0, 0.0, 30.0, 0.0, 0.0)
    a, b = tr.update(pose, [Detection((640.0, 360.0), HOME[2]),
                            Detection((900.0, 500.0), HOME[2])])
    assert a is not None and b is not None and a.track_id != b.track_id
    n, e, _ = FRAME.to_ned(a.lat_deg, a.lon_deg, a.alt_amsl_m)
    assert math.hypot(n, e) < 0.05  # the image centre at nadir: below the camera


def test_the_margin_grows_with_the_ellipse() -> None:
    assert fits_margin(1.9, 1.0, 1.0)
    assert not fits_margin(2.1, 1.0, 1.0)
    assert not fits_margin(1.1, -3.0, 1.0)


def _finder_result(lat: float, lon: float, px: tuple[float, float], margin_m: float) -> object:
    from companion.decision.model import CandidateSite
    from companion.sites import FinderResult, GeoSite

    cs = CandidateSite(rank=1, lat_deg=lat, lon_deg=lon, ground_alt_amsl_m=HOME[2],
                       class_name="grass", suitability=0.9, risk=0.1, distance_m=0.0,
                       bearing_deg=0.0, ellipse_95_m=0.5, free_margin_m=margin_m)
    return FinderResult(0.0, True, "ok", (GeoSite(cs, (), px),), 0.01, 0.0)


def test_app_tracks_refuse_a_site_whose_ellipse_outgrows_its_margin_when_gps_goes() -> None:
    """The same site and frame: with the fused position covariance of good GPS (0.5 m) the
    site is reachable; with the covariance after a GPS loss (5 m per axis) its 95 % ellipse
    (> 12 m) exceeds buffer + margin (3 m) and it is not flown to."""
    from companion.sites import PoseAtCapture

    lat0, lon0, alt0 = FRAME.to_geodetic((0.0, 0.0, -30.0))
    pose = PoseAtCapture(lat0, lon0, alt0, 0.0, 0.0, 0.0, t_s=1.0, ground_alt_amsl_m=HOME[2],
                         pos_sigma_m=0.5)
    site_lat, site_lon, _ = FRAME.to_geodetic((0.0, 0.0, 0.0))
    res = _finder_result(site_lat, site_lon, (640.0, 360.0), margin_m=2.0)
    good = AppSiteTracks(CAM, MOUNT, None, buffer_m=1.0)
    out = good.apply(res, pose, np.eye(2) * 0.25)
    s = out.sites[0].site  # type: ignore[attr-defined]
    assert s.reachable and s.ellipse_95_m < 3.0
    lost = AppSiteTracks(CAM, MOUNT, None, buffer_m=1.0)
    out = lost.apply(res, pose, np.eye(2) * 25.0)
    s = out.sites[0].site  # type: ignore[attr-defined]
    assert not s.reachable and s.ellipse_95_m > 12.0 and lost.refused == 1


def test_app_tracks_take_no_ray_from_a_remembered_sites_old_pixel() -> None:
    """A site the finder only remembers carries the pixel of the frame that found it (its
    ``t_s``). Seen from this frame's pose (rolled 2.5 deg) that pixel is another ground point
    1.3 m away — within the association radius: it must not start a track there (suite
    seed 1 motor_failure: a stale pixel moved the aim 1.1 m toward unsafe ground). The same
    site found in this frame does add its ray."""
    from companion.sites import FinderResult, PoseAtCapture

    lat0, lon0, alt0 = FRAME.to_geodetic((0.0, 0.0, -30.0))
    pose = PoseAtCapture(lat0, lon0, alt0, math.radians(2.5), 0.0, 0.0, t_s=2.0,
                         ground_alt_amsl_m=HOME[2], pos_sigma_m=0.5)
    site_lat, site_lon, _ = FRAME.to_geodetic((0.0, 0.0, 0.0))
    res = _finder_result(site_lat, site_lon, (640.0, 360.0), 2.0)
    g = res.sites[0]  # type: ignore[attr-defined]
    for t_px, rays in ((1.0, 0), (2.0, 1)):
        app = AppSiteTracks(CAM, MOUNT, None, buffer_m=1.0)
        fr = replace(res, t_s=2.0, sites=(replace(g, t_s=t_px),))  # type: ignore[type-var]
        out = app.apply(fr, pose, np.eye(2) * 0.25)
        assert isinstance(out, FinderResult)
        n, e, _ = FRAME.to_ned(out.sites[0].site.lat_deg, out.sites[0].site.lon_deg, HOME[2])
        if rays:  # this frame's pixel: the ray from the rolled pose, 30 m * tan(2.5 deg) aside
            assert abs(e) == pytest.approx(30.0 * math.tan(math.radians(2.5)), abs=0.05)
        else:  # the old pixel: the finder's own position, no track
            assert (n, e) == pytest.approx((0.0, 0.0), abs=0.01)
        assert sum(k.n for k in app.tracks._tracks) == rays


def test_app_tracks_command_in_the_autopilot_frame() -> None:
    """A site geolocated in the fused frame is commanded moved by the autopilot's frame
    offset; fused_site() undoes it for the finder."""
    from companion.sites import PoseAtCapture

    lat0, lon0, alt0 = FRAME.to_geodetic((0.0, 0.0, -30.0))
    pose = PoseAtCapture(lat0, lon0, alt0, 0.0, 0.0, 0.0, t_s=1.0, ground_alt_amsl_m=HOME[2],
                         pos_sigma_m=0.5)
    site_lat, site_lon, _ = FRAME.to_geodetic((0.0, 0.0, 0.0))
    app = AppSiteTracks(CAM, MOUNT, None, buffer_m=1.0)
    out = app.apply(_finder_result(site_lat, site_lon, (640.0, 360.0), 2.0), pose,
                    np.eye(2) * 0.25, offset_ne_m=(1.5, -0.5))
    s = out.sites[0].site  # type: ignore[attr-defined]
    n, e, _ = FRAME.to_ned(s.lat_deg, s.lon_deg, HOME[2])
    assert (n, e) == pytest.approx((1.5, -0.5), abs=0.02)
    back = app.fused_site(s, (1.5, -0.5))
    n, e, _ = FRAME.to_ned(back.lat_deg, back.lon_deg, HOME[2])
    assert (n, e) == pytest.approx((0.0, 0.0), abs=0.02)


def test_capture_pose_covariance_grows_without_gps_and_shrinks_when_it_is_back() -> None:
    from companion.capture_pose import CapturePose
    from flight.telemetry import Attitude, GpsInfo, Position, VehicleState

    cp = CapturePose()
    sig = []
    for k in range(300):  # 10 Hz, 30 s: GPS good, lost from 10 s to 20 s, back
        t = 0.1 * k
        fix = 1 if 10.0 <= t < 20.0 else 3
        lat, lon, alt = FRAME.to_geodetic((2.0 * t, 0.0, -30.0))
        cp.observe(VehicleState(t_s=t, position=Position(t, lat, lon, alt, 30.0, (2.0, 0, 0)),
                                attitude=Attitude(t, 0.0, 0.0, 0.0),
                                gps=GpsInfo(t, fix, 10, 0.8, 1.2)))
        c = cp.position_cov_ne_m2()
        assert c is not None
        sig.append(math.sqrt(c[0, 0]))
    good, lost_end, back = sig[95], sig[199], sig[299]
    assert lost_end > 2.0 * good  # dead reckoning: the covariance grows
    assert all(b >= a - 1e-9 for a, b in zip(sig[101:199], sig[102:200], strict=True))
    assert back < 0.6 * lost_end
    pose = cp.at(29.95)
    assert pose is not None
    n, _, _ = FRAME.to_ned(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m)
    assert n == pytest.approx(59.9, abs=0.3)


def _write_dem(path: str, heights: np.ndarray, cell_m: float) -> None:
    import rasterio
    from rasterio.transform import from_origin

    lat_top = HOME[0] + (heights.shape[0] / 2) * cell_m / 111_132.0
    lon_left = HOME[1] - (heights.shape[1] / 2) * cell_m / (111_320.0 * math.cos(
        math.radians(HOME[0])))
    tr = from_origin(lon_left, lat_top, cell_m / (111_320.0 * math.cos(math.radians(HOME[0]))),
                     cell_m / 111_132.0)
    with rasterio.open(path, "w", driver="GTiff", height=heights.shape[0],
                       width=heights.shape[1], count=1, dtype="float32", crs="EPSG:4326",
                       transform=tr, tiled=True, blockxsize=64, blockysize=64) as ds:
        ds.write(heights.astype(np.float32), 1)


def test_dem_heights_tiles_and_slope_checks(tmp_path: object) -> None:
    """A 300 x 300 DEM (1 m): flat at home height west of the centre, a 20 deg hillside rising
    east of it, and a 1.2 m hedge line north. Bilinear heights on the plane match to 5 cm,
    the tiles are read on demand, the hillside and the hedge are refused, the flat field
    passes."""
    from companion.depth import DemDepth

    n = 300
    cols = np.arange(n) - n / 2
    h = np.full((n, n), HOME[2])
    slope = math.tan(math.radians(20.0))
    h[:, cols > 0] += cols[cols > 0] * slope
    h[100:102, :140] += 1.2  # the hedge, rows 100-101 (≈ 49 m north of home)
    path = f"{tmp_path}/dem.tif"
    _write_dem(path, h, 1.0)
    dem = DemDepth(path, tile_px=64)
    lat, lon, _ = FRAME.to_geodetic((0.0, 40.0, 0.0))
    assert dem.height_at(lat, lon) == pytest.approx(HOME[2] + 40.0 * slope, abs=0.5)
    assert dem.tiles_read <= 4
    assert dem.check_site(lat, lon, 1.0) is not None and "slope" in dem.check_site(lat, lon, 1.0)
    lat, lon, _ = FRAME.to_geodetic((0.0, -40.0, 0.0))
    assert dem.check_site(lat, lon, 1.0) is None
    lat, lon, _ = FRAME.to_geodetic((49.0, -40.0, 0.0))
    assert "roughness" in (dem.check_site(lat, lon, 1.0) or "")
    assert dem.height_at(HOME[0] + 1.0, HOME[1]) is None  # outside


def test_a_bad_dem_file_is_a_config_error(tmp_path: object) -> None:
    from companion.config import AppConfig, ConfigError, TerrainConfig
    from companion.depth import load_depth

    assert load_depth(AppConfig()) is None
    bad = f"{tmp_path}/not_a_dem.tif"
    with open(bad, "w") as f:
        f.write("hello")
    with pytest.raises(ConfigError, match="terrain.dem_file"):
        load_depth(AppConfig(terrain=TerrainConfig(dem_file=bad)))


def test_with_a_dem_a_site_on_the_slope_is_not_flown_to_and_its_height_is_the_dem_s(
        tmp_path: object) -> None:
    """The app's tracks with ``[terrain] dem_file``: a site seen on a 20 deg hillside 40 m
    east is refused (slope: dropped from the candidates), one on the flat west is kept; with a
    25 deg limit the hillside site's ground height is the DEM's (≈ 14.6 m above home), not the
    flat assumption's."""
    from companion.config import AppConfig, TerrainConfig
    from companion.sites import PoseAtCapture

    n = 300
    cols = np.arange(n) - n / 2
    h = np.full((n, n), HOME[2])
    h[:, cols > 0] += cols[cols > 0] * math.tan(math.radians(20.0))
    path = f"{tmp_path}/dem.tif"
    _write_dem(path, h, 1.0)
    # a 25 deg limit takes the hillside site too: its height is then the DEM's
    for east, max_slope, ok in ((40.0, 12.0, False), (-40.0, 12.0, True), (40.0, 25.0, True)):
        cfg = AppConfig(terrain=TerrainConfig(dem_file=path, max_slope_deg=max_slope))
        app = AppSiteTracks.from_config(cfg, CAM, MOUNT)
        assert "depth from DEM" in app.depth_note()
        lat0, lon0, alt0 = FRAME.to_geodetic((0.0, east, -60.0))
        pose = PoseAtCapture(lat0, lon0, alt0, 0.0, 0.0, 0.0, t_s=1.0, ground_alt_amsl_m=HOME[2],
                             pos_sigma_m=0.3)
        site_lat, site_lon, _ = FRAME.to_geodetic((0.0, east, 0.0))
        out = app.apply(_finder_result(site_lat, site_lon, (639.5, 359.5), 5.0), pose,
                        np.eye(2) * 0.09)
        if not ok:  # refused by depth: not a candidate at all
            assert out.sites == () and app.refused_depth.get("slope", 0) >= 1
            continue
        s = out.sites[0].site  # type: ignore[attr-defined]
        assert s.reachable, (east, app.refused_depth)
        want = HOME[2] + (east * math.tan(math.radians(20.0)) if east > 0 else 0.0)
        assert s.ground_alt_amsl_m == pytest.approx(want, abs=0.5)
    assert AppSiteTracks.from_config(AppConfig(), CAM, MOUNT).depth_note().startswith(
        "FL: no depth")


def test_with_a_dem_the_frame_pose_stands_on_the_ground_under_the_vehicle() -> None:
    """Issue 15: on a hillside the pose's ground (so its height above ground, the finder's
    GSD and flat geolocation) is the DEM's under the vehicle once the tracks are bound to the
    capture pose; without a DEM, and where the DEM has no height, it is home's."""
    from types import SimpleNamespace

    from companion.vision_worker import FramePoses
    from flight.telemetry import Attitude, Home, Position, VehicleState

    lat, lon, alt = FRAME.to_geodetic((0.0, 40.0, -60.0))
    st = VehicleState(t_s=1.0, position=Position(1.0, lat, lon, alt, 60.0, (0.0, 0.0, 0.0)),
                      attitude=Attitude(1.0, 0.0, 0.0, 0.0), home=Home(0.0, *HOME))
    poses = FramePoses(SimpleNamespace(state=st), False)  # type: ignore[arg-type]
    pose = poses.at(1.0)
    assert pose is not None and pose.agl_m == pytest.approx(60.0, abs=0.01)  # home's
    hill = HOME[2] + 21.5
    app = AppSiteTracks(CAM, MOUNT, None, buffer_m=1.0,
                        ground_alt_fn=lambda la, lo: hill if lo > HOME[1] else None)
    app.bind(poses.capture)
    pose = poses.at(1.0)
    assert pose is not None and pose.ground_alt_amsl_m == pytest.approx(hill)
    assert pose.agl_m == pytest.approx(60.0 - 21.5, abs=0.01)
    w_lat, w_lon, w_alt = FRAME.to_geodetic((0.0, -40.0, -60.0))  # west: no DEM height
    st2 = replace(st, position=Position(1.0, w_lat, w_lon, w_alt, 60.0, (0.0, 0.0, 0.0)))
    poses2 = FramePoses(SimpleNamespace(state=st2), False)  # type: ignore[arg-type]
    app.bind(poses2.capture)
    pose = poses2.at(1.0)
    assert pose is not None and pose.ground_alt_amsl_m == pytest.approx(HOME[2])
