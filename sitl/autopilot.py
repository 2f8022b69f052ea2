"""Firmware base shared by the ArduPilot and PX4 flavours: MAVLink 2 framing and signing,
message dispatch, parameters, message streams, failure hooks and sensor/estimator state; the
mission protocol (:mod:`sitl.mission`) and the generic message builders (:mod:`sitl.telemetry`)
are mixed in. Flavours (:mod:`sitl.ardupilot`, :mod:`sitl.px4`) add HEARTBEAT encoding,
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
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import all as mavlink

from sitl.failures import Failure
from sitl.mission import MissionItem, _MissionProtocol
from sitl.telemetry import _TelemetryBuilders
from sitl.vehicle import CopterSetpoint

if TYPE_CHECKING:
    from sitl.sim import Simulator

log = logging.getLogger(__name__)

__all__ = ["CMD_NAMES", "PREARM_BIT", "Firmware", "M", "MissionItem"]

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




class Firmware(_MissionProtocol, _TelemetryBuilders):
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
