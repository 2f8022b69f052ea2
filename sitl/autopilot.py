"""Firmware base shared by the ArduPilot and PX4 flavours: MAVLink 2 framing and signing,
message dispatch, parameters, message streams, sensor/estimator state and the generic
message builders. Flavours (:mod:`sitl.ardupilot`, :mod:`sitl.px4`) add HEARTBEAT encoding,
modes, command semantics, ACKs and failsafes with their texts.

Robustness: every received byte goes through pymavlink's robust parser; bad CRCs, unknown
message ids, bad signatures and handler errors are counted in ``sim.stats.rx_bad`` and
dropped, never raised.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import random
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import all as mavlink

from sitl.failures import Failure
from sitl.vehicle import CopterSetpoint

if TYPE_CHECKING:
    from sitl.sim import Simulator

log = logging.getLogger(__name__)

M = mavlink
CMD_NAMES = {v: k for k, v in vars(mavlink).items() if k.startswith("MAV_CMD_") and
             isinstance(v, int)}
PREARM_BIT = M.MAV_SYS_STATUS_PREARM_CHECK


_HDR = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_MCRF4XX: Callable[[bytes, int], int] | None = getattr(mavlink, "mcrf4xx", None)


def _fast_pack(msg: Any, mav: Any, crc_extra: int, payload: bytes,
               force_mavlink1: bool = False) -> bytes:
    """Unsigned MAVLink 2 framing, byte-identical to pymavlink's ``_pack`` (trailing-zero
    truncation, CRC-16/MCRF4XX with CRC_EXTRA) without its per-packet objects."""
    p = payload.rstrip(b"\0") or payload[:1]
    mid = msg._header.msgId
    hdr = _HDR.pack(0xFD, len(p), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                    mid & 0xFFFF, mid >> 16)
    body = hdr + p
    assert _MCRF4XX is not None
    return body + _CRC.pack(_MCRF4XX(body[1:] + bytes((crc_extra,)), 0xFFFF))


class _Sink:
    """pymavlink wants a file for send(); we pack ourselves, this is never written."""

    def write(self, data: bytes) -> None:  # pragma: no cover - unused
        pass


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


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Firmware:
    """Base class. Subclasses set ``MAV_AUTOPILOT``, streams, modes and command handlers."""

    MAV_AUTOPILOT = M.MAV_AUTOPILOT_GENERIC
    MAV_TYPE = M.MAV_TYPE_QUADROTOR
    STREAM_BUILDERS: tuple[str, ...] = ()
    # tilt the position controller still gets while the vertical thrust demand is saturated
    # (see CopterVehicle.step); 0 = all thrust to height
    SATURATED_MIN_TILT_RAD = 0.0

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        cfg = sim.config
        self.mav = mavlink.MAVLink(_Sink(), srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self.mav.robust_parsing = True
        if cfg.signing_key is not None:
            self.mav.signing.secret_key = cfg.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.mav.signing.allow_unsigned_callback = None
        self._fast = cfg.signing_key is None and _MCRF4XX is not None
        self.armed = False
        self.landed = True
        self.mode_name = "UNKNOWN"
        self.params: dict[str, float] = {}
        self.param_int: set[str] = set()
        self.param_order: list[str] = []
        # streams: name -> [interval_s, next_due_s]
        self.streams: dict[str, list[float]] = {}
        # sensors / estimator
        self.gps_enabled = True
        self.gps_lost_t: float | None = None
        self.gps_fix = 0
        self.gps_sats = 0
        self.est_offset_ne = [0.0, 0.0]
        self._drift_v = [0.0, 0.0]
        self.glitch_ne = (0.0, 0.0)
        # Gauss-Markov sensor errors (gps_noise / att_noise failures): (sigma, tau) or None,
        # state, and their own RNG (adding noise does not reshuffle the other draws)
        self.gps_noise: tuple[float, float] | None = None
        self.gps_noise_ne = [0.0, 0.0]
        self.att_noise: tuple[float, float] | None = None
        self.att_noise_rpy = [0.0, 0.0, 0.0]
        self._noise_rng = random.Random(cfg.seed * 104729 + 17)
        self.ekf_variance_high = False
        self.rc_ok = True
        self.boot_unix_s = 1.8e9  # fixed epoch: deterministic SYSTEM_TIME
        # guidance
        self.sp = CopterSetpoint()
        self.hold_pos: tuple[float, float, float] | None = None
        self.home_ned = (0.0, 0.0, 0.0)
        self.home_geo = sim.frame.to_geodetic(0.0, 0.0, 0.0)
        # mission (MISSION_* protocol, mission_type 0 only; fences/rally accepted empty)
        self.mission: list[MissionItem] = []
        self.mission_current = 0
        self._upload: tuple[int, list[MissionItem], int, int] | None = None
        # gcs tracking
        self.last_gcs_hb_t: float | None = None
        self.gcs_ids: set[tuple[int, int]] = set()
        self._handlers: dict[str, Callable[[Any], None]] = {}
        for name in dir(self):
            if name.startswith("on_msg_"):
                self._handlers[name[7:]] = getattr(self, name)

    # ------------------------------------------------------------------ helpers

    @property
    def t(self) -> float:
        return self.sim.t_s

    @property
    def time_boot_ms(self) -> int:
        return int(self.t * 1000.0) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(self.t * 1e6)

    def send(self, msg: Any, is_ack: bool = False) -> None:
        try:
            if self._fast:
                msg._pack = functools.partial(_fast_pack, msg)
            buf = msg.pack(self.mav)
        except Exception:
            log.exception("cannot pack %s", msg.get_type())
            return
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sim.send_packet(buf, is_ack=is_ack)

    def statustext(self, severity: int, text: str) -> None:
        self.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    def ack(self, command: int, result: int, msg: Any, progress: int = 0) -> None:
        self.send(self.mav.command_ack_encode(command, result, progress, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent()), is_ack=True)

    def set_param_default(self, name: str, value: float, is_int: bool = False) -> None:
        if name not in self.params:
            self.param_order.append(name)
        self.params[name] = float(value)
        if is_int:
            self.param_int.add(name)

    def p(self, name: str) -> float:
        return self.params.get(name, 0.0)

    # ------------------------------------------------------------------ input

    def receive_bytes(self, data: bytes) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:
            self.sim.stats.rx_bad += 1
            log.debug("parse error", exc_info=True)
            return
        for msg in msgs:
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                self.sim.stats.rx_bad += 1
                continue
            if self.sim.config.signing_key is not None and not getattr(msg, "_signed", False):
                self.sim.stats.rx_bad += 1
                continue
            if not self.sim.accept_incoming_packet():
                continue
            self.sim.stats.rx_packets += 1
            handler = self._handlers.get(mtype)
            if handler is None:
                continue
            try:
                handler(msg)
            except Exception:
                self.sim.stats.rx_bad += 1
                log.exception("handler for %s failed; message dropped", mtype)

    def _addressed_to_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sim.config.sysid) and tc in (0, self.sim.config.compid)

    def on_msg_HEARTBEAT(self, msg: Any) -> None:
        if msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER) or \
                msg.autopilot == M.MAV_AUTOPILOT_INVALID:
            self.gcs_ids.add((msg.get_srcSystem(), msg.get_srcComponent()))
            self.on_gcs_heartbeat(msg)

    def on_gcs_heartbeat(self, msg: Any) -> None:
        self.last_gcs_hb_t = self.t

    def on_msg_COMMAND_LONG(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7]
        self.handle_command(msg.command, params, msg, is_int=False, frame=None)

    def on_msg_COMMAND_INT(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        self.handle_command(msg.command, params, msg, is_int=True, frame=msg.frame)

    def handle_command(self, command: int, params: list[float], msg: Any, is_int: bool,
                       frame: int | None) -> None:
        raise NotImplementedError

    def on_msg_PARAM_REQUEST_READ(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.rstrip("\x00")
        if msg.param_index >= 0 and msg.param_index < len(self.param_order):
            name = self.param_order[msg.param_index]
        if name in self.params:
            self.send_param(name)

    def on_msg_PARAM_REQUEST_LIST(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        for name in self.param_order:
            self.send_param(name)

    def on_msg_PARAM_SET(self, msg: Any) -> None:
        if not self._addressed_to_me(msg):
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.rstrip("\x00")
        if name not in self.params:
            return  # both firmwares stay silent on an unknown name
        value = self.decode_param_value(name, msg.param_value, msg.param_type)
        if not math.isfinite(value):
            self.send_param(name)
            return
        self.params[name] = value
        self.on_param_changed(name, value)
        self.send_param(name)

    def decode_param_value(self, name: str, raw: float, ptype: int) -> float:
        return float(raw)

    def encode_param(self, name: str) -> tuple[float, int]:
        return self.params[name], M.MAV_PARAM_TYPE_REAL32

    def send_param(self, name: str) -> None:
        value, ptype = self.encode_param(name)
        self.send(self.mav.param_value_encode(name.encode(), value, ptype, len(self.param_order),
                                              self.param_order.index(name)))

    def on_param_changed(self, name: str, value: float) -> None:
        pass

    # ------------------------------------------------------------------ mission protocol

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

    def on_msg_TIMESYNC(self, msg: Any) -> None:
        if msg.tc1 == 0:
            self.send(self.mav.timesync_encode(self.time_usec * 1000, msg.ts1))

    # ------------------------------------------------------------------ streams

    def set_interval(self, name: str, interval_s: float | None) -> None:
        if interval_s is None or interval_s <= 0:
            self.streams.pop(name, None)
            return
        cur = self.streams.get(name)
        if cur is None:
            self.streams[name] = [interval_s, self.t + min(interval_s, 0.05)]
        else:
            cur[0] = interval_s

    def emit_once(self, name: str) -> bool:
        build = getattr(self, "build_" + name, None)
        if build is None:
            return False
        try:
            msg = build()
        except Exception:
            log.exception("building %s failed", name)
            return False
        if msg is not None:
            self.send(msg)
        return True

    def emit_streams(self) -> None:
        t = self.t + 1e-9
        for name, st in self.streams.items():
            if t >= st[1]:
                st[1] += st[0]
                if st[1] < t:
                    st[1] = t + st[0]
                self.emit_once(name)

    # ------------------------------------------------------------------ failures

    def on_failure_start(self, f: Failure) -> None:
        sim = self.sim
        if f.kind == "motor" and sim.copter is not None:
            sim.copter.set_motor_mul(int(f.num("index", 1)) - 1, f.num("mul", 0.0))
        elif f.kind == "engine" and sim.plane is not None:
            sim.plane.engine_mul = f.num("mul", 0.0)
        elif f.kind == "battery":
            b = sim.battery
            if f.get("volt") is not None:
                b.forced_voltage_v = f.num("volt", b.voltage_v)
            if f.get("drop") is not None:
                b.step_drop(f.num("drop", 0.0) / 100.0)
            if f.get("rate") is not None:
                b.drain_rate_pct_s = f.num("rate", 0.0)
            if f.get("off") is not None:
                self.battery_off()
        elif f.kind == "gps_loss":
            self.gps_enabled = False
            self.gps_lost_t = self.t
        elif f.kind == "gps_glitch":
            self.glitch_ne = (f.num("north", 0.0), f.num("east", 0.0))
        elif f.kind == "gps_noise":
            self.gps_noise = (f.num("sigma", 0.0), f.num("tau", 10.0))
        elif f.kind == "att_noise":
            self.att_noise = (math.radians(f.num("sigma", 0.0)), f.num("tau", 3.0))
        elif f.kind == "ekf_variance":
            self.ekf_variance_high = True
        elif f.kind == "rc_loss":
            self.rc_lost()
        elif f.kind == "rc_mode":
            self.rc_mode_switch(str(f.get("mode")))

    def on_failure_end(self, f: Failure) -> None:
        if f.kind == "gps_loss":
            self.gps_enabled = True
            self.gps_lost_t = None
        elif f.kind == "gps_glitch":
            self.glitch_ne = (0.0, 0.0)
        elif f.kind == "gps_noise":
            self.gps_noise, self.gps_noise_ne = None, [0.0, 0.0]
        elif f.kind == "att_noise":
            self.att_noise, self.att_noise_rpy = None, [0.0, 0.0, 0.0]
        elif f.kind == "ekf_variance":
            self.ekf_variance_high = False
        elif f.kind == "rc_loss":
            self.rc_regained()

    def battery_off(self) -> None:
        self.sim.battery.forced_voltage_v = self.sim.battery.params.cells * \
            self.sim.battery.params.v_empty_cell

    @property
    def rc_failsafe_active(self) -> bool:
        return False

    def rc_lost(self) -> None:
        self.rc_ok = False

    def rc_regained(self) -> None:
        self.rc_ok = True

    def rc_mode_switch(self, mode: str) -> None:
        pass

    # ------------------------------------------------------------------ estimator

    @property
    def ekf_ready(self) -> bool:
        return self.t >= self.sim.config.ekf_ready_s

    @property
    def pos_ok(self) -> bool:
        """Horizontal position estimate usable (GPS or a short dead-reckoning window)."""
        return self.ekf_ready and not self.ekf_variance_high and (
            self.gps_enabled or (self.gps_lost_t is not None and self.t - self.gps_lost_t < 7.3))

    def est_pos_ned(self) -> tuple[float, float, float]:
        tr = self.truth_pos()
        return (tr[0] + self.est_offset_ne[0] + self.glitch_ne[0] + self.gps_noise_ne[0],
                tr[1] + self.est_offset_ne[1] + self.glitch_ne[1] + self.gps_noise_ne[1], tr[2])

    def truth_pos(self) -> list[float]:
        s = self.sim
        if s.copter is not None:
            return s.copter.s.pos_ned_m
        assert s.plane is not None
        return s.plane.pos_ned_m

    def truth_vel(self) -> list[float]:
        s = self.sim
        if s.copter is not None:
            return s.copter.s.vel_ned_mps
        assert s.plane is not None
        return s.plane.vel_ned_mps

    def _gauss_markov(self, x: list[float], sigma: float, tau_s: float, dt: float) -> None:
        """Advance first-order Gauss-Markov errors ``x`` in place (exact discretisation,
        Gelb 1974 §4.8: ``x' = phi x + sigma sqrt(1 - phi^2) w``, ``phi = exp(-dt/tau)``)."""
        phi = math.exp(-dt / tau_s)
        s = sigma * math.sqrt(max(0.0, 1.0 - phi * phi))
        for i in range(len(x)):
            x[i] = phi * x[i] + s * self._noise_rng.gauss(0.0, 1.0)

    def update_sensors(self, dt: float) -> None:
        ready = self.ekf_ready
        if self.gps_noise is not None:
            self._gauss_markov(self.gps_noise_ne, self.gps_noise[0], self.gps_noise[1], dt)
        if self.att_noise is not None:
            self._gauss_markov(self.att_noise_rpy, self.att_noise[0], self.att_noise[1], dt)
        if self.gps_enabled and ready:
            self.gps_fix, self.gps_sats = self.GPS_FIX_OK, 10
            # drift decays back once GPS is back
            k = min(1.0, dt / 2.0)
            self.est_offset_ne[0] -= self.est_offset_ne[0] * k
            self.est_offset_ne[1] -= self.est_offset_ne[1] * k
        elif not self.gps_enabled and self.gps_lost_t is not None:
            if self.t - self.gps_lost_t >= 0.4:
                self.gps_fix, self.gps_sats = 1, 3
            # dead reckoning drift: random-walk velocity error
            rng = self.sim.rng
            for i in range(2):
                self._drift_v[i] += rng.gauss(0.0, 0.02) * math.sqrt(dt)
                self._drift_v[i] = max(-0.2, min(0.2, self._drift_v[i]))
                self.est_offset_ne[i] += self._drift_v[i] * dt
        else:
            self.gps_fix, self.gps_sats = 0, 0

    GPS_FIX_OK = 3

    # ------------------------------------------------------------------ main update

    def update(self, dt: float) -> None:
        sim = self.sim
        self.update_sensors(dt)
        self.update_firmware(dt)
        wind = sim.wind
        if sim.copter is not None:
            c = sim.copter
            c.ground_d_m = sim.ground_d_m(c.s.pos_ned_m[0], c.s.pos_ned_m[1])
            sp = self.sp if self.armed else CopterSetpoint()
            # the controller flies on the estimate: an estimate error moves the vehicle
            if sp.pos_ned_m is not None and (self.est_offset_ne[0] or self.est_offset_ne[1]
                                             or self.glitch_ne[0] or self.glitch_ne[1]
                                             or self.gps_noise is not None):
                off_n = self.est_offset_ne[0] + self.glitch_ne[0] + self.gps_noise_ne[0]
                off_e = self.est_offset_ne[1] + self.glitch_ne[1] + self.gps_noise_ne[1]
                sp = dataclasses.replace(sp, pos_ned_m=(sp.pos_ned_m[0] - off_n,
                                                        sp.pos_ned_m[1] - off_e,
                                                        sp.pos_ned_m[2]))
            c.step(dt, sp, wind.ned_mps, wind.params.mean_ned_mps,
                   sat_min_tilt_rad=self.SATURATED_MIN_TILT_RAD)
            bp = sim.battery.params
            cur = 0.0
            if self.armed:
                # current follows the thrust actually produced (a failed motor draws little)
                lift = c.s.throttle * c.thrust_capacity() / sim.config.copter.hover_throttle
                cur = bp.idle_current_a + (bp.hover_current_a - bp.idle_current_a) * (
                    min(lift, 3.0) ** 1.5)
            sim.battery.step(dt, cur)
        else:
            self.update_plane(dt)
        self.after_physics(dt)
        self.emit_streams()

    def update_firmware(self, dt: float) -> None:
        pass

    def update_plane(self, dt: float) -> None:
        pass

    def after_physics(self, dt: float) -> None:
        pass

    # ------------------------------------------------------------------ geometry

    def geo_to_ned(self, lat: float, lon: float, alt_amsl: float) -> tuple[float, float, float]:
        return self.sim.frame.to_ned(lat, lon, alt_amsl)

    def ned_to_geo(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        return self.sim.frame.to_geodetic(n, e, d)

    def attitude(self) -> tuple[float, float, float]:
        """The attitude the firmware reports (truth + an injected ``att_noise`` error)."""
        s = self.sim
        if s.copter is not None:
            c = s.copter.s
            r, p, y = c.roll_rad, c.pitch_rad, c.yaw_rad
        else:
            assert s.plane is not None
            r, p, y = s.plane.roll_rad, s.plane.pitch_rad, s.plane.heading_rad
        if self.att_noise is None:
            return r, p, y
        e = self.att_noise_rpy
        return r + e[0], p + e[1], y + e[2]

    def heading_deg(self) -> float:
        return math.degrees(self.attitude()[2]) % 360.0

    def throttle(self) -> float:
        s = self.sim
        if not self.armed:
            return 0.0
        if s.copter is not None:
            return s.copter.s.throttle
        assert s.plane is not None
        return s.plane.throttle

    # ------------------------------------------------------------------ common builders

    def build_GLOBAL_POSITION_INT(self) -> Any:
        n, e, d = self.est_pos_ned()
        lat, lon, alt = self.ned_to_geo(n, e, d)
        v = self.truth_vel()
        return self.mav.global_position_int_encode(
            self.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(alt * 1000),
            int((self.home_ned[2] - d) * 1000), int(v[0] * 100), int(v[1] * 100),
            int(v[2] * 100), int(self.heading_deg() * 100) % 36000)

    def build_LOCAL_POSITION_NED(self) -> Any:
        n, e, d = self.est_pos_ned()
        v = self.truth_vel()
        return self.mav.local_position_ned_encode(self.time_boot_ms, n, e, d, v[0], v[1], v[2])

    def build_ATTITUDE(self) -> Any:
        r, p, y = self.attitude()
        yr = self.sim.copter.s.yaw_rate_rad_s if self.sim.copter is not None else 0.0
        return self.mav.attitude_encode(self.time_boot_ms, r, p, _wrap_pi(y), 0.0, 0.0, yr)

    def quaternion(self) -> list[float]:
        r, p, y = self.attitude()
        cr, sr = math.cos(r / 2), math.sin(r / 2)
        cp, sp = math.cos(p / 2), math.sin(p / 2)
        cy, sy = math.cos(y / 2), math.sin(y / 2)
        return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]

    def build_ATTITUDE_QUATERNION(self) -> Any:
        q = self.quaternion()
        yr = self.sim.copter.s.yaw_rate_rad_s if self.sim.copter is not None else 0.0
        return self.mav.attitude_quaternion_encode(self.time_boot_ms, q[0], q[1], q[2], q[3],
                                                   0.0, 0.0, yr, [0.0, 0.0, 0.0, 0.0])

    def gps_geo(self) -> tuple[float, float, float]:
        tr = self.truth_pos()
        return self.ned_to_geo(tr[0] + self.glitch_ne[0] + self.gps_noise_ne[0],
                               tr[1] + self.glitch_ne[1] + self.gps_noise_ne[1], tr[2])

    def build_GPS_RAW_INT(self) -> Any:
        v = self.truth_vel()
        if self.gps_fix >= 2:
            lat, lon, alt = self.gps_geo()
            spd = math.hypot(v[0], v[1])
            cog = int(math.degrees(math.atan2(v[1], v[0])) % 360 * 100) if spd > 0.2 else 0
            return self.mav.gps_raw_int_encode(
                self.time_usec, self.gps_fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(alt * 1000), 121, 200, int(spd * 100), cog, self.gps_sats, int(alt * 1000),
                300, 300, 0, 0, 0)
        return self.mav.gps_raw_int_encode(self.time_usec, self.gps_fix, 0, 0, 0, 9999, 9999, 0,
                                           0, self.gps_sats, 0, 0, 0, 0, 0, 0)

    def build_SYSTEM_TIME(self) -> Any:
        return self.mav.system_time_encode(int((self.boot_unix_s + self.t) * 1e6),
                                           self.time_boot_ms)

    def build_HOME_POSITION(self) -> Any:
        lat, lon, alt = self.home_geo
        n, e, d = self.home_ned
        return self.mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                             int(alt * 1000), n, e, d, self.home_q(), 0.0, 0.0,
                                             0.0, self.time_usec)

    def home_q(self) -> list[float]:
        nan = float("nan")
        return [nan, nan, nan, nan]

    def build_EXTENDED_SYS_STATE(self) -> Any:
        return self.mav.extended_sys_state_encode(0, self.landed_state())

    def landed_state(self) -> int:
        return M.MAV_LANDED_STATE_ON_GROUND if self.landed else M.MAV_LANDED_STATE_IN_AIR

    def agl_m(self) -> float:
        tr = self.truth_pos()
        ground = self.sim.ground_d_m(tr[0], tr[1])
        return max(0.0, ground - tr[2])

    def build_DISTANCE_SENSOR(self) -> Any:
        r, p, _ = self.attitude()
        agl = self.agl_m() / max(0.2, math.cos(r) * math.cos(p))
        cm = int(min(agl, 100.0) * 100)
        return self.mav.distance_sensor_encode(self.time_boot_ms, 10, 10000, cm, 0, 0,
                                               M.MAV_SENSOR_ROTATION_PITCH_270, 0)

    def accel_body(self) -> tuple[float, float, float]:
        s = self.sim
        if s.copter is not None and not s.copter.s.on_ground:
            a = s.copter.s.acc_ned_mps2
            r, p, y = self.attitude()
            # specific force in NED then rotated to body (small-angle adequate)
            f = (a[0], a[1], a[2] - 9.80665)
            cy, sy = math.cos(y), math.sin(y)
            fx = f[0] * cy + f[1] * sy
            fy = -f[0] * sy + f[1] * cy
            cp, sp_ = math.cos(p), math.sin(p)
            cr, sr = math.cos(r), math.sin(r)
            bx = fx * cp - f[2] * sp_
            bz0 = fx * sp_ + f[2] * cp
            by = fy * cr + bz0 * sr
            bz = -fy * sr + bz0 * cr
            return bx, by, bz
        return 0.0, 0.0, -9.80665

    def build_HIGHRES_IMU(self) -> Any:
        ax, ay, az = self.accel_body()
        alt = self.ned_to_geo(*self.est_pos_ned())[2]
        return self.mav.highres_imu_encode(self.time_usec, ax, ay, az, 0.0, 0.0, 0.0, 0.2, 0.05,
                                           -0.4, 1013.25 - alt * 0.12, 0.0, alt, 25.0, 0x1FFF, 0)

    def build_SCALED_IMU(self) -> Any:
        ax, ay, az = self.accel_body()
        return self.mav.scaled_imu_encode(self.time_boot_ms, int(ax / 9.80665 * 1000),
                                          int(ay / 9.80665 * 1000), int(az / 9.80665 * 1000),
                                          0, 0, 0, 224, 80, -528, 2753)

    def build_RAW_IMU(self) -> Any:
        ax, ay, az = self.accel_body()
        return self.mav.raw_imu_encode(self.time_usec, int(ax / 9.80665 * 1000),
                                       int(ay / 9.80665 * 1000), int(az / 9.80665 * 1000),
                                       0, 0, 0, 224, 80, -528, 0, 2753)

    def build_SCALED_PRESSURE(self) -> Any:
        alt = self.ned_to_geo(*self.truth_pos())[2]
        press = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return self.mav.scaled_pressure_encode(self.time_boot_ms, press, 0.0, 2500, 0)

    def servo_pwm(self) -> list[int]:
        s = self.sim
        if s.copter is not None:
            if not self.armed:
                return [1000, 1000, 1000, 1000]
            return [int(1000 + 950 * min(1.0, o)) for o in s.copter.s.motor_out]
        return [1500, 1500, int(1000 + 1000 * self.throttle()), 1500]

    def build_SERVO_OUTPUT_RAW(self) -> Any:
        pwm = self.servo_pwm() + [0] * 12
        return self.mav.servo_output_raw_encode(self.time_usec & 0xFFFFFFFF, 0, *pwm[:16])

    def build_TIMESYNC(self) -> Any:
        return self.mav.timesync_encode(0, self.time_usec * 1000)
