"""The layout's rules, checked on the source: no import cycles between modules, and the package layers
``ldd_data`` <- ``ldd_envs`` <- ``ldd_train`` (``docs/architecture.md``).

Imports are read with ``ast`` (nothing is imported), so a cycle is found even where Python would
tolerate it at run time because one side imports inside a function.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ldd_data", "ldd_envs", "ldd_train", "ldd_cli")
# which project packages each package may import (anything else of ours is a layering error)
ALLOWED = {
    "ldd_data": {"ldd_data"},
    "ldd_envs": {"ldd_envs", "ldd_data"},
    "ldd_train": {"ldd_train", "ldd_envs", "ldd_data"},
    "ldd_cli": {"ldd_cli", "ldd_train", "ldd_envs", "ldd_data"},
}


def _modules() -> dict[str, Path]:
    found = {}
    for pkg in PACKAGES:
        base = ROOT / pkg
        if base.is_file() or (ROOT / f"{pkg}.py").is_file():
            found[pkg] = ROOT / f"{pkg}.py"
            continue
        for path in base.rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, path: Path, modules: dict[str, Path], top_level_only: bool) -> set[str]:
    """Project modules that ``module`` imports (at the top of the file only, when asked)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    if top_level_only:  # imports under `if TYPE_CHECKING:` / try at module level still run at import
        stack, nodes = list(tree.body), []
        while stack:
            n = stack.pop()
            nodes.append(n)
            if isinstance(n, (ast.If, ast.Try)):
                stack.extend(n.body + n.orelse + getattr(n, "finalbody", []) +
                             [s for h in getattr(n, "handlers", []) for s in h.body])
    out = set()
    for n in nodes:
        if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test):
            continue
        if isinstance(n, ast.Import):
            names = [a.name for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            target = _resolve(module, path, n)
            names = [f"{target}.{a.name}" if f"{target}.{a.name}" in modules else target for a in n.names]
        else:
            continue
        for name in names:
            while name and name not in modules:  # `import a.b.c` of a function/class name: its module
                name = name.rpartition(".")[0]
            if name and name != module:
                out.add(name)
    return out


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (found := visit(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_packages_import():
    import ldd_data  # noqa: F401
    import ldd_envs  # noqa: F401
    import ldd_train  # noqa: F401


def test_no_import_cycles_between_modules():
    modules = _modules()
    assert len(modules) > 30, "the module walk found too little: is the layout what this test expects?"
    graph = {m: _imports(m, p, modules, top_level_only=True) for m, p in modules.items()}
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_package_layers():
    modules = _modules()
    wrong = []
    for m, p in modules.items():
        pkg = m.split(".")[0]
        for target in _imports(m, p, modules, top_level_only=False):
            if target.split(".")[0] not in ALLOWED[pkg]:
                wrong.append(f"{m} imports {target}")
    assert not wrong, "imports against the package layers (docs/architecture.md):\n" + "\n".join(wrong)


@pytest.mark.parametrize("graph, expect", [
    ({"a": {"b"}, "b": {"c"}, "c": set()}, None),
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, ["a", "b", "c", "a"]),
])
def test_cycle_finder(graph, expect):
    assert _cycle(graph) == expect
