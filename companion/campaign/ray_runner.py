"""Ray campaign runner (``forcedland campaign --ray ADDRESS|auto``; ``pip install
forcedland[campaign]``): one Ray task per run, rows streamed back to the driver with
``ray.wait`` and written there — nothing is shared through files (each run's own logs stay on
the node that flew it, under the same ``DIR/runs/<run_id>`` path).

At most one task per cluster CPU is in flight, so a task's wall-clock limit counts from its
submission ≈ its start; a task past ``timeout_s`` is cancelled with ``force=True`` (its worker
process is killed) and recorded as ``hang``. A task that raised or whose worker died is a
``crash`` row with Ray's traceback. Ray is imported only here.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, TextIO

from companion.campaign import results
from companion.campaign.execute import STATUS_CRASH, STATUS_HANG, failed_row
from companion.campaign.runner import (
    WORKER_ENV,
    Progress,
    RunSummary,
    Sink,
    pending_runs,
    world_key,
)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray: pip install 'forcedland[campaign]'") from None
    return ray


def init(address: str | None = None, num_cpus: int | None = None) -> Any:
    """Connect to (``address``: ``auto`` or ``ray://HOST:PORT`` / ``HOST:PORT``) or start
    (``None``: a local cluster of ``num_cpus``) Ray; the workers see this checkout's packages
    first (``PYTHONPATH``), as the local pool does."""
    ray = _import_ray()
    if ray.is_initialized():
        return ray
    src = str(Path(__file__).resolve().parents[2])
    path = os.pathsep.join(p for p in (src, os.environ.get("PYTHONPATH", "")) if p)
    env = {"PYTHONPATH": path, **WORKER_ENV}
    kw: dict[str, Any] = {"runtime_env": {"env_vars": env}, "log_to_driver": False,
                          "configure_logging": False}
    if address is None:
        kw.update(num_cpus=num_cpus, include_dashboard=False)
    try:
        ray.init(address=address, **kw)
    except Exception as e:  # noqa: BLE001 - ConnectionError, ValueError, RuntimeError ...
        raise RuntimeError(f"cannot start or reach Ray at {address or 'a local cluster'}: "
                           f"{type(e).__name__}: {e}") from e
    return ray


def _task(params: dict[str, Any], log_root: str) -> dict[str, Any]:
    import logging

    from companion.campaign.execute import execute

    logging.getLogger().setLevel(logging.ERROR)  # ERROR records reach the run's collector

    return execute(params, log_root)


def run_ray(runs: list[dict[str, Any]], out_dir: str | Path, address: str | None = None,
            timeout_s: float = 600.0, progress: TextIO | None = None,
            batch: int = 16) -> RunSummary:
    """Run every run not yet in ``out_dir`` as Ray tasks (cluster at ``address``; an already
    initialised Ray is used as it is). Ctrl-C cancels what is in flight and keeps the rest."""
    ray = init(address)
    out = Path(out_dir)
    (out / results.RUNS_DIR).mkdir(parents=True, exist_ok=True)
    log_root = str(out.resolve() / results.RUNS_DIR)
    todo, skipped = pending_runs(runs, out)
    summary = RunSummary(len(runs), skipped)
    if not todo:
        return summary
    remote = ray.remote(num_cpus=1, max_retries=0)(_task)
    cap = max(1, int(ray.cluster_resources().get("CPU", 1)))
    t0 = time.perf_counter()
    prog = Progress(len(todo), progress)
    sink = Sink(out, batch)
    # runs over the same world next to each other: a Ray worker process keeps its worlds too
    order = sorted(range(len(todo)), key=lambda i: (str(world_key(todo[i])), i))
    queue = [todo[i] for i in reversed(order)]
    flying: dict[Any, tuple[dict[str, Any], float]] = {}

    def on_row(row: dict[str, Any]) -> None:
        summary.rows.append(row)
        summary.finished += 1
        sink.add(row)
        prog.add(row)

    try:
        while queue or flying:
            while queue and len(flying) < cap:
                p = queue.pop()
                flying[remote.remote(p, log_root)] = (p, time.perf_counter())
            ready, _ = ray.wait(list(flying), num_returns=1, timeout=1.0)
            for ref in ready:
                p, t_sub = flying.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - RayTaskError, WorkerCrashedError
                    row = failed_row(p, STATUS_CRASH, f"{type(e).__name__}: {e}",
                                     str(Path(log_root) / p["run_id"]),
                                     time.perf_counter() - t_sub)
                on_row(row)
            now = time.perf_counter()
            for ref, (p, t_sub) in list(flying.items()):
                if now - t_sub > timeout_s:
                    ray.cancel(ref, force=True)
                    del flying[ref]
                    on_row(failed_row(p, STATUS_HANG,
                                      f"no result within {timeout_s:g} s wall-clock: Ray "
                                      "task cancelled (worker killed)",
                                      str(Path(log_root) / p["run_id"]), now - t_sub))
    except KeyboardInterrupt:
        summary.interrupted = True
        for ref in flying:
            ray.cancel(ref, force=True)
        prog.stream.write(f"\ninterrupted: {summary.finished} finished runs kept\n")
    finally:
        sink.flush()
        summary.wall_s = time.perf_counter() - t0
    return summary
