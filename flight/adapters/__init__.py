"""Autopilot adapters behind one protocol.

``adapter = await make_adapter(link, autopilot=None)`` waits for the autopilot's HEARTBEAT on
``link`` and returns :class:`ArduPilotCopter` / :class:`ArduPilotPlane` / :class:`Px4` from
HEARTBEAT.autopilot and type, or the one forced with ``autopilot="ardupilot"|"px4"``; with
``configure=True`` it also asks for the streams the companion needs (ACKs returned in
``adapter.stream_acks``). See :mod:`flight.adapters.base` for the shared API.
"""

from __future__ import annotations

from typing import Any

from flight.adapters.ardupilot import ArduPilotCopter, ArduPilotPlane
from flight.adapters.base import AdapterBase, AutopilotAdapter, distance_m
from flight.adapters.px4 import Px4
from flight.errors import NotSupported
from flight.state import StateTracker
from flight.telemetry import FIXED_WING_TYPES, Autopilot

__all__ = [
    "AdapterBase", "AutopilotAdapter", "ArduPilotCopter", "ArduPilotPlane", "Px4",
    "distance_m", "make_adapter",
]



async def make_adapter(
    link: Any,
    autopilot: str | Autopilot | None = None,
    tracker: StateTracker | None = None,
    configure: bool = True,
    timeout_s: float = 10.0,
) -> AdapterBase:
    """Choose and build the adapter for the autopilot on ``link`` (already started)."""
    target = await link.wait_target(timeout_s)
    ap = autopilot
    if isinstance(ap, str):
        try:
            ap = Autopilot(ap.lower())
        except ValueError:
            raise ValueError(f"autopilot = {autopilot!r}; one of 'ardupilot', 'px4'") from None
    if ap is None or ap is Autopilot.UNKNOWN:
        ap = target.autopilot
    adapter: AdapterBase
    if ap is Autopilot.ARDUPILOT:
        cls = ArduPilotPlane if target.mav_type in FIXED_WING_TYPES else ArduPilotCopter
        adapter = cls(link, tracker)
    elif ap is Autopilot.PX4:
        adapter = Px4(link, tracker)
    else:
        raise NotSupported(f"autopilot {target.autopilot_raw} (MAV_AUTOPILOT) has no adapter")
    if tracker is None:
        await adapter.tracker.wait_for(lambda s: s.heartbeat_t_s is not None, timeout_s,
                                       "autopilot HEARTBEAT decoded")
    adapter.stream_acks = await adapter.configure_streams() if configure else {}
    adapter.restream_on_regain = configure
    return adapter
