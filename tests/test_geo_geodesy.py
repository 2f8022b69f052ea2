"""WGS84 <-> local NED (pymap3d) and calibration-file / gimbal helpers of flight.camera."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.camera import (
    CalibrationError,
    CameraIntrinsics,
    euler_zyx_from_rot,
    load_calibration,
    mount_from_gimbal_quat_wxyz,
    rot_from_quat_wxyz,
    rot_zyx,
    save_calibration,
)
from flight.errors import TelemetryInvalid
from flight.geodesy import FlatEarthFrame, LocalFrame, distance_m, horizontal_m, offset_latlon


@settings(max_examples=200, deadline=None)
@given(lat0=st.floats(-85.0, 85.0), lon0=st.floats(-180.0, 180.0), alt0=st.floats(-400.0, 9000.0),
       n=st.floats(-20000.0, 20000.0), e=st.floats(-20000.0, 20000.0), d=st.floats(-5000.0, 1000.0))
def test_ned_geodetic_round_trip_below_1mm(lat0: float, lon0: float, alt0: float, n: float,
                                            e: float, d: float) -> None:
    f = LocalFrame(lat0, lon0, alt0)
    back = f.to_ned(*f.to_geodetic([n, e, d]))
    assert np.linalg.norm(back - [n, e, d]) < 1e-3


def test_known_offsets_and_vectorised_forms() -> None:
    f = LocalFrame(0.0, 0.0, 0.0)
    # 1e-3 deg of latitude at the equator: 110.574 m along the meridian (WGS84)
    p = f.to_ned(0.001, 0.0, 0.0)
    assert p[0] == pytest.approx(110.574, abs=2e-3) and p[1] == pytest.approx(0.0, abs=1e-9)
    # 1e-3 deg of longitude at the equator: a * pi / 180 * 1e-3 = 111.3195 m
    assert f.to_ned(0.0, 0.001, 0.0)[1] == pytest.approx(6378137.0 * math.pi / 180 * 1e-3, abs=1e-3)
    many = f.to_ned_many([0.001, 0.0], [0.0, 0.001], [0.0, 10.0])
    assert many[1, 2] == pytest.approx(-10.0, abs=1e-3)
    back = f.to_geodetic_many(many)
    assert back[0] == pytest.approx([0.001, 0.0, 0.0], abs=1e-9)


def test_curvature_drop_matches_pymap3d() -> None:
    f = LocalFrame(47.0, 8.0, 500.0)
    for n, e in [(100.0, 0.0), (0.0, 300.0), (-200.0, 250.0)]:
        lat, lon, _ = f.to_geodetic([n, e, 0.0])
        surf = f.to_ned(lat, lon, 500.0)
        assert surf[2] == pytest.approx(f.curvature_drop_m(surf[0], surf[1]), abs=1e-6)


def test_non_finite_is_typed() -> None:
    f = LocalFrame(47.0, 8.0, 500.0)
    with pytest.raises(TelemetryInvalid):
        f.to_ned(math.nan, 8.0, 0.0)
    with pytest.raises(TelemetryInvalid):
        f.to_geodetic([0.0, math.inf, 0.0])
    with pytest.raises(ValueError, match="lat0_deg"):
        LocalFrame(91.0, 0.0, 0.0)


@pytest.mark.parametrize(("range_m", "worst_m"), [(100.0, 1.0e-3), (300.0, 9.0e-3), (1000.0, 0.1)])
def test_flat_earth_frame_wgs84_radii_against_the_ellipsoid(range_m: float, worst_m: float) -> None:
    """Equirectangular with WGS84 radii at lat0: error quadratic in the distance (measured
    0.94 mm at 100 m, 8.5 mm at 300 m, 9.4 cm at 1 km, lat 47, 16 bearings)."""
    exact, flat = LocalFrame(47.0, 8.0, 0.0), FlatEarthFrame(47.0, 8.0, 0.0)
    errs = []
    for k in range(16):
        b = math.radians(22.5 * k)
        n, e = range_m * math.cos(b), range_m * math.sin(b)
        lat, lon, alt = exact.to_geodetic([n, e, 0.0])
        fn, fe, _ = flat.to_ned(lat, lon, alt)
        errs.append(math.hypot(fn - n, fe - e))
        assert flat.to_geodetic(fn, fe, 0.0)[:2] == pytest.approx((lat, lon), abs=1e-12)
    assert worst_m / 2 < max(errs) < worst_m
    la, lo = flat.from_ne_many(*flat.to_ne_many(np.array([47.001, 46.999]), np.array([8.0, 8.002])))
    assert la == pytest.approx([47.001, 46.999], abs=1e-12) and lo == pytest.approx([8.0, 8.002])


def test_flat_earth_frame_as_the_firmware_converts() -> None:
    ap = FlatEarthFrame(-35.363261, 149.165230, 584.0, radius_m=6378100.0)
    lat, lon, alt = ap.to_geodetic(40.0, -25.0, -30.0)
    assert ap.to_ned(lat, lon, alt) == pytest.approx((40.0, -25.0, -30.0), abs=1e-6)
    assert alt == pytest.approx(614.0) and ap.alt0 == 584.0
    # ArduPilot's own scaling: 40 m north of CMAC home is -35.3629017 (nominal.tlog target)
    assert ap.to_geodetic(40.0, 0.0, 0.0)[0] == pytest.approx(-35.3629017, abs=1e-7)
    # 1e-4 deg of latitude: r * pi / 180 * 1e-4 on each firmware's sphere
    px4 = FlatEarthFrame(47.397743, 8.545594, 489.0, radius_m=6371000.0)
    assert px4.to_ned(47.397843, 8.545594, 489.0)[0] == pytest.approx(6371000.0 * math.pi / 180 * 1e-4)
    with pytest.raises(ValueError, match="radius_m"):
        FlatEarthFrame(0.0, 0.0, 0.0, radius_m=6378.1)
    with pytest.raises(ValueError, match="lat0_deg"):
        FlatEarthFrame(-91.0, 0.0, 0.0)


def test_horizontal_distance_and_offset() -> None:
    # 1e-3 deg of latitude at 47 deg: M * pi / 180 * 1e-3 = 111.171 m (WGS84 meridian radius)
    assert horizontal_m(47.0, 8.0, 47.001, 8.0) == pytest.approx(111.1709, abs=1e-3)
    assert distance_m is horizontal_m
    la, lo = offset_latlon(47.0, 8.0, 30.0, -40.0)
    assert horizontal_m(47.0, 8.0, la, lo) == pytest.approx(50.0, abs=1e-6)
    n = LocalFrame(47.0, 8.0, 0.0).to_ned(la, lo, 0.0)
    assert n[:2] == pytest.approx([30.0, -40.0], abs=1e-3)


def test_one_distance_kernel_everywhere() -> None:
    """The adapters and the decision core use flight.geodesy's functions, not copies."""
    import companion.statemachine as sm
    import flight.adapters as fa
    import flight.adapters.base as base
    import sitl.camera
    import sitl.sim

    assert sm.horizontal_m is horizontal_m and sm.offset_latlon is offset_latlon
    assert base.distance_m is horizontal_m and fa.distance_m is horizontal_m
    assert isinstance(sitl.sim.Simulator().frame, FlatEarthFrame)
    assert not hasattr(sitl.sim, "LocalFrame")
    assert not hasattr(sitl.camera, "pymap3d")  # the synthetic camera's pose: LocalFrame


CAM = CameraIntrinsics(812.5, 809.25, 322.1, 241.7, 640, 480, (-0.12, 0.031, 1e-4, -2e-4, 0.002))


@pytest.mark.parametrize("suffix", [".yaml", ".json", ".xml"])
def test_calibration_round_trip(tmp_path: Path, suffix: str) -> None:
    p = tmp_path / f"cam{suffix}"
    save_calibration(p, CAM)
    assert load_calibration(p) == CAM


def test_calibration_file_written_by_hand(tmp_path: Path) -> None:
    p = tmp_path / "cam.json"
    p.write_text(json.dumps({
        "image_width": 1280, "image_height": 720,
        "camera_matrix": {"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d",
                          "data": [1000.0, 0, 640.0, 0, 1001.0, 360.0, 0, 0, 1]},
        "distortion_coefficients": {"type_id": "opencv-matrix", "rows": 1, "cols": 4, "dt": "d",
                                    "data": [0.1, -0.2, 0.0, 0.0]},
    }))
    cam = load_calibration(p)
    assert (cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px) == (1000.0, 1001.0, 640.0, 360.0)
    assert cam.dist == (0.1, -0.2, 0.0, 0.0) and (cam.width_px, cam.height_px) == (1280, 720)


def test_calibration_errors(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "missing.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n")
    with pytest.raises(CalibrationError, match="camera_matrix"):
        load_calibration(p)
    p.write_text("%YAML:1.0\n---\nimage_width: 640\ncamera_matrix: !!opencv-matrix\n"
                 "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]\n")
    with pytest.raises(CalibrationError, match="image_height"):
        load_calibration(p)


def test_quaternion_helpers() -> None:
    r = rot_zyx(0.1, -0.2, 0.3)
    assert euler_zyx_from_rot(r) == pytest.approx((0.1, -0.2, 0.3))
    h = 0.25
    np.testing.assert_allclose(rot_from_quat_wxyz((2 * math.cos(h), 0, 0, 2 * math.sin(h))),
                               rot_zyx(0, 0, 0.5), atol=1e-12)
    for bad in [(0, 0, 0, 0), (math.nan, 0, 0, 1), (1e-9, 0, 0, 0)]:
        with pytest.raises(TelemetryInvalid):
            rot_from_quat_wxyz(bad)


def test_gimbal_quaternion_earth_frame() -> None:
    # gimbal pitched -90 (nadir) in the earth frame; vehicle yawed 30 deg: in the body frame
    # the camera must be yawed -30 deg about the (vertical) optical axis
    h = math.radians(-90.0) / 2
    q_pitch = (math.cos(h), 0.0, math.sin(h), 0.0)
    m = mount_from_gimbal_quat_wxyz(q_pitch, earth_frame=True, vehicle_yaw_rad=math.radians(30))
    assert m.yaw_rad == pytest.approx(math.radians(-30.0), abs=1e-9)
    assert m.pitch_rad == pytest.approx(0.0, abs=1e-9) and m.roll_rad == pytest.approx(0.0, abs=1e-9)
