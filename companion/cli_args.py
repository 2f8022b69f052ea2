"""The ``forcedland`` argument parser: a value that starts with a minus and a digit is a value.

Plain argparse treats ``--pose -35.363,149.165,624,0,0,0`` as an option followed by an unknown
option ``-35.363,…`` (its negative-number rule covers single numbers only, not comma lists), so
every coordinate south of the equator or west of Greenwich had to be written ``--pose=-35.3,…``.
No ``forcedland`` option name starts with a digit, so a token like ``-35.3,149.1``, ``-0.5`` or
``-6x4`` is always the value of the option before it (or a stray positional, which argparse then
reports as such).
"""

from __future__ import annotations

import argparse
import re
from typing import Any

_NEGATIVE_VALUE = re.compile(r"^-\.?\d")


class ForcedlandParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that reads ``-<digit>…`` tokens as values (subparsers made
    from it are of this class too)."""

    def _parse_optional(self, arg_string: str) -> Any:
        if _NEGATIVE_VALUE.match(arg_string) and not self._has_negative_number_optionals:
            return None  # a value, not an option
        return super()._parse_optional(arg_string)
