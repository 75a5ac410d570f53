"""The public surface of agrivln: each part's ``__all__`` is its front door, and no name is
exported by two parts (two different things called ``StepResult`` confused readers before).
"""

from __future__ import annotations

import ast
import importlib
import inspect
from collections import defaultdict
from pathlib import Path

import agrivln

SRC = Path(agrivln.__file__).parent


def _fronts() -> dict[str, Path]:
    """Every part that can declare ``__all__``: the root, sub-packages, top-level modules."""
    fronts = {"agrivln": SRC / "__init__.py"}
    for path in sorted(SRC.iterdir()):
        if path.is_dir() and (path / "__init__.py").is_file():
            fronts[f"agrivln.{path.name}"] = path / "__init__.py"
        elif path.suffix == ".py" and path.name not in ("__init__.py", "__main__.py"):
            fronts[f"agrivln.{path.stem}"] = path
    return fronts


def _exported(path: Path) -> list[str] | None:
    """The literal ``__all__`` of a module, read without importing it (``None``: none)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:
        if (
            isinstance(node, ast.Assign)
            and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets)
            and isinstance(node.value, ast.List | ast.Tuple)
        ):
            return [ast.literal_eval(element) for element in node.value.elts]
    return None


def test_no_name_is_exported_by_two_parts():
    """A name in the ``__all__`` of two parts (root, sub-packages, top-level modules) fails."""
    owners: dict[str, list[str]] = defaultdict(list)
    for module, path in _fronts().items():
        for name in _exported(path) or []:
            owners[name].append(module)
    shared = {name: where for name, where in owners.items() if len(where) > 1}
    assert shared == {}, f"names exported by more than one part (rename one): {shared}"


def test_every_package_declares_its_front_door():
    """Every sub-package has a literal ``__all__`` without repeats, and each name exists."""
    for module, path in _fronts().items():
        if path.name != "__init__.py":
            continue
        names = _exported(path)
        assert names is not None, f"{path} has no literal __all__"
        assert len(names) == len(set(names)), f"{module}.__all__ repeats a name"
        loaded = importlib.import_module(module)
        missing = [name for name in names if not hasattr(loaded, name)]
        assert missing == [], f"{module}.__all__ names what it does not define: {missing}"


def test_exported_classes_and_functions_have_docstrings():
    """Each exported class or function has its own docstring (constants document in source)."""
    undocumented = []
    for module, path in _fronts().items():
        if path.name != "__init__.py":
            continue
        loaded = importlib.import_module(module)
        for name in _exported(path) or []:
            value = getattr(loaded, name)
            if (inspect.isclass(value) or inspect.isfunction(value)) and not value.__doc__:
                undocumented.append(f"{module}.{name}")
    assert undocumented == []
