"""The two MAVLink links of a closed-loop run on the built-in simulator: the GCS's and the app's.

One place for what the scenario suite (`companion.scenarios`) and the fixed-wing runs
(`companion.glide_run`) both open: ``sitl.harness.TwoLinks`` over memory pipes, a GCS link
(sysid 255, compid 190, no TIMESYNC) and the companion's link (its tlog in the run's log dir),
each started and wrapped in its autopilot adapter; both closed on the way out, also on error.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, NamedTuple

from flight.adapters import make_adapter
from flight.link import LinkConfig, MavLink
from sitl.harness import TwoLinks


class SimLinks(NamedTuple):
    links: TwoLinks
    gcs_link: MavLink
    comp_link: MavLink
    gcs: Any   # the GCS side's AutopilotAdapter
    comp: Any  # the app's AutopilotAdapter


@contextlib.asynccontextmanager
async def app_links(sim: Any, autopilot: str, log_path: Path) -> AsyncIterator[SimLinks]:
    """``async with app_links(sim, "px4", dir) as (links, gcs_link, comp_link, gcs, comp)``."""
    async with TwoLinks(sim) as links:
        gcs_link = MavLink(links.gcs, LinkConfig(sysid=255, compid=190, timesync_hz=0))
        comp_link = MavLink(links.comp, LinkConfig(tlog_path=str(log_path / "link.tlog")))
        try:
            await gcs_link.start()
            await comp_link.start()
            gcs = await make_adapter(gcs_link, autopilot)
            comp = await make_adapter(comp_link, autopilot)
            yield SimLinks(links, gcs_link, comp_link, gcs, comp)
        finally:
            for lk in (gcs_link, comp_link):
                with contextlib.suppress(BaseException):
                    await lk.close()
