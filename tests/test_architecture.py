"""The one-way data flow of the README's architecture, kept by walking imports."""

from __future__ import annotations

import ast
from pathlib import Path


PACKAGE = Path(__file__).resolve().parents[1] / "qfit"


def modules(folder: str):
    root = PACKAGE / folder if folder else PACKAGE
    return sorted(root.rglob("*.py")) if folder else sorted(PACKAGE.rglob("*.py"))


def imported(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return {n for n in names if n.startswith("qfit")}


def offending(paths, forbidden, allowed=()):
    bad = []
    for path in paths:
        for name in imported(path):
            if any(name == f or name.startswith(f + ".") for f in forbidden) and name not in allowed:
                bad.append(f"{path.relative_to(PACKAGE)} imports {name}")
    return bad


def test_integrator_knows_nothing_of_projects_data_or_fitting():
    assert offending(modules("integrate"), ["qfit.project", "qfit.data", "qfit.fit", "qfit.io",
                                            "qfit.bind", "qfit.commands", "qfit.cli"]) == []


def test_writers_read_only_the_result_types():
    assert offending(modules("io"), ["qfit.project", "qfit.data", "qfit.integrate", "qfit.fit",
                                     "qfit.bind", "qfit.commands", "qfit.cli", "qfit.models"],
                     allowed={"qfit.fit.result"}) == []


def test_project_and_data_layers_do_not_reach_downstream():
    downstream = ["qfit.fit", "qfit.integrate", "qfit.io", "qfit.bind", "qfit.commands",
                  "qfit.cli"]
    assert offending(modules("project"), downstream + ["qfit.data"]) == []
    assert offending(modules("data"), downstream + ["qfit.project"]) == []


def _prints(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call):
            func = node.func
            if isinstance(func, ast.Name) and func.id in ("print", "exit", "quit"):
                found.append(func.id)
            if (isinstance(func, ast.Attribute) and func.attr == "exit"
                    and isinstance(func.value, ast.Name) and func.value.id == "sys"):
                found.append("sys.exit")
        if (isinstance(node, ast.Attribute) and node.attr in ("stdout", "stderr")
                and isinstance(node.value, ast.Name) and node.value.id == "sys"):
            found.append(f"sys.{node.attr}")
    return found


def test_only_the_command_line_layer_prints_or_exits():
    allowed = {PACKAGE / "cli.py", PACKAGE / "__main__.py"} | set((PACKAGE / "commands").glob("*.py"))
    bad = {str(p.relative_to(PACKAGE)): _prints(p) for p in modules("")
           if p not in allowed and _prints(p)}
    assert bad == {}
