"""`forcedland demo --json`: a full forced landing in one process, and its report.

Deterministic on simulated time; nothing here depends on how fast this machine is (the
wall-clock trigger → command figure is only checked to be a number; bench/scenarios.py
measures it)."""

from __future__ import annotations

import json
import math
import subprocess
import sys


def test_demo_json_and_report(tmp_path) -> None:
    d = tmp_path / "demo"
    out = subprocess.run([sys.executable, "-m", "companion.cli", "demo", "--json",
                          "--log-dir", str(d)], capture_output=True, text=True, timeout=300)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    for k in ("outcome", "touchdown_lat_deg", "touchdown_lon_deg", "touchdown_class",
              "touchdown_safe", "distance_to_site_m", "trigger_to_first_command_s"):
        assert k in res
    # the demo's world and seed are fixed: a full forced landing on a chosen, safe site
    assert res["outcome"] == "landed", res
    assert out.returncode == (0 if res["ok"] else 1), out.stderr[-2000:]
    assert res["crashed"] is False
    assert math.isfinite(res["touchdown_lat_deg"]) and math.isfinite(res["touchdown_lon_deg"])
    assert isinstance(res["touchdown_safe"], bool) and isinstance(res["touchdown_class"], str)
    html = (d / "report.html").read_text()
    assert "FL: battery critical — forced landing" in html
    assert "<svg" in html
    assert (d / "link.tlog").stat().st_size > 10000
    feats = json.loads((d / "sites.geojson").read_text())["features"]
    assert any(f["properties"].get("feature") == "touchdown" for f in feats)
    # what the spec asks of a landing, on simulated time
    assert res["touchdown_safe"] is True
    assert 0.0 <= res["distance_to_site_m"] <= 1.5
    assert 0.0 <= res["trigger_to_reposition_sim_s"] <= 0.5
    assert res["trigger_to_first_command_s"] >= 0.0
    assert "data:image/jpeg;base64," in html  # the overlays
    assert "FL: landing on site" in html
    chosen = [f for f in feats if f["properties"].get("feature") == "site"
              and f["properties"].get("chosen")]
    assert chosen
