"""The package's layers, read from its source: imports flow one way, no cycle, no private names.

Layers, lowest first (ARCHITECTURE.md): a module may import modules of its own layer or of lower
ones, never a higher one. Every import counts, including the ones inside functions (a lazy
import is still a dependency) and the ones under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "apf3d"

#: Layer of each top-level module or subpackage of apf3d, lowest first.
LAYERS: dict[str, int] = {
    "exceptions": 0, "result": 0, "options": 0,
    "geometry": 1,
    "robots": 2,
    "collision": 3,
    "problems": 4,
    "planning": 5,
    "trajectory": 6,
    "viz": 7,
    "tools": 8,
    "cli": 9, "_compat": 9, "__init__": 9,
}
#: Module pairs that must stay apart although the layers allow them: validation is the judge
#: of every success and shares nothing with the planner's distance code.
FORBIDDEN = {("apf3d.collision.validate", "apf3d.collision.distance"),
             ("apf3d.collision.validate", "apf3d.collision.cloud_pairs"),
             ("apf3d.collision.validate", "apf3d.geometry.gjk")}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer(module: str) -> int:
    parts = module.split(".")
    return LAYERS["__init__" if len(parts) == 1 else parts[1]]


def imports(module: str) -> list[tuple[str, str | None, int]]:
    """(imported module, imported name or None, line) of every apf3d import of ``module``."""
    tree = ast.parse(MODULES[module].read_text())
    package = module if MODULES[module].name == "__init__.py" else module.rsplit(".", 1)[0]
    out: list[tuple[str, str | None, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names if a.name.startswith("apf3d")]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1]
                                + ([base] if base else []))
            if not base.startswith("apf3d"):
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.append((sub, None, node.lineno) if sub in MODULES else
                           (base, alias.name, node.lineno))
    return out


def test_every_module_has_a_layer() -> None:
    for module in MODULES:
        layer(module)  # KeyError names a module outside the table


def test_every_module_says_what_it_holds() -> None:
    missing = [m for m, p in MODULES.items() if ast.get_docstring(ast.parse(p.read_text())) is None]
    assert not missing, f"modules without a docstring: {missing}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down(module: str) -> None:
    for target, _, line in imports(module):
        if target not in MODULES:
            continue
        assert layer(target) <= layer(module), \
            f"{module}:{line} imports {target}, a higher layer ({layer(target)} > {layer(module)})"
        assert (module, target) not in FORBIDDEN, f"{module}:{line} imports {target}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_private_names_across_modules(module: str) -> None:
    for target, name, line in imports(module):
        private_module = any(part.startswith("_") and part != "__init__"
                             for part in target.split(".")[1:])
        if private_module and not (module == "apf3d" and target == "apf3d._compat"):
            pytest.fail(f"{module}:{line} imports the private module {target}")
        if name is not None and name.startswith("_") and not name.startswith("__") \
                and target != module:
            pytest.fail(f"{module}:{line} imports the private name {target}.{name}")


def test_no_private_attributes_of_imported_modules() -> None:
    bad = []
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        aliases = {a.asname or a.name for n in ast.walk(tree)
                   if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("apf3d")
                   for a in n.names if f"{n.module}.{a.name}" in MODULES}
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                    and node.value.id in aliases and node.attr.startswith("_") \
                    and not node.attr.startswith("__"):
                bad.append(f"{module}:{node.lineno} {node.value.id}.{node.attr}")
    assert not bad, bad


def test_no_import_cycle() -> None:
    graph = {m: sorted({t for t, _, _ in imports(m) if t in MODULES and t != m}) for m in MODULES}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in graph[m]:
            if t == "apf3d" or m == "apf3d":
                continue  # the package's __init__ is the public facade, above everything
            if state.get(t) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m)
