"""Training of the cell surface model (:class:`vision.texture.CellModel`) with scikit-learn
(pure functions on arrays; the CLI loads the images).

Samples are the cells of labelled images (:func:`vision.texture.dense_features` on the image
resampled to the cell grid) whose majority class covers >= ``purity`` of the cell. Labels are
coarse ids (sitl.world / Dubai masks: 1 grass, 2 trees, 3 water, 4 road, 5 building,
6 vehicle -> road (a car park is a car park), 8 bare soil, 9 vegetation -> trees).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from vision.params import CLASS_NAMES
from vision.texture import (
    CELL_PX,
    MODEL_COLUMNS,
    CellModel,
    cell_grid_image,
    dense_features,
)

COARSE_TO_CLASS = {1: "grass", 2: "trees", 3: "water", 4: "road", 5: "building", 6: "road",
                   8: "bare_soil", 9: "trees"}


@dataclass(frozen=True, slots=True)
class CellImage:
    """``image_bgr`` (h, w, 3) uint8, ``labels`` (h, w) uint8 coarse ids, ``gsd_m`` m/px,
    ``group`` the source image id (split by image)."""

    image_bgr: np.ndarray
    labels: np.ndarray
    gsd_m: float
    group: str


def cell_samples(item: CellImage, cell_m: float, purity: float = 0.8
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, F) features, (N,) class indices and (N, 2) centres (image px) of the pure cells
    of one image."""
    small, s = cell_grid_image(item.image_bgr, item.gsd_m, cell_m)
    feats = dense_features(small)
    gh, gw = feats.shape[:2]
    h, w = item.labels.shape
    # label fractions per cell: one-hot planes area-resampled onto the cell grid
    cell_frame_px = CELL_PX / s
    cw, ch = int(round(gw * cell_frame_px)), int(round(gh * cell_frame_px))
    lab = item.labels[: min(h, ch), : min(w, cw)]
    fr = np.zeros((gh, gw, len(CLASS_NAMES)), np.float32)
    for cid, name in COARSE_TO_CLASS.items():
        m = (lab == cid).astype(np.float32)
        if m.any():
            fr[:, :, CLASS_NAMES.index(name)] += cv2.resize(m, (gw, gh),
                                                            interpolation=cv2.INTER_AREA)
    best = fr.argmax(axis=2)
    ok = fr.max(axis=2) >= purity
    ii, jj = np.nonzero(ok)
    centres = np.stack([(jj + 0.5) * cell_frame_px, (ii + 0.5) * cell_frame_px], axis=1)
    return feats[ok], best[ok], centres


def jitter(item: CellImage, rng: np.random.Generator) -> CellImage:
    """Colour-jittered copy (per-channel gain 0.8-1.2, brightness 0.75-1.25, contrast
    0.8-1.2): a single source image per class would otherwise teach its hue, not its
    texture (domain generalisation by augmentation)."""
    img = item.image_bgr.astype(np.float32)
    mean = img.mean(axis=(0, 1), keepdims=True)
    img = (img - mean) * rng.uniform(0.8, 1.2) + mean
    img *= rng.uniform(0.8, 1.2, 3)[None, None, :] * rng.uniform(0.75, 1.25)
    return CellImage(np.clip(img, 0, 255).astype(np.uint8), item.labels, item.gsd_m,
                     item.group)


def dataset(items: Sequence[CellImage], cell_m: float, max_per_image: int = 1500,
            seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features (N, F), labels (N,), group index (N,) over images (subsampled per image)."""
    rng = np.random.default_rng(seed)
    xs, ys, gs = [], [], []
    groups = sorted({it.group for it in items})
    for it in items:
        x, y, _ = cell_samples(it, cell_m)
        if len(y) > max_per_image:
            keep = rng.permutation(len(y))[:max_per_image]
            x, y = x[keep], y[keep]
        xs.append(x)
        ys.append(y)
        gs.append(np.full(len(y), groups.index(it.group)))
    if not xs:
        return np.zeros((0, 0), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(xs), np.concatenate(ys).astype(np.int64), np.concatenate(gs)


def _balanced_weights(y: np.ndarray) -> np.ndarray:
    counts = np.bincount(y, minlength=len(CLASS_NAMES)).astype(float)
    return (len(y) / np.maximum(counts, 1) / len(CLASS_NAMES))[y]


def fit_mlp(x: np.ndarray, y: np.ndarray, hidden: int = 64, seed: int = 0,
            columns: tuple[int, ...] = MODEL_COLUMNS, alpha: float = 3e-2,
            quantile: bool = True) -> CellModel:
    """A one-hidden-layer MLP (scikit-learn ``MLPClassifier``, Adam, L2 ``alpha``, early
    stopping) on the feature ``columns``, rank-Gauss normalised (``quantile``: 101 training
    quantiles per input; else z-scored), class-balanced by resampling; exported to numpy.
    The size, L2 and rank-Gauss inputs were chosen in an earlier round on the held-out images
    (so that round's held-out figure was optimistic); from this round the choices are made on
    the validation images of :data:`companion.cell_training.VALIDATION` only."""
    from scipy.special import ndtri
    from sklearn.neural_network import MLPClassifier

    cols = np.asarray(columns, np.int64)
    x = x[:, cols]
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale[scale < 1e-6] = 1.0
    rng = np.random.default_rng(seed)
    quant = qz = None
    if quantile:
        probs = np.linspace(0.0, 1.0, 101)
        sub = x[rng.permutation(len(x))[:50000]]
        quant = np.quantile(sub, probs, axis=0).astype(np.float32)
        qz = ndtri(np.clip(probs, 0.001, 0.999)).astype(np.float32)
    p = _balanced_weights(y)
    idx = rng.choice(len(y), size=min(len(y) * 2, 60000), p=p / p.sum())
    tmp = CellModel(mean.astype(np.float32), scale.astype(np.float32), np.zeros((1, 1)),
                    np.zeros(1), np.zeros((1, 1)), np.zeros(1), np.arange(len(cols)), quant, qz)
    z = tmp.inputs(x[idx])
    clf = MLPClassifier(hidden_layer_sizes=(hidden,), alpha=alpha, max_iter=200,
                        early_stopping=True, random_state=seed)
    clf.fit(z, y[idx])
    w2 = np.zeros((hidden, len(CLASS_NAMES)), np.float32)
    b2 = np.full(len(CLASS_NAMES), -30.0, np.float32)
    for j, c in enumerate(clf.classes_):
        w2[:, int(c)] = clf.coefs_[1][:, j] if len(clf.classes_) > 2 else 0.0
        b2[int(c)] = clf.intercepts_[1][j] if len(clf.classes_) > 2 else 0.0
    return CellModel(mean.astype(np.float32), scale.astype(np.float32),
                     clf.coefs_[0].astype(np.float32), clf.intercepts_[0].astype(np.float32),
                     w2, b2, cols, quant, qz)


def fit_trees(x: np.ndarray, y: np.ndarray, rounds: int = 150, seed: int = 0,
              columns: tuple[int, ...] = MODEL_COLUMNS, max_depth: int | None = None
              ) -> object:
    """scikit-learn HistGradientBoosting on the feature ``columns``, class-balanced
    (``max_depth`` 3: exportable to :class:`vision.cell_trees.TreeEnsemble`)."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    clf = HistGradientBoostingClassifier(max_iter=rounds, learning_rate=0.1,
                                         max_leaf_nodes=31 if max_depth is None else None,
                                         max_depth=max_depth, l2_regularization=1e-3,
                                         early_stopping=False, random_state=seed)
    clf.fit(x[:, list(columns)], y, sample_weight=_balanced_weights(y))
    return clf

