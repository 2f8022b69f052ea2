"""Waiting for a vehicle to be ready to arm, the way a ground station does, and arming it then.

The checks themselves are the pure :func:`flight.readiness.unmet_checks`; this is the loop
around them (the adapter's clock, so simulated time under :func:`sitl.vtime.run`):
:func:`wait_ready` polls the state until no check fails, :func:`arm_when_ready` arms after that
and retries while the firmware answers ARM with "not ready" — never forced.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Awaitable, Callable
from typing import Any

from flight.errors import CommandRejected, NotReady
from flight.readiness import UnmetCheck, prearm_texts
from flight.telemetry import VehicleState

log = logging.getLogger(__name__)

Progress = Callable[[list[UnmetCheck], float], None]

#: ARM answers that mean "not ready yet" (try again later), not "cannot"
NOT_READY_RESULTS = ("MAV_RESULT_FAILED", "MAV_RESULT_TEMPORARILY_REJECTED", "MAV_RESULT_DENIED")


async def wait_ready(adapter: Any, timeout_s: float, progress: Progress | None = None,
                     progress_every_s: float = 5.0, poll_s: float = 0.25) -> VehicleState:
    """Wait until ``adapter.unmet_checks()`` is empty. ``progress(unmet, waited_s)`` is called
    when the failing checks change and every ``progress_every_s`` s. Raises :class:`NotReady`
    with the checks still failing after ``timeout_s`` s."""
    link = adapter.link
    t0 = link.now_s()
    last_names: tuple[str, ...] | None = None
    last_report = -math.inf
    while True:
        unmet = adapter.unmet_checks()
        if not unmet:
            return adapter.state  # type: ignore[no-any-return]
        waited = link.now_s() - t0
        names = tuple(u.name for u in unmet)
        if progress is not None and (names != last_names
                                     or waited - last_report >= progress_every_s):
            progress(unmet, waited)
            last_names, last_report = names, waited
        if waited >= timeout_s:
            raise NotReady(timeout_s, unmet)
        await link.clock.sleep(min(poll_s, timeout_s - waited))


async def arm_when_ready(adapter: Any, timeout_s: float = 120.0, progress: Progress | None = None,
                         before_arm: Callable[[], Awaitable[None]] | None = None,
                         retry_s: float = 2.0) -> int:
    """Wait for readiness, run ``before_arm`` (e.g. set the mode to arm in), ARM (not forced).
    While the firmware still says no (FAILED, TEMPORARILY_REJECTED, DENIED — a check we cannot
    see in telemetry) wait ``retry_s`` s and try again, all within ``timeout_s`` s. Returns the
    number of ARM attempts (0 when already armed; also counted in ``adapter.arm_attempts``);
    raises :class:`NotReady` with the failing
    checks and the last rejection with the firmware's texts."""
    if adapter.state.armed:
        return 0
    link = adapter.link
    t0 = link.now_s()
    attempts = 0
    last: str | None = None
    while True:
        remaining = timeout_s - (link.now_s() - t0)
        try:
            await wait_ready(adapter, max(0.0, remaining), progress)
        except NotReady as exc:
            raise NotReady(timeout_s, exc.unmet, last) from None
        t_try = link.now_s()
        try:
            if before_arm is not None:
                await before_arm()
            attempts += 1
            adapter.arm_attempts += 1
            await adapter.arm()
            return attempts
        except CommandRejected as exc:
            if exc.result not in NOT_READY_RESULTS:
                raise
            await link.clock.sleep(0.1)  # the firmware's reasons follow its ACK
            texts = [t.text.strip() for t in prearm_texts(adapter.state, 60.0)
                     if t.t_s >= t_try - 0.05]
            last = f"{exc.command} {exc.result}" + (f": {'; '.join(texts[-3:])}" if texts
                                                    else "")
            log.info("not ready to arm yet: %s", last)
            if progress is not None:
                progress(adapter.unmet_checks() + [UnmetCheck("arm", last)], link.now_s() - t0)
        if link.now_s() - t0 + retry_s > timeout_s:
            raise NotReady(timeout_s, adapter.unmet_checks() or [UnmetCheck("arm", last or "")],
                           last)
        await link.clock.sleep(retry_s)
