"""Ranking of the classified candidates: surroundings verdicts, class posteriors, the score
filter and the final score class suitability x (1 - risk) x geometry (margin, surroundings,
alternatives, distance to the image centre, track persistence), greedy with a minimum
separation; candidates to :class:`vision.types.Site`.
"""

from __future__ import annotations

import cv2
import numpy as np

from vision.candidates import Candidate
from vision.classifier import site_risk
from vision.params import CLASS_NAMES
from vision.surroundings import Assessment
from vision.types import Site

__all__ = ["blend_cell_probs", "class_weights", "expected_weight", "rank_sites", "score_filter",
           "surround_apply", "to_site"]


def surround_apply(cd: Candidate, a: Assessment, sp) -> None:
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


def blend_cell_probs(cd: Candidate, w: float) -> None:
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


def class_weights(p) -> np.ndarray:
    cw = p.ranking.class_weights
    return np.array([float(cw.get(name, 0.0)) for name in CLASS_NAMES])


def expected_weight(cd: Candidate, p) -> float:
    return 1.0 if cd.probs is None else float(cd.probs @ class_weights(p))


def score_filter(cands: list[Candidate], classified: bool, p, rejected: list[Candidate]) -> list[Candidate]:
    """Drop candidates whose most likely class has weight 0 (roofs never) or whose expected
    class weight is below ``min_class_weight``."""
    if not classified:
        return list(cands)
    weights = class_weights(p)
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


def rank_sites(cands, sec, acc, k, gsd_m, len_a, wid_a, previous, hom_a, p, size_wh):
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
    weights = class_weights(p)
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
    chosen: list[tuple[float, float, Candidate]] = []
    for item in scored:
        cd = item[2]
        if all(np.hypot(cd.r - o[2].r, cd.c - o[2].c) >= sep for o in chosen):
            chosen.append(item)
        if len(chosen) >= rp.max_sites:
            break
    return tuple(to_site(cd, k, gsd_m, p, s, r) for s, r, cd in chosen)


def to_site(cd: Candidate, k, gsd_m, p, suit: float, risk: float) -> Site:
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
