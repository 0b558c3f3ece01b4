"""Import hygiene of the casapeak package, read from its source with ``ast`` (nothing is imported):

- no import circle between casapeak's modules, counting imports at module level and inside
  functions alike (only ``if TYPE_CHECKING:`` blocks, which never run, are left out);
- no module imports a private (underscore) name of another casapeak module, nor reads one as an
  attribute of a casapeak module it imported;
- no ``CASAPEAK_*`` environment switch but the cache folder's ``CASAPEAK_CACHE``.
"""

from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "casapeak"
ALLOWED_VARIABLES = {"CASAPEAK_CACHE"}
#: Import circles known and not yet broken (none now); the test fails when one listed is gone too,
#: so that its entry goes with it.
PENDING_CIRCLES: list[list[str]] = []


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


@cache
def _tree(name: str) -> ast.Module:
    return ast.parse(modules()[name].read_text(), filename=str(modules()[name]))


def _is_type_checking(node: ast.AST) -> bool:
    test = node.test if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(name: str):
    """``(node, target module, imported name or None)`` of every import in module ``name`` that runs."""
    is_package = modules()[name].name == "__init__.py"
    todo = [_tree(name)]
    while todo:
        node = todo.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                todo.extend(child.orelse)
                continue
            todo.append(child)
            if isinstance(child, ast.Import):
                for alias in child.names:
                    yield child, alias.name, None
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = name.split(".") if is_package else name.split(".")[:-1]
                    anchor = anchor[:len(anchor) - (child.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                for alias in child.names:
                    yield child, base, alias.name


def _edges(name: str) -> set[str]:
    """The casapeak modules that module ``name`` imports (a ``from P import m`` of a submodule ``m``
    is an import of ``P.m``), and the packages whose ``__init__`` that import runs first: those of
    the imported module's packages that ``name`` is not itself inside."""
    out = set()
    for _, target, imported in _imports(name):
        if not (target == "casapeak" or target.startswith("casapeak.")):
            continue
        sub = f"{target}.{imported}" if imported else None
        module = sub if sub in modules() else target
        out.add(module)
        parts = module.split(".")
        for k in range(1, len(parts)):
            package = ".".join(parts[:k])
            if not (name == package or name.startswith(package + ".")):
                out.add(package)
    out.discard(name)
    return {m for m in out if m in modules()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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


def _path(graph: dict[str, set[str]], component: list[str]) -> str:
    """One circle inside a strongly connected component, as ``a -> b -> a``."""
    start, members = component[0], set(component)
    seen, trail = {start: None}, [start]
    while trail:
        v = trail.pop(0)
        for w in sorted(graph[v] & members):
            if w == start:
                chain = [v]
                while seen[chain[-1]] is not None:
                    chain.append(seen[chain[-1]])
                return " -> ".join([*reversed(chain), start])
            if w not in seen:
                seen[w] = v
                trail.append(w)
    return " <-> ".join(component)


def test_the_walk_sees_module_and_function_level_imports():
    # known edges (read in the source): the study runner imports the verification stage at module
    # level; the report's study_figures imports the design export; cli imports the fleet inside a function
    graph = {m: _edges(m) for m in modules()}
    assert "casapeak.study.verification" in graph["casapeak.study.runner"]
    assert "casapeak.design.export" in graph["casapeak.report.study_figures"]
    assert "casapeak.fleet" in graph["casapeak.cli"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _path({"a": {"b"}, "b": {"c"}, "c": {"a"}}, ["a", "b", "c"]) == "a -> b -> c -> a"


def test_no_import_circle():
    graph = {m: _edges(m) for m in modules()}
    found = _cycles(graph)
    circles = [f"{' <-> '.join(c)}: e.g. {_path(graph, c)}" for c in found if c not in PENDING_CIRCLES]
    assert circles == [], "import circles:\n" + "\n".join(circles)
    assert [c for c in PENDING_CIRCLES if c not in found] == [], "a pending circle is gone: drop it from the list"


def test_the_runner_knows_the_stages_and_no_stage_knows_the_runner():
    # casapeak.study.runner runs every stage (its table imports them); a stage module that imported
    # the runner, or the public modules that re-export it, would close a circle through it
    graph = {m: _edges(m) for m in modules()}
    above = {"casapeak.study.runner", "casapeak.pipeline", "casapeak.robust_study"}
    stages = sorted(m for m in modules() if m.startswith("casapeak.study.") and m not in above)
    assert {"casapeak.study.plant", "casapeak.study.design", "casapeak.study.robust"} <= graph["casapeak.study.runner"]
    assert [m for m in stages if graph[m] & above] == []


def test_no_private_name_of_another_module_is_imported():
    found = []
    for name in modules():
        aliases = {}
        for node, target, imported in _imports(name):
            if not target.startswith("casapeak"):
                continue
            if imported is None:
                if any(part.startswith("_") and not part.startswith("__") for part in target.split(".")):
                    found.append(f"{name}: import {target} (line {node.lineno})")
                continue
            sub = f"{target}.{imported}"
            if imported.startswith("_") and not imported.startswith("__") and target != name:
                found.append(f"{name}: from {target} import {imported} (line {node.lineno})")
            if sub in modules():
                aliases[next(a.asname or a.name for a in node.names if a.name == imported)] = sub
        for node in ast.walk(_tree(name)):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                found.append(f"{name}: {node.value.id}.{node.attr} (line {node.lineno})")
    assert found == [], "private names of other modules:\n" + "\n".join(found)


def test_no_environment_switch_but_the_cache_folder():
    found = {}
    for name, path in modules().items():
        # an environment switch is named by a whole string literal ("CASAPEAK_X"); the same prefix
        # inside longer strings is the exported C code's macros (casapeak.export), not a switch
        for variable in re.findall(r"""["'](CASAPEAK_[A-Z0-9_]+)["']""", path.read_text()):
            if variable not in ALLOWED_VARIABLES:
                found.setdefault(variable, set()).add(name)
    assert found == {}, f"CASAPEAK_* variables besides {sorted(ALLOWED_VARIABLES)}: {found}"
