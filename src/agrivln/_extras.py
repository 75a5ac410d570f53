"""Which optional extras are installed, asked before the work that needs them starts."""

from __future__ import annotations

import importlib

TRAIN_EXTRA = ("torch", "onnx")
"""The packages ``agrivln train`` needs: torch trains, and ``torch.onnx.export`` needs onnx at
the end of a run."""


def extra_problem(extra: str, packages: tuple[str, ...]) -> str | None:
    """Why ``extra`` cannot be used (which of ``packages`` do not import, and what to
    install), or ``None`` when every one imports."""
    missing = []
    for name in packages:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if not missing:
        return None
    verb = "is" if len(missing) == 1 else "are"
    return (
        f"agrivln {extra} needs the {extra} extra ({' and '.join(missing)} {verb} not "
        f"installed): pip install 'agrivln[{extra}]'"
    )


__all__ = ["TRAIN_EXTRA", "extra_problem"]
