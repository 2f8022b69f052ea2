"""MAVLink mission protocol of the simulated firmwares (mission_type 0 only; fences and rally
points accepted empty): upload (MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM_INT ->
MISSION_ACK), download, clear, set-current, and the multicopter AUTO set-point that flies the
stored items. A mixin of :class:`sitl.autopilot.Firmware`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import all as mavlink

from sitl.vehicle import CopterSetpoint

if TYPE_CHECKING:
    from sitl.sim import Simulator

M = mavlink


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One stored mission item (MISSION_ITEM_INT fields; lat/lon in degrees, alt in m in the
    item's own ``frame``)."""

    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    lat_deg: float
    lon_deg: float
    alt_m: float


class _MissionProtocol:
    """MISSION_* handlers and mission flying; state lives on :class:`Firmware`."""

    if TYPE_CHECKING:  # provided by Firmware
        sim: Simulator
        mav: Any
        mission: list[MissionItem]
        mission_current: int
        _upload: tuple[int, list[MissionItem], int, int] | None
        home_ned: tuple[float, float, float]

        def send(self, msg: Any, is_ack: bool = False) -> None: ...
        def _addressed_to_me(self, msg: Any) -> bool: ...
        def emit_once(self, name: str) -> bool: ...
        def est_pos_ned(self) -> tuple[float, float, float]: ...
        def geo_to_ned(self, lat: float, lon: float,
                       alt_amsl: float) -> tuple[float, float, float]: ...

    def _mission_ack(self, msg: Any, result: int, mission_type: int = 0) -> None:
        self.send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                              result, mission_type))

    def on_msg_MISSION_REQUEST_LIST(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        mtype = getattr(msg, "mission_type", 0)
        n = len(self.mission) if mtype == 0 else 0
        self.send(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), n,
                                                mtype))

    def _send_item(self, msg: Any, seq: int) -> None:
        if not 0 <= seq < len(self.mission):
            self._mission_ack(msg, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        it = self.mission[seq]
        self.send(self.mav.mission_item_int_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), seq, it.frame, it.command,
            int(seq == self.mission_current), 1, *it.params, int(round(it.lat_deg * 1e7)),
            int(round(it.lon_deg * 1e7)), it.alt_m, 0))

    def on_msg_MISSION_REQUEST_INT(self, msg: Any) -> None:
        if self._addressed_to_me(msg) and getattr(msg, "mission_type", 0) == 0:
            self._send_item(msg, msg.seq)

    def on_msg_MISSION_REQUEST(self, msg: Any) -> None:
        self.on_msg_MISSION_REQUEST_INT(msg)

    def on_msg_MISSION_COUNT(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        mtype = getattr(msg, "mission_type", 0)
        if mtype != 0 or msg.count == 0:
            if mtype == 0:
                self.mission = []
                self.mission_current = 0
            self._mission_ack(msg, M.MAV_MISSION_ACCEPTED, mtype)
            return
        self._upload = (msg.count, [], msg.get_srcSystem(), msg.get_srcComponent())
        self._mission_request(msg.get_srcSystem(), msg.get_srcComponent(), 0)

    def on_msg_MISSION_ITEM_INT(self, msg: Any, scale: float = 1e-7) -> None:
        if not self._addressed_to_me(msg) or self._upload is None:
            return
        count, items, sysid, compid = self._upload
        if msg.seq != len(items):  # out of order: ask again for the one we need
            self._mission_request(sysid, compid, len(items))
            return
        items.append(MissionItem(msg.seq, msg.frame, msg.command,
                                 (msg.param1, msg.param2, msg.param3, msg.param4),
                                 msg.x * scale, msg.y * scale, msg.z))
        if len(items) < count:
            self._mission_request(sysid, compid, len(items))
            return
        self._upload = None
        self.mission = items
        self.mission_current = min(self.mission_current, len(items) - 1)
        self._mission_ack(msg, M.MAV_MISSION_ACCEPTED)
        self.on_mission_received()

    # ArduPlane 4.7 asks for items with MISSION_REQUEST (id 40), the others with _INT
    MISSION_REQUEST_LEGACY = False

    def _mission_request(self, sysid: int, compid: int, seq: int) -> None:
        enc = (self.mav.mission_request_encode if self.MISSION_REQUEST_LEGACY
               else self.mav.mission_request_int_encode)
        self.send(enc(sysid, compid, seq, 0))

    def on_mission_received(self) -> None:
        pass

    def on_msg_MISSION_ITEM(self, msg: Any) -> None:
        self.on_msg_MISSION_ITEM_INT(msg, scale=1.0)

    def on_msg_MISSION_CLEAR_ALL(self, msg: Any) -> None:
        if self._addressed_to_me(msg):
            if getattr(msg, "mission_type", 0) == 0:
                self.mission = []
                self.mission_current = 0
            self._mission_ack(msg, M.MAV_MISSION_ACCEPTED, getattr(msg, "mission_type", 0))

    def on_msg_MISSION_SET_CURRENT(self, msg: Any) -> None:
        if self._addressed_to_me(msg) and 0 <= msg.seq < len(self.mission):
            self.mission_current = msg.seq
            self.emit_once("MISSION_CURRENT")

    def set_mission_current(self, seq: float) -> int:
        if not math.isfinite(seq) or not 0 <= int(seq) < len(self.mission):
            return M.MAV_RESULT_DENIED
        self.mission_current = int(seq)
        return M.MAV_RESULT_ACCEPTED

    def item_ned(self, it: MissionItem) -> tuple[float, float, float]:
        """NED of a mission item; lat/lon 0 means "here", alt per the item's frame."""
        cur = self.est_pos_ned()
        if it.lat_deg == 0 and it.lon_deg == 0:
            n, e = cur[0], cur[1]
        else:
            n, e, _ = self.geo_to_ned(it.lat_deg, it.lon_deg, 0.0)
        if it.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            d = self.sim.frame.alt0 - it.alt_m
        elif it.frame in (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            d = self.sim.ground_d_m(n, e) - it.alt_m
        else:
            d = self.home_ned[2] - it.alt_m
        return (n, e, d)

    def mission_setpoint(self, pos: tuple[float, float, float], sp: CopterSetpoint,
                         land_speed: Callable[[float], float]) -> CopterSetpoint | str:
        """Multicopter AUTO: fly the stored items from ``mission_current`` (WAYPOINT, TAKEOFF,
        LAND at the item's lat/lon or here when 0/0, RETURN_TO_LAUNCH; other items skipped).
        Returns the set-point, or "RTL" / "DONE" for the flavour to act on."""
        while self.mission_current < len(self.mission):
            it = self.mission[self.mission_current]
            if self.mission_current == 0 and self.MISSION_ITEM0_IS_HOME:
                self.mission_current = 1
                continue
            if it.command == M.MAV_CMD_NAV_WAYPOINT:
                tgt = self.item_ned(it)
                if math.dist(pos, tgt) < 2.0:
                    self.mission_current += 1
                    continue
                sp.pos_ned_m = tgt
                return sp
            if it.command == M.MAV_CMD_NAV_TAKEOFF:
                d = self.item_ned(it)[2]
                if abs(pos[2] - d) < 0.5 or pos[2] < d:
                    self.mission_current += 1
                    continue
                base = sp.pos_ned_m or pos
                sp.pos_ned_m = (base[0], base[1], d)
                return sp
            if it.command == M.MAV_CMD_NAV_LAND:
                n, e, _ = self.item_ned(it)
                if math.hypot(pos[0] - n, pos[1] - e) > 1.0 and not self.sim.truth.on_ground:
                    sp.pos_ned_m = (n, e, pos[2])
                    return sp
                return CopterSetpoint("land", (n, e, pos[2]), descent_mps=land_speed(pos[2]),
                                      accel_h_mps2=sp.accel_h_mps2)
            if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                return "RTL"
            self.mission_current += 1
        return "DONE"

    MISSION_ITEM0_IS_HOME = False

    def build_MISSION_CURRENT(self) -> Any:
        return self.mav.mission_current_encode(self.mission_current, len(self.mission))
