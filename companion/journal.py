"""The decision journal: JSONL of every decision, GeoJSON of candidate sites and touchdown,
overlay PNGs of each selection.

Layout of a log directory::

    journal.jsonl      one JSON object per line: {"t_s", "kind", ...}; kinds: start, state,
                       trigger, sites, verify, command, ack, status, mode, track, touchdown,
                       error, note, end
    sites.geojson      FeatureCollection: candidate sites (Point + footprint Polygon when known,
                       properties rank/class/suitability/risk/chosen) and the touchdown Point
    overlays/NNNN.png  overlay image of each selection (at most ``max_overlays``)
    link.tlog          the MAVLink link, written by flight.link (not here)

Writing never raises into the caller: an I/O error is logged once and the journal carries on
in memory (a full SD card must not stop a forced landing).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import json
import logging
import math
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

JOURNAL_NAME = "journal.jsonl"
GEOJSON_NAME = "sites.geojson"
OVERLAY_DIR = "overlays"
GEOJSON_PERIOD_S = 2.0


def jsonable(v: Any) -> Any:
    """Dataclasses, enums, tuples, NaN → plain JSON values (NaN/inf → None)."""
    if isinstance(v, enum.Enum):
        return v.value if not isinstance(v.value, int) else v.name
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        d = {f.name: jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
        d.setdefault("type", type(v).__name__)
        return d
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (int, str, bool)) or v is None:
        return v
    if hasattr(v, "tolist"):
        return jsonable(v.tolist())
    return str(v)


class Journal:
    """Append-only decision journal in ``log_dir`` (created). Records are also kept in memory
    (``records``, bounded) for the demo summary and tests."""

    def __init__(self, log_dir: str | Path | None, max_overlays: int = 200,
                 keep: int = 20000) -> None:
        self.dir = Path(log_dir) if log_dir is not None else None
        self.max_overlays = max_overlays
        self.keep = keep
        self.records: list[dict[str, Any]] = []
        self.overlays: list[str] = []
        self._sites: dict[int, dict[str, Any]] = {}
        self._chosen: set[int] = set()
        self._touchdown: dict[str, Any] | None = None
        self._f = None
        self._failed = False
        self._site_seq = 0
        # the GeoJSON is rewritten whole: at most every GEOJSON_PERIOD_S of journal time (and
        # on touchdown / close), not for every site list of every frame
        self._geojson_t_s = -math.inf
        self._geojson_dirty = False
        if self.dir is not None:
            try:
                self.dir.mkdir(parents=True, exist_ok=True)
                # line-buffered: each record reaches the file as it is written, so a
                # kill or power loss mid-flight loses at most the record being written
                self._f = open(  # noqa: SIM115
                    self.dir / JOURNAL_NAME, "a", encoding="utf-8", buffering=1
                )
            except OSError as e:
                self._fail(e)

    def _fail(self, e: Exception) -> None:
        if not self._failed:
            log.error("journal: cannot write to %s (%s); keeping it in memory only", self.dir, e)
        self._failed = True
        self._f = None

    def write(self, kind: str, t_s: float, **data: Any) -> dict[str, Any]:
        rec = {"t_s": round(float(t_s), 4), "kind": kind}
        rec.update({k: jsonable(v) for k, v in data.items()})
        self.records.append(rec)
        if len(self.records) > self.keep:
            del self.records[: len(self.records) - self.keep]
        if self._f is not None:
            try:
                self._f.write(json.dumps(rec, allow_nan=False) + "\n")
            except (OSError, ValueError) as e:
                self._fail(e)
        return rec

    def flush(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
            except OSError as e:
                self._fail(e)

    # -- sites, touchdown, overlays -------------------------------------------------------
    def add_sites(self, t_s: float, sites: list[dict[str, Any]], frame: str = "") -> list[int]:
        """Record a site list (dicts with lat_deg, lon_deg, class_name, suitability, risk, rank,
        optional polygon_latlon [[lat, lon], ...]) in the journal and the GeoJSON; returns their
        ids."""
        ids = []
        for s in sites:
            self._site_seq += 1
            sid = self._site_seq
            self._sites[sid] = {"t_s": t_s, **jsonable(s)}
            ids.append(sid)
        if len(self._sites) > 2000:  # bounded: drop the oldest candidates never chosen
            for sid in sorted(self._sites)[: len(self._sites) - 2000]:
                if sid not in self._chosen:
                    del self._sites[sid]
        self.write("sites", t_s, frame=frame,
                   sites=[{"id": i, **self._sites[i]} for i in ids if i in self._sites])
        self._geojson_dirty = True
        if t_s - self._geojson_t_s >= GEOJSON_PERIOD_S:
            self._geojson_t_s = t_s
            self._write_geojson()
        return ids

    def mark_chosen(self, site_id: int) -> None:
        self._chosen.add(site_id)
        self._write_geojson()

    def touchdown(self, t_s: float, lat_deg: float, lon_deg: float, **data: Any) -> None:
        self._touchdown = {"t_s": t_s, "lat_deg": lat_deg, "lon_deg": lon_deg, **jsonable(data)}
        self.write("touchdown", t_s, lat_deg=lat_deg, lon_deg=lon_deg, **data)
        self._write_geojson()

    def save_overlay(self, t_s: float, image_bgr: Any, label: str = "") -> str | None:
        """Write an overlay PNG — a numpy BGR image, or PNG bytes already encoded (off the
        event loop, by the vision worker); returns its path relative to the log dir."""
        if self.dir is None or self._failed or len(self.overlays) >= self.max_overlays:
            return None
        try:
            d = self.dir / OVERLAY_DIR
            d.mkdir(exist_ok=True)
            name = f"{len(self.overlays):04d}.png"
            if isinstance(image_bgr, (bytes, bytearray, memoryview)):
                (d / name).write_bytes(bytes(image_bgr))
            else:
                import cv2

                if not cv2.imwrite(str(d / name), image_bgr):
                    raise OSError(f"cv2.imwrite failed for {d / name}")
        except Exception as e:  # noqa: BLE001 - never raise into the flight logic
            log.warning("journal: overlay not written (%s)", e)
            return None
        rel = f"{OVERLAY_DIR}/{name}"
        self.overlays.append(rel)
        self.write("overlay", t_s, path=rel, label=label)
        return rel

    def geojson(self) -> dict[str, Any]:
        feats: list[dict[str, Any]] = []
        for sid, s in self._sites.items():
            props = {k: v for k, v in s.items() if k not in ("polygon_latlon",)}
            props.update(id=sid, chosen=sid in self._chosen, feature="site")
            feats.append({"type": "Feature", "properties": props,
                          "geometry": {"type": "Point",
                                       "coordinates": [s.get("lon_deg"), s.get("lat_deg")]}})
            poly = s.get("polygon_latlon")
            if poly:
                ring = [[p[1], p[0]] for p in poly]
                if ring[0] != ring[-1]:
                    ring.append(ring[0])
                feats.append({"type": "Feature",
                              "properties": {"id": sid, "feature": "footprint",
                                             "chosen": sid in self._chosen},
                              "geometry": {"type": "Polygon", "coordinates": [ring]}})
        if self._touchdown is not None:
            td = self._touchdown
            feats.append({"type": "Feature",
                          "properties": {**{k: v for k, v in td.items()
                                            if k not in ("lat_deg", "lon_deg")},
                                         "feature": "touchdown"},
                          "geometry": {"type": "Point",
                                       "coordinates": [td["lon_deg"], td["lat_deg"]]}})
        return {"type": "FeatureCollection", "features": feats}

    def _write_geojson(self) -> None:
        self._geojson_dirty = False
        if self.dir is None or self._failed:
            return
        try:
            (self.dir / GEOJSON_NAME).write_text(json.dumps(self.geojson(), allow_nan=False))
        except (OSError, ValueError) as e:
            self._fail(e)

    def close(self) -> None:
        if self._geojson_dirty:
            self._write_geojson()
        self.flush()
        if self._f is not None:
            with contextlib.suppress(OSError):
                self._f.close()
            self._f = None


def read_journal(log_dir: str | Path) -> list[dict[str, Any]]:
    """All records of ``log_dir/journal.jsonl``; a torn last line is skipped."""
    out = []
    p = Path(log_dir) / JOURNAL_NAME
    for line in p.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            log.warning("journal %s: skipped a torn line", p)
    return out


def save_map(world: Any, log_dir: Path, n_c: float, e_c: float, half_m: float,
             m_per_px: float = 0.3) -> None:
    """A north-up crop of the world image (``map.png``) around (n_c, e_c) ± half_m and its
    extent (``map.json``) for the report."""
    import cv2

    n_max, n_min, e_min, e_max = n_c + half_m, n_c - half_m, e_c - half_m, e_c + half_m
    c0, r0 = (float(x) for x in world.ned_to_px(n_max, e_min))
    c1, r1 = (float(x) for x in world.ned_to_px(n_min, e_max))
    x0, x1 = sorted((int(round(c0)), int(round(c1))))
    y0, y1 = sorted((int(round(r0)), int(round(r1))))
    h, w = world.image_bgr.shape[:2]
    cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if cx1 - cx0 < 2 or cy1 - cy0 < 2:
        return
    crop = world.image_bgr[cy0:cy1, cx0:cx1]
    # the extent actually covered after clipping to the world
    n_top, e_left = (float(x) for x in world.px_to_ned(cx0, cy0))
    n_bot, e_right = (float(x) for x in world.px_to_ned(cx1, cy1))
    out_w = max(2, int(round((e_right - e_left) / m_per_px)))
    out_h = max(2, int(round((n_top - n_bot) / m_per_px)))
    cv2.imwrite(str(log_dir / "map.png"), cv2.resize(crop, (out_w, out_h),
                                                     interpolation=cv2.INTER_AREA))

    (log_dir / "map.json").write_text(json.dumps({
        "origin_lat_deg": world.origin_lat_deg, "origin_lon_deg": world.origin_lon_deg,
        "north_max_m": n_top, "north_min_m": n_bot, "east_min_m": e_left,
        "east_max_m": e_right}))
