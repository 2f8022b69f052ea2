"""companion.app on virtual time against the simulator: operator trigger over MAVLink, a
failing vision stage that must not stop the landing, the replay of a recording."""

from __future__ import annotations

import asyncio
import math

import pytest

from companion.app import MAV_CMD_USER_1, ForcedLandingApp
from companion.config import AppConfig, LogConfig
from companion.journal import Journal, read_journal
from companion.replay import replay_tlog
from companion.statemachine import State
from sitl import vtime


async def _setup(tmp_path, camera=None, finder=None):
    from flight.adapters import make_adapter
    from flight.link import LinkConfig, MavLink
    from flight.telemetry import FlightMode
    from sitl.harness import TwoLinks
    from sitl.sim import SimConfig, Simulator

    sim = Simulator(SimConfig(autopilot="ardupilot", seed=3))
    links = TwoLinks(sim)
    await links.__aenter__()
    gl = MavLink(links.gcs, LinkConfig(sysid=255, compid=190, timesync_hz=0))
    cl = MavLink(links.comp, LinkConfig())
    await gl.start()
    await cl.start()
    gcs = await make_adapter(gl, "ardupilot")
    comp = await make_adapter(cl, "ardupilot")
    cfg = AppConfig(log=LogConfig(log_dir=str(tmp_path)))
    app = ForcedLandingApp(cfg, cl, comp, camera, Journal(tmp_path), vtime=True, finder=finder)
    task = asyncio.create_task(app.run())
    await gcs.wait_state(lambda s: s.position is not None and s.home is not None, 30, "pos")
    await gcs.set_mode(FlightMode.GUIDED)
    await gcs.arm()
    await gcs.takeoff(20.0)
    return sim, links, gl, cl, gcs, app, task


async def _teardown(links, gl, cl, app, task):
    app.stop()
    await asyncio.wait_for(task, 5)
    await gl.close()
    await cl.close()
    await links.__aexit__(None, None, None)


def test_operator_trigger_over_mavlink_lands_in_place_without_camera(tmp_path) -> None:
    async def main():
        sim, links, gl, cl, gcs, app, task = await _setup(tmp_path)
        ack = await gcs.cmd.command_long(MAV_CMD_USER_1, [0] * 7, target=(245, 191))
        assert ack.accepted
        await vtime.wait_for(lambda: app.machine.state == State.LANDED, 60.0, "LANDED")
        state = app.machine.state
        truth = sim.truth
        await _teardown(links, gl, cl, app, task)
        return state, truth, app.stats

    state, truth, stats = vtime.run(main())
    assert state == State.LANDED
    assert truth.alt_rel_m < 0.5
    assert stats.trigger is not None and stats.trigger.cause.value == "operator"
    recs = read_journal(tmp_path)
    texts = [r["text"] for r in recs if r["kind"] == "status"]
    assert texts[0] == "FL: operator request — forced landing"
    assert "FL: camera dead — landing in place" in texts
    assert stats.task_errors == 0


class _BrokenFinder:
    """A vision stage that raises on every frame."""

    def find(self, *a, **k):
        raise RuntimeError("boom")

    def verify(self, *a, **k):
        raise RuntimeError("boom")


def test_vision_fault_does_not_stop_the_landing(tmp_path) -> None:
    from companion.camera_source import Frame

    class Cam:
        intrinsics = None
        name = "fake"

        async def capture(self, after_t_s, timeout_s):
            import numpy as np

            return Frame(after_t_s, np.zeros((72, 128, 3), np.uint8), 1)

        def close(self):
            pass

    async def main():
        sim, links, gl, cl, gcs, app, task = await _setup(tmp_path, Cam(), _BrokenFinder())
        app.request_operator("test")
        await vtime.wait_for(lambda: app.machine.state == State.LANDED, 120.0, "LANDED")
        state = app.machine.state
        alive = not task.done()
        await _teardown(links, gl, cl, app, task)
        return state, alive, app.stats

    state, alive, stats = vtime.run(main())
    assert alive, "the app task must survive a failing vision stage"
    assert state == State.LANDED
    assert stats.task_errors >= 1 and "RuntimeError: boom" in stats.errors[0]
    texts = [r["text"] for r in read_journal(tmp_path) if r["kind"] == "status"]
    assert any(t.startswith("FL: internal error (vision select)") for t in texts)


def test_replay_battery_failsafe(sitl_data) -> None:
    lines = list(replay_tlog(sitl_data / "battery_failsafe.tlog", AppConfig()))
    trig = [x for x in lines if x["kind"] == "trigger" and x["severity"] == "CRITICAL"]
    assert trig and trig[0]["cause"] == "battery"
    assert 67.0 <= trig[0]["t_rel_s"] <= 68.0
    states = [x["to"] for x in lines if x["kind"] == "state"]
    # no camera in replay: the selection finds it dead and the app lands in place
    assert states == ["TRIGGERED", "SELECTING", "LANDING_IN_PLACE", "LANDED"]
    acts = [x for x in lines if x["kind"] == "action"]
    # the low-battery RTL at 57.1 s is only watched; the critical level starts the landing
    assert acts[0]["text"] == "FL: battery low — watching"
    assert 57.0 <= acts[0]["t_rel_s"] <= 57.4
    after = [a for a in acts if a["t_rel_s"] >= trig[0]["t_rel_s"]]
    assert after[0]["text"] == "FL: battery critical — forced landing"
    land = next(a for a in acts if a["action"] == "LandHere")
    assert land["reason"] == "camera dead" and land["t_rel_s"] == trig[0]["t_rel_s"]
    # the low-battery RTL is the autopilot's failsafe; its LAND failsafe at 75.3 s is the
    # mode we asked for (ours: nobody to yield to, nothing to report)
    modes = [(x["who"], x["mode"]) for x in lines if x["kind"] == "mode"]
    assert modes == [("failsafe", "RTL")]
    assert all(math.isfinite(x["t_rel_s"]) for x in lines)


def test_replay_nominal_does_nothing(sitl_data) -> None:
    assert [x for x in replay_tlog(sitl_data / "nominal.tlog", AppConfig())
            if x["kind"] != "mode"] == []


@pytest.mark.parametrize("name", ["gps_loss"])
def test_replay_gps_loss_lands_in_place(sitl_data, name) -> None:
    lines = list(replay_tlog(sitl_data / f"{name}.tlog", AppConfig()))
    acts = [x for x in lines if x["kind"] == "action"]
    assert any(a["action"] == "LandHere" for a in acts)
    assert not any(a["action"] == "Reposition" for a in acts)


def test_reach_works_from_the_vision_worker_thread_on_a_real_loop(tmp_path) -> None:
    """The vision worker gets a frozen reach snapshot taken on the control loop (never a
    callback into the app): in a worker thread it answers from what it was given — and a
    later change of the app's state does not reach it."""
    import dataclasses
    from types import SimpleNamespace

    from companion.statemachine import Machine
    from companion.triggers import Cause, Severity, TriggerEvent
    from flight.state import StateTracker

    tracker = StateTracker()
    adapter = SimpleNamespace(tracker=tracker, state=tracker.state)
    cfg = AppConfig(log=LogConfig(log_dir=str(tmp_path)))
    app = ForcedLandingApp(cfg, None, adapter, None, Journal(tmp_path),
                           finder=object())  # type: ignore[arg-type]

    async def main() -> tuple[bool, bool, bool]:
        t = app.now()  # the loop is the app's clock
        app.machine = Machine(trigger=TriggerEvent(t, Cause.BATTERY, Severity.CRITICAL, "t"))
        snap = app.reach_snapshot()
        assert dataclasses.is_dataclass(snap) and snap.time_left_s == pytest.approx(90.0, abs=1)
        near = await app._compute(lambda: snap.reaches(30.0, 40.0, 20.0))
        far = await app._compute(lambda: snap.reaches(3000.0, 0.0, 20.0))
        app.machine = Machine()  # the app moves on; the snapshot does not
        still = await app._compute(lambda: snap.reaches(30.0, 40.0, 20.0))
        return near, far, still

    near, far, still = asyncio.run(main())
    # 50 m at 5 m/s + 20 m at 2 m/s + 10 s margin = 30 s within the 90 s battery budget
    assert near is True and far is False and still is True
