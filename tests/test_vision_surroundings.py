"""Surroundings, margins and built structure (vision.surroundings), the composed real-texture
worlds (sitl.realworld) and their site-level scoring (companion.site_eval)."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.realworld import compose, data_dir, has_safe_placement, score_site
from vision.params import CLASS_NAMES, SelectionParams, SurroundParams
from vision.surroundings import FrameContext, assess, assess_many

GSD = 0.05  # m/px
P = SurroundParams()


def _ctx(probs_cls: np.ndarray, desc: np.ndarray | None = None,
         segments: np.ndarray | None = None, small: np.ndarray | None = None) -> FrameContext:
    """A 40x40 grid of 1 m cells (20 frame px each at 5 cm/px) with one class per cell."""
    gh, gw = probs_cls.shape
    probs = np.zeros((gh, gw, len(CLASS_NAMES)), np.float32)
    probs[np.arange(gh)[:, None], np.arange(gw)[None, :], probs_cls] = 1.0
    if desc is None:  # the descriptor follows the class: different class, different surface
        desc = np.repeat(probs_cls[:, :, None].astype(np.float32) * 3.0, 7, axis=2)
    return FrameContext(probs, desc, 1.0 / 20.0,
                        np.zeros((0, 4)) if segments is None else segments,
                        np.zeros((gh, gw), np.float32) if small is None else small)


GRASS, WATER, ROAD, BUILDING = (CLASS_NAMES.index(c) for c in ("grass", "water", "road",
                                                                 "building"))


def _centre(col_m: float, row_m: float) -> tuple[float, float]:
    return (col_m / GSD, row_m / GSD)


def test_water_within_twice_the_buffer_rejects_and_further_away_only_adds_risk() -> None:
    cls = np.full((40, 40), GRASS)
    cls[:, 30:] = WATER  # the bank at x = 30 m
    ctx = _ctx(cls)
    # footprint 2 m (half 1 m), buffer 1 m: water must stay >= 2 m from the footprint edge
    # (cell centres: the first water cells sit at x = 30.5 m)
    near = assess(ctx, _centre(28.0, 20.0), 2.0, GSD, 1.0, P)  # edge 1.5 m from the water
    assert near.reject is not None and near.reject.startswith("water")
    far = assess(ctx, _centre(27.0, 20.0), 2.0, GSD, 1.0, P)  # 2.5 m: in the ring, kept
    assert far.reject is None and far.risk > 0.05
    beyond = assess(ctx, _centre(25.5, 20.0), 2.0, GSD, 1.0, P)  # 4 m: beyond the 3 m ring
    assert beyond.reject is None and beyond.risk < far.risk
    open_field = assess(ctx, _centre(10.0, 20.0), 2.0, GSD, 1.0, P)
    assert open_field.reject is None and open_field.risk < 1e-6
    assert far.risk > open_field.risk
    # the batch gives the same verdicts
    many = assess_many(ctx, np.array([_centre(28.0, 20.0), _centre(27.0, 20.0)]), 2.0, GSD,
                       1.0, P)
    assert [m.reject is None for m in many] == [False, True]


def test_buffer_grows_with_the_hazard_severity() -> None:
    # same geometry, canopy (margin 1.5x) vs road (2x): 1.7 m from the footprint edge passes
    # for canopy, not for road
    for cls_name, ok in (("trees", True), ("road", False)):
        cls = np.full((40, 40), GRASS)
        cls[:, 30:] = CLASS_NAMES.index(cls_name)
        a = assess(_ctx(cls), _centre(27.8, 20.0), 2.0, GSD, 1.0, P)  # 30.5 - 27.8 - 1 m
        assert (a.reject is None) is ok, (cls_name, a)


def test_paved_built_or_wet_footprints_are_rejected() -> None:
    for cls_id, start in ((ROAD, "paved or built"), (BUILDING, "paved or built"),
                          (WATER, "water or canopy")):
        a = assess(_ctx(np.full((40, 40), cls_id)), _centre(20.0, 20.0), 2.0, GSD, 1.0, P)
        assert a.reject is not None and a.reject.startswith(start), (cls_id, a)
    # a different surface (descriptor jump) right next to the footprint rejects even when the
    # model calls both sides grass
    desc = np.zeros((40, 40, 7), np.float32)
    desc[:, 22:] = 5.0
    a = assess(_ctx(np.full((40, 40), GRASS), desc=desc), _centre(21.0, 20.0), 2.0, GSD, 1.0, P)
    assert a.reject is not None and a.reject.startswith("other surface")


def test_vehicles_in_the_ring_reject_a_small_footprint_only() -> None:
    cls = np.full((40, 40), GRASS)
    small = np.zeros((40, 40), np.float32)
    small[20:22, 23] = 1.0  # two small-object cells 2.5 m from a 2 m footprint's edge
    ctx = _ctx(cls, small=small)
    a = assess(ctx, _centre(20.0, 21.0), 2.0, GSD, 1.0, P)
    assert a.reject is not None and a.reject.startswith("small objects")
    big = assess(ctx, _centre(20.0, 21.0), 6.0, GSD, 1.0, P)  # above small_footprint_m = 5
    assert big.reject is None or not big.reject.startswith("small objects")


def test_a_footprint_enclosed_by_long_straight_edges_is_a_roof() -> None:
    cls = np.full((40, 40), GRASS)
    c = np.array(_centre(20.0, 20.0))
    half = 6.0 / GSD  # a 12 m square outline around the site
    x0, y0, x1, y1 = c[0] - half, c[1] - half, c[0] + half, c[1] + half
    box = np.array([[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]])
    a = assess(_ctx(cls, segments=box), tuple(c), 2.0, GSD, 1.0, P)
    assert a.reject is not None and "enclosed" in a.reject and a.sides == 4
    one = assess(_ctx(cls, segments=box[:1]), tuple(c), 2.0, GSD, 1.0, P)
    assert one.reject is None and one.sides == 1
    # a straight edge within the buffer x margin_building (2 m) of the footprint rejects
    kerb = np.array([[c[0] + 2.5 / GSD, 0.0, c[0] + 2.5 / GSD, 800.0]])  # 1.5 m from the edge
    k = assess(_ctx(cls, segments=kerb), tuple(c), 2.0, GSD, 1.0, P)
    assert k.reject is not None and k.reject.startswith("straight edge")


def test_score_site_footprint_margin_and_roof() -> None:
    lab = np.full((100, 100), 1, np.uint8)  # grass, 0.1 m/px
    lab[:, 60:] = 3  # water from x = 60
    sq = np.array([[40, 40], [50, 40], [50, 50], [40, 50]], float)  # 1 m square
    s = score_site(lab, sq, margin_px=10.0)  # 1 m margin reaches x = 60
    assert not s.safe and s.on_safe_ground and s.hazard_near == (3,)
    s2 = score_site(lab, sq - [10, 0], margin_px=10.0)
    assert s2.safe and s2.truth == 1
    lab[40:52, 38:52] = 5
    s3 = score_site(lab, sq - [10, 0], margin_px=10.0)
    assert not s3.safe and s3.on_roof and not s3.on_safe_ground
    assert has_safe_placement(lab, 10.0, 10.0)
    assert not has_safe_placement(np.full((30, 30), 4, np.uint8), 10.0, 10.0)


needs_data = pytest.mark.skipif(not (data_dir() / "deepforest_test_tiled.tif").exists(),
                                reason="../shared/data/aerial/georef not available")


@needs_data
@pytest.mark.parametrize("layout,seed", [("roofs", 16), ("car_park", 201),
                                         ("river_bank", 218)])
def test_seeded_real_texture_scene_old_selector_unsafe_new_safe(layout: str, seed: int) -> None:
    """Tuning-split scenes (never the report seeds) where today's selector picked a roof, a
    car-park aisle, a river bank 1 m from the water: the new one lands on open ground."""
    from companion.site_eval import baseline_params, evaluate_world
    from vision.classifier import load_default

    world = compose(layout, seed, "tune")
    params = SelectionParams(footprint_length_m=2.0, footprint_width_m=2.0, buffer_m=1.0)
    clf = load_default()
    old = evaluate_world(world, baseline_params(params), clf)
    new = evaluate_world(world, params, clf)
    assert old.has_safe and not old.top1_safe, old
    assert new.top1_safe and not new.top1_on_roof and not new.top1_hazards, new
    assert new.top1_truth in ("grass", "bare_soil")


def test_cell_mlp_numpy_inference_learns_separable_cells() -> None:
    """fit_mlp (scikit-learn) exported to numpy: a surface per feature offset is learnt and
    the saved model predicts the same after a round trip."""
    pytest.importorskip("sklearn")
    from vision.texture import N_FEATURES, CellModel
    from vision.train_cells import fit_mlp

    rng = np.random.default_rng(0)
    y = rng.integers(0, len(CLASS_NAMES), 3000)
    x = rng.normal(0, 0.3, (3000, N_FEATURES)).astype(np.float32)
    x[np.arange(3000), y] += 2.0  # class c lifts feature c
    m = fit_mlp(x, y, hidden=16)
    yt = rng.integers(0, len(CLASS_NAMES), 500)
    xt = rng.normal(0, 0.3, (500, N_FEATURES)).astype(np.float32)
    xt[np.arange(500), yt] += 2.0
    pr = m.predict_proba(xt)
    assert pr.shape == (500, len(CLASS_NAMES)) and np.allclose(pr.sum(axis=1), 1.0, atol=1e-5)
    assert (pr.argmax(axis=1) == yt).mean() > 0.95
    m2 = CellModel.from_bytes(m.save_bytes())
    assert np.allclose(m2.predict_proba(xt), pr, atol=1e-5)


def test_boosted_trees_exported_to_numpy_predict_as_scikit_learn() -> None:
    """HistGradientBoosting (depth 3) exported to the byte-coded node table: the numpy
    posteriors equal scikit-learn's, the saved model loads as a cell model, and a broken
    table is refused with the array named."""
    pytest.importorskip("sklearn")
    from vision.cell_trees import TreeEnsemble
    from vision.texture import N_FEATURES, save_surface_model, surface_model_from_bytes
    from vision.train_cells import fit_trees

    rng = np.random.default_rng(1)
    cols = tuple(range(8))
    y = rng.integers(0, len(CLASS_NAMES), 600)
    x = rng.normal(0, 0.5, (600, N_FEATURES)).astype(np.float32)
    x[np.arange(600), y] += 1.5
    clf = fit_trees(x, y, rounds=6, max_depth=3, columns=cols)
    te = TreeEnsemble.from_sklearn(clf, np.array(cols))
    xt = rng.normal(0, 0.7, (300, N_FEATURES)).astype(np.float32)
    want = clf.predict_proba(xt[:, list(cols)])  # type: ignore[attr-defined]
    got = te.predict_proba(xt)
    assert np.abs(got - want).max() < 1e-5
    assert (got.argmax(axis=1) == want.argmax(axis=1)).all()
    loaded = surface_model_from_bytes(save_surface_model(te))
    assert isinstance(loaded, TreeEnsemble)
    assert np.array_equal(loaded.predict_proba(xt), got)
    bad = {k: v for k, v in te.save_arrays().items() if k != "tree_lut"}
    with pytest.raises(ValueError, match="tree_lut"):
        TreeEnsemble.from_arrays(bad)


def test_region_average_judges_a_surface_as_a_whole_and_keeps_its_boundary() -> None:
    """A lawn (left) with scattered cells misread as water, beside real water (right): the
    edge-aware average makes the lawn's cells grass again and leaves the water water."""
    from vision.surroundings import region_average

    rng = np.random.default_rng(4)
    gh, gw = 20, 30
    cls = np.full((gh, gw), GRASS)
    cls[:, 20:] = WATER
    desc = np.repeat((cls == WATER)[:, :, None].astype(np.float32) * 5.0, 7, axis=2)
    desc += rng.normal(0.0, 0.2, desc.shape).astype(np.float32)
    probs = np.zeros((gh, gw, len(CLASS_NAMES)), np.float32)
    probs[np.arange(gh)[:, None], np.arange(gw)[None, :], cls] = 1.0
    odd = (rng.uniform(size=(gh, gw)) < 0.25) & (cls == GRASS)  # a quarter of the lawn
    probs[odd] = 0.0
    probs[odd, WATER] = 1.0
    out = region_average(probs, desc, 4, 2.0)
    assert np.allclose(out.sum(axis=2), 1.0, atol=1e-5)
    lawn = cls == GRASS
    assert (probs[lawn].argmax(axis=1) == GRASS).mean() < 0.8
    assert (out[lawn].argmax(axis=1) == GRASS).mean() > 0.97
    assert (out[~lawn].argmax(axis=1) == WATER).all()
    # across the boundary nothing leaks: the lawn cells next to the water stay grass
    edge = out[:, 19][~odd[:, 19]]
    assert edge[:, WATER].max() < 0.5 and (edge.argmax(axis=1) == GRASS).all()


def test_painted_marks_in_a_row_reject_scattered_strokes_do_not() -> None:
    """Parking bays (parallel white strokes on grey asphalt) around a footprint reject it;
    the same number of strokes in random directions (cracks, stones) does not."""
    import cv2

    from vision.surroundings import paint_marks

    def scene(aligned: bool) -> np.ndarray:
        rng = np.random.default_rng(9)
        img = np.full((400, 400, 3), 120, np.uint8)
        img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
        for i in range(6):
            x = 100 + 40 * i
            ang = 0.0 if aligned else rng.uniform(0, np.pi)
            dx, dy = 25 * np.sin(ang), 25 * np.cos(ang)  # 2.5 m strokes at 5 cm/px
            for y0 in (150, 250):
                cv2.line(img, (int(x - dx), int(y0 - dy)), (int(x + dx), int(y0 + dy)),
                         (235, 235, 235), 3)
        return img

    sp = SurroundParams(paint_marks=4)
    for aligned in (True, False):
        img = scene(aligned)
        m = paint_marks(img, GSD, sp.paint_contrast)
        assert len(m) >= 8, len(m)  # 12 strokes drawn (a few touch)
        probs = np.zeros((20, 20, len(CLASS_NAMES)), np.float32)
        probs[:, :, GRASS] = 1.0
        ctx = FrameContext(probs, np.zeros((20, 20, 7), np.float32), 1.0 / 20.0,
                           np.zeros((0, 4)), np.zeros((20, 20), np.float32), m)
        a = assess(ctx, (200.0, 200.0), 2.0, GSD, 1.0, sp)
        if aligned:
            assert a.reject is not None and a.reject.startswith("painted marks"), a
        else:
            assert a.reject is None, a


def test_footprint_posterior_and_the_cell_model_as_site_classifier() -> None:
    """Assessment.probs is the mean cell posterior under the footprint; with
    ``cell_class_weight`` 1 a site's class is the cell model's (the PNN is not run), with 0
    it is the PNN's."""
    cls = np.full((40, 40), GRASS)
    cls[:, :19] = WATER  # a 2 m footprint centred on the boundary: half its cells water
    a = assess(_ctx(cls), _centre(19.0, 20.0), 2.0, GSD, 1.0, P)
    assert a.probs is not None and a.probs.shape == (len(CLASS_NAMES),)
    assert abs(float(a.probs.sum()) - 1.0) < 1e-5 and 0.2 < a.probs[WATER] < 0.8

    from dataclasses import replace

    from vision.classifier import load_default
    from vision.selection import select_sites
    from vision.texture import N_FEATURES, CellModel

    bare = CLASS_NAMES.index("bare_soil")
    b2 = np.full(len(CLASS_NAMES), -5.0, np.float32)
    b2[bare] = 5.0  # a model that calls every cell bare soil
    model = CellModel(np.zeros(N_FEATURES, np.float32), np.ones(N_FEATURES, np.float32),
                      np.zeros((N_FEATURES, 4), np.float32), np.zeros(4, np.float32),
                      np.zeros((4, len(CLASS_NAMES)), np.float32), b2,
                      np.arange(N_FEATURES))
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:360, 0:640]
    shade = 12.0 * np.sin(xx / 40.0) * np.cos(yy / 55.0)  # gentle undulation, no edges
    frame = np.clip(rng.normal(0, 4, (360, 640, 3)) + shade[:, :, None]
                    + np.array([60.0, 140.0, 80.0]), 0, 255
                    ).astype(np.uint8)  # a green lawn, 32 x 18 m at 5 cm/px
    params = SelectionParams(footprint_length_m=2.0, footprint_width_m=2.0, buffer_m=1.0)
    only_cells = replace(params, surround=replace(params.surround, cell_class_weight=1.0))

    class NoPnn:
        def predict_proba(self, features: np.ndarray) -> np.ndarray:
            raise AssertionError("the PNN ran with cell_class_weight 1")

    res = select_sites(frame, GSD, only_cells, classifier=NoPnn(),  # type: ignore[arg-type]
                       cell_model=model)
    assert res.sites and all(s.class_name == "bare_soil" for s in res.sites)
    assert res.sites[0].class_probs["bare_soil"] > 0.99
    with_pnn = replace(params, surround=replace(params.surround, cell_class_weight=0.0))
    pnn = select_sites(frame, GSD, with_pnn, classifier=load_default(), cell_model=model)
    assert pnn.sites and pnn.sites[0].class_probs["bare_soil"] < 0.99
