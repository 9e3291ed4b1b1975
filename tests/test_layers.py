"""The package's modules read each other through public names only: no ``obj._name`` outside the
object's own class (``self._x`` / ``cls._x``), checked on the source. The import layers and the
absence of cycles are checked by ``lint-imports`` (contracts in pyproject.toml, run by CI)."""

from __future__ import annotations

import ast
import pathlib

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "python" / "rcmdp"
#: Module aliases whose underscore names are the modules' own business, not an object's state.
MODULES = {"np", "sp", "os", "sys", "_core"}


def private_reads(source: str) -> list[tuple[int, str]]:
    """``(line, expression)`` of every ``x._name`` whose ``x`` is not ``self``, ``cls`` or a
    module alias (dunder names excepted)."""
    hits = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Attribute):
            continue
        name = node.attr
        if not name.startswith("_") or name.startswith("__"):
            continue
        base = node.value
        if isinstance(base, ast.Name) and base.id in {"self", "cls", *MODULES}:
            continue
        hits.append((node.lineno, ast.unparse(node)))
    return hits


def test_the_checker_finds_a_private_read():
    planted = "def f(model):\n    return model._r, self._ok, np._x, m.__class__\n"
    assert private_reads(planted) == [(2, "model._r")]


def test_no_module_reads_another_objects_private_attributes():
    found = {
        str(path.relative_to(PACKAGE)): hits
        for path in sorted(PACKAGE.rglob("*.py"))
        if (hits := private_reads(path.read_text()))
    }
    assert not found, f"private attributes read from outside their class: {found}"
