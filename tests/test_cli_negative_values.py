"""Coordinate options take a negative first value as users type it (``--pose -35.3,…``, not
only ``--pose=-35.3,…``): one test per option, each checking the parsed or computed numbers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.cli import build_parser, main
from flight.camera import CameraIntrinsics, save_calibration
from flight.geodesy import LocalFrame

CAM = CameraIntrinsics(900.0, 900.0, 639.5, 479.5, 1280, 960, (0.0, 0.0, 0.0, 0.0, 0.0))
CMAC = "-35.363261,149.165230,584"  # ArduPilot's SITL home, south and east
WEST = "-34.603722,-58.381592,25"  # Buenos Aires: south and west


@pytest.fixture()
def cam_yaml(tmp_path: Path) -> Path:
    p = tmp_path / "cam.yaml"
    save_calibration(p, CAM)
    return p


def _geolocate(cam: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> dict:  # type: ignore[type-arg]
    rc = main(["geolocate", "--camera", str(cam), "--agl-m", "30", "--json", *extra])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)  # type: ignore[no-any-return]


def _ne_m(out: dict, home: str = CMAC) -> tuple[float, float]:  # type: ignore[type-arg]
    lat0, lon0, alt0 = (float(v) for v in home.split(","))
    ned = LocalFrame(lat0, lon0, alt0).to_ned(out["lat_deg"], out["lon_deg"], out["alt_amsl_m"])
    return float(ned[0]), float(ned[1])


def test_pose_negative_latitude_and_longitude(cam_yaml: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = _geolocate(cam_yaml, capsys, "--pose", "-34.603722,-58.381592,55,0,0,0",
                     "--px", "639.5,479.5")
    assert out["lat_deg"] == pytest.approx(-34.603722, abs=1e-9)  # nadir: under the vehicle
    assert out["lon_deg"] == pytest.approx(-58.381592, abs=1e-9)


def test_pose_negative_roll_first_angle_and_equals_form_agree(
        cam_yaml: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spaced = _geolocate(cam_yaml, capsys, "--pose", "-35.363261,149.16523,614,-10,0,0",
                        "--px", "639.5,479.5")
    equals = _geolocate(cam_yaml, capsys, "--pose=-35.363261,149.16523,614,-10,0,0",
                        "--px=639.5,479.5")
    assert spaced == equals
    assert spaced["lat_deg"] < -35.0


def test_mount_negative_pitch(cam_yaml: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fwd = _geolocate(cam_yaml, capsys, "--pose", CMAC + ",0,0,0",
                     "--mount", "0,30,0", "--px", "639.5,479.5")
    back = _geolocate(cam_yaml, capsys, "--pose", CMAC + ",0,0,0", "--mount", "-0,-30,0",
                      "--px", "639.5,479.5")
    # nose north, camera pitched 30 deg forward / back: 30 m * tan 30 = 17.32 m north / south
    assert _ne_m(fwd)[0] == pytest.approx(17.32, abs=0.01)
    assert _ne_m(back)[0] == pytest.approx(-17.32, abs=0.01)


def test_px_negative_column(cam_yaml: Path, capsys: pytest.CaptureFixture[str]) -> None:
    centre = _geolocate(cam_yaml, capsys, "--pose", CMAC + ",0,0,0", "--px", "639.5,479.5")
    edge = _geolocate(cam_yaml, capsys, "--pose", CMAC + ",0,0,0", "--px", "-0.4,479.5")
    assert _ne_m(centre) == pytest.approx((0.0, 0.0), abs=1e-6)
    # left edge of the first pixel column, 639.9 px left of the principal point at f = 900 px
    assert _ne_m(edge)[1] == pytest.approx(-30.0 * 639.9 / 900.0, abs=0.01)
    rc = main(["geolocate", "--camera", str(cam_yaml), "--agl-m", "30", "--json", "--pose",
               CMAC + ",0,0,0", "--px", "-260.5,479.5"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and out["reason"] == "pixel (-260.5, 479.5) outside the 1280x960 image"


def test_sim_home_negative_latitude() -> None:
    args = build_parser().parse_args(["sim", "--home", CMAC, "--speedup", "0"])
    assert args.home == CMAC and args.speedup == 0.0


def test_sim_home_runs(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "--home", WEST, "--mavlink", "udpout://127.0.0.1:9", "--speedup", "0",
               "--duration", "1"])
    assert rc == 0, capsys.readouterr().err
    assert "done t=1.0" in capsys.readouterr().out


def test_make_world_origin_negative(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sitl.world import load_world

    rc = main(["make-world", "--out", str(tmp_path / "w"), "--origin", WEST, "--size-m", "20,20",
               "--m-per-px", "0.5"])
    assert rc == 0, capsys.readouterr().err
    w = load_world(tmp_path / "w")
    assert (w.origin_lat_deg, w.origin_lon_deg, w.ground_alt_amsl_m) == (-34.603722, -58.381592,
                                                                         25.0)


@pytest.mark.parametrize("argv,want", [
    (["make-world", "--out", "x", "--size-m", "-10,20"], "size_m must be in [10, 5000]"),  # a range error, not
    (["geolocate", "--camera", "c", "--pose", "-35,149", "--px", "1,1"], "--pose wants 6"),
])
def test_negative_values_reach_their_own_checks(argv: list[str], want: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    # ... argparse's "expected one argument": the value got to the option's own validation
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = int(e.code or 0)
    err = capsys.readouterr().err
    assert rc == 2 and want in err and "expected one argument" not in err


def test_single_negative_numbers_still_parse() -> None:
    args = build_parser().parse_args(["geolocate", "--camera", "c", "--pose", CMAC + ",0,0,0",
                                      "--px", "1,1", "--ground-alt-m", "-5.5"])
    assert args.ground_alt_m == -5.5 and args.pose[:2] == [-35.363261, 149.16523]


def test_unknown_option_is_still_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["sim", "--hom", CMAC, "--bogus"])
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err
