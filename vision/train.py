"""Training and evaluation of the site classifier and of the whole site selection (pure
functions on arrays; the CLI reads the files).

Sub-classes (merged into :data:`vision.params.CLASS_NAMES` after the PNN):
Dubai coarse ids 3 water, 4 road, 5 building, 8 bare soil, 9 vegetation (unspecified,
merged into *trees*: vegetation of unknown height is treated as the less suitable class);
detectree tree canopy -> trees; detectree non-tree pixels that are green (excess green
2G - R - B above a threshold) -> grass (a weak label: Swiss suburban lawns and fields);
synthetic frames (the procedural simulator world seen by its camera, exact labels in the same
coarse ids as Dubai: 1 grass, 2 trees, 3 water, 4 road, 5 building, 8 bare soil) -> one
``*_synth`` sub-class per coarse class (vehicles, people and unlabelled pixels ignored).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from vision.acceptance import feasibility, footprint_polygon
from vision.classifier import PnnClassifier, class_index, confusion, fit_pnn, scores
from vision.features import feature_weights, frame_stats, site_features
from vision.params import CLASS_NAMES, AcceptanceParams, FeatureParams, SelectionParams

log = logging.getLogger(__name__)

SUBCLASSES: tuple[tuple[str, str], ...] = (
    ("water_dubai", "water"),
    ("road_dubai", "road"),
    ("building_dubai", "building"),
    ("bare_soil_dubai", "bare_soil"),
    ("vegetation_dubai", "trees"),
    ("trees_swiss", "trees"),
    ("grass_swiss", "grass"),
    ("grass_synth", "grass"),
    ("trees_synth", "trees"),
    ("water_synth", "water"),
    ("road_synth", "road"),
    ("building_synth", "building"),
    ("bare_soil_synth", "bare_soil"),
)
SUB_NAMES = tuple(s for s, _ in SUBCLASSES)
SUB_TO_CLASS = tuple(class_index(c) for _, c in SUBCLASSES)
DUBAI_SUB = {3: 0, 4: 1, 5: 2, 8: 3, 9: 4}
SYNTH_SUB = {
    1: SUB_NAMES.index("grass_synth"), 2: SUB_NAMES.index("trees_synth"),
    3: SUB_NAMES.index("water_synth"), 4: SUB_NAMES.index("road_synth"),
    5: SUB_NAMES.index("building_synth"), 8: SUB_NAMES.index("bare_soil_synth"),
    9: SUB_NAMES.index("trees_synth"),
}
SAFE_ID = 8


@dataclass(frozen=True, slots=True)
class LabelledImage:
    """One labelled image: (h, w, 3) uint8 BGR, (h, w) uint8 label map in sub-class indices
    (255 = ignore), an id used to split by image; ``side_range_px`` (min, max) side of the
    sampled training squares (None = the default 10-40 px of the ~1 m/px tiles; synthetic
    frames use footprint widths of 1.5-4 m at their GSD); ``domain`` ("real"/"synthetic") for
    per-domain scores."""

    image_bgr: np.ndarray
    sub_labels: np.ndarray
    image_id: str
    side_range_px: tuple[int, int] | None = None
    domain: str = "real"


def dubai_sub_labels(mask_coarse: np.ndarray) -> np.ndarray:
    """Coarse Dubai ids -> sub-class indices (255 elsewhere)."""
    lut = np.full(256, 255, np.uint8)
    for cid, sub in DUBAI_SUB.items():
        lut[cid] = sub
    return lut[mask_coarse]


def synthetic_sub_labels(labels_gt: np.ndarray) -> np.ndarray:
    """Simulator coarse class ids (sitl.world: 1 grass, 2 trees, 3 water, 4 road, 5 building,
    8 bare soil, 9 vegetation) -> ``*_synth`` sub-class indices (255 elsewhere: vehicles,
    people, off-world)."""
    lut = np.full(256, 255, np.uint8)
    for cid, sub in SYNTH_SUB.items():
        lut[cid] = sub
    return lut[np.asarray(labels_gt, np.uint8)]


def synthetic_side_range_px(gsd_m: float, widths_m: tuple[float, float] = (1.5, 4.0)) -> tuple[
    int, int
]:
    """(min, max) training square side in px of footprint widths ``widths_m`` at ``gsd_m``."""
    lo = max(8, int(round(widths_m[0] / gsd_m)))
    return lo, max(lo, int(round(widths_m[1] / gsd_m)))


def detectree_sub_labels(image_bgr: np.ndarray, tree_mask: np.ndarray, exg_min: float = 20.0):
    """Tree mask 1 -> trees_swiss; non-tree green pixels -> grass_swiss; else 255."""
    b, g, r = (image_bgr[:, :, i].astype(np.int32) for i in range(3))
    exg = 2 * g - r - b
    out = np.full(tree_mask.shape, 255, np.uint8)
    out[tree_mask == 1] = SUB_NAMES.index("trees_swiss")
    out[(tree_mask == 0) & (exg > exg_min)] = SUB_NAMES.index("grass_swiss")
    return out


def sample_patches(
    item: LabelledImage, rng: np.random.Generator, n_per_sub: int = 40,
    side_range_px: tuple[int, int] = (10, 40), purity: float = 0.9, tries: int = 4000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random square patches whose pixels are >= ``purity`` one sub-class.
    Returns centres (N, 2) xy, sides (N,), sub labels (N,)."""
    lab = item.sub_labels
    h, w = lab.shape
    sides = rng.integers(side_range_px[0], side_range_px[1] + 1, tries)
    sides = np.minimum(sides, min(h, w) - 1)
    cx = rng.uniform(0, 1, tries) * (w - sides) + sides / 2.0
    cy = rng.uniform(0, 1, tries) * (h - sides) + sides / 2.0
    x0 = np.round(cx - sides / 2.0).astype(int).clip(0, w - 1)
    y0 = np.round(cy - sides / 2.0).astype(int).clip(0, h - 1)
    x1 = np.minimum(x0 + sides, w)
    y1 = np.minimum(y0 + sides, h)
    area = (x1 - x0) * (y1 - y0)
    best_frac = np.zeros(tries)
    best_sub = np.full(tries, -1)
    for s in np.unique(lab[lab != 255]):
        sat = cv2.integral((lab == s).astype(np.uint8), sdepth=cv2.CV_32S)
        cnt = sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]
        frac = cnt / np.maximum(area, 1)
        better = frac > best_frac
        best_frac[better] = frac[better]
        best_sub[better] = s
    keep_c, keep_s, keep_l = [], [], []
    for s in np.unique(best_sub[best_sub >= 0]):
        idx = np.flatnonzero((best_sub == s) & (best_frac >= purity))[:n_per_sub]
        keep_c.append(np.stack([cx[idx], cy[idx]], axis=1))
        keep_s.append(sides[idx])
        keep_l.append(np.full(len(idx), s))
    if not keep_c:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(keep_c), np.concatenate(keep_s), np.concatenate(keep_l).astype(np.int64)


def dataset_features(
    items: Sequence[LabelledImage], params: FeatureParams, seed: int = 0, n_per_sub: int = 40,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features (N, F), sub labels (N,), group (image index) (N,) of sampled patches."""
    rng = np.random.default_rng(seed)
    feats, subs, groups = [], [], []
    for gi, item in enumerate(items):
        side_range = item.side_range_px or (10, 40)
        centres, sides, labels = sample_patches(
            item, rng, n_per_sub=n_per_sub, side_range_px=side_range
        )
        if len(labels) == 0:
            continue
        stats = frame_stats(item.image_bgr)
        for side in np.unique(sides):
            sel = sides == side
            feats.append(
                site_features(item.image_bgr, centres[sel], float(side), stats, params)
            )
            subs.append(labels[sel])
            groups.append(np.full(int(sel.sum()), gi))
    return np.concatenate(feats), np.concatenate(subs), np.concatenate(groups)


def mined_features(
    items: Sequence[LabelledImage], params: FeatureParams,
    widths_px: Sequence[float] = (10.0, 15.0, 20.0), aspect: float = 8.0 / 3.0,
    buffer_frac: float = 0.2, purity: float = 0.9, max_per_image: int = 120,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cascade-aware samples: run the geometric stages (no classifier) on each labelled image
    at a few footprint sizes and take the squares the classifier would see at run time,
    labelled by the mask (squares below ``purity`` of one sub-class are skipped). The PNN then
    learns the distribution that actually reaches it (edge-free regions), not random patches.
    Returns features (N, F), sub labels (N,), group (image index) (N,)."""
    from vision.selection import select_sites

    feats, subs, groups = [], [], []
    for gi, item in enumerate(items):
        if item.side_range_px is not None:  # the mining sizes are for the ~1 m/px tiles
            continue
        lab = item.sub_labels
        stats = frame_stats(item.image_bgr)
        sats = {
            int(sv): cv2.integral((lab == sv).astype(np.uint8), sdepth=cv2.CV_32S)
            for sv in np.unique(lab[lab != 255])
        }
        centres, labels = [], []
        widths = []
        for wid in widths_px:
            sp = SelectionParams(
                footprint_length_m=wid * aspect, footprint_width_m=wid,
                buffer_m=max(1.0, buffer_frac * wid), max_classified=200, max_squares=5,
                squares_per_width=2.0, acceptance=AcceptanceParams(max_candidates=200),
            )
            sp = _with_max_sites(sp, 100)
            try:
                res = select_sites(item.image_bgr, 1.0, sp, classifier=None)
            except ValueError:
                continue
            h, w = lab.shape
            side = int(round(wid))
            for site in res.sites:
                th = np.deg2rad(site.heading_deg)
                ax = np.array([np.sin(th), -np.cos(th)])
                length = wid * aspect
                n_sq = int(min(5, np.ceil(2.0 * length / wid - 0.25)))
                offs = (np.arange(n_sq) - (n_sq - 1) / 2.0) * (length - wid) / max(1, n_sq - 1)
                for o in offs:
                    cx, cy = np.asarray(site.center_px) + o * ax
                    x0, y0 = int(round(cx - side / 2)), int(round(cy - side / 2))
                    x1, y1 = x0 + side, y0 + side
                    if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
                        continue
                    best, frac = -1, 0.0
                    for sv, sat in sats.items():
                        cnt = sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]
                        f = cnt / float(side * side)
                        if f > frac:
                            best, frac = sv, f
                    if frac >= purity:
                        centres.append((cx, cy))
                        labels.append(best)
                        widths.append(wid)
        if not centres:
            continue
        c_arr, l_arr, w_arr = np.array(centres), np.array(labels), np.array(widths)
        rng = np.random.default_rng(gi)
        keep = rng.permutation(len(l_arr))[:max_per_image]
        c_arr, l_arr, w_arr = c_arr[keep], l_arr[keep], w_arr[keep]
        for wid in np.unique(w_arr):
            sel = w_arr == wid
            feats.append(site_features(item.image_bgr, c_arr[sel], float(wid), stats, params))
            subs.append(l_arr[sel])
            groups.append(np.full(int(sel.sum()), gi))
    if not feats:
        n = 0
        return np.zeros((n, 0), np.float32), np.zeros(n, np.int64), np.zeros(n, np.int64)
    return np.concatenate(feats), np.concatenate(subs).astype(np.int64), np.concatenate(groups)


def _with_max_sites(sp, n: int):
    return replace(sp, ranking=replace(sp.ranking, max_sites=n, min_separation_factor=0.0))


@dataclass(frozen=True, slots=True)
class TrainReport:
    model: PnnClassifier
    heldout_model: PnnClassifier
    confusion: np.ndarray  # (C, C) held-out, rows truth
    scores: dict[str, float]
    cv_error: dict[float, float]
    n_train: int
    n_test: int
    heldout_ids: tuple[str, ...]
    confusion_by_domain: dict[str, np.ndarray] = field(default_factory=dict)  # held-out, per
    # LabelledImage.domain ("real", "synthetic")


def train_classifier(
    items: Sequence[LabelledImage], heldout: Sequence[bool], params: FeatureParams,
    seed: int = 0, n_per_sub: int = 40, n_components: int = 15, mine: bool = False,
    refit_all: bool = True,
) -> TrainReport:
    """Fit on the non-held-out images, score on the held-out images (split by image), then
    refit on all images for the shipped model (same sigma search)."""
    feats, subs, groups = dataset_features(items, params, seed, n_per_sub)
    if mine:
        mf, ms, mg = mined_features(items, params)
        if len(ms):
            feats = np.concatenate([feats, mf])
            subs = np.concatenate([subs, ms])
            groups = np.concatenate([groups, mg])
    s2c = np.asarray(SUB_TO_CLASS)
    is_test = np.asarray(heldout, bool)[groups]
    # sigma by CV on the real images only (synthetic frames are a training aid), one-SE rule
    real = np.array([it.domain == "real" for it in items])[groups]
    held_model, cv = fit_pnn(
        feats[~is_test], subs[~is_test], SUB_NAMES, SUB_TO_CLASS, groups[~is_test],
        n_components=n_components, seed=seed, weights=feature_weights(params),
        cv_mask=real[~is_test], one_se=True,
    )
    pred = held_model.predict_proba(feats[is_test]).argmax(axis=1)
    conf = confusion(s2c[subs[is_test]], pred)
    domain_of = np.array([it.domain for it in items])[groups[is_test]]
    by_domain = {
        d: confusion(s2c[subs[is_test]][domain_of == d], pred[domain_of == d])
        for d in sorted(set(domain_of.tolist()))
    }
    full_model = held_model
    if refit_all:
        full_model, _ = fit_pnn(
            feats, subs, SUB_NAMES, SUB_TO_CLASS, groups, n_components=n_components, seed=seed,
            weights=feature_weights(params), cv_mask=real, one_se=True,
        )
    ids = tuple(it.image_id for it, h in zip(items, heldout, strict=True) if h)
    return TrainReport(
        full_model, held_model, conf, scores(conf), cv, int((~is_test).sum()),
        int(is_test.sum()), ids, by_domain,
    )


# ----------------------------------------------------------------------------- site eval


def safe_placements(
    safe: np.ndarray, length_px: float, width_px: float, n_orientations: int,
    min_safe_frac: float = 0.99,
) -> np.ndarray:
    """(n, h, w) bool: placements whose footprint is >= ``min_safe_frac`` safe pixels.

    Uses the acceptance machinery with a tolerance: unsafe count <= (1 - frac) * area."""
    unsafe = (~safe).astype(np.uint8)
    from vision.acceptance import _rotation, box_counts, rect_size_px

    h, w = unsafe.shape
    L, W = rect_size_px(length_px, width_px)
    tol = int(np.floor((1.0 - min_safe_frac) * L * W))
    n = n_orientations
    half = n // 2
    out = np.zeros((n, h, w), bool)
    for k in range(half):
        t = 180.0 * k / n
        if k == 0:
            sat = cv2.integral(unsafe, sdepth=cv2.CV_32S)
            out[0] = box_counts(sat, L, W) <= tol
            out[half] = box_counts(sat, W, L) <= tol
            continue
        m, (cw, ch) = _rotation((h, w), t)
        rot = cv2.warpAffine(unsafe, m, (cw, ch), flags=cv2.INTER_NEAREST, borderValue=1)
        sat = cv2.integral(rot, sdepth=cv2.CV_32S)
        minv = cv2.invertAffineTransform(m)
        for idx, (rows, cols) in ((k, (L, W)), (k + half, (W, L))):
            ok = (box_counts(sat, rows, cols) <= tol).astype(np.uint8)
            out[idx] = cv2.warpAffine(ok, minv, (w, h), flags=cv2.INTER_NEAREST) > 0
    return out


def polygon_pixels(polygon_px: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    """(ys, xs) of the pixels whose centres lie strictly inside the rectangle ``polygon_px``
    (4 corners in order)."""
    poly = np.asarray(polygon_px, np.float64)
    c = poly.mean(axis=0)
    e1, e2 = poly[1] - poly[0], poly[2] - poly[1]
    l1, l2 = np.hypot(*e1), np.hypot(*e2)
    u1, u2 = e1 / max(l1, 1e-9), e2 / max(l2, 1e-9)
    x0, y0 = np.floor(poly.min(axis=0)).astype(int)
    x1, y1 = np.ceil(poly.max(axis=0)).astype(int)
    yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
    dx, dy = xx - c[0], yy - c[1]
    inside = (np.abs(dx * u1[0] + dy * u1[1]) < l1 / 2 + 1e-6) & (
        np.abs(dx * u2[0] + dy * u2[1]) < l2 / 2 + 1e-6
    )
    return yy[inside], xx[inside]


def polygon_safe_fraction(safe: np.ndarray, polygon_px: Sequence[Sequence[float]]) -> float:
    """Fraction of the pixels under the rectangle ``polygon_px`` that are ``safe``
    (pixels outside the frame count as not safe)."""
    h, w = safe.shape
    ys, xs = polygon_pixels(polygon_px)
    if len(ys) == 0:
        return 0.0
    inside = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
    return int(np.count_nonzero(safe[ys[inside], xs[inside]])) / len(ys)


@dataclass(frozen=True, slots=True)
class ImageEval:
    image_id: str
    has_safe_footprint: bool
    n_sites: int
    top1_safe_frac: float | None
    top1_class_true: str | None  # majority coarse label under the top-1 footprint
    top1_on_building: bool
    unsafe_candidate_frac: float | None
    safe_recall: float | None
    top1_safe: bool


def evaluate_image(
    image_id: str, mask_coarse: np.ndarray, sites: Sequence, feasible: np.ndarray | None,
    scale: float, length_px: float, width_px: float, n_orientations: int,
) -> ImageEval:
    """Score one image's selection against its coarse mask (8 = safe)."""
    safe = mask_coarse == SAFE_ID
    gt = safe_placements(safe, length_px, width_px, n_orientations)
    has_safe = bool(gt.any())
    top_frac = None
    top_cls = None
    on_bldg = False
    unsafe_frac = None
    if sites:
        top = sites[0]
        top_frac = polygon_safe_fraction(safe, top.polygon_px)
        bfrac = polygon_safe_fraction(mask_coarse == 5, top.polygon_px)
        on_bldg = bfrac > 0.2
        fracs = {}
        for cid in (3, 4, 5, 8, 9):
            fracs[cid] = polygon_safe_fraction(mask_coarse == cid, top.polygon_px)
        best = max(fracs, key=lambda c: fracs[c])
        top_cls = {3: "water", 4: "road", 5: "building", 8: "bare_soil", 9: "vegetation"}[best]
        union = np.zeros(safe.shape, np.uint8)
        for s in sites:
            ys, xs = polygon_pixels(s.polygon_px)
            ok = (ys >= 0) & (ys < safe.shape[0]) & (xs >= 0) & (xs < safe.shape[1])
            union[ys[ok], xs[ok]] = 1
        area = int(union.sum())
        unsafe_frac = float(np.count_nonzero(union.astype(bool) & ~safe)) / max(1, area)
    recall = None
    if feasible is not None and has_safe:
        h, w = safe.shape
        anyf = np.asarray(feasible.any(axis=0), np.uint8)
        up = cv2.resize(anyf, (w, h), interpolation=cv2.INTER_NEAREST) > 0
        gt_any = gt.any(axis=0)
        recall = float(np.count_nonzero(up & gt_any)) / max(1, int(gt_any.sum()))
    return ImageEval(
        image_id, has_safe, len(sites), top_frac, top_cls, on_bldg, unsafe_frac, recall,
        bool(top_frac is not None and top_frac >= 0.99),
    )


def summarise(evals: Sequence[ImageEval]) -> dict[str, float | int]:
    """Aggregate metrics over images (see the CLI help for the definitions)."""
    with_safe = [e for e in evals if e.has_safe_footprint]
    without = [e for e in evals if not e.has_safe_footprint]
    top1 = sum(e.top1_safe for e in with_safe)
    unsafe = [e.unsafe_candidate_frac for e in evals if e.unsafe_candidate_frac is not None]
    rec = [e.safe_recall for e in with_safe if e.safe_recall is not None]
    return {
        "n_images": len(evals),
        "n_with_safe_footprint": len(with_safe),
        "top1_safe": top1,
        "top1_safe_rate": top1 / max(1, len(with_safe)),
        "top1_on_building": sum(e.top1_on_building for e in evals),
        "top1_safe_rate_all_images_with_sites": (
            sum(e.top1_safe for e in evals if e.n_sites) / max(1, sum(1 for e in evals if e.n_sites))
        ),
        "mean_unsafe_candidate_area_frac": float(np.mean(unsafe)) if unsafe else float("nan"),
        "mean_safe_free_area_recall": float(np.mean(rec)) if rec else float("nan"),
        "n_without_safe_footprint": len(without),
        "correct_no_site": sum(1 for e in without if e.n_sites == 0),
        "images_with_safe_but_no_site": sum(1 for e in with_safe if e.n_sites == 0),
    }


__all__ = [
    "CLASS_NAMES", "LabelledImage", "SUB_NAMES", "SUB_TO_CLASS", "TrainReport", "ImageEval",
    "dataset_features", "detectree_sub_labels", "dubai_sub_labels", "evaluate_image",
    "feasibility", "footprint_polygon", "polygon_safe_fraction", "safe_placements",
    "sample_patches", "summarise", "train_classifier",
]
