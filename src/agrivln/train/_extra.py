"""The train extra, checked before anything of ``agrivln.train`` imports torch."""

from __future__ import annotations

import importlib


def missing_extra() -> list[str]:
    """The packages of the train extra that cannot be imported: torch trains, and
    ``torch.onnx.export`` needs onnx at the end of a run, so both are checked up front."""
    missing = []
    for name in ("torch", "onnx"):
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    return missing


if missing_now := missing_extra():
    raise ImportError(
        f"agrivln train needs the train extra ({' and '.join(missing_now)} "
        f"{'is' if len(missing_now) == 1 else 'are'} not installed): pip install 'agrivln[train]'"
    )
