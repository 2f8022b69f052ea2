"""`forcedland geolocate` and `forcedland calibrate-mount` end to end (in-process)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from flight.camera import CameraIntrinsics, Mount, save_calibration
from flight.geodesy import LocalFrame
from flight.geometry import AglGround, CameraPose, intersect_pixel_ned, project_to_pixel

CAM = CameraIntrinsics(900.0, 900.0, 639.5, 479.5, 1280, 960, (-0.08, 0.02, 0.0, 0.0, 0.0))


@pytest.fixture()
def cam_yaml(tmp_path: Path) -> Path:
    p = tmp_path / "cam.yaml"
    save_calibration(p, CAM)
    return p


def test_geolocate_json_nadir(cam_yaml: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["geolocate", "--camera", str(cam_yaml), "--pose", "47.3977,8.5456,530,0,0,0",
               "--ground-alt-m", "500", "--px", "639.5,479.5", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["valid"]
    assert out["lat_deg"] == pytest.approx(47.3977, abs=1e-9)
    assert out["lon_deg"] == pytest.approx(8.5456, abs=1e-9)
    assert out["gsd_m"] == pytest.approx(30.0 / 900.0, rel=1e-4)
    e = out["ellipse_95_m"]
    # default sigmas: 1.5 m horizontal GPS, 0.5 deg tilt x 30 m, 1 px x GSD -> circular
    s2 = 1.5**2 + (30.0 * math.radians(0.5)) ** 2 + (30.0 / 900.0) ** 2
    assert e["semi_major_m"] == pytest.approx(math.sqrt(5.991464547 * s2), rel=1e-3)
    assert e["semi_minor_m"] == pytest.approx(e["semi_major_m"], rel=1e-3)


def test_geolocate_text_mount_and_errors(cam_yaml: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["geolocate", "--camera", str(cam_yaml), "--pose", "47.3977,8.5456,530,0,0,90",
               "--mount", "0,30,0", "--agl-m", "30", "--px", "639.5,479.5"])
    out = capsys.readouterr().out
    assert rc == 0 and "GSD" in out and "95% ellipse" in out
    assert "E +17.32 m" in out  # nose east, camera pitched 30 deg forward: 30 tan 30 east
    rc = main(["geolocate", "--camera", str(cam_yaml), "--pose", "47.3977,8.5456,530,0,0,0",
               "--mount", "0,90,0", "--ground-alt-m", "500", "--px", "639.5,100", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and not out["valid"] and "horizon" in out["reason"]
    rc = main(["geolocate", "--camera", str(cam_yaml.parent / "nope.yaml"), "--pose",
               "47,8,530,0,0,0", "--ground-alt-m", "500", "--px", "1,1"])
    assert rc == 2 and "not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["geolocate", "--camera", str(cam_yaml), "--pose", "47,8,nan,0,0,0",
              "--ground-alt-m", "500", "--px", "1,1"])


def test_calibrate_mount_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(3)
    cam = CameraIntrinsics.from_fov(4000, 3000, 80.0)
    cam_path = tmp_path / "cam12.json"
    save_calibration(cam_path, cam)
    mount = Mount(math.radians(1.0), math.radians(-2.0), math.radians(0.5))
    frame = LocalFrame(47.3977, 8.5456, 500.0)
    rows = ["frame,x_px,y_px,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg"]
    for i in range(2):
        lat, lon, alt = frame.to_geodetic([4.0 * i, 0.0, -20.0])
        pose = CameraPose(lat, lon, alt, 0.01, -0.02, 0.5 * i)
        for u in np.linspace(0.1, 0.9, 3):
            for v in np.linspace(0.1, 0.9, 3):
                fr, p, _ = intersect_pixel_ned(cam, mount, pose, (u * 4000, v * 3000), AglGround(20.0))
                glat, glon, galt = fr.to_geodetic(p)
                galt += rng.uniform(0, 2)
                x, y = project_to_pixel(cam, mount, pose, glat, glon, galt)
                rows.append(f"f{i},{x + rng.normal(0, 0.3):.3f},{y + rng.normal(0, 0.3):.3f},"
                            f"{glat:.10f},{glon:.10f},{galt:.4f},{math.degrees(0.01)},"
                            f"{math.degrees(-0.02)},{math.degrees(0.5 * i)}")
    csv_path = tmp_path / "gcps.csv"
    csv_path.write_text("\n".join(rows) + "\n")
    rc = main(["calibrate-mount", str(csv_path), "--camera", str(cam_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["frames"] == 2
    assert out["mount_deg"]["roll"] == pytest.approx(1.0, abs=0.05)
    assert out["mount_deg"]["pitch"] == pytest.approx(-2.0, abs=0.05)
    assert out["mount_deg"]["yaw"] == pytest.approx(0.5, abs=0.05)
    csv_path.write_text("\n".join(rows[:4]) + "\n")  # 3 points in frame f0
    rc = main(["calibrate-mount", str(csv_path), "--camera", str(cam_path)])
    assert rc == 2 and "at least 4" in capsys.readouterr().err
