"""Ray campaign runner (``forcedland campaign --ray ADDRESS|auto``; ``pip install
forcedland[campaign]``): one Ray (actor) task per run on one long-lived actor per cluster CPU,
a run going to the actor that already holds its world; rows streamed back to the driver with
``ray.wait`` and written there — nothing is shared through files (each run's own logs stay on
the node that flew it, under the same ``DIR/runs/<run_id>`` path).

One task per actor is in flight, so a task's wall-clock limit counts from its submission =
its start; past ``timeout_s`` its actor is killed (and replaced) and the run recorded as
``hang``. A task that raised or whose actor died is a ``crash`` row with Ray's traceback. Ray is imported only here.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any, TextIO

from companion.campaign import results
from companion.campaign.execute import STATUS_CRASH, STATUS_HANG, execute, failed_row
from companion.campaign.runner import (
    WORKER_ENV,
    Progress,
    RunSummary,
    Sink,
    pending_runs,
)
from companion.campaign.schedule import Scheduler, WorkerCache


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
    logging.getLogger().setLevel(logging.ERROR)  # ERROR records reach the run's collector
    return execute(params, log_root)


class _Worker:
    """A Ray actor: one worker process running campaign runs one at a time."""

    def run(self, params: dict[str, Any], log_root: str) -> dict[str, Any]:
        return _task(params, log_root)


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
    # one long-lived actor per cluster CPU (a worker process keeping its worlds, like the
    # local pool's); each run is one actor task, sent to the actor that already holds its
    # world when one is free
    actor_cls = ray.remote(num_cpus=1, max_restarts=0)(_Worker)
    cap = max(1, int(ray.cluster_resources().get("CPU", 1)))
    actors = [actor_cls.remote() for _ in range(cap)]
    worlds = [WorkerCache() for _ in range(cap)]
    free = list(range(cap))
    t0 = time.perf_counter()
    prog = Progress(len(todo), progress)
    sink = Sink(out, batch)
    queue = Scheduler(todo)  # each run to the actor that holds its world (schedule.py)
    flying: dict[Any, tuple[int, dict[str, Any], float]] = {}

    def on_row(row: dict[str, Any]) -> None:
        summary.rows.append(row)
        summary.finished += 1
        sink.add(row)
        prog.add(row)

    def replace(i: int) -> None:
        ray.kill(actors[i], no_restart=True)
        actors[i] = actor_cls.remote()
        worlds[i] = WorkerCache()

    try:
        while queue or flying:
            while queue and free:
                i = free.pop()
                p = queue.take(worlds[i], [w for j, w in enumerate(worlds) if j != i])
                flying[actors[i].run.remote(p, log_root)] = (i, p, time.perf_counter())
            ready, _ = ray.wait(list(flying), num_returns=1, timeout=1.0)
            for ref in ready:
                i, p, t_sub = flying.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - RayTaskError, RayActorError
                    row = failed_row(p, STATUS_CRASH, f"{type(e).__name__}: {e}",
                                     str(Path(log_root) / p["run_id"]),
                                     time.perf_counter() - t_sub)
                    replace(i)
                free.append(i)
                on_row(row)
            now = time.perf_counter()
            for ref, (i, p, t_sub) in list(flying.items()):
                if now - t_sub > timeout_s:
                    del flying[ref]
                    replace(i)
                    free.append(i)
                    on_row(failed_row(p, STATUS_HANG,
                                      f"no result within {timeout_s:g} s wall-clock: Ray "
                                      "actor killed",
                                      str(Path(log_root) / p["run_id"]), now - t_sub))
    except KeyboardInterrupt:
        summary.interrupted = True
        prog.stream.write(f"\ninterrupted: {summary.finished} finished runs kept\n")
    finally:
        for a in actors:
            ray.kill(a, no_restart=True)
        sink.flush()
        summary.wall_s = time.perf_counter() - t0
    return summary
