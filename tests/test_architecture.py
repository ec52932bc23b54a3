"""The rules of ``docs/architecture.md``, checked on the source (read with ``ast``, nothing imported):

- no import cycle among the project's modules, counting imports inside functions and
  ``TYPE_CHECKING`` blocks (importing ``a.b.c`` also imports the packages ``a`` and ``a.b``);
- ``fusion`` imports nothing from ``backend``; neither imports ``tests`` or ``benchmarks``;
- no module imports or reaches an underscored name of another project module;
- no module over 500 lines unless its docstring says why (``This module is long because ...``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fusion", "backend")
MAX_LINES = 500
LONG_REASON = "This module is long because"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module that ``import name`` loads (the longest known prefix), or None."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(mod: str, path: Path) -> list[tuple[str, str | None, int]]:
    """``(module, imported name or None, line)`` for every import of a project module in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = mod.split(".") if is_pkg else mod.split(".")[:-1]
                here = here[: len(here) - (node.level - 1)]
                base = ".".join(here + ([node.module] if node.module else []))
            out += [(base, a.name, node.lineno) for a in node.names]
    return out


def _graph() -> dict[str, set[str]]:
    graph = {}
    for mod, path in MODULES.items():
        deps = set()
        for base, name, _ in _imports(mod, path):
            target = _resolve(f"{base}.{name}") if name and f"{base}.{name}" in MODULES else _resolve(base)
            if target is None:
                continue
            deps.add(target)
            parts = target.split(".")
            for i in range(1, len(parts)):  # importing a.b.c runs a/__init__ and a/b/__init__
                parent = ".".join(parts[:i])
                if parent in MODULES and not mod.startswith(parent + ".") and mod != parent:
                    deps.add(parent)
        deps.discard(mod)
        graph[mod] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    graph = _graph()
    assert len(graph) > 50, "the modules were not found"
    cycles = _cycles(graph)
    detail = [
        " -> ".join(c) + ": " + "; ".join(f"{m} imports {sorted(graph[m] & set(c))}" for m in c)
        for c in cycles
    ]
    assert not cycles, "\n".join(detail)


def test_fusion_is_pure_and_nothing_imports_tests_or_benchmarks():
    bad = []
    for mod, path in MODULES.items():
        for base, _, line in _imports(mod, path):
            top = base.split(".")[0]
            if (mod.startswith("fusion") and top == "backend") or top in ("tests", "benchmarks"):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {base}")
    assert not bad, "\n".join(bad)


def test_no_private_names_across_modules():
    bad = []
    for mod, path in MODULES.items():
        tree = ast.parse(path.read_text())
        aliases = {}  # local name -> project module it is bound to
        for base, name, line in _imports(mod, path):
            target = _resolve(base)
            if target is None:
                continue
            if name and name.startswith("_") and name != "__version__" and f"{base}.{name}" not in MODULES:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name} from {base}")
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and _resolve(node.module):
                for a in node.names:
                    if f"{node.module}.{a.name}" in MODULES:
                        aliases[a.asname or a.name] = f"{node.module}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.asname and a.name in MODULES:
                        aliases[a.asname] = a.name
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
            ):
                bad.append(
                    f"{path.relative_to(ROOT)}:{node.lineno} uses {aliases[node.value.id]}.{node.attr}"
                )
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("folder", ["fusion", "backend", "benchmarks"])
def test_modules_are_short_or_say_why(folder):
    long = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        n = len(path.read_text().splitlines())
        if n > MAX_LINES:
            doc = ast.get_docstring(ast.parse(path.read_text())) or ""
            if LONG_REASON not in doc:
                long.append(f"{path.relative_to(ROOT)}: {n} lines")
    assert not long, f"over {MAX_LINES} lines without '{LONG_REASON} ...' in the docstring:\n" + "\n".join(
        long
    )
