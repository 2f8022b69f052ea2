"""MAVLink commands with acknowledgement: COMMAND_LONG / COMMAND_INT → COMMAND_ACK.

Public API (``client = link.commands`` or ``CommandClient(link)``)::

    ack = await client.command_long(cmd, p1..p7 as params=(...), want="arm", timeout_s=1.0, retries=3)
    ack = await client.command_int(cmd, frame, params=(p1, p2, p3, p4), x_degE7, y_degE7, z, ...)
    await client.set_message_interval("ATTITUDE", 10.0)
    client.ack(incoming_command_msg, result)        # answer a command addressed to us

Semantics (what the firmwares do, see ``../shared/data/sitl/BEHAVIOUR.md``):

- COMMAND_LONG retries carry an increasing ``confirmation`` counter (0, 1, 2, ...); COMMAND_INT
  has none and is simply re-sent.
- ``MAV_RESULT_IN_PROGRESS`` ACKs extend the wait (up to ``in_progress_timeout_s``) until the
  final result.
- ``acks=2`` waits for a second ACK (PX4 answers DO_SET_MODE with ACCEPTED, then the real
  result); if the second does not come within ``second_ack_timeout_s`` the first stands.
- A final result other than ACCEPTED raises :class:`CommandRejected` (``check=True``), silence
  after all retries raises :class:`LinkTimeout`. Both say what was wanted and what came back.
- Only one command with a given id is in flight at a time (ACKs carry only the id).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypedDict

from flight.errors import CommandRejected, LinkTimeout
from flight.link_types import command_name, mavlink, message_id, result_name

if TYPE_CHECKING:
    from typing_extensions import Unpack

    from flight.link import MavLink

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class CommandAck:
    """The final answer to a command."""

    t_s: float
    command: int
    command_name: str
    result: int
    result_name: str
    progress: int
    result_param2: int
    attempts: int  # transmissions made
    acks: tuple[int, ...]  # every MAV_RESULT received for this command, in order
    latency_s: float  # from the first transmission to the final ACK

    @property
    def accepted(self) -> bool:
        return self.result == 0


class CommandOptions(TypedDict, total=False):
    """Keyword options of :meth:`CommandClient.command_long` / ``command_int`` (default):
    want (""): what the command is for, in errors and logs (default the command's name);
    timeout_s (1.0): wait for an ACK per transmission, s; retries (3): re-sends after silence;
    acks (1): 2 = wait ``second_ack_timeout_s`` (0.5 s) for a second ACK;
    in_progress_timeout_s (30.0): wait after MAV_RESULT_IN_PROGRESS, s; check (True): raise
    :class:`CommandRejected` unless ACCEPTED; target (the link's target): (sysid, compid)."""

    want: str
    timeout_s: float
    retries: int
    acks: int
    second_ack_timeout_s: float
    in_progress_timeout_s: float
    check: bool
    target: tuple[int, int] | None


class CommandClient:
    """Sends commands on a :class:`flight.link.MavLink` and waits for their COMMAND_ACK."""

    def __init__(self, link: MavLink) -> None:
        self.link = link
        self._locks: dict[int, asyncio.Lock] = collections.defaultdict(asyncio.Lock)
        self.history: collections.deque[CommandAck] = collections.deque(maxlen=200)

    # -- public ------------------------------------------------------------------------------

    async def command_long(
        self, command: int, params: Sequence[float] = (), **opts: Unpack[CommandOptions],
    ) -> CommandAck:
        """COMMAND_LONG ``command`` with up to 7 ``params`` (missing = 0, NaN allowed)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        mav = self.link.mav

        def build(attempt: int, sysid: int, compid: int) -> Any:
            return mav.command_long_encode(sysid, compid, command, min(attempt, 255), *p)

        return await self._run(command, build, **opts)

    async def command_int(
        self, command: int, frame: int, params: Sequence[float] = (), x: int = 0, y: int = 0,
        z: float = 0.0, **opts: Unpack[CommandOptions],
    ) -> CommandAck:
        """COMMAND_INT ``command`` in ``frame`` with params 1-4 and x/y (degE7) and z."""
        p = [float(v) for v in params] + [0.0] * (4 - len(params))
        if len(p) != 4:
            raise ValueError(f"COMMAND_INT takes at most 4 params, got {len(params)}")
        if not math.isfinite(z):
            raise ValueError(f"COMMAND_INT z must be finite, got {z}")
        mav = self.link.mav

        def build(_attempt: int, sysid: int, compid: int) -> Any:
            return mav.command_int_encode(sysid, compid, frame, command, 0, 0, *p, int(x), int(y), float(z))

        return await self._run(command, build, **opts)

    async def set_message_interval(self, msg: str | int, hz: float, **kw: Any) -> CommandAck:
        """MAV_CMD_SET_MESSAGE_INTERVAL (``hz`` 0 = stop, < 0 = firmware default)."""
        mid = message_id(msg)
        interval_us = 0 if hz < 0 else (-1 if hz == 0 else int(round(1e6 / hz)))
        return await self.command_long(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, interval_us),
            want=f"{msg} at {hz:g} Hz", **kw,
        )

    def ack(self, cmd_msg: Any, result: int, progress: int = 0) -> None:
        """Answer a COMMAND_LONG/INT addressed to us (e.g. the operator's MAV_CMD_USER_1)."""
        self.link.send(
            self.link.mav.command_ack_encode(
                cmd_msg.command, result, progress, 0,
                cmd_msg.get_srcSystem(), cmd_msg.get_srcComponent(),
            )
        )

    # -- machinery ---------------------------------------------------------------------------

    async def _run(
        self, command: int, build: Callable[[int, int, int], Any], *, want: str = "",
        timeout_s: float = 1.0, retries: int = 3, acks: int = 1,
        second_ack_timeout_s: float = 0.5, in_progress_timeout_s: float = 30.0,
        check: bool = True, target: tuple[int, int] | None = None,
    ) -> CommandAck:
        """Send ``build(attempt, sysid, compid)`` until its final COMMAND_ACK (options and
        defaults: :class:`CommandOptions`)."""
        sysid, compid = target or self.link.target_ids()
        name = command_name(command)
        want_s = want or name
        me_sys, me_comp = self.link.config.sysid, self.link.config.compid
        clock = self.link.clock

        def mine(m: Any) -> bool:
            if m.command != command:
                return False
            ts = getattr(m, "target_system", 0)
            tc = getattr(m, "target_component", 0)
            # the ACK goes to the sysid we sent as: the vehicle's with sysid_from_target
            return ts in (0, me_sys, self.link.mav.srcSystem) and tc in (0, me_comp)

        async with self._locks[command]:
            with self.link.subscribe("COMMAND_ACK", maxsize=64) as sub:
                results: list[int] = []
                attempts = 0
                t_first = clock.now_s()
                final: Any = None
                progress_deadline: float | None = None
                while final is None:
                    if progress_deadline is None:
                        if attempts > retries:
                            break
                        self.link.send(build(attempts, sysid, compid))
                        attempts += 1
                        deadline = clock.now_s() + timeout_s
                    else:
                        deadline = progress_deadline
                    m = await sub.next_matching(mine, deadline, clock.now_s)
                    if m is None:
                        if progress_deadline is not None:
                            break  # IN_PROGRESS then silence
                        continue  # retry
                    results.append(m.result)
                    if m.result == 5:  # MAV_RESULT_IN_PROGRESS
                        progress_deadline = clock.now_s() + in_progress_timeout_s
                        continue
                    final = m
                if final is None:
                    got = ", ".join(result_name(r) for r in results) or "no COMMAND_ACK"
                    raise LinkTimeout(
                        f"COMMAND_ACK for {name} ({want_s})",
                        timeout_s * max(1, attempts), got,
                    )
                if acks >= 2 and final.result == 0:
                    m2 = await sub.next_matching(
                        mine, clock.now_s() + second_ack_timeout_s, clock.now_s)
                    if m2 is not None:
                        results.append(m2.result)
                        final = m2
                ack = CommandAck(
                    t_s=clock.now_s(), command=command, command_name=name, result=final.result,
                    result_name=result_name(final.result), progress=getattr(final, "progress", 0),
                    result_param2=getattr(final, "result_param2", 0), attempts=attempts,
                    acks=tuple(results), latency_s=clock.now_s() - t_first,
                )
                self.history.append(ack)
                log.info("%s -> %s (attempts %d)", name, ack.result_name, attempts)
                if check and not ack.accepted:
                    raise CommandRejected(ack.result_name, name, want_s)
                return ack
