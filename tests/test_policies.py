"""companion.policies and companion.thrust_loss: the supervisor's policies as pure functions,
held to numbers."""

from __future__ import annotations

import math

import pytest

from companion.decision.model import (
    Awaiting,
    CandidateSite,
    LandHere,
    Machine,
    MotionPurpose,
    Purpose,
    Reposition,
    State,
    Vehicle,
)
from companion.policies import (
    Debounce,
    Touchdown,
    best_effort,
    closing,
    preselect_due,
    preselect_usable,
    recheck_due,
    resend_after_link,
)
from companion.reach import DriftPrediction
from companion.sites import FinderResult, GeoSite
from companion.thrust_loss import aim_point
from flight.geodesy import horizontal_m, offset_latlon
from flight.telemetry import FlightMode

LAT, LON = -35.3632, 149.1652


def _site(rank: int, dist_m: float, bearing_deg: float, *, reachable: bool = False,
          last_resort: bool = False, cls: str = "grass") -> GeoSite:
    b = math.radians(bearing_deg)
    la, lo = offset_latlon(LAT, LON, dist_m * math.cos(b), dist_m * math.sin(b))
    c = CandidateSite(rank, la, lo, 584.0, cls, 0.9, 0.1, dist_m, bearing_deg,
                      reachable=reachable, last_resort=last_resort)
    return GeoSite(c, ((la, lo),), (0.0, 0.0))


def _result(*sites: GeoSite) -> FinderResult:
    return FinderResult(0.0, True, "", tuple(sites), 0.05, 0.01)


# ------------------------------------------------------------------ best effort


def test_best_effort_picks_the_ordinary_site_nearest_the_predicted_touchdown() -> None:
    # touchdown predicted 20 m east; sites 30 m north (miss 36.1 m), 25 m east (miss 5 m),
    # and a last-resort water site right at the touchdown (never picked by best effort)
    res = _result(_site(1, 30.0, 0.0), _site(2, 25.0, 90.0),
                  _site(3, 20.0, 90.0, last_resort=True, cls="water"))
    out = best_effort(res, (0.0, 20.0))
    assert out is not None
    new, note = out
    assert [g.site.class_name for g in new.sites] == ["grass", "grass", "water"]
    assert new.sites[0].site.distance_m == pytest.approx(25.0)
    assert new.sites[0].site.reachable is True
    assert [g.site.rank for g in new.sites] == [1, 2, 3]
    assert [g.site.reachable for g in new.sites[1:]] == [False, False]
    assert "5.0 m from the predicted touchdown" in note


def test_best_effort_without_an_ordinary_site_is_none() -> None:
    assert best_effort(_result(_site(1, 5.0, 0.0, last_resort=True)), (0.0, 0.0)) is None


def test_best_effort_without_a_prediction_takes_the_site_nearest_the_vehicle() -> None:
    new, _ = best_effort(_result(_site(1, 40.0, 0.0), _site(2, 12.0, 200.0)), None) or (None, "")
    assert new is not None and new.sites[0].site.distance_m == pytest.approx(12.0)


# ------------------------------------------------------------------ debounce


def test_debounce_fires_on_the_second_failure_in_a_row_only() -> None:
    d = Debounce()
    fired = []
    for ok in (False, True, False, False, False, False, True, False):
        d, f = d.update(ok)
        fired.append(f)
    assert fired == [False, False, False, True, False, True, False, False]
    assert d.fails == 1


# ------------------------------------------------------------------ touchdown


def test_touchdown_after_three_still_seconds_in_a_landing_phase() -> None:
    td = Touchdown()
    still = (0.05, 0.0, 0.05)
    td, hit = td.update(0.0, 0.4, still, True)
    assert not hit and td.still_since_s == 0.0
    td, hit = td.update(2.9, 0.4, still, True)
    assert not hit and not td.landed
    td, hit = td.update(3.0, 0.4, still, True)
    assert hit and td.landed
    td, hit = td.update(3.5, 0.4, still, True)
    assert not hit and td.landed  # detected once
    td, hit = td.update(10.0, 2.5, still, True)
    assert not td.landed  # airborne again above 2 m


@pytest.mark.parametrize("agl, vel, active", [
    (1.6, (0.0, 0.0, 0.0), True),   # too high
    (0.4, (0.0, 0.0, 0.2), True),   # still sinking
    (0.4, (0.25, 0.25, 0.0), True),  # 0.35 m/s ground speed
    (0.4, (0.0, 0.0, 0.0), False),  # not landing (monitoring)
])
def test_no_touchdown_when_moving_high_or_not_landing(agl, vel, active) -> None:
    td = Touchdown()
    for t in range(10):
        td, hit = td.update(float(t), agl, vel, active)
        assert not hit
    assert not td.landed and td.still_since_s is None


# ------------------------------------------------------------------ when to look


def _site_c() -> CandidateSite:
    return _site(1, 30.0, 0.0).site


def test_recheck_every_2_s_on_the_way_and_watch_every_1_s_in_the_final_descent() -> None:
    rep = Machine(State.REPOSITIONING, sites=(_site_c(),), site_index=0)
    assert recheck_due(rep, 11.9, 10.0, 20.0, 2.0) is None
    assert recheck_due(rep, 12.0, 10.0, 20.0, 2.0) is Purpose.RECHECK
    desc = Machine(State.DESCENDING, sites=(_site_c(),), site_index=0)
    assert recheck_due(desc, 10.9, 10.0, 5.0, 2.0) is None
    assert recheck_due(desc, 11.0, 10.0, 5.0, 2.0) is Purpose.WATCH
    assert recheck_due(desc, 11.0, 10.0, 2.4, 2.0) is None  # below min_agl + 0.5
    assert recheck_due(desc, 11.0, 10.0, None, 2.0) is None
    going = Machine(State.DESCENDING, sites=(_site_c(),), site_index=0,
                    target=Reposition(LAT, LON, 600.0))
    assert recheck_due(going, 20.0, 10.0, 5.0, 2.0) is None  # a re-check height pending
    assert recheck_due(Machine(State.SELECTING), 20.0, 10.0, 5.0, 2.0) is None


def test_preselect_due_and_usable() -> None:
    assert preselect_due(1.0, State.MONITORING, 11.0, 10.0, True, 4.0, 2.0)
    assert not preselect_due(1.0, State.MONITORING, 10.9, 10.0, True, 4.0, 2.0)
    assert not preselect_due(1.0, State.MONITORING, 11.0, 10.0, True, 3.9, 2.0)
    assert not preselect_due(1.0, State.MONITORING, 11.0, 10.0, False, 40.0, 2.0)
    assert not preselect_due(0.0, State.MONITORING, 99.0, 10.0, True, 40.0, 2.0)
    assert not preselect_due(1.0, State.SELECTING, 11.0, 10.0, True, 40.0, 2.0)
    assert preselect_usable(10.0, 12.0, 2.0, False, True)
    assert not preselect_usable(10.0, 12.1, 2.0, False, True)  # stale
    assert not preselect_usable(10.0, 11.0, 2.0, True, True)  # thrust loss: fresh frame
    assert not preselect_usable(10.0, 11.0, 2.0, False, False)  # no position
    assert not preselect_usable(None, 11.0, 2.0, False, True)


# ------------------------------------------------------------------ link back


def test_resend_after_link() -> None:
    tgt = Reposition(LAT, LON, 600.0, MotionPurpose.SITE)
    assert resend_after_link(Machine(State.REPOSITIONING, target=tgt), FlightMode.GUIDED) is tgt
    lip = Machine(State.LANDING_IN_PLACE, awaiting=Awaiting.COMMAND)
    assert isinstance(resend_after_link(lip, FlightMode.GUIDED), LandHere)
    assert resend_after_link(lip, FlightMode.LAND) is None  # already landing
    assert resend_after_link(Machine(State.LANDING_IN_PLACE), FlightMode.GUIDED) is None
    assert resend_after_link(Machine(State.SELECTING, target=tgt), FlightMode.GUIDED) is None


# ------------------------------------------------------------------ response watch


def test_closing_speed_toward_and_away_from_the_target() -> None:
    la, lo = offset_latlon(LAT, LON, 30.0, 40.0)  # 50 m away, bearing 53.1 deg
    d, c = closing(LAT, LON, la, lo, (3.0, 4.0, 0.0))
    assert d == pytest.approx(horizontal_m(LAT, LON, la, lo)) and d == pytest.approx(50, abs=0.1)
    assert c == pytest.approx(5.0, abs=0.01)
    _, away = closing(LAT, LON, la, lo, (-4.0, 3.0, 1.0))  # at right angles
    assert away == pytest.approx(0.0, abs=0.01)
    _, back = closing(LAT, LON, la, lo, (-3.0, -4.0, 0.0))
    assert back == pytest.approx(-5.0, abs=0.01)


# ------------------------------------------------------------------ thrust loss aim


def _pred(saturated: bool) -> DriftPrediction:
    return DriftPrediction(t_s=0.0, t_air_s=5.0, drift_ne_m=(0.0, 8.0), radius_m=4.0,
                           sink_mps=4.0,
                           saturated=saturated, scatter_m=1.0, steer_m=2.0, spinning=True)


def test_aim_point_aims_off_by_the_drift_only_when_saturated() -> None:
    v = Vehicle(LAT, LON, 620.0, 20.0)
    la, lo = offset_latlon(LAT, LON, 20.0, 0.0)
    assert aim_point(la, lo, v, None) is None
    assert aim_point(la, lo, v, _pred(False)) is None
    aim = aim_point(la, lo, v, _pred(True))
    assert aim is not None
    assert aim.site_ne_m == pytest.approx((20.0, 0.0), abs=0.01)
    assert aim.aim_ne_m == pytest.approx((20.0, -8.0), abs=0.01)  # 8 m west of the site
    back = offset_latlon(LAT, LON, *aim.aim_ne_m)
    assert (aim.lat_deg, aim.lon_deg) == pytest.approx(back)
