"""companion.glide_plan: strip direction into the wind, refusals, tangent geometry, the
energy match of the approach (height at T = what the final needs), ranking and fallbacks."""

from __future__ import annotations

import math

import pytest

from companion.glide import GlideParams, GlideState, ground_speed_mps
from companion.glide_exit import (
    best_exit_excess_m,
    exit_excess_m,
    exit_forecast,
    l1_turn_direction,
    loiter_exit_now,
)
from companion.glide_plan import (
    Landing,
    StripParams,
    StripSite,
    _arc_time_s,
    _tangent_entry,
    choose,
    landing_for,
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


def test_l1_turn_direction_as_the_real_arduplane_turned_leaving_the_loiter() -> None:
    """AP_L1 on the line loiter centre → final waypoint: Nu1 + Nu2 unwrapped, clamped.
    Two exits of the real ArduPlane 4.7 (tests/test_firmware_glide_app.py logs, NE m from
    home): the bearing 149° right, it turned left (nav_roll −34°); 148° left, it turned
    right (+32°). The shorter way is the wrong way in both."""
    assert l1_turn_direction((965.3, -252.9), 247.0, (1010.0, -272.0), (1026.0, -209.0),
                             11.5) == -1
    assert l1_turn_direction((925.4, -77.6), 50.0, (989.0, -123.0), (911.0, -183.0),
                             11.3) == 1
    # on the line, heading along it: no turn needed; just left of it: right
    assert l1_turn_direction((0.0, -1.0), 0.0, (-100.0, 0.0), (100.0, 0.0), 11.0) == 1
    assert l1_turn_direction((0.0, 5.0), 0.0, (-100.0, 0.0), (100.0, 0.0), 11.0) == -1


def _fly_loiter(pl, gp, h0: float, margin: float, max_turn: float, laps: float = 1.5):
    """The aircraft on the plan's circle from 1.5 laps before T, 1° steps, height lost at the
    circle's sink: where (excess, turn-allowed) the exit rule fires."""
    c, r, cw = pl.loiter_centre_ne_m, pl.loiter_radius_m, pl.clockwise
    sgn = 1.0 if cw else -1.0
    a_t = math.atan2(pl.tangent_ne_m[1] - c[1], pl.tangent_ne_m[0] - c[0])
    s_r = gp.turn_sink_at_radius_mps(r)
    dt = math.radians(1.0) * r / gp.best_glide_mps
    n = int(360 * laps)
    for i in range(n + 360):
        ang = a_t - sgn * math.radians(n - i)
        pos = (c[0] + r * math.cos(ang), c[1] + r * math.sin(ang))
        crs = (math.degrees(ang) + (90.0 if cw else -90.0)) % 360.0
        gs = GlideState(i * dt, pos, h0 - s_r * dt * i, gp.best_glide_mps, crs)
        if loiter_exit_now(gs, crs, pl, gp, margin_m=margin, max_turn_deg=max_turn):
            return exit_excess_m(gs, crs, pl, gp), i
    return None


def test_loiter_exit_looks_a_lap_ahead() -> None:
    """The excess runs down to the margin inside the open exits: leave there. It would run
    down where no exit is open (the turn too big): leave at the best open point before, a
    little long, not a lap later far short (the CI run: +13 m before the closed arc, −23 m
    after it)."""
    ld = landing_for(site(), (0.0, 0.0), SP)
    pl = plan_approach(state(h=400.0, hdg=0.0), ld, GP, SP)
    assert pl is not None and not pl.direct and pl.loiter_radius_m > 0
    h_lap = pl.lap_height_m
    assert h_lap > 30.0
    # the height at T that leaves exactly `margin` at T: excess(T) = h - need(T)
    at_t = GlideState(0.0, pl.tangent_ne_m, 100.0, 12.0, ld.heading_deg)
    need_t = 100.0 - exit_excess_m(at_t, ld.heading_deg, pl, GP)
    lap_s = 2 * math.pi * pl.loiter_radius_m / GP.best_glide_mps
    s_r = GP.turn_sink_at_radius_mps(pl.loiter_radius_m)
    h_start = need_t + 1.5 * lap_s * s_r  # so that at T the excess is 0 after 1.5 laps
    for extra, max_turn in ((0.0, 180.0), (0.0, 40.0)):
        got = _fly_loiter(pl, GP, h_start + extra, 3.0, max_turn)
        assert got is not None
        assert 0.0 <= got[0] <= 4.5, got  # left with the margin, near the crossing
    # +15 m at T and only ±40° of turn open: the crossing falls in the closed arc
    got = _fly_loiter(pl, GP, h_start + 15.0, 3.0, 40.0)
    assert got is not None and 3.0 < got[0] <= 16.0, got  # long, not a lap short
    # the old rule (exit only at ≤ margin) had no exit in this window: every open exit is
    # long; the next window is a lap (h_lap) lower, below the ground here
    fc = exit_forecast(GlideState(0.0, pl.tangent_ne_m, need_t + 15.0, 12.0, ld.heading_deg),
                       ld.heading_deg, pl, GP, 40.0)
    assert fc and min(e for _k, e in fc) > 3.0
    assert need_t + 15.0 - h_lap < 0.0
    assert best_exit_excess_m(at_t, ld.heading_deg, pl, GP) == pytest.approx(
        max(e for _k, e in exit_forecast(at_t, ld.heading_deg, pl, GP)))


def test_a_new_strip_needs_a_margin_the_one_in_force_does_not() -> None:
    gs = state(h=250.0, hdg=0.0, pos=(-400.0, 0.0))
    sites = [site("a", (0.0, 0.0)), site("b", (-100.0, 150.0))]
    plans, _ = rank_strips(gs, sites, GP, SP)
    assert {p.landing.site.site_id for p in plans} == {"a", "b"}
    need = max(p.margin_m for p in plans) + 1.0
    plans, refused = rank_strips(gs, sites, GP, SP, min_margin_m=need, keep_site="a")
    assert [p.landing.site.site_id for p in plans] == ["a"]
    assert any(r.startswith("b: margin") and "for a new strip" in r for r in refused)
    ch = choose(gs, sites, GP, SP, min_margin_m=need)
    assert ch.plan is None and len(ch.refused) == 2
