"""sitl.scenarios: closed-loop runs on virtual time (a few here; bench/scenarios.py runs all)
and the scoring."""

from __future__ import annotations

import math

import pytest

from sitl.scenarios import SCENARIOS, ScenarioResult, choose_hover_point, run_scenario, summarise


def test_pilot_override_yields_within_one_control_cycle(tmp_path) -> None:
    r = run_scenario("pilot_override", "ardupilot", 1, tmp_path)
    assert r.outcome == "yielded", r.notes
    assert r.yield_latency_s is not None and r.yield_latency_s <= 0.1 + 1e-9
    assert r.commands_after_yield == 0
    assert r.statustexts[-1] == "FL: pilot override — standing down"
    assert not r.crashed and r.ok


def test_gps_loss_px4_does_not_fight_and_says_so(tmp_path) -> None:
    r = run_scenario("gps_loss", "px4", 1, tmp_path)
    assert r.outcome in ("fallback", "autopilot_landing"), r.notes
    assert r.repositions_after_trigger == 0
    assert any("no position" in t for t in r.statustexts)
    assert r.touchdown_lat_deg is not None
    assert not r.crashed and r.ok


def test_camera_dead_lands_in_place(tmp_path) -> None:
    r = run_scenario("camera_dead", "ardupilot", 2, tmp_path)
    assert r.outcome == "fallback", r.notes
    assert "FL: camera dead — landing in place" in r.statustexts
    assert r.repositions_after_trigger == 0
    assert not r.crashed


def test_hover_point_matches_the_spec() -> None:
    from sitl.scenarios import _landable_distance
    from sitl.world import generate_world

    w = generate_world(seed=4, origin_lat_deg=-35.36, origin_lon_deg=149.16,
                       ground_alt_amsl_m=584.0, with_elevation=False)
    spec = SCENARIOS["no_site_in_view"]
    n, e = choose_hover_point(w, spec, 4)
    dist, step = _landable_distance(w, 2.0, 1.0)
    col, row = (float(x) for x in w.ned_to_px(n, e))
    k = step / w.m_per_px
    d = dist[int(round(row / k)), int(round(col / k))]
    assert spec.site_dist_m[0] - step <= d <= spec.site_dist_m[1] + step
    assert 35.0 - step <= math.hypot(n, e) <= 110.0 + step


def test_summarise() -> None:
    def res(name, **kw):
        r = ScenarioResult(name, "ardupilot", 1, landing=SCENARIOS[name].landing)
        for k, v in kw.items():
            setattr(r, k, v)
        return r

    rs = [res("battery_critical", outcome="landed", touchdown_safe=True, distance_to_site_m=0.2,
              trigger_to_reposition_real_s=0.1),
          res("site_occupied", outcome="landed", touchdown_safe=False, distance_to_site_m=0.6,
              trigger_to_reposition_real_s=0.3),
          res("pilot_override", outcome="yielded", yield_latency_s=0.0),
          res("ack_lost", outcome="error", crashed=True)]
    s = summarise(rs)
    assert s["safe_rate"] == pytest.approx(1 / 3)
    assert s["touchdown_err_m_p50"] == pytest.approx(0.4)
    assert s["trigger_to_cmd_s_p50"] == pytest.approx(0.2)
    assert s["crashes"] == 1 and s["yield_ok"] is True
