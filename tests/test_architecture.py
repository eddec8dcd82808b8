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
                     allowed={"qfit.fit.result", "qfit.fit.unknowns"}) == []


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


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported_modules(path: Path, known: set[str]) -> set[str]:
    """The qfit modules ``path`` imports, at module level or inside functions:
    ``from qfit.a import b`` is qfit.a.b if that is a module, else qfit.a."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                names.add(sub if sub in known else node.module)
    return {n for n in names if n in known and n != "qfit"}


def _import_graph() -> dict[str, set[str]]:
    """Module -> the qfit modules it imports.  A package's ``__init__`` that
    re-exports its modules is not a cycle with them, so a module importing
    its own package counts as importing nothing."""
    known = {_module_name(p) for p in modules("")}
    graph = {}
    for path in modules(""):
        name = _module_name(path)
        targets = _imported_modules(path, known) - {name}
        graph[name] = {t for t in targets if not name.startswith(t + ".")}
    return graph


def _cycles(graph) -> list[list[str]]:
    """One cycle through every strongly connected component with more than one module."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycles():
    assert _cycles(_import_graph()) == []


def test_the_cycle_finder_finds_cycles():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _private_imports(path: Path) -> list[str]:
    """``from qfit.x import _name`` where qfit.x lies outside the importing package."""
    own_package = _module_name(path).rsplit(".", 1)[0] if path.name != "__init__.py" \
        else _module_name(path)
    bad = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("qfit"):
            inside = node.module == own_package or node.module.startswith(own_package + ".")
            for alias in node.names:
                private = alias.name.startswith("_") and not alias.name.startswith("__")
                if private and not inside:
                    bad.append(f"{path.relative_to(PACKAGE)} imports {node.module}.{alias.name}")
    return bad


def test_no_private_names_are_imported_across_packages():
    assert [bad for path in modules("") for bad in _private_imports(path)] == []


def test_figures_read_only_the_result_types():
    assert offending([PACKAGE / "plot.py"],
                     ["qfit.project", "qfit.data", "qfit.integrate", "qfit.fit", "qfit.bind",
                      "qfit.commands", "qfit.cli", "qfit.models", "qfit.io"],
                     allowed={"qfit.fit.result"}) == []


def test_the_commands_use_the_public_api():
    """Commands import no numerics and no layer below the API: no project
    parsing, binding, fitting, integration or analysis module."""
    assert offending(modules("commands"), ["qfit.fit", "qfit.integrate", "qfit.analysis",
                                           "qfit.simulate", "qfit.bind", "qfit.project",
                                           "qfit.data", "qfit.models"],
                     allowed={"qfit.fit.result", "qfit.fit.unknowns"}) == []
