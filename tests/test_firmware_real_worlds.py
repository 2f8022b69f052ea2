"""Issue 16 beside the real firmwares (``../shared/firmware``): battery critical at 40 m over a
world of real aerial textures the classifier never trained on, from start points over its
hazards (car park, roofs, river, road, tree row); ``forcedland run`` (unmodified, a subprocess,
the synthetic camera rendered at the firmware's truth) picks a site and lands; each touchdown
is scored on the world's labels with the 2 m footprint.

The world is a 3 x 3 mosaic of the held-out ``report`` split's layouts (:mod:`sitl.realworld`,
seed :data:`SEED`, not one the selector was tuned or reported on), 192 x 108 m at 10 cm/px,
centred on the firmware's home. ArduCopter: one boot, one ``forcedland run``, three flights
(the app back to MONITORING when airborne again, as on a day of flying); PX4 SIH: its battery
failure injected (its own failsafe Hold → Land, which the app takes over), a fresh boot each
flight. The figures (touchdown class, the hazards within 1 m) are printed; the test needs the
footprint on safe ground.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.firmware_gcs import Gcs
from tests.firmware_sitl import requires_firmware, start_firmware

pytestmark = requires_firmware

SPEEDUP = 4.0
SEED = 231
AGL_M = 40.0
FOOTPRINT_M = 2.0
ROOT = Path(__file__).resolve().parents[1]
HOMES = {"arducopter": (-35.363261, 149.165230, 584.0), "px4": (47.397743, 8.545594, 488.0)}
# (row, col) of the mosaic, north row first; the middle tile is the home's
MOSAIC = (("road_edge", "car_park", "roofs"),
          ("tree_row", "hedges", "river_bank"),
          ("plaza", "hedges", "road_edge"))
FLIGHTS = {"arducopter": ("car_park", "roofs", "river_bank"), "px4": ("road_edge", "tree_row")}


def _mosaic(home: tuple[float, float, float]) -> Any:
    """The 3 x 3 world of :data:`MOSAIC` (each tile its own layout seed) as a sitl World."""
    from sitl.realworld import compose
    from sitl.world import World

    tiles = [[compose(lay, SEED + 10 * r + c, "report") for c, lay in enumerate(row)]
             for r, row in enumerate(MOSAIC)]
    img = np.concatenate([np.concatenate([t.image_bgr for t in row], axis=1) for row in tiles])
    lab = np.concatenate([np.concatenate([t.labels for t in row], axis=1) for row in tiles])
    gsd = tiles[0][0].gsd_m
    return World(image_bgr=np.ascontiguousarray(img), labels=np.ascontiguousarray(lab),
                 origin_lat_deg=home[0], origin_lon_deg=home[1], m_per_px=gsd,
                 ground_alt_amsl_m=home[2], name=f"report_mosaic_s{SEED}")


def _start_point(world: Any, layout: str) -> tuple[float, float]:
    """(lat, lon) over the hazards of ``layout``'s tile: the centroid of its hazard pixels."""
    from sitl.realworld import HAZARD_CLASSES

    (r, c), = [(r, c) for r, row in enumerate(MOSAIC) for c, lay in enumerate(row)
               if lay == layout and (r, c) != (2, 2)]
    th, tw = world.labels.shape[0] // 3, world.labels.shape[1] // 3
    tile = world.labels[r * th:(r + 1) * th, c * tw:(c + 1) * tw]
    ys, xs = np.nonzero(np.isin(tile, list(HAZARD_CLASSES)))
    assert len(xs), f"{layout}: no hazard in its tile"
    lat, lon = world.px_to_latlon(c * tw + float(xs.mean()), r * th + float(ys.mean()))
    return float(lat), float(lon)


def _score(world: Any, lat: float, lon: float, heading_deg: float) -> Any:
    """The touchdown's 2 m footprint (turned to the heading) on the world's labels, 1 m margin."""
    from sitl.realworld import score_site

    col, row = world.latlon_to_px(lat, lon)
    h = math.radians(heading_deg)
    fwd = np.array([math.sin(h), -math.cos(h)])  # north-up raster: +row is south
    right = np.array([math.cos(h), math.sin(h)])
    half = FOOTPRINT_M / 2 / world.m_per_px
    corners = [np.array([col, row]) + half * (a * fwd + b * right)
               for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    return score_site(world.labels, np.array(corners), 1.0 / world.m_per_px)


def _app(fw_url: str, world_dir: Path, logs: Path, out: Any) -> subprocess.Popen[bytes]:
    import os
    extra = os.environ.get("FL_TEST_CONFIG")
    return subprocess.Popen([sys.executable, "-m", "companion.cli", "run", "--connect", fw_url,
                             "--camera", f"world:{world_dir}", "--log-dir", str(logs)]
                            + (["--config", extra] if extra else []),
                            stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)


def _stop(app: subprocess.Popen[bytes]) -> None:
    app.send_signal(signal.SIGTERM)
    try:
        app.wait(15)
    except subprocess.TimeoutExpired:
        app.kill()


def _arm_and_climb(gcs: Gcs, kind: str, home_alt_m: float) -> None:
    guided = 4 if kind == "arducopter" else None
    for _ in range(120):  # a cold ArduCopter accepts arming ≈ 44 s after boot: retry
        if guided is not None:
            gcs.mav.mav.set_mode_send(1, 1, guided)
        gcs.command(gcs.m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if gcs.pump(1.0, lambda: gcs.armed):
            break
    assert gcs.armed, f"never armed; texts: {gcs.texts[-5:]}"
    alt = AGL_M if kind == "arducopter" else home_alt_m + AGL_M  # PX4: AMSL
    gcs.command(gcs.m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan if kind == "px4" else 0,
                math.nan if kind == "px4" else 0, math.nan if kind == "px4" else 0, alt)
    assert gcs.pump(60, lambda: gcs.rel_alt_m > AGL_M - 2.0), f"takeoff: {gcs.rel_alt_m} m"


def _fly_to(gcs: Gcs, kind: str, lat: float, lon: float, home_alt_m: float) -> None:
    from flight.geodesy import horizontal_m

    if kind == "arducopter":  # GUIDED: a position target (relative altitude)
        gcs.mav.mav.set_position_target_global_int_send(
            0, 1, 1, gcs.m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
            int(lat * 1e7), int(lon * 1e7), AGL_M, 0, 0, 0, 0, 0, 0, 0, 0)
    else:  # PX4: DO_REPOSITION (AMSL)
        gcs.mav.mav.command_int_send(1, 1, gcs.m.MAV_FRAME_GLOBAL, gcs.m.MAV_CMD_DO_REPOSITION,
                                     0, 0, -1, 1, 0, math.nan, int(lat * 1e7), int(lon * 1e7),
                                     home_alt_m + AGL_M)

    def there() -> bool:
        return (gcs.lat_deg is not None and gcs.lon_deg is not None
                and horizontal_m(gcs.lat_deg, gcs.lon_deg, lat, lon) < 2.0)

    assert gcs.pump(60, there), f"never reached the start point ({gcs.lat_deg}, {gcs.lon_deg})"
    gcs.pump(3.0 / SPEEDUP)  # settle


def _flight(gcs: Gcs, kind: str, world: Any, layout: str, t_trigger: list[float]) -> Any:
    """Climb, go over ``layout``'s hazards, battery critical, wait for the touchdown: its score."""
    home_alt = HOMES[kind][2]
    _arm_and_climb(gcs, kind, home_alt)
    lat, lon = _start_point(world, layout)
    _fly_to(gcs, kind, lat, lon, home_alt)
    t_trigger.append(time.monotonic())
    if kind == "arducopter":
        gcs.param("SIM_BATT_VOLTAGE", 10.0)  # 3.33 V/cell: the app's battery critical
    else:  # FAILURE_UNIT_SYSTEM_BATTERY (100), FAILURE_TYPE_OFF (1)
        gcs.command(gcs.m.MAV_CMD_INJECT_FAILURE, 100, 1, 0)
    assert gcs.pump(150, lambda: not gcs.armed), (
        f"{layout}: not landed; texts {[t for _, t in gcs.texts[-10:]]}")
    gcs.pump(0.5)
    assert gcs.lat_deg is not None and gcs.lon_deg is not None
    return _score(world, gcs.lat_deg, gcs.lon_deg, gcs.heading_deg)


def _report(kind: str, layout: str, s: Any, gcs: Gcs, since: float) -> str:
    from sitl.world import COARSE_CLASSES

    fl = [t for w, t in gcs.texts if w >= since and t.startswith("FL:")]
    return (f"{kind} over {layout}: touchdown on {COARSE_CLASSES.get(s.truth, s.truth)}, "
            f"footprint on safe ground {s.on_safe_ground}, roof {s.on_roof}, hazards within 1 m "
            f"{[COARSE_CLASSES.get(c, c) for c in s.hazard_near]}; app said {fl[:6]}")


@pytest.mark.parametrize("kind", ["arducopter", "px4"])
def test_battery_critical_over_real_texture_hazards_lands_on_safe_ground(
        kind: str, tmp_path: Path) -> None:
    from sitl.world import save_world

    home = HOMES[kind]
    world = _mosaic(home)
    world_dir = tmp_path / "world"
    save_world(world, world_dir)
    results: list[tuple[str, Any, str]] = []
    t_trigger: list[float] = []
    if kind == "arducopter":
        # the firmware's own battery failsafe off (its flag would stay set and refuse the next
        # arming: "Arm: Battery failsafe"): the trigger is the app's
        params = {"BATT_LOW_VOLT": 0, "BATT_CRT_VOLT": 0, "BATT_FS_LOW_ACT": 0,
                  "BATT_FS_CRT_ACT": 0}
        with start_firmware(kind, speedup=SPEEDUP, params=params) as fw:
            gcs = Gcs(fw.gcs_url, SPEEDUP)
            gcs.mav.mav.request_data_stream_send(1, 1, 0, 4, 1)
            out = (tmp_path / "app.log").open("wb")
            app = _app(fw.url, world_dir, tmp_path / "logs", out)
            try:
                for layout in FLIGHTS[kind]:
                    gcs.param("SIM_BATT_VOLTAGE", 12.6)  # a fresh battery for this flight
                    gcs.pump(1.0)
                    s = _flight(gcs, kind, world, layout, t_trigger)
                    results.append((layout, s, _report(kind, layout, s, gcs, t_trigger[-1])))
                    print(results[-1][2], file=sys.__stderr__)
            finally:
                _stop(app)
                out.close()
                gcs.close()
    else:
        for i, layout in enumerate(FLIGHTS[kind]):
            with start_firmware(kind, speedup=SPEEDUP) as fw:
                gcs = Gcs(fw.gcs_url, SPEEDUP)
                out = (tmp_path / f"app{i}.log").open("wb")
                app = _app(fw.url, world_dir, tmp_path / f"logs{i}", out)
                try:
                    gcs.pump(2.0)
                    s = _flight(gcs, kind, world, layout, t_trigger)
                    results.append((layout, s, _report(kind, layout, s, gcs, t_trigger[-1])))
                    print(results[-1][2], file=sys.__stderr__)
                finally:
                    _stop(app)
                    out.close()
                    gcs.close()
    assert len(results) == len(FLIGHTS[kind])
    assert [line for _, s, line in results if not s.on_safe_ground or s.on_roof] == []
