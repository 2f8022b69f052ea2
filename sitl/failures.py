"""Failures the simulator can inject, each scheduled at a simulated time.

Spec-string grammar (CLI ``--fail SPEC``, :func:`parse_failure`)::

    SPEC   := KIND "@" T_S [ ":" ARG { "," ARG } ]
    ARG    := KEY "=" VALUE          VALUE := number | word
    T_S    := seconds of simulated time since boot (float >= 0)

Kinds and their arguments (``dur`` = duration in s; absent = for the rest of the run):

==============  =====================================================================
battery         ``volt=V`` pin the terminal voltage (ArduPilot SIM_BATT_VOLTAGE), or
                ``drop=PCT`` remove PCT % charge at once, or ``rate=PCT_PER_S`` drain, or
                ``off=1`` battery failure as PX4 MAV_CMD_INJECT_FAILURE (unit 100, type off)
motor           ``index=N`` (1-based, default 1) ``mul=M`` thrust command scale (default 0)
engine          ``mul=M`` (fixed wing throttle scale, default 0)
gps_loss        GPS off (fix 6 -> 1 after 0.5 s); ``dur``
gps_glitch      ``north=M`` ``east=M`` position jump of the GPS solution; ``dur``
gps_noise       ``sigma=M`` horizontal 1-sigma of a first-order Gauss-Markov error of the
                GPS solution (and so of the estimate the controller flies on), ``tau=S``
                its correlation time (default 10 s); ``dur``
att_noise       ``sigma=DEG`` 1-sigma Gauss-Markov error of the reported attitude (roll,
                pitch, yaw), ``tau=S`` (default 3 s); ``dur``
ekf_variance    estimator variances high (ArduPilot "EKF variance" failsafe); ``dur``
link_loss       every byte in both directions dropped; ``dur``
packet_loss     ``pct=P`` of packets dropped, both directions; ``dur``
latency         ``ms=X`` added one-way latency of every packet; ``dur``
corrupt         ``pct=P`` of outgoing packets with one byte flipped; ``dur``
ack_drop        ``pct=P`` (default 100) of COMMAND_ACKs not sent; ``dur``
rc_mode         pilot flips the mode switch: ``mode=NAME`` (ArduPilot: RC ch5 slot to the
                FLTMODEn that selects NAME, e.g. LOITER, LAND, RTL; PX4, which has no RC in
                SITL: the pilot's GCS streams MANUAL_CONTROL and sends DO_SET_MODE NAME, e.g.
                POSCTL (LOITER maps to it), AUTO.LOITER, AUTO.LAND — two ACKs to that GCS,
                the mode 0.6 s later, as px4_pilot_override.tlog)
rc_loss         RC receiver lost ("Radio Failsafe"); ``dur``
==============  =====================================================================

Example: ``motor@30:index=2,mul=0.5``  ``link_loss@40:dur=30``  ``battery@50:volt=10.9``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

KINDS: dict[str, tuple[str, ...]] = {
    "battery": ("volt", "drop", "rate", "off"),
    "motor": ("index", "mul"),
    "engine": ("mul",),
    "gps_loss": ("dur",),
    "gps_glitch": ("north", "east", "dur"),
    "gps_noise": ("sigma", "tau", "dur"),
    "att_noise": ("sigma", "tau", "dur"),
    "ekf_variance": ("dur",),
    "link_loss": ("dur",),
    "packet_loss": ("pct", "dur"),
    "latency": ("ms", "dur"),
    "corrupt": ("pct", "dur"),
    "ack_drop": ("pct", "dur"),
    "rc_mode": ("mode",),
    "rc_loss": ("dur",),
}
_WORD_ARGS = {"mode"}


@dataclass(frozen=True, slots=True)
class Failure:
    """One failure: ``kind`` (see module doc) at ``at_s`` simulated seconds, with ``args``
    as sorted ``(key, value)`` pairs (numbers as float, ``mode`` as an upper-case word)."""

    kind: str
    at_s: float
    args: tuple[tuple[str, float | str], ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"failure kind {self.kind!r} unknown; one of {sorted(KINDS)}")
        if not (self.at_s >= 0.0) or math.isinf(self.at_s):
            raise ValueError(f"failure {self.kind}: at_s={self.at_s!r} must be >= 0 s")
        allowed = KINDS[self.kind]
        for key, value in self.args:
            if key not in allowed:
                raise ValueError(
                    f"failure {self.kind}: argument {key!r} unknown; allowed {list(allowed)}")
            if key in _WORD_ARGS:
                if not isinstance(value, str) or not value:
                    raise ValueError(f"failure {self.kind}: {key} must be a word, got {value!r}")
            elif not isinstance(value, float) or not math.isfinite(value):
                raise ValueError(f"failure {self.kind}: {key}={value!r} must be a finite number")
        d = self.get("dur")
        if d is not None and float(d) <= 0:
            raise ValueError(f"failure {self.kind}: dur={d} must be > 0 s")
        for k in ("pct",):
            v = self.get(k)
            if v is not None and not 0.0 <= float(v) <= 100.0:
                raise ValueError(f"failure {self.kind}: {k}={v} out of range [0, 100]")
        if self.kind in ("motor", "engine"):
            m = self.num("mul", 0.0)
            if not 0.0 <= m <= 1.0:
                raise ValueError(f"failure {self.kind}: mul={m} out of range [0, 1]")
        if self.kind == "motor" and not 1 <= self.num("index", 1.0) <= 4:
            raise ValueError(f"failure motor: index={self.num('index', 1.0)} out of range [1, 4]")
        for k in ("sigma", "tau"):
            v = self.get(k)
            if v is not None and not (float(v) >= 0.0 if k == "sigma" else float(v) > 0.0):
                raise ValueError(f"failure {self.kind}: {k}={v} must be "
                                 f"{'>= 0' if k == 'sigma' else '> 0 s'}")
        if self.kind == "rc_mode" and self.get("mode") is None:
            raise ValueError("failure rc_mode: needs mode=NAME")

    @classmethod
    def make(cls, kind: str, at_s: float, **args: float | str) -> Failure:
        conv: list[tuple[str, float | str]] = []
        for k, v in sorted(args.items()):
            conv.append((k, str(v).upper() if k in _WORD_ARGS else float(v)))
        return cls(kind, float(at_s), tuple(conv))

    def get(self, key: str) -> float | str | None:
        for k, v in self.args:
            if k == key:
                return v
        return None

    def num(self, key: str, default: float) -> float:
        v = self.get(key)
        return default if v is None else float(v)

    @property
    def duration_s(self) -> float | None:
        v = self.get("dur")
        return None if v is None else float(v)

    @property
    def end_s(self) -> float:
        d = self.duration_s
        return math.inf if d is None else self.at_s + d

    def spec(self) -> str:
        """The spec string that parses back to this failure."""
        s = f"{self.kind}@{self.at_s:g}"
        if self.args:
            s += ":" + ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                for k, v in self.args)
        return s


def parse_failure(spec: str) -> Failure:
    """Parse ``KIND@T[:k=v,...]`` (see module doc). Raises ValueError naming the bad part."""
    text = spec.strip()
    if "@" not in text:
        raise ValueError(f"failure spec {spec!r}: expected KIND@T[:k=v,...]")
    kind, rest = text.split("@", 1)
    kind = kind.strip().lower()
    t_part, _, arg_part = rest.partition(":")
    try:
        at_s = float(t_part)
    except ValueError:
        raise ValueError(f"failure spec {spec!r}: time {t_part!r} is not a number") from None
    args: dict[str, float | str] = {}
    if arg_part.strip():
        for item in arg_part.split(","):
            if "=" not in item:
                raise ValueError(f"failure spec {spec!r}: argument {item!r} is not key=value")
            k, v = (x.strip() for x in item.split("=", 1))
            k = k.lower()
            if k in _WORD_ARGS:
                args[k] = v.upper()
            else:
                try:
                    args[k] = float(v)
                except ValueError:
                    raise ValueError(
                        f"failure spec {spec!r}: {k}={v!r} is not a number") from None
    return Failure.make(kind, at_s, **args)
