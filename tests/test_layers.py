"""The package's import graph (docs/development.md, "Architecture"): what a module imports when it
is imported (its module-level imports; a function's own imports and `if TYPE_CHECKING:` blocks run
later or never), read from the source. It has no cycle, and the config imports nothing of the
layers above it (agent/, envs/, training/, ...)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = {"dreaming_cli": ROOT / "dreaming_cli", "dreaming_cli.tasks": ROOT / "tasks"}
FOUNDATION = {"dreaming_cli", "dreaming_cli.errors", "dreaming_cli.fileio", "dreaming_cli.presets",
              "dreaming_cli.methods"}
"""What the config may import: the modules below it."""


def modules() -> dict[str, Path]:
    found = {}
    for package, folder in PACKAGE_DIRS.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            name = ".".join([package, *parts])
            if package == "dreaming_cli" and parts[:1] == ["tasks"]:
                continue
            found[name] = path
    return found


def _module_level(body: list[ast.stmt]):
    for node in body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If):
            test = ast.unparse(node.test)
            if "TYPE_CHECKING" not in test:
                yield from _module_level(node.body)
                yield from _module_level(node.orelse)
        elif isinstance(node, ast.Try):
            yield from _module_level(node.body)
            for handler in node.handlers:
                yield from _module_level(handler.body)


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    is_package = path.name == "__init__.py"
    out = set()
    for node in _module_level(ast.parse(path.read_text()).body):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        else:
            base = node.module or ""
            if node.level:
                anchor = name.split(".") if is_package else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                out.add(target)
    return out


def graph() -> dict[str, set[str]]:
    found = modules()
    return {name: imports(name, path, set(found)) for name, path in found.items()}


def test_the_config_imports_only_the_foundation():
    edges = graph()
    package = {name for name in edges if name == "dreaming_cli.config" or name.startswith("dreaming_cli.config.")}
    assert len(package) == 4  # the package and its schema, overrides and migration
    imported = set().union(*(edges[name] for name in package)) - package
    assert imported <= FOUNDATION, imported - FOUNDATION


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = 2
        path.pop()
        return None

    for node in sorted(edges):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_import_graph_has_no_cycle():
    cycle = find_cycle(graph())
    assert cycle is None, " -> ".join(cycle)
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_graph_is_read_from_the_real_modules():
    edges = graph()
    assert "dreaming_cli.methods" in edges["dreaming_cli.config.schema"]
    assert "dreaming_cli.config" in edges["dreaming_cli.envs.registry"]
    assert "dreaming_cli.tasks" in edges["dreaming_cli.tasks.ur5_reach"]
    assert len(edges) > 60
