"""Compact checkpoints whose network answers fixed logits (NaN, an infinity, all equal), built
with ``onnx`` beside the shipped checkpoint's metadata: a broken policy, for the tests that it
never moves a robot and never scores."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from onnx import GraphProto


def fixed_logits_checkpoint(folder: Path, logits: list[float], name: str = "broken") -> Path:
    """``folder/<name>.onnx`` (and its ``.json``): a step function that ignores its frame and
    words and answers ``logits`` at every step, its hidden state passed through."""
    from onnx import TensorProto, helper, numpy_helper

    from agrivln.agents import shipped_checkpoint

    meta = json.loads(shipped_checkpoint("compact-v1").with_suffix(".json").read_text())
    width, height = meta["input"]["width"], meta["input"]["height"]
    tokens, hidden = meta["input"]["max_tokens"], meta["hidden_size"]
    value = numpy_helper.from_array(np.array([logits], dtype=np.float32), name="fixed")
    graph = helper.make_graph(
        [
            helper.make_node("Constant", [], ["logits"], value=value),
            helper.make_node("Identity", ["hidden"], ["hidden_out"]),
        ],
        "fixed_logits",
        [
            helper.make_tensor_value_info("frame", TensorProto.FLOAT, [1, 3, height, width]),
            helper.make_tensor_value_info("tokens", TensorProto.INT64, [1, tokens]),
            helper.make_tensor_value_info("hidden", TensorProto.FLOAT, [1, hidden]),
        ],
        [
            helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, 4]),
            helper.make_tensor_value_info("hidden_out", TensorProto.FLOAT, [1, hidden]),
        ],
    )
    return _save(graph, folder, name, meta)


def fixed_perception_checkpoint(folder: Path, goal: float, name: str = "broken-modular") -> Path:
    """``folder/<name>.onnx`` (and its ``.json``): a modular network (version 3, the shipped
    compact-v2's metadata) whose every goal probability is ``goal`` (NaN, 2.0 ...), its other
    outputs sound: for the tests that its outputs are checked before the controller acts."""
    from onnx import TensorProto, helper, numpy_helper

    from agrivln.agents import shipped_checkpoint

    meta = json.loads(shipped_checkpoint("compact-v2").with_suffix(".json").read_text())
    width, height = meta["input"]["width"], meta["input"]["height"]
    columns, sectors = meta["columns"], len(meta["sector_turns"])
    kinds, colours = len(meta["kinds"]), len(meta["colours"])
    values = {
        "goal": np.full((1, columns), goal, np.float32),
        "distance_m": np.ones((1, columns), np.float32),
        "free_steps": np.full((1, sectors), 3.0, np.float32),
        "words_kind": np.full((1, kinds), 1 / kinds, np.float32),
        "words_colour": np.full((1, colours), 1 / colours, np.float32),
        "words_turn": np.full((1, 3), 1 / 3, np.float32),
    }
    nodes = [
        helper.make_node("Constant", [], [k], value=numpy_helper.from_array(v, name=f"{k}_v"))
        for k, v in values.items()
    ]
    graph = helper.make_graph(
        nodes,
        "fixed_perception",
        [
            helper.make_tensor_value_info("frame", TensorProto.FLOAT, [1, 3, height, width]),
            helper.make_tensor_value_info(
                "tokens", TensorProto.INT64, [1, meta["input"]["max_tokens"]]
            ),
        ],
        [
            helper.make_tensor_value_info(k, TensorProto.FLOAT, list(v.shape))
            for k, v in values.items()
        ],
    )
    return _save(graph, folder, name, meta)


def _save(graph: GraphProto, folder: Path, name: str, meta: dict[str, object]) -> Path:
    """The graph as ``<folder>/<name>.onnx`` beside its metadata ``<name>.json``."""
    import onnx
    from onnx import helper

    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.onnx"
    onnx.save(model, str(path))
    path.with_suffix(".json").write_text(json.dumps({**meta, "name": name}))
    return path
