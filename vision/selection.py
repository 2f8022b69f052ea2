"""Forced-landing site selection on one camera frame: the public entry point.

Pipeline after Mejias/Fitzgerald's forced-landing site selection from aerial video, as a
cascade in which each stage only sees what the previous one kept:

1. region sectioning (:mod:`vision.sectioning`) on a downscaled analysis grid whose
   resolution follows from the footprint size in pixels;
2. geometric acceptance (:mod:`vision.acceptance`): per-orientation feasibility maps from
   summed-area tables, connected candidate regions, a few placements sampled per region
   (the most open one per cell), relaxed Canny when nothing passes;
3. small-object check (:mod:`vision.small_objects`: the ratio test at every analysis pixel
   once per frame, hits counted under each footprint) and temporal consistency (motion after
   homography alignment with the previous frame);
4. site classification (:mod:`vision.classifier`) of the few best placements only;
5. ranking by class suitability x (1 - risk) x geometry (margin, surroundings, alternatives,
   distance to the image centre, track persistence).

Usage::

    from vision.selection import SelectionParams, select_sites
    result = select_sites(frame_bgr, gsd_m=0.05,
                          params=SelectionParams(footprint_length_m=2.0, footprint_width_m=2.0,
                                                 buffer_m=1.0),
                          classifier=vision.classifier.load_default())
    result.usable, result.reason, result.sites[0].center_px, ...
    next_result = select_sites(next_frame, 0.05, params, classifier,
                               previous=result.track, homography=H_prev_to_cur)
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from vision.acceptance import feasibility, footprint_polygon, placement_center
from vision.classifier import PnnClassifier, site_risk
from vision.features import frame_stats, site_features
from vision.params import CLASS_NAMES, SelectionParams
from vision.sectioning import check_frame, frame_unusable_reason, section
from vision.small_objects import detection_map
from vision.surroundings import Assessment, FrameContext, assess_many, frame_context
from vision.texture import CellModel, load_cell_model
from vision.types import SelectionResult, Site, TrackState

__all__ = ["SelectionParams", "SelectionResult", "Site", "TrackState", "draw_overlay",
           "select_sites"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class _Cand:
    r: int
    c: int
    k: int
    clearance_px: float
    margin_px: float
    center: tuple[float, float]  # frame px
    polygon: np.ndarray  # (4, 2) frame px
    reasons: list[str]
    rejected: bool = False
    probs: np.ndarray | None = None
    n_alt: int = 0
    surround: float = 0.0
    track_count: int = 0
    relaxed: bool = False
    homogeneity: float = 1.0  # min over the footprint's squares of P(pooled class)
    ring_risk: float = 0.0  # risk from what lies around it (vision.surroundings)
    cell_probs: np.ndarray | None = None  # (C,) cell-model posterior of the footprint


def _analysis_factor(width_px: float, params: SelectionParams) -> int:
    return max(1, int(np.floor(width_px / params.analysis_footprint_px)))


def _downscale(gray: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return gray
    h, w = gray.shape
    hh, ww = h // k, w // k
    return cv2.resize(gray[: hh * k, : ww * k], (ww, hh), interpolation=cv2.INTER_AREA)


def _block_argmax(value: np.ndarray, cell: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per ``cell x cell`` block, the (row, col, value) of the maximum (value > 0 only)."""
    h, w = value.shape
    nh, nw = -(-h // cell), -(-w // cell)
    pad = np.full((nh * cell, nw * cell), -1.0, np.float32)
    pad[:h, :w] = value
    blocks = pad.reshape(nh, cell, nw, cell).transpose(0, 2, 1, 3).reshape(nh, nw, cell * cell)
    idx = blocks.argmax(axis=2)
    best = np.take_along_axis(blocks, idx[:, :, None], axis=2)[:, :, 0]
    bi, bj = np.nonzero(best > 0)
    rows = bi * cell + idx[bi, bj] // cell
    cols = bj * cell + idx[bi, bj] % cell
    return rows, cols, best[bi, bj]


def _estimate_homography(prev: np.ndarray, cur: np.ndarray) -> np.ndarray | None:
    orb = cv2.ORB_create(nfeatures=400)  # type: ignore[attr-defined]
    k1, d1 = orb.detectAndCompute(prev, None)
    k2, d2 = orb.detectAndCompute(cur, None)
    if d1 is None or d2 is None or len(k1) < 8 or len(k2) < 8:
        return None
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d1, d2)
    if len(matches) < 8:
        return None
    p1 = np.array([k1[m.queryIdx].pt for m in matches], np.float32)
    p2 = np.array([k2[m.trainIdx].pt for m in matches], np.float32)
    hom, inl = cv2.findHomography(p1, p2, cv2.RANSAC, 3.0)
    if hom is None or inl is None or int(inl.sum()) < 8:
        return None
    return hom


def _polygon_count(mask: np.ndarray, poly_a: np.ndarray, sat: np.ndarray | None = None
                   ) -> int:
    """Set pixels of (h, w) bool ``mask`` whose centres lie inside the rectangle ``poly_a``
    (4, 2) (analysis px). ``sat``: the (h+1, w+1) integral image of ``mask``, when there is
    one: a bounding box with no set pixel answers 0 at once (the usual case)."""
    h, w = mask.shape
    c = poly_a.mean(axis=0)
    e1, e2 = poly_a[1] - poly_a[0], poly_a[2] - poly_a[1]
    l1, l2 = float(np.hypot(*e1)), float(np.hypot(*e2))
    x0 = max(0, int(np.floor(poly_a[:, 0].min())))
    y0 = max(0, int(np.floor(poly_a[:, 1].min())))
    x1 = min(w, int(np.ceil(poly_a[:, 0].max())) + 1)
    y1 = min(h, int(np.ceil(poly_a[:, 1].max())) + 1)
    if x1 <= x0 or y1 <= y0:
        return 0
    if sat is not None and sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0] == 0:
        return 0
    ys, xs = np.nonzero(mask[y0:y1, x0:x1])
    if len(ys) == 0:
        return 0
    dx, dy = xs + x0 - c[0], ys + y0 - c[1]
    u1, u2 = e1 / max(l1, 1e-9), e2 / max(l2, 1e-9)
    inside = (np.abs(dx * u1[0] + dy * u1[1]) <= l1 / 2) & (
        np.abs(dx * u2[0] + dy * u2[1]) <= l2 / 2
    )
    return int(np.count_nonzero(inside))


def _polygon_fraction(mask: np.ndarray, poly_a: np.ndarray) -> float:
    """Fraction of the pixels of (h, w) bool ``mask`` set under polygon ``poly_a``."""
    h, w = mask.shape
    x0 = max(0, int(np.floor(poly_a[:, 0].min())))
    y0 = max(0, int(np.floor(poly_a[:, 1].min())))
    x1 = min(w, int(np.ceil(poly_a[:, 0].max())) + 1)
    y1 = min(h, int(np.ceil(poly_a[:, 1].max())) + 1)
    if x1 <= x0 or y1 <= y0:
        return 0.0
    roi = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(roi, [np.round((poly_a - [x0, y0]) * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    n = int(roi.sum())
    return float(np.count_nonzero(mask[y0:y1, x0:x1] & (roi > 0))) / max(1, n)


def select_sites(
    frame_bgr: np.ndarray,
    gsd_m: float,
    params: SelectionParams | None = None,
    classifier: PnnClassifier | None = None,
    previous: TrackState | None = None,
    homography: np.ndarray | None = None,
    cell_model: CellModel | None | str = "default",
) -> SelectionResult:
    """Rank forced-landing sites in one frame.

    ``frame_bgr``: (h, w, 3) uint8 BGR (or (h, w) grey); ``gsd_m``: ground sample distance,
    m/px (> 0); ``classifier``: a :class:`PnnClassifier` (None = geometry only, sites are
    "unclassified"); ``previous``: ``result.track`` of the previous frame; ``homography``:
    (3, 3) previous-frame px -> this-frame px (None: estimated with ORB + RANSAC when
    ``params.temporal.estimate_homography``); ``cell_model``: the surface model of the
    surroundings stage ("default": the shipped one; None: descriptors and lines only).

    Raises :class:`vision.types.BadFrameError` for arrays that are not images (empty, wrong
    dtype, NaN floats, tiny) and ``ValueError`` for a bad ``gsd_m``. Black, saturated,
    featureless or broken frames give ``usable=False`` with ``reason``.
    """
    p = params or SelectionParams()
    t_start = time.perf_counter()
    timing: dict[str, float] = {}

    def tick(name: str, t0: float) -> float:
        t1 = time.perf_counter()
        timing[name] = timing.get(name, 0.0) + (t1 - t0) * 1e3
        return t1

    frame = check_frame(frame_bgr)
    if not isinstance(gsd_m, (int, float)) or not np.isfinite(gsd_m) or not 1e-4 <= gsd_m <= 1e3:
        raise ValueError(f"gsd_m: want a value in [1e-4, 1e3] m/px, got {gsd_m!r}")
    gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    color = frame if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    length_px = p.footprint_length_m / gsd_m
    width_px = p.footprint_width_m / gsd_m
    if int(np.ceil(width_px)) > min(gray.shape) or int(np.ceil(length_px)) > max(gray.shape):
        timing["total"] = (time.perf_counter() - t_start) * 1e3
        return SelectionResult(
            True, f"footprint {p.footprint_length_m}x{p.footprint_width_m} m does not fit in the "
            f"frame ({frame.shape[1] * gsd_m:.1f}x{frame.shape[0] * gsd_m:.1f} m)", (), timing,
        )
    k = max(1, min(_analysis_factor(width_px, p), min(gray.shape) // 16))
    gray_a = _downscale(gray, k)
    gsd_a = gsd_m * k
    t = tick("prepare", t_start)

    reason = frame_unusable_reason(gray_a, p.sectioning)
    if reason is not None:
        timing["total"] = (time.perf_counter() - t_start) * 1e3
        return SelectionResult(False, reason, (), timing, scale=1.0 / k)
    t = tick("quality", t)

    len_a, wid_a = length_px / k, width_px / k
    buf_a = p.buffer_m / gsd_a
    search_a = None if p.sectioning.search_radius_m is None else p.sectioning.search_radius_m / gsd_a
    n_or = p.acceptance.n_orientations
    h_a, w_a = gray_a.shape
    if int(np.ceil(wid_a)) > min(h_a, w_a) or int(np.ceil(len_a)) > max(h_a, w_a):
        timing["total"] = (time.perf_counter() - t_start) * 1e3
        return SelectionResult(
            True, f"footprint {p.footprint_length_m}x{p.footprint_width_m} m does not fit in the "
            f"frame ({frame.shape[1] * gsd_m:.1f}x{frame.shape[0] * gsd_m:.1f} m)", (), timing,
            scale=1.0 / k,
        )

    stats = None
    motion = None
    extra: dict[str, float] = {}
    hom_a = None
    if previous is not None:
        hom = homography
        if hom is None and p.temporal.estimate_homography:
            hom_prev_a = _estimate_homography(previous.gray_analysis, gray_a)
            hom_a = hom_prev_a
        elif hom is not None:
            s_prev = np.diag([previous.scale, previous.scale, 1.0])
            s_cur = np.diag([1.0 / k, 1.0 / k, 1.0])
            hom_a = s_cur @ np.asarray(hom, float) @ np.linalg.inv(s_prev)
        if hom_a is not None:
            s_prev = np.diag([previous.scale, previous.scale, 1.0])
            s_cur_inv = np.diag([float(k), float(k), 1.0])
            hom_full = s_cur_inv @ hom_a @ s_prev
            hom_full /= hom_full[2, 2]
            extra["homography_tx_px"] = float(hom_full[0, 2])
            extra["homography_ty_px"] = float(hom_full[1, 2])
            warped = cv2.warpPerspective(previous.gray_analysis, hom_a, (w_a, h_a))
            valid = cv2.warpPerspective(
                np.ones_like(previous.gray_analysis), hom_a, (w_a, h_a)
            ) > 0
            valid = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            motion = (cv2.absdiff(warped, gray_a) > p.temporal.motion_threshold) & valid
        t = tick("temporal", t)

    result_sites: list[_Cand] = []
    rejected: list[_Cand] = []
    sec = None
    acc = None
    secs_first = None
    acc_first = None
    small_hits: np.ndarray | None = None  # small-object ratio test per analysis pixel
    small_sat: np.ndarray | None = None  # its integral image
    ctx: FrameContext | None = None  # surroundings maps (first pass's edges)
    for attempt in (False, True):
        t = time.perf_counter()
        sec = section(gray_a, buf_a, p.sectioning, search_a, relaxed=attempt)
        t = tick("sectioning", t)
        acc = feasibility(sec.obstacle, len_a, wid_a, n_or)
        t = tick("acceptance", t)
        cands = _candidates(sec, acc, len_a, wid_a, k, length_px, width_px, p)
        t = tick("candidates", t)
        # cascade (candidates already in region round-robin order): small objects and
        # motion until max_classified candidates survive; only those are classified
        to_classify: list[_Cand] = []
        if small_hits is None and cands:
            small_hits = detection_map(gray_a, gsd_a, p.small_objects)
            small_sat = cv2.integral(small_hits.view(np.uint8), sdepth=cv2.CV_32S)
        verdicts: list[Assessment] | None = None
        if p.surround.enabled and p.footprint_length_m <= p.surround.max_footprint_m and cands:
            t = tick("small_objects", t)
            if ctx is None:
                cm = _default_cell_model() if isinstance(cell_model, str) else cell_model
                ctx = frame_context(color, gsd_m, sec.edges, k, small_hits, cm, p.surround,
                                    p.footprint_width_m)
            verdicts = assess_many(ctx, np.array([cd.center for cd in cands]),
                                   p.footprint_length_m, gsd_m, p.buffer_m, p.surround)
            t = tick("surroundings", t)
        for idx, cd in enumerate(cands):
            if len(to_classify) >= p.max_classified:
                for rest in cands[idx:]:
                    rest.reasons.append("not classified (cascade limit)")
                    rejected.append(rest)
                break
            assert small_hits is not None
            n_hits = _polygon_count(small_hits, (cd.polygon + 0.5) / k - 0.5, small_sat)
            if n_hits > p.small_objects.max_detections:
                cd.rejected = True
                cd.reasons.append(f"small objects ({n_hits} detections)")
            if motion is not None and not cd.rejected:
                frac = _polygon_fraction(motion, (cd.polygon + 0.5) / k - 0.5)
                if frac > p.temporal.motion_frac_max:
                    cd.rejected = True
                    cd.reasons.append(f"motion after alignment ({100 * frac:.1f} % of footprint)")
            if not cd.rejected and verdicts is not None:
                _surround_apply(cd, verdicts[idx], p.surround)
                cd.cell_probs = verdicts[idx].probs
            (rejected if cd.rejected else to_classify).append(cd)
        t = tick("small_objects", t)
        w_cell = p.surround.cell_class_weight if verdicts is not None and ctx is not None \
            and ctx.probs is not None else 0.0
        if classifier is not None and to_classify and w_cell < 1.0:
            if stats is None:
                stats = frame_stats(color)
            # a footprint is as good as its worst part: classify ceil(L/W) (<= 3) squares
            # along the long axis and keep the one with the lowest expected class weight
            n_sq = 1 + int(np.ceil(p.squares_per_width * (length_px / width_px - 1.0) - 0.1))
            n_sq = max(1, min(p.max_squares, n_sq))
            offs = (np.arange(n_sq) - (n_sq - 1) / 2.0) * (length_px - width_px) / max(
                1, n_sq - 1
            )
            centres: list[np.ndarray] = []
            for cd in to_classify:
                th = np.deg2rad(180.0 * cd.k / n_or)
                ax = np.array([np.sin(th), -np.cos(th)])
                centres.extend(np.asarray(cd.center) + o * ax for o in offs)
            feats = site_features(color, np.array(centres), width_px, stats, p.features)
            probs = classifier.predict_proba(feats).reshape(len(to_classify), n_sq, -1)
            cw = _class_weights(p)
            for cd, pr in zip(to_classify, probs, strict=True):
                if p.footprint_pooling == "worst":
                    cd.probs = pr[int(np.argmin(pr @ cw))]
                else:  # product of the squares' posteriors (independent looks)
                    lg = np.log(np.maximum(pr, 1e-6)).sum(axis=0)
                    e = np.exp(lg - lg.max())
                    cd.probs = e / e.sum()
                    cd.homogeneity = float(pr[:, int(np.argmax(cd.probs))].min())
        if classifier is not None and w_cell > 0.0:
            for cd in to_classify:
                _blend_cell_probs(cd, w_cell)
        t = tick("classification", t)
        for cd in to_classify:
            cd.relaxed = attempt
        kept = _score_filter(to_classify, classifier is not None, p, rejected)
        result_sites.extend(kept)
        if attempt:
            break
        if secs_first is None:
            secs_first, acc_first = sec, acc
        best_w = max((_expected_weight(cd, p) for cd in kept), default=0.0)
        if kept and best_w >= p.ranking.relax_below_weight:
            break
    assert sec is not None and acc is not None
    if secs_first is not None and acc_first is not None:
        sec, acc = secs_first, acc_first  # maps of the primary pass for the result
    t = time.perf_counter()
    sites = _rank(result_sites, sec, acc, k, gsd_m, len_a, wid_a, previous, hom_a, p,
                  (frame.shape[1], frame.shape[0]))
    rej_sites = tuple(_to_site(cd, k, gsd_m, p, 0.0, 0.0) for cd in rejected[:50])
    tick("ranking", t)
    timing["total"] = (time.perf_counter() - t_start) * 1e3
    reason = "ok" if sites else "no safe site"
    track = TrackState(gray_a, 1.0 / k, sites, 0 if previous is None else previous.frame_index + 1)
    return SelectionResult(
        True, reason, sites, timing, relaxed=bool(sites) and sites[0].relaxed, scale=1.0 / k,
        headings_deg=acc.headings_deg, feasible=acc.feasible, obstacle=sec.obstacle,
        n_regions=acc.n_regions, rejected=rej_sites, canny_thresholds=sec.thresholds,
        track=track, extra=extra,
    )


@lru_cache(maxsize=32)
def _boundary_offsets(
    len_a: float, wid_a: float, n_or: int, headings_deg: tuple[float, ...]
) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Per orientation: the rectangle centre offset (2,) of the placement at pixel (0, 0) and
    (P, 2) xy offsets of points along the footprint's boundary (1 px apart), analysis px."""
    out = []
    for kk in range(n_or):
        cen0 = np.array(placement_center(0, 0, len_a, wid_a, kk, n_or))
        poly = footprint_polygon(tuple(cen0), len_a, wid_a, headings_deg[kk])
        pts = []
        for j in range(4):
            a, b = poly[j], poly[(j + 1) % 4]
            m = max(2, int(np.ceil(np.hypot(*(b - a)))) + 1)
            pts.append(a + np.linspace(0.0, 1.0, m)[:, None] * (b - a))
        off = np.concatenate(pts)
        cen0.flags.writeable = False
        off.flags.writeable = False
        out.append((cen0, off))
    return tuple(out)


def _candidates(sec, acc, len_a, wid_a, k, length_px, width_px, p) -> list[_Cand]:
    """Sample placements: the most open feasible pixel per cell, best ``max_candidates``."""
    feas = acc.feasible
    union = feas.any(axis=0)
    if not union.any():
        return []
    h, w = sec.dist_px.shape
    # what lies beyond the image border is unseen: it counts as an obstacle for the margin
    border = np.minimum.outer(
        np.minimum(np.arange(h), np.arange(h)[::-1]), np.minimum(np.arange(w), np.arange(w)[::-1])
    ).astype(np.float32) + 1.0
    open_px = np.minimum(sec.dist_px, border)
    value = np.where(union, open_px + 1.0, 0.0).astype(np.float32)
    cell = max(2, int(round(p.acceptance.cell_factor * len_a)))
    rows, cols, vals = _block_argmax(value, cell)
    # diversity: round-robin over connected candidate regions (best region first), so one
    # large featureless area (water, a roof) cannot take every slot of the cascade
    region = acc.labels[rows, cols]
    by_value = np.argsort(-vals, kind="stable")
    rank_in_region = np.zeros(len(vals), int)
    seen: dict[int, int] = {}
    for i in by_value:
        reg = int(region[i])
        rank_in_region[i] = seen.get(reg, 0)
        seen[reg] = rank_in_region[i] + 1
    order = np.lexsort((-vals, rank_in_region))[: p.acceptance.max_candidates]
    n_or = feas.shape[0]
    order = order.astype(int)
    rr, cc = rows[order].astype(int), cols[order].astype(int)
    # boundary offsets of the footprint per orientation (min of the distance-to-edge field
    # over a convex obstacle-free footprint is reached on its boundary)
    margins = np.full((len(order), n_or), -1.0)
    centres_a = np.zeros((len(order), n_or, 2))
    offsets = _boundary_offsets(float(len_a), float(wid_a), n_or, tuple(acc.headings_deg))
    for kk in range(n_or):
        ok = feas[kk, rr, cc]
        if not ok.any():
            continue
        cen0, off = offsets[kk]
        qx = np.clip(np.round(cc[:, None] + off[None, :, 0]).astype(int), 0, w - 1)
        qy = np.clip(np.round(rr[:, None] + off[None, :, 1]).astype(int), 0, h - 1)
        mins = open_px[qy, qx].min(axis=1)
        margins[:, kk] = np.where(ok, mins, -1.0)
        centres_a[:, kk] = np.stack([cc, rr], axis=1) + cen0
    out: list[_Cand] = []
    best_k = np.argmax(margins, axis=1)
    idx = np.arange(len(order))
    cen_all = (centres_a[idx, best_k] + 0.5) * k - 0.5  # (n, 2) frame px
    corners = _corner_offsets(float(length_px), float(width_px), tuple(acc.headings_deg))
    polys = cen_all[:, None, :] + corners[best_k]  # (n, 4, 2), as footprint_polygon
    for i in range(len(order)):
        kk = int(best_k[i])
        if margins[i, kk] < 0:
            continue
        cen = (float(cen_all[i, 0]), float(cen_all[i, 1]))
        out.append(_Cand(int(rr[i]), int(cc[i]), kk, float(vals[order[i]] - 1.0),
                         float(margins[i, kk]), cen, polys[i], []))
    return out


@lru_cache(maxsize=32)
def _corner_offsets(length_px: float, width_px: float, headings_deg: tuple[float, ...]
                    ) -> np.ndarray:
    """(n_or, 4, 2) corner offsets from the centre of :func:`footprint_polygon` per heading."""
    out = np.array([footprint_polygon((0.0, 0.0), length_px, width_px, h) for h in headings_deg])
    out.flags.writeable = False
    return out


@lru_cache(maxsize=1)
def _default_cell_model() -> CellModel | None:
    return load_cell_model()


def _surround_apply(cd: _Cand, a: Assessment, sp) -> None:
    """A candidate's verdict from what lies around it (:func:`vision.surroundings.assess`):
    rejected with the reason (soft mode: kept with risk ``soft_risk``), or kept with its ring
    risk."""
    if a.reject is not None:
        if sp.hard:
            cd.rejected = True
            cd.reasons.append(a.reject)
        else:
            cd.ring_risk = sp.soft_risk
            cd.reasons.append(f"{a.reject} (ranked, not rejected)")
        return
    cd.ring_risk = a.risk
    cd.reasons.append(f"ring risk {a.risk:.2f}, built {a.built:.2f}, clear {a.clear_m:.1f} m")


def _blend_cell_probs(cd: _Cand, w: float) -> None:
    """Site class posterior from the PNN's and the cell model's footprint posterior: the
    normalised geometric blend p_pnn^(1-w) p_cell^w (``w`` = 1: the cell model alone)."""
    if cd.cell_probs is None:
        return
    cell = np.maximum(np.asarray(cd.cell_probs, np.float64), 1e-6)
    if cd.probs is None or w >= 1.0:
        cd.probs = cell / cell.sum()
        return
    lg = (1.0 - w) * np.log(np.maximum(cd.probs, 1e-6)) + w * np.log(cell)
    e = np.exp(lg - lg.max())
    cd.probs = e / e.sum()


def _class_weights(p) -> np.ndarray:
    cw = p.ranking.class_weights
    return np.array([float(cw.get(name, 0.0)) for name in CLASS_NAMES])


def _expected_weight(cd: _Cand, p) -> float:
    return 1.0 if cd.probs is None else float(cd.probs @ _class_weights(p))


def _score_filter(cands: list[_Cand], classified: bool, p, rejected: list[_Cand]) -> list[_Cand]:
    """Drop candidates whose most likely class has weight 0 (roofs never) or whose expected
    class weight is below ``min_class_weight``."""
    if not classified:
        return list(cands)
    weights = _class_weights(p)
    kept = []
    for cd in cands:
        if cd.probs is None:
            continue
        pred = int(np.argmax(cd.probs))
        expected = float(cd.probs @ weights)
        if weights[pred] <= 0.0:
            cd.reasons.append(f"class {CLASS_NAMES[pred]} (never)")
            rejected.append(cd)
        elif expected < p.ranking.min_class_weight:
            cd.reasons.append(f"class weight {expected:.2f} below minimum")
            rejected.append(cd)
        else:
            kept.append(cd)
    return kept


def _box_count(sat: np.ndarray, r: int, c: int, side: int) -> tuple[int, int]:
    """(count, area) of the ``side`` box centred at (r, c), clipped to the grid."""
    h, w = sat.shape[0] - 1, sat.shape[1] - 1
    r0, c0 = max(0, r - side // 2), max(0, c - side // 2)
    r1, c1 = min(h, r - side // 2 + side), min(w, c - side // 2 + side)
    n = int(sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0])
    return n, max(1, (r1 - r0) * (c1 - c0))


def _rank(cands, sec, acc, k, gsd_m, len_a, wid_a, previous, hom_a, p, size_wh):
    if not cands:
        return ()
    rp = p.ranking
    gsd_a = gsd_m * k
    margin_ref = (rp.margin_ref_m or p.footprint_width_m) / gsd_a
    ring = (rp.ring_m or p.footprint_width_m) / gsd_a
    alt_r = (rp.alternatives_radius_m or 2.0 * p.footprint_length_m) / gsd_a
    edges = (sec.edges > 0).astype(np.uint8)
    sat = cv2.integral(edges, sdepth=cv2.CV_32S)
    h, w = edges.shape
    all_rc = np.array([[cd.r, cd.c] for cd in cands], float)
    weights = _class_weights(p)
    cx_full, cy_full = (size_wh[0] - 1) / 2.0, (size_wh[1] - 1) / 2.0
    half_diag = np.hypot(cx_full, cy_full)
    prev_centres = None
    if previous is not None and hom_a is not None and previous.sites:
        pts = np.array([[(s.center_px[0] + 0.5) * previous.scale - 0.5,
                         (s.center_px[1] + 0.5) * previous.scale - 0.5] for s in previous.sites])
        prev_centres = cv2.perspectiveTransform(pts[None].astype(np.float64), hom_a)[0]
    scored = []
    for cd in cands:
        # surroundings: edge density in a ring around the footprint's bounding square
        inner = int(np.ceil(len_a))
        outer = inner + 2 * int(np.ceil(ring))

        n_o, a_o = _box_count(sat, cd.r, cd.c, outer)
        n_i, a_i = _box_count(sat, cd.r, cd.c, inner)
        density = (n_o - n_i) / max(1, a_o - a_i)
        cd.surround = 1.0 - min(1.0, density / 0.1)
        d = np.hypot(*(all_rc - [cd.r, cd.c]).T)
        cd.n_alt = int(np.count_nonzero((d > 0) & (d <= alt_r)))
        if prev_centres is not None:
            dd = np.hypot(prev_centres[:, 0] - cd.c, prev_centres[:, 1] - cd.r)
            j = int(np.argmin(dd))
            if dd[j] <= p.temporal.match_radius_factor * len_a:
                cd.track_count = previous.sites[j].track_count + 1
        terms = {
            "margin": min(1.0, cd.margin_px / max(margin_ref, 1e-6)),
            "surround": cd.surround,
            "alternatives": min(1.0, cd.n_alt / 3.0),
            "centre": 1.0 - min(1.0, np.hypot(cd.center[0] - cx_full, cd.center[1] - cy_full)
                                / max(half_diag, 1e-6)),
            "temporal": min(1.0, cd.track_count / 3.0),
        }
        cd.reasons.append(f"homogeneity {cd.homogeneity:.2f}")
        wts = {"margin": rp.w_margin, "surround": rp.w_surround,
               "alternatives": rp.w_alternatives, "centre": rp.w_centre,
               "temporal": rp.w_temporal}
        geo = sum(wts[n] * terms[n] for n in terms) / max(1e-9, sum(wts.values()))
        if cd.probs is not None:
            _, risk = site_risk(cd.probs[None])
            class_term = float(cd.probs @ weights)
            risk_v = float(risk[0])
        else:
            class_term, risk_v = 1.0, 0.0
        suit = class_term * (1.0 - risk_v) * (rp.geo_floor + (1.0 - rp.geo_floor) * geo)
        suit *= 1.0 - rp.w_homogeneity * (1.0 - cd.homogeneity)
        suit *= 1.0 - p.surround.risk_weight * cd.ring_risk
        # an area enclosed by edges (roof tops among structures) also scales the score
        suit *= 1.0 - rp.w_enclosed * (1.0 - cd.surround)
        if cd.relaxed:
            suit *= rp.relaxed_factor
        cd.reasons.extend(f"{n} {v:.2f}" for n, v in terms.items())
        scored.append((suit, risk_v, cd))
    scored.sort(key=lambda x: -x[0])
    sep = rp.min_separation_factor * len_a
    chosen: list[tuple[float, float, _Cand]] = []
    for item in scored:
        cd = item[2]
        if all(np.hypot(cd.r - o[2].r, cd.c - o[2].c) >= sep for o in chosen):
            chosen.append(item)
        if len(chosen) >= rp.max_sites:
            break
    return tuple(_to_site(cd, k, gsd_m, p, s, r) for s, r, cd in chosen)


def _to_site(cd: _Cand, k, gsd_m, p, suit: float, risk: float) -> Site:
    relaxed = cd.relaxed
    heading = 180.0 * cd.k / p.acceptance.n_orientations
    if cd.probs is not None:
        probs = {n: float(v) for n, v in zip(CLASS_NAMES, cd.probs, strict=True)}
        name = CLASS_NAMES[int(np.argmax(cd.probs))]
    else:
        probs, name = {}, "unclassified"
    reasons = tuple(cd.reasons) + (("relaxed canny",) if relaxed else ())
    return Site(
        center_px=(float(cd.center[0]), float(cd.center[1])),
        polygon_px=tuple((x, y) for x, y in np.asarray(cd.polygon, float).tolist()),
        heading_deg=heading, class_name=name, class_probs=probs, risk=float(risk),
        suitability=float(suit), relaxed=relaxed, reasons=reasons,
        free_margin_m=float(cd.margin_px * gsd_m * k),
        area_m2=p.footprint_length_m * p.footprint_width_m, track_count=cd.track_count,
    )


def draw_overlay(frame_bgr: np.ndarray, result: SelectionResult) -> np.ndarray:
    """BGR copy of the frame with the feasible area tinted, rejected candidates in red, sites
    ranked (best thick green, relaxed orange) and the unusable reason when there is one."""
    frame = check_frame(frame_bgr)
    img = frame.copy() if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    h, w = img.shape[:2]
    if not result.usable:
        cv2.putText(img, result.reason, (5, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1)
        return img
    if result.feasible is not None:
        anyf = np.asarray(result.feasible.any(axis=0), np.uint8)
        up = cv2.resize(anyf, (w, h), interpolation=cv2.INTER_NEAREST) > 0
        tint = img.copy()
        tint[up] = (0.6 * tint[up] + 0.4 * np.array([0, 255, 0])).astype(np.uint8)
        img = tint
    for s in result.rejected:
        cv2.polylines(img, [np.round(np.array(s.polygon_px)).astype(np.int32)], True,
                      (0, 0, 255), 1)
    for rank, s in enumerate(result.sites):
        col = (0, 165, 255) if s.relaxed else ((0, 255, 0) if rank == 0 else (0, 255, 255))
        cv2.polylines(img, [np.round(np.array(s.polygon_px)).astype(np.int32)], True, col,
                      3 if rank == 0 else 1)
        x, y = (int(round(v)) for v in s.center_px)
        cv2.putText(img, f"{rank + 1} {s.class_name} {s.suitability:.2f}", (x + 3, y),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1)
    return img
