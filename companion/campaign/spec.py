"""Campaign spec (TOML) → the list of runs, each a flat parameter dict with a stable id.

Format (every section but ``[campaign]`` optional; unknown keys are refused)::

    [campaign]
    name = "faults"
    scenarios = ["battery_critical", "motor_failure"]   # or ["all"]: the whole suite
    autopilots = ["ardupilot", "px4"]
    seeds = [1, 2, 3]              # or { start = 1, count = 100 }
    samples = 1                    # random draws per grid cell (>= 1)
    sample_seed = 0                # seeds the random draws
    camera = [640, 360]            # synthetic camera width, height (px)
    timeout_s = 300                # wall-clock limit per run: past it the run is a 'hang'
    overlays = 4                   # overlay PNGs kept per run

    [fixed]                        # RunParams fields, the same for every run
    failure_agl_m = 20.0

    [grid]                         # lists: the cartesian product (with scenarios x cases)
    wind_speed_mps = [0.0, 5.0, 10.0]

    [random]                       # distributions, one draw per run
    wind_from_deg = { uniform = [0.0, 360.0] }
    failure_delay_s = { choice = [0.5, 1.0, 3.0] }
    gps_noise_m = { normal = [1.0, 0.5], min = 0.0 }

    [[case]]                       # extra cells: a scenario with its own fixed parameters
    scenario = "battery_critical"
    combined = ["gps_glitch"]

Worlds are a dimension like any other: ``world = "real:report"`` in ``[fixed]``, or
``world = ["procedural", "real:report", "dem:opengeos_dtm"]`` in ``[grid]`` (names:
:mod:`sitl.worlds`; the data they need is checked when the spec is read), each seeded by
``world_seed`` (default: the run's seed).

Runs = (scenarios x grid + cases) x autopilots x seeds x samples. Each run is fully
determined by its parameter dict (``scenario``, ``autopilot``, ``seed``, ``camera_w``,
``camera_h``, ``overlays`` and every :class:`sitl.run_params.RunParams` field, resolved); its
id is a hash of that dict, so a re-run of the same spec finds the runs already done.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl.run_params import RunParams
from sitl.worlds import check_world_name

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - 3.10
    import tomli as tomllib  # type: ignore[no-redef]

AUTOPILOTS = ("ardupilot", "px4")
_CAMPAIGN_KEYS = {"name", "description", "scenarios", "autopilots", "seeds", "samples",
                  "sample_seed", "camera", "timeout_s", "overlays"}
_SECTIONS = {"campaign", "fixed", "grid", "random", "case"}
_PARAM_FIELDS = {f.name: f for f in dataclasses.fields(RunParams)}
_DISTS = ("uniform", "choice", "normal", "int")


class SpecError(ValueError):
    """A campaign spec is wrong: the message names the file, the key and what was wanted."""


@dataclass(frozen=True, slots=True)
class Campaign:
    """A parsed spec: its name, the per-run wall-clock limit and the runs (parameter dicts,
    each with its ``run_id``)."""

    name: str
    description: str
    timeout_s: float
    runs: tuple[dict[str, Any], ...]

    @property
    def run_ids(self) -> list[str]:
        return [r["run_id"] for r in self.runs]


def run_id(params: dict[str, Any]) -> str:
    """Stable id of a run: the first 16 hex digits of the SHA-256 of its parameter dict
    (canonical JSON, sorted keys; ``run_id`` itself excluded)."""
    body = {k: v for k, v in params.items() if k != "run_id"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_params(params: dict[str, Any]) -> RunParams:
    """The :class:`RunParams` of a run's parameter dict."""
    return RunParams.from_dict({k: v for k, v in params.items() if k in _PARAM_FIELDS})


def load_spec(path: str | Path, sets: list[str] | tuple[str, ...] = ()) -> Campaign:
    """Parse and validate a spec file (:class:`SpecError` naming what is wrong); ``sets``:
    ``SECTION.KEY=VALUE`` (VALUE in TOML) replacing or adding a key before validation, e.g.
    ``campaign.seeds={start=1,count=100}`` to run the same spec at another size."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise SpecError(f"{p}: no such campaign spec") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{p}: not valid TOML ({e})") from None
    for item in sets:
        apply_set(data, item, str(p))
    return parse_spec(data, str(p))


def apply_set(data: dict[str, Any], item: str, where: str = "spec") -> None:
    """Apply one ``SECTION.KEY=VALUE`` override to a spec dict in place."""
    key, sep, value = item.partition("=")
    sec, dot, name = key.strip().partition(".")
    if not sep or not dot or not name or sec not in _SECTIONS - {"case"}:
        raise SpecError(f"{where}: override {item!r}: want SECTION.KEY=VALUE with SECTION one "
                        f"of {sorted(_SECTIONS - {'case'})}")
    try:
        v = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{where}: override {item!r}: value is not TOML ({e})") from None
    table = data.setdefault(sec, {})
    if not isinstance(table, dict):
        raise SpecError(f"{where}: [{sec}] must be a table")
    for other in ("fixed", "grid", "random"):  # a parameter lives in one section
        if other != sec and isinstance(data.get(other), dict):
            data[other].pop(name.strip(), None)
    table[name.strip()] = v


def parse_spec(data: dict[str, Any], where: str = "spec") -> Campaign:
    """Validate a spec dict (a parsed TOML document) and expand it into runs."""
    from companion.scenarios import SCENARIOS

    bad = sorted(set(data) - _SECTIONS)
    if bad:
        raise SpecError(f"{where}: unknown section(s) {bad}; known {sorted(_SECTIONS)}")
    c = data.get("campaign")
    if not isinstance(c, dict):
        raise SpecError(f"{where}: needs a [campaign] table")
    bad = sorted(set(c) - _CAMPAIGN_KEYS)
    if bad:
        raise SpecError(f"{where}: [campaign] unknown key(s) {bad}; known "
                        f"{sorted(_CAMPAIGN_KEYS)}")
    name = c.get("name")
    if not isinstance(name, str) or not name:
        raise SpecError(f"{where}: campaign.name must be a non-empty string, got {name!r}")
    scen = c.get("scenarios", [] if data.get("case") else ["all"])
    scen = _str_list(where, "campaign.scenarios", scen)
    if scen == ["all"]:
        scen = list(SCENARIOS)
    for s in scen:
        if s not in SCENARIOS:
            raise SpecError(f"{where}: campaign.scenarios: {s!r} unknown; one of "
                            f"{list(SCENARIOS)}")
    aps = _str_list(where, "campaign.autopilots", c.get("autopilots", ["ardupilot"]))
    for a in aps:
        if a not in AUTOPILOTS:
            raise SpecError(f"{where}: campaign.autopilots: {a!r} unknown; one of "
                            f"{list(AUTOPILOTS)}")
    seeds = _seeds(where, c.get("seeds", [1]))
    samples = _int(where, "campaign.samples", c.get("samples", 1), 1, 1_000_000)
    sample_seed = _int(where, "campaign.sample_seed", c.get("sample_seed", 0), 0, 2**31 - 1)
    cam = c.get("camera", [640, 360])
    if (not isinstance(cam, list) or len(cam) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) for x in cam)
            or not (64 <= cam[0] <= 4096 and 64 <= cam[1] <= 4096)):
        raise SpecError(f"{where}: campaign.camera must be [width, height] px, each in "
                        f"[64, 4096], got {cam!r}")
    timeout = c.get("timeout_s", 600.0)
    if (not isinstance(timeout, (int, float)) or isinstance(timeout, bool)
            or not 1.0 <= timeout <= 86400.0):
        raise SpecError(f"{where}: campaign.timeout_s must be a number in [1, 86400] s, got "
                        f"{timeout!r}")
    overlays = _int(where, "campaign.overlays", c.get("overlays", 4), 0, 100000)

    fixed = _table(where, data, "fixed")
    grid = _table(where, data, "grid")
    rand = _table(where, data, "random")
    for sec, tab in (("fixed", fixed), ("grid", grid), ("random", rand)):
        for k in tab:
            if k not in _PARAM_FIELDS:
                raise SpecError(f"{where}: [{sec}] {k!r} is not a run parameter; known "
                                f"{sorted(_PARAM_FIELDS)}")
    seen: dict[str, str] = {}
    for sec, tab in (("fixed", fixed), ("grid", grid), ("random", rand)):
        for k in tab:
            if k in seen:
                raise SpecError(f"{where}: {k!r} is in both [{seen[k]}] and [{sec}]")
            seen[k] = sec
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise SpecError(f"{where}: [grid] {k} must be a non-empty list of values, got {v!r}")
    for k, v in rand.items():
        _check_dist(where, k, v)

    # cells: (scenario, fixed params of the cell)
    cells: list[tuple[str, dict[str, Any]]] = []
    keys = list(grid)
    for s in scen:
        for combo in itertools.product(*(grid[k] for k in keys)):
            cells.append((s, dict(zip(keys, combo, strict=True))))
    cases = data.get("case", [])
    if not isinstance(cases, list):
        raise SpecError(f"{where}: [[case]] must be an array of tables")
    for i, case in enumerate(cases):
        if not isinstance(case, dict) or case.get("scenario") not in SCENARIOS:
            raise SpecError(f"{where}: case {i + 1}: needs scenario = one of {list(SCENARIOS)}, "
                            f"got {case!r}")
        extra = {k: v for k, v in case.items() if k != "scenario"}
        for k in extra:
            if k not in _PARAM_FIELDS:
                raise SpecError(f"{where}: case {i + 1}: {k!r} is not a run parameter; known "
                                f"{sorted(_PARAM_FIELDS)}")
        cells.append((case["scenario"], extra))
    if not cells:
        raise SpecError(f"{where}: no runs (no scenarios and no [[case]])")

    runs: list[dict[str, Any]] = []
    ids: set[str] = set()
    for ci, (s, cell) in enumerate(cells):
        for ap in aps:
            for seed in seeds:
                for si in range(samples):
                    rng = random.Random(f"{sample_seed}:{ci}:{ap}:{seed}:{si}")
                    drawn = {name: _draw(rng, dist) for name, dist in sorted(rand.items())}
                    merged = {**fixed, **cell, **drawn}
                    try:
                        rp = RunParams.from_dict(_as_param_types(merged))
                    except (ValueError, TypeError) as e:
                        raise SpecError(f"{where}: run {s}/{ap}/seed {seed}: {e}") from None
                    params: dict[str, Any] = {"scenario": s, "autopilot": ap, "seed": seed,
                                              "camera_w": cam[0], "camera_h": cam[1],
                                              "overlays": overlays}
                    for f in dataclasses.fields(RunParams):
                        v = getattr(rp, f.name)
                        params[f.name] = list(v) if isinstance(v, tuple) else v
                    rid = run_id(params)
                    if rid in ids:  # identical parameters twice: one run
                        continue
                    ids.add(rid)
                    params["run_id"] = rid
                    runs.append(params)
    for w in sorted({str(r["world"]) for r in runs}):
        try:
            check_world_name(w)
        except ValueError as e:
            raise SpecError(f"{where}: {e}") from None
    return Campaign(name, str(c.get("description", "")), float(timeout), tuple(runs))


# ---------------------------------------------------------------------- helpers
def _table(where: str, data: dict[str, Any], key: str) -> dict[str, Any]:
    t = data.get(key, {})
    if not isinstance(t, dict):
        raise SpecError(f"{where}: [{key}] must be a table, got {t!r}")
    return t


def _str_list(where: str, key: str, v: Any) -> list[str]:
    if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
        raise SpecError(f"{where}: {key} must be a non-empty list of names, got {v!r}")
    return list(v)


def _int(where: str, key: str, v: Any, lo: int, hi: int) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise SpecError(f"{where}: {key} must be an integer in [{lo}, {hi}], got {v!r}")
    return v


def _seeds(where: str, v: Any) -> list[int]:
    if isinstance(v, dict):
        bad = sorted(set(v) - {"start", "count"})
        if bad:
            raise SpecError(f"{where}: campaign.seeds: unknown key(s) {bad}; want "
                            "{ start = N, count = M }")
        start = _int(where, "campaign.seeds.start", v.get("start", 1), 0, 2**31 - 1)
        count = _int(where, "campaign.seeds.count", v.get("count"), 1, 1_000_000)
        return list(range(start, start + count))
    if (not isinstance(v, list) or not v
            or not all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 2**31
                       for x in v)):
        raise SpecError(f"{where}: campaign.seeds must be a list of integers in [0, 2^31) or "
                        f"{{ start = N, count = M }}, got {v!r}")
    return list(dict.fromkeys(v))


def _check_dist(where: str, key: str, d: Any) -> None:
    want = ("{ uniform = [lo, hi] }, { int = [lo, hi] }, { choice = [a, b, ...] } or "
            "{ normal = [mean, sigma], min = x, max = y }")
    if not isinstance(d, dict) or len([k for k in d if k in _DISTS]) != 1:
        raise SpecError(f"{where}: [random] {key}: want {want}, got {d!r}")
    kind = next(k for k in d if k in _DISTS)
    bad = sorted(set(d) - {kind, "min", "max"})
    if bad or (kind != "normal" and ("min" in d or "max" in d)):
        raise SpecError(f"{where}: [random] {key}: unexpected key(s) {bad or ['min/max']}; "
                        f"want {want}")
    v = d[kind]
    if kind == "choice":
        if not isinstance(v, list) or not v:
            raise SpecError(f"{where}: [random] {key}: choice needs a non-empty list")
        return
    if (not isinstance(v, list) or len(v) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                       and math.isfinite(x) for x in v)):
        raise SpecError(f"{where}: [random] {key}: {kind} needs two numbers, got {v!r}")
    if kind in ("uniform", "int") and v[0] > v[1]:
        raise SpecError(f"{where}: [random] {key}: {kind} [{v[0]}, {v[1]}] has lo > hi")
    if kind == "int" and not all(isinstance(x, int) for x in v):
        raise SpecError(f"{where}: [random] {key}: int needs two integers, got {v!r}")
    if kind == "normal" and v[1] < 0:
        raise SpecError(f"{where}: [random] {key}: normal sigma {v[1]} < 0")


def _draw(rng: random.Random, d: dict[str, Any]) -> Any:
    if "uniform" in d:
        lo, hi = d["uniform"]
        return round(rng.uniform(float(lo), float(hi)), 6)
    if "int" in d:
        lo, hi = d["int"]
        return rng.randint(int(lo), int(hi))
    if "choice" in d:
        return d["choice"][rng.randrange(len(d["choice"]))]
    mu, sigma = d["normal"]
    x = rng.gauss(float(mu), float(sigma))
    x = max(float(d.get("min", -math.inf)), min(float(d.get("max", math.inf)), x))
    return round(x, 6)


def _as_param_types(d: dict[str, Any]) -> dict[str, Any]:
    """TOML integers where RunParams wants floats become floats (``world_seed`` stays int)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if k == "combined":
            if not isinstance(v, list | tuple) or not all(isinstance(x, str) for x in v):
                raise ValueError(f"RunParams.combined: want a list of names, got {v!r}")
            out[k] = tuple(v)
        elif k != "world_seed" and isinstance(v, int) and not isinstance(v, bool):
            out[k] = float(v)
        else:
            out[k] = v
    return out
