"""``forcedland campaign-report DIR`` → ``DIR/report.html``, one self-contained page.

Safe rate = touchdown on ground-truth-safe ground (≥ 95 % safe classes under the footprint)
over the runs whose scenario should land on a chosen site (``landing``), with the Wilson score
95 % interval (Wilson 1927; Brown, Cai & DasGupta 2001 recommend it over the normal
approximation for small n and rates near 1); the same per scenario, fault, wind bin, failure
height bin and autopilot, with the "ok" rate (the run ended as its scenario expects). Plots are
inline SVG (:mod:`companion.campaign.svg`). The worst runs link to their own ``forcedland
report`` pages (written next to their logs); the failure modes group the runs that were not ok
or not safe by the last decision that led there (last state entered + last STATUSTEXT).
"""

from __future__ import annotations

import html
import json
import logging
import math
from collections import defaultdict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from companion.campaign import results, svg
from companion.config import AppConfig
from companion.report import write_report

log = logging.getLogger(__name__)

Z95 = 1.959963984540054
WIND_BINS_MPS = (0.0, 3.0, 6.0, 9.0, 12.0, math.inf)
AGL_BINS_M = (0.0, 15.0, 25.0, 35.0, 50.0, math.inf)


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n (``(0, 1)`` for n = 0)."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    den = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, c - h), min(1.0, c + h)


def control_cycle_s() -> float:
    return 1.0 / AppConfig().autopilot.control_hz


def wind_mps(r: dict[str, Any]) -> float:
    v = r.get("p_wind_speed_mps")
    return 2.0 if v is None else float(v)  # the scenario suite's breeze


def agl_m(r: dict[str, Any]) -> float:
    from companion.scenarios import SCENARIOS

    v = r.get("p_failure_agl_m")
    if v is not None:
        return float(v)
    spec = SCENARIOS.get(r["scenario"])
    return spec.hover_agl_m if spec else float("nan")


def _bin_label(edges: tuple[float, ...], v: float, unit: str) -> tuple[int, str]:
    for i in range(len(edges) - 1):
        if edges[i] <= v < edges[i + 1]:
            hi = edges[i + 1]
            return i, (f"≥{edges[i]:g}" if math.isinf(hi) else f"{edges[i]:g}–{hi:g}") + unit
    return len(edges), "?"


def headline(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The campaign's numbers (also the bench's): safe rate and interval, ok rate, crashes,
    hangs, commands after a yield, worst yield latency."""
    land = [r for r in rows if r.get("landing") and r.get("status") == "done"]
    k = sum(bool(r.get("safe")) for r in land)
    lo, hi = wilson(k, len(land))
    ok = sum(bool(r.get("ok")) for r in rows)
    ylat = [r["yield_latency_s"] for r in rows if r.get("yield_latency_s") is not None]
    return {
        "runs": len(rows), "landings": len(land), "safe": k,
        "safe_rate": k / len(land) if land else float("nan"), "safe_ci95": (lo, hi),
        "ok": ok, "ok_rate": ok / len(rows) if rows else float("nan"),
        "ok_ci95": wilson(ok, len(rows)),
        "crashes": sum(r.get("status") == "crash" or bool(r.get("crashed")) for r in rows),
        "hangs": sum(r.get("status") == "hang" for r in rows),
        "unsafe_commands": sum(int(r.get("commands_after_yield") or 0) for r in rows),
        "yields": len(ylat), "max_yield_latency_s": max(ylat) if ylat else float("nan"),
        "app_errors": sum(len(r.get("app_errors") or []) for r in rows),
    }


def _group(rows: Iterable[dict[str, Any]], key: Callable[[dict[str, Any]], Any]
           ) -> dict[Any, list[dict[str, Any]]]:
    g: dict[Any, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        g[key(r)].append(r)
    return dict(g)


def _rates(rs: list[dict[str, Any]]) -> tuple[int, int, int, int]:
    land = [r for r in rs if r.get("landing") and r.get("status") == "done"]
    return (sum(bool(r.get("safe")) for r in land), len(land),
            sum(bool(r.get("ok")) for r in rs), len(rs))


def _pct(k: int, n: int) -> str:
    if n == 0:
        return "–"
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.1f} % <small>[{100 * lo:.1f}, {100 * hi:.1f}]</small>"


def _table(title: str, groups: dict[Any, list[dict[str, Any]]],
           label: Callable[[Any], str] = str) -> str:
    rows = []
    for key in sorted(groups, key=lambda k: (str(type(k)), k)):
        rs = groups[key]
        k, n, ok, m = _rates(rs)
        crash = sum(r.get("status") != "done" or bool(r.get("crashed")) for r in rs)
        rows.append(f"<tr><td>{html.escape(label(key))}</td><td>{len(rs)}</td>"
                    f"<td>{_pct(k, n)}</td><td>{_pct(ok, m)}</td><td>{crash}</td></tr>")
    return (f"<h3>{html.escape(title)}</h3><table><tr><th></th><th>runs</th>"
            "<th>safe rate [95 % CI]</th><th>ok rate [95 % CI]</th><th>crash/hang</th></tr>"
            + "".join(rows) + "</table>")


def _badness(r: dict[str, Any]) -> tuple[Any, ...]:
    """Sort key, worst first: crashed/hung, not ok, unsafe landing, low safe fraction, far."""
    bad_status = r.get("status") != "done" or bool(r.get("crashed"))
    sf = r.get("safe_fraction")
    d = r.get("distance_to_site_m")
    return (not bad_status, bool(r.get("ok")),
            not (r.get("landing") and r.get("safe") is False),
            1.0 if sf is None else float(sf), -(d or 0.0))


def _run_report(r: dict[str, Any], campaign_dir: Path) -> str | None:
    """Write the run's own ``forcedland report`` page; its path relative to the campaign."""
    d = Path(r.get("log_dir") or "")
    if not d.is_absolute():
        d = campaign_dir / d
    if not (d / "journal.jsonl").exists():
        d = campaign_dir / results.RUNS_DIR / r["run_id"]
        if not (d / "journal.jsonl").exists():
            return None
    try:
        page = write_report(d)
    except Exception:  # noqa: BLE001 - a broken run log must not stop the campaign report
        log.exception("report of run %s failed", r["run_id"])
        return None
    try:
        return str(Path(page).resolve().relative_to(campaign_dir.resolve()))
    except ValueError:
        return Path(page).resolve().as_uri()


def build_campaign_report(campaign_dir: str | Path, worst: int = 10) -> str:
    """The HTML text of the report of ``campaign_dir``."""
    d = Path(campaign_dir)
    rows = results.read_rows(d)
    if not rows:
        raise FileNotFoundError(f"{d}: no campaign results (expected {d / results.RESULTS_DIR}"
                                "/part-*.parquet)")
    meta: dict[str, Any] = {}
    if (d / "campaign.json").exists():
        meta = json.loads((d / "campaign.json").read_text())
    name = meta.get("name", d.name)
    h = headline(rows)
    cyc = control_cycle_s()
    lo, hi = h["safe_ci95"]
    ylat_ok = not h["yields"] or h["max_yield_latency_s"] <= cyc + 1e-6
    checks = [
        ("never a crash", h["crashes"] == 0, f"{h['crashes']} crashed, {h['hangs']} hung"),
        ("never a command after a yield", h["unsafe_commands"] == 0,
         f"{h['unsafe_commands']} commands after a yield"),
        (f"yields within one control cycle ({cyc:g} s)", ylat_ok,
         f"{h['yields']} yields, max {h['max_yield_latency_s']:.3f} s" if h["yields"]
         else "no yield in this campaign"),
        ("every run ended as its scenario expects", h["ok"] == h["runs"],
         f"{h['ok']}/{h['runs']} ok"),
    ]
    check_html = "".join(
        f'<li class="{"pass" if ok else "fail"}">{"✔" if ok else "✘"} {html.escape(t)} — '
        f'{html.escape(detail)}</li>' for t, ok, detail in checks)

    done = [r for r in rows if r.get("status") == "done"]
    land = [r for r in done if r.get("landing")]

    def rate_bins(edges: tuple[float, ...], val: Callable[[dict[str, Any]], float],
                  unit: str) -> list[tuple[str, int, int, float, float]]:
        g: dict[tuple[int, str], list[dict[str, Any]]] = _group(
            land, lambda r: _bin_label(edges, val(r), unit))
        out = []
        for key in sorted(g):
            k = sum(bool(r.get("safe")) for r in g[key])
            n = len(g[key])
            out.append((key[1], k, n, *wilson(k, n)))
        return out

    plots = [
        svg.rate_plot("safe_vs_wind", "Safe rate vs mean wind", "mean wind (m/s)",
                      rate_bins(WIND_BINS_MPS, wind_mps, "")),
        svg.rate_plot("safe_vs_agl", "Safe rate vs failure height", "height at failure (m)",
                      rate_bins(AGL_BINS_M, agl_m, "")),
        svg.histogram("touchdown_error", "Touchdown distance to the chosen site",
                      "distance (m)", [r["distance_to_site_m"] for r in done
                                       if r.get("distance_to_site_m") is not None]),
        svg.cdf("latency_cdf", "Latency CDF", "seconds (simulated)", {
            "trigger → first command": [r["trigger_to_first_command_s"] for r in done
                                        if r.get("trigger_to_first_command_s") is not None],
            "pilot change → yield": [r["yield_latency_s"] for r in done
                                     if r.get("yield_latency_s") is not None]}),
    ]

    tables = "".join([
        _table("Per scenario", _group(rows, lambda r: r["scenario"])),
        _table("Per fault (scenario + combined faults)", _group(rows, lambda r: r["fault"])),
        _table("Per wind bin (mean wind, m/s)",
               _group(rows, lambda r: _bin_label(WIND_BINS_MPS, wind_mps(r), " m/s")),
               lambda k: k[1]),
        _table("Per failure height bin (m AGL)",
               _group(rows, lambda r: _bin_label(AGL_BINS_M, agl_m(r), " m")),
               lambda k: k[1]),
        _table("Per autopilot", _group(rows, lambda r: r["autopilot"])),
        _table("Per world", _group(rows, lambda r: r.get("p_world") or "procedural")),
    ])

    # worst runs, each with its own report page
    worst_rows = sorted(rows, key=_badness)[:worst]
    wr = []
    for r in worst_rows:
        link = _run_report(r, d)
        rid = html.escape(r["run_id"])
        cell = f'<a href="{html.escape(link)}">{rid}</a>' if link else rid
        params = ", ".join(f"{k[2:]}={_short(v)}" for k, v in sorted(r.items())
                           if k.startswith("p_") and v not in (None, [], 0.0))
        wr.append(f"<tr><td>{cell}</td><td>{html.escape(r['fault'])}</td>"
                  f"<td>{html.escape(r['autopilot'])}</td><td>{r['seed']}</td>"
                  f"<td>{html.escape(str(r.get('status')))}/{html.escape(str(r.get('outcome')))}"
                  f"</td><td>{_fmt(r.get('safe_fraction'))}</td>"
                  f"<td>{_fmt(r.get('distance_to_site_m'))}</td>"
                  f"<td>{html.escape(str(r.get('last_decision') or ''))}</td>"
                  f"<td><small>{html.escape(params)}</small></td></tr>")

    # failure modes: not ok or not safe, by the last decision
    bad = [r for r in rows if not r.get("ok") or (r.get("landing") and r.get("safe") is False)
           or r.get("status") != "done"]
    modes = _group(bad, lambda r: (r.get("status") if r.get("status") != "done"
                                   else r.get("last_decision") or "(no decision)"))
    fm = []
    for key, rs in sorted(modes.items(), key=lambda kv: -len(kv[1])):
        scen = sorted({r["fault"] for r in rs})
        ex = ", ".join(html.escape(r["run_id"]) for r in rs[:5])
        tb = next((r.get("traceback") for r in rs if r.get("traceback")), "")
        tbh = (f"<details><summary>traceback</summary><pre>{html.escape(tb[-3000:])}</pre>"
               "</details>") if tb else ""
        fm.append(f"<tr><td>{html.escape(str(key))}</td><td>{len(rs)}</td>"
                  f"<td>{html.escape(', '.join(scen))}</td><td>{ex}{tbh}</td></tr>")

    wall = sum(float(r.get("wall_s") or 0.0) for r in rows)
    sim = sum(float(r.get("sim_s") or 0.0) for r in rows)
    return _PAGE.format(
        name=html.escape(name), desc=html.escape(meta.get("description", "")),
        n=h["runs"], safe=_pct(h["safe"], h["landings"]),
        ok=_pct(h["ok"], h["runs"]), lo=100 * lo, hi=100 * hi, checks=check_html,
        crashes=h["crashes"], hangs=h["hangs"], wall_h=wall / 3600.0, sim_h=sim / 3600.0,
        plots="".join(f'<div class="fig">{p}</div>' for p in plots), tables=tables,
        worst="".join(wr), modes="".join(fm) or "<tr><td colspan=4>none</td></tr>")


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, list):
        return "+".join(map(str, v))
    return str(v)


def _fmt(v: Any) -> str:
    return "–" if v is None else f"{float(v):.2f}"


def write_campaign_report(campaign_dir: str | Path, out: str | Path | None = None,
                          worst: int = 10) -> Path:
    d = Path(campaign_dir)
    path = Path(out) if out else d / "report.html"
    path.write_text(build_campaign_report(d, worst), encoding="utf-8")
    return path


_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>forcedland campaign {name}</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1100px; }}
table {{ border-collapse: collapse; margin: 0.5em 0 1.2em; font-size: 13px; }}
td, th {{ border: 1px solid #ccc; padding: 3px 7px; text-align: left; vertical-align: top; }}
th {{ background: #f2f2f2; }}
.big {{ font-size: 22px; }}
.fig {{ display: inline-block; margin: 6px; border: 1px solid #ddd; }}
li.pass {{ color: #1a7f37; }} li.fail {{ color: #c62828; font-weight: bold; }}
pre {{ font-size: 11px; white-space: pre-wrap; }}
</style></head><body>
<h1>Campaign {name}</h1>
<p>{desc}</p>
<p class="big">Safe rate {safe}</p>
<p>95 % Wilson interval of the safe rate: [{lo:.1f} %, {hi:.1f} %]. Runs ending as their
scenario expects: {ok}. {n} runs, {crashes} crashed, {hangs} hung; {wall_h:.2f} h of wall-clock
compute for {sim_h:.2f} h of simulated flight.</p>
<h2>Reliability claims</h2><ul>{checks}</ul>
<h2>Plots</h2>{plots}
<h2>Breakdown</h2>{tables}
<h2>Worst runs</h2>
<table><tr><th>run (its report)</th><th>fault</th><th>autopilot</th><th>seed</th>
<th>status/outcome</th><th>safe fraction</th><th>to site (m)</th><th>last decision</th>
<th>parameters</th></tr>{worst}</table>
<h2>Failure modes (by last decision)</h2>
<table><tr><th>last decision</th><th>runs</th><th>faults</th><th>examples</th></tr>{modes}
</table>
</body></html>
"""
