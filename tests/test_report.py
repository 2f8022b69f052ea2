"""companion.report: a hand-built log directory → one self-contained HTML page."""

from __future__ import annotations

import json
from html.parser import HTMLParser

import numpy as np
import pytest

from companion.journal import Journal
from companion.report import build_report, write_report


class _Collect(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: dict[str, int] = {}
        self.srcs: list[str] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags[tag] = self.tags.get(tag, 0) + 1
        for k, v in attrs:
            if k in ("src", "href") and v:
                self.srcs.append(v)

    def handle_data(self, data):
        self.text.append(data)


def _logdir(tmp_path):
    import cv2

    j = Journal(tmp_path)
    lat0, lon0 = -35.36, 149.16
    j.write("start", 0.0)
    for i in range(10):
        j.write("track", float(i), lat_deg=lat0 + i * 1e-5, lon_deg=lon0, alt_rel_m=30.0,
                mode="GUIDED", state="REPOSITIONING",
                truth={"lat_deg": lat0 + i * 1e-5 + 1e-6, "lon_deg": lon0})
    j.write("trigger", 1.0, cause="battery", severity="CRITICAL", detail="3.40 V/cell")
    j.write("state", 1.0, old="MONITORING", new="TRIGGERED")
    j.write("status", 1.0, text="FL: battery critical — forced landing", severity=2)
    ids = j.add_sites(1.1, [{"rank": 1, "lat_deg": lat0 + 1e-4, "lon_deg": lon0,
                             "class_name": "grass", "suitability": 0.9, "risk": 0.1,
                             "distance_m": 11.0, "reachable": True, "purpose": "select",
                             "polygon_latlon": [[lat0 + 1e-4, lon0], [lat0 + 1.1e-4, lon0],
                                                [lat0 + 1.1e-4, lon0 + 1e-5]]}])
    j.mark_chosen(ids[0])
    j.write("command", 1.1, cmd="reposition", action={"action": "Reposition",
                                                      "lat_deg": lat0 + 1e-4, "lon_deg": lon0})
    j.save_overlay(1.1, np.full((90, 160, 3), 128, np.uint8), "select")
    j.touchdown(9.0, lat0 + 1e-4, lon0, distance_to_site_m=0.3)
    j.write("state", 9.0, old="DESCENDING", new="LANDED")
    j.close()
    cv2.imwrite(str(tmp_path / "map.png"), np.zeros((50, 50, 3), np.uint8))
    (tmp_path / "map.json").write_text(json.dumps({
        "origin_lat_deg": lat0, "origin_lon_deg": lon0, "north_max_m": 40.0,
        "north_min_m": -10.0, "east_min_m": -25.0, "east_max_m": 25.0}))
    return tmp_path


def test_report_is_self_contained_and_complete(tmp_path) -> None:
    d = _logdir(tmp_path)
    path = write_report(d)
    text = path.read_text()
    p = _Collect()
    p.feed(text)
    assert p.tags.get("svg") == 1 and p.tags.get("polyline") == 2  # estimate + truth
    assert p.tags.get("image") == 1  # the map under the trajectory
    assert p.tags.get("polygon") == 1  # the chosen footprint
    assert p.tags.get("circle") == 1  # one site
    # every image is embedded: no external reference at all
    assert p.srcs and all(s.startswith("data:image/") for s in p.srcs)
    assert p.tags.get("figure") == 1  # the overlay
    body = "".join(p.text)
    assert "FL: battery critical — forced landing" in body
    assert "MONITORING → TRIGGERED" in body and "DESCENDING → LANDED" in body
    assert "0.30 m" in body  # distance to site
    assert "<script" not in text and "http://" not in text.replace("http://www.w3.org", "")


def test_report_without_map_or_overlays(tmp_path) -> None:
    j = Journal(tmp_path)
    j.write("start", 0.0)
    j.write("state", 1.0, old="MONITORING", new="YIELDED")
    j.close()
    html = build_report(tmp_path)
    assert "(no trajectory recorded)" in html and "(no overlays)" in html


def test_report_refuses_non_log_dir(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="journal.jsonl"):
        write_report(tmp_path)
