"""Typed errors of the flight layer. Each says what was wanted and what came back."""

from __future__ import annotations


class FlightError(Exception):
    """Base class of every error raised by ``flight``."""


class LinkError(FlightError):
    """The MAVLink transport failed or is misconfigured."""


class BadConnectionUrl(LinkError, ValueError):
    """A connection URL that is not one of the accepted forms."""


class LinkTimeout(FlightError, TimeoutError):
    """Nothing (or not the expected answer) arrived in time.

    ``want`` names what was awaited (e.g. ``"COMMAND_ACK for MAV_CMD_NAV_LAND"``),
    ``timeout_s`` how long we waited and ``got`` what did arrive, if anything.
    """

    def __init__(self, want: str, timeout_s: float, got: str | None = None) -> None:
        self.want = want
        self.timeout_s = timeout_s
        self.got = got
        msg = f"timed out after {timeout_s:.2f} s waiting for {want}"
        if got:
            msg += f" (got: {got})"
        super().__init__(msg)


class CommandRejected(FlightError):
    """The autopilot answered a command with a result other than ACCEPTED.

    ``command`` is the MAV_CMD name (or message name), ``result`` the MAV_RESULT name,
    ``want`` what we asked for in plain words.
    """

    def __init__(self, result: str, command: str, want: str = "", detail: str = "") -> None:
        self.result = result
        self.command = command
        self.want = want
        self.detail = detail
        msg = f"{command} rejected: {result}"
        if want:
            msg += f" (wanted: {want})"
        if detail:
            msg += f" — {detail}"
        super().__init__(msg)


class PilotInControl(CommandRejected):
    """Refused by the adapter itself, never sent: a pilot took over (``got`` is the mode the
    pilot selected). Result ``PILOT_OVERRIDE``."""

    def __init__(self, want: str, got: str, detail: str = "") -> None:
        self.got = got
        super().__init__("PILOT_OVERRIDE", "companion command", want,
                         f"pilot selected {got}" + (f" ({detail})" if detail else ""))


class NotSupported(FlightError):
    """The selected autopilot adapter cannot do this on this firmware."""


class TelemetryInvalid(FlightError, ValueError):
    """A telemetry value is NaN/inf/out of range where a number is required."""


class NotReady(LinkTimeout):
    """The vehicle did not become ready to arm within ``timeout_s``.

    ``unmet`` lists the readiness checks still failing (:class:`flight.readiness.UnmetCheck`),
    ``last_rejection`` the firmware's last answer to ARM with its texts, if one was tried.
    """

    def __init__(self, timeout_s: float, unmet: list[object],
                 last_rejection: str | None = None) -> None:
        self.unmet = list(unmet)
        self.last_rejection = last_rejection
        got = "; ".join(str(u) for u in self.unmet) or "no readiness check failing"
        if last_rejection:
            got += f"; last ARM: {last_rejection}"
        super().__init__("the vehicle to be ready to arm", timeout_s, got)
