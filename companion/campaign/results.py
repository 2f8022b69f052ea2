"""The campaign's results table: one row per run, Parquet (pyarrow), append-safe.

Layout of a campaign directory::

    DIR/results/part-<unix_ns>-<pid>.parquet   one file per written batch (never rewritten)
    DIR/runs/<run_id>/                          each run's logs (journal, tlog, overlays, map)
    DIR/campaign.json                           the spec's name and run count

Readers take the union of the part files (:func:`read_table`; pandas ``read_parquet(DIR /
"results")`` and DuckDB ``read_parquet('DIR/results/*.parquet')`` do the same). A run id that
appears twice (two processes resumed the same directory) counts once, the first written.
Columns: identity (``run_id``, ``scenario``, ``autopilot``, ``seed``, ``fault``), parameters
(``p_*``, every field of the run's parameter dict), outcome and scores (see
:mod:`companion.scenarios`), timings (``trigger_to_first_command_s`` simulated,
``trigger_to_reposition_real_s`` with the measured compute, ``wall_s``, ``sim_s``,
``cpu_s`` the run's CPU seconds, ``worker_cpu_s`` its worker process's CPU seconds so far), the journal
summary (``states``, ``statustexts``, ``last_decision``, ``app_errors``, ``trace_sha``),
``traceback`` and ``log_dir``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

RESULTS_DIR = "results"
RUNS_DIR = "runs"

_STR, _F, _I, _B = pa.string(), pa.float64(), pa.int64(), pa.bool_()
_LS = pa.list_(pa.string())

# result columns (the p_* parameter columns follow the spec and are typed from the values)
SCHEMA_FIELDS: tuple[tuple[str, pa.DataType], ...] = (
    ("run_id", _STR), ("scenario", _STR), ("autopilot", _STR), ("seed", _I), ("fault", _STR),
    ("status", _STR), ("outcome", _STR), ("ok", _B), ("landing", _B), ("safe", _B),
    ("safe_fraction", _F), ("touchdown_class", _STR), ("touchdown_speed_mps", _F),
    ("touchdown_lat_deg", _F), ("touchdown_lon_deg", _F), ("distance_to_site_m", _F),
    ("site_rank", _I), ("trigger", _STR), ("first_command", _STR),
    ("trigger_to_first_command_s", _F), ("trigger_to_reposition_s", _F),
    ("trigger_to_reposition_real_s", _F), ("preselected", _B), ("yield_latency_s", _F),
    ("commands_after_yield", _I), ("repositions", _I), ("crashed", _B), ("task_errors", _I),
    ("app_errors", _LS), ("states", _LS), ("last_decision", _STR), ("statustexts", _LS),
    ("notes", _LS), ("traceback", _STR), ("wall_s", _F), ("cpu_s", _F), ("worker_cpu_s", _F), ("sim_s", _F), ("log_dir", _STR),
    ("trace_sha", _STR), ("vision_ms_p50", _F), ("host", _STR), ("pid", _I),
    ("finished_unix_s", _F),
)
_PARAM_TYPES: dict[str, pa.DataType] = {
    "p_camera_w": _I, "p_camera_h": _I, "p_overlays": _I, "p_world_seed": _I,
    "p_combined": _LS,
}


def _type_of(name: str, values: list[Any]) -> pa.DataType:
    if name in _PARAM_TYPES:
        return _PARAM_TYPES[name]
    vals = [v for v in values if v is not None]
    if vals and all(isinstance(v, bool) for v in vals):
        return _B
    if vals and all(isinstance(v, str) for v in vals):
        return _STR
    return _F  # every other parameter is a number (RunParams floats)


def to_table(rows: list[dict[str, Any]]) -> pa.Table:
    """Rows → an Arrow table with the fixed result columns first, then ``p_*`` sorted."""
    pnames = sorted({k for r in rows for k in r if k.startswith("p_")})
    fields = list(SCHEMA_FIELDS) + [(n, _type_of(n, [r.get(n) for r in rows]))
                                    for n in pnames]
    cols = {}
    for name, typ in fields:
        vals = [r.get(name) for r in rows]
        if typ == _F:
            vals = [None if v is None else float(v) for v in vals]
        elif typ == _LS:
            vals = [None if v is None else [str(x) for x in v] for v in vals]
        cols[name] = pa.array(vals, type=typ)
    return pa.table(cols, schema=pa.schema(fields))


def write_part(out_dir: str | Path, rows: list[dict[str, Any]]) -> Path | None:
    """Append ``rows`` as a new part file (written to a temp name, then renamed: a reader never
    sees half a file). None when there is nothing to write."""
    if not rows:
        return None
    d = Path(out_dir) / RESULTS_DIR
    d.mkdir(parents=True, exist_ok=True)
    name = f"part-{time.time_ns()}-{os.getpid()}.parquet"
    tmp = d / ("." + name + ".tmp")
    pq.write_table(to_table(rows), tmp)
    final = d / name
    os.replace(tmp, final)
    return final


def read_table(out_dir: str | Path) -> pa.Table | None:
    """Every row written to ``out_dir`` so far (None when there is none); one row per run id."""
    d = Path(out_dir) / RESULTS_DIR
    parts = sorted(d.glob("part-*.parquet")) if d.is_dir() else []
    if not parts:
        return None
    tables = [pq.read_table(p) for p in parts]
    t = pa.concat_tables(tables, promote_options="permissive")
    ids = t.column("run_id").to_pylist()
    seen: set[str] = set()
    keep = []
    for i, rid in enumerate(ids):
        if rid not in seen:
            seen.add(rid)
            keep.append(i)
    return t.take(keep) if len(keep) < len(ids) else t


def read_rows(out_dir: str | Path) -> list[dict[str, Any]]:
    t = read_table(out_dir)
    return [] if t is None else t.to_pylist()


def done_ids(out_dir: str | Path) -> set[str]:
    """Run ids already recorded in ``out_dir`` (any status): a resumed campaign skips them."""
    d = Path(out_dir) / RESULTS_DIR
    parts = sorted(d.glob("part-*.parquet")) if d.is_dir() else []
    out: set[str] = set()
    for p in parts:
        out.update(str(x) for x in pq.read_table(p, columns=["run_id"]).column(0).to_pylist())
    return out
