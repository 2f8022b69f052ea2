"""Site-level safety of :func:`vision.selection.select_sites` on the composed real-texture
worlds of :mod:`sitl.realworld` (pure: no file output; the CLI prints).

Per world: the frame (the world upsampled to ``FRAME_GSD_M``) goes through the selector with a
multicopter footprint; the top-1 site's polygon is mapped back to world pixels and scored
with :func:`sitl.realworld.score_site` (footprint on safe ground, not on a roof, footprint +
``margin_m`` touching no water, road, vehicle, building, person or canopy).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sitl.realworld import FRAME_GSD_M, LabelledWorld, has_safe_placement, score_site
from sitl.world import COARSE_CLASSES
from vision.params import SurroundParams

SITE_CLASS_OF_LABEL = {1: "grass", 2: "trees", 3: "water", 4: "road", 5: "building",
                       6: "road", 7: "road", 8: "bare_soil"}  # vehicles/people: with road


@dataclass(frozen=True, slots=True)
class WorldResult:
    name: str
    layout: str
    has_safe: bool
    n_sites: int
    top1_safe: bool
    top1_on_roof: bool
    top1_hazards: tuple[str, ...]
    top1_truth: str
    top1_pred: str
    ms: float
    site_truth_pred: tuple[tuple[str, str], ...] = ()  # every returned site's (truth, pred)


@dataclass(frozen=True, slots=True)
class EvalSummary:
    n_worlds: int
    n_with_safe: int
    top1_safe: int
    top1_on_roof: int
    top1_near: dict[str, int]
    no_site: int
    per_layout: dict[str, tuple[int, int]]  # layout -> (top1 safe, worlds with a safe spot)
    median_ms: float
    confusion: dict[tuple[str, str], int] = field(default_factory=dict)  # (truth, pred)
    top1_unsafe: int = 0  # worlds whose top-1 site is not safe (a site given, a wrong one)

    @property
    def top1_safe_rate(self) -> float:
        return self.top1_safe / max(1, self.n_with_safe)


def evaluate_world(world: LabelledWorld, params: Any, classifier: Any,
                   margin_m: float = 1.0, frame_gsd_m: float = FRAME_GSD_M) -> WorldResult:
    from vision.selection import select_sites

    frame = world.frame(frame_gsd_m)
    f = world.gsd_m / frame_gsd_m
    t0 = time.perf_counter()
    res = select_sites(frame, frame_gsd_m, params, classifier=classifier)
    ms = (time.perf_counter() - t0) * 1e3
    margin_px = margin_m / world.gsd_m
    has_safe = has_safe_placement(world.labels, params.footprint_length_m / world.gsd_m,
                                  margin_px)
    pairs = []
    top: Any = None
    for i, s in enumerate(res.sites):
        poly = (np.asarray(s.polygon_px, float) + 0.5) / f - 0.5
        sc = score_site(world.labels, poly, margin_px)
        pairs.append((SITE_CLASS_OF_LABEL.get(sc.truth, "other"), s.class_name))
        if i == 0:
            top = (sc, s)
    if top is None:
        return WorldResult(world.name, world.layout, has_safe, 0, False, False, (), "-", "-",
                           ms, ())
    sc, s = top
    return WorldResult(
        world.name, world.layout, has_safe, len(res.sites), sc.safe, sc.on_roof,
        tuple(COARSE_CLASSES.get(c, str(c)) for c in sc.hazard_near),
        COARSE_CLASSES.get(sc.truth, str(sc.truth)), s.class_name, ms, tuple(pairs),
    )


def summarise(results: Sequence[WorldResult]) -> EvalSummary:
    with_safe = [r for r in results if r.has_safe]
    near: dict[str, int] = {}
    for r in results:
        for h in r.top1_hazards:
            near[h] = near.get(h, 0) + 1
    layouts: dict[str, tuple[int, int]] = {}
    for r in with_safe:
        a, b = layouts.get(r.layout, (0, 0))
        layouts[r.layout] = (a + int(r.top1_safe), b + 1)
    conf: dict[tuple[str, str], int] = {}
    for r in results:
        for tp in r.site_truth_pred:
            conf[tp] = conf.get(tp, 0) + 1
    ms = sorted(r.ms for r in results)
    return EvalSummary(
        len(results), len(with_safe), sum(r.top1_safe for r in with_safe),
        sum(r.top1_on_roof for r in results), near, sum(r.n_sites == 0 for r in with_safe),
        layouts, ms[len(ms) // 2] if ms else 0.0, conf,
        sum(r.n_sites > 0 and not r.top1_safe for r in results),
    )


def evaluate(worlds: Sequence[LabelledWorld], params: Any, classifier: Any,
             margin_m: float = 1.0) -> tuple[list[WorldResult], EvalSummary]:
    res = [evaluate_world(w, params, classifier, margin_m) for w in worlds]
    return res, summarise(res)


def baseline_params(params: Any) -> Any:
    """The selector as it was before the site-safety work (issue 16): no surroundings or
    built-structure stage (same footprint and buffer)."""
    return replace(params, surround=SurroundParams(enabled=False))
