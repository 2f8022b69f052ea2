"""Which run a free worker gets next (local pool and Ray alike): world affinity, then the
longest first, then work stealing.

A worker process keeps the last :data:`WORLD_CACHE` worlds it generated (generating one costs
~1 s of CPU, a third of a short run). Handing runs out in spec order made every worker
generate every world — two workers did ~6 more world generations than one over 16 runs,
which was most of the 1 → 2 worker scaling loss (0.70–0.75 measured). So runs are grouped by
world; a free worker takes, in this order:

1. a run of a world it holds (cached);
2. a run of the largest world group no other worker holds;
3. a run of the largest group another worker holds (stealing: one more world generation,
   but no idle core at the end of the campaign).

Within a group the most expensive run goes first (longest-processing-time first, so the
campaign does not end on one long run): :func:`cost_hint` is a rough static ordering only
(a landing scenario flies a descent, each combined fault adds events), never a figure.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

WORLD_CACHE = 4  # = companion.scenarios' per-process world cache (first in, first out)


def world_key(params: dict[str, Any]) -> tuple[Any, ...]:
    """What a worker caches between runs: the world of (world, seed, home); the home is the
    autopilot's SITL home."""
    ws = params.get("world_seed")
    return (params.get("world") or "procedural", params.get("autopilot"),
            params.get("seed") if ws is None else ws)


def cost_hint(params: dict[str, Any]) -> float:
    """Relative cost of a run, for the order only: 2 for a scenario that lands on a chosen
    site (descent and re-checks), 1 otherwise, +0.5 per combined fault."""
    from companion.scenarios import SCENARIOS

    spec = SCENARIOS.get(str(params.get("scenario")))
    base = 2.0 if spec is not None and spec.landing else 1.0
    return base + 0.5 * len(params.get("combined") or ())


class WorkerCache:
    """The worlds a worker holds, as its process does: the last :data:`WORLD_CACHE` distinct
    keys, first in first out (re-use does not refresh)."""

    def __init__(self) -> None:
        self.keys: list[tuple[Any, ...]] = []

    def add(self, key: tuple[Any, ...]) -> None:
        if key in self.keys:
            return
        self.keys.append(key)
        if len(self.keys) > WORLD_CACHE:
            self.keys.pop(0)

    def clear(self) -> None:
        self.keys.clear()


class Scheduler:
    """Pending runs grouped by world (see the module doc). ``take(worker, others)``: the
    next run for ``worker`` (a :class:`WorkerCache`), ``others`` the caches of the other
    workers that are busy or hold worlds."""

    def __init__(self, runs: Iterable[dict[str, Any]]) -> None:
        self.groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
        for r in runs:
            self.groups.setdefault(world_key(r), []).append(r)
        for g in self.groups.values():
            # next = last: the most expensive; among equal costs the first in spec order
            g.reverse()
            g.sort(key=cost_hint)

    def __len__(self) -> int:
        return sum(len(g) for g in self.groups.values())

    def __bool__(self) -> bool:
        return any(self.groups.values())

    def _weight(self, key: tuple[Any, ...]) -> tuple[float, int]:
        g = self.groups[key]
        return (sum(cost_hint(r) for r in g), -len(g))

    def take(self, worker: WorkerCache, others: Iterable[WorkerCache] = ()) -> dict[str, Any]:
        """Pop the next run for ``worker`` and note its world in ``worker``'s cache."""
        live = [k for k, g in self.groups.items() if g]
        if not live:
            raise IndexError("no pending runs")
        own = [k for k in reversed(worker.keys) if k in live]  # newest cached first
        if own:
            key = own[0]
        else:
            held = {k for w in others for k in w.keys}
            free = [k for k in live if k not in held]
            key = max(free or live, key=self._weight)
        run = self.groups[key].pop()
        if not self.groups[key]:
            del self.groups[key]
        worker.add(key)
        return run
