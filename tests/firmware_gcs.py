"""A ground station for the real-firmware tests: heartbeats, RC override, commands and what
the vehicle says (modes, armed, texts, position), pumped from the test's thread.

``Gcs(fw.gcs_url, speedup)``: ArduPilot's SERIAL0 (``tcpout://`` → TCP client) or PX4's GCS
link (``udpin://0.0.0.0:14550``). Times are wall-clock (``time.monotonic()``); the firmware
runs ``speedup`` times faster, so the heartbeat / RC rates are scaled by it.
"""

from __future__ import annotations

import time
from typing import Any


class Gcs:
    """sysid 255 (ArduPilot's SYSID_MYGCS), component 190."""

    def __init__(self, url: str, speedup: float = 1.0) -> None:
        from pymavlink import mavutil

        self.m = mavutil.mavlink
        self.speedup = speedup
        conn = url.replace("tcpout://", "tcp:").replace("udpin://", "udpin:")
        self.mav = mavutil.mavlink_connection(conn, source_system=255, source_component=190)
        self.mode: int | None = None
        self.armed = False
        self.rel_alt_m = 0.0
        self.lat_deg: float | None = None
        self.lon_deg: float | None = None
        self.heading_deg = 0.0
        self.texts: list[tuple[float, str]] = []
        self.modes: list[tuple[float, int]] = []  # (wall time, custom_mode) of each change
        self.rc: list[int] | None = None
        self._hb_t = self._rc_t = 0.0

    def pump(self, seconds: float, until: Any = None) -> bool:
        """Read for ``seconds`` (wall) or until ``until()`` holds; True if it did (or no
        ``until``)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = time.monotonic()
            if now - self._hb_t >= 1.0 / self.speedup:
                self._hb_t = now
                self.mav.mav.heartbeat_send(self.m.MAV_TYPE_GCS, self.m.MAV_AUTOPILOT_INVALID,
                                            0, 0, 0)
            if self.rc is not None and now - self._rc_t >= 0.1 / self.speedup:
                self._rc_t = now
                self.mav.mav.rc_channels_override_send(1, 1, *self.rc)
            msg = self.mav.recv_match(blocking=True, timeout=0.02)
            if msg is not None and msg.get_srcSystem() == 1:
                self._take(msg, now)
            if until is not None and until():
                return True
        return until is None

    def _take(self, msg: Any, now: float) -> None:
        name = msg.get_type()
        if name == "HEARTBEAT" and msg.get_srcComponent() == 1:
            if msg.custom_mode != self.mode:
                self.modes.append((now, msg.custom_mode))
            self.mode, self.armed = msg.custom_mode, bool(msg.base_mode & 0x80)
        elif name == "STATUSTEXT":
            self.texts.append((now, msg.text))
        elif name == "GLOBAL_POSITION_INT":
            self.rel_alt_m = msg.relative_alt / 1000.0
            self.lat_deg, self.lon_deg = msg.lat / 1e7, msg.lon / 1e7
            if msg.hdg != 65535:
                self.heading_deg = msg.hdg / 100.0

    def command(self, cmd: int, *p: float) -> None:
        ps = list(p) + [0.0] * (7 - len(p))
        self.mav.mav.command_long_send(1, 1, cmd, 0, *ps)

    def param(self, name: str, value: float) -> None:
        self.mav.mav.param_set_send(1, 1, name.encode(), value, self.m.MAV_PARAM_TYPE_REAL32)

    def saw(self, text: str, since: float = 0.0) -> bool:
        return any(text in t for w, t in self.texts if w >= since)

    def close(self) -> None:
        self.mav.close()
