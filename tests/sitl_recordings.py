"""Helpers that decode the real SITL recordings (../shared/data/sitl) for the signature
tests: every expected number is read from the file, none is typed in."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import all as M

from flight.tlog import iter_tlog


@dataclass(frozen=True)
class Rec:
    t_s: float  # seconds from the first record
    msg: Any
    raw: bytes = b""  # the packet as recorded

    @property
    def type(self) -> str:
        return str(self.msg.get_type())

    @property
    def src(self) -> int:
        return int(self.msg.get_srcSystem())


def load(path: Path) -> list[Rec]:
    mav = M.MAVLink(None)
    mav.robust_parsing = True
    out: list[Rec] = []
    t0 = None
    for r in iter_tlog(path):
        if t0 is None:
            t0 = r.t_s
        for msg in mav.parse_buffer(r.packet) or []:
            if msg.get_type() != "BAD_DATA":
                out.append(Rec(r.t_s - t0, msg, r.packet))
    return out


def param_set_time(recs: list[Rec], name: str, value: float | None = None) -> float:
    for r in recs:
        if r.type == "PARAM_SET" and r.msg.param_id == name and (
                value is None or abs(r.msg.param_value - value) < 1e-3):
            return r.t_s
    raise LookupError(f"no PARAM_SET {name}={value}")


def param_sets(recs: list[Rec]) -> list[tuple[float, str, float]]:
    return [(r.t_s, r.msg.param_id, float(r.msg.param_value)) for r in recs
            if r.type == "PARAM_SET"]


def first(recs: list[Rec], after_s: float, pred, vehicle: bool = True) -> Rec:
    for r in recs:
        if r.t_s >= after_s and (not vehicle or r.src == 1) and pred(r):
            return r
    raise LookupError("no matching record")


def text_time(recs: list[Rec], after_s: float, prefix: str) -> Rec:
    return first(recs, after_s, lambda r: r.type == "STATUSTEXT" and r.msg.text.startswith(prefix))


def mode_change(recs: list[Rec], after_s: float, custom_mode: int) -> Rec:
    return first(recs, after_s, lambda r: r.type == "HEARTBEAT" and r.msg.custom_mode == custom_mode
                 and r.msg.autopilot != M.MAV_AUTOPILOT_INVALID)


def texts_after(recs: list[Rec], after_s: float, until_s: float) -> list[tuple[float, int, str]]:
    return [(r.t_s, int(r.msg.severity), str(r.msg.text)) for r in recs
            if r.src == 1 and r.type == "STATUSTEXT" and after_s <= r.t_s <= until_s]
