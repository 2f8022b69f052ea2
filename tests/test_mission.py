"""flight.mission / flight.params against a scripted vehicle (virtual time): ArduPlane-style
MISSION_REQUEST (id 40) upload, a lost item re-sent, rejections and read-back mismatches typed
with want/got, set current, the glide-switch parameter echoes."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
from typing import Any

import pytest

from flight.errors import LinkTimeout
from flight.link import MavLink, mavlink
from flight.mission import (
    CMD_DO_CHANGE_SPEED,
    CMD_DO_LAND_START,
    CMD_NAV_LAND,
    CMD_NAV_LOITER_TO_ALT,
    CMD_NAV_LOITER_TURNS,
    CMD_NAV_LOITER_UNLIM,
    CMD_NAV_WAYPOINT,
    GlideApproach,
    MissionClient,
    MissionItem,
    MissionMismatch,
    MissionRejected,
    change_speed,
    glide_mission,
)
from flight.params import ParamRejected, glide_params, glide_switch, set_param
from flight.telemetry import Autopilot
from flight.transport import memory_pipe
from sitl import vtime

HOME = (-35.363261, 149.165230, 584.0)
AP = GlideApproach(-35.3600, 149.1650, 62.5, 80.0, True, -35.3610, 149.1652, 40.0,
                   -35.3620, 149.1652, 0.0, 12.0)


class FakePlane:
    """Answers like ArduPlane 4.7 (BEHAVIOUR.md): MISSION_REQUEST (40), item 0 replaced by
    its home on read-back, PARAM_VALUE echoes, DO_SET_MISSION_CURRENT ACK."""

    def __init__(self, end: Any, drop_item: int | None = None, ack_result: int = 0,
                 alter_seq: int | None = None, clamp: dict[str, float] | None = None,
                 use_request_int: bool = False) -> None:
        self.end = end
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.drop_item = drop_item
        self.ack_result = ack_result
        self.alter_seq = alter_seq
        self.clamp = clamp or {}
        self.use_request_int = use_request_int
        self.items: list[Any] = []
        self.stored: list[Any] = []
        self.count = 0
        self.params: dict[str, float] = {}
        self.received: list[str] = []
        self.peer = (255, 190)

    def send(self, msg: Any) -> None:
        self.end.write(msg.pack(self.mav))

    def request(self, seq: int) -> None:
        enc = self.mav.mission_request_int_encode if self.use_request_int else \
            self.mav.mission_request_encode
        self.send(enc(*self.peer, seq, 0))

    async def run(self) -> None:
        async def beat() -> None:
            while True:
                self.send(self.mav.heartbeat_encode(1, 3, 0x59, 10, 4))
                await asyncio.sleep(0.5)
        hb = asyncio.ensure_future(beat())
        try:
            while True:
                data = await self.end.read()
                if not data:
                    return
                for m in self.mav.parse_buffer(data) or []:
                    self.handle(m)
        finally:
            hb.cancel()

    def handle(self, m: Any) -> None:
        t = m.get_type()
        self.peer = (m.get_srcSystem(), m.get_srcComponent())
        self.received.append(t)
        if t == "MISSION_COUNT":
            self.count, self.items = m.count, []
            self.request(0)
        elif t == "MISSION_ITEM_INT":
            if m.seq == self.drop_item:
                self.drop_item = None  # lost once on the link
                return
            if m.seq != len(self.items):
                return
            self.items.append(m)
            if len(self.items) < self.count:
                self.request(len(self.items))
            else:
                self.stored = list(self.items)
                self.send(self.mav.mission_ack_encode(*self.peer, self.ack_result, 0))
        elif t == "MISSION_REQUEST_LIST":
            self.send(self.mav.mission_count_encode(*self.peer, len(self.stored), 0))
        elif t == "MISSION_REQUEST_INT":
            it = self.stored[m.seq]
            x, y, z = it.x, it.y, it.z
            if m.seq == 0:
                x, y, z = int(HOME[0] * 1e7), int(HOME[1] * 1e7), HOME[2] + 0.13
            if m.seq == self.alter_seq:
                z += 3.0
            self.send(self.mav.mission_item_int_encode(
                *self.peer, m.seq, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3,
                it.param4, x, y, z, 0))
        elif t == "PARAM_SET":
            name = m.param_id.rstrip("\x00")
            val = self.clamp.get(name, m.param_value)
            self.params[name] = val
            self.send(self.mav.param_value_encode(name.encode(), val, 9, 100, 1))
        elif t == "COMMAND_LONG" and m.command == 224:
            self.send(self.mav.command_ack_encode(224, 0, 0, 0, *self.peer))


def run_with(fake_kw: dict[str, Any], body: Any) -> tuple[Any, FakePlane]:
    async def main() -> tuple[Any, FakePlane]:
        a, b = memory_pipe()
        fake = FakePlane(b, **fake_kw)
        task = asyncio.ensure_future(fake.run())
        link = MavLink(a)
        await link.start()
        try:
            await link.wait_target(5.0)
            return await body(link), fake
        finally:
            await link.close()
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    return vtime.run(main())


def test_glide_mission_items_in_order() -> None:
    items = glide_mission(AP, HOME)
    assert [i.command for i in items] == [CMD_NAV_WAYPOINT, CMD_DO_LAND_START,
                                          CMD_DO_CHANGE_SPEED, CMD_NAV_LOITER_UNLIM,
                                          CMD_NAV_WAYPOINT, CMD_NAV_LAND]
    loit = items[3]
    assert loit.params == (0.0, 0.0, 80.0, 0.0) and loit.alt_m == 62.5
    ccw = glide_mission(dataclasses.replace(AP, clockwise=False, airspeed_mps=None), None)
    assert ccw[0].command == CMD_DO_LAND_START and ccw[1].params[2] == -80.0
    assert items[2].params == (0.0, 12.0, -1.0, 0.0)
    alt = glide_mission(dataclasses.replace(AP, loiter_item="alt"), None)[2]
    assert alt.command == CMD_NAV_LOITER_TO_ALT and alt.params == (1.0, 80.0, 0.0, 0.0)
    turns = glide_mission(dataclasses.replace(AP, loiter_item="turns", laps=2,
                                              loiter_radius_m=79.6), None)[2]
    assert turns.command == CMD_NAV_LOITER_TURNS and turns.params == (2.0, 1.0, 80.0, 0.0)
    straight = glide_mission(dataclasses.replace(AP, loiter=False), None)
    assert [i.command for i in straight[2:]] == [CMD_NAV_WAYPOINT] * 2 + [CMD_NAV_LAND]


def test_upload_answers_mission_request_40_and_reads_back() -> None:
    items = glide_mission(AP, HOME)

    async def body(link: MavLink) -> Any:
        mc = MissionClient(link, timeout_s=0.5)
        res = await mc.upload_verified(items)
        await mc.set_current(1)
        return res

    res, fake = run_with({}, body)
    assert res.count == 6 and res.request_kind == "MISSION_REQUEST"
    assert res.transmissions == 7  # COUNT + one ITEM_INT per request
    assert [m.seq for m in fake.stored] == list(range(6))
    assert fake.stored[3].x == round(AP.loiter_lat_deg * 1e7)
    assert "COMMAND_LONG" in fake.received


def test_lost_item_is_resent_after_timeout_and_request_int_works() -> None:
    items = glide_mission(AP, HOME)

    async def body(link: MavLink) -> Any:
        return await MissionClient(link, timeout_s=0.5).upload(items)

    res, fake = run_with({"drop_item": 2, "use_request_int": True}, body)
    assert res.request_kind == "MISSION_REQUEST_INT"
    assert res.transmissions == 8  # item 2 sent twice
    assert res.latency_s >= 0.5
    assert len(fake.stored) == 6


def test_rejection_and_mismatch_carry_want_and_got() -> None:
    items = glide_mission(AP, HOME)

    async def upload(link: MavLink) -> Any:
        return await MissionClient(link, timeout_s=0.5).upload(items)

    with pytest.raises(MissionRejected) as ei:
        run_with({"ack_result": 4}, upload)
    assert ei.value.got == "NO_SPACE" and "6 items" in ei.value.want

    async def verified(link: MavLink) -> Any:
        return await MissionClient(link, timeout_s=0.5).upload_verified(items)

    with pytest.raises(MissionMismatch) as em:
        run_with({"alter_seq": 4}, verified)
    assert "item 4 (NAV_WAYPOINT) alt_m = 40" in em.value.want and em.value.got == "43"


def test_upload_times_out_when_nobody_answers() -> None:
    async def main() -> None:
        a, _b = memory_pipe()
        link = MavLink(a)
        await link.start()
        try:
            await MissionClient(link, timeout_s=0.2, retries=2).upload(
                [MissionItem(CMD_NAV_LAND)])
        finally:
            await link.close()

    with pytest.raises(LinkTimeout, match="MISSION_REQUEST/ACK for a 1-item upload"):
        vtime.run(main())


def test_bad_items_refused_before_sending() -> None:
    async def body(link: MavLink) -> Any:
        return await MissionClient(link).upload([MissionItem(CMD_NAV_LAND, alt_m=float("nan"))])

    with pytest.raises(ValueError, match="item 0 \\(NAV_LAND\\) has a non-finite value"):
        run_with({}, body)


def test_glide_switch_ardupilot_and_echo_mismatch() -> None:
    async def body(link: MavLink) -> Any:
        return await glide_switch(link, Autopilot.ARDUPILOT, 12.0)

    out, fake = run_with({}, body)
    assert out == {"THR_MAX": 0.0, "AIRSPEED_CRUISE": 12.0, "TECS_LAND_ARSPD": 12.0}
    assert fake.params == out
    assert [n for n, _ in glide_params(Autopilot.PX4, 12.0)] == ["FW_THR_MAX", "FW_AIRSPD_TRIM"]

    async def clamp(link: MavLink) -> Any:
        return await set_param(link, "AIRSPEED_CRUISE", 5.0)

    with pytest.raises(ParamRejected) as ei:
        run_with({"clamp": {"AIRSPEED_CRUISE": 10.0}}, clamp)
    assert (ei.value.want, ei.value.got) == (5.0, 10.0)


def test_px4_read_back_frames_and_no_land_start() -> None:
    """The real PX4 1.16 (SIH airplane, probed): WP + NAV_LAND accepted and read back with
    frame 6 (GLOBAL_RELATIVE_ALT_INT) for 3; a mission with DO_LAND_START is UNSUPPORTED."""
    from flight.mission import GlideApproach, compare_items, glide_mission, land, waypoint

    want = [waypoint(47.4, 8.5, 40.0), land(47.401, 8.5, 0.0)]
    got = [dataclasses.replace(it, frame=6) for it in want]
    compare_items(want, got)
    with pytest.raises(MissionMismatch):
        compare_items(want, [dataclasses.replace(want[0], frame=0), got[1]])
    ap = GlideApproach(47.4, 8.5, 60.0, 80.0, True, 47.401, 8.5, 20.0, 47.402, 8.5, 0.0, 12.0)
    cmds = [it.command for it in glide_mission(ap, None, with_land_start=False)]
    assert 189 not in cmds and cmds[-1] == 21
    assert 189 in [it.command for it in glide_mission(ap, None)]


def test_a_speed_change_goes_in_the_mission_frame() -> None:
    """PX4 1.16 refuses a whole upload whose DO_CHANGE_SPEED is in a global frame (MISSION_ACK
    UNSUPPORTED on the real sihsim_airplane); MAV_FRAME_MISSION is 2."""
    it = change_speed(12.5)
    assert (it.frame, it.params) == (2, (0.0, 12.5, -1.0, 0.0))
