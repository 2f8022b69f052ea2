"""The fixed-wing glide in the report (issue 17): the glide footprint, the planned paths, the
strips, the aim point with the landing heading, from the journal's ``glide_plan`` and
``glide_mission`` records; the flown path is the report's own track."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pymap3d

XY = Callable[[float, float], tuple[float, float]]


def _ne(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, lat0, lon0, 0.0)
    return float(n), float(e)


@dataclass
class GlideLayers:
    """What to draw, in local NE metres about (lat0, lon0)."""

    footprints: list[list[tuple[float, float]]] = field(default_factory=list)
    paths: list[list[tuple[float, float]]] = field(default_factory=list)
    strips: list[tuple[float, float]] = field(default_factory=list)
    aim: tuple[float, float] | None = None
    heading_deg: float | None = None
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def points(self) -> list[tuple[float, float]]:
        """Points the map must show (the first footprint is the widest: left out, it would
        shrink the flight to a dot; its vertices are clipped by the SVG)."""
        pts = [p for path in self.paths for p in path] + self.strips
        return pts + ([self.aim] if self.aim else [])

    def svg(self, xy: XY) -> list[str]:
        out: list[str] = []
        for i, fp in enumerate(self.footprints):
            last = i == len(self.footprints) - 1
            pp = " ".join("{:.1f},{:.1f}".format(*xy(n, e)) for n, e in fp)
            out.append(f"<polygon points='{pp}' fill='{'#0af' if last else 'none'}' "
                       f"fill-opacity='0.08' stroke='#0af' stroke-width='{1.5 if last else 0.5}' "
                       f"stroke-dasharray='4 3'><title>glide footprint {i + 1}</title></polygon>")
        for i, path in enumerate(self.paths):
            last = i == len(self.paths) - 1
            pp = " ".join("{:.1f},{:.1f}".format(*xy(n, e)) for n, e in path)
            out.append(f"<polyline points='{pp}' fill='none' stroke='#00c' "
                       f"stroke-width='{2 if last else 0.7}' stroke-dasharray='6 3'>"
                       f"<title>planned path {i + 1}</title></polyline>")
        for n, e in self.strips:
            x, y = xy(n, e)
            out.append(f"<rect x='{x - 3:.1f}' y='{y - 3:.1f}' width='6' height='6' "
                       f"fill='#0c0' stroke='#000' stroke-width='0.5'><title>strip</title></rect>")
        if self.aim is not None:
            x, y = xy(*self.aim)
            out.append(f"<circle cx='{x:.1f}' cy='{y:.1f}' r='6' fill='none' stroke='#00c' "
                       f"stroke-width='2'><title>aim point, landing heading "
                       f"{self.heading_deg or 0:.0f} deg</title></circle>")
        return out


def glide_layers(recs: list[dict[str, Any]], lat0: float, lon0: float) -> GlideLayers:
    g = GlideLayers()
    plans = [r for r in recs if r.get("kind") == "glide_plan"]
    for r in plans:
        if r.get("footprint_latlon"):
            g.footprints.append([_ne(la, lo, lat0, lon0) for la, lo in r["footprint_latlon"]])
        if r.get("path_latlon"):
            g.paths.append([_ne(la, lo, lat0, lon0) for la, lo in r["path_latlon"]])
    g.footprints = g.footprints[:1] + g.footprints[-1:] if len(g.footprints) > 2 else g.footprints
    if plans:
        g.strips = [_ne(s["centre"][0], s["centre"][1], lat0, lon0)
                    for s in plans[-1].get("strips", [])]
    mission = [r for r in recs if r.get("kind") == "glide_mission" and r.get("ok")]
    if mission and mission[-1].get("aim_latlon"):
        a = mission[-1]["aim_latlon"]
        g.aim = _ne(a[0], a[1], lat0, lon0)
        g.heading_deg = mission[-1].get("heading_deg")
        g.summary = {"glide plans": len(plans), "missions uploaded": len(mission),
                     "landing heading deg": g.heading_deg}
    return g
