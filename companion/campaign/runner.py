"""Local campaign runner: a pool of worker processes (one per core by default), each run with a
wall-clock limit, resumable, with a progress line on stderr.

Workers are long-lived processes (``spawn``: a clean interpreter, no state inherited from the
parent) fed one run at a time through a pipe once it has said READY (imports done); the parent keeps
the deadline of each, counted from the run's dispatch. A run past
``timeout_s`` has its worker killed and is recorded as ``hang``; a worker that dies (segfault,
OOM kill) records its run as ``crash`` with the exit code; either way a fresh worker takes the
next run. Rows are appended in batches (:func:`results.write_part`); Ctrl-C stops the workers
and writes what finished.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any, TextIO

from companion.campaign import results
from companion.campaign.execute import STATUS_CRASH, STATUS_HANG, execute, failed_row
from companion.campaign.schedule import Scheduler, WorkerCache, world_key

__all__ = ["WORKER_ENV", "LocalPool", "Progress", "RunSummary", "Sink", "pending_runs",
           "run_local", "world_key"]

log = logging.getLogger(__name__)

# every worker (local or Ray) runs single-threaded BLAS: one process per core is the
# parallelism, and a threaded matmul sums in another order — the classifier's scores would
# differ in the last bits between a worker with 1 thread and one with 2, and so would the
# decisions that depend on them (bit-for-bit reproduction needs the same float path)
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class RunSummary:
    """What a campaign call did: runs asked for, skipped (already in DIR), finished here,
    and whether it was interrupted."""

    total: int
    skipped: int
    finished: int = 0
    interrupted: bool = False
    wall_s: float = 0.0
    rows: list[dict[str, Any]] = field(default_factory=list)


class Progress:
    """``[ 12/60]  20 % ETA 1m05s  safe 9/10 (90 %)  crash 0  hang 0`` on one stderr line."""

    def __init__(self, total: int, stream: TextIO | None = None, every_s: float = 0.5) -> None:
        self.total = total
        self.n = 0
        self.safe = self.landings = self.crash = self.hang = 0
        self.t0 = time.perf_counter()
        self.stream = stream if stream is not None else sys.stderr
        self.every_s = every_s
        self._last = -1e9
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def add(self, row: dict[str, Any]) -> None:
        self.n += 1
        if row.get("landing") and row.get("status") == "done":
            self.landings += 1
            self.safe += bool(row.get("safe"))
        self.crash += row.get("status") == STATUS_CRASH
        self.hang += row.get("status") == STATUS_HANG
        self.show(force=self.n == self.total)

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        eta = el / self.n * (self.total - self.n) if self.n else float("nan")
        pct = 100.0 * self.n / self.total if self.total else 100.0
        sr = f"{100.0 * self.safe / self.landings:.0f} %" if self.landings else "-"
        w = len(str(self.total))
        return (f"[{self.n:>{w}}/{self.total}] {pct:3.0f} % ETA {_dur(eta)}  safe "
                f"{self.safe}/{self.landings} ({sr})  crash {self.crash}  hang {self.hang}")

    def show(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last < self.every_s:
            return
        self._last = now
        end = "\n" if (force or not self._tty) else ""
        self.stream.write(("\r" if self._tty else "") + self.line() + end)
        self.stream.flush()


def _dur(s: float) -> str:
    if s != s or s == float("inf"):
        return "--"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Sink:
    """Buffers rows and appends them as part files every ``batch`` rows or ``every_s``."""

    def __init__(self, out_dir: str | Path, batch: int = 16, every_s: float = 30.0) -> None:
        self.out_dir = out_dir
        self.batch = batch
        self.every_s = every_s
        self.buf: list[dict[str, Any]] = []
        self._t = time.perf_counter()

    def add(self, row: dict[str, Any]) -> None:
        self.buf.append(row)
        if len(self.buf) >= self.batch or time.perf_counter() - self._t >= self.every_s:
            self.flush()

    def flush(self) -> None:
        results.write_part(self.out_dir, self.buf)
        self.buf = []
        self._t = time.perf_counter()


def pending_runs(runs: Iterable[dict[str, Any]], out_dir: str | Path) -> tuple[
        list[dict[str, Any]], int]:
    """The runs not yet in ``out_dir`` and how many were skipped."""
    done = results.done_ids(out_dir)
    todo = [r for r in runs if r["run_id"] not in done]
    return todo, len(done & {r["run_id"] for r in runs})


# ---------------------------------------------------------------------- worker side
def _worker(conn: Connection, log_root: str, target: Callable[..., dict[str, Any]] | None
            ) -> None:
    """Worker loop: receive a parameter dict, send back its row; None ends it. ``target``:
    ``(params, log_root) -> row`` (default :func:`execute.execute`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C does
    # ERROR records reach the run's collector (execute), nothing is printed
    root = logging.getLogger()
    root.setLevel(logging.ERROR)
    root.addHandler(logging.NullHandler())
    # the imports (~2 s of CPU, far more on a loaded machine) before the first run: a run's
    # wall-clock limit counts from the worker's READY, so it measures the run, not the start
    import companion.scenarios  # noqa: F401

    run = execute if target is None else target
    conn.send(READY)
    while True:
        try:
            params = conn.recv()
        except EOFError:
            return
        if params is None:
            return
        conn.send(run(params, log_root))


READY = "ready"  # a worker's first message: imports done, give it a run


@dataclass
class _Slot:
    proc: Any
    conn: Connection
    params: dict[str, Any] | None = None
    deadline: float = 0.0
    started: float = 0.0
    worlds: WorkerCache = field(default_factory=WorkerCache)  # the worlds its process holds
    ready: bool = False  # sent READY (imports done)
    born: float = field(default_factory=time.perf_counter)


class LocalPool:
    """``workers`` processes running :func:`execute.execute`."""

    def __init__(self, workers: int, log_root: str, timeout_s: float,
                 target: Callable[..., dict[str, Any]] | None = None) -> None:
        self.ctx = mp.get_context("spawn")
        self.target = target
        self.log_root = log_root
        self.timeout_s = timeout_s
        self.starts_failed = 0
        self.slots = [self._start() for _ in range(max(1, workers))]

    def _start(self) -> _Slot:
        parent, child = self.ctx.Pipe()
        p = self.ctx.Process(target=_worker, args=(child, self.log_root, self.target),
                             daemon=True)
        saved = {v: os.environ.get(v) for v in WORKER_ENV}
        os.environ.update(WORKER_ENV)  # the child inherits it at start
        try:
            p.start()
        finally:
            for v, old in saved.items():
                if old is None:
                    os.environ.pop(v, None)
                else:
                    os.environ[v] = old
        child.close()
        return _Slot(p, parent)

    def _replace(self, i: int) -> None:
        s = self.slots[i]
        _kill(s.proc)
        s.conn.close()
        self.slots[i] = self._start()

    def run(self, todo: list[dict[str, Any]], on_row: Callable[[dict[str, Any]], None]
            ) -> None:
        # each run to the worker that holds its world (schedule.py)
        queue = Scheduler(todo)
        while queue or any(s.params is not None for s in self.slots):
            for s in self.slots:
                if s.params is None and s.ready and queue:
                    s.params = queue.take(s.worlds, [o.worlds for o in self.slots if o is not s])
                    s.started = time.perf_counter()
                    s.deadline = s.started + self.timeout_s
                    s.conn.send(s.params)
            busy = [s for s in self.slots if s.params is not None]
            starting = [s for s in self.slots if not s.ready]
            now = time.perf_counter()
            timeout = max(0.0, min(s.deadline for s in busy) - now) if busy else 1.0
            ready = wait([s.conn for s in busy + starting]
                         + [s.proc.sentinel for s in busy + starting],
                         timeout=min(timeout, 1.0))
            for i, s in enumerate(self.slots):
                if not s.ready:
                    self._check_start(i, ready)
                    continue
                if s.params is None:
                    continue
                params = s.params
                if s.conn in ready:
                    try:
                        row = s.conn.recv()
                    except (EOFError, OSError):
                        row = failed_row(params, STATUS_CRASH, _died(s.proc),
                                         str(Path(self.log_root) / params["run_id"]),
                                         time.perf_counter() - s.started)
                        self._replace(i)
                    else:
                        self.slots[i].params = None
                    on_row(row)
                elif s.proc.sentinel in ready or not s.proc.is_alive():
                    on_row(failed_row(params, STATUS_CRASH, _died(s.proc),
                                      str(Path(self.log_root) / params["run_id"]),
                                      time.perf_counter() - s.started))
                    self._replace(i)
                elif time.perf_counter() > s.deadline:
                    on_row(failed_row(params, STATUS_HANG,
                                      f"no result within {self.timeout_s:g} s wall-clock: "
                                      f"worker pid {s.proc.pid} killed",
                                      str(Path(self.log_root) / params["run_id"]),
                                      time.perf_counter() - s.started))
                    self._replace(i)

    def _check_start(self, i: int, ready: list[Any]) -> None:
        """A starting worker: READY received, or it died / took past max(timeout_s, 300 s) to
        start (replaced; no run was given to it)."""
        s = self.slots[i]
        if s.conn in ready:
            try:
                msg = s.conn.recv()
            except (EOFError, OSError):
                msg = None
            if msg == READY:
                s.ready = True
                return
        elif s.proc.is_alive() and time.perf_counter() - s.born <= max(self.timeout_s, 300.0):
            return
        self.starts_failed += 1
        log.error("campaign worker pid %s did not start (%s); %d failed starts", s.proc.pid,
                  f"exit code {s.proc.exitcode}" if not s.proc.is_alive() else "too slow",
                  self.starts_failed)
        if self.starts_failed > 3 * len(self.slots):
            raise RuntimeError(f"campaign workers do not start: {self.starts_failed} failed "
                               "starts (see the log)")
        self._replace(i)

    def close(self) -> None:
        for s in self.slots:
            if s.params is None and s.proc.is_alive():
                with contextlib.suppress(OSError):
                    s.conn.send(None)
        for s in self.slots:
            s.proc.join(timeout=2.0 if s.params is None else 0.0)
            _kill(s.proc)
            s.conn.close()


def _kill(p: Any) -> None:
    if p.is_alive():
        p.kill()
    p.join(timeout=5.0)


def _died(p: Any) -> str:
    p.join(timeout=1.0)
    return f"worker process pid {p.pid} died (exit code {p.exitcode})"


def run_local(runs: list[dict[str, Any]], out_dir: str | Path, workers: int | None = None,
              timeout_s: float = 600.0, progress: TextIO | None = None,
              batch: int | None = None,
              target: Callable[..., dict[str, Any]] | None = None) -> RunSummary:
    """Run every run of ``runs`` not yet in ``out_dir`` on ``workers`` local processes
    (default: one per core). Returns what happened; Ctrl-C ends it cleanly (interrupted).
    ``target``: a module-level ``(params, log_root) -> row`` instead of the scenario run."""
    out = Path(out_dir)
    (out / results.RUNS_DIR).mkdir(parents=True, exist_ok=True)
    todo, skipped = pending_runs(runs, out)
    n = workers or os.cpu_count() or 1
    summary = RunSummary(len(runs), skipped)
    if not todo:
        return summary
    t0 = time.perf_counter()
    prog = Progress(len(todo), progress)
    sink = Sink(out, batch or max(8, 2 * n))

    def on_row(row: dict[str, Any]) -> None:
        summary.rows.append(row)
        summary.finished += 1
        sink.add(row)
        prog.add(row)

    pool = LocalPool(min(n, len(todo)), str((out / results.RUNS_DIR).resolve()), timeout_s,
                     target)
    try:
        pool.run(todo, on_row)
    except KeyboardInterrupt:
        summary.interrupted = True
        prog.stream.write(f"\ninterrupted: {summary.finished} finished runs kept\n")
    finally:
        pool.close()
        sink.flush()
        summary.wall_s = time.perf_counter() - t0
    return summary
