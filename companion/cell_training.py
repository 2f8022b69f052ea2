"""`forcedland train-classifier --cells`: train the cell surface model (vision.texture) and
compare it with the PNN baseline and a gradient-boosting learner on real imagery held out
by image (file I/O here; the fitting in vision.train_cells).

Training images (nothing held out is in them): the composed worlds of the ``tune`` split
(Manila, OSBS, Brazil-top, SJER-left textures; seeds 1-10) seen at 5 cm/px, the Dubai tiles
except parts 003 and 007, the procedural simulator worlds 1000-1007 (2 frames each, the
classifier's synthetic training seeds). Of these, :data:`VALIDATION` (tune seeds 9-10, Dubai
parts 008/009) is kept out of the fit: the choices (learner, augmentation) are made on it;
then the chosen learner and the comparison one are fitted again on every training image.
The fit images are used as taken and colour-jittered (a photometric augmentation, gamma /
saturation / blur / noise, lost on validation: accuracy 86.3 vs 87.9 %, and across domains).
Held out (real imagery, by image; printed once, never used for a choice): Dubai parts 003 and
007 of every tile; the ``report`` split worlds 101-106 (Dutch and Swiss orthophoto textures,
Brazil-bottom, SJER-right).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from vision.classifier import confusion, load_default, scores
from vision.params import CLASS_NAMES, FeatureParams

DUBAI_HELDOUT = ("part_003", "part_007")
DUBAI_GSD_M = 0.25  # nominal: a 1 m cell is 4 px of the ~1 m/px satellite tiles' grid...


def _dubai(data: Path, heldout: bool) -> list[Any]:
    import cv2

    from vision.train_cells import CellImage

    root = data / "dubai" if (data / "dubai").is_dir() else data
    out = []
    for img_path in sorted((root / "images").glob("*.jpg")):
        if img_path.stem.endswith(DUBAI_HELDOUT) != heldout:
            continue
        mask = cv2.imread(str(root / "masks_coarse" / (img_path.stem + ".png")),
                          cv2.IMREAD_UNCHANGED)
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        if img is None or mask is None:
            continue
        out.append(CellImage(img, mask, DUBAI_GSD_M, img_path.stem))
    return out


def _worlds(split: str, seeds: tuple[int, ...]) -> list[Any]:
    import cv2

    from sitl.realworld import FRAME_GSD_M, world_set
    from vision.train_cells import CellImage

    out = []
    for w in world_set(split, seeds):
        f = w.gsd_m / FRAME_GSD_M
        lab = cv2.resize(w.labels, None, fx=f, fy=f, interpolation=cv2.INTER_NEAREST)
        out.append(CellImage(w.frame(), lab, FRAME_GSD_M, w.name))
    return out


def _synthetic(n_worlds: int) -> list[Any]:
    from companion.synthetic_frames import SYNTH_SEED0, render_synthetic_frames
    from vision.train_cells import CellImage

    out = []
    for i in range(n_worlds):
        for img, lab, gsd, fid in render_synthetic_frames(SYNTH_SEED0 + i, 2):
            out.append(CellImage(img, lab, float(gsd), fid))
    return out


def _pnn_predict(pnn: Any, items: list[Any], cell_m: float, max_per_image: int,
                 seed: int) -> tuple[np.ndarray, np.ndarray]:
    """PNN baseline on the same held-out cells: a square patch of the cell at its centre."""
    from vision.features import frame_stats, site_features
    from vision.train_cells import cell_samples

    rng = np.random.default_rng(seed)
    truth, pred = [], []
    for it in items:
        _, y, c = cell_samples(it, cell_m)
        if len(y) > max_per_image:
            keep = rng.permutation(len(y))[:max_per_image]
            y, c = y[keep], c[keep]
        if not len(y):
            continue
        f = site_features(it.image_bgr, c, cell_m / it.gsd_m, frame_stats(it.image_bgr),
                          FeatureParams())
        truth.append(y)
        pred.append(pnn.predict_proba(f).argmax(axis=1))
    return np.concatenate(truth), np.concatenate(pred)


def _line(name: str, truth: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    sc = scores(confusion(truth, pred))
    print(f"  {name:28s} accuracy {100 * sc['accuracy']:6.2f} %   severity-weighted "
          f"{100 * sc['severity_weighted_score']:6.2f} %   ({len(truth)} cells)")
    return sc


VALIDATION = ("/s9", "/s10", "part_008", "part_009")
"""Training images kept out of the fit to make the choices on (learner, augmentation):
tuning-split worlds of seeds 9 and 10, Dubai parts 008 and 009 of every tile. The held-out
images below never drive a choice; their figures are printed once, at the end."""


def _is_validation(group: str) -> bool:
    return group.endswith(VALIDATION)


def train_cells(data: Path, out: Path | None, seed: int = 0, cell_m: float = 1.0,
                hgb: bool = True) -> int:
    import cv2

    from vision.texture import CELL_MODEL, MODEL_COLUMNS
    from vision.train_cells import dataset, fit_mlp, fit_trees, jitter

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    images = _worlds("tune", tuple(range(1, 11))) + _dubai(data, heldout=False) + _synthetic(8)
    tests = {"dubai 003/007": _dubai(data, heldout=True),
             "report worlds 101-106": _worlds("report", tuple(range(101, 107)))}
    if not tests["dubai 003/007"]:
        print(f"no Dubai tiles under {data}", file=sys.stderr)
        return 2
    fit_imgs = [it for it in images if not _is_validation(it.group)]
    val_imgs = [it for it in images if _is_validation(it.group)]
    train = fit_imgs + [jitter(it, rng) for it in fit_imgs]
    x, y, _ = dataset(train, cell_m, seed=seed)
    print(f"cell model training: {len(fit_imgs)} images x 2 (as taken, colour-jittered), "
          f"{len(y)} cells ("
          f"{', '.join(f'{c} {n}' for c, n in zip(CLASS_NAMES, np.bincount(y, minlength=6), strict=True))}"
          f"); validation {len(val_imgs)} training images ({', '.join(VALIDATION)})")
    mlp = fit_mlp(x, y, seed=seed)
    trees = fit_trees(x, y, seed=seed) if hgb else None
    xv, yv, _ = dataset(val_imgs, cell_m, max_per_image=400, seed=seed)
    print("validation (training images kept out of the fit; the choices were made here):")
    _line("cell MLP (shipped)", yv, mlp.predict_proba(xv).argmax(axis=1))
    if trees is not None:
        _line("HistGradientBoosting", yv,
              trees.predict(xv[:, list(MODEL_COLUMNS)]).astype(int))  # type: ignore[attr-defined]
    # the choices made, the shipped model (and the comparison learner) are fitted again on
    # every training image, validation included (a fresh generator: the jittered copies are
    # those of a run without the validation step)
    rng_all = np.random.default_rng(seed)
    train_all = images + [jitter(it, rng_all) for it in images]
    x, y, _ = dataset(train_all, cell_m, seed=seed)
    print(f"refit on every training image ({len(images)} x 2, {len(y)} cells)")
    mlp = fit_mlp(x, y, seed=seed)
    trees = fit_trees(x, y, seed=seed) if hgb else None
    pnn = load_default()
    all_t: dict[str, list[np.ndarray]] = {"pnn": [], "mlp": [], "hgb": [], "truth": [],
                                          "pnn_truth": []}
    for name, items in tests.items():
        xt, yt, _ = dataset(items, cell_m, max_per_image=400, seed=seed)
        pt, pp = _pnn_predict(pnn, items, cell_m, 400, seed)
        print(f"held out by image (reported once): {name}")
        _line("baseline HSV+Gabor PCA PNN", pt, pp)
        pm = mlp.predict_proba(xt).argmax(axis=1)
        _line("cell MLP (shipped)", yt, pm)
        if trees is not None:
            ph = trees.predict(xt[:, list(MODEL_COLUMNS)]).astype(int)  # type: ignore[attr-defined]
            _line("HistGradientBoosting", yt, ph)
            all_t["hgb"].append(ph)
        all_t["pnn"].append(pp)
        all_t["pnn_truth"].append(pt)
        all_t["mlp"].append(pm)
        all_t["truth"].append(yt)
    cat = {k: np.concatenate(v) for k, v in all_t.items() if v}
    print("all held-out real imagery:")
    b = _line("baseline HSV+Gabor PCA PNN", cat["pnn_truth"], cat["pnn"])
    m = _line("cell MLP (shipped)", cat["truth"], cat["mlp"])
    h = _line("HistGradientBoosting", cat["truth"], cat["hgb"]) if "hgb" in cat else None

    conf = confusion(cat["truth"], cat["mlp"])
    print("shipped model confusion (rows truth, cols predicted):")
    print(" " * 10 + " ".join(f"{c[:9]:>9s}" for c in CLASS_NAMES))
    for c, row in zip(CLASS_NAMES, conf, strict=True):
        print(f"{c[:9]:>10s}" + " ".join(f"{v:9d}" for v in row))
    path = out or Path(__file__).resolve().parents[1] / "vision" / "models" / CELL_MODEL
    path.write_bytes(mlp.save_bytes())
    print(f"cell model -> {path} ({path.stat().st_size} bytes); {time.perf_counter() - t0:.0f} s")

    summary = {"baseline_accuracy": b["accuracy"],
               "baseline_severity_weighted": b["severity_weighted_score"],
               "shipped_accuracy": m["accuracy"],
               "shipped_severity_weighted": m["severity_weighted_score"]}
    if h is not None:
        summary.update(hgb_accuracy=h["accuracy"], hgb_severity_weighted=h["severity_weighted_score"])
    print(json.dumps(summary))
    return 0
