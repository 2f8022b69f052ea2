"""Run a :class:`sitl.sim.Simulator` on the running asyncio loop for tests and scenarios.

Use under :func:`sitl.vtime.run` (virtual time) so a minute of flight takes well under a
second::

    async with sim_session(SimConfig(autopilot="px4")) as s:
        link = MavLink(s.transport)  # companion side
        await s.wait_until(lambda t: t.alt_rel_m > 19, timeout_s=60, what="at 20 m")
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import all as mavlink
from pymavlink.dialects.v20 import ardupilotmega as _mav

from flight.transport import MemoryTransport, memory_pipe
from sitl.failures import Failure
from sitl.sim import SimConfig, Simulator, VehicleTruth

log = logging.getLogger(__name__)


@dataclass
class SimSession:
    """A running simulator: ``transport`` is the companion's end of the link."""

    sim: Simulator
    transport: MemoryTransport
    _sim_end: MemoryTransport
    tick_s: float

    @property
    def truth(self) -> VehicleTruth:
        return self.sim.truth

    def inject(self, failure: Failure) -> None:
        self.sim.inject(failure)

    async def wait_until(self, predicate: Callable[[VehicleTruth], bool], timeout_s: float,
                         what: str = "condition") -> VehicleTruth:
        """Wait (on loop time) until ``predicate(truth)``; TimeoutError says what was awaited
        and the last truth."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            tr = self.sim.truth
            if predicate(tr):
                return tr
            if loop.time() >= deadline:
                raise TimeoutError(
                    f"waited {timeout_s:g} s for {what}; last truth t={tr.t_s:.2f} s mode "
                    f"{tr.mode_name} armed={tr.armed} alt_rel={tr.alt_rel_m:.2f} m "
                    f"pos_ned={tuple(round(x, 2) for x in tr.pos_ned_m)}")
            await asyncio.sleep(self.tick_s)


async def _pump_in(sim: Simulator, end: MemoryTransport) -> None:
    while True:
        data = await end.read()
        if not data:
            return
        sim.receive(data)


async def _pump_out(sim: Simulator, end: MemoryTransport, tick_s: float) -> None:
    loop = asyncio.get_running_loop()
    last = loop.time()
    while True:
        await asyncio.sleep(tick_s)
        now = loop.time()
        sim.step(now - last)
        last = now
        out = sim.pop_outgoing()
        if out:
            end.write(out)


@contextlib.asynccontextmanager
async def sim_session(config: SimConfig | None = None, failures: Sequence[Failure] = (),
                      tick_s: float = 0.01, sim: Simulator | None = None
                      ) -> AsyncIterator[SimSession]:
    """Start a simulator stepping on loop time every ``tick_s`` and a memory link to it."""
    if not (0.0 < tick_s <= 1.0):
        raise ValueError(f"sim_session: tick_s={tick_s!r} out of range (0, 1] s")
    sim = sim or Simulator(config or SimConfig(), failures)
    comp_end, sim_end = memory_pipe()
    session = SimSession(sim, comp_end, sim_end, tick_s)
    tasks = [asyncio.create_task(_pump_out(sim, sim_end, tick_s), name="sim-step"),
             asyncio.create_task(_pump_in(sim, sim_end), name="sim-rx")]
    try:
        yield session
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        sim_end.close()
        comp_end.close()


@dataclass(frozen=True, slots=True)
class Received:
    t_s: float  # simulated time the message left the simulator
    msg: object  # a pymavlink message


class DirectLink:
    """Synchronous pymavlink client wired straight to a :class:`Simulator` (no loop): for
    tests and benches that script a flight step by step. ``log`` keeps every received
    message with its simulated time (when ``keep`` is True)."""

    def __init__(self, sim: Simulator, sysid: int = 255, compid: int = 190,
                 keep: bool = True, parse: bool = True) -> None:
        self.sim = sim
        self.mavlink = mavlink
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.keep = keep
        self.parse = parse  # False: only count bytes (benchmarks of the simulator alone)
        self.rx_bytes = 0
        self.log: list[Received] = []
        self.hb_period_s: float | None = None
        self._hb_next = 0.0

    def send(self, msg: object) -> None:
        buf = msg.pack(self.mav)  # type: ignore[attr-defined]
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sim.receive(buf)

    def heartbeat(self) -> None:
        m = self.mavlink
        self.send(self.mav.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def command_long(self, command: int, *params: float, target: tuple[int, int] = (1, 1)
                     ) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target[0], target[1], command, 0, *p))

    def command_int(self, command: int, frame: int, p1: float, p2: float, p3: float, p4: float,
                    x: int, y: int, z: float) -> None:
        self.send(self.mav.command_int_encode(1, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y,
                                              z))

    def param_set(self, name: str, value: float) -> None:
        self.send(self.mav.param_set_encode(1, 1, name.encode(), value, 9))

    def run(self, dt_s: float, tick_s: float = 0.01,
            until: Callable[[], bool] | None = None) -> list[Received]:
        """Step ``dt_s`` (or until ``until()``), parsing what the vehicle sends; returns the
        messages received during this call."""
        out: list[Received] = []
        n = max(1, int(round(dt_s / tick_s)))
        for _ in range(n):
            if self.hb_period_s is not None and self.sim.t_s >= self._hb_next:
                self._hb_next = self.sim.t_s + self.hb_period_s
                self.heartbeat()
            self.sim.step(tick_s)
            data = self.sim.pop_outgoing()
            self.rx_bytes += len(data)
            if data and self.parse:
                for msg in self.rx.parse_buffer(data) or []:
                    r = Received(self.sim.t_s, msg)
                    out.append(r)
                    if self.keep:
                        self.log.append(r)
            if until is not None and until():
                break
        return out

    def guided_takeoff(self, alt_m: float, timeout_s: float = 60.0) -> None:
        """ArduCopter flavour: GUIDED, arm, NAV_TAKEOFF to ``alt_m`` (relative), and step
        until the vehicle is within 5 cm of it."""
        m = self.mavlink
        self.command_long(m.MAV_CMD_DO_SET_MODE, 1, 4)
        self.command_long(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.run(0.5)
        self.command_long(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
        self.run(timeout_s, until=lambda: self.sim.truth.alt_rel_m > alt_m - 0.05)

    def reposition(self, north_m: float, east_m: float, alt_rel_m: float) -> None:
        """DO_REPOSITION (COMMAND_INT, relative altitude) to a point of the local frame."""
        m = self.mavlink
        lat, lon, _ = self.sim.frame.to_geodetic(north_m, east_m, 0.0)
        self.command_int(m.MAV_CMD_DO_REPOSITION, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 1, 0,
                         0, int(lat * 1e7), int(lon * 1e7), alt_rel_m)

    def acks(self, since_s: float = 0.0) -> list[object]:
        return [r.msg for r in self.log
                if r.t_s >= since_s and r.msg.get_type() == "COMMAND_ACK"]  # type: ignore[attr-defined]

    def texts(self, since_s: float = 0.0) -> list[tuple[float, int, str]]:
        return [(r.t_s, r.msg.severity, r.msg.text) for r in self.log  # type: ignore[attr-defined]
                if r.t_s >= since_s and r.msg.get_type() == "STATUSTEXT"]  # type: ignore[attr-defined]


class TwoLinks:
    """Simulator stepping on loop time with two memory links (GCS and companion)."""

    def __init__(self, sim: Any, tick_s: float = 0.01) -> None:
        self.sim = sim
        self.tick_s = tick_s
        self.gcs, self._gcs_sim = memory_pipe()
        self.comp, self._comp_sim = memory_pipe()
        self.tasks: list[asyncio.Task[None]] = []
        self.comp_cut = False  # the companion's radio only (not the GCS)
        # (loop time, name) of every command from the companion that moves the vehicle or
        # changes its mode, as the vehicle received it
        self.comp_commands: list[tuple[float, str]] = []
        self._parser = _mav.MAVLink(None)
        self._parser.robust_parsing = True

    async def __aenter__(self) -> TwoLinks:
        self.tasks = [asyncio.create_task(self._out()),
                      asyncio.create_task(self._in(self._gcs_sim, self._comp_sim)),
                      asyncio.create_task(self._in(self._comp_sim, self._gcs_sim))]
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self.tasks:
            t.cancel()
        for t in self.tasks:
            with contextlib.suppress(BaseException):
                await t
        for e in (self.gcs, self.comp, self._gcs_sim, self._comp_sim):
            e.close()

    async def _in(self, end: Any, other: Any) -> None:
        """Bytes from one client to the vehicle, and routed to the other client (the autopilot
        forwards between its links like ArduPilot's MAVLink routing / mavlink-router)."""
        while True:
            data = await end.read()
            if not data:
                return
            if end is self._comp_sim:
                self._log_commands(data)
            self.sim.receive(data)
            other.write(data)

    _MOVING = frozenset({"DO_REPOSITION", "NAV_LAND", "DO_SET_MODE", "COMPONENT_ARM_DISARM",
                         "NAV_TAKEOFF", "DO_CHANGE_SPEED", "DO_PARACHUTE"})

    def _log_commands(self, data: bytes) -> None:
        now = asyncio.get_running_loop().time()
        for msg in self._parser.parse_buffer(data) or []:
            name = msg.get_type()
            if name in ("COMMAND_LONG", "COMMAND_INT"):
                cmd = _mav.enums["MAV_CMD"].get(msg.command)
                short = cmd.name.removeprefix("MAV_CMD_") if cmd else str(msg.command)
                if short in self._MOVING:
                    self.comp_commands.append((now, short))
            elif name == "SET_MODE" or name.startswith("SET_POSITION_TARGET"):
                self.comp_commands.append((now, name))

    async def _out(self) -> None:
        loop = asyncio.get_running_loop()
        last = loop.time()
        while True:
            await asyncio.sleep(self.tick_s)
            now = loop.time()
            self.sim.step(now - last)
            last = now
            out = self.sim.pop_outgoing()
            if out:
                self._gcs_sim.write(out)
                self._comp_sim.write(out)
