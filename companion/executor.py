"""The command executor: one motion command in flight at a time through the adapter (a new
one cancels the one in flight), with a timeout, every outcome journalled (``ack``) and handed
back as a :class:`companion.decision.model.CommandDone` event. Typed adapter errors become
results: ``CommandRejected`` → its MAV_RESULT, ``LinkTimeout`` → TIMEOUT, ``NotSupported`` →
UNSUPPORTED, anything else → ERROR (a failed command, never a crash)."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from companion.config import AutopilotConfig
from companion.decision.model import CommandDone, DeployParachute, LandHere, Reposition
from companion.journal import Journal
from flight.adapters.base import AutopilotAdapter
from flight.errors import CommandRejected, LinkTimeout, NotSupported
from flight.modes import CommandKind

Motion = Reposition | LandHere | DeployParachute
COMMAND_KINDS: dict[type, CommandKind] = {Reposition: CommandKind.REPOSITION,
                                          LandHere: CommandKind.LAND,
                                          DeployParachute: CommandKind.PARACHUTE}
ACK_SLACK_S = 3.5  # beyond the adapter's own retries before the executor gives up


def command_timeout_s(ap: AutopilotConfig) -> float:
    """How long one command may take: every retry's timeout plus 3.5 s."""
    return ap.command_timeout_s * (ap.command_retries + 1) + ACK_SLACK_S


class CommandExecutor:
    """Sends motion commands; ``post`` receives each :class:`CommandDone`."""

    def __init__(self, adapter: AutopilotAdapter, ap: AutopilotConfig, journal: Journal,
                 now: Callable[[], float], post: Callable[[CommandDone], None]) -> None:
        self.adapter = adapter
        self.ap = ap
        self.journal = journal
        self.now = now
        self.post = post
        self.task: asyncio.Task[None] | None = None

    def busy(self) -> bool:
        return self.task is not None and not self.task.done()

    def cancel(self) -> None:
        if self.task is not None and not self.task.done():
            self.task.cancel()

    def send(self, a: Motion) -> None:
        """Start ``a`` (cancelling the command in flight)."""
        self.cancel()
        kind = COMMAND_KINDS[type(a)]
        self.task = asyncio.create_task(self._run(kind, a), name=f"fl-cmd-{kind}")

    def _coro(self, a: Motion) -> Awaitable[None]:
        if isinstance(a, Reposition):
            return self.adapter.reposition(a.lat_deg, a.lon_deg, a.alt_amsl_m)
        if isinstance(a, LandHere):
            return self.adapter.land_here()
        return self.adapter.deploy_parachute()

    async def _run(self, kind: CommandKind, a: Motion) -> None:
        t0 = self.now()
        ok, result, detail = True, "ACCEPTED", ""
        try:
            await asyncio.wait_for(self._coro(a), command_timeout_s(self.ap))
        except asyncio.CancelledError:
            self.journal.write("ack", self.now(), cmd=kind, result="CANCELLED")
            raise
        except CommandRejected as e:
            ok, result, detail = False, e.result, (e.detail or str(e))
        except (LinkTimeout, TimeoutError) as e:
            ok, result, detail = False, "TIMEOUT", str(e)
        except NotSupported as e:
            ok, result, detail = False, "UNSUPPORTED", str(e)
        except Exception as e:  # noqa: BLE001 - reported as a failed command, not a crash
            ok, result, detail = False, "ERROR", f"{type(e).__name__}: {e}"
        self.journal.write("ack", self.now(), cmd=kind, result=result, detail=detail,
                           latency_s=self.now() - t0)
        self.post(CommandDone(kind, ok, result, detail))
