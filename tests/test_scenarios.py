"""companion.scenarios: closed-loop runs on virtual time (a few here; bench/scenarios.py runs all)
and the scoring."""

from __future__ import annotations

import math

import pytest

from companion.scenarios import (
    SCENARIOS,
    ScenarioResult,
    choose_hover_point,
    run_scenario,
    summarise,
)


def test_pilot_override_yields_within_one_control_cycle(tmp_path) -> None:
    r = run_scenario("pilot_override", "ardupilot", 1, tmp_path)
    assert r.outcome == "yielded", r.notes
    assert r.yield_latency_s is not None and r.yield_latency_s <= 0.1 + 1e-9
    assert r.commands_after_yield == 0
    assert r.statustexts[-2:] == ["FL: pilot override — standing down",
                                  "FL: no commands until operator re-trigger"]
    assert not r.crashed and r.ok


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_pilot_after_rc_failsafe_yields_for_good(tmp_path, autopilot) -> None:
    """Issue 11 in the simulator: RC lost mid-reposition (the firmware's RTL, taken over),
    RC back ("Radio Failsafe Cleared" on ArduPilot), the pilot's switch 0.5 s later: YIELDED
    within a control cycle and not one command on the wire after the pilot's change."""
    r = run_scenario("pilot_after_rc_failsafe", autopilot, 1, tmp_path)
    assert r.outcome == "yielded", r.notes
    assert "FL: autopilot RTL — resuming" in r.statustexts  # the failsafe was taken over
    assert r.statustexts[-1] == "FL: no commands until operator re-trigger"
    assert r.commands_after_yield == 0
    assert r.yield_latency_s is not None and r.yield_latency_s <= 0.1 + 1e-9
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
    from companion.scenarios import _landable_distance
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
    rs.append(res("autopilot_land", outcome="landed", touchdown_safe=True,
                  distance_to_site_m=0.4, trigger_to_reposition_real_s=0.2))
    rs.append(res("motor_failure", outcome="fallback", touchdown_safe=False))
    rs[0].preselected = rs[1].preselected = True
    s = summarise(rs)
    assert s["safe_rate"] == pytest.approx(2 / 5)
    assert s["safe_rate_steerable"] == pytest.approx(2 / 4)
    assert s["trigger_to_cmd_scratch_s_p50"] == pytest.approx(0.2) and s["scratch_runs"] == 1
    assert s["touchdown_err_m_p50"] == pytest.approx(0.4)
    assert s["trigger_to_cmd_s_p50"] == pytest.approx(0.2)
    assert s["crashes"] == 1 and s["yield_ok"] is True


def test_motor_failure_aims_off_for_the_loop_and_lands_nearer(tmp_path) -> None:
    """After a motor failure the quad spins and loops away as it sinks (sitl fitted to
    thrust_loss.tlog): the app predicts the loop from the telemetry, picks a site within
    steering reach and sends the vehicle to it aimed off by the predicted drift. Aiming off
    brings the touchdown nearer the site than sending it straight there (same seed).

    The aim-off mechanics, on a site the frame classifier alone offers within reach: with the
    surroundings stage on (the default) seed 2 has no site within the 4 s of the fall (its
    near sites have hazards in their ring) and both runs go "best effort to nearest", 46 m
    away, where aiming cannot show anything."""
    from companion.journal import read_journal
    from companion.statemachine import horizontal_m

    frame_only = {"surroundings": False}
    r = run_scenario("motor_failure", "ardupilot", 2, tmp_path / "aim",
                     selection_config=frame_only)
    assert not r.crashed and r.ok, r.notes
    assert r.first_command == "reposition" and r.site is not None
    assert any(t.startswith("FL: touchdown in ") for t in r.statustexts)
    j = read_journal(tmp_path / "aim")
    d = next(x for x in j if x["kind"] == "drift")
    assert d["saturated"] is True and d["spinning"] is True and 2.0 < d["t_air_s"] < 10.0
    aim = next(x for x in j if x["kind"] == "aim")
    # the command goes to the site minus the predicted drift
    assert aim["aim_ne_m"][0] == pytest.approx(aim["site_ne_m"][0] - aim["drift_ne_m"][0])
    assert aim["aim_ne_m"][1] == pytest.approx(aim["site_ne_m"][1] - aim["drift_ne_m"][1])
    # closed loop: the drift is re-predicted and the aim re-sent every 0.5 s on the way down
    aims = [x["t_s"] for x in j if x["kind"] == "aim"]
    assert len(aims) >= 4 and all(b - a >= 0.5 - 1e-6 for a, b in zip(aims, aims[1:],
                                                                      strict=False))
    cmd = next(x for x in j if x["kind"] == "command" and x["cmd"] == "reposition")
    sent = (cmd["action"]["lat_deg"], cmd["action"]["lon_deg"])
    assert horizontal_m(*sent, r.site["lat_deg"], r.site["lon_deg"]) == pytest.approx(
        math.hypot(*aim["drift_ne_m"]), abs=0.5)
    straight = run_scenario("motor_failure", "ardupilot", 2, tmp_path / "straight",
                            vehicle_config={"motor_failure_aim_off": False},
                            selection_config=frame_only)
    assert not any(x["kind"] == "aim" for x in read_journal(tmp_path / "straight"))
    assert r.distance_to_site_m is not None and straight.distance_to_site_m is not None
    assert r.distance_to_site_m < 0.75 * straight.distance_to_site_m
    # ArduPilot never reports ON_GROUND with saturated motors: the app's own land detector
    assert r.statustexts[-1].startswith("FL: landed") and r.states[-1] == "LANDED"


def test_motor_failure_with_no_site_in_reach_goes_for_the_nearest(tmp_path) -> None:
    # seed 4: nothing within the predicted reach; landing in place would go where the drift
    # goes anyway, so the app heads for the site nearest the predicted touchdown and says so
    r = run_scenario("motor_failure", "ardupilot", 4, tmp_path)
    assert not r.crashed and r.ok, r.notes
    assert "FL: no site in reach — best effort to nearest" in r.statustexts
    assert r.first_command == "reposition" and r.site is not None and r.site["rank"] == 1
    assert "LANDING_IN_PLACE" not in r.states


def test_cold_selection_from_scratch(tmp_path) -> None:
    r = run_scenario("battery_cold", "px4", 1, tmp_path)
    assert not r.crashed and r.ok, r.notes
    assert r.preselected is False and r.first_command == "reposition"
    # simulated time: a fresh frame (capture latency 0.03 s) + the nominal vision charge
    assert r.trigger_to_reposition_s is not None and 0.05 <= r.trigger_to_reposition_s <= 0.5


def test_car_on_the_site_during_the_landing_aborts_and_climbs(tmp_path) -> None:
    """A car drives onto the site in the final metres: the land is aborted and the app lands
    elsewhere, safe — on a remembered alternative after climbing back to the re-check height,
    or (when none passes: with the surroundings stage, seed 2) on a site of a fresh selection
    from where it is."""
    from companion.journal import read_journal
    from companion.statemachine import horizontal_m

    r = run_scenario("occupied_on_landing", "px4", 2, tmp_path)
    assert not r.crashed and r.ok, r.notes
    i = next(i for i, t in enumerate(r.statustexts) if t.startswith("FL: site 1 unsafe — "))
    assert r.statustexts[i - 1] == "FL: landing on site 1"  # the land was under way
    if r.statustexts[i] == "FL: site 1 unsafe — reselecting":
        assert r.statustexts[i + 1].startswith("FL: site 1 ")  # a fresh selection's best
    else:
        assert r.statustexts[i + 1].startswith("FL: descending to 15 m")  # climbed back up
    assert r.outcome == "landed" and r.touchdown_safe
    first = next(x for x in read_journal(tmp_path) if x["kind"] == "sites")["sites"][0]
    assert r.site is not None and r.touchdown_lat_deg is not None
    assert horizontal_m(r.touchdown_lat_deg, r.touchdown_lon_deg, first["lat_deg"],
                        first["lon_deg"]) > 2.0  # not where the car is


@pytest.fixture(scope="module")
def whole_suite(tmp_path_factory):
    """Every scenario, both autopilot flavours, seed 1 (what bench/scenarios.py runs by
    default, without its CPU/RSS part), once for the two tests below."""
    from companion.scenarios import run_suite
    from companion.statemachine import UNDECLARED

    results = run_suite(seeds=(1,), log_root=tmp_path_factory.mktemp("suite"))
    return results, list(UNDECLARED)


def _glide(r: ScenarioResult) -> bool:
    return r.glide is not None or r.name.startswith("engine_out")


@pytest.mark.slow
@pytest.mark.xdist_group("whole_suite")  # one worker: the module fixture runs once
def test_the_whole_suite_meets_the_issue(whole_suite) -> None:
    """Each run ends as its spec expects, none crashed, the pilot override is yielded within
    one control cycle; the multicopter landings: ≥ 95 % on ground-truth-safe ground, median
    touchdown error ≤ 1.5 m over every landing that went for a site (the wall-clock trigger →
    command figure is the bench's). The fixed-wing glides' touchdowns: the test below."""
    results, undeclared = whole_suite
    assert len(results) == sum(len(s.autopilots) for s in SCENARIOS.values())
    assert undeclared == []  # every state a handler chose was declared in its row
    assert [(r.name, r.autopilot, r.outcome) for r in results
            if not r.ok and not (_glide(r) and r.outcome == "landed" and not r.crashed)] == []
    copter = [r for r in results if not _glide(r)]
    s = summarise(copter)
    assert s["crashes"] == 0 and s["yield_ok"] is True
    assert s["safe_rate"] >= 0.95, [(r.name, r.autopilot, r.touchdown_class)
                                    for r in copter if r.landing and not r.touchdown_safe]
    assert s["touchdown_err_m_p50"] <= 1.5


@pytest.mark.slow
@pytest.mark.xdist_group("whole_suite")
def test_the_suite_glides_touch_down_on_safe_ground(whole_suite) -> None:
    """The three fixed-wing glides (100 / 150 / 400 m, 0 / 5 / 10 m/s) land a strip plan on
    ground-truth-safe ground (the whole roll-out ≥ 95 % safe classes)."""
    results, _ = whole_suite
    glides = [r for r in results if _glide(r)]
    assert len(glides) == 3
    assert [(r.name, r.outcome, r.touchdown_class, r.touchdown_safe) for r in glides
            if not (r.touchdown_safe and r.outcome == "landed")] == []
