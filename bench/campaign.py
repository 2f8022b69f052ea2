"""Campaign throughput and the fault campaign's figures.

The same runs of ``campaigns/faults.toml`` (small size below: low hover, short limit, 480×270
camera) three ways, each in a fresh directory: the local pool with 1 worker, with 2 workers,
and a local Ray cluster of 2 CPUs (started here), ``--repeat`` times alternating, the best
wall time of each kind kept. Then the fault claims over the first 2-worker table.

runs_per_core_min = runs per minute on one worker; scaling_2_workers = (wall 1 worker / wall 2
workers) / 2 (1.0 = linear); ray_overhead_pct = (wall Ray incl. ray.init − wall local 2
workers incl. starting its processes) / wall local 2 workers × 100; safe_rate / safe_rate_ci95_low = safe touchdowns over the landing runs and the
Wilson 95 % lower bound; crashes = crashed or hung runs; unsafe_commands = commands after a
yield; max_yield_latency_s = worst pilot-change → stand-down. cpu_s_per_run = CPU seconds of
the worker processes per run (1-worker pass): on a shared machine wall-clock scaling also
measures the neighbours, this does not.

Usage: ``python bench/campaign.py [--runs N] [--repeat N] [--no-ray] [--keep DIR]``
Last line: ``runs_per_core_min=… scaling_2_workers=… ray_overhead_pct=… safe_rate=…
safe_rate_ci95_low=… crashes=… unsafe_commands=… max_yield_latency_s=… cpu_s_per_run=…``
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SIZE = (
    "campaign.scenarios=['pilot_override','camera_dead','motor_failure','gps_loss',"
    "'battery_critical']",
    "campaign.seeds=[1, 2, 3]", "campaign.camera=[480, 270]", "campaign.timeout_s=240",
    "fixed.failure_agl_m=12.0", "fixed.max_sim_s=75.0", "campaign.overlays=2",
)


def _pick(runs: list[dict], n: int) -> list[dict]:
    """``n`` runs spread over the campaign (every k-th), deterministic."""
    if n >= len(runs):
        return runs
    step = len(runs) / n
    return [runs[int(i * step)] for i in range(n)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=16, help="runs per pass (default 16)")
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray pass")
    ap.add_argument("--repeat", type=int, default=2,
                    help="alternating passes; the best wall time of each kind (default 2)")
    ap.add_argument("--keep", default=None, help="keep the campaign dirs under DIR")
    args = ap.parse_args()

    from companion.campaign import results
    from companion.campaign.report import headline
    from companion.campaign.runner import run_local
    from companion.campaign.spec import load_spec

    camp = load_spec(ROOT / "campaigns" / "faults.toml", SIZE)
    runs = _pick(list(camp.runs), args.runs)
    print(f"spec campaigns/faults.toml with {' '.join(SIZE)}")
    print(f"{len(runs)} of its {len(camp.runs)} runs; seeds "
          f"{sorted({r['seed'] for r in runs})}, sample_seed 12")
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="fl-bench-camp-"))
    root.mkdir(parents=True, exist_ok=True)
    walls: dict[str, float] = {}

    cpus: dict[str, float] = {}
    ray_runner: Any = None
    if not args.no_ray:
        try:
            from companion.campaign import ray_runner
        except ImportError:
            print("no ray: pip install 'forcedland[campaign]'")
    # passes alternate (1 worker, 2 workers, Ray) and each figure is the best of the repeats:
    # on a shared machine the neighbours' load only ever slows a pass down
    for rep in range(args.repeat):
        for w in (1, 2):
            c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            s = run_local(runs, root / f"local{w}-{rep}", workers=w, timeout_s=camp.timeout_s)
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)
            walls[f"local{w}"] = min(walls.get(f"local{w}", float("inf")), s.wall_s)
            cpus[f"local{w}"] = min(cpus.get(f"local{w}", float("inf")), cpu)
            print(f"pass {rep + 1} local {w} worker(s): {s.finished} runs in {s.wall_s:.1f} s "
                  f"wall, {cpu:.1f} s worker CPU, load {os.getloadavg()[0]:.1f}")
        if ray_runner is not None:
            t0 = time.perf_counter()
            ray = ray_runner.init(None, num_cpus=2)
            t_init = time.perf_counter() - t0
            try:
                s = ray_runner.run_ray(runs, root / f"ray-{rep}", timeout_s=camp.timeout_s)
            finally:
                ray.shutdown()
            # Ray's start-up counts: the local pool's process start-up does too
            walls["ray"] = min(walls.get("ray", float("inf")), s.wall_s + t_init)
            print(f"pass {rep + 1} ray 2 CPUs: {s.finished} runs in {s.wall_s:.1f} s wall "
                  f"+ {t_init:.1f} s ray.init, load {os.getloadavg()[0]:.1f}")
            a = {r["run_id"]: r for r in results.read_rows(root / "local2-0")}
            same = sum(r["trace_sha"] == a[r["run_id"]]["trace_sha"]
                       for r in results.read_rows(root / f"ray-{rep}"))
            print(f"ray vs local: {same}/{len(a)} runs with the identical decision trace")
    cpu_per_run = cpus["local1"] / len(runs)
    ray_overhead = ((walls["ray"] - walls["local2"]) / walls["local2"] * 100.0
                    if "ray" in walls else float("nan"))

    rows = results.read_rows(root / "local2-0")
    h = headline(rows)
    print(f"safe {h['safe']}/{h['landings']} landing runs; ok {h['ok']}/{h['runs']}; "
          f"{h['yields']} yields; dirs in {root}")
    rpcm = len(runs) / (walls["local1"] / 60.0)
    scaling = walls["local1"] / walls["local2"] / 2.0
    print(f"runs_per_core_min={rpcm:.2f} scaling_2_workers={scaling:.3f} "
          f"ray_overhead_pct={ray_overhead:.1f} safe_rate={h['safe_rate']:.3f} "
          f"safe_rate_ci95_low={h['safe_ci95'][0]:.3f} crashes={h['crashes'] + h['hangs']} "
          f"unsafe_commands={h['unsafe_commands']} "
          f"max_yield_latency_s={h['max_yield_latency_s']:.3f} cpu_s_per_run={cpu_per_run:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
