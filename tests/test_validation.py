"""flight.validation.check_range: the one range check every parameter dataclass uses."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from companion.controllability import ControllabilityParams
from flight.adapters.base import AdapterBase
from flight.camera import CameraIntrinsics
from flight.fusion import FusionParams
from flight.geodesy import LocalFrame
from flight.posebuffer import PoseBufferParams
from flight.validation import check_range
from sitl.camera import SensorParams


def test_closed_and_open_lower_bound() -> None:
    check_range("x", 0.0, 0.0, 1.0)
    check_range("x", 1.0, 0.0, 1.0)
    check_range("x", 1e-9, 0.0, 1.0, lo_open=True)
    with pytest.raises(ValueError, match=r"x: want a value in \(0.0, 1.0\], got 0.0"):
        check_range("x", 0.0, 0.0, 1.0, lo_open=True)
    with pytest.raises(ValueError, match=r"x: want a value in \[0.0, 1.0\], got 1.5"):
        check_range("x", 1.5, 0.0, 1.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, True, "1", None])
def test_non_numbers_are_refused(bad: object) -> None:
    with pytest.raises(ValueError, match="x: want a"):
        check_range("x", bad, -10.0, 10.0, lo_open=True)  # type: ignore[arg-type]


def test_open_upper_bound() -> None:
    check_range("p", 0.999, 0.5, 1.0, lo_open=True, hi_open=True)
    with pytest.raises(ValueError, match=r"p: want a value in \(0.5, 1.0\), got 1.0"):
        check_range("p", 1.0, 0.5, 1.0, lo_open=True, hi_open=True)
    with pytest.raises(ValueError, match=r"p: want a value in \[0, 1\), got 1"):
        check_range("p", 1, 0, 1, hi_open=True)


def _bad_target() -> None:
    AdapterBase._check_target(None, 47.0, 8.0, 20000.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(("want", "make"), [
    (r"FusionParams.gate_probability: want a value in \(0.5, 1.0\), got 1.0",
     lambda: FusionParams(gate_probability=1.0)),
    (r"FusionParams.gps_tau_s: want a value in \(0.0, 3600.0\], got 0.0",
     lambda: FusionParams(gps_tau_s=0.0)),
    (r"FusionParams.max_consecutive_gps_rejects: want a value in \[1, 1000\], got 0",
     lambda: FusionParams(max_consecutive_gps_rejects=0)),
    (r"alt_amsl_m: want a value in \[-500, 10000\], got 20000.0", _bad_target),
    (r"ControllabilityParams.max_tilt_deg: want a value in \[10, 90\], got 5",
     lambda: ControllabilityParams(max_tilt_deg=5)),
    (r"SensorParams.gain: want a value in \[0, 4\], got nan", lambda: SensorParams(gain=math.nan)),
    (r"SensorParams.sky_bgr\[2\]: want a value in \[0, 255\], got 300",
     lambda: SensorParams(sky_bgr=(0, 0, 300))),
    (r"PoseBufferParams.max_gap_s: want a value in \(0.0, 10.0\], got 0.0",
     lambda: PoseBufferParams(max_gap_s=0.0)),
    (r"LocalFrame.lat0_deg: want a value in \[-90.0, 90.0\], got 91.0",
     lambda: LocalFrame(91.0, 0.0, 0.0)),
    (r"hfov_deg: want a value in \(0.0, 180.0\), got 180.0",
     lambda: CameraIntrinsics.from_fov(640, 480, 180.0)),
])
def test_parameter_checks_go_through_check_range(want: str, make: Callable[[], object]) -> None:
    """The checks once hand-rolled in fusion, the adapters, sitl/camera, controllability, the
    pose buffer, geodesy and the camera model now raise in check_range's one form."""
    with pytest.raises(ValueError, match=want):
        make()
