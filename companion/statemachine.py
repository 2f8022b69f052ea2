"""The forced-landing state machine: a transition TABLE (data) and a pure ``step()``.

``step(machine, ctx, event) -> (machine', actions)``: ``machine`` is the immutable memory
(:class:`Machine`: the :class:`State` plus the mission — trigger, sites, target, retries),
``ctx`` what is observed now (:class:`Context`: time, vehicle, link/camera health, time budget,
parameters), ``event`` what happened. Actions are data (:class:`Reposition`, :class:`LandHere`,
:class:`SendStatus`, ...) that the orchestrator (:mod:`companion.app`) executes; nothing here
does I/O or reads a clock.

``TABLE`` lists ``(state, event type, guard, next state, handler)`` rows; the first row whose
state and event type match and whose guard holds is taken (``ACTIVE`` matches every airborne
phase in which we command). Guards and handlers are pure functions — the rows hold them
themselves (:mod:`companion.decision.guards`, :mod:`companion.decision.handlers`); the data
they work on is :mod:`companion.decision.model` (the states and events the table names are
re-exported here; the actions and the rest are imported from the model).

Flow: MONITORING → TRIGGERED (controllability) → SELECTING → REPOSITIONING → DESCENDING
(re-verify at ``reverify_agl_m``) → LANDED; YIELDED on a pilot mode change; FALLBACK
(climb-and-move search) when no site; LANDING_IN_PLACE when out of options; SECONDARY
(parachute) when not controllable; AUTOPILOT_LANDING when the autopilot's own LAND flies and
we may not or cannot take over (e.g. GPS lost: "requires position").
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field, replace
from typing import Any

from companion.decision.glide import (
    g_engine_out,
    g_exit_due,
    g_glide_failsafe,
    g_glide_failsafe_observe,
    g_glide_select_timeout,
    g_glide_sites_empty_retry,
    g_glide_touchdown,
    g_keep,
    g_on_final,
    g_plan_found,
    g_press_on,
    g_replan_due,
    g_upload_retry,
    g_uploaded,
    g_uploaded_loiter,
    h_drop_site,
    h_drop_straight,
    h_glide_fly,
    h_glide_flying,
    h_glide_no_sites,
    h_glide_observe_failsafe,
    h_glide_reselect,
    h_glide_resume,
    h_glide_retry,
    h_glide_sites,
    h_glide_start,
    h_glide_straight,
    h_glide_touchdown,
    h_glide_upload_failed,
    h_keep,
    h_leave_loiter,
    h_on_final,
    h_press_on,
    h_replan,
)
from companion.decision.guards import (
    Guard,
    g_airborne_again,
    g_always,
    g_arrived,
    g_camera_dead,
    g_cmd_failed,
    g_cmd_failed_but_moving,
    g_cmd_ok,
    g_cmd_retry,
    g_disarmed,
    g_failsafe_mode,
    g_failsafe_no_site,
    g_failsafe_observe,
    g_failsafe_resume,
    g_failsafe_takeover,
    g_forced_landing,
    g_has_reachable,
    g_land_failed,
    g_land_got_through,
    g_land_retry_due,
    g_landed,
    g_needs_position,
    g_no_position,
    g_no_position_autopilot_lands,
    g_no_time_to_search,
    g_not_controllable,
    g_operator,
    g_out_of_time,
    g_pilot,
    g_reselect_due,
    g_search_arrived,
    g_select_timeout,
    g_stalled,
    g_stalled_give_up,
    g_unsafe,
    g_unsafe_next,
    g_verify_due,
    g_verify_ok,
)
from companion.decision.handlers import (
    Handler,
    h_camera_dead,
    h_cmd_failed,
    h_cmd_failed_but_moving,
    h_cmd_ok,
    h_cmd_retry,
    h_descend,
    h_failsafe_no_site,
    h_failsafe_resume,
    h_failsafe_sites,
    h_failsafe_yield,
    h_go_site,
    h_land_got_through,
    h_land_in_place,
    h_land_retry,
    h_landed,
    h_needs_position,
    h_next_site,
    h_no_position,
    h_no_position_land,
    h_observe_failsafe,
    h_operator_again,
    h_out_of_time,
    h_pilot_has_control,
    h_progress,
    h_refine,
    h_request_verify,
    h_reselect,
    h_reselect_periodic,
    h_reset,
    h_search,
    h_secondary,
    h_select,
    h_select_timeout,
    h_stalled,
    h_stalled_give_up,
    h_status_only,
    h_trigger,
    h_verify_ok,
    h_warning,
    h_yield,
)
from companion.decision.model import (
    ACTIVE,
    COMMANDING,
    GLIDING,
    Action,
    CommandDone,
    Context,
    Controllability,
    Event,
    GlidePlanned,
    GlideProgress,
    GlideUploaded,
    Machine,
    ModeChange,
    Sites,
    State,
    Tick,
    Trigger,
    Verify,
)
from flight.geodesy import horizontal_m, offset_latlon

log = logging.getLogger(__name__)

# (handler, from, to) of every transition a handler chose that its row did not declare
UNDECLARED: list[tuple[str, State, State]] = []

__all__ = [
    "ACTIVE",
    "Action",
    "COMMANDING",
    "CommandDone",
    "Context",
    "Controllability",
    "Event",
    "GLIDING",
    "GlidePlanned",
    "GlideProgress",
    "GlideUploaded",
    "Guard",
    "Handler",
    "IGNORED",
    "Machine",
    "ModeChange",
    "Row",
    "Sites",
    "State",
    "TABLE",
    "Tick",
    "Trigger",
    "UNDECLARED",
    "Verify",
    "action_to_dict",
    "describe_table",
    "g_airborne_again",
    "g_always",
    "g_arrived",
    "g_camera_dead",
    "g_cmd_failed",
    "g_cmd_failed_but_moving",
    "g_cmd_ok",
    "g_land_retry_due",
    "g_cmd_retry",
    "g_disarmed",
    "g_failsafe_mode",
    "g_failsafe_no_site",
    "g_failsafe_observe",
    "g_failsafe_resume",
    "g_failsafe_takeover",
    "g_forced_landing",
    "g_has_reachable",
    "g_land_got_through",
    "g_landed",
    "g_needs_position",
    "g_no_position",
    "g_no_position_autopilot_lands",
    "g_no_time_to_search",
    "g_not_controllable",
    "g_operator",
    "g_out_of_time",
    "g_pilot",
    "g_reselect_due",
    "g_search_arrived",
    "g_select_timeout",
    "g_stalled",
    "g_stalled_give_up",
    "g_unsafe",
    "g_unsafe_next",
    "g_verify_due",
    "g_verify_ok",
    "h_camera_dead",
    "h_cmd_failed",
    "h_cmd_failed_but_moving",
    "h_cmd_ok",
    "h_land_retry",
    "h_cmd_retry",
    "h_descend",
    "h_failsafe_no_site",
    "h_failsafe_resume",
    "h_failsafe_sites",
    "h_failsafe_yield",
    "h_go_site",
    "h_land_got_through",
    "h_land_in_place",
    "h_landed",
    "h_needs_position",
    "h_next_site",
    "h_no_position",
    "h_no_position_land",
    "h_observe_failsafe",
    "h_operator_again",
    "h_out_of_time",
    "h_pilot_has_control",
    "h_progress",
    "h_refine",
    "h_request_verify",
    "h_reselect",
    "h_reselect_periodic",
    "h_reset",
    "h_search",
    "h_secondary",
    "h_select",
    "h_select_timeout",
    "h_stalled",
    "h_stalled_give_up",
    "h_status_only",
    "h_trigger",
    "h_verify_ok",
    "h_warning",
    "h_yield",
    "horizontal_m",
    "offset_latlon",
    "step",
]

# --------------------------------------------------------------------------------- the table
@dataclass(frozen=True, slots=True)
class Row:
    """``state`` (or any of a set) × ``event`` type: when ``guard`` holds, ``handler`` runs and
    the machine goes to ``next`` (None: stays) — or to one of ``may_become``, the states the
    handler itself may choose (declared here, so the printed table is what runs)."""

    state: State | frozenset[State]
    event: type
    guard: Guard
    next: State | None
    handler: Handler
    may_become: frozenset[State] = frozenset()


S = State
_FLYING = frozenset({State.LOITERING, State.APPROACH})
_LANDINGS = frozenset({S.LANDING_IN_PLACE, S.SECONDARY, S.AUTOPILOT_LANDING})

TABLE: tuple[Row, ...] = (
    # pilot first: in every active phase a pilot mode change means stand down, at once
    Row(ACTIVE, ModeChange, g_pilot, S.YIELDED, h_yield),
    # touchdown
    Row(ACTIVE, Tick, g_landed, S.LANDED, h_landed),
    # --- fixed-wing engine out: the glide (companion.decision.glide)
    Row(S.MONITORING, Trigger, g_engine_out, S.GLIDE_SETUP, h_glide_start),
    Row(GLIDING, Tick, g_glide_touchdown, S.LANDED, h_glide_touchdown),
    Row(S.GLIDE_SETUP, Sites, g_glide_sites_empty_retry, None, h_glide_reselect),
    Row(S.GLIDE_SETUP, Sites, g_always, S.PLANNING, h_glide_sites),
    Row(S.GLIDE_SETUP, Tick, g_glide_select_timeout, S.PLANNING, h_glide_no_sites),
    Row(S.PLANNING, GlidePlanned, g_plan_found, S.UPLOADING, h_glide_fly),
    Row(S.PLANNING, GlidePlanned, g_always, S.UPLOADING, h_glide_straight),
    Row(S.UPLOADING, GlideUploaded, g_uploaded_loiter, S.LOITERING, h_glide_flying),
    Row(S.UPLOADING, GlideUploaded, g_uploaded, S.APPROACH, h_glide_flying),
    Row(S.UPLOADING, GlideUploaded, g_upload_retry, None, h_glide_retry),
    Row(S.UPLOADING, GlideUploaded, g_always, S.APPROACH, h_glide_upload_failed),
    Row(S.LOITERING, GlideProgress, g_exit_due, S.APPROACH, h_leave_loiter),
    Row(_FLYING, GlideProgress, g_on_final, S.FINAL, h_on_final),
    Row(_FLYING, Tick, g_replan_due, None, h_replan),
    Row(_FLYING, GlidePlanned, g_keep, None, h_keep),
    Row(_FLYING, GlidePlanned, g_plan_found, S.UPLOADING, h_drop_site),
    Row(S.APPROACH, GlidePlanned, g_press_on, None, h_press_on),
    Row(_FLYING, GlidePlanned, g_always, S.UPLOADING, h_drop_straight),
    Row(GLIDING, ModeChange, g_glide_failsafe, S.UPLOADING, h_glide_resume),
    Row(GLIDING, ModeChange, g_glide_failsafe_observe, S.AUTOPILOT_LANDING,
        h_glide_observe_failsafe),
    # --- monitoring
    Row(S.MONITORING, Trigger, g_forced_landing, S.TRIGGERED, h_trigger),
    Row(S.MONITORING, Trigger, g_failsafe_takeover, S.TRIGGERED, h_trigger),
    Row(S.MONITORING, Trigger, g_failsafe_observe, S.AUTOPILOT_LANDING, h_observe_failsafe),
    Row(S.MONITORING, Trigger, g_always, None, h_warning),
    # --- triggered: controllability decides
    Row(S.TRIGGERED, Controllability, g_not_controllable, S.SECONDARY, h_secondary),
    Row(S.TRIGGERED, Controllability, g_no_position_autopilot_lands, S.AUTOPILOT_LANDING,
        h_no_position),
    Row(S.TRIGGERED, Controllability, g_no_position, S.LANDING_IN_PLACE, h_no_position_land),
    Row(S.TRIGGERED, Controllability, g_always, S.SELECTING, h_select),
    # --- selecting
    Row(S.SELECTING, Sites, g_has_reachable, S.REPOSITIONING, h_go_site),
    Row(S.SELECTING, Sites, g_camera_dead, S.LANDING_IN_PLACE, h_camera_dead),
    Row(S.SELECTING, Sites, g_no_position_autopilot_lands, S.AUTOPILOT_LANDING, h_no_position),
    Row(S.SELECTING, Sites, g_failsafe_no_site, S.AUTOPILOT_LANDING, h_failsafe_no_site),
    Row(S.SELECTING, Sites, g_no_time_to_search, S.LANDING_IN_PLACE, h_land_in_place),
    Row(S.SELECTING, Sites, g_always, S.FALLBACK, h_search, frozenset({S.LANDING_IN_PLACE})),
    Row(S.SELECTING, Tick, g_camera_dead, S.LANDING_IN_PLACE, h_camera_dead),
    Row(S.SELECTING, Tick, g_select_timeout, S.FALLBACK, h_select_timeout,
        frozenset({S.LANDING_IN_PLACE})),
    # --- repositioning to a site
    Row(S.REPOSITIONING, Verify, g_unsafe_next, None, h_next_site),
    Row(S.REPOSITIONING, Verify, g_unsafe, S.SELECTING, h_reselect),
    Row(S.REPOSITIONING, Verify, g_verify_ok, None, h_refine),
    Row(S.REPOSITIONING, Tick, g_out_of_time, S.LANDING_IN_PLACE, h_out_of_time),
    Row(S.REPOSITIONING, Tick, g_arrived, S.DESCENDING, h_descend),
    Row(S.REPOSITIONING, Tick, g_stalled_give_up, S.LANDING_IN_PLACE, h_stalled_give_up),
    Row(S.REPOSITIONING, Tick, g_stalled, None, h_stalled),
    # --- descending with re-checks
    Row(S.DESCENDING, Verify, g_verify_ok, None, h_verify_ok),
    Row(S.DESCENDING, Verify, g_unsafe_next, S.REPOSITIONING, h_next_site),
    Row(S.DESCENDING, Verify, g_unsafe, S.SELECTING, h_reselect),
    # the site's land got no ACK / was refused: over the site already, send it again next tick
    Row(S.DESCENDING, Tick, g_land_retry_due, None, h_land_retry),
    Row(S.DESCENDING, Tick, g_verify_due, None, h_request_verify),
    Row(S.DESCENDING, Tick, g_stalled_give_up, S.LANDING_IN_PLACE, h_stalled_give_up),
    Row(S.DESCENDING, Tick, g_stalled, None, h_stalled),
    # --- fallback search
    Row(S.FALLBACK, Tick, g_out_of_time, S.LANDING_IN_PLACE, h_out_of_time),
    Row(S.FALLBACK, Tick, g_camera_dead, S.LANDING_IN_PLACE, h_camera_dead),
    Row(S.FALLBACK, Tick, g_search_arrived, S.SELECTING, h_select),
    Row(S.FALLBACK, Tick, g_stalled_give_up, S.LANDING_IN_PLACE, h_stalled_give_up),
    Row(S.FALLBACK, Tick, g_stalled, None, h_stalled),
    # --- the autopilot's own failsafe while we command: resume (take over) or stand aside
    Row(COMMANDING, ModeChange, g_failsafe_resume, None, h_failsafe_resume),
    Row(COMMANDING | {S.SELECTING}, ModeChange, g_failsafe_mode, S.AUTOPILOT_LANDING,
        h_failsafe_yield),
    # --- the first command got no response: not controllable after all
    Row(COMMANDING, Controllability, g_not_controllable, S.SECONDARY, h_secondary),
    # --- command outcomes
    Row(ACTIVE, CommandDone, g_cmd_ok, None, h_cmd_ok),
    Row(ACTIVE, CommandDone, g_needs_position, S.AUTOPILOT_LANDING, h_needs_position),
    Row(ACTIVE, CommandDone, g_land_got_through, None, h_land_got_through),
    Row(S.DESCENDING, CommandDone, g_land_failed, None, h_cmd_failed),
    Row(COMMANDING, CommandDone, g_cmd_failed_but_moving, None, h_cmd_failed_but_moving),
    Row(COMMANDING, CommandDone, g_cmd_retry, None, h_cmd_retry),
    Row(COMMANDING, CommandDone, g_cmd_failed, S.LANDING_IN_PLACE, h_cmd_failed),
    Row(_LANDINGS, CommandDone, g_cmd_failed, None, h_cmd_failed, frozenset({S.LANDING_IN_PLACE})),
    Row(_LANDINGS, Tick, g_land_retry_due, None, h_land_retry),
    # --- while the autopilot lands by itself: take over once a safe site is known
    Row(S.AUTOPILOT_LANDING, Sites, g_has_reachable, S.REPOSITIONING, h_go_site),
    Row(S.AUTOPILOT_LANDING, Sites, g_always, None, h_failsafe_sites),
    Row(S.AUTOPILOT_LANDING, Tick, g_reselect_due, None, h_reselect_periodic),
    # --- further triggers during a forced landing: tell, keep going
    Row(ACTIVE, Trigger, g_always, None, h_status_only),
    # --- back to monitoring for the next flight
    Row(S.LANDED, Tick, g_airborne_again, S.MONITORING, h_reset),
    Row(S.YIELDED, Tick, g_disarmed, S.MONITORING, h_reset),
    # --- after a pilot took over: only an operator hands control back
    Row(S.YIELDED, Trigger, g_operator, S.TRIGGERED, h_operator_again),
    Row(S.YIELDED, Trigger, g_always, None, h_pilot_has_control),
    Row(S.AUTOPILOT_LANDING, Tick, g_disarmed, S.LANDED, h_landed),
    # --- progress bookkeeping (no transition)
    Row(COMMANDING, Tick, g_always, None, h_progress),
)


def _ignore(states: State | frozenset[State], events: tuple[type, ...], why: str
            ) -> dict[tuple[State, type], str]:
    sts = states if isinstance(states, frozenset) else frozenset({states})
    return {(st, ev): why for st in sts for ev in events}


# (state, event type) pairs no row handles, on purpose, and why: with TABLE they cover every
# pair (tests/test_statemachine.py checks it)
IGNORED: dict[tuple[State, type], str] = {
    **_ignore(S.MONITORING, (Controllability, Sites, Verify, CommandDone),
              "nothing asked for: a late answer of the last forced landing"),
    **_ignore(S.MONITORING, (ModeChange,), "not ours to judge before a trigger"),
    **_ignore(S.MONITORING, (Tick,), "the trigger monitor runs on the tick, outside the table"),
    **_ignore(S.LANDED, (Trigger, Controllability, Sites, Verify, CommandDone, ModeChange),
              "on the ground: nothing to do until airborne again"),
    **_ignore(S.YIELDED, (Controllability, Sites, Verify, CommandDone, ModeChange),
              "the pilot flies: late answers and mode changes are not acted on"),
    **_ignore(S.TRIGGERED, (Sites, Verify), "no selection asked yet: a monitoring leftover"),
    **_ignore(frozenset({S.SELECTING, S.LANDING_IN_PLACE, S.SECONDARY, S.AUTOPILOT_LANDING}),
              (Controllability,), "controllability is decided once, at the trigger"),
    **_ignore(frozenset({S.SELECTING, S.FALLBACK, S.LANDING_IN_PLACE, S.SECONDARY,
                         S.AUTOPILOT_LANDING}), (Verify,),
              "no site under re-check: a late answer"),
    **_ignore(frozenset({S.REPOSITIONING, S.DESCENDING, S.FALLBACK, S.LANDING_IN_PLACE,
                         S.SECONDARY}), (Sites,),
              "a site is already chosen (or none is wanted): a late selection"),
    # --- the glide
    **_ignore(frozenset(State) - GLIDING, (GlidePlanned, GlideUploaded, GlideProgress),
              "no glide in progress: a late answer"),
    **_ignore(GLIDING, (Controllability, Verify), "a glide asks for neither"),
    **_ignore(GLIDING - {S.GLIDE_SETUP}, (Sites,), "the strips are chosen: a late selection"),
    **_ignore(frozenset({S.GLIDE_SETUP, S.UPLOADING, S.FINAL}), (GlidePlanned,),
              "no plan asked for (uploading, or committed to the final): a late plan"),
    **_ignore(GLIDING - {S.UPLOADING}, (GlideUploaded,), "no upload in flight: a late answer"),
    **_ignore(GLIDING - _FLYING, (GlideProgress,), "no mission flown yet / on final already"),
}


def _matches(row: Row, state: State, ev: object) -> bool:
    st = row.state
    ok = state in st if isinstance(st, frozenset) else state == st
    return ok and isinstance(ev, row.event)


def step(machine: Machine, ctx: Context, event: Event) -> tuple[Machine, list[Action]]:
    """One transition: the first matching TABLE row whose guard holds. Pure."""
    for row in TABLE:
        if not _matches(row, machine.state, event):
            continue
        if not row.guard(machine, ctx, event):
            continue
        m2, actions = row.handler(machine, ctx, event)
        if m2.state == machine.state:
            if row.next is not None:
                m2 = replace(m2, state=row.next)
        elif m2.state != row.next and m2.state not in row.may_become:
            # a handler chose a state its row does not declare: taken (never stall mid-flight),
            # but it is a defect of the table — logged, and the table tests fail on it
            UNDECLARED.append((row.handler.__name__, machine.state, m2.state))
            log.error("TABLE: %s went %s -> %s, not declared in its row",
                      row.handler.__name__, machine.state.value, m2.state.value)
        if m2.state != machine.state:
            m2 = replace(m2, since_t_s=ctx.t_s)
        return m2, list(actions)
    return machine, []


def describe_table() -> list[dict[str, str]]:
    """The table as plain rows (for the docs / the journal header)."""
    out = []
    for r in TABLE:
        st = (",".join(sorted(s.value for s in r.state)) if isinstance(r.state, frozenset)
              else r.state.value)
        nxt = r.next.value if r.next else "(stay)"
        if r.may_become:
            nxt += " or " + "/".join(sorted(x.value for x in r.may_become)) + " (handler)"
        out.append({"state": st, "event": r.event.__name__,
                    "guard": r.guard.__name__.removeprefix("g_"), "next": nxt,
                    "handler": r.handler.__name__.removeprefix("h_")})
    return out


def action_to_dict(a: object) -> dict[str, Any]:
    d: dict[str, Any] = {"action": type(a).__name__}
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        v = getattr(a, f.name)
        is_inst = dataclasses.is_dataclass(v) and not isinstance(v, type)
        d[f.name] = dataclasses.asdict(v) if is_inst else v  # type: ignore[arg-type]
    return d


_ = field  # re-exported for handlers that build dataclasses
