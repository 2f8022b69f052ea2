"""companion.glide_final (the final's airspeed from the glide ratio left to the aim point),
companion.glide_exit.joining_excess_m, and the re-upload's first waypoint where the aircraft
is (flight.mission)."""

from __future__ import annotations

import dataclasses

import pytest

from companion.glide import GlideParams, GlideState
from companion.glide_exit import joining_excess_m
from companion.glide_final import FinalParams, final_speed_mps, ground_glide_ratio
from companion.glide_plan import StripParams, StripSite, landing_for, plan_loiter
from flight.mission import (
    CMD_DO_CHANGE_SPEED,
    CMD_DO_LAND_START,
    CMD_NAV_LAND,
    CMD_NAV_WAYPOINT,
    GlideApproach,
    glide_mission,
    straight_in_mission,
)

# the sitl airframe's polar: 11 m/s best glide, L/D 4.7
GP = GlideParams(best_glide_mps=11.0, glide_ratio=4.7, bank_deg=25.0, reserve_m=0.0,
                 polar_a=0.00148, polar_b=4.08)


def gs_at(dist_m: float, h_m: float, wind=(0.0, 0.0)) -> GlideState:
    """``dist_m`` short of an aim point at the origin on a final heading north."""
    return GlideState(0.0, (-dist_m, 0.0), h_m, 11.0, 0.0, wind)


def test_ground_glide_ratio_from_the_polar() -> None:
    assert ground_glide_ratio(11.0, 0.0, GP) == pytest.approx(4.70, abs=0.02)
    assert ground_glide_ratio(16.0, 0.0, GP) == pytest.approx(2.54, abs=0.02)
    # into a 10 m/s wind faster goes further over the ground
    assert ground_glide_ratio(11.0, 10.0, GP) == pytest.approx(0.43, abs=0.01)
    assert ground_glide_ratio(15.0, 10.0, GP) > 0.9


def test_final_speed_still_air() -> None:
    assert final_speed_mps(gs_at(4.7 * 40.0, 40.0), (0.0, 0.0), 0.0, GP, 16.0) == 11.0
    # high on the path (3 m per m left, not 4.7): faster and steeper
    v = final_speed_mps(gs_at(120.0, 40.0), (0.0, 0.0), 0.0, GP, 16.0)
    assert v is not None and 13.5 <= v <= 14.5
    assert ground_glide_ratio(v, 0.0, GP) == pytest.approx(3.0, abs=0.15)
    # low: nothing glides further than best glide
    assert final_speed_mps(gs_at(300.0, 40.0), (0.0, 0.0), 0.0, GP, 16.0) == 11.0


def test_final_speed_into_a_strong_wind() -> None:
    wind = (-10.0, 0.0)  # blowing south: a 10 m/s headwind on a final north
    low = final_speed_mps(gs_at(90.0, 100.0, wind), (0.0, 0.0), 0.0, GP, 16.0)
    assert low is not None and low >= 13.5  # 0.9 m per m needs speed
    assert ground_glide_ratio(low, 10.0, GP) == pytest.approx(0.9, abs=0.05)
    high = final_speed_mps(gs_at(40.0, 100.0, wind), (0.0, 0.0), 0.0, GP, 16.0)
    assert high == 11.0  # 0.4 m per m: slowest is steepest over the ground


def test_final_speed_leaves_the_flare_and_past_the_aim_alone() -> None:
    fp = FinalParams(min_height_m=15.0)
    assert final_speed_mps(gs_at(50.0, 10.0), (0.0, 0.0), 0.0, GP, 16.0, fp) is None
    assert final_speed_mps(gs_at(-20.0, 40.0), (0.0, 0.0), 0.0, GP, 16.0, fp) is None
    with pytest.raises(ValueError, match="FinalParams.min_height_m"):
        FinalParams(min_height_m=-1.0)


def test_joining_excess_is_the_plans_excess_plus_the_height_difference_at_the_entry() -> None:
    sp = StripParams()
    gs = GlideState(0.0, (-600.0, 300.0), 150.0, 11.0, 0.0)
    ld = landing_for(StripSite("s", (0.0, 0.0), 0.0, 100.0, 20.0), (0.0, 0.0), sp)
    assert not isinstance(ld, str)
    pl = plan_loiter(gs, ld, GP, sp)
    assert pl is not None
    assert joining_excess_m(gs, pl, GP) == pytest.approx(pl.excess_m, abs=0.5)
    higher = dataclasses.replace(gs, height_agl_m=160.0)
    assert joining_excess_m(higher, pl, GP) == pytest.approx(pl.excess_m + 10.0, abs=0.5)
    at_entry = dataclasses.replace(gs, pos_ne_m=pl.entry_ne_m, height_agl_m=pl.entry_height_m)
    assert joining_excess_m(at_entry, pl, GP) == pytest.approx(pl.excess_m, abs=1e-6)


AP = GlideApproach(-35.3600, 149.1650, 62.5, 80.0, True, -35.3610, 149.1652, 40.0,
                   -35.3620, 149.1652, 0.0, 12.0, loiter=False)
HOME = (-35.363261, 149.165230, 584.0)


def test_a_replaced_mission_starts_with_a_waypoint_where_the_aircraft_is() -> None:
    here = (-35.3590, 149.1640, 120.0)
    items = glide_mission(AP, HOME, here=here)
    cmds = [it.command for it in items]
    assert cmds[1:4] == [CMD_DO_LAND_START, CMD_DO_CHANGE_SPEED, CMD_NAV_WAYPOINT]
    first = items[3]
    assert (first.lat_deg, first.lon_deg, first.alt_m) == pytest.approx(here)
    assert len(items) == len(glide_mission(AP, HOME)) + 1
    s = straight_in_mission(-35.3620, 149.1652, 0.0, HOME, here=here)
    assert [it.command for it in s][2:] == [CMD_NAV_WAYPOINT, CMD_NAV_LAND]
    assert [it.command for it in straight_in_mission(-35.3620, 149.1652, 0.0, None,
                                                     with_land_start=False)] == [CMD_NAV_LAND]
