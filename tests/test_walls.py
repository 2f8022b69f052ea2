"""The package walls of the architecture, over every import of every module (function-local
ones too, read from the source, not from what happens to be loaded):

- ``sitl`` imports nothing of ``companion``;
- ``flight`` nothing of ``companion``, ``sitl`` or ``vision``;
- ``vision`` nothing of ``companion`` or ``sitl``, and of ``flight`` only the pure camera /
  geometry model (``flight.camera``, ``flight.geometry`` and what they build on:
  ``flight.geometry_models``, the pose record ``flight.pose``, ``flight.geodesy``,
  ``flight.uncertainty``, the shared range check ``flight.validation``, the typed errors
  ``flight.errors``), which itself imports nothing else of ``flight`` and no I/O;
- a function imports a module only where an optional heavy package needs it (the module is
  one, or pulls one in at import); everything else is imported at the top, so a cycle cannot
  hide in a function.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "flight", "sitl", "vision")
PURE_FLIGHT = {"flight.camera", "flight.geometry", "flight.geometry_models", "flight.geodesy", "flight.pose",
               "flight.uncertainty", "flight.validation", "flight.errors"}
# optional or heavy third-party packages a function may import where it needs them (the
# default install stays light and fast to start); everything else is imported at the top
HEAVY = {"cv2", "scipy", "rasterio", "sklearn", "ray", "onnxruntime", "pyarrow", "serial",
         "mavsdk"}
# what ``forcedland --help`` must not pay for (it imports every companion/cli*.py to register
# the subcommands): a CLI module defers whatever loads one of these
CLI_HEAVY = HEAVY | {"numpy", "pymavlink", "pymap3d", "filterpy"}
IO = {"asyncio", "socket", "serial", "pymavlink", "mavsdk", "subprocess", "threading"}


def _module_file(mod: str) -> Path | None:
    p = ROOT.joinpath(*mod.split("."))
    for f in (p.with_suffix(".py"), p / "__init__.py"):
        if f.is_file():
            return f
    return None


def _names(node: ast.Import | ast.ImportFrom) -> list[str]:
    """The modules an import statement loads: ``from a import b`` is ``a.b`` when ``b`` is a
    module of this repository, else ``a``."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if not node.module or node.level:
        return []
    subs = [f"{node.module}.{a.name}" for a in node.names]
    found = [s for s in subs if _module_file(s) is not None]
    return found if len(found) == len(subs) else [node.module, *found]


def _type_checking_only(tree: ast.AST) -> set[int]:
    out: set[int] = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.If) and getattr(n.test, "id", None) == "TYPE_CHECKING":
            out |= {id(x) for x in ast.walk(n)}
    return out


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in the file, at any depth."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import | ast.ImportFrom):
            out += [(node.lineno, m) for m in _names(node)]
    return out


def local_imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import inside a function of the file."""
    out: list[tuple[int, str]] = []
    for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            for node in ast.walk(fn):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    out += [(node.lineno, m) for m in _names(node)]
    return out


@cache
def _top_imports(mod: str) -> frozenset[str]:
    """What importing ``mod`` (a module of this repository) runs: its module-level imports
    outside ``if TYPE_CHECKING``, and the packages above it."""
    path = _module_file(mod)
    if path is None:
        return frozenset()
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    lazy = _type_checking_only(tree)
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            lazy |= {id(x) for x in ast.walk(fn)}
    out = {".".join(mod.split(".")[:i]) for i in range(1, mod.count(".") + 1)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom) and id(node) not in lazy:
            out.update(_names(node))
    return frozenset(out)


def loads(mod: str) -> set[str]:
    """Every module importing ``mod`` loads (third-party ones by their top-level name)."""
    seen: set[str] = set()
    todo = [mod]
    while todo:
        m = todo.pop()
        for dep in _top_imports(m):
            key = dep if dep.split(".")[0] in PACKAGES else dep.split(".")[0]
            if key not in seen:
                seen.add(key)
                if key.split(".")[0] in PACKAGES:
                    todo.append(key)
    return seen


def violations(package: str) -> list[str]:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, mod in imports_of(path):
            top = mod.split(".")[0]
            wrong = (
                (package == "sitl" and top == "companion")
                or (package == "flight" and top in ("companion", "sitl", "vision"))
                or (package == "vision" and (top in ("companion", "sitl") or (
                    top == "flight" and ".".join(mod.split(".")[:2]) not in PURE_FLIGHT)))
            )
            if wrong:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    return bad


@pytest.mark.parametrize("package", ["sitl", "flight", "vision"])
def test_package_walls(package: str) -> None:
    assert violations(package) == []


def test_the_pure_flight_model_stays_pure() -> None:
    """What vision may import of flight loads nothing else of flight and no I/O."""
    for mod in sorted(PURE_FLIGHT):
        got = loads(mod)
        assert {m for m in got if m.startswith("flight.")} <= PURE_FLIGHT, mod
        assert not got & IO, mod


def test_the_wall_check_sees_function_local_imports(tmp_path: Path) -> None:
    p = tmp_path / "m.py"
    p.write_text("import os\n\ndef f():\n    from companion.app import X\n    import sitl.sim\n")
    assert [m for _, m in imports_of(p)] == ["os", "companion.app", "sitl.sim"]


def test_from_package_import_module_is_the_module(tmp_path: Path) -> None:
    p = tmp_path / "m.py"
    p.write_text("from flight import camera\nfrom sitl import vtime\nfrom flight.camera import Mount\n")
    assert [m for _, m in imports_of(p)] == ["flight.camera", "sitl.vtime", "flight.camera"]


def test_loads_follows_module_level_imports_only() -> None:
    assert "cv2" in loads("vision.depth_maps")  # at its top
    assert "cv2" not in loads("flight.camera")
    assert "scipy" not in loads("vision.depth_sites")  # scipy only inside a function there
    assert "flight.validation" in loads("flight.camera")


def heavy(mod: str, cli: bool = False) -> bool:
    """``mod`` is an optional heavy package or pulls one in when imported (for a CLI module:
    anything slow to import, :data:`CLI_HEAVY`)."""
    h = CLI_HEAVY if cli else HEAVY
    return mod.split(".")[0] in h or bool(loads(mod) & h)


def _is_cli(path: Path) -> bool:
    return path.parent == ROOT / "companion" and path.name.startswith("cli")


@pytest.mark.parametrize("package", ["flight", "sitl"])
def test_function_local_imports_only_for_heavy_optional_packages(package: str) -> None:
    bad = sorted({f"{p.relative_to(ROOT)}:{line} imports {mod}"
                  for p in (ROOT / package).rglob("*.py")
                  for line, mod in local_imports(p) if mod.split(".")[0] not in HEAVY})
    assert bad == []


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


# (file, module) left to the branch rewriting the file, each still a violation (this only
# shrinks): glide_run -> companion.scenarios hides the cycle scenarios -> glide_run (scenarios
# imports glide_run at its bottom) until scenarios.py is split (issue 15); site_tracks' and
# glide_scenario's import blocks are rewritten by the fusion and glide branches
PENDING: set[tuple[str, str]] = set()


@pytest.mark.parametrize("package", ["vision", "companion"])
def test_function_local_imports_only_where_a_heavy_package_needs_it(package: str) -> None:
    """vision and companion (the CLI's lazy imports keep ``forcedland --help`` fast: each
    cli module says so at its top) may defer an import that loads cv2, scipy, ... and nothing
    else; never one that would close an import cycle (that is fixed, not hidden)."""
    found = {(str(p.relative_to(ROOT)), line, mod, _module_name(p) in loads(mod))
             for p in (ROOT / package).rglob("*.py")
             for line, mod in local_imports(p)
             if not heavy(mod, _is_cli(p)) or _module_name(p) in loads(mod)}
    bad = sorted(f"{f}:{line} imports {mod}" + (" (hides a cycle)" if cyc else "")
                 for f, line, mod, cyc in found if (f, mod) not in PENDING)
    assert bad == []
    pending = {(f, m) for f, m in PENDING if f.startswith(package + "/")}
    assert pending <= {(f, mod) for f, _, mod, _ in found}, "fixed: drop it from PENDING"


def test_the_cli_starts_without_the_heavy_packages() -> None:
    """Why the CLI modules import lazily: ``forcedland --help`` loads none of them."""
    assert not loads("companion.cli") & CLI_HEAVY
    assert "numpy" in loads("companion.app")  # (the check can see them)


def test_local_imports_are_found(tmp_path: Path) -> None:
    p = tmp_path / "m.py"
    p.write_text("import os\n\nasync def f():\n    import json\n    from scipy import optimize\n")
    assert local_imports(p) == [(4, "json"), (5, "scipy")]


def _cycles() -> list[list[str]]:
    """Strongly connected groups (> 1 module) of the module-level import graph of the
    repository's packages (a module's own parent packages left out: a package ``__init__``
    re-exporting its modules is not a cycle)."""
    mods = sorted({_module_name(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")})

    def deps(m: str) -> set[str]:
        parents = {".".join(m.split(".")[:i]) for i in range(1, m.count(".") + 1)}
        return {d for d in _top_imports(m)
                if d.split(".")[0] in PACKAGES and d not in parents and d != m}

    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in deps(v):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for m in mods:
        if m not in index:
            visit(m)
    return out


def test_no_import_cycle_at_module_level() -> None:
    assert _cycles() == []


def test_the_cycle_check_finds_one(monkeypatch: pytest.MonkeyPatch) -> None:
    real = _top_imports

    def fake(mod: str) -> frozenset[str]:
        return real(mod) | ({"companion.app"} if mod == "companion.stats" else set())

    monkeypatch.setattr(f"{__name__}._top_imports", fake)
    assert any({"companion.app", "companion.stats"} <= set(g) for g in _cycles())
