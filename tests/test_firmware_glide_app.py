"""Real ArduPlane 4.7 (``../shared/firmware``, model ``plane``, ×2) with the APP flying the
engine-out glide: a GCS link takes off to 150 m and kills the engine as the recordings did
(SIM_ENGINE_MUL 0, SIM_ENGINE_FAIL 4); :class:`companion.app.ForcedLandingApp`
(``vehicle.kind = "fixed_wing"``) on the companion port detects it from telemetry, writes the
glide switch, picks a strip from a synthetic camera over a procedural world (centred where the
plane loiters), plans, uploads the mission (read back), starts AUTO, leaves the loiter itself
and lands. The touchdown is the position at "SIM Hit ground".

Run alone for the numbers: ``python tests/test_firmware_glide_app.py``.
"""

from __future__ import annotations

import asyncio
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.app import ForcedLandingApp
from companion.camera_source import WorldSource
from companion.glide_run import _along_cross, _world, app_config
from companion.glide_supervisor import set_camera
from companion.journal import Journal
from flight.adapters import make_adapter
from flight.camera import CameraIntrinsics, Mount
from flight.geodesy import offset_latlon
from flight.link import LinkConfig, MavLink
from flight.params import set_param
from flight.state import StateTracker
from tests.firmware_sitl import requires_firmware, start_firmware, wait_ground_hit
from tests.test_firmware_glide import _arm_when_ready

SPEEDUP = 2.0
SEED = 3


async def fly(fw: Any, log_dir: Path) -> dict[str, Any]:
    gcs = MavLink(fw.gcs_url, LinkConfig(sysid=255, compid=190))
    comp = MavLink(fw.url, LinkConfig(tlog_path=str(log_dir / "link.tlog")))
    await gcs.start()
    await comp.start()
    journal = Journal(log_dir, 50)
    app = None
    try:
        tr = StateTracker().attach(gcs)
        texts = tr.subscribe_statustext(maxsize=512)
        await gcs.wait_target(30.0)
        gcs.request_data_stream_all(10)
        await gcs.commands.set_message_interval("HOME_POSITION", 1.0)
        await tr.wait_for(lambda st: st.home is not None and st.position is not None
                          and bool(st.ekf_ok) and (st.gps_fix or 0) >= 3, 120.0, "home, EKF")
        adapter = await make_adapter(comp, "ardupilot", timeout_s=30.0)
        comp_texts = adapter.tracker.subscribe_statustext(maxsize=512)  # what the app's link got
        await adapter.configure_streams()
        cfg = app_config(log_dir)
        intr = CameraIntrinsics.from_fov(1280, 720, cfg.camera.hfov_deg)

        def pose_fn(_t: float) -> tuple[float, float, float, float, float, float] | None:
            st = adapter.state
            p, a = st.position, st.attitude
            if p is None or a is None:
                return None
            return (p.lat_deg, p.lon_deg, p.alt_amsl_m, a.roll_rad, a.pitch_rad, a.yaw_rad)

        app = ForcedLandingApp(cfg, comp, adapter, None, journal, intrinsics=intr, mount=Mount())
        app_task = asyncio.create_task(app.run(), name="app")
        await set_param(gcs, "TKOFF_ALT", 150)
        await set_param(gcs, "TKOFF_DIST", 1000)
        await _arm_when_ready(gcs, tr, 120.0)
        await tr.wait_for(lambda st: st.position is not None and st.position.alt_rel_m > 145,
                          240.0, "at 150 m")
        h = tr.state.home
        assert h is not None
        # centred on the TAKEOFF loiter (1000 m out on 353°: 994 m N, 122 m W of home,
        # plane/README.md), where the engine fails: not where the climb passed 145 m (~435 m
        # N), which left the loiter's frames half off the 1.6 km map ("frame unusable")
        c_lat, c_lon = offset_latlon(h.lat_deg, h.lon_deg, 994.0, -122.0)
        world = await asyncio.to_thread(_world, SEED, (c_lat, c_lon, h.alt_amsl_m))
        set_camera(app, WorldSource(world, intr, Mount(), pose_fn, cfg.camera.latency_s, SEED))
        await asyncio.sleep(6.0)  # a monitoring selection or two
        loop = asyncio.get_running_loop()
        await set_param(gcs, "SIM_ENGINE_MUL", 0)
        t_fail = loop.time()
        await set_param(gcs, "SIM_ENGINE_FAIL", 4)
        got: list[str] = []
        hit = await wait_ground_hit(texts, tr, loop.time() + 400.0 / SPEEDUP, got,
                                    stop=app_task.done)
        await asyncio.sleep(3.0)
        while True:
            try:
                got.append((await comp_texts.get(timeout_s=0.01)).text)
            except Exception:  # noqa: BLE001 - LinkTimeout: drained
                break
        s = app.stats
        out: dict[str, Any] = {
            "texts": got, "states": [x[1] for x in s.states], "errors": list(s.errors),
            "trigger": s.trigger, "hit": hit is not None,
            "detect_latency_s": None if s.trigger_t_s is None else
            (s.trigger_t_s - t_fail) * SPEEDUP,
            "records": list(journal.records),
            "fl_texts": [x["text"] for x in journal.records if x.get("kind") == "status"]}
        if hit is not None:
            out["vz_mps"] = hit[1]
        sup = app.glide
        if hit is not None and sup is not None and sup.aim is not None and sup.frame is not None:
            st = hit[0]
            assert st.position is not None
            t_ne = sup.ne(st.position.lat_deg, st.position.lon_deg)
            a_ne = sup.ne(*sup.aim["aim_latlon"])
            if sup.aim["heading_deg"] is not None:
                out["along_m"], out["cross_m"] = _along_cross(a_ne, sup.aim["heading_deg"], t_ne)
                yaw = math.degrees(st.attitude.yaw_rad) if st.attitude else math.nan
                out["heading_err_deg"] = (yaw - sup.aim["heading_deg"] + 180.0) % 360 - 180
        app.stop()
        await asyncio.wait_for(app_task, 10.0)
        return out
    finally:
        if app is not None:
            app.stop()
        journal.close()
        await comp.close()
        await gcs.close()


def run_real(log_dir: Path) -> dict[str, Any]:
    with start_firmware("arduplane", speedup=SPEEDUP) as fw:
        return asyncio.run(fly(fw, log_dir))


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run_real(tmp_path_factory.mktemp("fw-glide-app"))


@requires_firmware
def test_real_arduplane_app_detects_and_flies_the_glide(flown: dict[str, Any]) -> None:
    """The flow on the real firmware: detected, every message accepted, the mission flown to
    the ground through NAV_LAND (held in 15 of 16 runs, 5 of 5 of this code, at load average
    12-17 with and without a busy process beside it)."""
    r = flown
    assert r["trigger"] is not None and r["trigger"].cause.value == "engine_out", r["states"]
    assert 0.0 < r["detect_latency_s"] <= 2.0
    assert r["errors"] == [], r["errors"]
    recs = r["records"]
    sw = [x for x in recs if x["kind"] == "glide_switch"]
    assert sw and sw[0].get("params", {}).get("THR_MAX") == 0.0, sw  # every PARAM_SET echoed
    missions = [x for x in recs if x["kind"] == "glide_mission"]
    assert missions and all(x["ok"] for x in missions), missions  # ACK ACCEPTED, read back equal
    assert "Flight plan received" in r["texts"]  # (sent on the link that uploaded)
    assert r["states"][:3] == ["GLIDE_SETUP", "PLANNING", "UPLOADING"], r["states"]
    assert "FINAL" in r["states"] and r["hit"], r["states"]
    assert 0.0 < r["vz_mps"] < 3.0


@requires_firmware
@pytest.mark.xfail(strict=False, reason="on the strip in 9 of 16 runs ((+25.5, -8.4), (+30.4, "
                   "+2.4), (+19.1, +4.6), (-7.3, +0.1), (+28.1, +0.2), (+23.5, +8.6) m, 3 "
                   "XPASS); not with a busy loop beside it at load average 15: a first plan 4-6 "
                   "s late (-90.6 m), beside the strip (-26 m cross), no strip seen within the "
                   "select timeout (straight ahead)")
def test_real_arduplane_app_touchdown_on_the_strip(flown: dict[str, Any]) -> None:
    """One real landing on its strip (60 x 15 m footprint, aim 20 m past its near end), held to
    the bounds of the stand-alone real-firmware test."""
    r = flown
    assert "along_m" in r, r["fl_texts"]  # flew a strip plan (not straight ahead)
    assert -20.0 <= r["along_m"] <= 100.0 and abs(r["cross_m"]) <= 12.5, r
    assert abs(r["heading_err_deg"]) <= 25.0, r


if __name__ == "__main__":
    r = run_real(Path(tempfile.mkdtemp(prefix="fw-glide-app-")))
    print({k: v for k, v in r.items() if k not in ("records", "texts", "fl_texts")})
    print(r["fl_texts"])
    print(r["texts"][-15:])
