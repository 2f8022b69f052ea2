"""Real MAVSDK (native mavsdk 4.x binding) flies the px4 flavour over UDP on 127.0.0.1:
connect -> healthy -> arm -> takeoff 20 m -> goto_location 40 m -> land -> disarmed.
Positions are asserted on the simulator's ground truth (sim time)."""

from __future__ import annotations

import asyncio
import math
import socket

import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from sitl.server import SimServer  # noqa: E402
from sitl.sim import SimConfig, Simulator  # noqa: E402


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _until(pred, timeout_s: float, what: str, sim: Simulator) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not pred():
        if loop.time() > end:
            tr = sim.truth
            raise TimeoutError(f"{what}: sim t={tr.t_s:.1f} mode={tr.mode_name} "
                               f"armed={tr.armed} pos={tr.pos_ned_m}")
        await asyncio.sleep(0.05)


@pytest.mark.slow
async def test_mavsdk_flies_px4_flavour() -> None:
    port = _free_udp_port()
    sim = Simulator(SimConfig(autopilot="px4", ekf_ready_s=1.0))
    server = SimServer(sim, [f"udpout://127.0.0.1:{port}"], speedup=8.0, tick_s=0.02)
    task = asyncio.create_task(server.run(400.0))
    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    drone = Mavsdk(cfg)
    try:
        await drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await drone.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel, act = TelemetryAsync(system), ActionAsync(system)
        async def healthy() -> bool:
            h = await tel.health()
            return bool(h.is_global_position_ok and h.is_home_position_ok and h.is_armable)
        loop = asyncio.get_running_loop()
        end = loop.time() + 15
        while not await healthy():
            assert loop.time() < end, "MAVSDK never reported healthy"
            await asyncio.sleep(0.1)
        await act.set_takeoff_altitude(20.0)
        await act.arm()
        t_cmd = sim.truth.t_s
        await act.takeoff()
        await _until(lambda: sim.truth.alt_rel_m > 19.0 and sim.truth.mode_name == "AUTO.LOITER",
                     60, "takeoff to 20 m", sim)
        # real PX4 SIH: AUTO.LOITER at 19.5 m 18.2 s after the takeoff command
        assert 14.0 < sim.truth.t_s - t_cmd < 23.0
        assert abs(sim.truth.alt_rel_m - 20.0) < 1.0 and math.hypot(*sim.truth.pos_ned_m[:2]) < 1
        lat, lon, alt = sim.frame.to_geodetic(40.0, 0.0, -20.0)
        t_goto = sim.truth.t_s
        await act.goto_location(lat, lon, alt, 0.0)
        await _until(lambda: math.dist(sim.truth.pos_ned_m[:2], (40.0, 0.0)) < 1.0, 60,
                     "goto 40 m north", sim)
        assert 9.0 < sim.truth.t_s - t_goto < 17.0  # real: within 1 m after 12.7 s
        assert abs(sim.truth.alt_rel_m - 20.0) < 1.0
        assert sim.truth.mode_name == "AUTO.LOITER"  # PX4 repositions in Hold
        await act.land()
        await _until(lambda: not sim.truth.armed, 90, "land and disarm", sim)
        tr = sim.truth
        assert tr.on_ground and tr.landed
        assert math.dist(tr.pos_ned_m[:2], (40.0, 0.0)) < 1.5
        end = loop.time() + 5
        while await tel.armed():  # MAVSDK sees the disarm on the next HEARTBEAT
            assert loop.time() < end, "MAVSDK still reports armed"
            await asyncio.sleep(0.1)
    finally:
        drone.destroy()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
