"""House rule: app/planner imports only the standard library, numpy, scipy, networkx,
app.errors, app.geo (pure geometry) and app.planner.*, always absolutely."""

import ast
import sys
from pathlib import Path

import app.planner

ALLOWED_TOP = {"numpy", "scipy", "networkx"}
ALLOWED_APP = ("app.errors", "app.geo", "app.planner")


def _allowed(module: str) -> bool:
    top = module.split(".")[0]
    if top in sys.stdlib_module_names or top in ALLOWED_TOP:
        return True
    return any(module == a or module.startswith(a + ".") for a in ALLOWED_APP)


def test_planner_imports_only_the_allowed_modules():
    files = sorted(Path(app.planner.__file__).parent.rglob("*.py"))
    assert len(files) > 5
    bad = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                bad += [f"{path.name}: {a.name}" for a in node.names if not _allowed(a.name)]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    bad.append(f"{path.name}: relative import")
                elif node.module == "app":
                    # from app import x: only errors or planner
                    bad += [
                        f"{path.name}: app.{a.name}"
                        for a in node.names
                        if not _allowed(f"app.{a.name}")
                    ]
                elif not _allowed(node.module or ""):
                    bad.append(f"{path.name}: {node.module}")
    assert not bad, bad
