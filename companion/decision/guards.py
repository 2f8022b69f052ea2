"""The guards of the transition table: pure predicates ``g_x(machine, ctx, event) -> bool``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.decision.model import (
    Awaiting,
    CommandDone,
    Context,
    Controllability,
    Machine,
    ModeChange,
    Sites,
    Tick,
    Trigger,
    Verify,
    _avoid,
    _dist_to_target,
    _last_resort_ok,
    _reachable,
)
from companion.triggers import Cause, Severity
from flight.modes import CommandKind, ModeCause
from flight.telemetry import FlightMode

# --------------------------------------------------------------------------------- guards
Guard = Callable[[Machine, Context, Any], bool]


def g_forced_landing(m: Machine, ctx: Context, ev: Trigger) -> bool:
    return ev.event.severity >= Severity.CRITICAL and ev.event.cause != Cause.AUTOPILOT_FAILSAFE


def g_failsafe_takeover(m: Machine, ctx: Context, ev: Trigger) -> bool:
    return (ev.event.cause == Cause.AUTOPILOT_FAILSAFE and ev.event.severity >= Severity.CRITICAL
            and ctx.params.take_over_failsafe)


def g_failsafe_observe(m: Machine, ctx: Context, ev: Trigger) -> bool:
    return ev.event.cause == Cause.AUTOPILOT_FAILSAFE and ev.event.severity >= Severity.CRITICAL


def g_not_controllable(m: Machine, ctx: Context, ev: Controllability) -> bool:
    return not ev.ok


def g_no_position(m: Machine, ctx: Context, ev: Any) -> bool:
    return ctx.vehicle is None or not ctx.vehicle.position_ok


def g_no_position_autopilot_lands(m: Machine, ctx: Context, ev: Any) -> bool:
    return g_no_position(m, ctx, ev) and ctx.vehicle is not None and ctx.vehicle.mode in (
        FlightMode.LAND, FlightMode.RTL)


def g_has_reachable(m: Machine, ctx: Context, ev: Sites) -> bool:
    ok_last = _last_resort_ok(m, ctx)
    return any(s.reachable and (ok_last or not s.last_resort) for s in ev.sites) and \
        not g_no_position(m, ctx, ev)


def g_failsafe_no_site(m: Machine, ctx: Context, ev: Sites) -> bool:
    return m.failsafe_takeover


def g_no_time_to_search(m: Machine, ctx: Context, ev: Sites) -> bool:
    """After a thrust loss the vehicle is on the ground in seconds: no search."""
    return m.trigger is not None and m.trigger.cause == Cause.THRUST_LOSS


def g_camera_dead(m: Machine, ctx: Context, ev: Tick) -> bool:
    return not ctx.camera_ok


def g_select_timeout(m: Machine, ctx: Context, ev: Tick) -> bool:
    return m.awaiting is Awaiting.SELECT and ctx.t_s - m.await_t_s > ctx.params.select_timeout_s


def g_landed(m: Machine, ctx: Context, ev: Tick) -> bool:
    v = ctx.vehicle
    return v is not None and (v.landed or not v.armed)


def g_out_of_time(m: Machine, ctx: Context, ev: Tick) -> bool:
    return ctx.time_left_s <= 0.0


def g_arrived(m: Machine, ctx: Context, ev: Tick) -> bool:
    v, tg, p = ctx.vehicle, m.target, ctx.params
    if v is None or tg is None or not ctx.link_ok:
        return False
    return (_dist_to_target(m, ctx) <= p.arrival_radius_m
            and v.groundspeed_mps <= p.arrival_speed_mps
            and abs(v.alt_amsl_m - tg.alt_amsl_m) <= p.arrival_alt_tol_m)


def g_stalled(m: Machine, ctx: Context, ev: Tick) -> bool:
    return (m.target is not None and ctx.link_ok
            and ctx.t_s - m.best_dist_t_s > ctx.params.progress_timeout_s)


def g_stalled_give_up(m: Machine, ctx: Context, ev: Tick) -> bool:
    return g_stalled(m, ctx, ev) and m.retries >= ctx.params.command_retries


def g_unsafe_next(m: Machine, ctx: Context, ev: Verify) -> bool:
    return not ev.ok and _reachable(m, m.site_index + 1, _avoid(m), ctx.params.reject_radius_m,
                                    _last_resort_ok(m, ctx)) >= 0


def g_unsafe(m: Machine, ctx: Context, ev: Verify) -> bool:
    return not ev.ok


def g_verify_ok(m: Machine, ctx: Context, ev: Verify) -> bool:
    return ev.ok


def g_pilot(m: Machine, ctx: Context, ev: ModeChange) -> bool:
    return ev.cause is ModeCause.PILOT


def g_operator(m: Machine, ctx: Context, ev: Trigger) -> bool:
    """An operator asks for a forced landing (MAV_CMD_USER_1, ``forcedland trigger``)."""
    return ev.event.cause == Cause.OPERATOR and ev.event.severity >= Severity.CRITICAL


def g_failsafe_resume(m: Machine, ctx: Context, ev: ModeChange) -> bool:
    return (ev.cause is ModeCause.FAILSAFE and ctx.params.take_over_failsafe and m.target is not None
            and not g_no_position(m, ctx, ev))


def g_failsafe_mode(m: Machine, ctx: Context, ev: ModeChange) -> bool:
    return ev.cause is ModeCause.FAILSAFE


def g_needs_position(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    """The autopilot refused because it has no position (ArduPilot: "Mode change to GUIDED
    failed: requires position"), or we know we have none."""
    refused = ev.result not in ("ACCEPTED", "TIMEOUT", "CANCELLED")
    return not ev.ok and refused and ("requires position" in ev.detail.lower()
                                      or g_no_position(m, ctx, ev))


def g_land_got_through(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    """No ACK for the land command, yet the autopilot is in LAND: it got through."""
    return (not ev.ok and ev.kind == CommandKind.LAND and ctx.vehicle is not None
            and ctx.vehicle.mode == FlightMode.LAND)


def g_land_failed(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    """The land command got no ACK or was refused (and the autopilot is not in LAND)."""
    return not ev.ok and ev.kind == CommandKind.LAND


def g_cmd_retry(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    return not ev.ok and m.retries < ctx.params.command_retries and m.target is not None


def g_cmd_failed_but_moving(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    """No ACK (lost), yet the vehicle is closing on the target: the command got through."""
    return (not ev.ok and ev.result == "TIMEOUT"
            and _dist_to_target(m, ctx) < m.best_dist_m - 1.0)


def g_cmd_failed(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    return not ev.ok


def g_land_retry_due(m: Machine, ctx: Context, ev: Tick) -> bool:
    """A refused land waits to be sent again (:func:`h_cmd_failed`)."""
    return m.awaiting is Awaiting.RETRY


def g_cmd_ok(m: Machine, ctx: Context, ev: CommandDone) -> bool:
    return ev.ok


def g_search_arrived(m: Machine, ctx: Context, ev: Tick) -> bool:
    return m.awaiting is not Awaiting.SELECT and g_arrived(m, ctx, ev)


def g_verify_due(m: Machine, ctx: Context, ev: Tick) -> bool:
    return m.awaiting is not Awaiting.VERIFY and g_arrived(m, ctx, ev)


def g_reselect_due(m: Machine, ctx: Context, ev: Tick) -> bool:
    return (ctx.params.take_over_failsafe and not g_no_position(m, ctx, ev) and ctx.camera_ok
            and m.awaiting is not Awaiting.SELECT and ctx.vehicle is not None
            and ctx.vehicle.agl_m > ctx.params.min_agl_m + 2.0
            and ctx.t_s - m.await_t_s > ctx.params.reselect_period_s)


def g_airborne_again(m: Machine, ctx: Context, ev: Tick) -> bool:
    v = ctx.vehicle
    return v is not None and v.armed and not v.landed and v.agl_m > 2.0


def g_disarmed(m: Machine, ctx: Context, ev: Tick) -> bool:
    v = ctx.vehicle
    return v is not None and not v.armed


def g_always(m: Machine, ctx: Context, ev: Any) -> bool:
    return True
