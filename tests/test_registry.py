"""The objective registry is the one place that knows the methods: the rest of the package asks
it, and the method names appear nowhere else in the code."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from dreaming_cli import methods as registry
from dreaming_cli.config import build_config
from dreaming_cli.errors import ConfigError

PACKAGE = Path(__file__).parents[1] / "dreaming_cli"
PROGRAM_NAME = {  # "dreaming" as the name of the program, its distribution and its gym namespace
    ("cli.py", "dreaming"), ("training/checkpoint.py", "dreaming"), ("envs/gym_env.py", "dreaming"),
    ("provenance.py", "dreaming"),
}


def string_constants(tree: ast.AST) -> list[str]:
    """String constants that are not docstrings."""
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr)
                  and isinstance(node.body[0].value, ast.Constant)}
    return [node.value for node in ast.walk(tree) if isinstance(node, ast.Constant)
            and isinstance(node.value, str) and id(node) not in docstrings]


def test_the_method_names_stand_in_the_registry_only():
    names = set(registry.names())
    found = {(str(path.relative_to(PACKAGE)), value) for path in PACKAGE.rglob("*.py")
             for value in string_constants(ast.parse(path.read_text())) if value in names}
    assert found - PROGRAM_NAME == {("methods.py", name) for name in names}


def test_the_paper_methods_in_the_papers_order_and_what_each_means():
    assert registry.names() == ("dreaming", "dreamer", "dreamer-nce") and registry.DEFAULT == "dreaming"
    dreaming, dreamer, nce = registry.methods()
    assert [m.needs_probe for m in (dreaming, dreamer, nce)] == [True, False, True]
    assert registry.relevant_to("objective.overshoot") == ("dreaming",)
    assert registry.relevant_to("objective.nce_scale") == ("dreaming", "dreamer-nce")
    assert registry.relevant_to("objective.free_nats") == registry.names()  # every method's
    assert build_config("paper").render_size == 72  # dreaming crops
    for method, augment, size in (("dreaming", "none", 64), ("dreaming", "jitter", 64),
                                  ("dreamer", "crop", 64), ("dreamer-nce", "crop", 64)):
        cfg = build_config("paper", {"objective.method": method, "objective.augment": augment})
        assert cfg.render_size == size, (method, augment)


def test_unknown_names_and_second_registrations_are_refused():
    with pytest.raises(ConfigError, match=r"Unknown method 'dreamr'\. Methods: dreaming, dreamer, dreamer-nce"):
        registry.get("dreamr")
    with pytest.raises(ValueError, match="registered already"):
        registry.register(registry.get("dreamer"))
