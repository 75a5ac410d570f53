"""Training examples from A2A-format episodes: frames at each decision time, expert actions."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.agents import encode_instruction, frame_tensor, instruction_tokens
from agrivln.agents._compact import PAD, UNK
from agrivln.data import Episode, LabelInterval, load_dataset
from agrivln.protocol import ProtocolConfig
from agrivln.train._options import TrainError
from agrivln.train._truth import EpisodeTruth, episode_truth

ACTION_INDEX = {a: i for i, a in enumerate(AGENT_ACTIONS)}
"""Action -> class index of the policy's output."""
MIRRORED = {0: 0, 1: 2, 2: 1, 3: 3}
"""Class index -> its mirror image (LEFT and RIGHT ROTATE swap)."""
UNK_ID = 1
"""The id of ``<unk>`` in every vocabulary `build_vocab` makes (``<pad>`` is 0)."""


@dataclass
class EpisodeExample:
    """One episode as arrays.

    Attributes:
        episode: the episode.
        frames: uint8 ``[T, 3, H, W]``, the frame at every decision time of the full loop.
        actions: int64 ``[T]``, the target class at each of those times.
        instruction: the instruction text.
        truth: the auxiliary targets of those times (synthetic episodes only, else ``None``).
    """

    episode: Episode
    frames: np.ndarray
    actions: np.ndarray
    instruction: str
    truth: EpisodeTruth | None = None


def target_actions(
    labels: Sequence[LabelInterval], times_ms: Sequence[int], stop_lead_steps: int = 0
) -> list[Action]:
    """The expert's action at each time: the label interval holding it, ``[WAIT]`` replaced by
    the next interval's action (which the judge of spec §3 accepts), and the last
    ``stop_lead_steps`` answers before the first ``[STOP]`` made ``[STOP]`` too."""
    out: list[Action] = []
    for t in times_ms:
        index = next((i for i, iv in enumerate(labels) if iv.covers(t)), len(labels) - 1)
        while labels[index].action is Action.WAIT and index + 1 < len(labels):
            index += 1
        action = labels[index].action
        out.append(Action.STOP if action is Action.WAIT else action)
    first_stop = next((i for i, a in enumerate(out) if a is Action.STOP), None)
    if first_stop is not None:
        for i in range(max(0, first_stop - stop_lead_steps), first_stop):
            out[i] = Action.STOP
    return out


def load_examples(
    paths: Sequence[Path],
    width: int,
    height: int,
    stop_lead_steps: int,
    role: str = "--dataset",
) -> list[EpisodeExample]:
    """Every usable episode of the datasets at ``paths``, as arrays.

    An episode is usable when it loads without errors and has a frame at every decision time
    of the ``a2a`` loop. Frames are resized to ``width`` x ``height`` here, once.

    Raises:
        TrainError: a folder that is not a dataset, or no usable episode in one of them.
    """
    config = ProtocolConfig()
    examples: list[EpisodeExample] = []
    for path in paths:
        path = Path(path)
        if not path.is_dir():
            raise TrainError(f"{role} {path}: no such folder")
        try:
            dataset = load_dataset(path)
        except Exception as exc:
            raise TrainError(f"{role} {path}: cannot be read as an A2A dataset ({exc})") from None
        found = 0
        problems: list[str] = [f"{p}" for p in dataset.errors][:3]
        for episode in dataset.episodes:
            try:
                times = config.decision_times_ms(episode.t_stop_ms)
                frames = np.stack(
                    [_pixels(episode.frames.jpeg(t), width, height) for t in times]  # type: ignore[union-attr]
                )
            except Exception as exc:  # a missing or broken frame: skip the episode, say why
                problems.append(f"{episode.id}: {exc}")
                continue
            actions = target_actions(episode.labels, times, stop_lead_steps)
            examples.append(
                EpisodeExample(
                    episode,
                    frames,
                    np.array([ACTION_INDEX[a] for a in actions], dtype=np.int64),
                    episode.instruction,
                    episode_truth(episode, times),
                )
            )
            found += 1
        if found == 0:
            detail = "; ".join(problems) if problems else "the folder holds no episode folders"
            raise TrainError(
                f"{role} {path}: no usable episode ({detail}). Give a folder written by "
                "'agrivln world generate' or an A2A dataset (see 'agrivln data check')"
            )
    return examples


def _pixels(jpeg: bytes, width: int, height: int) -> np.ndarray:
    return np.round(frame_tensor(jpeg, width, height) * 255.0).astype(np.uint8)


def build_vocab(instructions: Sequence[str], min_count: int) -> list[str]:
    """The vocabulary: ``<pad>``, ``<unk>``, then every word seen ``min_count`` times or more
    (most frequent first, ties alphabetical); ``left`` and ``right`` always (mirroring)."""
    counts = Counter(w for text in instructions for w in instruction_tokens(text))
    for word in ("left", "right"):
        counts[word] = max(counts[word], min_count)
    words = sorted((w for w, c in counts.items() if c >= min_count), key=lambda w: (-counts[w], w))
    return [PAD, UNK, *words]


def encode_all(
    examples: Sequence[EpisodeExample], vocab: Sequence[str], max_tokens: int
) -> np.ndarray:
    """The token ids of every example's instruction, int64 ``[N, max_tokens]``."""
    index = {w: i for i, w in enumerate(vocab)}
    return np.stack([encode_instruction(e.instruction, index, max_tokens) for e in examples])


def mirror_tokens(vocab: Sequence[str]) -> np.ndarray:
    """An id -> id table that swaps ``left`` and ``right`` (the identity for a vocabulary
    without them: a language-free policy's)."""
    table = np.arange(len(vocab), dtype=np.int64)
    index = {w: i for i, w in enumerate(vocab)}
    if "left" in index and "right" in index:
        table[index["left"]], table[index["right"]] = index["right"], index["left"]
    return table
