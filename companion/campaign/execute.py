"""One campaign run: parameter dict → result row (a flat dict, :data:`results.SCHEMA`).

Used by the local pool and by the Ray tasks alike; never raises — a run that raised is
returned as a ``crash`` row carrying its traceback.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import socket
import time
import traceback
from pathlib import Path
from typing import Any

from companion.journal import read_journal

STATUS_DONE, STATUS_CRASH, STATUS_HANG = "done", "crash", "hang"
# journal fields measured on the wall clock (excluded from the run's trace hash)
# and the log directory (where the run was written, not what it did)
_WALL_FIELDS = ("wall_ms", "log_dir")


class _ErrorLog(logging.Handler):
    """Collects the formatted ERROR records (with tracebacks) logged during a run."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.texts: list[str] = []
        self.setFormatter(logging.Formatter("%(name)s: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        if len(self.texts) < 20:
            self.texts.append(self.format(record))


def execute(params: dict[str, Any], log_root: str) -> dict[str, Any]:
    """Run ``params`` (a spec run) with its logs in ``log_root/<run_id>``; the result row."""
    from companion.campaign.spec import run_params

    _one_thread()
    rid = params["run_id"]
    log_dir = Path(log_root) / rid
    if log_dir.exists():  # a run killed half-way before: start clean
        shutil.rmtree(log_dir, ignore_errors=True)
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    handler = _ErrorLog()
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        from companion.scenarios import run_scenario

        res = run_scenario(params["scenario"], params["autopilot"], int(params["seed"]),
                           log_dir, (int(params["camera_w"]), int(params["camera_h"])),
                           params=run_params(params))
        row = result_row(params, res, log_dir)
        row["app_errors"] = row["app_errors"] + [t for t in handler.texts
                                                 if t not in row["app_errors"]][:20]
        if res.crashed and not row["traceback"]:
            row["traceback"] = "\n".join(handler.texts)
        prune_overlays(log_dir, int(params.get("overlays", 4)))
    except BaseException as e:  # noqa: BLE001 - a broken run is a row, not a dead campaign
        if isinstance(e, KeyboardInterrupt):
            raise
        row = failed_row(params, STATUS_CRASH, traceback.format_exc(), str(log_dir))
    finally:
        root.removeHandler(handler)
    row["wall_s"] = time.perf_counter() - wall0
    # CPU seconds of this run, and of its worker process so far (imports, worlds, every run
    # it flew): wall-clock figures on a shared machine also measure the neighbours
    row["cpu_s"] = time.process_time() - cpu0
    row["worker_cpu_s"] = time.process_time()
    return row


def _one_thread() -> None:
    """One process per core is the campaign's parallelism: OpenCV's own thread pool (one
    thread per core by default) would only oversubscribe the cores."""
    import cv2

    cv2.setNumThreads(1)


def base_row(params: dict[str, Any]) -> dict[str, Any]:
    """Identity, parameters (``p_`` columns) and where/when it ran."""
    row: dict[str, Any] = {"run_id": params["run_id"], "scenario": params["scenario"],
                           "autopilot": params["autopilot"], "seed": int(params["seed"])}
    for k, v in params.items():
        if k not in ("run_id", "scenario", "autopilot", "seed"):
            row["p_" + k] = v
    row["fault"] = fault_label(params)
    row["host"] = socket.gethostname()
    row["pid"] = os.getpid()
    row["finished_unix_s"] = time.time()
    return row


def fault_label(params: dict[str, Any]) -> str:
    """The run's faults: its scenario, the combined faults and any link degradation, e.g.
    ``battery_critical+gps_glitch`` or ``battery_critical+packet_loss20+ack_loss50``."""
    parts = [params["scenario"], *(params.get("combined") or [])]
    for key, name in (("packet_loss_pct", "packet_loss"), ("ack_loss_pct", "ack_loss")):
        v = params.get(key) or 0.0
        if v > 0:
            parts.append(f"{name}{v:g}")
    return "+".join(parts)


def failed_row(params: dict[str, Any], status: str, tb: str, log_dir: str = "",
               wall_s: float = 0.0) -> dict[str, Any]:
    """A run that did not finish: ``crash`` (raised, worker died) or ``hang`` (timed out)."""
    row = base_row(params)
    row.update(status=status, outcome=status, ok=False, crashed=status == STATUS_CRASH,
               traceback=tb, log_dir=log_dir, wall_s=wall_s, app_errors=[], states=[],
               statustexts=[], notes=[])
    return row


def result_row(params: dict[str, Any], res: Any, log_dir: Path) -> dict[str, Any]:
    """The row of a finished :class:`companion.scenarios.ScenarioResult`."""
    row = base_row(params)
    recs: list[dict[str, Any]] = []
    with contextlib.suppress(OSError, ValueError):
        recs = read_journal(log_dir)
    errors = [f"{r.get('where')}: {r.get('error')}" for r in recs if r.get("kind") == "error"]
    tb = "\n".join(n for n in res.notes if "Traceback" in n or n.startswith("run failed"))
    row.update(
        status=STATUS_CRASH if res.crashed else STATUS_DONE,
        outcome=res.outcome, ok=bool(res.ok), landing=bool(res.landing),
        safe=res.touchdown_safe, safe_fraction=res.touchdown_safe_fraction,
        touchdown_class=res.touchdown_class, touchdown_speed_mps=res.touchdown_speed_mps,
        touchdown_lat_deg=res.touchdown_lat_deg, touchdown_lon_deg=res.touchdown_lon_deg,
        distance_to_site_m=res.distance_to_site_m, site_rank=(res.site or {}).get("rank"),
        trigger=res.trigger, first_command=res.first_command,
        trigger_to_first_command_s=_sim_t2c(res),
        trigger_to_reposition_s=res.trigger_to_reposition_s,
        trigger_to_reposition_real_s=res.trigger_to_reposition_real_s,
        preselected=res.preselected, yield_latency_s=res.yield_latency_s,
        commands_after_yield=int(res.commands_after_yield),
        repositions=int(res.repositions_after_trigger), crashed=bool(res.crashed),
        task_errors=int(res.task_errors), app_errors=errors[:20], states=list(res.states),
        last_decision=last_decision(recs), statustexts=list(res.statustexts)[-30:],
        notes=[n for n in res.notes if "Traceback" not in n][:20], traceback=tb,
        sim_s=res.sim_s, log_dir=str(log_dir), trace_sha=trace_hash(recs),
        vision_ms_p50=res.vision_ms_p50)
    return row


def _sim_t2c(res: Any) -> float | None:
    """Trigger → first command in simulated time (deterministic; the wall-clock chain is
    ``trigger_to_reposition_real_s``)."""
    if res.first_command == "reposition" and res.trigger_to_reposition_s is not None:
        return float(res.trigger_to_reposition_s)
    if res.first_command == "reposition":
        return None
    return res.trigger_to_first_command_s


def last_decision(recs: list[dict[str, Any]]) -> str:
    """The last decision before the end: the last state entered (other than LANDED) and the
    last STATUSTEXT said before it ended, e.g. ``DESCENDING | FL: landing on site 1``."""
    state = ""
    for r in recs:
        if r.get("kind") == "state" and r.get("new") not in ("LANDED", None):
            state = str(r.get("new"))
    text = ""
    for r in recs:
        if r.get("kind") == "status" and not str(r.get("text", "")).startswith("FL: landed"):
            text = str(r.get("text", ""))
    return f"{state} | {text}" if text else state


def trace_hash(recs: list[dict[str, Any]]) -> str:
    """SHA-256 (16 hex) of the decision journal without wall-clock fields and without the
    scenario's own summary: equal for two runs that decided and flew identically."""
    h = hashlib.sha256()
    for r in recs:
        if r.get("kind") == "scenario":
            continue
        h.update(json.dumps(_strip(r), sort_keys=True).encode())
    return h.hexdigest()[:16]


def _strip(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in _WALL_FIELDS}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def prune_overlays(log_dir: Path, keep: int) -> None:
    """Keep the first and last ``keep / 2`` overlay PNGs of a run (campaign disk budget)."""
    d = log_dir / "overlays"
    if not d.is_dir():
        return
    files = sorted(d.glob("*.png"))
    if len(files) <= keep:
        return
    head = (keep + 1) // 2
    tail = keep - head
    drop = files[head:len(files) - tail] if tail else files[head:]
    for f in drop:
        f.unlink(missing_ok=True)
