"""``forcedland`` command line. Each area registers its subcommands from its own module
(``companion/cli_*.py``); argument parsing lives only here in ``companion``."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from companion.cli_args import ForcedlandParser

# Modules that contribute subcommands; each has ``register(subparsers) -> None`` and sets
# ``func=handler`` (``handler(args) -> int``) on the parsers it adds.
_SUBCOMMAND_MODULES = (
    "companion.cli_sim",  # sim
    "companion.cli_flight",  # check, state
    "companion.cli_vision",  # select, eval-sites, train-classifier
    "companion.cli_geo",  # geolocate, calibrate-mount
    "companion.cli_terrain",  # terrain, stereo
    "companion.cli_app",  # run, demo, replay, report, config, trigger
    "companion.cli_campaign",  # campaign, campaign-report
)

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    parser = ForcedlandParser(
        prog="forcedland",
        description="Emergency forced-landing companion for PX4 and ArduPilot.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _SUBCOMMAND_MODULES:
        module = importlib.import_module(name)
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
