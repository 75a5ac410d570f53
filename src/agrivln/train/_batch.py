"""Batches of episodes for training (augmented) and the training loss: the expert's actions
and the auxiliary targets of `agrivln.train._truth`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from agrivln.train._data import MIRRORED, UNK_ID, EpisodeExample
from agrivln.train._model import AuxOutputs
from agrivln.train._truth import FREE_STEPS, goal_columns, goal_word_mask

DISTANCE_SCALE_M = 5.0
"""The distance head predicts min(distance, 15 m) / this."""
DISTANCE_CAP_M = 15.0
"""Distances beyond this are all "far"."""
FREE_SCALE_M = FREE_STEPS * 0.26
"""The free-ahead head predicts free metres / this (1: nothing within reach)."""


class Batch(NamedTuple):
    """One batch of ``B`` episodes padded to ``T`` steps (all torch tensors).

    Attributes:
        frames: float32 ``[B, T, 3, H, W]``.
        tokens: int64 ``[B, L]`` (zeros when the network reads no words).
        targets: int64 ``[B, T]``, the expert's action classes.
        mask: bool ``[B, T]``, real steps.
        colour: int64 ``[B]``, the goal's colour class (-1: unknown).
        kind: int64 ``[B]``, the goal's kind class (-1: unknown).
        column: int64 ``[B, T]``, the goal's column in the goal map, ``columns`` when out of
            view (-1: unknown).
        distance: float32 ``[B, T]``, scaled distance to the goal (NaN: unknown).
        free: float32 ``[B, T]``, scaled free ground ahead (NaN: unknown).
        goal_words: bool ``[B, L]``, the positions of the words that name the goal (none
            known: all false).
    """

    frames: torch.Tensor
    tokens: torch.Tensor
    targets: torch.Tensor
    mask: torch.Tensor
    colour: torch.Tensor
    kind: torch.Tensor
    column: torch.Tensor
    distance: torch.Tensor
    free: torch.Tensor
    goal_words: torch.Tensor


@dataclass(frozen=True)
class Augment:
    """How one episode of a batch is changed (drawn per episode and epoch).

    Attributes:
        mirror: flip the frames left to right (LEFT and RIGHT swap in actions and words).
        brightness: scale of every pixel.
        contrast: scale of every pixel's distance from mid-grey.
        gain: per-channel scale (small, so colours stay the colours the words name).
    """

    mirror: bool = False
    brightness: float = 1.0
    contrast: float = 1.0
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)


NO_AUGMENT = Augment()


def draw_augments(rng: np.random.Generator, n: int, flip: bool, colour: bool) -> list[Augment]:
    """``n`` augmentations: mirrored with probability 0.5 when ``flip``; brightness in
    [0.75, 1.25], contrast in [0.8, 1.2] and channel gains in [0.94, 1.06] when ``colour``."""
    out = []
    for _ in range(n):
        mirror = bool(rng.random() < 0.5) if flip else False
        if colour:
            b, c = float(rng.uniform(0.75, 1.25)), float(rng.uniform(0.8, 1.2))
            g = tuple(float(v) for v in rng.uniform(0.94, 1.06, 3))
            out.append(Augment(mirror, b, c, (g[0], g[1], g[2])))
        else:
            out.append(Augment(mirror))
    return out


def _pixels(frames: np.ndarray, augment: Augment) -> np.ndarray:
    x = frames[:, :, :, ::-1] if augment.mirror else frames
    x = x.astype(np.float32) / 255.0
    if augment.brightness != 1.0 or augment.contrast != 1.0 or augment.gain != (1.0, 1.0, 1.0):
        gain = np.array(augment.gain, np.float32)[None, :, None, None]
        x = np.clip(((x - 0.5) * augment.contrast + 0.5) * augment.brightness * gain, 0.0, 1.0)
    return x


def make_batch(
    examples: Sequence[EpisodeExample],
    tokens: np.ndarray,
    indices: Sequence[int],
    augments: Sequence[Augment],
    token_mirror: np.ndarray,
    columns: int,
    classes: tuple[Sequence[str], Sequence[str]],
    word_dropout: tuple[np.random.Generator, float] | None = None,
) -> Batch:
    """The padded, augmented batch of ``examples[indices]``.

    Args:
        examples: every training example.
        tokens: their token ids ``[N, L]``.
        indices: the examples of this batch.
        augments: one per index.
        token_mirror: the id table that swaps ``left`` and ``right``.
        columns: columns of the network's goal map.
        classes: the goal colour and kind classes of the auxiliary heads.
        word_dropout: ``(rng, p)``: each word becomes ``<unk>`` with probability ``p``.
    """
    longest = max(len(examples[i].actions) for i in indices)
    _, c, h, w = examples[indices[0]].frames.shape
    b = len(indices)
    frames = np.zeros((b, longest, c, h, w), dtype=np.float32)
    targets = np.zeros((b, longest), dtype=np.int64)
    mask = np.zeros((b, longest), dtype=bool)
    colour = np.full(b, -1, dtype=np.int64)
    kind = np.full(b, -1, dtype=np.int64)
    column = np.full((b, longest), -1, dtype=np.int64)
    distance = np.full((b, longest), np.nan, dtype=np.float32)
    free = np.full((b, longest), np.nan, dtype=np.float32)
    batch_tokens = tokens[list(indices)].copy()
    goal_words = np.zeros(batch_tokens.shape, dtype=bool)
    colour_index = {name: k for k, name in enumerate(classes[0])}
    kind_index = {name: k for k, name in enumerate(classes[1])}
    for row, (i, augment) in enumerate(zip(indices, augments, strict=True)):
        ex = examples[i]
        n = len(ex.actions)
        frames[row, :n] = _pixels(ex.frames, augment)
        targets[row, :n] = [MIRRORED[a] for a in ex.actions] if augment.mirror else ex.actions
        mask[row, :n] = True
        if augment.mirror:
            batch_tokens[row] = token_mirror[batch_tokens[row]]
        if ex.truth is not None:
            steps = ex.truth.steps.mirrored() if augment.mirror else ex.truth.steps
            colour[row] = colour_index.get(ex.truth.colour, -1)
            kind[row] = kind_index.get(ex.truth.kind, -1)
            column[row, :n] = goal_columns(steps, columns)
            distance[row, :n] = np.minimum(steps.distance_m, DISTANCE_CAP_M) / DISTANCE_SCALE_M
            free[row, :n] = steps.free_m / FREE_SCALE_M
            if ex.truth.goal_spans:
                goal_words[row] = goal_word_mask(
                    ex.instruction, ex.truth.goal_spans, batch_tokens.shape[1]
                )
    if word_dropout is not None and word_dropout[1] > 0:
        rng, p = word_dropout
        drop = (rng.random(batch_tokens.shape) < p) & (batch_tokens > 1)
        batch_tokens[drop] = UNK_ID
    return Batch(
        torch.from_numpy(frames),
        torch.from_numpy(batch_tokens),
        torch.from_numpy(targets),
        torch.from_numpy(mask),
        torch.from_numpy(colour),
        torch.from_numpy(kind),
        torch.from_numpy(column),
        torch.from_numpy(distance),
        torch.from_numpy(free),
        torch.from_numpy(goal_words),
    )


class LossParts(NamedTuple):
    """The terms of one batch's loss (each a mean over what it is defined on)."""

    total: torch.Tensor
    action: torch.Tensor
    column: torch.Tensor
    words: torch.Tensor
    distance: torch.Tensor
    free: torch.Tensor


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    if not bool(mask.any()):
        return values.new_zeros(())
    return values[mask].mean()


def batch_loss(
    logits: torch.Tensor, aux: AuxOutputs, batch: Batch, aux_weight: float, words: bool
) -> LossParts:
    """The cross-entropy of the actions plus ``aux_weight`` times the auxiliary terms: the
    goal's column (negative log-likelihood), its colour and kind from the words and the goal
    query's weight on the words that name it (only when the network reads ``words``), its
    distance and the free ground ahead (smooth L1)."""
    f = torch.nn.functional
    action = f.cross_entropy(logits.flatten(0, 1), batch.targets.flatten(), reduction="none")
    action = _masked_mean(action, batch.mask.flatten())
    known = batch.mask & (batch.column >= 0)
    column = f.nll_loss(
        aux.goal_column.flatten(0, 1), batch.column.clamp(min=0).flatten(), reduction="none"
    )
    column = _masked_mean(column, known.flatten())
    word_terms = logits.new_zeros(())
    if words:
        for head, target in ((aux.goal_colour, batch.colour), (aux.goal_kind, batch.kind)):
            if bool((target >= 0).any()) and head.shape[1] > 1:
                word_terms = word_terms + f.cross_entropy(head, target, ignore_index=-1)
        named = batch.goal_words.any(dim=1)
        if bool(named.any()) and aux.goal_attention.shape == batch.goal_words.shape:
            on_goal = (aux.goal_attention * batch.goal_words).sum(dim=1)
            word_terms = word_terms - torch.log(on_goal[named] + 1e-6).mean()
    distance = f.smooth_l1_loss(
        aux.goal_distance, torch.nan_to_num(batch.distance), reduction="none"
    )
    distance = _masked_mean(distance, batch.mask & ~torch.isnan(batch.distance))
    free = f.smooth_l1_loss(aux.free_ahead, torch.nan_to_num(batch.free), reduction="none")
    free = _masked_mean(free, batch.mask & ~torch.isnan(batch.free))
    total = action + aux_weight * (column + 0.5 * word_terms + distance + free)
    return LossParts(total, action, column, word_terms, distance, free)
