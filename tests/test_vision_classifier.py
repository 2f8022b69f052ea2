"""PNN site classifier: held-out split by image on the real Dubai tiles, save/load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.cli_vision import _load_labelled, heldout_split
from vision.classifier import SEVERITY, PnnClassifier, load_default, pnn_posteriors, site_risk
from vision.params import CLASS_NAMES, FeatureParams
from vision.train import train_classifier


@pytest.fixture(scope="module")
def labelled(aerial_data: Path):
    return _load_labelled(aerial_data / "labelled")


def test_heldout_accuracy_and_severity(labelled):
    held = heldout_split([it.image_id for it in labelled])
    assert sum(held) == 11
    rep = train_classifier(labelled, held, FeatureParams(), seed=0, n_per_sub=30, refit_all=False)
    # measured: ~74 % accuracy, severity-weighted error ~0.07 (80 patches/class/image)
    assert rep.scores["accuracy"] >= 0.68
    assert rep.scores["severity_weighted_error"] <= 0.10
    assert rep.n_test > 500 and rep.confusion.sum() == rep.n_test
    # buildings taken for bare soil: the worst confusion, kept below a quarter of buildings
    b, s = CLASS_NAMES.index("building"), CLASS_NAMES.index("bare_soil")
    assert rep.confusion[b, s] / rep.confusion[b].sum() < 0.25
    assert rep.heldout_model.sigma in rep.cv_error


def test_shipped_model_loads_and_roundtrips():
    model = load_default()
    assert model.train.shape[1] == 15 and 0.05 < model.sigma < 5
    again = PnnClassifier.from_bytes(model.save_bytes())
    x = np.random.default_rng(0).normal(size=(5, model.mean.shape[0])).astype(np.float32)
    x = x * model.scale + model.mean
    assert np.allclose(model.predict_proba(x), again.predict_proba(x), atol=1e-3)
    assert np.allclose(model.predict_proba(x).sum(axis=1), 1.0)


def test_pnn_parzen_exact_two_points():
    train = np.array([[0.0, 0.0], [2.0, 0.0]], np.float32)
    sub = np.array([0, 1])
    s2c = np.array([CLASS_NAMES.index("water"), CLASS_NAMES.index("road")])
    p = pnn_posteriors(np.array([[0.5, 0.0]], np.float32), train, sub, s2c, 2, 1.0)
    k0, k1 = np.exp(-0.25 / 2), np.exp(-2.25 / 2)
    assert p[0, CLASS_NAMES.index("water")] == pytest.approx(k0 / (k0 + k1), rel=1e-5)


def test_severity_matrix_people_first():
    g, b, bare, road = (CLASS_NAMES.index(c) for c in ("grass", "building", "bare_soil", "road"))
    assert SEVERITY[b, g] == SEVERITY.max() == 1.0
    assert SEVERITY[road, g] > SEVERITY[CLASS_NAMES.index("trees"), g]
    assert np.all(np.diag(SEVERITY) == 0)
    probs = np.zeros((1, len(CLASS_NAMES)))
    probs[0, bare], probs[0, b] = 0.7, 0.3
    pred, risk = site_risk(probs)
    assert pred[0] == bare and risk[0] == pytest.approx(0.3)
