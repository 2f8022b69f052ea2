"""Site-level safety on the held-out real-texture worlds (sitl.realworld, split "report",
seeds 201-220, 7 layouts = 140 worlds; ``--split dev``: the report textures' seeds 101-120
that were looked at while designing; ``--split tune``: the tuning split), today's selector (baseline: no surroundings stage)
beside the new one; 1280x720 frames at 5 cm/px, 2x2 m footprint, 1 m buffer, shipped PNN and
cell model. A top-1 site is safe when its footprint is all grass/bare soil and footprint + 1 m
touches no water, road, vehicle, building, person or canopy.

Last line: ``top1_safe_rate=... baseline_top1_safe_rate=... top1_on_roof=...
top1_near_hazard=... no_site=... n_worlds=... seeds=201-220``.

Run from the project root: ``.venv/bin/python bench/site_safety.py [--split tune]``.
"""

from __future__ import annotations

import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(_ROOT, "bench")
sys.path[:] = [_ROOT] + [p for p in sys.path if os.path.abspath(p or ".") not in (_ROOT, _BENCH)]
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402

import cv2  # noqa: E402

from companion.site_eval import baseline_params, evaluate  # noqa: E402
from sitl.realworld import DEV_SEEDS, REPORT_SEEDS, TUNE_SEEDS, world_set  # noqa: E402
from vision.classifier import load_default  # noqa: E402
from vision.params import SelectionParams  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", choices=("report", "dev", "tune"), default="report")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    seeds = {"report": REPORT_SEEDS, "dev": DEV_SEEDS, "tune": TUNE_SEEDS}[args.split]
    worlds = world_set("tune" if args.split == "tune" else "report", seeds)
    params = SelectionParams(footprint_length_m=2.0, footprint_width_m=2.0, buffer_m=1.0)
    clf = load_default()
    _, base = evaluate(worlds, baseline_params(params), clf)
    res, new = evaluate(worlds, params, clf)
    for name, s in (("baseline", base), ("new", new)):
        print(f"{name:9s} top-1 safe {s.top1_safe}/{s.n_with_safe} ({100 * s.top1_safe_rate:.1f} %)"
              f", on a roof {s.top1_on_roof}, hazard within 1 m {dict(s.top1_near)}, "
              f"no site {s.no_site}, unsafe top-1 {s.top1_unsafe}/{s.n_worlds}; per layout "
              f"{s.per_layout}")
    for r in res:
        if r.has_safe and not r.top1_safe:
            print(f"  new, not safe: {r.name} truth {r.top1_truth} hazards {list(r.top1_hazards)}"
                  f" sites {r.n_sites}")
    print(f"top1_safe_rate={new.top1_safe_rate:.4f} baseline_top1_safe_rate="
          f"{base.top1_safe_rate:.4f} top1_on_roof={new.top1_on_roof} baseline_top1_on_roof="
          f"{base.top1_on_roof} top1_near_hazard={sum(new.top1_near.values())} "
          f"no_site={new.no_site} baseline_no_site={base.no_site} "
          f"top1_unsafe={new.top1_unsafe} baseline_top1_unsafe={base.top1_unsafe} "
          f"n_worlds={len(worlds)} split={args.split} "
          f"seeds={seeds[0]}-{seeds[-1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
