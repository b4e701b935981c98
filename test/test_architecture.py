"""The layout's dependency rule (.importlinter): common <- ros <- stages <- stack."""

from __future__ import annotations

import ast
import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("legged_density_planner", "body_planner", "centroidal_nmpc", "wbc_qp", "mujoco_bridge", "state_estimator")


def test_import_linter_contracts_are_kept():
    from importlinter.cli import lint_imports

    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        status = lint_imports(config_filename=str(REPO / ".importlinter"), no_cache=True, no_logo=True)
    finally:
        os.chdir(cwd)
    assert status == 0, "an import breaks the layer contract of .importlinter (its report is above)"


def _function_imports(path: Path):
    """Project imports inside functions: (line, module)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for inner in ast.walk(node):
                if isinstance(inner, ast.ImportFrom) and inner.module \
                        and inner.module.split(".")[0] in PACKAGES:
                    yield inner.lineno, inner.module
                elif isinstance(inner, ast.Import):
                    for alias in inner.names:
                        if alias.name.split(".")[0] in PACKAGES:
                            yield inner.lineno, alias.name


def test_project_imports_sit_at_module_top():
    """An import inside a function hides a cycle instead of removing it; an optional heavy
    project dependency imported late would be listed here with the reason (none is: the renderer
    is drawn from after a run, by stack.video, which imports it at its top)."""
    allowed: set = set()
    found = []
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            found += [f"{rel}:{line} {module}" for line, module in _function_imports(path)
                      if (rel, module) not in allowed]
    assert not found, "imports inside functions: " + ", ".join(found)
