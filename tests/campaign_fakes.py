"""Stand-in run targets for the campaign runner tests (module level: the spawned workers
import them by name)."""

from __future__ import annotations

import os
import time
from typing import Any


def fake_run(params: dict[str, Any], log_root: str) -> dict[str, Any]:
    """``params['behaviour']``: ok (safe landing iff the seed is even), slow (1 s), hang
    (sleeps for ever), raise (an exception inside the run), die (the worker process exits)."""
    from companion.campaign.execute import base_row, execute

    b = params.get("behaviour", "ok")
    if b == "hang":
        time.sleep(3600)
    if b == "die":
        os._exit(3)
    if b == "raise":
        # the real executor turns a run that raised into a crash row with its traceback
        return execute({**params, "scenario": "no_such_scenario", "camera_w": 320,
                        "camera_h": 240}, log_root)
    if b == "slow":
        time.sleep(1.0)
    row = base_row(params)
    row.update(status="done", outcome="landed", ok=True, landing=True,
               safe=params["seed"] % 2 == 0, wall_s=0.0, sim_s=1.0, app_errors=[], states=[],
               statustexts=[], notes=[], log_dir="")
    return row
