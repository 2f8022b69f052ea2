"""companion.glide_plan: strip direction into the wind, refusals, tangent geometry, the
energy match of the approach (height at T = what the final needs), ranking and fallbacks."""

from __future__ import annotations

import math

import pytest

from companion.glide import GlideParams, GlideState, ground_speed_mps
from companion.glide_plan import (
    Landing,
    StripParams,
    StripSite,
    _arc_time_s,
    _tangent_entry,
    choose,
    exit_excess_m,
    landing_for,
    loiter_exit_now,
    plan_approach,
    rank_strips,
    straight_ahead,
    to_glide_approach,
)

GP = GlideParams(best_glide_mps=12.0, glide_ratio=4.5, bank_deg=30.0, reserve_m=0.0)
SP = StripParams()


def site(sid: str = "s", centre=(0.0, 0.0), axis: float = 0.0, length: float = 100.0,
         width: float = 20.0, risk: float = 0.0) -> StripSite:
    return StripSite(sid, centre, axis, length, width, risk)


def state(pos=(-500.0, 250.0), h: float = 150.0, hdg: float = 180.0, wind=(0.0, 0.0)) -> GlideState:
    return GlideState(0.0, pos, h, 12.0, hdg, wind)


def test_landing_direction_into_the_wind_and_aim_point() -> None:
    ld = landing_for(site(axis=180.0), (-5.0, 0.0), SP)  # air moving south: wind from north
    assert isinstance(ld, Landing)
    assert ld.heading_deg == 0.0 and ld.headwind_mps == pytest.approx(5.0)
    assert ld.crosswind_mps == pytest.approx(0.0)
    assert ld.near_end_ne_m == pytest.approx((-50.0, 0.0))
    assert ld.aim_ne_m == pytest.approx((-30.0, 0.0))


def test_strip_refusals_say_why() -> None:
    assert "crosswind 8.0 m/s > 6.0" in str(landing_for(site(axis=90.0), (-8.0, 0.0), SP))
    assert "long < 60 m" in str(landing_for(site(length=50.0), (0.0, 0.0), SP))
    assert "wide < 15 m" in str(landing_for(site(width=10.0), (0.0, 0.0), SP))


def test_tangent_entry_exact() -> None:
    e = _tangent_entry((2.0, 0.0), (0.0, 0.0), 1.0, cw=True)
    assert e == pytest.approx((0.5, math.sqrt(3) / 2))  # line from p0 along cw travel
    e2 = _tangent_entry((2.0, 0.0), (0.0, 0.0), 1.0, cw=False)
    assert e2 == pytest.approx((0.5, -math.sqrt(3) / 2))
    assert _tangent_entry((0.5, 0.0), (0.0, 0.0), 1.0, cw=True) is None


def test_arc_time_still_air_and_wind() -> None:
    assert _arc_time_s((0, 0), 80.0, 0.0, 2 * math.pi, True, (0.0, 0.0), 12.0) == pytest.approx(
        2 * math.pi * 80 / 12)
    windy = _arc_time_s((0, 0), 80.0, 0.0, 2 * math.pi, True, (5.0, 0.0), 12.0)
    assert windy > 2 * math.pi * 80 / 12  # a ground circle in wind takes longer


@pytest.mark.parametrize(("h", "wind"), [
    (150.0, (0.0, 0.0)), (250.0, (0.0, 0.0)), (400.0, (0.0, 0.0)), (300.0, (-6.0, 2.0)),
    (400.0, (-6.0, 2.0)), (800.0, (-6.0, 2.0))])
def test_plan_energy_matches_and_geometry_is_consistent(h: float, wind) -> None:
    gs = state(h=h, wind=wind, hdg=0.0)
    ld = landing_for(site(axis=0.0), wind, SP)
    assert isinstance(ld, Landing)
    pl = plan_approach(gs, ld, GP, SP)
    assert pl is not None and pl.feasible
    g_f = ground_speed_mps(ld.heading_deg, wind, GP.best_glide_mps) / GP.sink_mps
    # the height at T pays for the final, and little is left over (5-m final steps)
    assert pl.exit_height_m - pl.excess_m == pytest.approx(pl.final_m / g_f)
    assert -0.5 * SP.step_m / g_f <= pl.excess_m <= SP.step_m / g_f + 1e-6
    assert SP.final_min_m <= pl.final_m <= SP.final_max_m
    # T on the circle, centre beside the final: heading at T = landing heading
    c, t = pl.loiter_centre_ne_m, pl.tangent_ne_m
    assert pl.loiter_radius_m in SP.radii_m
    assert math.dist(c, t) == pytest.approx(pl.loiter_radius_m)
    u = (math.cos(math.radians(ld.heading_deg)), math.sin(math.radians(ld.heading_deg)))
    assert (c[0] - t[0]) * u[0] + (c[1] - t[1]) * u[1] == pytest.approx(0.0, abs=1e-6)
    assert (t[0] + pl.final_m * u[0], t[1] + pl.final_m * u[1]) == pytest.approx(pl.aim_ne_m)
    assert pl.loiter_alt_m >= pl.exit_height_m - SP.alt_tolerance_m
    assert pl.entry_height_m > pl.exit_height_m


def test_more_height_more_laps() -> None:
    ld = landing_for(site(), (0.0, 0.0), SP)
    assert isinstance(ld, Landing)
    sp1 = StripParams(n_radii=1)
    laps = [plan_approach(state(h=h), ld, GP, sp1).laps for h in (150.0, 600.0, 1200.0)]
    assert laps[0] < laps[1] < laps[2]


def test_out_of_reach_falls_back_to_straight_ahead() -> None:
    gs = state(pos=(3000.0, 0.0), h=100.0)
    ch = choose(gs, [site()], GP, SP)
    assert ch.plan is None and ch.ranked == ()
    assert "out of reach" in ch.refused[0]
    pl = plan_approach(gs, landing_for(site(), (0.0, 0.0), SP), GP, SP)
    assert pl is not None and pl.margin_m < -500.0  # ~3.2 km of glide needs ~700 m
    # 100 m at 12 m/s / 4.5: 450 m straight ahead (south)
    assert ch.straight_ahead_ne_m == pytest.approx((2550.0, 0.0))
    assert straight_ahead(state(pos=(0.0, 0.0), h=45.0, hdg=90.0, wind=(0.0, 3.0)), GP) == \
        pytest.approx((0.0, 45.0 / (12 / 4.5) * 15.0))


def test_ranking_risk_first_then_margin_then_headwind() -> None:
    gs = state(pos=(-300.0, 0.0), h=300.0, wind=(-4.0, 0.0))
    near_risky = site("near_risky", (-100.0, 100.0), risk=0.5)
    far_safe = site("far_safe", (0.0, 0.0), risk=0.0)
    far_safe_cross = site("far_safe_cross", (0.0, 300.0), axis=60.0, risk=0.0)
    plans, refused = rank_strips(gs, [near_risky, far_safe_cross, far_safe], GP, SP)
    assert [p.landing.site.site_id for p in plans] == ["far_safe", "far_safe_cross", "near_risky"]
    assert refused == []
    assert plans[0].landing.headwind_mps > plans[1].landing.headwind_mps


def test_params_refuse_bad_values() -> None:
    with pytest.raises(ValueError, match="StripParams.final_max_m"):
        StripParams(final_min_m=300.0, final_max_m=200.0)


def test_plan_to_mission_geodetic_and_heights_relative_to_home() -> None:
    from flight.geodesy import LocalFrame
    from flight.mission import glide_mission

    frame = LocalFrame(-35.363261, 149.165230, 584.0)
    ld = landing_for(site(), (0.0, 0.0), SP)
    pl = plan_approach(state(h=250.0, hdg=0.0), ld, GP, SP)
    ap = to_glide_approach(pl, frame, strip_alt_amsl_m=590.0, home_alt_amsl_m=584.0,
                           airspeed_mps=12.0)
    assert ap.loiter_alt_rel_m == pytest.approx(pl.loiter_alt_m + 6.0)
    assert ap.land_alt_rel_m == pytest.approx(6.0)
    n, e, _ = frame.to_ned(ap.land_lat_deg, ap.land_lon_deg, 584.0)
    assert (n, e) == pytest.approx(pl.aim_ne_m, abs=0.01)
    n, e, _ = frame.to_ned(ap.loiter_lat_deg, ap.loiter_lon_deg, 584.0)
    assert (n, e) == pytest.approx(pl.loiter_centre_ne_m, abs=0.01)
    assert ap.clockwise == pl.clockwise
    assert len(glide_mission(ap, (frame.lat0_deg, frame.lon0_deg, 584.0))) == 7  # + entry WP


def test_loiter_exit_when_the_excess_via_the_final_waypoint_runs_out() -> None:
    ld = landing_for(site(), (0.0, 0.0), SP)
    pl = plan_approach(state(h=400.0, hdg=0.0), ld, GP, SP)
    assert pl is not None and not pl.direct
    f = pl.final_wp_ne_m
    # at T heading down the final: excess = h - |T F| / G - |F A| / G_f exactly
    at_t = GlideState(0.0, pl.tangent_ne_m, 80.0, 12.0, ld.heading_deg)
    want = 80.0 - math.dist(pl.tangent_ne_m, f) / 4.5 - math.dist(f, pl.aim_ne_m) / 4.5
    assert exit_excess_m(at_t, ld.heading_deg, pl, GP) == pytest.approx(want, abs=0.2)
    low = GlideState(0.0, pl.tangent_ne_m, -want + 80.0 + 0.5, 12.0, ld.heading_deg)
    assert loiter_exit_now(low, ld.heading_deg, pl, GP)
    assert not loiter_exit_now(at_t, ld.heading_deg, pl, GP)  # plenty left: stay
    # with a turn limit, heading away from the final waypoint: stay
    assert not loiter_exit_now(low, ld.heading_deg + 180.0, pl, GP, max_turn_deg=90.0)
    # the autopilot takes the waypoint WP_RADIUS early: off the line that path is shorter
    beside = GlideState(0.0, (pl.tangent_ne_m[0], pl.tangent_ne_m[1] + 80.0), 80.0, 12.0, 0.0)
    assert exit_excess_m(beside, 0.0, pl, GP, wp_radius_m=50.0) > \
        exit_excess_m(beside, 0.0, pl, GP) + 1.0
    assert exit_excess_m(at_t, 0.0, pl, GP, wp_radius_m=50.0) == pytest.approx(
        exit_excess_m(at_t, 0.0, pl, GP))  # on the line nothing is cut
