"""The tree reads as the architecture: packages import only downward, and no module imports
itself back through others (lazy imports inside functions count too: a circle hidden in a
function is still a circle)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("control_core", "drivers", "app")

# Each layer may import the layers below it, never one above or beside it (a package's own
# modules may import each other). Lower number = lower layer.
LAYERS = {
    "control_core": 0,
    "drivers": 1,
    "app.wire": 2, "app.loop": 2, "app.records": 2,
    "app.live": 3, "app.console": 3, "app.studies": 3,
    "app.cli": 4,
}


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The project's modules that ``name`` imports, at any depth of its code."""
    is_package = path.name == "__init__.py"
    here = name.split(".") if is_package else name.split(".")[:-1]
    targets: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            candidates = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(here[:len(here) - node.level + 1] + ([base] if base else []))
            # "from pkg import mod" names a module; "from mod import name" does not
            candidates = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for candidate in candidates:
            while candidate and candidate not in MODULES:
                candidate = candidate.rpartition(".")[0]
            if candidate and candidate != name:
                targets.add(candidate)
    return targets


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> tuple[str, int] | None:
    for prefix in sorted(LAYERS, key=len, reverse=True):
        if module == prefix or module.startswith(prefix + "."):
            return prefix, LAYERS[prefix]
    return None


def test_every_module_has_a_layer() -> None:
    unplaced = [m for m in MODULES if _layer(m) is None and m != "app"]
    assert not unplaced, f"modules in no layer of LAYERS: {unplaced}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_only_downward(module: str) -> None:
    own = _layer(module)
    if own is None:  # the ``app`` package itself: software_version, imported by all of app
        return
    upward = [target for target in GRAPH[module]
              if (layer := _layer(target)) is not None and layer[0] != own[0]
              and layer[1] >= own[1]]
    assert not upward, f"{module} (layer {own}) imports {upward}, which are not below it"


def test_no_import_circles() -> None:
    # Tarjan's strongly connected components: a component of two or more modules is a circle
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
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
                circles.append(sorted(component))

    for module in sorted(GRAPH):
        if module not in index:
            visit(module)
    assert not circles, f"import circles: {circles}"


def test_the_graph_sees_a_known_import() -> None:
    # the checks above are empty if the parser finds nothing: make sure it finds what is there
    assert "app.loop.compiled_loop" in GRAPH["app.loop.headless"]
    assert "control_core.smoothing" in GRAPH["control_core.trajectory_files"]


# -- short functions (GUIDE.md: none over about 80 lines) ------------------------------------

MAX_FUNCTION_LINES = 80  # lines of a function's body, its docstring excluded


def body_lines(function: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """The lines from a function's first statement after its docstring to the end of its last
    (the signature, decorators and the docstring do not count; a nested function counts in
    its parent's body, and on its own)."""
    body = function.body
    if (body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)):
        body = body[1:]
    return 0 if not body else body[-1].end_lineno - body[0].lineno + 1


def long_functions(source: str, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int, int]]:
    """(name, line, body lines) of every function of ``source`` whose body is over ``limit``."""
    return [(node.name, node.lineno, lines) for node in ast.walk(ast.parse(source))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and (lines := body_lines(node)) > limit]


def test_the_length_check_counts_the_body_without_its_docstring() -> None:
    body = "".join(f"    x{k} = {k}\n" for k in range(81))
    docstring = '    """What and why,\n    over two lines."""\n'
    assert long_functions(f"def f(a,\n      b):\n{docstring}{body}") == [("f", 1, 81)]
    assert long_functions(f"def f():\n{docstring}{body[body.index(chr(10)) + 1:]}") == []
    nested = f"class C:\n    def g(self):\n        def h():\n{body.replace('    ', '            ')}"
    assert sorted(name for name, _, _ in long_functions(nested)) == ["g", "h"]


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_function_is_over_80_lines(module: str) -> None:
    found = long_functions(MODULES[module].read_text())
    assert not found, (f"{module}: functions over {MAX_FUNCTION_LINES} lines (docstring "
                       f"excluded): {', '.join(f'{n} (line {at}, {k})' for n, at, k in found)}")

