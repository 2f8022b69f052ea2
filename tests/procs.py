"""Subprocess helpers for tests: stopping a child with Ctrl-C (SIGINT) or SIGTERM."""

from __future__ import annotations

import signal
import subprocess


def sigint_default() -> None:
    """``preexec_fn``: a child started from a shell's background job inherits SIGINT *ignored*
    (POSIX shells do that to ``&`` jobs without job control), and Python then never raises
    KeyboardInterrupt in it; restore the default so the test's Ctrl-C is delivered."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def terminate(proc: subprocess.Popen[bytes], timeout_s: float = 15.0) -> None:
    """SIGTERM (the app stops cleanly and flushes its journal), SIGKILL after ``timeout_s``."""
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
