"""Issue 15, elevation in the world: the scenes (sitl.world.scenes), the vehicle's DEM of them
(sitl.world.save_dem -> companion.depth.DemDepth) and its checks, then the closed-loop runs
with depth (0 touchdowns on the roof / bank / hedge) and without (what mono alone does, as
bench/scenarios.py prints it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.depth import DemDepth
from sitl.world import BUILDING, OTHER, VEGETATION, save_dem
from sitl.world.scenes import SCENES, elevation_scene, slope_deg_at
from vision.hazard_fusion import platform_drop_m

HOME = (-35.363261, 149.165230, 584.0)


def test_platform_drop_sees_a_roof_not_a_field_a_courtyard_or_a_hill() -> None:
    flat = np.zeros((81, 81))
    roof = flat.copy()
    roof[26:54, 30:51] = 5.0  # 14 m x 10.5 m at 0.5 m cells
    assert platform_drop_m(roof) == pytest.approx(5.0)
    assert platform_drop_m(flat) == 0.0
    court = flat.copy()  # a field enclosed by 1.5 m hedges: the ring is higher, not lower
    court[20, 20:61] = court[60, 20:61] = court[20:61, 20] = court[20:61, 60] = 1.5
    assert platform_drop_m(court) == 0.0
    r, _c = np.mgrid[0:81, 0:81]
    hill = r * 0.5 * math.tan(math.radians(10.0))
    assert platform_drop_m(hill) == 0.0
    assert 4.5 <= platform_drop_m(roof + hill) <= 7.0  # (the lower quartile is downhill)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[object, DemDepth]]:
    out = {}
    for kind in SCENES:
        sc = elevation_scene(kind, 3, *HOME)
        path = tmp_path_factory.mktemp(kind) / "dem.tif"
        save_dem(sc.world, path, 0.5)
        out[kind] = (sc, DemDepth(str(path)))
    return out


@pytest.mark.parametrize("kind,cls,why", [("roof_lawn", BUILDING, "raised"),
                                          ("steep_bank", OTHER, "slope"),
                                          ("hedge", VEGETATION, "roughness")])
def test_dem_refuses_the_hazard_and_takes_the_lawn(scenes, kind, cls, why) -> None:
    sc, dem = scenes[kind]
    w = sc.world
    n, e = sc.hover_ne_m
    lat, lon = (float(x) for x in w.ned_to_latlon(n, e))
    assert w.label_at(lat, lon) == cls  # the hazard is under the hover point, labelled
    assert w.label_at(*(float(x) for x in w.ned_to_latlon(n * 0.5, e * 0.5))) == 1  # lawn
    reason = dem.check_site(lat, lon, 2.0)
    assert reason is not None and why in reason, reason
    lawn = dem.check_site(*(float(x) for x in w.ned_to_latlon(n * 0.6, e * 0.6)), 2.0)
    assert lawn is None
    # the DEM is the world's surface (bilinear at 0.5 m cells)
    assert dem.height_at(lat, lon) == pytest.approx(w.elevation_at(lat, lon), abs=0.6)


def test_bank_is_steeper_than_the_footpad_limit_and_the_hillside_is_not(scenes) -> None:
    sc, _ = scenes["steep_bank"]
    lat, lon = (float(x) for x in sc.world.ned_to_latlon(*sc.hover_ne_m))
    assert slope_deg_at(sc.world, lat, lon) == pytest.approx(26.6, abs=1.0)
    hs, dem = scenes["hillside"]
    # the hover region: 12-22 m above the home on the 10 deg slope (trees and roofs on top)
    ang = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    pts = [(100.0 * math.cos(a), 100.0 * math.sin(a)) for a in ang]
    inside = [p for p in pts if hs.hover_region(np.array([p[0]]), np.array([p[1]]))[0]]
    assert len(inside) > 10
    up = [dem.height_at(*(float(x) for x in hs.world.ned_to_latlon(*p))) - HOME[2]
          for p in inside]
    assert 12.0 <= float(np.median(up)) <= 22.5
    slopes = [slope_deg_at(hs.world, *(float(x) for x in hs.world.ned_to_latlon(*p)))
              for p in inside]
    assert float(np.median(slopes)) == pytest.approx(10.0, abs=1.5)


# ------------------------------------------------------------------ closed loop (seeded)
# (scenario, seed) on ArduPilot without depth: (outcome, hazard under the footprint, safe), as
# bench/scenarios.py prints them (with the surroundings stage, on by default since session 6,
# mono keeps off the green roof on this seed too — its straight edges and cast shadow — where
# without it mono landed on the roof; the bank's shading and the hedge's colour keep mono off
# them on this seed; on the hillside it lands safely, off)
MONO = {("roof_lawn", 1): ("landed", "", True),
        ("steep_bank", 1): ("landed", "", True),
        ("hedge", 1): ("landed", "", True),
        ("hillside", 1): ("landed", "", True)}


def _with_depth(tmp_path, name: str, seed: int) -> None:
    from companion.scenarios import run_scenario

    dem = run_scenario(name, "ardupilot", seed, tmp_path / "dem", depth=True)
    assert not dem.crashed, dem.notes
    assert dem.depth is True
    assert dem.outcome == "landed" and dem.touchdown_safe, (dem.outcome, dem.touchdown_class)
    assert dem.touchdown_on == "", dem.touchdown_on
    assert dem.distance_to_site_m is not None and dem.distance_to_site_m < 1.0
    assert any("depth from DEM" in n for n in _notes(dem)), "the app did not say it has a DEM"


def _without_depth(tmp_path, name: str, seed: int) -> None:
    from companion.scenarios import run_scenario

    mono = run_scenario(name, "ardupilot", seed, tmp_path / "mono", depth=False)
    assert not mono.crashed, mono.notes
    assert any("no depth" in n for n in _notes(mono))
    assert (mono.outcome, mono.touchdown_on, mono.touchdown_safe) == MONO[(name, seed)]


def test_roof_lawn_with_depth_and_mono_lands_on_the_lawn(tmp_path) -> None:
    _with_depth(tmp_path, "roof_lawn", 1)
    _without_depth(tmp_path, "roof_lawn", 1)


@pytest.mark.parametrize("name", ["steep_bank", "hedge", "hillside"])
def test_elevation_scenario_with_depth_lands_safe(tmp_path, name) -> None:
    _with_depth(tmp_path, name, 1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["steep_bank", "hedge", "hillside"])
def test_elevation_scenario_without_depth_is_what_the_bench_prints(tmp_path, name) -> None:
    _without_depth(tmp_path, name, 1)


def _notes(r) -> list[str]:
    import json
    from pathlib import Path

    out = []
    p = Path(r.log_dir) / "journal.jsonl"
    if p.exists():
        for line in p.read_text().splitlines():
            rec = json.loads(line)
            if rec.get("kind") == "note":
                out.append(str(rec.get("text", "")))
    return out
