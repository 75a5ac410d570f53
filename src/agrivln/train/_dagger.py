"""Closed-loop rounds (DAgger): the policy drives the robot in the world, the world's expert
says what it should have done in every state it reached, and those steps join the training set.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from agrivln._atomic import atomic_path
from agrivln.actions import AGENT_ACTIONS
from agrivln.agents import frame_tensor
from agrivln.train._data import ACTION_INDEX, EpisodeExample
from agrivln.train._model import CompactNet
from agrivln.train._truth import EpisodeTruth, StepTruth, pose_truth
from agrivln.world import WorldEnv, closed_loop_problem, expert_action


def _frame_size(example: EpisodeExample) -> tuple[int, int]:
    from PIL import Image

    assert example.episode.frames is not None
    with Image.open(io.BytesIO(example.episode.frames.jpeg(0))) as image:
        return image.size


def rollout(
    net: CompactNet, example: EpisodeExample, tokens: np.ndarray, width: int, height: int
) -> EpisodeExample:
    """Drive ``example``'s episode with the policy (most probable action at every step) in the
    world, rendered at the dataset's frame size; label every state with the expert's action
    and the auxiliary truth (`agrivln.train._truth`)."""
    env = WorldEnv(size=_frame_size(example))
    try:
        observation = env.reset(example.episode)
        hidden = torch.zeros(1, net.hidden_size)
        token_tensor = torch.from_numpy(tokens)[None] if net.language else None
        frames, targets, poses = [], [], []
        while True:
            pixels = frame_tensor(observation.image_jpeg, width, height)
            frames.append(np.round(pixels * 255).astype(np.uint8))
            task = env.task
            assert task is not None
            poses.append(env.pose)
            targets.append(
                ACTION_INDEX[
                    expert_action(env.pose, task.expert_path, task.goal, env.layout, env.constants)
                ]
            )
            with torch.no_grad():
                logits, hidden = net.step(torch.from_numpy(pixels)[None], token_tensor, hidden)
            result = env.step(AGENT_ACTIONS[int(logits[0].argmax())])
            observation = result.observation
            if result.done:
                break
        truth = None
        if example.truth is not None and env.layout is not None:
            goal = env.layout.landmark(task.goal_landmark_id)
            steps = pose_truth(env.layout, goal, poses)
            truth = EpisodeTruth(
                example.truth.colour, example.truth.kind, steps, example.truth.goal_spans
            )
    finally:
        env.close()
    return EpisodeExample(
        example.episode, np.stack(frames), np.array(targets, np.int64), example.instruction, truth
    )


def collect_round(
    net: CompactNet,
    examples: Sequence[EpisodeExample],
    tokens: np.ndarray,
    indices: Sequence[int],
    width: int,
    height: int,
    cache: Path,
) -> list[EpisodeExample]:
    """The rollouts of one round (read back from ``cache`` when a resumed run made them)."""
    if cache.is_file():
        data = np.load(cache)
        out = []
        for k, i in enumerate(data["indices"]):
            frames, actions = data[f"frames_{k}"], data[f"actions_{k}"]
            ex = examples[int(i)]
            truth = None
            if ex.truth is not None and f"truth_{k}" in data:
                steps = StepTruth.from_array(data[f"truth_{k}"])
                truth = EpisodeTruth(ex.truth.colour, ex.truth.kind, steps, ex.truth.goal_spans)
            out.append(EpisodeExample(ex.episode, frames, actions, ex.instruction, truth))
        return out
    net.eval()
    usable = [i for i in indices if closed_loop_problem(examples[i].episode) is None]
    out = [rollout(net, examples[i], tokens[i], width, height) for i in usable]
    arrays: dict[str, np.ndarray] = {"indices": np.array(usable, np.int64)}
    for k, ex in enumerate(out):
        arrays[f"frames_{k}"] = ex.frames
        arrays[f"actions_{k}"] = ex.actions
        if ex.truth is not None:
            arrays[f"truth_{k}"] = ex.truth.steps.to_array()
    with atomic_path(cache) as tmp, open(tmp, "wb") as handle:
        # numpy's stub types **kwds against its allow_pickle: bool keyword as well.
        np.savez_compressed(handle, **arrays)  # type: ignore[arg-type]
    return out
