"""Gradient-boosted decision trees (depth <= 3) as plain arrays, evaluated in vectorised numpy.

Trained with scikit-learn's ``HistGradientBoostingClassifier`` at training time only
(:func:`vision.train_cells.fit_trees`, the ``train`` extra); the app reads the arrays and never
imports scikit-learn (~75 MB of resident memory). Prediction is scikit-learn's: per class
``c``, raw score = ``baseline[c]`` + the sum over boosting rounds of the leaf value reached in
the round's tree for class ``c`` (go left when ``x[feature] <= threshold``), softmax over the
classes (Friedman, "Greedy function approximation: a gradient boosting machine", 2001;
multinomial deviance).

Layout (QuickScorer-like, Lucchese et al. 2015, in numpy): every tree is padded to a complete
tree of depth 3 in heap order (node ``i`` has children ``2i+1``, ``2i+2``; a leaf above the
last level becomes a node whose test always holds, with the leaf on both sides) plus one unused
slot: ``feature``/``threshold`` (T, 8). The 8 test outcomes of a tree are one byte
(``np.packbits``), and ``lut`` (T, 256) holds the leaf value that byte leads to. Per frame:
one gather of (N, 8T) inputs, one comparison, one packbits and one (N, T) table look-up; tree
t is round ``t // C``'s tree for class ``t % C``. Inputs must be finite (a NaN goes right).
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

__all__ = ["MAX_DEPTH", "TreeEnsemble"]

MAX_DEPTH = 3  # levels of tests per tree (2^3 - 1 = 7 tests + 1 unused slot = one byte)
_SLOTS = 8
_KEYS = ("tree_feature", "tree_threshold", "tree_lut", "tree_baseline", "columns")


def _floor32(t: np.ndarray) -> np.ndarray:
    """The largest float32 <= each float64 threshold: for float32 inputs ``x <= t`` and
    ``x <= _floor32(t)`` agree exactly."""
    t64 = np.asarray(t, np.float64)
    t32 = t64.astype(np.float32)
    over = t32.astype(np.float64) > t64
    t32[over] = np.nextafter(t32[over], np.float32(-np.inf))
    return t32


def _lut_of_heap(leaf_value: np.ndarray) -> np.ndarray:
    """(256,) leaf value per packed test byte (bit 7 = test of heap node 0, ...; bit 0
    unused) for the (8,) values of the leaves at heap positions 7..14."""
    codes = np.arange(256)
    bits = (codes[:, None] >> (7 - np.arange(_SLOTS))[None, :]) & 1  # (256, 8)
    pos = np.zeros(256, np.int64)
    for _ in range(MAX_DEPTH):
        go_left = bits[np.arange(256), pos] == 1
        pos = np.where(go_left, 2 * pos + 1, 2 * pos + 2)
    return leaf_value[pos - 7].astype(np.float32)


@dataclass(frozen=True, slots=True)
class TreeEnsemble:
    """Boosted depth-3 trees on the feature ``columns`` (K,) of the dense cell features:
    ``feature`` (T, 8) indices into ``columns``, ``threshold`` (T, 8) float32, ``lut``
    (T, 256) leaf values, ``baseline`` (C,) raw-score offsets; T = rounds x C."""

    feature: np.ndarray
    threshold: np.ndarray
    lut: np.ndarray
    baseline: np.ndarray
    columns: np.ndarray

    @property
    def n_classes(self) -> int:
        return len(self.baseline)

    def raw(self, x: np.ndarray) -> np.ndarray:
        """(N, F) features -> (N, C) raw scores (the boosted sums)."""
        n_trees = len(self.feature)
        xc = np.asarray(x[:, self.columns], np.float32)
        passed = xc[:, self.feature.ravel()] <= self.threshold.ravel()  # (N, 8T)
        code = np.packbits(passed, axis=1)  # (N, T) one byte per tree
        vals = self.lut.ravel()[code + (np.arange(n_trees) * 256)[None, :]]
        c = self.n_classes
        return vals.reshape(len(x), n_trees // c, c).sum(axis=1) + self.baseline

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """(..., F) features -> (..., C) posteriors."""
        shp = x.shape[:-1]
        lg = self.raw(x.reshape(-1, x.shape[-1]))
        lg -= lg.max(axis=1, keepdims=True)
        e = np.exp(lg)
        return (e / e.sum(axis=1, keepdims=True)).reshape(*shp, -1)

    def save_arrays(self) -> dict[str, np.ndarray]:
        return {"tree_feature": self.feature, "tree_threshold": self.threshold,
                "tree_lut": self.lut, "tree_baseline": self.baseline, "columns": self.columns}

    def save_bytes(self, **extra: np.ndarray) -> bytes:
        buf = io.BytesIO()
        np.savez_compressed(buf, allow_pickle=False, **self.save_arrays(), **extra)
        return buf.getvalue()

    @staticmethod
    def from_arrays(z: dict[str, np.ndarray]) -> TreeEnsemble:
        """From the arrays of :meth:`save_bytes`; ValueError naming what is inconsistent."""
        missing = [k for k in _KEYS if k not in z]
        if missing:
            raise ValueError(f"tree ensemble: missing arrays {missing}")
        feat = np.asarray(z["tree_feature"], np.int64)
        thr = np.asarray(z["tree_threshold"], np.float32)
        lut = np.asarray(z["tree_lut"], np.float32)
        base = np.asarray(z["tree_baseline"], np.float32).reshape(-1)
        cols = np.asarray(z["columns"], np.int64)
        t = len(feat)
        if feat.shape != (t, _SLOTS) or thr.shape != (t, _SLOTS) or lut.shape != (t, 256):
            raise ValueError(f"tree ensemble: want feature/threshold (T, 8) and lut (T, 256), "
                             f"got {feat.shape}, {thr.shape}, {lut.shape}")
        if len(base) == 0 or t % len(base):
            raise ValueError(f"tree ensemble: want trees a multiple of the {len(base)} "
                             f"classes, got {t}")
        if feat.size and (feat.min() < 0 or feat.max() >= len(cols)):
            raise ValueError(f"tree ensemble: want inputs in [0, {len(cols)}), got "
                             f"[{feat.min()}, {feat.max()}]")
        return TreeEnsemble(feat, thr, lut, base, cols)

    @staticmethod
    def from_sklearn(clf: object, columns: np.ndarray) -> TreeEnsemble:
        """Export a fitted ``HistGradientBoostingClassifier`` (numerical features, > 2
        classes, ``max_depth`` <= 3) through scikit-learn's private ``_predictors`` (training
        time only)."""
        preds = clf._predictors  # type: ignore[attr-defined]
        feats, thrs, luts = [], [], []
        for round_trees in preds:
            for pred in round_trees:
                nodes = pred.nodes
                if int(nodes["depth"].max()) > MAX_DEPTH:
                    raise ValueError(f"tree depth {int(nodes['depth'].max())} > {MAX_DEPTH}: "
                                     f"fit with max_depth={MAX_DEPTH}")
                f = np.zeros(_SLOTS, np.int64)
                th = np.full(_SLOTS, np.inf, np.float32)
                leaf_val = np.zeros(_SLOTS, np.float64)
                stack = [(0, 0)]  # (node index, heap position)
                while stack:
                    i, pos = stack.pop()
                    nd = nodes[i]
                    if pos >= 7:
                        leaf_val[pos - 7] = float(nd["value"])
                        continue
                    if nd["is_leaf"]:  # above the last level: a test that always holds
                        stack += [(i, 2 * pos + 1), (i, 2 * pos + 2)]
                        continue
                    f[pos] = int(nd["feature_idx"])
                    th[pos] = _floor32(np.array([nd["num_threshold"]]))[0]
                    stack += [(int(nd["left"]), 2 * pos + 1), (int(nd["right"]), 2 * pos + 2)]
                feats.append(f)
                thrs.append(th)
                luts.append(_lut_of_heap(leaf_val))
        base = np.asarray(clf._baseline_prediction, np.float32).reshape(-1)  # type: ignore[attr-defined]
        return TreeEnsemble(np.array(feats), np.array(thrs), np.array(luts), base,
                            np.asarray(columns, np.int64))
