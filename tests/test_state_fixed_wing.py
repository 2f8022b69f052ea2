"""flight.state: the fixed-wing telemetry added for issue 17 (WIND, WIND_COV, ESC rpm, EFI, RPM)
decoded into SI fields, bad values refused."""

from __future__ import annotations

import math

import pytest

from flight.link import mavlink
from flight.state import StateTracker

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def decode(msg):
    msg.pack(MAV)  # sets the header (srcSystem) like a received message
    return msg


def test_wind_ardupilot_direction_is_where_it_comes_from() -> None:
    tr = StateTracker()
    assert tr.update(decode(MAV.wind_encode(-90.0, 8.0, 0.5)), 1.0)
    w = tr.state.wind
    assert w is not None and w.source == "WIND"
    assert (w.from_deg, w.speed_mps, w.speed_down_mps) == (270.0, 8.0, -0.5)
    n, e = w.vel_ne_mps  # from the west: the air moves east
    assert n == pytest.approx(0.0, abs=1e-9) and e == pytest.approx(8.0)


def test_wind_cov_px4_vector_to_from_direction() -> None:
    tr = StateTracker()
    # air moving north-east at 3/4 m/s -> comes from the south-west
    tr.update(decode(MAV.wind_cov_encode(0, 3.0, 4.0, 0.0, 0, 0, 0, 0, 0)), 2.0)
    w = tr.state.wind
    assert w is not None and w.speed_mps == pytest.approx(5.0)
    assert w.from_deg == pytest.approx(math.degrees(math.atan2(-4.0, -3.0)) % 360)
    assert w.vel_ne_mps == pytest.approx((3.0, 4.0))


def test_rpm_sources_and_bad_values() -> None:
    tr = StateTracker()
    esc = MAV.esc_telemetry_1_to_4_encode([0] * 4, [0] * 4, [0] * 4, [0] * 4, [0, 0, 3549, 0],
                                          [0] * 4)
    tr.update(decode(esc), 1.0)
    assert tr.state.esc_rpm is not None and tr.state.esc_rpm.rpm == (0.0, 0.0, 3549.0, 0.0)
    tr.update(decode(MAV.rpm_encode(5200.0, -1.0)), 1.1)  # -1 = second sensor unhealthy
    assert tr.state.engine_rpm is not None and tr.state.engine_rpm.rpm == (5200.0, 0.0)
    before = tr.invalid_values
    tr.update(decode(MAV.wind_encode(0.0, float("nan"), 0.0)), 1.2)
    assert tr.invalid_values == before + 1 and tr.state.wind is None
