"""companion.journal: JSONL records, GeoJSON of sites/touchdown, overlays, robustness."""

from __future__ import annotations

import json
import math

import numpy as np

from companion.decision.model import Reposition
from companion.journal import GEOJSON_NAME, Journal, jsonable, read_journal
from companion.statemachine import State
from companion.triggers import Cause, Severity, TriggerEvent


def test_jsonable_converts_dataclasses_enums_nan() -> None:
    ev = TriggerEvent(1.5, Cause.BATTERY, Severity.CRITICAL, "3.40 V/cell")
    assert jsonable(ev) == {"t_s": 1.5, "cause": "battery", "severity": "CRITICAL",
                            "detail": "3.40 V/cell", "type": "TriggerEvent"}
    assert jsonable([math.nan, math.inf, (1, 2), State.LANDED]) == [None, None, [1, 2], "LANDED"]
    assert jsonable(np.array([1.0, 2.0])) == [1.0, 2.0]


def test_journal_lines_and_geojson(tmp_path) -> None:
    j = Journal(tmp_path)
    j.write("state", 0.0, old="MONITORING", new="TRIGGERED")
    j.write("command", 0.2, action=Reposition(-35.0, 149.0, 600.0, "site"))
    ids = j.add_sites(0.1, [
        {"rank": 1, "lat_deg": -35.0, "lon_deg": 149.0, "class_name": "grass",
         "suitability": 0.9, "risk": 0.1,
         "polygon_latlon": [[-35.0, 149.0], [-35.0, 149.00002], [-35.00002, 149.00002]]},
        {"rank": 2, "lat_deg": -35.001, "lon_deg": 149.001, "class_name": "soil",
         "suitability": 0.7, "risk": 0.2},
    ])
    j.mark_chosen(ids[0])
    j.touchdown(30.0, -35.00001, 149.00001, safe=True, class_name="grass")
    j.close()
    recs = read_journal(tmp_path)
    assert [r["kind"] for r in recs] == ["state", "command", "sites", "touchdown"]
    assert recs[1]["action"]["lat_deg"] == -35.0 and recs[1]["action"]["purpose"] == "site"
    assert [s["id"] for s in recs[2]["sites"]] == ids
    gj = json.loads((tmp_path / GEOJSON_NAME).read_text())
    kinds = [(f["properties"]["feature"], f["geometry"]["type"]) for f in gj["features"]]
    assert kinds == [("site", "Point"), ("footprint", "Polygon"), ("site", "Point"),
                     ("touchdown", "Point")]
    assert gj["features"][0]["properties"]["chosen"] is True
    assert gj["features"][2]["properties"]["chosen"] is False
    ring = gj["features"][1]["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1] == [149.0, -35.0]  # closed, lon/lat order
    assert gj["features"][3]["geometry"]["coordinates"] == [149.00001, -35.00001]


def test_overlay_written_and_limited(tmp_path) -> None:
    j = Journal(tmp_path, max_overlays=2)
    img = np.zeros((8, 8, 3), np.uint8)
    paths = [j.save_overlay(float(i), img, "select") for i in range(3)]
    assert paths == ["overlays/0000.png", "overlays/0001.png", None]
    assert (tmp_path / "overlays" / "0001.png").stat().st_size > 0


def test_unwritable_dir_keeps_going_in_memory(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    j = Journal(blocker / "sub")  # cannot create a directory under a file
    rec = j.write("note", 1.0, text="still works")
    assert rec == {"t_s": 1.0, "kind": "note", "text": "still works"}
    assert j.records == [rec]


def test_torn_last_line_skipped(tmp_path) -> None:
    j = Journal(tmp_path)
    j.write("note", 1.0, text="a")
    j.close()
    with open(tmp_path / "journal.jsonl", "a") as f:
        f.write('{"t_s": 2.0, "kin')
    assert [r["text"] for r in read_journal(tmp_path)] == ["a"]
