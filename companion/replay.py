"""``forcedland replay``: open loop over a recording through the real decoder, the one mode
attribution (:mod:`flight.modes`), the one vehicle view (:mod:`companion.observe`), the
trigger monitor and the state machine — what the live app would have decided."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from companion import statemachine as sm
from companion.app import MAV_TYPE_GCS
from companion.config import AppConfig
from companion.controllability import assess
from companion.executor import COMMAND_KINDS
from companion.observe import observe
from companion.triggers import TriggerInputs, TriggerMonitor
from flight.modes import ModeAttribution, ModeAttributor, ModeCause, command_modes
from flight.state import StateTracker, replay_tlog
from flight.tlog import iter_tlog


# ---------------------------------------------------------------------- forcedland replay
def replay_tlog_open_loop(path: str | Path, cfg: AppConfig) -> Iterator[dict[str, Any]]:
    """Open loop over a recording: the real decoder, trigger monitor and state machine. There
    is no camera: a selection is answered "no camera in replay", so what follows is the
    fallback the app would fly. Yields dicts (kind trigger / state / action / mode)."""
    t0 = next(iter(iter_tlog(path))).t_s
    mon = TriggerMonitor(cfg.triggers, cfg.vehicle.motor_count, cfg.vehicle.battery_cells)
    params = sm.MachineParams.from_config(cfg)
    m = sm.Machine()
    tracker = StateTracker()
    modes = ModeAttributor().attach(tracker)
    attributed: list[ModeAttribution] = []
    modes.add_listener(attributed.append)
    gcs_t: float | None = None
    last_tick = -math.inf
    period = 1.0 / cfg.autopilot.control_hz
    fs_pending: ModeAttribution | None = None

    for t, msg, st in replay_tlog(path, tracker):
        if msg.get_type() == "HEARTBEAT" and getattr(msg, "type", None) == MAV_TYPE_GCS:
            gcs_t = t
        mode_evs: list[Any] = []
        for att in attributed:  # at once, as the live app's ``modes`` task does
            if att.cause is ModeCause.FAILSAFE:
                fs_pending = att
            if att.cause is not ModeCause.OURS and m.state in sm.ACTIVE:
                mode_evs.append(sm.ModeChange(att.cause, att.change.new))
                yield {"t_s": t, "t_rel_s": round(t - t0, 2), "kind": "mode",
                       "who": att.cause.value, "mode": att.change.new.value, "why": att.why}
        attributed.clear()
        if t - last_tick < period and not mode_evs:
            continue
        ctx = sm.Context(t, params, observe(st, cfg))
        evs: list[Any] = list(mode_evs)
        if t - last_tick >= period:
            last_tick = t
            evs += [sm.Trigger(e) for e in mon.update(TriggerInputs(t, st, gcs_t, None,
                                                                    fs_pending))]
            fs_pending = None
            evs.append(sm.Tick())
        queue = deque(evs)
        while queue:
            ev = queue.popleft()
            if isinstance(ev, sm.Trigger):
                e = ev.event
                yield {"t_s": t, "t_rel_s": round(t - t0, 2), "kind": "trigger",
                       "cause": e.cause.value, "severity": e.severity.name, "detail": e.detail}
            old = m.state
            m, actions = sm.step(m, ctx, ev)
            if m.state != old:
                yield {"t_s": t, "t_rel_s": round(t - t0, 2), "kind": "state",
                       "from": old.value, "to": m.state.value}
            for a in actions:
                if isinstance(a, sm.CheckControllability):
                    v = assess(st, t)
                    queue.append(sm.Controllability(v.ok, v.detail))
                    continue
                if isinstance(a, sm.RequestSelection):
                    queue.append(sm.Sites((), "no camera in replay") if a.purpose is sm.Purpose.SELECT
                                 else sm.Verify(True, "no camera in replay"))
                kind = COMMAND_KINDS.get(type(a))
                if kind is not None:  # what the adapter would expect of this command
                    modes.expect(command_modes(st.autopilot, kind) | {st.mode})
                if isinstance(a, sm.ResumeCommanding):
                    modes.release(a.reason)
                d = sm.action_to_dict(a)
                yield {"t_s": t, "t_rel_s": round(t - t0, 2), "kind": "action", **d}
