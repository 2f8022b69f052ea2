"""``forcedland report LOGDIR`` → one self-contained HTML page (no external files or scripts).

Reads the log directory written by the app (``journal.jsonl``, ``sites.geojson``,
``overlays/*.png``) and, when present, ``map.png`` + ``map.json`` (a north-up crop of the
world the demo flew over, with its extent in metres about ``origin``). The page has: the
outcome, the trajectory (the vehicle's estimate and, in simulation, the truth) over the map
with the candidate sites, the chosen site and the touchdown as an inline SVG, the site list,
the overlays (embedded base64 PNG) and the decision timeline.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import pymap3d

from companion.journal import GEOJSON_NAME, read_journal
from companion.report_glide import glide_layers

_TIMELINE_KINDS = ("trigger", "state", "status", "command", "ack", "mode", "verify", "yield",
                   "camera", "link", "error", "operator", "controllability", "touchdown",
                   "suppressed", "note", "drift", "glide_switch", "glide_mission")


def _ne(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, lat0, lon0, 0.0)
    return float(n), float(e)


def _b64(path: Path) -> str:
    return base64.b64encode(path.read_bytes()).decode("ascii")


def _jpeg_b64(path: Path, width: int = 640) -> tuple[str, str]:
    """(mime, base64) of an image file re-encoded as a ≤ ``width`` px JPEG (small pages)."""
    try:
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is not None:
            if img.shape[1] > width:
                h = int(round(img.shape[0] * width / img.shape[1]))
                img = cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
            if ok:
                return "image/jpeg", base64.b64encode(buf.tobytes()).decode("ascii")
    except Exception:  # noqa: BLE001 - fall back to the original bytes
        pass
    return "image/png", _b64(path)


def _esc(x: Any) -> str:
    return html.escape(str(x))


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 1000 else f"{v:.1f}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items() if k != "type")
    return str(v)


def build_report(log_dir: str | Path) -> str:
    """The HTML text of the report for ``log_dir``."""
    d = Path(log_dir)
    recs = read_journal(d)
    # only the last run in the file (a restarted app appends)
    starts = [i for i, r in enumerate(recs) if r.get("kind") == "start"]
    if starts:
        recs = recs[starts[-1]:]
    gj: dict[str, Any] = {"features": []}
    if (d / GEOJSON_NAME).exists():
        gj = json.loads((d / GEOJSON_NAME).read_text())
    track = [r for r in recs if r.get("kind") == "track"]
    scen = next((r["result"] for r in reversed(recs) if r.get("kind") == "scenario"), None)
    touch = next((r for r in reversed(recs) if r.get("kind") == "touchdown"), None)
    t0 = recs[0]["t_s"] if recs else 0.0

    # ---- origin and map
    meta: dict[str, Any] | None = None
    if (d / "map.json").exists() and (d / "map.png").exists():
        meta = json.loads((d / "map.json").read_text())
    if meta is not None:
        lat0, lon0 = meta["origin_lat_deg"], meta["origin_lon_deg"]
    elif track:
        lat0, lon0 = track[0]["lat_deg"], track[0]["lon_deg"]
    else:
        lat0, lon0 = 0.0, 0.0

    est = [_ne(r["lat_deg"], r["lon_deg"], lat0, lon0) for r in track]
    tru = [_ne(r["truth"]["lat_deg"], r["truth"]["lon_deg"], lat0, lon0) for r in track
           if isinstance(r.get("truth"), dict)]
    sites = [f for f in gj.get("features", []) if f["properties"].get("feature") == "site"]
    polys = [f for f in gj.get("features", []) if f["properties"].get("feature") == "footprint"]
    pts = est + tru + [_ne(f["geometry"]["coordinates"][1], f["geometry"]["coordinates"][0],
                           lat0, lon0) for f in sites]
    if touch is not None:
        pts.append(_ne(touch["lat_deg"], touch["lon_deg"], lat0, lon0))
    glide = glide_layers(recs, lat0, lon0)  # fixed-wing: footprint, planned path, aim
    pts += glide.points
    svg = _svg(pts, est, tru, sites, polys, touch, meta, d, lat0, lon0, glide.svg)

    # ---- timeline
    rows = []
    for r in recs:
        k = r.get("kind")
        if k not in _TIMELINE_KINDS:
            continue
        body = {x: v for x, v in r.items() if x not in ("t_s", "kind")}
        if k == "state":
            text = f"{body.get('old')} → {body.get('new')}"
        elif k == "status":
            text = body.get("text", "")
        elif k == "command":
            a = dict(body.get("action", {}))
            text = f"{body.get('cmd')}: " + _fmt({x: v for x, v in a.items() if x != "action"})
        else:
            text = _fmt(body)
        rows.append(f"<tr class='k-{_esc(k)}'><td>{r['t_s'] - t0:8.2f}</td><td>{_esc(k)}</td>"
                    f"<td>{_esc(text)}</td></tr>")

    # ---- sites table (the selections that chose a site come first)
    chosen = [f for f in sites if f["properties"].get("chosen")]
    srows = []
    for f in (chosen + [f for f in sites if not f["properties"].get("chosen")])[:40]:
        p = f["properties"]
        srows.append("<tr>" + "".join(f"<td>{_esc(_fmt(p.get(k, '')))}</td>" for k in (
            "id", "rank", "class_name", "suitability", "risk", "distance_m", "reachable",
            "purpose", "chosen")) + "</tr>")

    # ---- overlays
    ov = sorted((d / "overlays").glob("*.png")) if (d / "overlays").is_dir() else []
    if len(ov) > 16:
        step = len(ov) / 16
        ov = [ov[int(i * step)] for i in range(16)]
    labels = {r.get("path"): r for r in recs if r.get("kind") == "overlay"}
    imgs = []
    for p in ov:
        lab = labels.get(f"overlays/{p.name}", {})
        cap = f"{p.name} — {lab.get('label', '')} at t={lab.get('t_s', t0) - t0:.1f} s"
        mime, data = _jpeg_b64(p)
        imgs.append(f"<figure><img alt='{_esc(p.name)}' src='data:{mime};base64,{data}'>"
                    f"<figcaption>{_esc(cap)}</figcaption></figure>")

    # ---- summary
    summ = []
    if scen:
        for k in ("name", "autopilot", "seed", "outcome", "ok", "trigger", "touchdown_class",
                  "touchdown_safe", "touchdown_safe_fraction", "distance_to_site_m",
                  "trigger_to_reposition_s", "trigger_to_first_command_s", "crashed",
                  "task_errors", "sim_s", "wall_s"):
            if k in scen:
                summ.append(f"<tr><th>{_esc(k)}</th><td>{_esc(_fmt(scen[k]))}</td></tr>")
        for k, v in (scen.get("glide") or {}).items():  # fixed-wing touchdown figures
            summ.append(f"<tr><th>{_esc(k)}</th><td>{_esc(_fmt(v))}</td></tr>")
    if touch is not None:
        summ.append(f"<tr><th>touchdown (estimate)</th><td>{touch['lat_deg']:.7f}, "
                    f"{touch['lon_deg']:.7f}</td></tr>")
        if touch.get("distance_to_site_m") is not None:
            summ.append(f"<tr><th>distance to site</th><td>{touch['distance_to_site_m']:.2f} m"
                        f"</td></tr>")
    final = next((r for r in reversed(recs) if r.get("kind") == "state"), None)
    if final:
        summ.append(f"<tr><th>final state</th><td>{_esc(final.get('new'))}</td></tr>")
    texts = [r["text"] for r in recs if r.get("kind") == "status"]

    return _PAGE.format(
        title=_esc(f"forcedland report — {d.name}"),
        summary="\n".join(summ),
        texts="".join(f"<li>{_esc(t)}</li>" for t in texts),
        svg=svg,
        sites="\n".join(srows),
        overlays="\n".join(imgs) or "<p>(no overlays)</p>",
        timeline="\n".join(rows),
        n_records=len(recs),
    )


def _svg(pts: list[tuple[float, float]], est: list[tuple[float, float]],
         tru: list[tuple[float, float]], sites: list[dict[str, Any]],
         polys: list[dict[str, Any]], touch: dict[str, Any] | None, meta: dict[str, Any] | None,
         d: Path, lat0: float, lon0: float,
         extra: Any = None) -> str:
    """Inline SVG in local metres (east → x, north → up)."""
    if not pts:
        return "<p>(no trajectory recorded)</p>"
    ns = [p[0] for p in pts]
    es = [p[1] for p in pts]
    pad = 15.0
    n_lo, n_hi, e_lo, e_hi = min(ns) - pad, max(ns) + pad, min(es) - pad, max(es) + pad
    span = max(n_hi - n_lo, e_hi - e_lo, 20.0)
    nc, ec = (n_lo + n_hi) / 2, (e_lo + e_hi) / 2
    n_lo, n_hi, e_lo, e_hi = nc - span / 2, nc + span / 2, ec - span / 2, ec + span / 2
    size = 720.0
    k = size / span

    def xy(n: float, e: float) -> tuple[float, float]:
        return (e - e_lo) * k, (n_hi - n) * k

    out = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{size:.0f}' height='{size:.0f}' "
           f"viewBox='0 0 {size:.0f} {size:.0f}' class='map'>",
           f"<rect width='{size:.0f}' height='{size:.0f}' fill='#ddd'/>"]
    if meta is not None:
        # map.json extent: north_m/east_m of the crop's top-left and bottom-right corners
        x0, y0 = xy(meta["north_max_m"], meta["east_min_m"])
        x1, y1 = xy(meta["north_min_m"], meta["east_max_m"])
        mime, data = _jpeg_b64(d / "map.png", 900)
        out.append(f"<image x='{x0:.1f}' y='{y0:.1f}' width='{x1 - x0:.1f}' "
                   f"height='{y1 - y0:.1f}' preserveAspectRatio='none' "
                   f"href='data:{mime};base64,{data}'/>")
    for f in polys:
        ring = f["geometry"]["coordinates"][0]
        pp = " ".join("{:.1f},{:.1f}".format(*xy(*_ne(c[1], c[0], lat0, lon0))) for c in ring)
        col = "#00e" if f["properties"].get("chosen") else "#fc0"
        out.append(f"<polygon points='{pp}' fill='none' stroke='{col}' stroke-width='1.5'/>")
    for f in sites:
        c = f["geometry"]["coordinates"]
        x, y = xy(*_ne(c[1], c[0], lat0, lon0))
        p = f["properties"]
        chosen = p.get("chosen")
        out.append(f"<circle cx='{x:.1f}' cy='{y:.1f}' r='{5 if chosen else 3}' "
                   f"fill='{'#00f' if chosen else '#fa0'}' stroke='#000' stroke-width='0.5'>"
                   f"<title>site {p.get('rank')} {p.get('class_name')} "
                   f"suit {p.get('suitability', 0):.2f}</title></circle>")
    for line, col, name in ((est, "#c00", "estimate"), (tru, "#0a0", "truth")):
        if len(line) > 1:
            pp = " ".join("{:.1f},{:.1f}".format(*xy(n, e)) for n, e in line)
            out.append(f"<polyline points='{pp}' fill='none' stroke='{col}' stroke-width='2'>"
                       f"<title>trajectory ({name})</title></polyline>")
    if extra is not None:
        out.extend(extra(xy))
    if touch is not None:
        x, y = xy(*_ne(touch["lat_deg"], touch["lon_deg"], lat0, lon0))
        out.append(f"<g><line x1='{x - 8:.1f}' y1='{y - 8:.1f}' x2='{x + 8:.1f}' y2='{y + 8:.1f}' "
                   f"stroke='#f0f' stroke-width='3'/><line x1='{x - 8:.1f}' y1='{y + 8:.1f}' "
                   f"x2='{x + 8:.1f}' y2='{y - 8:.1f}' stroke='#f0f' stroke-width='3'/>"
                   f"<title>touchdown</title></g>")
    # scale bar
    bar = 10.0 ** math.floor(math.log10(span / 4))
    out.append(f"<line x1='20' y1='{size - 20:.0f}' x2='{20 + bar * k:.1f}' y2='{size - 20:.0f}' "
               f"stroke='#000' stroke-width='3'/><text x='20' y='{size - 26:.0f}' "
               f"font-size='12'>{bar:g} m</text>")
    out.append("</svg>")
    return "\n".join(out)


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; color: #222; }}
table {{ border-collapse: collapse; font-size: 13px; }}
td, th {{ border: 1px solid #ccc; padding: 2px 6px; text-align: left; vertical-align: top; }}
figure {{ display: inline-block; margin: 4px; }} figure img {{ width: 420px; }}
figcaption {{ font-size: 12px; }}
tr.k-trigger td {{ background: #fee; }} tr.k-state td {{ background: #eef; }}
tr.k-status td {{ background: #efe; }} tr.k-error td {{ background: #fcc; }}
.legend span {{ margin-right: 1.5em; }}
</style></head><body>
<h1>{title}</h1>
<h2>Outcome</h2><table id="summary">{summary}</table>
<h2>What the GCS was told</h2><ol id="statustexts">{texts}</ol>
<h2>Trajectory, sites and touchdown</h2>
<p class="legend"><span style="color:#c00">— vehicle estimate</span>
<span style="color:#0a0">— truth (simulation)</span><span style="color:#00f">● chosen site</span>
<span style="color:#fa0">● candidate site</span><span style="color:#f0f">✕ touchdown</span></p>
<div id="trajectory">{svg}</div>
<h2>Sites</h2>
<table id="sites"><tr><th>id</th><th>rank</th><th>class</th><th>suitability</th><th>risk</th>
<th>distance m</th><th>reachable</th><th>purpose</th><th>chosen</th></tr>{sites}</table>
<h2>Selections (overlays)</h2><div id="overlays">{overlays}</div>
<h2>Timeline</h2>
<table id="timeline"><tr><th>t (s)</th><th>kind</th><th>what</th></tr>{timeline}</table>
<p><small>{n_records} journal records.</small></p>
</body></html>
"""


def write_report(log_dir: str | Path, out: str | Path | None = None) -> Path:
    """Write the report (default ``LOGDIR/report.html``); returns its path."""
    d = Path(log_dir)
    if not (d / "journal.jsonl").exists():
        raise FileNotFoundError(f"{d}: no journal.jsonl — not a forcedland log directory")
    path = Path(out) if out else d / "report.html"
    path.write_text(build_report(d), encoding="utf-8")
    return path
