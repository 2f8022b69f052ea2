"""``forcedland check`` and ``forcedland state`` (the flight link, for integrators).

``forcedland check --connect URL [--fly-test [--force]] [--json]``
    Link health, autopilot and vehicle type, firmware version, stream rates, mode, arming
    checks (``not_ready``: the readiness checks failing, :mod:`flight.readiness`).
    ``--fly-test`` (SITL only unless ``--force``): wait until the vehicle is ready to arm like a
    ground station (EKF, GPS, home, pre-arm; at most ``--ready-timeout-s``, a progress line on
    stderr naming what it still waits for; ARM retried while the firmware says not ready, never
    forced), take off to 20 m, reposition 30 m north, land there; prints each command's ACK and
    the landing error. ``--json``: one object with ``autopilot``, ``vehicle_type``,
    ``firmware``, ``streams_hz``, ``link``, ``mode``, ``armed``, ``prearm_ok``, ``not_ready``,
    ``not_ready_at_start``, ``ready_after_s``, ``arm_attempts``, ``acks``, ``landing_error_m``.
``forcedland state (--connect URL | --tlog FILE) [--jsonl] [--duration S]``
    The decoded VehicleState timeline: one line (``--jsonl``: one JSON object) per change of
    mode, arming, landed state, battery, GPS fix, EKF health, ~1 m of position or a STATUSTEXT,
    with ``t_s`` (s from the start), ``mode``, ``armed``, ``lat_deg``, ``lon_deg``,
    ``alt_rel_m``, ``battery_remaining_pct``, ``battery_charge_state``, ``gps_fix``, ``ekf_ok``
    and ``statustext`` when one arrives.
"""

# Lazy imports by design: a handler imports inside itself whatever loads numpy, pymavlink,
# cv2, scipy, the app or the simulator, so `forcedland --help` (which imports every cli module)
# starts fast; tests/test_walls.py checks that companion.cli loads none of them and that only
# such imports are deferred.

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from collections.abc import Callable
from typing import Any

from flight.errors import FlightError, NotReady
from flight.tlog import iter_tlog

_SITL_HOMES = ((-35.363261, 149.165230), (47.397743, 8.545594))  # ArduPilot CMAC, PX4 Zurich
READY_TIMEOUT_S = 120.0  # a cold real ArduCopter is armable ~44 s after launch at 1x


def _positive_s(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"want seconds, got {text!r}") from None
    if not (math.isfinite(v) and 0 < v <= 3600):
        raise argparse.ArgumentTypeError(f"want seconds in (0, 3600], got {text!r}")
    return v


def _print_progress(unmet: Any, waited_s: float, timeout_s: float) -> None:
    """The progress line while --fly-test waits for readiness (stderr)."""
    from flight.readiness import summary

    print(f"check: waiting for the vehicle to be ready ({waited_s:.0f} s of {timeout_s:g} s): "
          f"{summary(unmet)}", file=sys.stderr, flush=True)


def register(sub: Any) -> None:
    """Add ``check`` and ``state`` to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser("check", help="check the MAVLink link and autopilot (optionally fly a test)")
    p.add_argument("--connect", required=True, metavar="URL",
                   help="udpin://0.0.0.0:14540, tcpout://127.0.0.1:5760, serial:///dev/ttyAMA0:921600")
    p.add_argument("--fly-test", action="store_true",
                   help="SITL only: takeoff 20 m, reposition 30 m N, land there")
    p.add_argument("--force", action="store_true", help="allow --fly-test outside SITL")
    p.add_argument("--ready-timeout-s", type=_positive_s, default=READY_TIMEOUT_S, metavar="S",
                   help="--fly-test: how long to wait for the vehicle to be ready to arm "
                        f"(default {READY_TIMEOUT_S:g}; a cold real ArduCopter needs ~44 s)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    _common(p)
    p.set_defaults(func=cmd_check)

    s = sub.add_parser("state", help="print the decoded VehicleState timeline")
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("--connect", metavar="URL")
    src.add_argument("--tlog", metavar="FILE")
    s.add_argument("--jsonl", action="store_true", help="one JSON object per change")
    s.add_argument("--duration", type=float, default=None, help="live: stop after S seconds")
    _common(s)
    s.set_defaults(func=cmd_state)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--autopilot", choices=("auto", "ardupilot", "px4"), default="auto")
    p.add_argument("--sysid", type=int, default=245, help="our MAVLink system id (default 245)")
    p.add_argument("--signing-key", metavar="HEX", default=None, help="32-byte key as 64 hex chars")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for a heartbeat")


def _link_config(args: argparse.Namespace) -> Any:
    from flight.link import LinkConfig

    key = bytes.fromhex(args.signing_key) if args.signing_key else None
    return LinkConfig(sysid=args.sysid, signing_key=key)


# ---------------------------------------------------------------------------- state


def _row(st: Any, t0: float, text: Any = None) -> dict[str, Any]:
    pos = st.position
    bat = st.battery
    row: dict[str, Any] = {
        "t_s": round(st.t_s - t0, 3),
        "mode": st.mode.value,
        "mode_name": st.mode_name,
        "armed": st.armed,
        "landed_state": st.landed_state.name,
        "lat_deg": None if pos is None else round(pos.lat_deg, 7),
        "lon_deg": None if pos is None else round(pos.lon_deg, 7),
        "alt_rel_m": None if pos is None else round(pos.alt_rel_m, 2),
        "battery_voltage_v": None if bat is None or math.isnan(bat.voltage_v) else round(bat.voltage_v, 2),
        "battery_remaining_pct": None if bat is None else bat.remaining_pct,
        "battery_charge_state": None if bat is None else bat.charge_state.name,
        "gps_fix": st.gps_fix,
        "ekf_ok": st.ekf_ok,
        "system_status": st.system_status,
    }
    if text is not None:
        row["statustext"] = text.text
        row["statustext_severity"] = text.severity
    return row


def _change_key(st: Any) -> tuple[Any, ...]:
    pos = st.position
    bat = st.battery
    return (
        st.mode_raw, st.armed, st.landed_state, st.system_status, st.gps_fix, st.ekf_ok,
        None if bat is None else (bat.charge_state, bat.remaining_pct),
        None if pos is None else (round(pos.lat_deg, 5), round(pos.lon_deg, 5), round(pos.alt_rel_m)),
    )


def _print_row(row: dict[str, Any], jsonl: bool) -> None:
    if jsonl:
        print(json.dumps(row), flush=True)
        return
    pos = "" if row["lat_deg"] is None else (
        f" {row['lat_deg']:.7f},{row['lon_deg']:.7f} rel {row['alt_rel_m']:.1f} m")
    bat = "" if row["battery_charge_state"] is None else (
        f" batt {row['battery_remaining_pct']}% {row['battery_charge_state']}")
    line = (f"{row['t_s']:9.2f}  {row['mode_name'] or row['mode']:<13} "
            f"{'ARMED' if row['armed'] else 'disarmed':<8} {row['landed_state']:<10}"
            f"{pos}{bat} gps {row['gps_fix']} ekf {row['ekf_ok']}")
    if "statustext" in row:
        line += f'  TEXT sev={row["statustext_severity"]}: "{row["statustext"]}"'
    print(line, flush=True)


class _Timeline:
    def __init__(self, jsonl: bool) -> None:
        self.jsonl = jsonl
        self.t0: float | None = None
        self.key: tuple[Any, ...] | None = None
        self.n_texts = 0
        self.rows = 0

    def feed(self, tracker: Any, t_s: float) -> None:
        if self.t0 is None:
            self.t0 = t_s
        st = tracker.state
        texts = tracker.statustexts
        new_texts = texts[self.n_texts:] if len(texts) >= self.n_texts else texts[-1:]
        self.n_texts = len(texts)
        key = _change_key(st)
        if key != self.key:
            self.key = key
            _print_row(_row(st, self.t0), self.jsonl)
            self.rows += 1
        for tx in new_texts:
            _print_row(_row(st, self.t0, tx), self.jsonl)
            self.rows += 1


def cmd_state(args: argparse.Namespace) -> int:
    try:
        return _cmd_state(args)
    except BrokenPipeError:  # `forcedland state ... | head`
        return 0


def _cmd_state(args: argparse.Namespace) -> int:
    from flight.state import StateTracker, tlog_messages

    if args.tlog:
        tracker = StateTracker(statustext_max=100000)
        tl = _Timeline(args.jsonl)
        first = next(iter(iter_tlog(args.tlog)), None)
        if first is None:
            print(f"{args.tlog}: no records", file=sys.stderr)
            return 1
        tl.t0 = first.t_s
        for t_s, msg in tlog_messages(args.tlog):
            if tracker.update(msg, t_s):
                tl.feed(tracker, t_s)
        return 0

    return asyncio.run(_state_live(args))


async def _state_live(args: argparse.Namespace) -> int:
    from flight.link import MavLink
    from flight.state import StateTracker

    link = MavLink(args.connect, _link_config(args))
    try:
        await link.start()
    except FlightError as exc:
        print(f"cannot open {args.connect}: {exc}", file=sys.stderr)
        return 1
    try:
        await link.wait_target(args.timeout)
        if (args.autopilot == "ardupilot") or (
                args.autopilot == "auto" and link.target and link.target.autopilot.value == "ardupilot"):
            link.request_data_stream_all(4)
        tracker = StateTracker(statustext_max=10000).attach(link)
        tl = _Timeline(args.jsonl)
        sub = tracker.subscribe(maxsize=1)
        loop = asyncio.get_running_loop()
        end = None if args.duration is None else loop.time() + args.duration
        while end is None or loop.time() < end:
            try:
                st = await sub.get(timeout_s=1.0 if end is None else max(0.01, end - loop.time()))
            except FlightError:
                continue
            tl.feed(tracker, st.t_s)
        return 0
    except FlightError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        await link.close()


# ---------------------------------------------------------------------------- check


def cmd_check(args: argparse.Namespace) -> int:
    return asyncio.run(_check(args))


def _is_sitl(adapter: Any, saw_simstate: bool) -> bool:
    from flight.adapters import distance_m

    if saw_simstate:
        return True
    st = adapter.state
    ref = st.home or st.position
    if ref is None:
        return False
    return any(distance_m(ref.lat_deg, ref.lon_deg, la, lo) < 2000 for la, lo in _SITL_HOMES)


def _unhealthy(st: Any) -> list[str]:
    """Names of SYS_STATUS sensors present and enabled but not healthy."""
    from flight.link import mavlink

    bad = st.sensors_present & st.sensors_enabled & ~st.sensors_health
    names = mavlink.enums["MAV_SYS_STATUS_SENSOR"]
    return [names[b].name.replace("MAV_SYS_STATUS_", "") for b in sorted(names)
            if b and bad & b and b in names]


def _prearm_ok(st: Any) -> bool | None:
    """SYS_STATUS pre-arm bit: True when healthy; False when present but unhealthy; None when
    unknown (PX4 sets it in ``health`` without ``present``)."""
    from flight.link import mavlink

    bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    if st.sensors_health & bit:
        return True
    return False if st.sensors_present & bit else None


def _readiness_fields(st: Any) -> dict[str, Any]:
    return {"prearm_ok": _prearm_ok(st), "ekf_ok": st.ekf_ok,
            "gps_fix": st.gps_fix, "unhealthy_sensors": _unhealthy(st),
            "home": None if st.home is None else [st.home.lat_deg, st.home.lon_deg,
                                                  st.home.alt_amsl_m]}


async def check_link(link: Any, autopilot: str = "auto", fly_test: bool = False,
                     force: bool = False, timeout_s: float = 10.0, sample_s: float = 3.0,
                     ready_timeout_s: float = READY_TIMEOUT_S,
                     progress: Callable[[Any, float], None] | None = None) -> dict[str, Any]:
    """The ``check`` report as a dict (also used by tests against the simulator).
    ``progress(unmet_checks, waited_s)`` is called while ``--fly-test`` waits for readiness."""
    from flight.adapters import distance_m, make_adapter
    from flight.link import mavlink

    report: dict[str, Any] = {"ok": False, "acks": [], "landing_error_m": None}
    simstate = link.subscribe("SIMSTATE", "SIM_STATE", maxsize=1)
    adapter = await make_adapter(link, None if autopilot == "auto" else autopilot,
                                 timeout_s=timeout_s)
    await link.clock.sleep(sample_s)
    st = adapter.state
    h = link.health()
    report.update({
        "autopilot": st.autopilot.value,
        "adapter": type(adapter).__name__,
        "vehicle_type": mavlink.enums["MAV_TYPE"][st.vehicle_type].name
        if st.vehicle_type in mavlink.enums["MAV_TYPE"] else st.vehicle_type,
        "sysid": st.sysid, "compid": st.compid,
        "firmware": st.firmware_version, "firmware_custom": st.firmware_custom,
        "mode": st.mode.value, "mode_name": st.mode_name, "armed": st.armed,
        "prearm_ok": _prearm_ok(st),
        "unhealthy_sensors": _unhealthy(st),
        "gps_fix": st.gps_fix, "ekf_ok": st.ekf_ok,
        "battery_v": None if st.battery is None else st.battery.voltage_v,
        "battery_pct": None if st.battery is None else st.battery.remaining_pct,
        "home": None if st.home is None else [st.home.lat_deg, st.home.lon_deg, st.home.alt_amsl_m],
        "streams_hz": link.stream_rates_hz(),
        "stream_requests": adapter.stream_acks,
        "link": {"heartbeat_age_s": h.heartbeat_age_s, "loss_pct": round(h.loss_pct, 2),
                 "crc_errors": h.crc_errors, "bad_signatures": h.bad_signatures,
                 "bytes_rx_per_s": round(h.bytes_rx_per_s), "bytes_tx_per_s": round(h.bytes_tx_per_s),
                 "link_lost": h.link_lost},
        "time_sync": st.time_sync_source,
        "not_ready": [str(u) for u in adapter.unmet_checks()],
    })
    report["not_ready_at_start"] = report["not_ready"]
    report["ok"] = not h.link_lost and st.heartbeat_t_s is not None
    if not fly_test:
        return report
    sitl = _is_sitl(adapter, len(simstate) > 0)
    report["sitl"] = sitl
    if not sitl and not force:
        report["ok"] = False
        report["error"] = "--fly-test refused: this does not look like a SITL (use --force)"
        return report
    t_wait = link.now_s()
    try:
        await adapter.wait_ready(ready_timeout_s, progress)
        report["ready_after_s"] = round(link.now_s() - t_wait, 1)
        # the ARM retries inside takeoff get what is left of the same bound (and its clock)
        waited = link.now_s() - t_wait
        adapter.ready_timeout_s = max(1.0, ready_timeout_s - waited)
        if progress is not None:
            adapter.ready_progress = lambda unmet, w: progress(unmet, w + waited)
        report["not_ready"] = []
        await adapter.takeoff(20.0)
        report.update(_readiness_fields(adapter.state))  # as it was when it armed
        pos = adapter.state.position
        assert pos is not None
        lat = pos.lat_deg + 30.0 / 111_320.0
        lon = pos.lon_deg
        await adapter.reposition(lat, lon, pos.alt_amsl_m)
        await adapter.wait_arrival(lat, lon, 1.0)
        await adapter.land_at(lat, lon)
        final = await adapter.wait_disarmed(180.0)
        assert final.position is not None
        report["landing_error_m"] = round(
            distance_m(final.position.lat_deg, final.position.lon_deg, lat, lon), 3)
    except NotReady as exc:
        report["ok"] = False
        report["error"] = str(exc)
        report.update(_readiness_fields(adapter.state))  # as it was when we gave up
        report["not_ready"] = [str(u) for u in exc.unmet]
        if exc.last_rejection:
            report["last_arm_rejection"] = exc.last_rejection
    except (FlightError, AssertionError) as exc:
        report["ok"] = False
        report["error"] = str(exc)
    report["acks"] = [{"command": a.command_name, "result": a.result_name, "acks": list(a.acks),
                       "attempts": a.attempts, "latency_s": round(a.latency_s, 3)}
                      for a in adapter.acks]
    report["arm_attempts"] = adapter.arm_attempts
    return report


async def _check(args: argparse.Namespace) -> int:
    from flight.link import MavLink

    link = MavLink(args.connect, _link_config(args))
    try:
        await link.start()
        report = await check_link(
            link, args.autopilot, args.fly_test, args.force, args.timeout,
            ready_timeout_s=args.ready_timeout_s,
            progress=lambda unmet, waited: _print_progress(unmet, waited, args.ready_timeout_s))
    except FlightError as exc:
        report = {"ok": False, "error": str(exc)}
    finally:
        await link.close()
    if args.fly_test and not report.get("ok") and report.get("not_ready"):
        print(f"check: gave up: not ready to arm after {args.ready_timeout_s:g} s; failing: "
              + "; ".join(report["not_ready"]), file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(report, default=str))
    else:
        for k, v in report.items():
            if k == "acks":
                for a in v:
                    print(f"  ack  {a['command']:<32} {a['result']:<28} {a['latency_s']:.3f} s")
            elif k == "streams_hz":
                print("streams (Hz):")
                for name, hz in v.items():
                    print(f"  {name:<28} {hz:6.2f}")
            else:
                print(f"{k:<16} {v}")
    return 0 if report.get("ok") else 1
