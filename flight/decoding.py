"""Small pure helpers for decoding MAVLink fields: finite floats, NUL-terminated text, the
AUTOPILOT_VERSION firmware string and the estimator status flags."""

from __future__ import annotations

import math
from typing import Any


def _f(x: Any) -> float | None:
    """float(x) when finite, else None."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _text(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("utf-8", "replace")
    return str(raw).split("\x00", 1)[0]


_FW_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}


def firmware_version_string(flight_sw_version: int) -> str:
    major = (flight_sw_version >> 24) & 0xFF
    minor = (flight_sw_version >> 16) & 0xFF
    patch = (flight_sw_version >> 8) & 0xFF
    kind = _FW_TYPES.get(flight_sw_version & 0xFF, str(flight_sw_version & 0xFF))
    return f"{major}.{minor}.{patch}-{kind}" if kind != "official" else f"{major}.{minor}.{patch}"


# EKF_STATUS_REPORT flags (ArduPilot) and ESTIMATOR_STATUS flags (PX4) share the bit layout.
EKF_ATTITUDE = 1
EKF_VELOCITY_HORIZ = 2
EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128
EKF_GPS_GLITCH = 1 << 10  # ESTIMATOR_STATUS (PX4)
EKF_UNINITIALIZED = 1 << 10  # EKF_STATUS_REPORT (ArduPilot)
