"""Save a tiny transformers model as the folder an ``hf:<folder>`` spec loads, written once."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def save_hf_folder(folder: Path, model: Any, processor: Any) -> Path:
    """Save ``model`` and its ``processor`` (or tokenizer) side by side in ``folder``, made
    if missing, as ``from_pretrained`` reads them back; returns the folder."""
    folder.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder
