"""``forcedland campaign SPEC --out DIR [--workers N] [--ray ADDRESS|auto]`` and
``forcedland campaign-report DIR`` (see :mod:`companion.campaign`)."""

# Lazy imports by design: a handler imports inside itself whatever loads numpy, pymavlink,
# cv2, scipy, the app or the simulator, so `forcedland --help` (which imports every cli module)
# starts fast; tests/test_walls.py checks that companion.cli loads none of them and that only
# such imports are deferred.

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    """Add this area's subcommands to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        "campaign", help="Monte Carlo campaign of closed-loop scenario runs (TOML spec)",
        description="Run every run of a campaign spec (scenarios x faults x wind x seeds, see "
                    "campaigns/faults.toml and companion/campaign/spec.py) on local processes "
                    "(default: one per core) or a Ray cluster, one Parquet row per run in "
                    "DIR/results. Resumable: runs already in DIR are skipped. Ctrl-C stops "
                    "and keeps what finished.")
    p.add_argument("spec", help="campaign spec (.toml)")
    p.add_argument("--out", required=True, metavar="DIR", help="campaign directory")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: one per core)")
    p.add_argument("--ray", default=None, metavar="ADDRESS|auto",
                   help="run on a Ray cluster (pip install 'forcedland[campaign]'); 'local' "
                        "starts one on this machine")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="change the spec (VALUE in TOML), e.g. campaign.seeds={start=1,"
                        "count=100} or fixed.max_sim_s=60 (repeatable)")
    p.add_argument("--limit", type=int, default=None, metavar="N",
                   help="only the first N runs of the spec")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="wall-clock limit per run (default: the spec's timeout_s)")
    p.set_defaults(func=_handle_campaign)

    p = sub.add_parser(
        "campaign-report", help="HTML report of a campaign directory",
        description="Write DIR/report.html: safe rate with Wilson 95 %% intervals overall and "
                    "per scenario / fault / wind bin, plots, the worst runs (each with its own "
                    "report page) and the failure modes by last decision.")
    p.add_argument("dir", help="campaign directory (forcedland campaign --out)")
    p.add_argument("--out", default=None, help="HTML file (default DIR/report.html)")
    p.add_argument("--worst", type=int, default=10, help="worst runs listed (default 10)")
    p.set_defaults(func=_handle_report)


def _handle_campaign(args: argparse.Namespace) -> int:
    from companion.campaign.spec import SpecError, load_spec

    try:
        camp = load_spec(args.spec, args.set)
    except SpecError as e:
        print(f"forcedland campaign: {e}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"forcedland campaign: --workers must be >= 1, got {args.workers}",
              file=sys.stderr)
        return 2
    if args.timeout is not None and not args.timeout > 0:
        print(f"forcedland campaign: --timeout must be > 0 s, got {args.timeout}",
              file=sys.stderr)
        return 2
    runs = list(camp.runs)[: args.limit] if args.limit else list(camp.runs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "campaign.json").write_text(json.dumps(
        {"name": camp.name, "description": camp.description, "spec": str(args.spec),
         "runs": len(runs)}, indent=1))
    timeout = args.timeout or camp.timeout_s
    if args.ray:
        from companion.campaign.ray_runner import run_ray

        try:
            s = run_ray(runs, out, None if args.ray == "local" else args.ray, timeout)
        except RuntimeError as e:
            print(f"forcedland campaign: {e}", file=sys.stderr)
            return 2
    else:
        from companion.campaign.runner import run_local

        s = run_local(runs, out, args.workers, timeout)
    print(f"{camp.name}: {s.total} runs, {s.skipped} already in {out}, {s.finished} run now "
          f"in {s.wall_s:.0f} s{' (interrupted)' if s.interrupted else ''}")
    return 130 if s.interrupted else 0


def _handle_report(args: argparse.Namespace) -> int:
    from companion.campaign.report import write_campaign_report

    try:
        path = write_campaign_report(args.dir, args.out, worst=args.worst)
    except (FileNotFoundError, ValueError) as e:
        print(f"forcedland campaign-report: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0
