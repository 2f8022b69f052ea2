"""Surroundings, margins and built structure of landing-site candidates (pure kernels).

The forced-landing paper's planned final selection: a site is only as safe as what lies
around it. Once per frame (:func:`frame_context`):

* a metric cell grid (cells of ``SurroundParams.cell_m``) with the surface posteriors of the
  cell model (:mod:`vision.texture`: water, road/paved/parking, building, canopy, grass,
  bare soil) and a per-cell surface descriptor (Lab colour, contrast, edge density);
* long straight edges (probabilistic Hough on the Canny map of the analysis grid, segments
  >= ``line_min_m``): roof outlines, kerbs, parking bays, rows of cars;
* the small-object hits (the integral-image ratio test of :mod:`vision.small_objects`).

Per candidate (:func:`assess`), with ``d`` the distance (m) of a cell from the footprint
edge, in the ring ``0 <= d <= ring_m`` (default one footprint length + the buffer):

* reject when a hazard cell (P(class) >= ``hazard_prob``) lies closer than the buffer times
  the class's margin factor (water, road, building 2x; canopy 1.5x);
* reject when the footprint's own cells are paved or built (mean P(road) + P(building) >=
  ``built_max``), or water or canopy (same threshold), or the footprint is enclosed by long straight edges on three or more sides
  within ``enclosure_m`` (a flat roof: bounded by long straight edges and corners), or a
  long straight edge passes within the buffer x ``margin_building``;
* reject footprints shorter than ``small_footprint_m`` with ``small_ring_hits`` or more
  small-object cells (vehicles, people) in the ring;
* reject when a cell within the buffer looks unlike the footprint's ground (descriptor
  distance >= ``boundary_z``): an edge to some other surface is too close;
* otherwise risk = 1 - prod(1 - severity(c) P(c) exp(-d / decay_m)) over ring cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from vision.params import CLASS_NAMES, SurroundParams
from vision.texture import CELL_PX, SurfaceModel, cell_posteriors

_IDX = {c: i for i, c in enumerate(CLASS_NAMES)}
# severity of a hazard class next to the site (risk weight per class)
_SEVERITY = np.array([0.0, 0.6, 0.9, 0.9, 1.0, 0.0], np.float32)  # grass trees water road
# building bare: order of CLASS_NAMES
_DESC = (0, 1, 2, 3, 4, 5, 8)  # dense feature columns of the surface descriptor
_SAFE_IDX = (_IDX["grass"], _IDX["bare_soil"])


@dataclass(frozen=True, slots=True)
class FrameContext:
    """Per-frame maps: ``probs`` (gh, gw, C) cell posteriors (None without a cell model),
    ``desc`` (gh, gw, D) z-scored surface descriptors, ``cell_scale`` cells per frame px,
    ``segments`` (K, 4) long straight edges x0, y0, x1, y1 in frame px, ``small`` (gh, gw)
    small-object hit counts per cell."""

    probs: np.ndarray | None
    desc: np.ndarray
    cell_scale: float
    segments: np.ndarray
    small: np.ndarray
    marks: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (M, 3) painted
    # marks: centre x, y (frame px), direction (rad)


@dataclass(frozen=True, slots=True)
class Assessment:
    """``reject``: reason (None = kept); ``risk`` in [0, 1]; ``built`` mean P(road or
    building) of the footprint; ``sides`` straight-edge sides around it; ``clear_m`` the
    distance from the footprint edge to the nearest hazard/boundary cell seen in the ring;
    ``probs`` (C,) the cell model's mean class posterior over the footprint's cells (None
    without a cell model)."""

    reject: str | None
    risk: float
    built: float
    sides: int
    clear_m: float
    probs: np.ndarray | None = None


def frame_context(frame_bgr: np.ndarray, gsd_m: float, edges_a: np.ndarray, k: int,
                  small_hits_a: np.ndarray | None, model: SurfaceModel | None,
                  p: SurroundParams, footprint_width_m: float = 0.0) -> FrameContext:
    """Maps of one frame (``edges_a``: the analysis-grid Canny map, ``k`` frame px per
    analysis px; ``small_hits_a`` the analysis-grid small-object map). Cells are
    ``cell_m``, at least :data:`vision.texture.CELL_PX` frame px and an eighth of the
    footprint width (a 15 m fixed-wing strip on a 1 m/px tile: 4 m cells)."""
    from vision.texture import cell_grid_image, dense_features

    cell_m = max(p.cell_m, CELL_PX * gsd_m, footprint_width_m / 8.0)
    if model is not None:
        probs, feats, cs = cell_posteriors(frame_bgr, gsd_m, cell_m, model)
    else:
        small, s = cell_grid_image(frame_bgr, gsd_m, cell_m)
        feats, probs, cs = dense_features(small), None, s / CELL_PX
    d = feats[:, :, list(_DESC)]
    sd = d.reshape(-1, d.shape[2]).std(axis=0)
    desc = d / np.maximum(sd, np.array([0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02]))
    if probs is not None and p.smooth_cells > 0:
        probs = region_average(probs, desc, p.smooth_cells, p.smooth_z)
    gh, gw = d.shape[:2]
    gsd_a = gsd_m * k
    # probabilistic Hough on the edge map pooled to ~line_min_m / 12 px (cheap, same lines)
    pool = max(1, int(p.line_min_m / (12.0 * gsd_a)))
    e = edges_a
    if pool > 1:
        hh, ww = e.shape[0] // pool, e.shape[1] // pool
        e = (e[: hh * pool, : ww * pool].reshape(hh, pool, ww, pool).max(axis=(1, 3)))
    kp = k * pool
    min_len = max(8, int(round(p.line_min_m / (gsd_a * pool))))
    lines = cv2.HoughLinesP(np.ascontiguousarray(e), 1, np.pi / 90,
                            threshold=max(8, min_len // 2), minLineLength=min_len,
                            maxLineGap=max(2, min_len // 8))
    seg = np.zeros((0, 4), np.float64) if lines is None else \
        (lines.reshape(-1, 4).astype(np.float64) + 0.5) * kp - 0.5
    small = np.zeros((gh, gw), np.float32)
    if small_hits_a is not None:
        small = cv2.resize(small_hits_a.astype(np.float32), (gw, gh),
                           interpolation=cv2.INTER_AREA) * (small_hits_a.size / max(1, gh * gw))
    marks = paint_marks(frame_bgr, gsd_m, p.paint_contrast) if p.paint_marks > 0 else \
        np.zeros((0, 3))
    return FrameContext(probs, desc.astype(np.float32), float(cs), seg, small, marks)


MARK_GSD_M = 0.1  # [m/px] working resolution of the painted-mark detector


def paint_marks(frame_bgr: np.ndarray, gsd_m: float, contrast: float) -> np.ndarray:
    """(M, 3) painted marks: centre x, y in frame px and stroke direction (rad); painted marks: bright thin straight strokes on a darker
    surface (parking bays, lane dashes, arrows), 1-8 m long and at most 0.8 m wide (a blurred 15 cm stroke).

    On a grey image at ~10 cm/px: white top-hat (0.7 m square) above ``contrast`` grey levels
    over a background below 190, connected components whose minimum-area rectangle is long,
    thin and mostly filled (a stroke, not a crack network or scattered stones)."""
    gray = frame_bgr if frame_bgr.ndim == 2 else cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2GRAY)
    f = min(1.0, gsd_m / MARK_GSD_M)
    g = gray if f >= 0.99 else cv2.resize(gray, (max(8, round(gray.shape[1] * f)),
                                                 max(8, round(gray.shape[0] * f))),
                                          interpolation=cv2.INTER_AREA)
    work_gsd = gsd_m / f
    ksz = max(3, int(round(0.7 / work_gsd)) | 1)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (ksz, ksz))
    bg = cv2.morphologyEx(g, cv2.MORPH_OPEN, k)
    mark = ((cv2.subtract(g, bg) > contrast) & (bg < 190)).astype(np.uint8)
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mark, connectivity=8)
    if n <= 1:
        return np.zeros((0, 3))
    # second moments per component (one bincount pass): a stroke of length L, width W has
    # variances L^2/12 and W^2/12 along and across it
    ys, xs = np.nonzero(lab)
    li = lab[ys, xs]
    cnt = np.bincount(li, minlength=n).astype(float)
    cnt[0] = 1.0
    mx, my = np.bincount(li, xs, n) / cnt, np.bincount(li, ys, n) / cnt
    sxx = np.bincount(li, xs * xs.astype(float), n) / cnt - mx * mx
    syy = np.bincount(li, ys * ys.astype(float), n) / cnt - my * my
    sxy = np.bincount(li, xs * ys.astype(float), n) / cnt - mx * my
    tr, det = sxx + syy, sxx * syy - sxy * sxy
    disc = np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
    ln = np.sqrt(12.0 * np.maximum(0.5 * tr + disc, 0.0)) + 1.0
    wd = np.sqrt(12.0 * np.maximum(0.5 * tr - disc, 0.0)) + 1.0
    lo_px, hi_px, w_px = 1.0 / work_gsd, 8.0 / work_gsd, 0.8 / work_gsd
    area = stats[:, cv2.CC_STAT_AREA].astype(float)
    ok = (ln >= lo_px) & (ln <= hi_px) & (wd <= w_px) & (area >= 0.5 * ln * wd)
    ok[0] = False
    if not ok.any():
        return np.zeros((0, 3))
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # stroke direction, rad in (-pi/2, pi/2]
    xy = (np.asarray(cents[ok], float) + 0.5) / f - 0.5
    return np.concatenate([xy, theta[ok, None]], axis=1)


def region_average(probs: np.ndarray, desc: np.ndarray, radius: int, z: float) -> np.ndarray:
    """Edge-aware average of (gh, gw, C) cell posteriors over the cells within ``radius`` of
    each cell, weighted by exp(-0.5 (descriptor distance / z)^2) (a bilateral filter with the
    surface descriptor (gh, gw, D) as the range term): a surface is judged over its extent,
    so a few odd cells of a lawn do not read as water, and the average does not leak across
    a boundary to another surface."""
    gh, gw, nc = probs.shape
    r = int(radius)
    pr = probs.astype(np.float32)
    d0 = desc.astype(np.float32)
    acc = pr.copy()  # the cell itself, weight 1
    wsum = np.ones((gh, gw), np.float32)
    inv = np.float32(-0.5 / (z * z * desc.shape[2]))
    # offsets: the 3x3 neighbourhood plus, beyond r = 3, a stride-2 lattice inside the disc
    # (21 instead of 49 at r = 4: the same extent, less than half the work); the weight of
    # a pair of cells is symmetric, so each pair is weighed once for both (cells beyond the
    # grid weigh nothing)
    step = 2 if r > 3 else 1
    offs = {(dy, dx) for dy in range(-r, r + 1, step) for dx in range(-r, r + 1, step)
            if dx * dx + dy * dy <= r * r}
    offs |= {(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if r >= 1}
    for dy, dx in sorted(o for o in offs if o > (0, 0)):
        if dy >= gh or abs(dx) >= gw:
            continue
        a = (slice(0, gh - dy), slice(max(0, -dx), gw - max(0, dx)))
        b = (slice(dy, gh), slice(max(0, dx), gw - max(0, -dx)))
        diff = d0[b] - d0[a]
        w = np.exp(inv * np.einsum("ijk,ijk->ij", diff, diff))
        acc[a] += w[:, :, None] * pr[b]
        wsum[a] += w
        acc[b] += w[:, :, None] * pr[a]
        wsum[b] += w
    return acc / np.maximum(wsum, 1e-6)[:, :, None]


def assess(ctx: FrameContext, centre_px: tuple[float, float], length_m: float, gsd_m: float,
           buffer_m: float, p: SurroundParams) -> Assessment:
    """Judge one candidate footprint (see :func:`assess_many`)."""
    return assess_many(ctx, np.array([centre_px], float), length_m, gsd_m, buffer_m, p)[0]


def assess_many(ctx: FrameContext, centres_px: np.ndarray, length_m: float, gsd_m: float,
                buffer_m: float, p: SurroundParams) -> list[Assessment]:
    """Judge candidate footprints, centres (N, 2) frame px, each a square of side
    ``length_m`` taken as a disc of its half length for the ring geometry; all candidates in
    one batch of (N, S, S) cell windows."""
    centres = np.asarray(centres_px, float).reshape(-1, 2)
    n = len(centres)
    if n == 0:
        return []
    half_m = length_m / 2.0
    ring_m = p.ring_m if p.ring_m is not None else length_m + buffer_m
    gh, gw = ctx.desc.shape[:2]
    cs = ctx.cell_scale
    cell_m = gsd_m / cs
    reach = int(math.ceil((half_m + ring_m) / cell_m)) + 1
    side = 2 * reach + 1
    cxy = centres * cs  # cell coords (cell (i, j) has its centre at j + 0.5, i + 0.5)
    j0 = np.floor(cxy[:, 0]).astype(int) - reach
    i0 = np.floor(cxy[:, 1]).astype(int) - reach
    off = np.arange(side)
    jj = j0[:, None] + off[None, :]  # (N, S)
    ii = i0[:, None] + off[None, :]
    inside = ((ii >= 0) & (ii < gh))[:, :, None] & ((jj >= 0) & (jj < gw))[:, None, :]
    ic, jc = np.clip(ii, 0, gh - 1), np.clip(jj, 0, gw - 1)
    dx = (jj + 0.5 - cxy[:, :1])[:, None, :]
    dy = (ii + 0.5 - cxy[:, 1:])[:, :, None]
    dc = np.hypot(dx, dy) * cell_m  # (N, S, S) m, centre to cell centre
    d = dc - half_m
    foot = (d <= 0.0) & inside
    nofoot = ~foot.any(axis=(1, 2))
    if nofoot.any():
        foot[nofoot] = (dc[nofoot] <= dc[nofoot].min(axis=(1, 2), keepdims=True) + 1e-6) \
            & inside[nofoot]
    ring = (~foot) & (d <= ring_m) & inside
    desc = ctx.desc[ic[:, :, None], jc[:, None, :]]  # (N, S, S, D)
    nf = np.maximum(foot.sum(axis=(1, 2)), 1)
    mu = (desc * foot[..., None]).sum(axis=(1, 2)) / nf[:, None]
    dist = np.sqrt(((desc - mu[:, None, None, :]) ** 2).mean(axis=3))
    big = np.float32(1e9)
    reasons: list[str | None] = [None] * n
    clear = np.full(n, float(ring_m))
    built = np.zeros(n)
    risk = np.zeros(n)
    fprobs: np.ndarray | None = None
    if ctx.probs is not None:
        pr = ctx.probs[ic[:, :, None], jc[:, None, :]]  # (N, S, S, C)
        fprobs = (pr * foot[..., None]).sum(axis=(1, 2)) / nf[:, None]
        if p.hazard_class_rejects:
            top = fprobs.argmax(axis=1)
            for i in map(int, np.flatnonzero(~np.isin(top, _SAFE_IDX))):
                reasons[i] = (f"{CLASS_NAMES[int(top[i])]} under the footprint "
                              f"(P {fprobs[i, top[i]]:.2f})")
        bp = pr[..., _IDX["road"]] + pr[..., _IDX["building"]]
        built = (bp * foot).sum(axis=(1, 2)) / nf
        margins = (("water", p.margin_water), ("road", p.margin_road),
                   ("building", p.margin_building), ("trees", p.margin_trees))
        for name, fac in margins:
            hz = ring & (pr[..., _IDX[name]] >= p.hazard_prob)
            dmin = np.where(hz, d, big).min(axis=(1, 2))
            clear = np.minimum(clear, np.maximum(0.0, dmin))
            for i in map(int, np.flatnonzero(dmin < buffer_m * fac)):
                if reasons[i] is None:
                    reasons[i] = f"{name} {max(0.0, float(dmin[i])):.1f} m from the footprint"
        sev = (pr * _SEVERITY).sum(axis=3) * np.exp(-np.maximum(d, 0.0) / p.decay_m)
        sev = np.where(ring, np.clip(sev, 0.0, 0.999), 0.0)
        risk = 1.0 - np.exp(np.log1p(-sev).sum(axis=(1, 2)))
        wet = ((pr[..., _IDX["water"]] + pr[..., _IDX["trees"]]) * foot).sum(axis=(1, 2)) / nf
        for i in map(int, np.flatnonzero(wet >= p.built_max)):
            reasons[i] = f"water or canopy under the footprint (P {wet[i]:.2f})"
        for i in map(int, np.flatnonzero(built >= p.built_max)):
            reasons[i] = f"paved or built ground (P {built[i]:.2f})"
        if p.ground_min > 0.0:
            gp = ((pr[..., _IDX["grass"]] + pr[..., _IDX["bare_soil"]]) * foot).sum(
                axis=(1, 2)) / nf
            for i in map(int, np.flatnonzero(gp < p.ground_min)):
                if reasons[i] is None:
                    reasons[i] = f"not open ground (P(grass or bare soil) {gp[i]:.2f})"
    unlike = ring & (dist >= p.boundary_z)
    dun = np.where(unlike, d, big).min(axis=(1, 2))
    for i in map(int, np.flatnonzero(dun < buffer_m * p.margin_boundary)):
        if reasons[i] is None:
            reasons[i] = f"other surface {max(0.0, float(dun[i])):.1f} m from the footprint"
    if length_m < p.small_footprint_m:
        sm = ctx.small[ic[:, :, None], jc[:, None, :]]
        hits = ((sm > 0.0) & ring).sum(axis=(1, 2))
        for i in map(int, np.flatnonzero(hits >= p.small_ring_hits)):
            if reasons[i] is None:
                reasons[i] = f"small objects around ({int(hits[i])} cells)"
    if p.paint_marks > 0 and len(ctx.marks):
        dm = np.hypot(ctx.marks[None, :, 0] - centres[:, None, 0],
                      ctx.marks[None, :, 1] - centres[:, None, 1]) * gsd_m - half_m
        # a row of bays or lane dashes: marks of one direction (within 12 deg); cracks and
        # stones scatter in every direction
        th = ctx.marks[:, 2]
        dth = np.abs(((th[:, None] - th[None, :]) + np.pi / 2) % np.pi - np.pi / 2)
        aligned = (dth <= np.radians(12.0)).astype(np.int32)  # (M, M)
        for i in range(n):
            if reasons[i] is not None:
                continue
            sel = np.flatnonzero(dm[i] <= ring_m)
            if len(sel) < p.paint_marks:
                continue
            row = int(aligned[np.ix_(sel, sel)].sum(axis=1).max())
            if row >= p.paint_marks:
                reasons[i] = f"painted marks around ({row} in a row: car park or road)"
    sides: list[int] = [0] * n
    todo = np.array([r is None for r in reasons])
    if len(ctx.segments) and todo.any():
        # all candidates x segments at once: distances (n, K) and nearest points (n, K, 2)
        a, ab = ctx.segments[:, :2], ctx.segments[:, 2:] - ctx.segments[:, :2]
        rel = centres[:, None, :] - a[None]
        t = np.clip((rel * ab[None]).sum(2) / np.maximum((ab * ab).sum(1), 1e-9), 0.0, 1.0)
        q = a[None] + t[:, :, None] * ab[None]
        vx, vy = q[:, :, 0] - centres[:, :1], q[:, :, 1] - centres[:, 1:]
        sd_m = np.hypot(vx, vy) * gsd_m - half_m
        quad = np.floor((np.arctan2(vy, vx) + np.pi) / (np.pi / 2)).astype(int) % 4
        close = sd_m <= p.enclosure_m
        n_sides = np.stack([(close & (quad == j)).any(axis=1) for j in range(4)]).sum(axis=0)
        too_near = sd_m.min(axis=1) < buffer_m * p.margin_building
        for i in map(int, np.flatnonzero(todo)):
            if too_near[i]:
                reasons[i] = f"straight edge {max(0.0, float(sd_m[i].min())):.1f} m away"
                continue
            sides[i] = int(n_sides[i])
            if n_sides[i] >= 3:
                reasons[i] = f"enclosed by straight edges on {int(n_sides[i])} sides (roof?)"
    has = dun < big
    clear = np.where(has, np.minimum(clear, np.maximum(0.0, dun)), clear)
    risk = np.where(has, 1.0 - (1.0 - risk) * (1.0 - 0.5 * np.exp(-np.maximum(0.0, dun)
                                                                  / p.decay_m)), risk)
    return [Assessment(reasons[i], 1.0 if reasons[i] else float(risk[i]), float(built[i]),
                       int(sides[i]), float(clear[i]),
                       None if fprobs is None else fprobs[i]) for i in range(n)]
