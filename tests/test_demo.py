"""`forcedland demo --json`: a full forced landing in one process, and its report."""

from __future__ import annotations

import json
import math
import subprocess
import sys


def test_demo_json_and_report(tmp_path) -> None:
    d = tmp_path / "demo"
    out = subprocess.run([sys.executable, "-m", "companion.cli", "demo", "--json",
                          "--log-dir", str(d)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    for k in ("outcome", "touchdown_lat_deg", "touchdown_lon_deg", "touchdown_class",
              "touchdown_safe", "distance_to_site_m", "trigger_to_first_command_s"):
        assert k in res
    assert res["outcome"] == "landed"
    assert res["touchdown_safe"] is True and res["touchdown_class"] in ("grass", "bare_soil")
    assert 0.0 <= res["distance_to_site_m"] <= 1.5
    assert 0.0 <= res["trigger_to_first_command_s"] <= 0.5
    assert math.isfinite(res["touchdown_lat_deg"]) and math.isfinite(res["touchdown_lon_deg"])
    html = (d / "report.html").read_text()
    assert "FL: battery critical — forced landing" in html
    assert "<svg" in html and "data:image/jpeg;base64," in html
    assert "FL: landing on site 1" in html or "FL: landing on site" in html
    assert (d / "link.tlog").stat().st_size > 10000
    assert json.loads((d / "sites.geojson").read_text())["features"]
