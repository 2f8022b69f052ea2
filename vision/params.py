"""Frozen, validated parameter dataclasses, one per stage of the forced-landing site selection.

The stages follow Mejias/Fitzgerald's forced-landing site selection from aerial video
(region sectioning -> geometric acceptance -> site classification -> final selection), made
fast with integral images and a cascade (each stage only looks at what the previous kept).
Every field states its unit and valid range; ``__post_init__`` raises ``ValueError`` naming
the field, the value and the range.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from flight.validation import check_range

CLASS_NAMES: tuple[str, ...] = ("grass", "trees", "water", "road", "building", "bare_soil")
"""Coarse site classes (index order used by every array in vision/)."""


@dataclass(frozen=True, slots=True)
class SectioningParams:
    """Region sectioning: Canny with frame-derived thresholds, then line expansion.

    Canny thresholds come from the median L1 Sobel gradient of the analysis image:
    ``hi = max(hi_min, hi_k * median)``, ``lo = lo_ratio * hi``; a relaxed re-run multiplies
    ``hi_k`` and ``hi_min`` by ``relax_factor`` (fewer edges).
    """

    hi_k: float = 4.0  # [-] multiple of the median gradient, range [0.5, 50]
    hi_min: float = 60.0  # [L1 Sobel units] floor of the high threshold, range [1, 2000]
    hi_max: float = 300.0  # [L1 Sobel units] cap of the high threshold (busy frames would
    # otherwise lose real boundaries), range [1, 4000], >= hi_min
    lo_ratio: float = 0.5  # [-] low/high threshold ratio, range [0.05, 1]
    flat_grad_max: float = 20.0  # [L1 Sobel units] pixels with a gradient at or below this
    # (flat water, sky, a blank roof) are left out of the median, so a frame half filled by
    # calm water does not lower the thresholds until grass texture becomes edges; 0 = off,
    # range [0, 500]
    relax_factor: float = 1.8  # [-] threshold multiplier of the relaxed re-run, range [1, 10]
    search_radius_m: float | None = None  # [m] neighbour search radius; None = buffer, [0, 1e3]
    min_neighbours: int = 1  # [-] other edge pixels needed within the radius, range [0, 100]
    black_mean_max: float = 12.0  # [grey 0-255] frame mean below this and ...
    black_p99_max: float = 40.0  # [grey] ... 99th percentile below this -> "black", [0, 255]
    saturated_frac_max: float = 0.5  # [-] fraction of pixels >= 250 -> "saturated", [0, 1]
    featureless_std_max: float = 1.5  # [grey] frame std below this -> "featureless", [0, 50]
    broken_rows_frac_max: float = 0.25  # [-] fraction of constant rows/cols -> "broken", [0, 1]

    def __post_init__(self) -> None:
        check_range("hi_k", self.hi_k, 0.5, 50.0)
        check_range("hi_min", self.hi_min, 1.0, 2000.0)
        check_range("hi_max", self.hi_max, self.hi_min, 4000.0)
        check_range("lo_ratio", self.lo_ratio, 0.05, 1.0)
        check_range("flat_grad_max", self.flat_grad_max, 0.0, 500.0)
        check_range("relax_factor", self.relax_factor, 1.0, 10.0)
        if self.search_radius_m is not None:
            check_range("search_radius_m", self.search_radius_m, 0.0, 1e3)
        check_range("min_neighbours", self.min_neighbours, 0, 100)
        check_range("black_mean_max", self.black_mean_max, 0.0, 255.0)
        check_range("black_p99_max", self.black_p99_max, 0.0, 255.0)
        check_range("saturated_frac_max", self.saturated_frac_max, 0.0, 1.0)
        check_range("featureless_std_max", self.featureless_std_max, 0.0, 50.0)
        check_range("broken_rows_frac_max", self.broken_rows_frac_max, 0.0, 1.0)


@dataclass(frozen=True, slots=True)
class AcceptanceParams:
    """Geometric acceptance of the footprint (rotated rectangle, summed-area tables)."""

    n_orientations: int = 8  # [-] headings k*180/n deg, range [4, 36], must be even
    cell_factor: float = 0.75  # [-] candidate sampling cell = factor * footprint length, [0.1, 4]
    max_candidates: int = 48  # [-] placements kept for the later stages, range [1, 500]

    def __post_init__(self) -> None:
        check_range("n_orientations", self.n_orientations, 4, 36)
        if self.n_orientations % 2:
            raise ValueError(f"n_orientations: want an even number, got {self.n_orientations}")
        check_range("cell_factor", self.cell_factor, 0.1, 4.0)
        check_range("max_candidates", self.max_candidates, 1, 500)


@dataclass(frozen=True, slots=True)
class FeatureParams:
    """HSV statistics + Gabor bank features of a site patch."""

    patch_px: int = 32  # [px] side of the resampled square patch, range [8, 128]
    gabor_px: int = 16  # [px] side of the grey patch the Gabor bank runs on, range [8, 128]
    n_frequencies: int = 7  # [-] Gabor radial frequencies, range [1, 12]
    n_gabor_orientations: int = 4  # [-] Gabor orientations, range [1, 12]
    f_max_cyc_px: float = 0.4  # [cycles/px] highest Gabor frequency, range (0, 0.5]
    f_ratio: float = 1.33  # [-] ratio between successive frequencies, [1.05, 4]
    bandwidth: float = 0.55  # [-] radial Gaussian sigma / frequency, range [0.1, 2]
    gabor_weight: float = 0.15  # [-] weight of the Gabor block before PCA, range [0, 1]
    context_factor: float = 2.0  # [-] context window side / patch side, range [1, 8]
    context_px: int = 16  # [px] side of the resampled context patch, range [4, 64]

    def __post_init__(self) -> None:
        check_range("patch_px", self.patch_px, 8, 128)
        check_range("gabor_px", self.gabor_px, 8, 128)
        check_range("n_frequencies", self.n_frequencies, 1, 12)
        check_range("n_gabor_orientations", self.n_gabor_orientations, 1, 12)
        check_range("f_max_cyc_px", self.f_max_cyc_px, 1e-3, 0.5)
        check_range("f_ratio", self.f_ratio, 1.05, 4.0)
        check_range("bandwidth", self.bandwidth, 0.1, 2.0)
        check_range("gabor_weight", self.gabor_weight, 0.0, 1.0)
        check_range("context_factor", self.context_factor, 1.0, 8.0)
        check_range("context_px", self.context_px, 4, 64)


@dataclass(frozen=True, slots=True)
class SmallObjectParams:
    """Small-object (people, cars, posts) check from integral images.

    Inner window (object), echo/guard window (excluded), background window; a detection when
    ``|mean_inner - mean_bg| > max(min_contrast, beta * std_bg)`` (the ratio test).
    """

    object_size_m: float = 1.0  # [m] side of the inner window, range [0.05, 50]
    min_inner_px: int = 2  # [px] smallest inner window, range [1, 64]
    echo_factor: float = 2.0  # [-] echo window side / inner side, range [1, 10]
    background_factor: float = 4.0  # [-] background side / inner side, > echo, range [1.5, 20]
    beta: float = 5.0  # [-] contrast / background std ratio, range [0.5, 100]
    min_contrast: float = 60.0  # [grey] absolute contrast floor, range [0, 255]
    max_detections: int = 0  # [-] detections tolerated inside a footprint, range [0, 1000]

    def __post_init__(self) -> None:
        check_range("object_size_m", self.object_size_m, 0.05, 50.0)
        check_range("min_inner_px", self.min_inner_px, 1, 64)
        check_range("echo_factor", self.echo_factor, 1.0, 10.0)
        check_range("background_factor", self.background_factor, 1.5, 20.0)
        if self.background_factor <= self.echo_factor:
            raise ValueError(
                f"background_factor: want > echo_factor={self.echo_factor}, "
                f"got {self.background_factor}"
            )
        check_range("beta", self.beta, 0.5, 100.0)
        check_range("min_contrast", self.min_contrast, 0.0, 255.0)
        check_range("max_detections", self.max_detections, 0, 1000)


DEFAULT_CLASS_WEIGHTS: Mapping[str, float] = {
    # people's safety first: open natural ground best, water beats roads, roofs never. The
    # unsafe classes stay below 0.2 so that their sites (suitability <= class weight) never pass
    # a "min suitability 0.2" gate (the companion's default): water is a last resort for the
    # caller to opt into, not a landing site picked when nothing safe is in view.
    "bare_soil": 1.0,
    "grass": 1.0,
    "water": 0.18,
    "trees": 0.15,
    "road": 0.1,
    "building": 0.0,
}


@dataclass(frozen=True, slots=True)
class RankingParams:
    """Final selection and ranking weights."""

    class_weights: Mapping[str, float] = field(
        default_factory=lambda: dict(DEFAULT_CLASS_WEIGHTS)
    )  # [-] suitability per class, each in [0, 1]; 0 = never
    min_class_weight: float = 0.05  # [-] sites whose expected class weight is below: dropped
    w_margin: float = 5.0  # [-] weight of the free margin term, range [0, 10]
    w_surround: float = 2.0  # [-] weight of the ring edge-density term, range [0, 10]
    w_alternatives: float = 0.5  # [-] weight of the nearby-alternatives term, range [0, 10]
    w_centre: float = 0.5  # [-] weight of the distance-to-image-centre term, range [0, 10]
    w_temporal: float = 0.5  # [-] weight of the track persistence term, range [0, 10]
    margin_ref_m: float | None = None  # [m] margin giving a full score; None = footprint width
    ring_m: float | None = None  # [m] ring width around the site; None = footprint width
    alternatives_radius_m: float | None = None  # [m]; None = 2 x footprint length
    geo_floor: float = 0.5  # [-] suitability x (floor + (1 - floor) x geometry), range [0, 1]
    w_enclosed: float = 0.0  # [-] suitability x (1 - w (1 - surround)), range [0, 1]
    w_homogeneity: float = 0.5  # [-] suitability x (1 - w (1 - homogeneity)), range [0, 1]
    relaxed_factor: float = 0.7  # [-] suitability multiplier for relaxed sites, range [0, 1]
    relax_below_weight: float = 0.5  # [-] also run relaxed Canny when the best primary site's
    # expected class weight is below this (0 = only when nothing passes), range [0, 1]
    max_sites: int = 10  # [-] sites returned, range [1, 100]
    min_separation_factor: float = 0.5  # [-] site centres closer than this x length: merged

    def __post_init__(self) -> None:
        for name, weight in self.class_weights.items():
            if name not in CLASS_NAMES:
                raise ValueError(f"class_weights: unknown class {name!r}, want one of {CLASS_NAMES}")
            check_range(f"class_weights[{name}]", weight, 0.0, 1.0)
        check_range("min_class_weight", self.min_class_weight, 0.0, 1.0)
        for name in ("w_margin", "w_surround", "w_alternatives", "w_centre", "w_temporal"):
            check_range(name, getattr(self, name), 0.0, 10.0)
        for name in ("margin_ref_m", "ring_m", "alternatives_radius_m"):
            value = getattr(self, name)
            if value is not None:
                check_range(name, value, 1e-3, 1e4)
        check_range("relaxed_factor", self.relaxed_factor, 0.0, 1.0)
        check_range("geo_floor", self.geo_floor, 0.0, 1.0)
        check_range("w_enclosed", self.w_enclosed, 0.0, 1.0)
        check_range("w_homogeneity", self.w_homogeneity, 0.0, 1.0)
        check_range("relax_below_weight", self.relax_below_weight, 0.0, 1.0)
        check_range("max_sites", self.max_sites, 1, 100)
        check_range("min_separation_factor", self.min_separation_factor, 0.0, 10.0)


@dataclass(frozen=True, slots=True)
class TemporalParams:
    """Temporal consistency: align the previous frame with a homography, reject motion."""

    motion_threshold: float = 30.0  # [grey] aligned |difference| counted as motion, [1, 255]
    motion_frac_max: float = 0.002  # [-] moving fraction of a footprint that rejects it, [0, 1]
    match_radius_factor: float = 0.5  # [-] track gate = factor * footprint length, [0.05, 10]
    estimate_homography: bool = True  # estimate with ORB + RANSAC when none is given

    def __post_init__(self) -> None:
        check_range("motion_threshold", self.motion_threshold, 1.0, 255.0)
        check_range("motion_frac_max", self.motion_frac_max, 0.0, 1.0)
        check_range("match_radius_factor", self.match_radius_factor, 0.05, 10.0)


@dataclass(frozen=True, slots=True)
class SurroundParams:
    """Surroundings and margins of each candidate (:mod:`vision.surroundings`).

    A hazard map on a coarse cell grid (cells of ``cell_m``): per cell the classifier's
    class posteriors, small-object hits (the integral-image detector) and a built-structure
    score (long straight edges, corners, cast shadows, non-soil texture). For each candidate,
    the ring of ``ring_m`` around the footprint (None: one footprint length + the buffer) is
    read: a hazard cell of class c at distance d (m, from the footprint edge) adds
    ``severity(c) * p(c) * exp(-d / decay_m)`` to the risk; a cell with p(c) above
    ``hazard_prob`` closer than ``buffer_m * margin_factor(c)`` rejects the site (the buffer
    grows with the hazard's severity); vehicles/people (small objects) in the ring reject
    footprints shorter than ``small_footprint_m``.
    """

    enabled: bool = True  # False = the pre-issue-16 selector (baseline)
    max_footprint_m: float = 10.0  # [m] the stage runs for footprints up to this long (the
    # cell model knows 1 m cells at drone GSDs; fixed-wing strips keep the old ranking),
    # range [0, 5000]
    hard: bool = True  # False: a hazard verdict only ranks the site (risk ``soft_risk``)
    # instead of rejecting it (urgent selection after a thrust loss: nothing else in reach)
    soft_risk: float = 0.8  # [-] ring risk of a site the hard mode would reject, [0, 1]
    cell_m: float = 1.0  # [m] hazard map cell side, range [0.1, 100]
    ring_m: float | None = None  # [m] ring width; None = footprint length + buffer, [0, 1e3]
    decay_m: float = 2.0  # [m] distance decay of a hazard's risk, range [0.1, 100]
    hazard_prob: float = 0.6  # [-] cell posterior above which a hazard is "there", [0, 1]
    margin_water: float = 2.0  # [-] buffer multiple kept from water, range [0, 10]
    margin_road: float = 2.0  # [-] ... from road / paved / parking, range [0, 10]
    margin_building: float = 2.0  # [-] ... from buildings / roofs, range [0, 10]
    margin_trees: float = 1.5  # [-] ... from tree canopy, range [0, 10]
    margin_small: float = 1.5  # [-] ... from small objects (vehicles, people), range [0, 10]
    small_footprint_m: float = 5.0  # [m] footprints shorter than this are rejected by a
    # vehicle/person in the ring, range [0, 100]
    small_ring_hits: int = 2  # [-] small-object cells in the ring that reject, range [1, 1000]
    built_max: float = 0.7  # [-] built-structure score of the footprint that rejects, [0, 1]
    risk_weight: float = 1.0  # [-] suitability x (1 - w * ring risk), range [0, 1]
    line_min_m: float = 4.0  # [m] shortest straight edge counted as built, range [0.5, 100]
    enclosure_m: float = 8.0  # [m] straight edges within this of the footprint on >= 3
    # sides reject it (a roof), range [0, 100]
    margin_boundary: float = 1.0  # [-] buffer multiple within which a cell unlike the
    # footprint's ground rejects it, range [0, 10]
    boundary_z: float = 2.5  # [-] descriptor distance (frame-std units) of "unlike", [0.1, 50]
    smooth_cells: int = 3  # [cells] radius of the edge-aware averaging of the cell posteriors
    # over cells of like surface (a bilateral filter on the descriptors: a region is judged
    # as a whole, not cell by cell), 0 = off, range [0, 10]
    smooth_z: float = 2.0  # [-] descriptor distance scale of that averaging, range [0.1, 50]
    paint_marks: int = 0  # [-] painted marks (bright, straight, thin: parking bays, lane
    # dashes) within the ring that reject a site (a car park is a car park), 0 = off, [0, 100]
    paint_contrast: float = 25.0  # [grey] top-hat contrast of a painted mark, range [1, 255]
    ground_min: float = 0.0  # [-] mean P(grass or bare soil) the footprint's cells need (positive
    # evidence of open ground; 0 = off), range [0, 1]
    hazard_class_rejects: bool = True  # a footprint whose mean cell posterior is most likely
    # water, canopy, road or building is rejected (a hazard's own surface is no site)
    cell_class_weight: float = 1.0  # [-] weight of the cell model's footprint posterior in a
    # site's class posterior (normalised geometric blend with the PNN's; 1 = the cell model
    # alone, the PNN is not run: dev seeds 101-120 top-1 safe 87.1 % vs 86.4 % with the PNN,
    # and ~6 ms less per 1280x720 frame), range [0, 1]

    def __post_init__(self) -> None:
        check_range("cell_m", self.cell_m, 0.1, 100.0)
        if self.ring_m is not None:
            check_range("ring_m", self.ring_m, 0.0, 1e3)
        check_range("decay_m", self.decay_m, 0.1, 100.0)
        check_range("hazard_prob", self.hazard_prob, 0.0, 1.0)
        for name in ("margin_water", "margin_road", "margin_building", "margin_trees",
                     "margin_small"):
            check_range(name, getattr(self, name), 0.0, 10.0)
        check_range("small_footprint_m", self.small_footprint_m, 0.0, 100.0)
        check_range("small_ring_hits", self.small_ring_hits, 1, 1000)
        check_range("built_max", self.built_max, 0.0, 1.0)
        check_range("risk_weight", self.risk_weight, 0.0, 1.0)
        check_range("soft_risk", self.soft_risk, 0.0, 1.0)
        check_range("max_footprint_m", self.max_footprint_m, 0.0, 5000.0)
        check_range("line_min_m", self.line_min_m, 0.5, 100.0)
        check_range("enclosure_m", self.enclosure_m, 0.0, 100.0)
        check_range("margin_boundary", self.margin_boundary, 0.0, 10.0)
        check_range("boundary_z", self.boundary_z, 0.1, 50.0)
        check_range("smooth_cells", self.smooth_cells, 0, 10)
        check_range("smooth_z", self.smooth_z, 0.1, 50.0)
        check_range("ground_min", self.ground_min, 0.0, 1.0)
        check_range("cell_class_weight", self.cell_class_weight, 0.0, 1.0)
        check_range("paint_marks", self.paint_marks, 0, 100)
        check_range("paint_contrast", self.paint_contrast, 1.0, 255.0)


@dataclass(frozen=True, slots=True)
class SelectionParams:
    """Top-level parameters of :func:`vision.selection.select_sites`.

    Footprint and buffer in metres; converted to pixels with the frame's GSD.
    """

    footprint_length_m: float = 2.0  # [m] long side of the landing footprint, (0, 5000]
    footprint_width_m: float = 2.0  # [m] short side, (0, footprint_length_m]
    buffer_m: float = 1.0  # [m] safety buffer around edges (line expansion radius), [0, 500]
    analysis_footprint_px: int = 12  # [px] target footprint width on the analysis grid, [4, 512]
    max_classified: int = 16  # [-] cascade: candidates passed to the classifier, [1, 200]
    max_squares: int = 5  # [-] most squares classified per footprint, range [1, 9]
    squares_per_width: float = 2.0  # [-] squares per footprint width along the long axis,
    # range [1, 3] (2 = half-overlapping squares)
    footprint_pooling: str = "product"  # long footprints are classified as <= 3 squares:
    # "worst" keeps the square of lowest expected class weight, "product" multiplies posteriors
    sectioning: SectioningParams = field(default_factory=SectioningParams)
    acceptance: AcceptanceParams = field(default_factory=AcceptanceParams)
    features: FeatureParams = field(default_factory=FeatureParams)
    small_objects: SmallObjectParams = field(default_factory=SmallObjectParams)
    ranking: RankingParams = field(default_factory=RankingParams)
    temporal: TemporalParams = field(default_factory=TemporalParams)
    surround: SurroundParams = field(default_factory=SurroundParams)

    def __post_init__(self) -> None:
        check_range("footprint_length_m", self.footprint_length_m, 1e-3, 5000.0)
        check_range("footprint_width_m", self.footprint_width_m, 1e-3, 5000.0)
        if self.footprint_width_m > self.footprint_length_m:
            raise ValueError(
                f"footprint_width_m: want <= footprint_length_m={self.footprint_length_m}, "
                f"got {self.footprint_width_m}"
            )
        check_range("buffer_m", self.buffer_m, 0.0, 500.0)
        check_range("analysis_footprint_px", self.analysis_footprint_px, 4, 512)
        check_range("max_classified", self.max_classified, 1, 200)
        check_range("max_squares", self.max_squares, 1, 9)
        check_range("squares_per_width", self.squares_per_width, 1.0, 3.0)
        if self.footprint_pooling not in ("worst", "product"):
            raise ValueError(
                f"footprint_pooling: want 'worst' or 'product', got {self.footprint_pooling!r}"
            )
