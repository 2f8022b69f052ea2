"""Campaign throughput and the fault campaign's figures.

The same runs of ``campaigns/faults.toml`` (small size below: low hover, short limit, 480×270
camera) three ways, each in a fresh directory: the local pool with 1 worker, with 2 workers,
and a local Ray cluster of 2 CPUs (started here), ``--repeat`` times interleaved (the order
reversed every other repeat, so a neighbour's load drifting over the bench does not favour one
kind). Then the fault claims over the first 2-worker table.

The machine may be shared: every pass reports the neighbours' CPU use over it (``others``:
cores busy machine-wide from /proc/stat minus this bench's own processes) and the 1-min load
average. Two figures per ratio:

- wall: scaling_2_workers = (wall 1 worker / wall 2 workers) / 2 (1.0 = linear), from the best
  wall time of each kind (a neighbour only ever slows a pass down); ray_overhead_pct = (wall
  Ray incl. ray.init − wall local 2 workers incl. starting its processes) / wall local × 100.
- CPU (``*_cpu``): the same ratios with each pass's critical path in CPU seconds instead of
  wall — the CPU of the busiest worker process through its last run (``worker_cpu_s``: its
  imports, world generations and runs), plus ray.init's wall for Ray. Neighbours do not move
  it; what a second worker costs in duplicated work or imbalance does.

runs_per_core_min = runs per minute on one worker (best wall); safe_rate / safe_rate_ci95_low
= safe touchdowns over the landing runs and the Wilson 95 % lower bound; crashes = crashed or
hung runs; unsafe_commands = commands after a yield; max_yield_latency_s = worst pilot-change →
stand-down; cpu_s_per_run = mean CPU seconds of one run (1-worker passes).

Usage: ``python bench/campaign.py [--runs N] [--repeat N] [--no-ray] [--keep DIR]``
Last line: ``runs_per_core_min=… scaling_2_workers=… ray_overhead_pct=… safe_rate=…
safe_rate_ci95_low=… crashes=… unsafe_commands=… max_yield_latency_s=… scaling_2_workers_cpu=…
ray_overhead_cpu_pct=… cpu_s_per_run=… others_cores=… machine_ceiling=…``

machine_ceiling: two pure-Python processes against one (work per CPU-second each): the
scaling this machine gives any second process, measured before the passes.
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


def _cpu_busy() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine so far (/proc/stat)."""
    with open("/proc/stat") as f:
        v = [float(x) for x in f.readline().split()[1:]]
    hz = os.sysconf("SC_CLK_TCK")
    idle = v[3] + (v[4] if len(v) > 4 else 0.0)
    return (sum(v[:8]) - idle) / hz, sum(v[:8]) / hz


def _own_cpu() -> float:
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    m = resource.getrusage(resource.RUSAGE_SELF)
    return c.ru_utime + c.ru_stime + m.ru_utime + m.ru_stime


class Pass:
    """Wall time, own CPU and the neighbours' CPU use (cores) over one pass."""

    def __enter__(self) -> Pass:
        self.t0 = time.perf_counter()
        self.busy0, _ = _cpu_busy()
        self.own0 = _own_cpu()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall_s = time.perf_counter() - self.t0
        busy1, _ = _cpu_busy()
        self.own_s = _own_cpu() - self.own0
        # Ray's daemons are not our children until reaped: 'others' may include them
        self.others_cores = max(0.0, (busy1 - self.busy0 - self.own_s) / self.wall_s)
        self.load1 = os.getloadavg()[0]


def _spin(seconds: float, out: Any) -> None:
    """Pure-Python work for ``seconds`` of CPU; puts (units, cpu_s) on ``out``."""
    c0 = time.process_time()
    n = 0
    while time.process_time() - c0 < seconds:
        x = 0
        for i in range(20000):
            x += i * i % 7
        n += 1
    out.put((n, time.process_time() - c0))


def machine_ceiling(seconds: float = 3.0) -> tuple[float, float]:
    """(2-process / 1-process work per CPU-second, neighbours' cores meanwhile): what the
    machine itself gives a second busy process (1.0 = a second core as fast as the first;
    shared vCPU hardware or a lower all-core clock show up here, not in our code)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    rates = []
    with Pass() as ps:
        for k in (1, 2):
            q = ctx.Queue()
            procs = [ctx.Process(target=_spin, args=(seconds, q)) for _ in range(k)]
            for p in procs:
                p.start()
            got = [q.get() for _ in procs]
            for p in procs:
                p.join()
            rates.append(sum(n / c for n, c in got) / k)
    return rates[1] / rates[0], ps.others_cores


def _critical_cpu(rows: list[dict[str, Any]]) -> float:
    """CPU seconds of the busiest worker process through its last run."""
    per: dict[Any, float] = {}
    for r in rows:
        if r.get("worker_cpu_s") is not None:
            per[r["pid"]] = max(per.get(r["pid"], 0.0), float(r["worker_cpu_s"]))
    return max(per.values()) if per else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=66,
                    help="runs per pass (default 66: all of the CI size; short passes measure "
                    "the workers' start-up and the last run's tail, not the pool)")
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray pass")
    ap.add_argument("--repeat", type=int, default=1,
                    help="interleaved passes of each kind (default 1)")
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
          f"{sorted({r['seed'] for r in runs})}, sample_seed 12; {os.cpu_count()} cores")
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="fl-bench-camp-"))
    root.mkdir(parents=True, exist_ok=True)

    ray_runner: Any = None
    if not args.no_ray:
        try:
            from companion.campaign import ray_runner
        except ImportError:
            print("no ray: pip install 'forcedland[campaign]'")
    ceiling, ceil_others = machine_ceiling()
    print(f"machine: a second busy process does {ceiling:.3f} of the first's work per CPU-s "
          f"(others {ceil_others:.2f} cores)")
    kinds = ["local1", "local2"] + (["ray"] if ray_runner is not None else [])
    walls: dict[str, list[float]] = {k: [] for k in kinds}
    crit: dict[str, list[float]] = {k: [] for k in kinds}
    others: list[float] = []
    cpu_run: list[float] = []
    for rep in range(args.repeat):
        for kind in (kinds if rep % 2 == 0 else kinds[::-1]):
            d = root / f"{kind}-{rep}"
            t_init = 0.0
            with Pass() as ps:
                if kind == "ray":
                    t0 = time.perf_counter()
                    ray = ray_runner.init(None, num_cpus=2)
                    t_init = time.perf_counter() - t0
                    try:
                        s = ray_runner.run_ray(runs, d, timeout_s=camp.timeout_s)
                    finally:
                        ray.shutdown()
                else:
                    s = run_local(runs, d, workers=int(kind[-1]), timeout_s=camp.timeout_s)
            rows = results.read_rows(d)
            # Ray's start-up counts, as the local pool's process start-up does
            walls[kind].append(ps.wall_s)
            crit[kind].append(_critical_cpu(rows) + t_init)
            others.append(ps.others_cores)
            if kind == "local1":
                cpu_run += [float(r["cpu_s"]) for r in rows if r.get("cpu_s") is not None]
            print(f"pass {rep + 1} {kind}: {s.finished} runs in {ps.wall_s:.1f} s wall"
                  f"{f' (ray.init {t_init:.1f} s)' if kind == 'ray' else ''}, critical "
                  f"path {crit[kind][-1]:.1f} s CPU, {sum(r['cpu_s'] or 0 for r in rows):.1f}"
                  f" s run CPU in {len({r['pid'] for r in rows})} worker(s); others "
                  f"{ps.others_cores:.2f} cores, load {ps.load1:.2f}")
            if kind == "ray":
                a = {r["run_id"]: r for r in results.read_rows(root / "local2-0")}
                same = sum(r["trace_sha"] == a[r["run_id"]]["trace_sha"] for r in rows)
                print(f"ray vs local: {same}/{len(a)} runs with the identical decision trace")

    def ratio(a: str, b: str, src: dict[str, list[float]]) -> float:
        return min(src[a]) / min(src[b])

    scaling = ratio("local1", "local2", walls) / 2.0
    scaling_cpu = ratio("local1", "local2", crit) / 2.0
    pairs = [w1 / w2 / 2.0 for w1, w2 in zip(walls["local1"], walls["local2"], strict=True)]
    print("scaling per repeat (wall): " + " ".join(f"{x:.3f}" for x in pairs))
    run_cpu = {k: [sum(float(r.get("cpu_s") or 0.0) for r in results.read_rows(
        root / f"{k}-{i}")) for i in range(args.repeat)] for k in ("local1", "local2")}
    work = [a / b for a, b in zip(run_cpu["local1"], run_cpu["local2"], strict=True)]
    print("run CPU 1 worker / 2 workers (same runs): " + " ".join(f"{x:.3f}" for x in work)
          + " (< 1: each run costs more CPU with both cores busy)")
    ray_over = ray_over_cpu = float("nan")
    if "ray" in walls:
        ray_over = (ratio("ray", "local2", walls) - 1.0) * 100.0
        ray_over_cpu = (ratio("ray", "local2", crit) - 1.0) * 100.0
    rows = results.read_rows(root / "local2-0")
    h = headline(rows)
    print(f"safe {h['safe']}/{h['landings']} landing runs; ok {h['ok']}/{h['runs']}; "
          f"{h['yields']} yields; dirs in {root}")
    rpcm = len(runs) / (min(walls["local1"]) / 60.0)
    print(f"runs_per_core_min={rpcm:.2f} scaling_2_workers={scaling:.3f} "
          f"ray_overhead_pct={ray_over:.1f} safe_rate={h['safe_rate']:.3f} "
          f"safe_rate_ci95_low={h['safe_ci95'][0]:.3f} crashes={h['crashes'] + h['hangs']} "
          f"unsafe_commands={h['unsafe_commands']} "
          f"max_yield_latency_s={h['max_yield_latency_s']:.3f} "
          f"scaling_2_workers_cpu={scaling_cpu:.3f} ray_overhead_cpu_pct={ray_over_cpu:.1f} "
          f"cpu_s_per_run={sum(cpu_run) / max(1, len(cpu_run)):.2f} "
          f"others_cores={sum(others) / len(others):.2f} machine_ceiling={ceiling:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
