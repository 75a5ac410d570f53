"""The runner and the command layer use declared interfaces only: no ``getattr`` or
``hasattr`` with an attribute name written out (a probe that hides a rename) anywhere in
``agrivln.evaluation`` or ``agrivln.cli``."""

from __future__ import annotations

import ast
from pathlib import Path

import agrivln

SRC = Path(agrivln.__file__).parent


def _probes(text: str, where: str) -> list[str]:
    """``where:line getattr(..., 'name')`` for each probe by a literal name in ``text``."""
    found = []
    for node in ast.walk(ast.parse(text)):
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "hasattr")
            and len(node.args) >= 2
            and isinstance(node.args[1], ast.Constant)
        ):
            found.append(f"{where}:{node.lineno} {node.func.id}(..., {node.args[1].value!r})")
    return found


def test_no_attribute_probes_in_the_runner_and_the_command_layer():
    """Every ``getattr``/``hasattr`` by a literal name in evaluation/ or cli/ fails."""
    probes = []
    for package in ("evaluation", "cli"):
        for path in sorted((SRC / package).glob("*.py")):
            probes += _probes(path.read_text(encoding="utf-8"), str(path.relative_to(SRC)))
    assert probes == []


def test_the_check_finds_a_probe():
    """The check is not vacuous: the runner's old usage probe is found, a field read is not."""
    old = 'def usage(agent):\n    return getattr(agent, "total_usage", None)\n'
    assert _probes(old, "x.py") == ["x.py:2 getattr(..., 'total_usage')"]
    assert _probes("def v(o, f):\n    return getattr(o, f.name)\n", "y.py") == []
