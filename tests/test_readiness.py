"""Readiness before arming: the pure checks (flight.readiness), and ``check --fly-test`` against
the simulator booting like a cold real ArduCopter (sitl.coldstart, measured on the real
firmware): it waits, reports what it waits for, and flies once ready — or gives up with the
reasons."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest

from flight.link import LinkConfig, MavLink, mavlink
from flight.readiness import ReadinessParams, unmet_checks
from flight.telemetry import EstimatorHealth, GpsInfo, Home, StatusText, VehicleState
from sitl import vtime
from sitl.coldstart import ColdStart
from sitl.harness import sim_session
from sitl.sim import SimConfig

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO

READY = VehicleState(
    t_s=50.0, heartbeat_t_s=49.5, system_status=mavlink.MAV_STATE_STANDBY,
    gps=GpsInfo(49.8, 6, 10, 0.7, 1.0),
    estimator=EstimatorHealth(49.9, True, 0x33F, True, True, True),
    home=Home(30.0, -35.363261, 149.16523, 584.09),
    sensors_present=PREARM | GYRO, sensors_enabled=PREARM | GYRO, sensors_health=PREARM | GYRO)


def _names(st: VehicleState, **kw: Any) -> list[str]:
    return [u.name for u in unmet_checks(st, ReadinessParams(**kw) if kw else None)]


def test_ready_state_has_no_unmet_checks() -> None:
    assert unmet_checks(READY) == []


def test_cold_ardupilot_state_lists_every_failing_check_with_its_evidence() -> None:
    st = replace(READY, system_status=mavlink.MAV_STATE_BOOT, gps=GpsInfo(49.8, 0, 0, None, None),
                 estimator=EstimatorHealth(49.9, False, 0xA7, False, True, True), home=None,
                 sensors_health=GYRO,
                 statustexts=(StatusText(20.0, 2, "PreArm: Need Position Estimate"),
                              StatusText(48.0, 2, "Arm: Gyros inconsistent")))
    unmet = unmet_checks(st)
    assert [u.name for u in unmet] == ["booting", "gps", "ekf", "home", "prearm"]
    by = {u.name: u.detail for u in unmet}
    assert by["gps"] == "GPS fix type 0, 0 satellites (need 3)"
    assert by["ekf"] == "EKF not ready: no absolute position (flags 0xa7)"
    assert by["prearm"] == ("pre-arm checks failing (SYS_STATUS): PreArm: Need Position "
                            "Estimate; Arm: Gyros inconsistent")


def test_prearm_bit_decides_where_reported_and_old_texts_are_not_quoted() -> None:
    # healthy bit: a PreArm text 10 s old does not hold the vehicle back
    st = replace(READY, statustexts=(StatusText(40.0, 2, "PreArm: Need Position Estimate"),))
    assert unmet_checks(st) == []
    # failing bit with texts older than the quote window: reported without them
    st = replace(READY, sensors_health=GYRO,
                 statustexts=(StatusText(5.0, 2, "PreArm: Need Position Estimate"),))
    assert [str(u) for u in unmet_checks(st)] == ["prearm: pre-arm checks failing (SYS_STATUS)"]


def test_px4_without_prearm_bit_uses_its_recent_texts_only() -> None:
    px4 = replace(READY, sensors_present=GYRO, sensors_enabled=GYRO, sensors_health=GYRO)
    assert unmet_checks(px4) == []
    recent = replace(px4, statustexts=(StatusText(48.5, 2, "Preflight Fail: ekf2 missing data"),))
    assert [str(u) for u in unmet_checks(recent)] == ["prearm: Preflight Fail: ekf2 missing data"]
    stale = replace(px4, statustexts=(StatusText(45.0, 2, "Preflight Fail: ekf2 missing data"),))
    assert unmet_checks(stale) == []  # older than text_window_s (3 s)
    assert _names(stale, text_window_s=10.0) == ["prearm"]


def test_missing_telemetry_and_unhealthy_core_sensor() -> None:
    assert _names(VehicleState(t_s=1.0)) == ["heartbeat"]
    st = replace(READY, gps=None, estimator=None, sensors_health=PREARM)
    assert _names(st) == ["gps", "ekf", "sensors"]
    assert "3D_GYRO" in str(unmet_checks(st)[-1])
    assert _names(replace(READY, home=None), require_home=False) == []
    with pytest.raises(ValueError, match="min_gps_fix"):
        ReadinessParams(min_gps_fix=1)


def test_cold_start_table_scales_to_ready_time() -> None:
    c = ColdStart(20.5)  # half the real 41 s
    assert c.booting(0.4) and not c.booting(0.5)
    assert c.ekf_flags(1.0) == 0x400 and c.ekf_flags(2.2) == 0 and c.ekf_flags(3.0) == 0xA7
    assert not c.gps_fixed(4.2) and c.gps_fixed(4.3)
    assert not c.home_set(9.1) and c.home_set(9.3)
    assert c.arm_failures(15.0) == ("Need Position Estimate",) and c.arm_failures(20.5) == ()
    never = ColdStart(math.inf)
    assert never.k == 1.0 and never.arm_failures(1e6) == ("Need Position Estimate",)
    assert never.ekf_flags(1e6) == 0xA7 and never.home_set(18.5)
    with pytest.raises(ValueError):
        SimConfig(autopilot="px4", cold_start=True)


def _cold_check(ready_s: float, timeout_s: float, guided_first: bool = False,
                ) -> tuple[dict[str, Any], list[tuple[float, list[str]]]]:
    from companion.cli_flight import check_link

    seen: list[tuple[float, list[str]]] = []  # (sim s from boot, failing checks)

    async def main() -> dict[str, Any]:
        async with sim_session(SimConfig(seed=3, ekf_ready_s=ready_s, cold_start=True)) as s:
            link = MavLink(s.transport, LinkConfig())
            await link.start()
            await link.wait_target(5.0)
            if guided_first:  # as the old check did: GUIDED (accepted while disarmed, after
                await link.clock.sleep(2.0)  # the boot: "ArduPilot Ready" resets the mode)
                await link.commands.command_long(mavlink.MAV_CMD_DO_SET_MODE, (1, 4),
                                                 want="GUIDED")
            rep = await check_link(link, fly_test=True, ready_timeout_s=timeout_s,
                                   progress=lambda u, w: seen.append(
                                       (s.truth.t_s, [str(x) for x in u])))
            await link.close()
            return rep

    return vtime.run(main()), seen


def _checks(lines: list[str]) -> list[str]:
    return [x.split(":")[0] for x in lines]


def test_fly_test_waits_for_a_cold_arducopter_and_then_lands() -> None:
    rep, seen = _cold_check(41.0, 120.0)
    assert rep["ok"], rep
    # the wait starts 3 s after the first heartbeat (the check's sample period): nothing ready
    assert _checks(rep["not_ready_at_start"]) == ["gps", "ekf", "home", "prearm"]
    assert rep["ready_after_s"] == pytest.approx(41.0 - 3.0, abs=1.5)
    assert rep["prearm_ok"] is True and rep["ekf_ok"] is True and rep["home"] is not None
    assert rep["not_ready"] == [] and rep["arm_attempts"] == 1
    assert rep["landing_error_m"] is not None and rep["landing_error_m"] <= 1.5
    # progress: the checks met one after the other as on the real firmware (GPS fix 8.6 s,
    # home 18.4 s, pre-arm in STABILIZE once the IMUs agree 22.7 s, the EKF's position last)
    changes = [c for i, c in enumerate(_checks(x) for _, x in seen)
               if i == 0 or c != _checks(seen[i - 1][1])]
    assert changes == [["gps", "ekf", "home", "prearm"], ["ekf", "home", "prearm"],
                       ["ekf", "prearm"], ["ekf"]]
    assert "ekf: EKF not ready: no absolute position (flags 0xa7)" in seen[-1][1]
    met: dict[str, float] = {}
    for t, x in seen:
        for name in ("gps", "home", "prearm"):
            if name not in _checks(x):
                met.setdefault(name, t)
    # seen within a poll (0.25 s) and a stream period (GPS 5 Hz, SYS_STATUS 2 Hz) of the table
    assert 8.55 <= met["gps"] <= 8.55 + 0.6 and 18.44 <= met["home"] <= 18.44 + 2.1
    assert 22.7 <= met["prearm"] <= 22.7 + 0.8
    assert all(b[0] >= a[0] for a, b in zip(seen, seen[1:], strict=False))


def test_fly_test_gives_up_on_a_vehicle_that_never_gets_ready() -> None:
    rep, seen = _cold_check(math.inf, 60.0, guided_first=True)
    assert not rep["ok"] and rep["landing_error_m"] is None
    assert rep["not_ready"] == [
        "ekf: EKF not ready: no absolute position (flags 0xa7)",
        "prearm: pre-arm checks failing (SYS_STATUS): PreArm: Need Position Estimate"]
    assert rep["error"].startswith("timed out after 60.00 s waiting for the vehicle to be ready")
    assert rep["arm_attempts"] == 0  # never armed while it said not ready, never forced
    # a progress line at least every 5 s until the give-up
    times = [t for t, _ in seen]
    assert times[-1] - times[0] >= 55.0 and max(b - a for a, b in zip(times, times[1:], strict=False)) <= 5.3


class _Clock:
    async def sleep(self, s: float) -> None:
        import asyncio

        await asyncio.sleep(s)


class _Link:
    clock = _Clock()

    def now_s(self) -> float:
        import asyncio

        return asyncio.get_running_loop().time()


class _Adapter:
    """Readiness checks pass, but the firmware refuses ARM ``refusals`` times (a check that
    telemetry does not show), saying why in a STATUSTEXT; ``result`` is its ACK."""

    def __init__(self, refusals: int, result: str = "MAV_RESULT_FAILED") -> None:
        self.link = _Link()
        self.refusals, self.result = refusals, result
        self.arm_attempts = 0
        self.arm_times: list[float] = []
        self.state = replace(READY, t_s=0.0, statustexts=())

    def unmet_checks(self) -> list[Any]:
        return []

    async def arm(self) -> None:
        from flight.errors import CommandRejected

        t = self.link.now_s()
        self.arm_times.append(t)
        if len(self.arm_times) <= self.refusals:
            self.state = replace(self.state, t_s=t, statustexts=self.state.statustexts + (
                StatusText(t + 0.02, 2, "Arm: Throttle too high"),))
            raise CommandRejected(self.result, "MAV_CMD_COMPONENT_ARM_DISARM", "arm")
        self.state = replace(self.state, t_s=t, armed=True)


def test_arm_retried_every_2_s_while_the_firmware_refuses_never_forced() -> None:
    from flight.adapters.ready import arm_when_ready

    ad = _Adapter(refusals=2)
    seen: list[list[str]] = []
    n = vtime.run(arm_when_ready(ad, 30.0, lambda u, w: seen.append([str(x) for x in u])))
    assert n == 3 and ad.arm_attempts == 3 and ad.state.armed
    assert [round(b - a, 2) for a, b in zip(ad.arm_times, ad.arm_times[1:], strict=False)] == [
        2.1, 2.1]  # 0.1 s for the firmware's texts, then retry_s
    assert seen[0] == ["arm: MAV_CMD_COMPONENT_ARM_DISARM MAV_RESULT_FAILED: Arm: Throttle too high"]


def test_arm_gives_up_with_the_last_rejection_and_stops_on_unsupported() -> None:
    from flight.adapters.ready import arm_when_ready
    from flight.errors import CommandRejected, NotReady

    ad = _Adapter(refusals=100, result="MAV_RESULT_TEMPORARILY_REJECTED")
    with pytest.raises(NotReady) as ei:
        vtime.run(arm_when_ready(ad, 7.0))
    assert ad.arm_attempts == 4 and not ad.state.armed  # at 0, 2.1, 4.2, 6.3 s; 6.4 + 2 > 7
    assert ei.value.last_rejection == ("MAV_CMD_COMPONENT_ARM_DISARM "
                                       "MAV_RESULT_TEMPORARILY_REJECTED: Arm: Throttle too high")
    assert [str(u) for u in ei.value.unmet] == ["arm: " + ei.value.last_rejection]
    bad = _Adapter(refusals=100, result="MAV_RESULT_UNSUPPORTED")
    with pytest.raises(CommandRejected):
        vtime.run(arm_when_ready(bad, 30.0))
    assert bad.arm_attempts == 1
