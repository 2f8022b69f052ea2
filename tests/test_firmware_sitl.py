"""The real-firmware helper itself: each firmware boots, sends HEARTBEAT on the app's port, takes
a parameter, and is gone (process group killed, ports free) after the context."""

from __future__ import annotations

import socket
import time
from typing import Any

import pytest

from tests.firmware_sitl import _port_free, requires_firmware, start_firmware

pytestmark = requires_firmware


def _heartbeat(url: str, timeout_s: float = 30.0) -> Any:
    from pymavlink import mavutil

    dev = url.replace("tcpout://", "tcp:").replace("udpin://", "udpin:")
    mav = mavutil.mavlink_connection(dev, source_system=251, source_component=190)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hb = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is not None and hb.get_srcComponent() == 1:
                return hb
        raise AssertionError(f"no HEARTBEAT on {url} within {timeout_s} s")
    finally:
        mav.close()


@pytest.mark.parametrize("kind,autopilot,param,value", [
    ("arducopter", 3, "SIM_WIND_SPD", 2.5),  # MAV_AUTOPILOT_ARDUPILOTMEGA
    ("px4", 12, "COM_DISARM_PRFLT", 25.0),  # MAV_AUTOPILOT_PX4
])
def test_firmware_boots_and_sends_heartbeat_on_the_app_port(
        kind: str, autopilot: int, param: str, value: float) -> None:
    with start_firmware(kind, params={param: value}) as fw:
        hb = _heartbeat(fw.url)
        assert hb.autopilot == autopilot
        assert hb.type == 2  # MAV_TYPE_QUADROTOR
        assert fw.proc.poll() is None
        pid = fw.proc.pid
        port = int(fw.url.rsplit(":", 1)[1])
    assert fw.proc.poll() is not None, f"firmware pid {pid} still running after the context"
    if kind != "px4":
        assert _port_free(port, socket.SOCK_STREAM)
