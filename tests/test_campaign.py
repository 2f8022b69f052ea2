"""Monte Carlo campaigns: spec parsing, the local pool (hang / crash / resume / Ctrl-C), the
fault campaign at CI size on local processes and on a local Ray cluster (same outcomes for the
same parameters), and the report rendered headless."""

from __future__ import annotations

import html.parser
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.campaign import results
from companion.campaign.report import build_campaign_report, headline, wilson
from companion.campaign.runner import run_local
from companion.campaign.spec import SpecError, load_spec, parse_spec, run_id
from tests.procs import sigint_default

ROOT = Path(__file__).resolve().parents[1]
FAULTS = ROOT / "campaigns" / "faults.toml"
# the fault campaign in a small size: 5 scenarios + the 6 combined-fault cases, both
# autopilots, 3 seeds = 66 runs; low hover and a short limit keep each run ~3 s of CPU
CI_SIZE = (
    "campaign.scenarios=['pilot_override','camera_dead','motor_failure','gps_loss',"
    "'battery_critical']",
    "campaign.seeds=[1, 2, 3]", "campaign.camera=[480, 270]", "campaign.timeout_s=240",
    "fixed.failure_agl_m=12.0", "fixed.max_sim_s=75.0", "campaign.overlays=2",
)
# fields that must be equal for the same parameters wherever the run ran (the wall-clock
# ones — wall_s, trigger_to_reposition_real_s, vision_ms_p50 — may not)
DETERMINISTIC = ("status", "outcome", "ok", "safe", "safe_fraction", "touchdown_class",
                 "distance_to_site_m", "trigger_to_first_command_s", "yield_latency_s",
                 "commands_after_yield", "states", "statustexts", "sim_s", "trace_sha")


# ---------------------------------------------------------------------- spec
def _spec(**sections):
    d = {"campaign": {"name": "t", "scenarios": ["battery_critical"], "seeds": [1, 2]}}
    for k, v in sections.items():
        if isinstance(v, list):
            d[k] = v
        else:
            d.setdefault(k, {}).update(v)
    return d


def test_spec_expands_grid_random_and_cases() -> None:
    c = parse_spec(_spec(campaign={"autopilots": ["ardupilot", "px4"], "samples": 2},
                         grid={"wind_speed_mps": [0.0, 5.0, 10.0]},
                         random={"gps_noise_m": {"uniform": [0.0, 2.0]}},
                         case=[{"scenario": "motor_failure", "combined": ["link_loss"]}]))
    # (1 scenario x 3 wind + 1 case) x 2 autopilots x 2 seeds x 2 samples
    assert len(c.runs) == 4 * 2 * 2 * 2
    assert len(set(c.run_ids)) == len(c.runs)
    winds = sorted({r["wind_speed_mps"] for r in c.runs if r["scenario"] == "battery_critical"})
    assert winds == [0.0, 5.0, 10.0]
    noise = [r["gps_noise_m"] for r in c.runs]
    assert all(0.0 <= x <= 2.0 for x in noise) and len(set(noise)) > 10
    mf = [r for r in c.runs if r["scenario"] == "motor_failure"]
    assert len(mf) == 8 and all(r["combined"] == ["link_loss"] for r in mf)
    # every run is fully determined by its dict, and its id is the hash of it
    again = parse_spec(_spec(campaign={"autopilots": ["ardupilot", "px4"], "samples": 2},
                             grid={"wind_speed_mps": [0.0, 5.0, 10.0]},
                             random={"gps_noise_m": {"uniform": [0.0, 2.0]}},
                             case=[{"scenario": "motor_failure", "combined": ["link_loss"]}]))
    assert again.runs == c.runs
    r0 = dict(c.runs[0])
    assert run_id(r0) == r0["run_id"]
    r0["seed"] += 1
    assert run_id(r0) != c.runs[0]["run_id"]


@pytest.mark.parametrize(("spec", "msg"), [
    ({"campaign": {"name": "x", "scenarios": ["nope"]}}, "campaign.scenarios: 'nope' unknown"),
    ({"campaign": {"name": "x", "colour": 1}}, "[campaign] unknown key(s) ['colour']"),
    (_spec(grid={"wind_mps": [1.0]}), "[grid] 'wind_mps' is not a run parameter"),
    (_spec(random={"wind_speed_mps": {"uniform": [5.0, 1.0]}}), "has lo > hi"),
    (_spec(random={"wind_speed_mps": {"gauss": [5.0, 1.0]}}), "want { uniform"),
    (_spec(fixed={"wind_speed_mps": 40.0}), "RunParams.wind_speed_mps: want a value in [0.0, "
                                            "25.0], got 40.0"),
    (_spec(fixed={"combined": ["meteor"]}), "'meteor' unknown"),
    (_spec(fixed={"gps_noise_m": 1.0}, grid={"gps_noise_m": [1.0]}), "in both [fixed] and"),
    (_spec(campaign={"seeds": [1.5]}), "campaign.seeds must be a list of integers"),
    ({"fixed": {}}, "needs a [campaign] table"),
])
def test_spec_errors_name_what_is_wrong(spec, msg) -> None:
    with pytest.raises(SpecError) as e:
        parse_spec(spec, "t.toml")
    assert msg in str(e.value) and "t.toml" in str(e.value)


def test_shipped_fault_spec_and_overrides() -> None:
    full = load_spec(FAULTS)
    from companion.scenarios import SCENARIOS

    # every scenario of the suite plus the six combined-fault cases, both autopilots, 20 seeds
    assert full.name == "faults" and len(full.runs) == (len(SCENARIOS) + 6) * 2 * 20
    ci = load_spec(FAULTS, CI_SIZE)
    assert len(ci.runs) == (5 + 6) * 2 * 3 >= 60
    assert {r["failure_agl_m"] for r in ci.runs} == {12.0}
    with pytest.raises(SpecError, match="override 'seeds=3'"):
        load_spec(FAULTS, ["seeds=3"])
    with pytest.raises(SpecError, match="not valid TOML"):
        bad = Path(os.environ.get("TMPDIR", "/tmp")) / f"bad-{os.getpid()}.toml"
        bad.write_text("[campaign\n")
        try:
            load_spec(bad)
        finally:
            bad.unlink()


def test_spec_world_dimension_and_named_worlds(aerial_data) -> None:
    from sitl import worlds
    from sitl.sim import SimConfig
    from sitl.world import SAFE_CLASSES
    from sitl.worlds import named_world

    c = load_spec(ROOT / "campaigns" / "worlds.toml", ["campaign.seeds=[1]"])
    assert sorted({r["world"] for r in c.runs}) == ["dem:opengeos_dtm", "procedural",
                                                     "real:report"]
    assert len(c.runs) == 3 * 3 * 2 and len(set(c.run_ids)) == len(c.runs)
    with pytest.raises(SpecError, match=r"no DEM .*nope\.tif; there: \['opengeos_dsm'"):
        parse_spec(_spec(fixed={"world": "dem:nope"}), "t.toml")
    with pytest.raises(SpecError, match="'real:x' unknown"):
        parse_spec(_spec(grid={"world": ["procedural", "real:x"]}), "t.toml")
    home = SimConfig(autopilot="ardupilot", seed=1).home
    real = named_world("real:report", 3, home)
    worlds._CACHE.clear()  # built again from the data, not the worker's copy
    again = named_world("real:report", 3, home)
    assert (real.image_bgr == again.image_bgr).all() and (real.labels == again.labels).all()
    assert real.image_bgr.shape == (8 * 360, 5 * 640, 3) and real.m_per_px == 0.1
    safe = np.isin(real.labels, list(SAFE_CLASSES)).mean()
    assert 0.2 < safe < 0.95  # real hazards and real safe ground
    dem = named_world("dem:opengeos_dtm", 1, home)
    assert dem.elevation_m is not None
    assert dem.elevation_at(home[0], home[1]) == pytest.approx(home[2], abs=1e-3)
    relief = float(dem.elevation_m.max() - dem.elevation_m.min())
    assert 1.0 < relief < 15.3  # the DTM spans 6.9-22.1 m


@pytest.mark.slow
@pytest.mark.campaign
def test_runs_on_real_texture_and_dem_worlds(aerial_data, tmp_path) -> None:
    from companion.campaign.execute import execute

    c = parse_spec({"campaign": {"name": "w", "scenarios": ["motor_failure"], "seeds": [1],
                                 "camera": [480, 270]},
                    "fixed": {"failure_agl_m": 12.0, "max_sim_s": 40.0, "world_seed": 2},
                    "grid": {"world": ["real:report", "dem:opengeos_dtm"]}})
    rows = [execute(p, str(tmp_path / "a")) for p in c.runs]
    assert [r["status"] for r in rows] == ["done", "done"], [r["traceback"] for r in rows]
    assert all(r["landing"] and r["touchdown_class"] for r in rows)
    assert rows[0]["trace_sha"] != rows[1]["trace_sha"]
    # the DEM run flew over its terrain: it came to rest at the ground height there (the
    # vehicle's own relative altitude in the tlog), not at the home's altitude
    from pymavlink import mavutil

    from sitl.sim import SimConfig
    from sitl.worlds import named_world

    home = SimConfig(autopilot="ardupilot", seed=1).home
    dem = named_world("dem:opengeos_dtm", 2, home)
    ground_m = dem.elevation_at(rows[1]["touchdown_lat_deg"], rows[1]["touchdown_lon_deg"]) - home[2]
    tlog = mavutil.mavlink_connection(str(Path(rows[1]["log_dir"]) / "link.tlog"))
    rel = []
    while (m := tlog.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        rel.append(m.relative_alt / 1000.0)
    assert abs(ground_m) > 0.5 and rel[-1] == pytest.approx(ground_m, abs=0.3)


def test_wilson_interval() -> None:
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson(60, 60)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.9398, abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)


# ---------------------------------------------------------------------- runner mechanics
def _fake_runs(behaviours):
    runs = []
    for i, b in enumerate(behaviours):
        p = {"scenario": "battery_critical", "autopilot": "ardupilot", "seed": i,
             "behaviour": b}
        p["run_id"] = run_id(p)
        runs.append(p)
    return runs


def test_scheduler_keeps_each_world_on_one_worker_and_steals_at_the_end() -> None:
    from companion.campaign.schedule import Scheduler, WorkerCache, world_key

    runs = []
    for seed in (1, 2, 3):
        for scen in ("pilot_override", "battery_critical", "gps_loss", "motor_failure"):
            p = {"scenario": scen, "autopilot": "ardupilot", "seed": seed, "combined": []}
            p["run_id"] = run_id(p)
            runs.append(p)
    q = Scheduler(runs)
    assert len(q) == 12
    workers = [WorkerCache(), WorkerCache()]
    gens = [0, 0]
    got: list[list[dict]] = [[], []]
    i = 0
    while q:
        w = workers[i]
        before = list(w.keys)
        r = q.take(w, [workers[1 - i]])
        gens[i] += world_key(r) not in before
        got[i].append(r)
        i = 1 - i
    assert sorted(r["run_id"] for g in got for r in g) == sorted(r["run_id"] for r in runs)
    # 3 worlds over 2 workers: one each, the third by one worker and stolen by the other at
    # the end (spec order handed out alternately made each worker generate all 3)
    assert gens == [2, 2]
    assert {r["seed"] for r in got[0][:4]} == {1} and {r["seed"] for r in got[1][:4]} == {2}
    # the landing scenarios (the longer runs) first in each world, else the spec order
    assert [r["scenario"] for r in got[0][:4]] == ["battery_critical", "motor_failure",
                                                  "pilot_override", "gps_loss"]


def test_hang_and_crash_are_rows_and_the_campaign_goes_on(tmp_path) -> None:
    from tests.campaign_fakes import fake_run

    runs = _fake_runs(["ok", "hang", "ok", "die", "raise", "ok", "ok", "ok"])
    t0 = time.perf_counter()
    s = run_local(runs, tmp_path, workers=2, timeout_s=12.0, target=fake_run)
    # the hang (a 3600 s sleep) was cut at its limit; a generous bound: a loaded machine
    # (make test spreads the suite over the cores beside other sessions) starts workers slowly
    assert time.perf_counter() - t0 < 300
    assert s.finished == 8 and not s.interrupted
    rows = {r["run_id"]: r for r in results.read_rows(tmp_path)}
    assert len(rows) == 8
    by = {p["behaviour"]: rows[p["run_id"]] for p in runs}
    assert by["hang"]["status"] == "hang" and "killed" in by["hang"]["traceback"]
    assert by["hang"]["wall_s"] >= 12.0
    assert by["die"]["status"] == "crash" and "exit code 3" in by["die"]["traceback"]
    assert by["raise"]["status"] == "crash"
    assert "Traceback" in by["raise"]["traceback"] and "no_such_scenario" in by["raise"][
        "traceback"]
    assert sum(r["status"] == "done" for r in rows.values()) == 5
    # resumable: everything is already there
    again = run_local(runs, tmp_path, workers=2, timeout_s=12.0, target=fake_run)
    assert again.skipped == 8 and again.finished == 0
    # a new run is the only one run
    more = runs + _fake_runs(["ok"] * 9)[8:]
    third = run_local(more, tmp_path, workers=1, timeout_s=12.0, target=fake_run)
    assert third.skipped == 8 and third.finished == 1
    assert results.read_table(tmp_path).num_rows == 9


def test_ctrl_c_stops_cleanly_and_keeps_finished_rows(tmp_path) -> None:
    code = (
        f"import sys; sys.path.insert(0, {str(ROOT)!r})\n"
        "from companion.campaign.runner import run_local\n"
        "from tests.campaign_fakes import fake_run\n"
        "from tests.test_campaign import _fake_runs\n"
        f"s = run_local(_fake_runs(['slow'] * 40), {str(tmp_path)!r}, workers=2, timeout_s=30, batch=100,\n"
        "              target=fake_run)\n"
        "print('interrupted', s.interrupted, s.finished)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT, preexec_fn=sigint_default)
    deadline = time.monotonic() + 240  # a loaded machine starts the workers slowly
    # wait until a few runs finished (progress lines on stderr), then Ctrl-C
    seen = 0
    assert p.stderr is not None
    while seen < 3 and time.monotonic() < deadline:
        line = p.stderr.readline()
        if line.startswith("["):
            seen += 1
    p.send_signal(signal.SIGINT)
    out, _err = p.communicate(timeout=30)
    assert "interrupted True" in out, out
    n = int(out.split()[-1])
    assert 3 <= n < 40
    assert results.read_table(tmp_path).num_rows == n


# ---------------------------------------------------------------------- the fault campaign
@pytest.fixture(scope="module")
def fault_campaign(tmp_path_factory):
    """The fault spec at CI size on 2 local worker processes."""
    d = tmp_path_factory.mktemp("faults")
    camp = load_spec(FAULTS, CI_SIZE)
    t0 = time.perf_counter()
    s = run_local(list(camp.runs), d, workers=2, timeout_s=camp.timeout_s)
    return camp, d, s, time.perf_counter() - t0


@pytest.mark.slow
@pytest.mark.campaign
def test_fault_campaign_on_local_processes(fault_campaign) -> None:
    camp, d, s, _wall = fault_campaign
    rows = results.read_rows(d)
    assert len(camp.runs) >= 60 and s.finished == len(camp.runs)
    assert {r["run_id"] for r in rows} == set(camp.run_ids)
    # the parameters are in the table as they were asked for
    want = {r["run_id"]: r for r in camp.runs}
    for r in rows:
        p = want[r["run_id"]]
        assert (r["scenario"], r["autopilot"], r["seed"]) == (p["scenario"], p["autopilot"],
                                                               p["seed"])
        assert r["p_wind_speed_mps"] == pytest.approx(p["wind_speed_mps"])
        assert (r["p_combined"] or []) == p["combined"]
    h = headline(rows)
    # the README's reliability claims
    assert h["crashes"] == 0 and h["hangs"] == 0, [
        (r["fault"], r["autopilot"], r["seed"], r["traceback"][-500:]) for r in rows
        if r["status"] != "done" or r["crashed"]]
    assert h["unsafe_commands"] == 0
    assert h["yields"] >= 6 and h["max_yield_latency_s"] <= 0.1 + 1e-6
    assert [(r["fault"], r["autopilot"], r["seed"], r["outcome"], r["notes"][-2:])
            for r in rows if not r["ok"]] == []
    assert h["app_errors"] == 0
    assert not math.isnan(h["safe_rate"]) and h["landings"] >= 30


@pytest.mark.slow
@pytest.mark.campaign
def test_fault_campaign_on_a_local_ray_cluster_matches(fault_campaign, tmp_path) -> None:
    pytest.importorskip("ray")
    from companion.campaign import ray_runner

    camp, d, _s, _wall = fault_campaign
    # the same parameters: 22 runs of the campaign, one per fault x autopilot, the seed with
    # the shortest flight in the local table (the Ray pass costs a third of the local one)
    local_rows = results.read_rows(d)
    best: dict[tuple[str, str], dict] = {}
    for r in sorted(local_rows, key=lambda r: (r["sim_s"], r["run_id"])):
        best.setdefault((r["fault"], r["autopilot"]), r)
    want = {r["run_id"] for r in best.values()}
    subset = [r for r in camp.runs if r["run_id"] in want]
    assert len(subset) == len(best) == 22
    ray = ray_runner.init(None, num_cpus=2)
    try:
        s = ray_runner.run_ray(subset, tmp_path, timeout_s=camp.timeout_s)
    finally:
        ray.shutdown()
    assert s.finished == len(subset)
    local = {r["run_id"]: r for r in local_rows}
    on_ray = results.read_rows(tmp_path)
    assert {r["run_id"] for r in on_ray} == {r["run_id"] for r in subset}
    # other processes (another hash seed, another host name space): bit-for-bit the same run
    diffs = [(r["run_id"], k, r[k], local[r["run_id"]][k]) for r in on_ray
             for k in DETERMINISTIC if r[k] != local[r["run_id"]][k]]
    assert diffs == []
    assert all(r["pid"] not in {x["pid"] for x in local.values()} for r in on_ray)


# ---------------------------------------------------------------------- the report
class _Plots(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.plots: dict[str, int] = {}
        self._cur: str | None = None
        self.links: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "svg" and a.get("class") == "plot":
            self._cur = a["data-plot"]
            self.plots[self._cur] = 0
        elif self._cur and a.get("class") == "pt":
            self.plots[self._cur] += 1
        elif tag == "a" and a.get("href"):
            self.links.append(a["href"])

    def handle_endtag(self, tag):
        if tag == "svg":
            self._cur = None


@pytest.mark.slow
@pytest.mark.campaign
def test_campaign_report_renders_with_its_plots(fault_campaign, tmp_path) -> None:
    _camp, d, _s, _wall = fault_campaign
    rows = results.read_rows(d)
    page = build_campaign_report(d, worst=5)
    p = _Plots()
    p.feed(page)
    assert set(p.plots) == {"safe_vs_wind", "safe_vs_agl", "touchdown_error", "latency_cdf"}
    assert all(n > 0 for n in p.plots.values()), p.plots
    # the CDF has one point per run with a latency, the histogram bars cover every distance
    n_lat = sum(r["trigger_to_first_command_s"] is not None for r in rows) + sum(
        r["yield_latency_s"] is not None for r in rows)
    assert p.plots["latency_cdf"] == n_lat
    assert "Safe rate" in page and "Failure modes" in page
    # the worst runs link to their own report pages, which exist
    assert len(p.links) == 5 and all((d / x).exists() for x in p.links)
    out = tmp_path / "report.html"
    out.write_text(page)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no chromium (apt-get install chromium): structural check only")
    shot = tmp_path / "shot.png"
    subprocess.run([chromium, "--headless=new", "--no-sandbox", "--disable-gpu",
                    "--hide-scrollbars", "--window-size=1100,1400", f"--screenshot={shot}",
                    out.as_uri()], check=True, capture_output=True, timeout=120)
    import cv2
    import numpy as np

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1400, 1100)
    # the data marks are drawn in #d62728 (BGR 40, 39, 214): they are on the rendered page
    red = np.all(np.abs(img.astype(int) - (40, 39, 214)) <= 12, axis=2)
    assert red.sum() > 500, red.sum()


def test_cli_refuses_bad_input_with_a_clear_error(tmp_path, capsys) -> None:
    from companion.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[campaign]\nname = "x"\nscenarios = ["battery_critical"]\n'
                   '[random]\nwind_speed_mps = { uniform = [9.0, 1.0] }\n')
    assert main(["campaign", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "[random] wind_speed_mps: uniform [9.0, 1.0] has lo > hi" in capsys.readouterr().err
    assert main(["campaign", str(FAULTS), "--out", str(tmp_path / "o"), "--set",
                 "fixed.wind_speed_mps=99"]) == 2
    assert "RunParams.wind_speed_mps: want a value in [0.0, 25.0], got 99.0" in (
        capsys.readouterr().err)
    assert main(["campaign", str(FAULTS), "--out", str(tmp_path / "o"), "--workers",
                 "0"]) == 2
    assert main(["campaign-report", str(tmp_path / "empty")]) == 2
    assert "no campaign results" in capsys.readouterr().err
