"""Issue 16 beside the real ArduCopter SITL (``../shared/firmware``): battery critical at 40 m
over a held-out real-texture world (:mod:`sitl.realworld`, ``report`` split: textures and
seeds nothing was tuned on; 3 x 3 composed worlds side by side, 192 x 108 m, so the 67 x 38 m
a 1280x720 80 deg camera sees from 40 m stays on the world), ``forcedland run`` unmodified (a
subprocess, synthetic camera rendered from the world at the firmware's own pose), from a
start point over a car park and one over a river bank; the touchdown (the firmware's SIM_STATE once it disarmed) is scored on
the world's labels with the 2 x 2 m footprint at the vehicle's heading: on safe ground, no
water, road, vehicle, building, person or canopy within 1 m (:func:`sitl.realworld.score_site`).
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

from tests.firmware_sitl import requires_firmware, start_firmware

pytestmark = requires_firmware

SPEEDUP = 4.0
HOME = (-35.363261, 149.165230, 584.0)
GUIDED = 4


class _Gcs:
    """SERIAL0 ground station: heartbeats, arming, GUIDED moves, SIM_STATE truth, texts."""

    def __init__(self, url: str) -> None:
        from pymavlink import mavutil

        self.m = mavutil.mavlink
        self.mav = mavutil.mavlink_connection(url.replace("tcpout://", "tcp:"),
                                              source_system=255, source_component=190)
        self.armed = False
        self.was_armed = False
        self.rel_alt_m = 0.0
        self.truth: tuple[float, float, float] | None = None  # lat, lon, yaw_rad
        self.texts: list[str] = []
        self._hb_t = 0.0

    def pump(self, seconds: float, until: Any = None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = time.monotonic()
            if now - self._hb_t >= 1.0 / SPEEDUP:
                self._hb_t = now
                self.mav.mav.heartbeat_send(self.m.MAV_TYPE_GCS, self.m.MAV_AUTOPILOT_INVALID,
                                            0, 0, 0)
            msg = self.mav.recv_match(blocking=True, timeout=0.02)
            if msg is not None and msg.get_srcSystem() == 1:
                name = msg.get_type()
                if name == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self.armed = bool(msg.base_mode & 0x80)
                    self.was_armed |= self.armed
                elif name == "GLOBAL_POSITION_INT":
                    self.rel_alt_m = msg.relative_alt / 1000.0
                elif name == "SIM_STATE":
                    lat = msg.lat_int / 1e7 if getattr(msg, "lat_int", 0) else msg.lat
                    lon = msg.lon_int / 1e7 if getattr(msg, "lon_int", 0) else msg.lon
                    self.truth = (float(lat), float(lon), float(msg.yaw))
                elif name == "STATUSTEXT":
                    self.texts.append(msg.text)
            if until is not None and until():
                return True
        return until is None

    def command(self, cmd: int, *p: float) -> None:
        ps = list(p) + [0.0] * (7 - len(p))
        self.mav.mav.command_long_send(1, 1, cmd, 0, *ps)

    def param(self, name: str, value: float) -> None:
        self.mav.mav.param_set_send(1, 1, name.encode(), value, self.m.MAV_PARAM_TYPE_REAL32)

    def interval(self, name: str, hz: float) -> None:
        self.command(self.m.MAV_CMD_SET_MESSAGE_INTERVAL,
                     getattr(self.m, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)


MOSAIC = (("roofs", "hedges", "plaza"), ("car_park", "river_bank", "road_edge"),
          ("tree_row", "car_park", "river_bank"))  # the start points on the middle row: what
# the camera sees stays on the world at any heading (frame half-diagonal 38.5 m)


def _mosaic(seed: int) -> tuple[Any, np.ndarray]:
    """The 3 x 3 world of :data:`MOSAIC` (report split, seeds ``seed``, ``seed`` + 1, ...) at
    the SITL home, and its labels."""
    from sitl.realworld import compose
    from sitl.world import World

    rows_img, rows_lab = [], []
    for i, row in enumerate(MOSAIC):
        tiles = [compose(layout, seed + 3 * i + j, "report") for j, layout in enumerate(row)]
        rows_img.append(np.concatenate([t.image_bgr for t in tiles], axis=1))
        rows_lab.append(np.concatenate([t.labels for t in tiles], axis=1))
    img, lab = np.concatenate(rows_img, axis=0), np.concatenate(rows_lab, axis=0)
    world = World(image_bgr=img, labels=lab, origin_lat_deg=HOME[0], origin_lon_deg=HOME[1],
                  m_per_px=tiles[0].gsd_m, ground_alt_amsl_m=HOME[2], name=f"mosaic_s{seed}")
    return world, lab


def _footprint_px(world: Any, lat: float, lon: float, yaw_rad: float, side_m: float
                  ) -> np.ndarray:
    """(4, 2) world px corners of a ``side_m`` square centred at lat/lon, at ``yaw_rad``."""
    n0, e0 = (float(v) for v in world.latlon_to_ned(lat, lon))
    h = side_m / 2.0
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    corners = [(n0 + c * a - s * b, e0 + s * a + c * b)
               for a, b in ((h, h), (h, -h), (-h, -h), (-h, h))]
    cols, rows = world.ned_to_px([n for n, _ in corners], [e for _, e in corners])
    return np.stack([np.asarray(cols, float), np.asarray(rows, float)], axis=1)


@pytest.mark.parametrize("where,start_ne_m", [("car_park", (0.0, -50.0)),
                                              ("river_bank", (2.0, 8.0))])
def test_battery_critical_over_a_held_out_real_texture_world_lands_safe_on_real_arducopter(
        tmp_path: Path, where: str, start_ne_m: tuple[float, float]) -> None:
    from sitl.realworld import WORLD_GSD_M, data_dir, score_site
    from sitl.world import save_world

    if not (data_dir() / "deepforest_test_tiled.tif").exists():
        pytest.skip("../shared/data/aerial/georef not available")
    world, labels = _mosaic(211)
    save_world(world, tmp_path / "world")
    logs = tmp_path / "logs"
    cfg = tmp_path / "fl.toml"
    cfg.write_text(f'[triggers]\noperator_socket = "{tmp_path / "op.sock"}"\n')
    no_batt_fs: dict[str, float] = {"BATT_FS_LOW_ACT": 0, "BATT_FS_CRT_ACT": 0}
    with start_firmware("arducopter", speedup=SPEEDUP, params=no_batt_fs) as fw:
        gcs = _Gcs(fw.gcs_url)
        app_log = (tmp_path / "app.log").open("wb")
        app = subprocess.Popen(
            [sys.executable, "-m", "companion.cli", "run", "--connect", fw.url, "--camera",
             f"world:{tmp_path / 'world'}", "--log-dir", str(logs), "--config", str(cfg)],
            stdout=app_log, stderr=subprocess.STDOUT, cwd=Path(__file__).resolve().parents[1])
        try:
            gcs.mav.mav.request_data_stream_send(1, 1, 0, 4, 1)
            gcs.interval("SIM_STATE", 5.0)
            armed = False
            for _ in range(120):  # a cold ArduCopter arms ≈ 44 s after boot: retry like a GCS
                gcs.mav.mav.set_mode_send(1, 1, GUIDED)
                gcs.command(gcs.m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                if gcs.pump(1.0, lambda: gcs.armed):
                    armed = True
                    break
            assert armed, f"never armed; texts: {gcs.texts[-5:]}"
            gcs.command(gcs.m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 40)
            assert gcs.pump(60, lambda: gcs.rel_alt_m > 38.0), f"takeoff: {gcs.rel_alt_m}"
            lat_s, lon_s = (float(v) for v in world.ned_to_latlon(*start_ne_m))
            target = (int(lat_s * 1e7), int(lon_s * 1e7))
            for _ in range(3):
                gcs.mav.mav.set_position_target_global_int_send(
                    0, 1, 1, gcs.m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b0000_1111_1111_1000,
                    target[0], target[1], 40.0, 0, 0, 0, 0, 0, 0, 0, 0)
                gcs.pump(1.0)

            def at_start() -> bool:
                if gcs.truth is None:
                    return False
                n, e = (float(v) for v in world.latlon_to_ned(gcs.truth[0], gcs.truth[1]))
                return math.hypot(n - start_ne_m[0], e - start_ne_m[1]) < 1.5
            assert gcs.pump(40, at_start), f"never reached the start point: {gcs.truth}"
            gcs.pump(2.0 / SPEEDUP)
            gcs.param("SIM_BATT_VOLTAGE", 10.0)  # 3.33 V/cell: the app's battery critical
            assert gcs.pump(120, lambda: not gcs.armed), f"never landed: {gcs.texts[-8:]}"
            gcs.pump(1.0)
        finally:
            app.send_signal(signal.SIGTERM)
            try:
                app.wait(15)
            except subprocess.TimeoutExpired:
                app.kill()
            app_log.close()
            gcs.mav.close()
    assert gcs.truth is not None
    lat, lon, yaw = gcs.truth
    poly = _footprint_px(world, lat, lon, yaw, 2.0)
    sc = score_site(labels, poly, 1.0 / WORLD_GSD_M)
    fl = [t for t in gcs.texts if t.startswith("FL")]
    print(f"\n{world.name} {where} start {start_ne_m}: touchdown at "
          f"{tuple(round(float(v), 1) for v in world.latlon_to_ned(lat, lon))} m NE, "
          f"truth {sc.truth}, hazards near {sc.hazard_near}, roof {sc.on_roof}; {fl[-4:]}")
    assert sc.safe and not sc.on_roof and not sc.hazard_near, (sc, fl)
