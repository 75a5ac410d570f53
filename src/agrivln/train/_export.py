"""Export a trained [`CompactNet`][] to the runtime's checkpoint: ``.onnx`` + ``.json``."""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from agrivln._atomic import atomic_path, write_atomic
from agrivln.actions import AGENT_ACTIONS
from agrivln.agents import CHECKPOINT_FORMAT, CHECKPOINT_VERSION
from agrivln.train._model import CompactNet, NoLanguageStepGraph, StepGraph

_OPSET = 17


def export_policy(
    net: CompactNet,
    path: Path,
    *,
    vocab: Sequence[str],
    width: int,
    height: int,
    max_tokens: int,
    trained: Mapping[str, Any],
    name: str = "compact",
) -> Path:
    """Write ``path`` (``.onnx``, the step function) and the metadata beside it (``.json``).

    Returns:
        The ``.onnx`` path.
    """
    path = Path(path).with_suffix(".onnx")
    path.parent.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    frame = torch.zeros(1, 3, height, width)
    hidden = torch.zeros(1, net.hidden_size)
    graph: torch.nn.Module
    if net.language:
        graph = StepGraph(net)
        inputs: tuple[torch.Tensor, ...] = (
            frame,
            torch.zeros(1, max_tokens, dtype=torch.int64),
            hidden,
        )
        names = ["frame", "tokens", "hidden"]
    else:  # the language-free ablation: no words go in at all
        graph, inputs, names = NoLanguageStepGraph(net), (frame, hidden), ["frame", "hidden"]
    with atomic_path(path) as tmp, warnings.catch_warnings():
        # The TorchScript exporter is deprecated in favour of the torch.export one, which
        # needs onnxscript; this graph (convolutions, two GRUs) exports exactly with either.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            graph,
            inputs,
            str(tmp),
            input_names=names,
            output_names=["logits", "hidden_out"],
            opset_version=_OPSET,
            dynamo=False,
        )
    metadata = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "name": name,
        "input": {"width": width, "height": height, "max_tokens": max_tokens},
        "hidden_size": net.hidden_size,
        "language": net.language,
        "actions": [a.value for a in AGENT_ACTIONS],
        "onnx_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "trained": dict(trained),
        "vocab": list(vocab) if net.language else list(vocab[:2]),
    }
    write_atomic(path.with_suffix(".json"), json.dumps(metadata, indent=1) + "\n")
    return path
