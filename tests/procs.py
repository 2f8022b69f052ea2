"""Subprocess helpers for tests that stop a child with Ctrl-C (SIGINT)."""

from __future__ import annotations

import signal


def sigint_default() -> None:
    """``preexec_fn``: a child started from a shell's background job inherits SIGINT *ignored*
    (POSIX shells do that to ``&`` jobs without job control), and Python then never raises
    KeyboardInterrupt in it; restore the default so the test's Ctrl-C is delivered."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
