"""`forcedland select`, `forcedland eval-sites`, `forcedland train-classifier` (file I/O here;
the algorithms in vision/ are pure)."""

# Lazy imports by design: a handler imports inside itself whatever loads numpy, pymavlink,
# cv2, scipy, the app or the simulator, so `forcedland --help` (which imports every cli module)
# starts fast; tests/test_walls.py checks that companion.cli loads none of them and that only
# such imports are deferred.

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from vision.params import CLASS_NAMES, AcceptanceParams, FeatureParams, SelectionParams

log = logging.getLogger(__name__)

IMAGE_EXT = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


def _footprint(text: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"want LxW in metres like 15x40, got {text!r}") from exc
    if a <= 0 or b <= 0:
        raise argparse.ArgumentTypeError(f"want positive LxW, got {text!r}")
    return max(a, b), min(a, b)


def register(sub: Any) -> None:
    """Add this area's subcommands to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser("select", help="rank forced-landing sites in one image (JSON)")
    p.add_argument("image", type=Path)
    _common(p)
    p.add_argument("--overlay", type=Path, default=None, help="write an overlay PNG")
    p.set_defaults(func=_cmd_select)

    p = sub.add_parser(
        "eval-sites", help="score site selection on a labelled image set, or (--worlds) the "
        "site-level safety on the composed real-texture worlds, beside the baseline")
    p.add_argument("dir", type=Path, nargs="?", default=None,
                   help="folder with images/ and masks_coarse/ (not with --worlds)")
    p.add_argument("--worlds", choices=("report", "tune"), default=None,
                   help="the held-out ('report') or tuning split of sitl.realworld")
    p.add_argument("--seeds", type=_seed_range, default=None, metavar="A-B",
                   help="world seeds (default: the split's, report 201-220, tune 1-20)")
    p.add_argument("--margin-m", type=float, default=1.0,
                   help="hazard margin around the footprint for scoring, m")
    p.add_argument("--no-baseline", action="store_true", help="skip the baseline run")
    _common(p, gsd_required=False)
    p.add_argument("--json", action="store_true", help="print the JSON summary last")
    p.add_argument("--limit", type=int, default=0, help="only the first N images")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("train-classifier", help="train the PNN site classifier")
    p.add_argument("--data", type=Path, required=True, help="aerial/labelled folder")
    p.add_argument("--out", type=Path, default=None, help="model .npz (default: the package)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--heldout-model-out", type=Path, default=None,
                   help="also write the model fitted without the held-out images")
    p.add_argument("--per-class", type=int, default=80, help="patches per class per image")
    p.add_argument("--mine", action="store_true",
                   help="add cascade-aware samples (squares of geometric candidates)")
    p.add_argument("--synthetic", type=int, default=0, metavar="N",
                   help="also train on N procedural simulator worlds (sitl.world.generate_world"
                        ", seeds 1000..1000+N-1) seen by the synthetic camera (1280x720 nadir, "
                        "8-30 m AGL); every 4th world is held out")
    p.add_argument("--synthetic-frames", type=int, default=8,
                   help="frames rendered per synthetic world")
    p.add_argument("--cells", action="store_true",
                   help="train the cell surface model of the surroundings stage instead and "
                        "compare it with the PNN baseline and gradient boosting on real "
                        "imagery held out by image (companion/cell_training.py)")
    p.add_argument("--skip-hgb", action="store_true",
                   help="with --cells: leave out the gradient-boosting comparison (slow)")
    p.set_defaults(func=_cmd_train)


def _seed_range(text: str) -> tuple[int, ...]:
    try:
        a, _, b = text.partition("-")
        lo, hi = int(a), int(b or a)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"want seeds A-B like 101-120, got {text!r}") from exc
    if hi < lo:
        raise argparse.ArgumentTypeError(f"want A <= B, got {text!r}")
    return tuple(range(lo, hi + 1))


def _common(p: argparse.ArgumentParser, gsd_required: bool = True) -> None:
    p.add_argument("--gsd-m", type=float, required=gsd_required, default=None,
                   help="ground sample distance, m/px")
    p.add_argument("--footprint-m", type=_footprint, default=(2.0, 2.0), help="LxW in metres")
    p.add_argument("--buffer-m", type=float, default=1.0, help="safety buffer, m")
    p.add_argument("--orientations", type=int, default=8)
    p.add_argument("--model", type=Path, default=None, help="classifier .npz (default shipped)")
    p.add_argument("--no-classifier", action="store_true", help="geometry only")


def _params(args: argparse.Namespace) -> Any:
    length, width = args.footprint_m
    return SelectionParams(
        footprint_length_m=length, footprint_width_m=width, buffer_m=args.buffer_m,
        acceptance=AcceptanceParams(n_orientations=args.orientations),
    )


def _classifier(args: argparse.Namespace) -> Any:
    from vision.classifier import PnnClassifier, load_default

    if args.no_classifier:
        return None
    if args.model is not None:
        return PnnClassifier.from_bytes(args.model.read_bytes())
    return load_default()


def _read_image(path: Path) -> Any:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return img


def _site_json(site: Any) -> dict[str, Any]:
    return {
        "center_px": [round(site.center_px[0], 2), round(site.center_px[1], 2)],
        "polygon_px": [[round(x, 2), round(y, 2)] for x, y in site.polygon_px],
        "heading_deg": round(site.heading_deg, 2),
        "class": site.class_name,
        "class_probs": {k: round(v, 4) for k, v in site.class_probs.items()},
        "risk": round(site.risk, 4),
        "suitability": round(site.suitability, 4),
        "relaxed": site.relaxed,
        "free_margin_m": round(site.free_margin_m, 2),
        "area_m2": round(site.area_m2, 2),
        "reasons": list(site.reasons),
    }


def _cmd_select(args: argparse.Namespace) -> int:
    import cv2

    from vision.selection import draw_overlay, select_sites
    from vision.types import BadFrameError

    try:
        frame = _read_image(args.image)
        result = select_sites(frame, args.gsd_m, _params(args), classifier=_classifier(args))
    except (FileNotFoundError, BadFrameError, ValueError) as exc:
        print(json.dumps({"error": str(exc)}))
        return 2
    out = {
        "usable": result.usable,
        "reason": result.reason,
        "relaxed": result.relaxed,
        "sites": [_site_json(s) for s in result.sites],
        "timing_ms": {k: round(v, 3) for k, v in result.timing_ms.items()},
    }
    print(json.dumps(out))
    if args.overlay is not None:
        cv2.imwrite(str(args.overlay), draw_overlay(frame, result))
    return 0 if result.usable else 1


def _images_and_masks(root: Path) -> list[tuple[Path, Path]]:
    images = sorted(p for p in (root / "images").iterdir() if p.suffix.lower() in IMAGE_EXT)
    pairs = []
    for img in images:
        mask = root / "masks_coarse" / (img.stem + ".png")
        if mask.exists():
            pairs.append((img, mask))
        else:
            log.warning("no coarse mask for %s", img.name)
    return pairs


def _print_world_eval(label: str, summ: Any) -> None:
    print(f"{label}: top-1 safe {summ.top1_safe}/{summ.n_with_safe} "
          f"({100 * summ.top1_safe_rate:.1f} %), top-1 on a roof {summ.top1_on_roof}, "
          f"top-1 with a hazard within the margin {sum(summ.top1_near.values())} "
          f"{dict(sorted(summ.top1_near.items()))}, no site {summ.no_site}, unsafe top-1 "
          f"{summ.top1_unsafe}/{summ.n_worlds}, "
          f"median {summ.median_ms:.0f} ms/frame")
    print("  per layout (top-1 safe / worlds): " + ", ".join(
        f"{k} {a}/{b}" for k, (a, b) in summ.per_layout.items()))


def _cmd_eval_worlds(args: argparse.Namespace) -> int:
    from companion.site_eval import baseline_params, evaluate
    from sitl.realworld import FRAME_GSD_M, REPORT_SEEDS, TUNE_SEEDS, world_set

    if args.gsd_m is not None and abs(args.gsd_m - FRAME_GSD_M) > 1e-9:
        print(f"--worlds frames are {FRAME_GSD_M} m/px; got --gsd-m {args.gsd_m}",
              file=sys.stderr)
        return 2
    seeds = args.seeds or (REPORT_SEEDS if args.worlds == "report" else TUNE_SEEDS)
    try:
        worlds = world_set(args.worlds, seeds)
    except (OSError, ValueError) as exc:
        print(f"cannot compose the {args.worlds} worlds: {exc}", file=sys.stderr)
        return 2
    params = _params(args)
    clf = _classifier(args)
    print(f"{len(worlds)} worlds, split {args.worlds}, seeds {seeds[0]}-{seeds[-1]}, frames "
          f"1280x720 at {FRAME_GSD_M} m/px, footprint {params.footprint_length_m}x"
          f"{params.footprint_width_m} m, buffer {params.buffer_m} m, scoring margin "
          f"{args.margin_m} m")
    out: dict[str, Any] = {}
    if not args.no_baseline:
        _, base = evaluate(worlds, baseline_params(params), clf, args.margin_m)
        _print_world_eval("baseline (pre-issue-16 selector)", base)
        out["baseline_top1_safe_rate"] = base.top1_safe_rate
    results, summ = evaluate(worlds, params, clf, args.margin_m)
    _print_world_eval("new (surroundings, margins, built structure)", summ)
    out.update(top1_safe_rate=summ.top1_safe_rate, top1_on_roof=summ.top1_on_roof,
               top1_near_hazard=sum(summ.top1_near.values()), no_site=summ.no_site,
               n_with_safe=summ.n_with_safe)
    names = [*CLASS_NAMES, "other"]
    print("every returned site, truth (rows) vs predicted class (cols):")
    print(" " * 10 + " ".join(f"{c[:9]:>9s}" for c in names))
    for t in names:
        print(f"{t[:9]:>10s}" + " ".join(f"{summ.confusion.get((t, pr), 0):9d}" for pr in names))
    for r in results:
        if r.has_safe and not r.top1_safe:
            print(f"  unsafe/no site: {r.name} truth {r.top1_truth} pred {r.top1_pred} "
                  f"hazards {list(r.top1_hazards)} sites {r.n_sites}")
    if args.json:
        print(json.dumps(out))
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    import cv2

    from vision.selection import select_sites
    from vision.train import evaluate_image, summarise

    if args.worlds is not None:
        return _cmd_eval_worlds(args)
    if args.dir is None or args.gsd_m is None:
        print("eval-sites: give DIR and --gsd-m, or --worlds report|tune", file=sys.stderr)
        return 2
    params = _params(args)
    clf = _classifier(args)
    pairs = _images_and_masks(args.dir)
    if args.limit:
        pairs = pairs[: args.limit]
    if not pairs:
        print(f"no images with masks under {args.dir}", file=sys.stderr)
        return 2
    evals = []
    times = []
    print(f"{'image':32s} {'safe?':>5s} {'sites':>5s} {'top1 safe%':>10s} {'top1 truth':>10s} "
          f"{'pred':>9s} {'ms':>7s}")
    for img_path, mask_path in pairs:
        frame = _read_image(img_path)
        mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
        if mask is None:
            print(f"cannot read mask {mask_path}", file=sys.stderr)
            return 2
        t0 = time.perf_counter()
        res = select_sites(frame, args.gsd_m, params, classifier=clf)
        times.append((time.perf_counter() - t0) * 1e3)
        length_px = params.footprint_length_m / args.gsd_m
        width_px = params.footprint_width_m / args.gsd_m
        ev = evaluate_image(
            img_path.stem, mask, res.sites, res.feasible, res.scale, length_px, width_px,
            params.acceptance.n_orientations,
        )
        evals.append(ev)
        top = f"{100 * ev.top1_safe_frac:.1f}" if ev.top1_safe_frac is not None else "-"
        pred = res.sites[0].class_name if res.sites else "-"
        print(f"{img_path.stem:32s} {str(ev.has_safe_footprint):>5s} {ev.n_sites:5d} {top:>10s} "
              f"{ev.top1_class_true or '-':>10s} {pred:>9s} {times[-1]:7.1f}")
    summary = summarise(evals)
    summary["median_ms_per_image"] = float(sorted(times)[len(times) // 2])
    print()
    for k, v in summary.items():
        print(f"{k:40s} {v:.4f}" if isinstance(v, float) else f"{k:40s} {v}")
    if args.json:
        print(json.dumps(summary))
    return 0


def _load_labelled(data: Path) -> list[Any]:
    import cv2

    from vision.train import LabelledImage, detectree_sub_labels, dubai_sub_labels

    items = []
    dubai = data / "dubai" if (data / "dubai").is_dir() else data
    for img_path, mask_path in _images_and_masks(dubai):
        mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
        if mask is None:
            log.warning("cannot read %s", mask_path)
            continue
        items.append(LabelledImage(_read_image(img_path), dubai_sub_labels(mask), img_path.stem))
    trees = data / "detectree_trees"
    if trees.is_dir():
        for img_path in sorted((trees / "images").glob("*.tif")):
            mask_path = trees / "masks_tree" / img_path.name
            img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
            mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
            if img is None or mask is None:
                log.warning("cannot read %s", img_path)
                continue
            items.append(
                LabelledImage(img, detectree_sub_labels(img, mask), "detectree_" + img_path.stem)
            )
    return items


def heldout_split(image_ids: list[str]) -> list[bool]:
    """Held-out images (split by image): Dubai parts 003 and 007 of every tile, detectree _19,
    synthetic world seeds 1003, 1007, ... (every 4th world: ``synth_s<seed>_f<frame>``)."""
    out = []
    for i in image_ids:
        if i.startswith("synth_s"):
            out.append(int(i[len("synth_s"):].split("_")[0]) % 4 == 3)
        else:
            out.append(i.endswith(("part_003", "part_007", "_19")))
    return out


def _load_synthetic(n_worlds: int, n_frames: int) -> list[Any]:
    from companion.synthetic_frames import SYNTH_SEED0, render_synthetic_frames
    from vision.train import LabelledImage, synthetic_side_range_px, synthetic_sub_labels

    items = []
    for w in range(n_worlds):
        for img, lab, gsd, fid in render_synthetic_frames(SYNTH_SEED0 + w, n_frames):
            items.append(LabelledImage(img, synthetic_sub_labels(lab), fid,
                                       synthetic_side_range_px(gsd), "synthetic"))
    return items


def _cmd_train(args: argparse.Namespace) -> int:
    import numpy as np

    from vision.classifier import DEFAULT_MODEL
    from vision.train import train_classifier

    if args.cells:
        from companion.cell_training import train_cells

        return train_cells(args.data, args.out, seed=args.seed, hgb=not args.skip_hgb)
    items = _load_labelled(args.data)
    if not items:
        print(f"no labelled images under {args.data}", file=sys.stderr)
        return 2
    if args.synthetic > 0:
        items += _load_synthetic(args.synthetic, args.synthetic_frames)
    held = heldout_split([it.image_id for it in items])
    t0 = time.perf_counter()
    rep = train_classifier(
        items, held, FeatureParams(), seed=args.seed, n_per_sub=args.per_class, mine=args.mine
    )
    out = args.out
    if out is None:
        out = Path(__file__).resolve().parents[1] / "vision" / "models" / DEFAULT_MODEL
    out.write_bytes(rep.model.save_bytes())
    if args.heldout_model_out is not None:
        args.heldout_model_out.write_bytes(rep.heldout_model.save_bytes())
    print(f"images: {len(items)} ({sum(held)} held out: {', '.join(rep.heldout_ids)})")
    print(f"patches: train {rep.n_train}, held-out {rep.n_test}; "
          f"sigma (grouped CV) {rep.heldout_model.sigma}; cv error {rep.cv_error}")
    print("held-out confusion (rows truth, cols predicted):")
    short = [c[:9] for c in CLASS_NAMES]
    print(" " * 10 + " ".join(f"{c:>9s}" for c in short))
    for name, row in zip(short, rep.confusion, strict=True):
        print(f"{name:>10s}" + " ".join(f"{v:9d}" for v in row))
    sc = rep.scores
    print(f"held-out accuracy {100 * sc['accuracy']:.2f} %, severity-weighted error "
          f"{sc['severity_weighted_error']:.4f} (score {100 * sc['severity_weighted_score']:.2f} %)")
    for dom, conf in rep.confusion_by_domain.items():
        print(f"held-out confusion, {dom} images only:")
        print(" " * 10 + " ".join(f"{c:>9s}" for c in short))
        for name, row in zip(short, conf, strict=True):
            print(f"{name:>10s}" + " ".join(f"{v:9d}" for v in row))
        print(f"  {dom}: accuracy {100 * np.trace(conf) / max(1, conf.sum()):.2f} % "
              f"({int(conf.sum())} patches)")
    per = rep.confusion.diagonal() / np.maximum(1, rep.confusion.sum(axis=1))
    print("per-class recall: " + ", ".join(f"{c} {100 * r:.1f}%" for c, r in zip(CLASS_NAMES, per, strict=True)))
    print(f"model (all images, sigma {rep.model.sigma}) -> {out} ({out.stat().st_size} bytes); "
          f"{time.perf_counter() - t0:.1f} s")
    print(json.dumps({"accuracy": sc["accuracy"], "severity_weighted_error": sc["severity_weighted_error"],
                      "n_test": rep.n_test, "sigma": rep.model.sigma}))
    return 0
