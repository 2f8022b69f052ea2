"""The package walls of the architecture, over every import of every module (function-local
ones too, read from the source, not from what happens to be loaded):

- ``sitl`` imports nothing of ``companion``;
- ``flight`` nothing of ``companion``, ``sitl`` or ``vision``;
- ``vision`` nothing of ``companion`` or ``sitl``, and of ``flight`` only the pure camera /
  geometry model (``flight.camera``, ``flight.geometry``) and the shared range check
  (``flight.validation``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE_FLIGHT = {"flight.camera", "flight.geometry", "flight.validation"}


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in the file, at any depth."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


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


def test_the_wall_check_sees_function_local_imports(tmp_path: Path) -> None:
    p = tmp_path / "m.py"
    p.write_text("import os\n\ndef f():\n    from companion.app import X\n    import sitl.sim\n")
    assert [m for _, m in imports_of(p)] == ["os", "companion.app", "sitl.sim"]


# optional or heavy third-party packages a function may import where it needs them (the
# default install stays light and fast to start); everything else is imported at the top
HEAVY = {"cv2", "scipy", "rasterio", "sklearn", "ray", "onnxruntime", "pyarrow", "serial",
         "mavsdk"}


def local_imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import inside a function of the file."""
    out: list[tuple[int, str]] = []
    for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            for node in ast.walk(fn):
                if isinstance(node, ast.Import):
                    out += [(node.lineno, a.name) for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module:
                    out.append((node.lineno, node.module))
    return out


@pytest.mark.parametrize("package", ["flight", "sitl"])
def test_function_local_imports_only_for_heavy_optional_packages(package: str) -> None:
    bad = sorted({f"{p.relative_to(ROOT)}:{line} imports {mod}"
                  for p in (ROOT / package).rglob("*.py")
                  for line, mod in local_imports(p) if mod.split(".")[0] not in HEAVY})
    assert bad == []


def test_local_imports_are_found(tmp_path: Path) -> None:
    p = tmp_path / "m.py"
    p.write_text("import os\n\nasync def f():\n    import json\n    from scipy import optimize\n")
    assert local_imports(p) == [(4, "json"), (5, "scipy")]
