"""companion.glide: exact tiny cases of the glide reach (still air, wind shift, turns)."""

from __future__ import annotations

import math

import pytest

from companion.glide import (
    GlideParams,
    GlideState,
    footprint,
    glide_state_from,
    ground_speed_mps,
    height_needed_m,
    reach_margin_m,
    turn,
    usable_height_m,
    wind_estimate,
)
from flight.telemetry import Attitude, Position, VehicleState, Wind

P = GlideParams(best_glide_mps=10.0, glide_ratio=5.0, bank_deg=45.0, reserve_m=0.0,
                n_vertices=8)


def gs(h: float = 100.0, wind=(0.0, 0.0), hdg: float = 0.0, v: float = 10.0) -> GlideState:
    return GlideState(0.0, (0.0, 0.0), h, v, hdg, wind)


def test_sink_and_turn_numbers() -> None:
    assert P.sink_mps == pytest.approx(2.0)
    r = 100.0 / 9.80665
    assert P.turn_radius_m == pytest.approx(r)
    tr = turn(0.0, 90.0, P)
    assert tr.angle_deg == 90.0
    assert tr.time_s == pytest.approx(math.pi / 2 * r / 10.0)
    assert tr.height_m == pytest.approx(tr.time_s * 2.0 / math.cos(math.pi / 4) ** 1.5)
    assert tr.offset_ne_m == pytest.approx((r, r))  # quarter circle to the right
    left = turn(0.0, -90.0, P)
    assert left.angle_deg == -90.0 and left.offset_ne_m == pytest.approx((r, -r))
    windy = turn(0.0, 90.0, P, (3.0, 0.0))
    assert windy.offset_ne_m == pytest.approx((r + 3.0 * tr.time_s, r))


def test_still_air_footprint_straight_ahead_and_shrinking() -> None:
    fp = footprint(gs(100.0), P)
    assert fp.radius_still_m == pytest.approx(500.0)
    assert fp.vertices_ne_m[0] == pytest.approx((500.0, 0.0))  # course 0 = no turn
    assert fp.contains((450.0, 0.0)) and not fp.contains((520.0, 0.0))
    # behind: the 180° turn costs height and moves it sideways; less than 500 m back
    back = fp.vertices_ne_m[4]
    assert -500.0 < back[0] < -400.0
    small = footprint(gs(50.0), P)
    assert small.vertices_ne_m[0] == pytest.approx((250.0, 0.0))


def test_wind_shifts_the_disc_downwind_exactly() -> None:
    w = (4.0, 3.0)  # air moving north-east at 5 m/s
    st = gs(100.0, w)
    t = 100.0 / 2.0  # glide time, s
    for course in range(0, 360, 30):
        c = math.radians(course)
        pt = (w[0] * t + 500.0 * math.cos(c), w[1] * t + 500.0 * math.sin(c))
        assert height_needed_m(st, pt, P, with_turn=False) == pytest.approx(100.0)
    fp = footprint(st, P)
    assert fp.drift_ne_m == pytest.approx((200.0, 150.0))
    # straight ahead (north): ground speed 4 + sqrt(100 - 9) over 50 s
    assert fp.vertices_ne_m[0][0] == pytest.approx((4 + math.sqrt(91)) * 50, rel=0.02)


def test_ground_speed_wind_triangle_and_no_progress() -> None:
    assert ground_speed_mps(0.0, (-5.0, 0.0), 10.0) == pytest.approx(5.0)  # headwind
    assert ground_speed_mps(90.0, (0.0, 0.0), 10.0) == pytest.approx(10.0)
    assert ground_speed_mps(0.0, (0.0, 6.0), 10.0) == pytest.approx(8.0)  # crosswind
    assert ground_speed_mps(0.0, (0.0, 12.0), 10.0) == 0.0
    # a gale stronger than the airspeed is clamped to 0.95 of it: 0.5 m/s progress upwind
    fp = footprint(gs(100.0, (-20.0, 0.0)), P)
    assert fp.drift_ne_m == pytest.approx((-475.0, 0.0))
    assert max(v[0] for v in fp.vertices_ne_m) == pytest.approx(25.0)


def test_reserve_speed_excess_and_margin() -> None:
    p = GlideParams(best_glide_mps=10.0, glide_ratio=5.0, bank_deg=45.0, reserve_m=20.0,
                    speed_excess_frac=1.0)
    st = gs(100.0, v=10.0)
    assert usable_height_m(st, p) == pytest.approx(80.0)
    fast = gs(100.0, v=20.0)
    assert usable_height_m(fast, p) == pytest.approx(80.0 + 300.0 / (2 * 9.80665))
    assert reach_margin_m(st, (300.0, 0.0), p) == pytest.approx(80.0 - 60.0)
    assert reach_margin_m(st, (500.0, 0.0), p) == pytest.approx(-20.0)
    half = GlideParams(best_glide_mps=10.0, glide_ratio=5.0, reserve_m=20.0, speed_excess_frac=0.5)
    assert usable_height_m(fast, half) == pytest.approx(80.0 + 150.0 / (2 * 9.80665))
    assert usable_height_m(fast, GlideParams(best_glide_mps=10.0, reserve_m=20.0)) == 80.0


def test_params_refuse_bad_values() -> None:
    with pytest.raises(ValueError, match="GlideParams.glide_ratio"):
        GlideParams(glide_ratio=0.5)
    with pytest.raises(ValueError, match="GlideParams.bank_deg"):
        GlideParams(bank_deg=float("inf"))


def test_wind_from_telemetry_and_state() -> None:
    pos = Position(1.0, -35.0, 149.0, 734.0, 150.0, (0.0, 15.0, 0.0))
    att = Attitude(1.0, 0.0, 0.0, math.radians(90.0))
    st = VehicleState(t_s=1.0, position=pos, attitude=att, airspeed_mps=12.0)
    assert wind_estimate(st) == pytest.approx((0.0, 3.0))  # 3 m/s tailwind from the west
    st2 = VehicleState(t_s=1.0, position=pos, attitude=att, airspeed_mps=12.0,
                       wind=Wind(1.0, 270.0, 8.0))
    assert wind_estimate(st2) == pytest.approx((0.0, 8.0))
    g = glide_state_from(st2, (10.0, 20.0), 584.0)
    assert g is not None
    assert (g.height_agl_m, g.heading_deg, g.pos_ne_m) == (150.0, 90.0, (10.0, 20.0))
    assert glide_state_from(VehicleState(t_s=0.0), (0.0, 0.0), 0.0) is None


def test_speed_to_fly_from_the_polar() -> None:
    p = GlideParams(best_glide_mps=11.0, glide_ratio=4.7, polar_a=0.00148, polar_b=4.08)
    fast = p.at_airspeed(16.0)
    assert fast.best_glide_mps == 16.0
    assert fast.glide_ratio == pytest.approx(16.0 / (0.00148 * 16 ** 3 + 4.08 / 16))
    with pytest.raises(ValueError, match="no polar"):
        GlideParams().at_airspeed(14.0)
