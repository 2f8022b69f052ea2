"""Subcommands of `forcedland` for the companion app: run, demo, replay, report, config, trigger.

Heavy imports stay inside the handlers (the CLI must start fast and ``--help`` must work even
when an optional part is missing).
"""

# Lazy imports by design: a handler imports inside itself whatever loads numpy, pymavlink,
# cv2, scipy, the app or the simulator, so `forcedland --help` (which imports every cli module)
# starts fast; tests/test_walls.py checks that companion.cli loads none of them and that only
# such imports are deferred.

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import sys
from typing import Any

from companion.config import ConfigError, defaults_toml, load_config
from flight.errors import FlightError


def register(sub: Any) -> None:
    """Add this area's subcommands to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser("run", help="run the companion beside an autopilot")
    p.add_argument("--connect", required=False, help="connection URL (default: config)")
    p.add_argument("--camera", default=None,
                   help="V4L2 device (/dev/video0 or 0), GStreamer/RTSP/file URL, image folder "
                        "or world:PATH (synthetic camera at the live pose)")
    p.add_argument("--config", default=None, help="TOML file (see `config --print-defaults`)")
    p.add_argument("--log-dir", default=None, help="journal, overlays, link .tlog")
    p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default=None)
    p.add_argument("--duration-s", type=float, default=None, help="stop after this long")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("demo", help="simulator + app in one process: a full forced landing")
    p.add_argument("--json", action="store_true", help="print the outcome as one JSON object")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--scenario", default="battery_critical",
                   help="scenario name (see companion/scenarios.py), default battery_critical")
    p.add_argument("--log-dir", default=None, help="default: ./forcedland-demo")
    p.add_argument("--no-report", action="store_true", help="skip the HTML report")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("replay", help="the app on virtual time fed a .tlog: triggers and "
                       "decisions")
    p.add_argument("tlog")
    p.add_argument("--config", default=None)
    p.add_argument("--journal", default=None, help="write the app's journal to this folder")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("report", help="one self-contained HTML page of a run's log dir")
    p.add_argument("logdir")
    p.add_argument("--out", default=None, help="default: LOGDIR/report.html")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("config", help="configuration tools")
    p.add_argument("--print-defaults", action="store_true", help="print the default TOML")
    p.add_argument("--check", metavar="FILE", help="load FILE and report the first bad value")
    p.set_defaults(func=_cmd_config)

    p = sub.add_parser("trigger", help="ask a running `forcedland run` for a forced landing")
    p.add_argument("--socket", default=None, help="default: config triggers.operator_socket")
    p.add_argument("--config", default=None)
    p.add_argument("--reason", default="operator request")
    p.set_defaults(func=_cmd_trigger)


def _cmd_config(args: argparse.Namespace) -> int:
    if args.print_defaults:
        sys.stdout.write(defaults_toml())
        return 0
    if args.check:
        try:
            load_config(args.check)
        except ConfigError as e:
            print(f"forcedland: {e}", file=sys.stderr)
            return 2
        print(f"{args.check}: OK")
        return 0
    print("use --print-defaults or --check FILE", file=sys.stderr)
    return 2


def _load_cfg(path: str | None) -> Any:
    try:
        return load_config(path)
    except ConfigError as e:
        print(f"forcedland: {e}", file=sys.stderr)
        raise SystemExit(2) from e


def _cmd_trigger(args: argparse.Namespace) -> int:
    from companion.run import send_operator_trigger

    cfg = _load_cfg(args.config)
    path = args.socket or cfg.triggers.operator_socket
    try:
        reply = send_operator_trigger(path, args.reason)
    except OSError as e:
        print(f"forcedland: no running app at {path} ({e})", file=sys.stderr)
        return 1
    print(reply)
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from companion.run import run_app

    cfg = _load_cfg(args.config)
    if args.connect:
        cfg = dataclasses.replace(cfg, autopilot=dataclasses.replace(cfg.autopilot,
                                                                     connect=args.connect))
    if args.autopilot:
        cfg = dataclasses.replace(cfg, autopilot=dataclasses.replace(cfg.autopilot,
                                                                     kind=args.autopilot))
    if args.camera is not None:
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera,
                                                                  source=args.camera))
    if args.log_dir:
        cfg = dataclasses.replace(cfg, log=dataclasses.replace(cfg.log, log_dir=args.log_dir))

    try:
        return asyncio.run(run_app(cfg, duration_s=args.duration_s))
    except KeyboardInterrupt:
        return 130
    except ConfigError as e:
        print(f"forcedland: {e}", file=sys.stderr)
        return 2
    except (FlightError, OSError) as e:
        print(f"forcedland: cannot start: {e}", file=sys.stderr)
        return 1


def _cmd_demo(args: argparse.Namespace) -> int:
    from companion.demo import run_demo

    res = run_demo(autopilot=args.autopilot, seed=args.seed, scenario=args.scenario,
                   log_dir=args.log_dir, report=not args.no_report)
    if args.json:
        print(json.dumps(res.outcome_json(), allow_nan=False))
    else:
        print(res.summary())
    return 0 if res.ok else 1


def _cmd_replay(args: argparse.Namespace) -> int:
    from companion.replay import replay_tlog

    cfg = _load_cfg(args.config)
    for line in replay_tlog(args.tlog, cfg, args.journal):
        print(json.dumps(line, allow_nan=False) if args.json else _fmt_replay(line))
    return 0


def _fmt_replay(d: dict[str, Any]) -> str:
    t = d.get("t_rel_s", 0.0)
    kind = d.get("kind", "")
    rest = ", ".join(f"{k}={v}" for k, v in d.items() if k not in ("t_rel_s", "kind", "t_s"))
    return f"{t:8.2f}  {kind:9s} {rest}"


def _cmd_report(args: argparse.Namespace) -> int:
    from companion.report import write_report

    out = write_report(args.logdir, args.out)
    print(out)
    return 0
