"""The MAVLink mission protocol (upload, read-back, set current) and the glide-landing mission.

Public API
----------
``MissionItem`` — one item in SI units (lat/lon deg, alt m in its frame); builders
    :func:`home_item`, :func:`land_start`, :func:`loiter_to_alt`, :func:`waypoint`,
    :func:`land`, :func:`change_speed`.
``GlideApproach`` + :func:`glide_mission` — the energy-managed approach as items: [home,
    DO_LAND_START, DO_CHANGE_SPEED, loiter (NAV_LOITER_UNLIM left by the app, or NAV_LOITER_TURNS
    / NAV_LOITER_TO_ALT; a NAV_WAYPOINT for a straight-in), NAV_WAYPOINT, NAV_LAND]. On the real
    ArduPlane 4.7 neither firmware exit was dependable: LOITER_TO_ALT judges its altitude on the
    held circle only (never completed in glide_thr_max_0.tlog, nor in our real-firmware test)
    and a 0-turn LOITER_TURNS circled on to the ground; the app leaves the loiter itself.
``MissionClient(link)``
    ``await upload(items)`` — MISSION_COUNT, then answer each MISSION_REQUEST (id 40, what
    ArduPlane 4.7 sends) or MISSION_REQUEST_INT with MISSION_ITEM_INT until MISSION_ACK; on
    silence the last message is re-sent (``retries``). A MISSION_ACK other than ACCEPTED
    raises :class:`MissionRejected` (want/got).
    ``await download()`` — MISSION_REQUEST_LIST / COUNT / REQUEST_INT / ITEM_INT, ACK.
    ``await upload_verified(items, skip_home=True)`` — upload, read back, compare
    (:class:`MissionMismatch` names the item and field); ArduPilot rewrites item 0 with its home.
    ``await set_current(seq)`` — MAV_CMD_DO_SET_MISSION_CURRENT (COMMAND_ACK checked).

MAVLink integer encodings (degE7, MAV_CMD, MAV_FRAME, MAV_MISSION_RESULT) live only here.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from flight.errors import FlightError, LinkTimeout

if TYPE_CHECKING:
    from flight.link import MavLink

log = logging.getLogger(__name__)

# MAVLink constants used here (common.xml)
CMD_NAV_WAYPOINT = 16
CMD_NAV_LOITER_TO_ALT = 31
CMD_NAV_LOITER_TURNS = 18
CMD_NAV_LOITER_UNLIM = 17
CMD_NAV_LAND = 21
CMD_DO_LAND_START = 189
CMD_DO_CHANGE_SPEED = 178
CMD_DO_SET_MISSION_CURRENT = 224
FRAME_GLOBAL = 0
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_MISSION = 2  # a non-NAV item (PX4 refuses a DO_ item in a global frame)
MISSION_TYPE_MISSION = 0
MISSION_RESULTS = {
    0: "ACCEPTED", 1: "ERROR", 2: "UNSUPPORTED_FRAME", 3: "UNSUPPORTED", 4: "NO_SPACE",
    5: "INVALID", 6: "INVALID_PARAM1", 7: "INVALID_PARAM2", 8: "INVALID_PARAM3",
    9: "INVALID_PARAM4", 10: "INVALID_PARAM5_X", 11: "INVALID_PARAM6_Y", 12: "INVALID_PARAM7",
    13: "INVALID_SEQUENCE", 14: "DENIED", 15: "OPERATION_CANCELLED"}
COMMAND_NAMES = {CMD_NAV_WAYPOINT: "NAV_WAYPOINT", CMD_NAV_LOITER_TO_ALT: "NAV_LOITER_TO_ALT",
                 CMD_NAV_LOITER_TURNS: "NAV_LOITER_TURNS", CMD_NAV_LOITER_UNLIM: "NAV_LOITER_UNLIM",
                 CMD_NAV_LAND: "NAV_LAND", CMD_DO_LAND_START: "DO_LAND_START",
                 CMD_DO_CHANGE_SPEED: "DO_CHANGE_SPEED"}


class MissionError(FlightError):
    """A mission transfer failed: ``want`` what we asked for, ``got`` what came back."""

    def __init__(self, want: str, got: str) -> None:
        self.want = want
        self.got = got
        super().__init__(f"mission: wanted {want}, got {got}")


class MissionRejected(MissionError):
    """The vehicle answered with a MISSION_ACK other than ACCEPTED."""


class MissionMismatch(MissionError):
    """The mission read back differs from the one uploaded."""


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item: MAV_CMD ``command``, MAV_FRAME ``frame``, params 1–4, position
    (deg, deg, m in the frame; 0/0 = none)."""

    command: int
    frame: int = FRAME_GLOBAL_RELATIVE_ALT
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
    autocontinue: bool = True

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, f"MAV_CMD_{self.command}")


def home_item(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> MissionItem:
    """Item 0 for ArduPilot (its home; the firmware overwrites it)."""
    return MissionItem(CMD_NAV_WAYPOINT, FRAME_GLOBAL, (0, 0, 0, 0), lat_deg, lon_deg, alt_amsl_m)


def land_start(lat_deg: float, lon_deg: float) -> MissionItem:
    return MissionItem(CMD_DO_LAND_START, FRAME_GLOBAL_RELATIVE_ALT, (0, 0, 0, 0), lat_deg,
                       lon_deg, 0.0)


def change_speed(airspeed_mps: float) -> MissionItem:
    """DO_CHANGE_SPEED: speed type 0 (airspeed), throttle −1 (no change), in MAV_FRAME_MISSION:
    the real PX4 1.16 refuses the whole upload when it comes in a global frame ("IGN
    MISSION_ITEM: Invalid item", MISSION_ACK UNSUPPORTED; probed on sihsim_airplane);
    ArduPlane ignores the frame of a DO_ item."""
    return MissionItem(CMD_DO_CHANGE_SPEED, FRAME_MISSION, (0.0, airspeed_mps, -1.0, 0.0))


def loiter_to_alt(lat_deg: float, lon_deg: float, alt_rel_m: float, radius_m: float,
                  clockwise: bool, heading_required: bool = True) -> MissionItem:
    """NAV_LOITER_TO_ALT: p1 heading required (leave when lined up with the next waypoint),
    p2 radius (whole m — ArduPilot stores an integer —, negative = counter-clockwise), p4 exit
    at the tangent (xtrack 0)."""
    r = float(round(abs(radius_m))) * (1.0 if clockwise else -1.0)
    return MissionItem(CMD_NAV_LOITER_TO_ALT, FRAME_GLOBAL_RELATIVE_ALT,
                       (1.0 if heading_required else 0.0, r, 0.0, 0.0), lat_deg, lon_deg, alt_rel_m)


def loiter_turns(lat_deg: float, lon_deg: float, alt_rel_m: float, turns: int,
                 radius_m: float, clockwise: bool) -> MissionItem:
    """NAV_LOITER_TURNS: p1 whole turns (counted from when the circle is held), p2 heading
    required 1 (leave when lined up with the next waypoint — ArduPlane always does), p3 radius
    (whole m, negative = counter-clockwise), p4 xtrack 0."""
    if not 0 <= turns <= 255:
        raise ValueError(f"loiter_turns: want 0..255 turns, got {turns}")
    r = float(round(abs(radius_m))) * (1.0 if clockwise else -1.0)
    return MissionItem(CMD_NAV_LOITER_TURNS, FRAME_GLOBAL_RELATIVE_ALT, (float(turns), 1.0, r, 0.0),
                       lat_deg, lon_deg, alt_rel_m)


def loiter_unlim(lat_deg: float, lon_deg: float, alt_rel_m: float, radius_m: float,
                 clockwise: bool) -> MissionItem:
    """NAV_LOITER_UNLIM: circle until told otherwise (p3 radius, negative = counter-clockwise)."""
    r = float(round(abs(radius_m))) * (1.0 if clockwise else -1.0)
    return MissionItem(CMD_NAV_LOITER_UNLIM, FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, r, 0.0),
                       lat_deg, lon_deg, alt_rel_m)


def waypoint(lat_deg: float, lon_deg: float, alt_rel_m: float) -> MissionItem:
    return MissionItem(CMD_NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, (0, 0, 0, 0), lat_deg,
                       lon_deg, alt_rel_m)


def land(lat_deg: float, lon_deg: float, alt_rel_m: float = 0.0) -> MissionItem:
    return MissionItem(CMD_NAV_LAND, FRAME_GLOBAL_RELATIVE_ALT, (0, 0, 0, 0), lat_deg, lon_deg,
                       alt_rel_m)


@dataclass(frozen=True, slots=True)
class GlideApproach:
    """The approach in geodetic terms (from ``companion.glide_plan.ApproachPlan``); heights
    relative to home, m."""

    loiter_lat_deg: float
    loiter_lon_deg: float
    loiter_alt_rel_m: float
    loiter_radius_m: float
    clockwise: bool
    wp_lat_deg: float
    wp_lon_deg: float
    wp_alt_rel_m: float
    land_lat_deg: float
    land_lon_deg: float
    land_alt_rel_m: float = 0.0
    airspeed_mps: float | None = None  # best glide; None = no DO_CHANGE_SPEED
    loiter: bool = True  # False: straight in (no loiter; the loiter point is the final's start
    # and becomes a NAV_WAYPOINT)
    laps: int = 0  # whole laps planned (NAV_LOITER_TURNS)
    entry: tuple[float, float, float] | None = None  # (lat, lon, alt rel) of a NAV_WAYPOINT
    # at the loiter's tangent entry: ArduPlane's L1 captures a loiter by flying at the circle,
    # not along its tangent (real-firmware test), so the approach is flown onto the tangent
    loiter_item: str = "unlim"  # "unlim" (the app sets the next item current to leave),
    # "turns" (NAV_LOITER_TURNS of laps) or "alt" (NAV_LOITER_TO_ALT)


def glide_mission(ap: GlideApproach, home: tuple[float, float, float] | None,
                  with_land_start: bool = True,
                  here: tuple[float, float, float] | None = None) -> list[MissionItem]:
    """Items for ``ap``; ``home`` (lat, lon, alt AMSL) adds item 0 (ArduPilot convention);
    ``with_land_start`` False leaves DO_LAND_START out (the real PX4 1.16 SIH airplane
    answers a mission with it MISSION_ACK UNSUPPORTED; probed). ``here`` (lat, lon, alt rel
    home): a first NAV_WAYPOINT where the aircraft is, for a mission replaced in flight —
    ArduPlane's first leg after DO_SET_MISSION_CURRENT cross-tracks from the nav item that
    was in force, and a waypoint behind the finish line of that leg counts as passed: a
    re-plan's waypoints were skipped and NAV_LAND flown from 345 m (sitl seed 1, 400 m case).
    Reached at once (within WP_RADIUS), it makes the next leg start from here."""
    items: list[MissionItem] = []
    if home is not None:
        items.append(home_item(*home))
    if with_land_start:
        items.append(land_start(ap.land_lat_deg, ap.land_lon_deg))
    if ap.airspeed_mps is not None:
        items.append(change_speed(ap.airspeed_mps))
    if here is not None:
        items.append(waypoint(*here))
    args = (ap.loiter_lat_deg, ap.loiter_lon_deg, ap.loiter_alt_rel_m)
    if ap.loiter and ap.entry is not None:
        items.append(waypoint(*ap.entry))
    if ap.loiter and ap.loiter_item == "unlim":
        items.append(loiter_unlim(*args, ap.loiter_radius_m, ap.clockwise))
    elif ap.loiter and ap.loiter_item == "turns":
        items.append(loiter_turns(*args, ap.laps, ap.loiter_radius_m, ap.clockwise))
    elif ap.loiter and ap.loiter_item == "alt":
        items.append(loiter_to_alt(*args, ap.loiter_radius_m, ap.clockwise))
    elif ap.loiter:
        raise ValueError(f"glide_mission: loiter_item {ap.loiter_item!r}: unlim, turns or alt")
    else:
        items.append(waypoint(ap.loiter_lat_deg, ap.loiter_lon_deg, ap.loiter_alt_rel_m))
    items.append(waypoint(ap.wp_lat_deg, ap.wp_lon_deg, ap.wp_alt_rel_m))
    items.append(land(ap.land_lat_deg, ap.land_lon_deg, ap.land_alt_rel_m))
    return items


def straight_in_mission(lat_deg: float, lon_deg: float, alt_rel_m: float,
                        home: tuple[float, float, float] | None,
                        with_land_start: bool = True,
                        here: tuple[float, float, float] | None = None) -> list[MissionItem]:
    """A bare straight-in landing at (lat, lon, alt rel home): [home], [DO_LAND_START],
    [a waypoint ``here``, as in :func:`glide_mission`], NAV_LAND (the naive mission, and the
    glide's last resort straight ahead)."""
    return (([home_item(*home)] if home is not None else [])
            + ([land_start(lat_deg, lon_deg)] if with_land_start else [])
            + ([waypoint(*here)] if here is not None else [])
            + [land(lat_deg, lon_deg, alt_rel_m)])


# the fields a firmware keeps per command (what it reads back as sent). Real ArduPlane 4.7
# stores DO_* items with frame 0, drops NAV_LOITER_TO_ALT param1 (it always waits for the
# heading to line up with the next waypoint) and returns NAV_LAND with param4 = 1.
_ALL = ("frame", "lat_deg", "lon_deg", "alt_m", "param1", "param2", "param3", "param4")
SIGNIFICANT: dict[int, tuple[str, ...]] = {
    CMD_NAV_WAYPOINT: ("frame", "lat_deg", "lon_deg", "alt_m", "param1"),
    CMD_NAV_LOITER_TO_ALT: ("frame", "lat_deg", "lon_deg", "alt_m", "param2"),
    CMD_NAV_LOITER_TURNS: ("frame", "lat_deg", "lon_deg", "alt_m", "param1", "param3"),
    CMD_NAV_LOITER_UNLIM: ("frame", "lat_deg", "lon_deg", "alt_m", "param3"),
    CMD_NAV_LAND: ("frame", "lat_deg", "lon_deg", "alt_m"),
    CMD_DO_LAND_START: ("lat_deg", "lon_deg"),
    CMD_DO_CHANGE_SPEED: ("param1", "param2", "param3"),
}


def _field(it: MissionItem, name: str) -> float:
    if name.startswith("param"):
        return float(it.params[int(name[5]) - 1])
    return float(getattr(it, name))


def loiter_index(items: Sequence[MissionItem]) -> int | None:
    """Sequence number of the first loiter item (None without one)."""
    for i, it in enumerate(items):
        if it.command in (CMD_NAV_LOITER_UNLIM, CMD_NAV_LOITER_TURNS, CMD_NAV_LOITER_TO_ALT):
            return i
    return None


# MAV_FRAME_GLOBAL_INT (5) / GLOBAL_RELATIVE_ALT_INT (6) mean GLOBAL (0) / RELATIVE_ALT (3)
_FRAME_INT_TWIN = {5: 0, 6: 3}


def compare_items(want: Sequence[MissionItem], got: Sequence[MissionItem], start: int = 0,
                  pos_tol_deg: float = 2e-7, tol: float = 0.01) -> None:
    """Raise :class:`MissionMismatch` naming the first differing item/field (from ``start``;
    per command only the fields in :data:`SIGNIFICANT`)."""
    if len(want) != len(got):
        raise MissionMismatch(f"{len(want)} items read back", f"{len(got)}")
    for i in range(start, len(want)):
        a, b = want[i], got[i]
        if a.command != b.command:
            raise MissionMismatch(f"item {i} command {a.name}", b.name)
        for field in SIGNIFICANT.get(a.command, _ALL):
            x, y = _field(a, field), _field(b, field)
            if field == "frame":  # PX4 reads GLOBAL(_RELATIVE_ALT) back as its _INT twin
                x, y = (float(_FRAME_INT_TWIN.get(int(v), int(v))) for v in (x, y))
            t = pos_tol_deg if field in ("lat_deg", "lon_deg") else (0 if field == "frame" else tol)
            if math.isnan(x) and math.isnan(y):
                continue
            if math.isnan(x) != math.isnan(y) or abs(x - y) > t:
                raise MissionMismatch(f"item {i} ({a.name}) {field} = {x:g}", f"{y:g}")


@dataclass(frozen=True, slots=True)
class UploadResult:
    """How an upload went: items, the request message the vehicle used, transmissions,
    time from MISSION_COUNT to the ACK (s)."""

    count: int
    request_kind: str
    transmissions: int
    latency_s: float


class MissionClient:
    """The mission protocol on a :class:`flight.link.MavLink` (mission_type 0)."""

    def __init__(self, link: MavLink, timeout_s: float = 1.5, retries: int = 5) -> None:
        self.link = link
        self.timeout_s = timeout_s
        self.retries = retries
        self._lock = asyncio.Lock()

    def _item_msg(self, seq: int, it: MissionItem, current: int = 0) -> Any:
        sysid, compid = self.link.target_ids()
        return self.link.mav.mission_item_int_encode(
            sysid, compid, seq, it.frame, it.command, current, int(it.autocontinue),
            *(float(p) for p in it.params), int(round(it.lat_deg * 1e7)),
            int(round(it.lon_deg * 1e7)), float(it.alt_m), MISSION_TYPE_MISSION)

    def _mine(self, m: Any) -> bool:
        me = (self.link.config.sysid, self.link.mav.srcSystem)
        ts, tc = getattr(m, "target_system", 0), getattr(m, "target_component", 0)
        return (ts in (0, *me) and tc in (0, self.link.config.compid)
                and getattr(m, "mission_type", 0) == MISSION_TYPE_MISSION)

    async def upload(self, items: Sequence[MissionItem]) -> UploadResult:
        """Upload ``items`` (see module docstring)."""
        if not items:
            raise ValueError("upload: no mission items")
        for i, it in enumerate(items):
            vals = (*it.params, it.lat_deg, it.lon_deg, it.alt_m)
            if any(math.isinf(v) for v in vals) or any(math.isnan(v) for v in vals[4:]):
                raise ValueError(f"upload: item {i} ({it.name}) has a non-finite value: {vals}")
        sysid, compid = self.link.target_ids()
        n = len(items)
        clock = self.link.clock
        async with self._lock:
            with self.link.subscribe("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK",
                                     maxsize=64) as sub:
                t0 = clock.now_s()
                last = self.link.mav.mission_count_encode(sysid, compid, n, MISSION_TYPE_MISSION)
                self.link.send(last)
                sent, silent, kind, asked = 1, 0, "", -1
                while True:
                    m = await sub.next_matching(
                        self._mine, clock.now_s() + self.timeout_s, clock.now_s)
                    if m is None:
                        silent += 1
                        if silent > self.retries:
                            raise LinkTimeout(
                                f"MISSION_REQUEST/ACK for a {n}-item upload", self.timeout_s
                                * silent, f"last request seq {asked}" if asked >= 0 else None)
                        self.link.send(last)  # re-send what is unanswered
                        sent += 1
                        continue
                    silent = 0
                    if m.get_type() == "MISSION_ACK":
                        if m.type == 0 and asked >= n - 1:
                            return UploadResult(n, kind, sent, clock.now_s() - t0)
                        if m.type == 0:
                            continue  # a stale ACK from an earlier transfer
                        raise MissionRejected(f"MISSION_ACK ACCEPTED for {n} items",
                                              MISSION_RESULTS.get(m.type, str(m.type)))
                    seq = int(m.seq)
                    if not 0 <= seq < n:
                        raise MissionRejected(f"requests for items 0..{n - 1}", f"request {seq}")
                    kind = m.get_type()
                    asked = max(asked, seq)
                    last = self._item_msg(seq, items[seq])
                    self.link.send(last)
                    sent += 1

    async def download(self) -> list[MissionItem]:
        """Read the vehicle's mission back."""
        sysid, compid = self.link.target_ids()
        mav = self.link.mav
        clock = self.link.clock
        async with self._lock:
            with self.link.subscribe("MISSION_COUNT", "MISSION_ITEM_INT", maxsize=64) as sub:
                n: int | None = None
                tries = 0
                while n is None:
                    self.link.send(mav.mission_request_list_encode(sysid, compid,
                                                                   MISSION_TYPE_MISSION))
                    m = await sub.next_matching(
                        self._mine, clock.now_s() + self.timeout_s, clock.now_s)
                    if m is not None and m.get_type() == "MISSION_COUNT":
                        n = int(m.count)
                    else:
                        tries += 1
                        if tries > self.retries:
                            raise LinkTimeout("MISSION_COUNT", self.timeout_s * tries)
                out: list[MissionItem] = []
                while len(out) < n:
                    seq = len(out)
                    tries = 0
                    got = None
                    while got is None:
                        self.link.send(mav.mission_request_int_encode(sysid, compid, seq,
                                                                      MISSION_TYPE_MISSION))
                        m = await sub.next_matching(
                            self._mine, clock.now_s() + self.timeout_s, clock.now_s)
                        if m is not None and m.get_type() == "MISSION_ITEM_INT" and m.seq == seq:
                            got = m
                        else:
                            tries += 1
                            if tries > self.retries:
                                raise LinkTimeout(f"MISSION_ITEM_INT {seq} of {n}",
                                                  self.timeout_s * tries)
                    out.append(MissionItem(
                        int(got.command), int(got.frame),
                        (float(got.param1), float(got.param2), float(got.param3),
                         float(got.param4)), got.x / 1e7, got.y / 1e7, float(got.z),
                        bool(got.autocontinue)))
                self.link.send(mav.mission_ack_encode(sysid, compid, 0, MISSION_TYPE_MISSION))
                return out

    async def upload_verified(self, items: Sequence[MissionItem],
                              skip_home: bool = True) -> UploadResult:
        """Upload, read back and compare (item 0 skipped when ``skip_home``)."""
        res = await self.upload(items)
        back = await self.download()
        compare_items(list(items), back, start=1 if skip_home else 0)
        return res

    async def set_current(self, seq: int) -> None:
        """Make ``seq`` the current item (MAV_CMD_DO_SET_MISSION_CURRENT, ACK checked)."""
        await self.link.commands.command_long(CMD_DO_SET_MISSION_CURRENT, (float(seq),),
                                              want=f"mission item {seq} current")
