"""How long a freshly launched REAL firmware (``../shared/firmware``) takes to be armable.

For each case the firmware is started fresh (wiped parameters) with
``tests/firmware_sitl.start_firmware``; a client on the app's port asks for the streams, then
every 1 s of wall time sends GUIDED (ArduPilot) and ARM (not forced) until the HEARTBEAT shows
armed. Times are wall seconds from the launch: first HEARTBEAT, GPS 3D fix, HOME_POSITION, EKF
good (ArduPilot EKF_STATUS_REPORT 0x33f-like: attitude, velocity, absolute position; PX4
ESTIMATOR_STATUS), first ARM ACCEPTED; ``rejected`` counts the ARM answers before it.
Cases: ArduCopter at speed-up 1 and 5, PX4 SIH at 1. Deterministic firmware, no seed.

Last line: ``arducopter_x1_armable_s=… arducopter_x5_armable_s=… px4_x1_armable_s=…``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.firmware_sitl import firmware_missing_reason, start_firmware  # noqa: E402

CASES = (("arducopter", 1.0), ("arducopter", 5.0), ("px4", 1.0))
EKF_GOOD = 1 | 2 | 16  # attitude, horizontal velocity, absolute horizontal position


def measure(kind: str, speedup: float, timeout_s: float = 150.0) -> dict[str, Any]:
    from pymavlink import mavutil

    m = mavutil.mavlink
    t0 = time.monotonic()
    out: dict[str, Any] = {"kind": kind, "speedup": speedup, "rejected": 0}
    with start_firmware(kind, speedup=speedup) as fw:
        out["heartbeat_s"] = time.monotonic() - t0
        dev = fw.url.replace("tcpout://", "tcp:").replace("udpin://", "udpin:")
        mav = mavutil.mavlink_connection(dev, source_system=245, source_component=191)
        try:
            hb = mav.wait_heartbeat(timeout=20)
            mav.target_system, mav.target_component = hb.get_srcSystem(), 1
            if kind != "px4":
                mav.mav.request_data_stream_send(1, 1, m.MAV_DATA_STREAM_ALL, 2, 1)
            for msg_id in (m.MAVLINK_MSG_ID_EKF_STATUS_REPORT, m.MAVLINK_MSG_ID_HOME_POSITION,
                           m.MAVLINK_MSG_ID_GPS_RAW_INT, m.MAVLINK_MSG_ID_ESTIMATOR_STATUS):
                mav.mav.command_long_send(1, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                          500_000, 0, 0, 0, 0, 0)
            next_try = 0.0
            while time.monotonic() - t0 < timeout_s:
                now = time.monotonic() - t0
                if now >= next_try:
                    next_try = now + 1.0
                    mav.mav.heartbeat_send(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID,
                                           0, 0, 0)
                    if kind != "px4":
                        mav.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 4,
                                                  0, 0, 0, 0, 0)
                    mav.mav.command_long_send(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                              0, 0, 0, 0, 0, 0)
                msg = mav.recv_match(blocking=True, timeout=0.1)
                if msg is None or msg.get_srcComponent() != 1:
                    continue
                t = msg.get_type()
                if t == "GPS_RAW_INT" and msg.fix_type >= 3:
                    out.setdefault("gps_fix_s", now)
                elif t == "HOME_POSITION":
                    out.setdefault("home_s", now)
                elif t in ("EKF_STATUS_REPORT", "ESTIMATOR_STATUS") and (
                        msg.flags & EKF_GOOD) == EKF_GOOD:
                    out.setdefault("ekf_good_s", now)
                elif t == "COMMAND_ACK" and msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
                    if msg.result == m.MAV_RESULT_ACCEPTED:
                        out.setdefault("armable_s", now)
                    elif "armable_s" not in out:
                        out["rejected"] += 1
                elif t == "HEARTBEAT" and msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED:
                    break
        finally:
            mav.close()
    return out


def main() -> int:
    reason = firmware_missing_reason()
    if reason is not None:
        print(f"bench/cold_start.py: {reason}", file=sys.stderr)
        return 2
    rows = [measure(k, s) for k, s in CASES]
    cols = ("heartbeat_s", "gps_fix_s", "home_s", "ekf_good_s", "armable_s")
    print(f"{'firmware':<12}{'speedup':>8}" + "".join(f"{c:>13}" for c in cols)
          + f"{'rejected':>10}")
    for r in rows:
        cells = "".join(f"{r[c]:13.1f}" if c in r else f"{'-':>13}" for c in cols)
        print(f"{r['kind']:<12}{r['speedup']:8g}{cells}{r['rejected']:10d}")
    print(" ".join(f"{r['kind']}_x{r['speedup']:g}_armable_s={r.get('armable_s', float('nan')):.1f}"
                   for r in rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
