"""Forced-landing site selection on one camera frame: the public entry point.

Pipeline after Mejias/Fitzgerald's forced-landing site selection from aerial video, as a
cascade in which each stage only sees what the previous one kept:

1. region sectioning (:mod:`vision.sectioning`) on a downscaled analysis grid whose
   resolution follows from the footprint size in pixels;
2. geometric acceptance (:mod:`vision.acceptance`): per-orientation feasibility maps from
   summed-area tables, connected candidate regions, a few placements sampled per region
   (the most open one per cell, :mod:`vision.candidates`), relaxed Canny when nothing passes;
3. small-object check (:mod:`vision.small_objects`: the ratio test at every analysis pixel
   once per frame, hits counted under each footprint) and temporal consistency (motion after
   homography alignment with the previous frame);
4. site classification (:mod:`vision.classifier`) of the few best placements only;
5. ranking (:mod:`vision.ranking`) by class suitability x (1 - risk) x geometry (margin,
   surroundings, alternatives, distance to the image centre, track persistence).

The debug overlay lives in :mod:`vision.overlay` (re-exported here).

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
from functools import lru_cache

import cv2
import numpy as np

from vision.acceptance import feasibility
from vision.candidates import (
    Candidate,
    analysis_factor,
    downscale,
    estimate_homography,
    polygon_count,
    polygon_fraction,
    sample_candidates,
)
from vision.classifier import PnnClassifier
from vision.features import frame_stats, site_features
from vision.overlay import draw_overlay
from vision.params import SelectionParams
from vision.ranking import (
    blend_cell_probs,
    class_weights,
    expected_weight,
    rank_sites,
    score_filter,
    surround_apply,
    to_site,
)
from vision.sectioning import check_frame, frame_unusable_reason, section
from vision.small_objects import detection_map
from vision.surroundings import Assessment, FrameContext, assess_many, frame_context
from vision.texture import CellModel, load_cell_model
from vision.types import SelectionResult, Site, TrackState

__all__ = ["SelectionParams", "SelectionResult", "Site", "TrackState", "draw_overlay",
           "select_sites"]

log = logging.getLogger(__name__)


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
    k = max(1, min(analysis_factor(width_px, p), min(gray.shape) // 16))
    gray_a = downscale(gray, k)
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
            hom_prev_a = estimate_homography(previous.gray_analysis, gray_a)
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

    result_sites: list[Candidate] = []
    rejected: list[Candidate] = []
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
        cands = sample_candidates(sec, acc, len_a, wid_a, k, length_px, width_px, p)
        t = tick("candidates", t)
        # cascade (candidates already in region round-robin order): small objects and
        # motion until max_classified candidates survive; only those are classified
        to_classify: list[Candidate] = []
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
            n_hits = polygon_count(small_hits, (cd.polygon + 0.5) / k - 0.5, small_sat)
            if n_hits > p.small_objects.max_detections:
                cd.rejected = True
                cd.reasons.append(f"small objects ({n_hits} detections)")
            if motion is not None and not cd.rejected:
                frac = polygon_fraction(motion, (cd.polygon + 0.5) / k - 0.5)
                if frac > p.temporal.motion_frac_max:
                    cd.rejected = True
                    cd.reasons.append(f"motion after alignment ({100 * frac:.1f} % of footprint)")
            if not cd.rejected and verdicts is not None:
                surround_apply(cd, verdicts[idx], p.surround)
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
            cw = class_weights(p)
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
                blend_cell_probs(cd, w_cell)
        t = tick("classification", t)
        for cd in to_classify:
            cd.relaxed = attempt
        kept = score_filter(to_classify, classifier is not None, p, rejected)
        result_sites.extend(kept)
        if attempt:
            break
        if secs_first is None:
            secs_first, acc_first = sec, acc
        best_w = max((expected_weight(cd, p) for cd in kept), default=0.0)
        if kept and best_w >= p.ranking.relax_below_weight:
            break
    assert sec is not None and acc is not None
    if secs_first is not None and acc_first is not None:
        sec, acc = secs_first, acc_first  # maps of the primary pass for the result
    t = time.perf_counter()
    sites = rank_sites(result_sites, sec, acc, k, gsd_m, len_a, wid_a, previous, hom_a, p,
                  (frame.shape[1], frame.shape[0]))
    rej_sites = tuple(to_site(cd, k, gsd_m, p, 0.0, 0.0) for cd in rejected[:50])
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


@lru_cache(maxsize=1)
def _default_cell_model() -> CellModel | None:
    return load_cell_model()
