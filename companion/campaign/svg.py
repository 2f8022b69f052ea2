"""Small inline-SVG plots for the campaign report (no plotting library): rate with 95 %
intervals per bin, histogram, empirical CDF. Every data mark carries ``class="pt"`` (a point
or a bar) so a reader — or a test — can count what was drawn."""

from __future__ import annotations

import html
import math
from collections.abc import Sequence

W, H = 460, 260
_L, _R, _T, _B = 52, 14, 28, 44  # margins
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    t0 = math.ceil(lo / step - 1e-9) * step
    out = []
    t = t0
    while t <= hi + 1e-9 * step:
        out.append(round(t, 10))
        t += step
    return out


class _Axes:
    def __init__(self, x0: float, x1: float, y0: float, y1: float) -> None:
        if x1 <= x0:
            x0, x1 = x0 - 0.5, x0 + 0.5
        if y1 <= y0:
            y0, y1 = y0 - 0.5, y0 + 0.5
        self.x0, self.x1, self.y0, self.y1 = x0, x1, y0, y1

    def x(self, v: float) -> float:
        return _L + (v - self.x0) / (self.x1 - self.x0) * (W - _L - _R)

    def y(self, v: float) -> float:
        return H - _B - (v - self.y0) / (self.y1 - self.y0) * (H - _T - _B)

    def frame(self, title: str, xlabel: str, ylabel: str, xticks: Sequence[float] | None = None,
              xticklabels: Sequence[str] | None = None, yfmt: str = "{:g}") -> list[str]:
        out = [f'<rect x="0" y="0" width="{W}" height="{H}" fill="#fff"/>',
               f'<text x="{W / 2:.0f}" y="16" text-anchor="middle" font-size="13" '
               f'font-weight="bold">{html.escape(title)}</text>',
               f'<line x1="{_L}" y1="{H - _B}" x2="{W - _R}" y2="{H - _B}" stroke="#333"/>',
               f'<line x1="{_L}" y1="{_T}" x2="{_L}" y2="{H - _B}" stroke="#333"/>',
               f'<text x="{(W + _L) / 2:.0f}" y="{H - 8}" text-anchor="middle" '
               f'font-size="11">{html.escape(xlabel)}</text>',
               f'<text x="12" y="{(H - _B + _T) / 2:.0f}" text-anchor="middle" font-size="11" '
               f'transform="rotate(-90 12 {(H - _B + _T) / 2:.0f})">{html.escape(ylabel)}'
               '</text>']
        for t in _nice_ticks(self.y0, self.y1):
            yy = self.y(t)
            out.append(f'<line x1="{_L - 4}" y1="{yy:.1f}" x2="{W - _R}" y2="{yy:.1f}" '
                       'stroke="#ddd"/>')
            out.append(f'<text x="{_L - 6}" y="{yy + 4:.1f}" text-anchor="end" '
                       f'font-size="10">{html.escape(yfmt.format(t))}</text>')
        ticks = list(xticks) if xticks is not None else _nice_ticks(self.x0, self.x1)
        labels = list(xticklabels) if xticklabels is not None else [f"{t:g}" for t in ticks]
        for t, lab in zip(ticks, labels, strict=True):
            xx = self.x(t)
            out.append(f'<line x1="{xx:.1f}" y1="{H - _B}" x2="{xx:.1f}" y2="{H - _B + 4}" '
                       'stroke="#333"/>')
            out.append(f'<text x="{xx:.1f}" y="{H - _B + 15}" text-anchor="middle" '
                       f'font-size="10">{html.escape(lab)}</text>')
        return out


def _svg(body: list[str], name: str) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" class="plot" data-plot="{name}" '
            f'width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif">'
            + "".join(body) + "</svg>")


def _empty(name: str, title: str) -> str:
    return _svg([f'<rect x="0" y="0" width="{W}" height="{H}" fill="#fff"/>',
                 f'<text x="{W / 2}" y="{H / 2}" text-anchor="middle" font-size="12">'
                 f'{html.escape(title)}: no data</text>'], name)


def rate_plot(name: str, title: str, xlabel: str,
              bins: Sequence[tuple[str, int, int, float, float]]) -> str:
    """Rate per bin with its 95 % interval: ``bins`` = (label, k, n, lo, hi), n > 0 drawn."""
    bins = [b for b in bins if b[2] > 0]
    if not bins:
        return _empty(name, title)
    ax = _Axes(-0.5, len(bins) - 0.5, 0.0, 1.0)
    out = ax.frame(title, xlabel, "safe rate", list(range(len(bins))),
                   [b[0] for b in bins], "{:.0%}")
    for i, (lab, k, n, lo, hi) in enumerate(bins):
        x = ax.x(i)
        out.append(f'<line x1="{x:.1f}" y1="{ax.y(lo):.1f}" x2="{x:.1f}" y2="{ax.y(hi):.1f}" '
                   f'stroke="{COLORS[0]}" stroke-width="2"/>')
        for v in (lo, hi):
            out.append(f'<line x1="{x - 5:.1f}" y1="{ax.y(v):.1f}" x2="{x + 5:.1f}" '
                       f'y2="{ax.y(v):.1f}" stroke="{COLORS[0]}" stroke-width="2"/>')
        out.append(f'<circle class="pt" cx="{x:.1f}" cy="{ax.y(k / n):.1f}" r="5" '
                   f'fill="{COLORS[1]}"><title>{html.escape(lab)}: {k}/{n} '
                   f'[{lo:.2f}, {hi:.2f}]</title></circle>')
        out.append(f'<text x="{x:.1f}" y="{ax.y(hi) - 6:.1f}" text-anchor="middle" '
                   f'font-size="9">n={n}</text>')
    return _svg(out, name)


def histogram(name: str, title: str, xlabel: str, values: Sequence[float],
              nbins: int = 12) -> str:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return _empty(name, title)
    lo, hi = 0.0, max(max(vals), 1e-6)
    width = (hi - lo) / nbins
    counts = [0] * nbins
    for v in vals:
        counts[min(nbins - 1, int((v - lo) / width))] += 1
    ax = _Axes(lo, hi, 0.0, max(counts) * 1.1)
    out = ax.frame(title, xlabel, "runs")
    for i, c in enumerate(counts):
        if c == 0:
            continue
        x0, x1 = ax.x(lo + i * width), ax.x(lo + (i + 1) * width)
        out.append(f'<rect class="pt" x="{x0 + 1:.1f}" y="{ax.y(c):.1f}" '
                   f'width="{max(1.0, x1 - x0 - 2):.1f}" height="{ax.y(0) - ax.y(c):.1f}" '
                   f'fill="{COLORS[1]}"><title>{lo + i * width:.2f}–{lo + (i + 1) * width:.2f}'
                   f': {c}</title></rect>')
    return _svg(out, name)


def cdf(name: str, title: str, xlabel: str, series: dict[str, Sequence[float]]) -> str:
    ser = {k: sorted(v for v in vals if v is not None and math.isfinite(v))
           for k, vals in series.items()}
    ser = {k: v for k, v in ser.items() if v}
    if not ser:
        return _empty(name, title)
    hi = max(v[-1] for v in ser.values())
    ax = _Axes(0.0, max(hi * 1.05, 1e-3), 0.0, 1.0)
    out = ax.frame(title, xlabel, "fraction of runs", yfmt="{:.0%}")
    for j, (lab, v) in enumerate(ser.items()):
        col = COLORS[(j + 1) % len(COLORS)]
        pts = []
        n = len(v)
        prev = 0.0
        for i, x in enumerate(v):
            pts.append(f"{ax.x(x):.1f},{ax.y(prev):.1f}")
            prev = (i + 1) / n
            pts.append(f"{ax.x(x):.1f},{ax.y(prev):.1f}")
        out.append(f'<polyline points="{" ".join(pts)}" fill="none" stroke="{col}" '
                   'stroke-width="2"/>')
        for i, x in enumerate(v):
            out.append(f'<circle class="pt" cx="{ax.x(x):.1f}" cy="{ax.y((i + 1) / n):.1f}" '
                       f'r="2.5" fill="{col}"/>')
        out.append(f'<text x="{W - _R - 4}" y="{_T + 14 + 14 * j}" text-anchor="end" '
                   f'font-size="11" fill="{col}">{html.escape(lab)} (n={n})</text>')
    return _svg(out, name)
