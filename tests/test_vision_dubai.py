"""Site selection scored on the real Dubai tiles (~1 m/px; footprint 15x40 m, buffer 3 m;
bare soil = safe). A footprint is safe when >= 99 % of its pixels are bare soil."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from vision.classifier import load_default
from vision.params import SelectionParams
from vision.selection import select_sites
from vision.train import evaluate_image, polygon_safe_fraction, safe_placements, summarise


def test_safe_footprint_ground_truth_exact():
    safe = np.zeros((30, 30), bool)
    safe[5:25, 10:16] = True  # 20 x 6 safe strip
    gt = safe_placements(safe, 20.0, 6.0, 8)
    assert np.count_nonzero(gt[0]) == 1 and not gt[4].any()
    poly = ((10.0 - 0.5, 5.0 - 0.5), (16.0 - 0.5, 5 - 0.5), (16 - 0.5, 25 - 0.5), (9.5, 24.5))
    assert polygon_safe_fraction(safe, poly) == 1.0


def test_dubai_eval_top1_safe_and_never_a_building(aerial_data: Path):
    root = aerial_data / "labelled" / "dubai"
    clf = load_default()
    params = SelectionParams(footprint_length_m=40.0, footprint_width_m=15.0, buffer_m=3.0)
    evals = []
    for img_path in sorted((root / "images").glob("*.jpg")):
        frame = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(root / "masks_coarse" / (img_path.stem + ".png")),
                          cv2.IMREAD_UNCHANGED)
        res = select_sites(frame, 1.0, params, classifier=clf)
        evals.append(evaluate_image(img_path.stem, mask, res.sites, None, res.scale, 40.0, 15.0,
                                    8))
    s = summarise(evals)
    assert s["n_images"] == 45 and s["n_with_safe_footprint"] == 45
    # measured 43/45 = 95.6 % with the shipped model and default parameters; NB: sensitive to
    # the Canny cap hi_max (250 -> 40/45, 350 -> 41/45 with one roof top-1)
    assert s["top1_safe_rate"] >= 0.95
    assert s["top1_on_building"] == 0
