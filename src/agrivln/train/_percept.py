"""The modular compact agent's network and its training (needs ``agrivln[train]``).

The network perceives and grounds; a short controller in the agent acts on what it outputs
(`agrivln.agents._modular`). Two parts, trained apart, exported as one ONNX graph:

- **words** (`TextPart`): word embeddings, a 1-d convolution for each word's context, and a
  learnt query that attends over the words to the phrase naming the goal; from that phrase, a
  distribution over the landmark kinds and one over the colours (what the words name).
  Trained on the world's instructions with the goal's kind and colour as targets, the goal's
  own words (the world's ``words`` record) as the attention's target, and the same instructions
  with the goal renamed to each other landmark of the layout. Without language
  (``compact-nolang``) the two distributions are learnt constants: what the words usually name.
- **image** (`ImagePart`): four small convolutions to a ``7 x 12`` feature map (for a 96x54
  frame), pooled over rows into 12 columns; per column, which kind of landmark it shows (or
  none), which colour (or none) and how far the landmark's base is; from the whole map, the free
  FORWARD steps along five headings. Trained on frames rendered at many poses of many layouts
  and labelled from the world's geometry (`agrivln.train._labels`), mirrored and with colour
  and light jitter.

Grounding is a product, not learnt: a column's goal score is
``P(kind of words = kind in column) * P(colour of words = colour in column)`` over its largest
possible value (the words' likeliest kind and colour, surely in the column), so a renamed goal
selects other heads and nothing about a route's shape is learnt; without words, the score
finds the landmark of the kind and colour goals most often have.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from agrivln._atomic import atomic_path, write_atomic
from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.agents import CHECKPOINT_FORMAT, encode_instruction, frame_tensor, instruction_tokens
from agrivln.agents._modular import MODULAR_VERSION, OUTPUT_NAMES, ControllerSettings
from agrivln.train._labels import (
    COLOUR_NAMES,
    COLUMNS,
    FREE_LIMIT,
    KINDS,
    SECTOR_TURNS,
    pose_labels,
    sample_poses,
)
from agrivln.train._truth import goal_spans, goal_word_mask, renamed_goal
from agrivln.world import DEFAULT_CONSTANTS

WIDTH, HEIGHT = 96, 54
"""The network's input frame."""
RENDER_SIZE = (192, 108)
"""Frames are rendered at this size, JPEG-encoded and area-resized to the input as at run time."""
MAX_TOKENS = 112
"""Words of the instruction the graph reads (the world's instructions stay under 100)."""
_OPSET = 17


# -- the network -----------------------------------------------------------------------------


def _masked_softmax(scores: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    weights = torch.softmax(scores.masked_fill(~mask, -1e4), dim=1)
    return weights * mask.to(weights.dtype)


TURNS = (Action.LEFT_ROTATE, Action.RIGHT_ROTATE, Action.FORWARD)
"""The first-turn classes of the words part (the expert's first move): left, right, straight."""


class TextPart(nn.Module):
    """Instruction ids ``[B, L]`` -> kind logits ``[B, K]``, colour logits ``[B, C]``, the
    goal query's attention ``[B, L]`` and first-turn logits ``[B, 3]`` (constants without
    language)."""

    def __init__(self, vocab_size: int, language: bool = True, size: int = 64) -> None:
        super().__init__()
        self.language = language
        if language:
            self.embed = nn.Embedding(vocab_size, 32, padding_idx=0)
            self.conv = nn.Conv1d(32, size, 5, padding=2)
            self.query = nn.Linear(size, 1)
            self.kind = nn.Linear(size, len(KINDS))
            self.colour = nn.Linear(size, len(COLOUR_NAMES))
            self.turn_query = nn.Linear(size, 1)
            self.turn = nn.Linear(size, len(TURNS))
        else:
            self.kind_const = nn.Parameter(torch.zeros(len(KINDS)))
            self.colour_const = nn.Parameter(torch.zeros(len(COLOUR_NAMES)))
            self.turn_const = nn.Parameter(torch.zeros(len(TURNS)))

    def forward(
        self, tokens: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        if not self.language:
            b = tokens.shape[0]
            return (
                self.kind_const.expand(b, -1),
                self.colour_const.expand(b, -1),
                tokens.new_zeros(tokens.shape, dtype=torch.float32),
                self.turn_const.expand(b, -1),
            )
        words = torch.relu(self.conv(self.embed(tokens).transpose(1, 2))).transpose(1, 2)
        mask = tokens > 0
        weights = _masked_softmax(self.query(words).squeeze(-1), mask)
        phrase = torch.einsum("bl,blt->bt", weights, words)
        turn_weights = _masked_softmax(self.turn_query(words).squeeze(-1), mask)
        turn = self.turn(torch.einsum("bl,blt->bt", turn_weights, words))
        return self.kind(phrase), self.colour(phrase), weights, turn


class ImagePart(nn.Module):
    """Frames ``[N, 3, H, W]`` in [0, 1] -> per column kind logits ``[N, W', K+1]``, colour
    logits ``[N, W', C+1]``, log(1 + distance) ``[N, W']``, and free-step logits ``[N, S]``."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(3, 24, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(24, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 48, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(48, 64, 3, padding=1),
            nn.ReLU(),
        )
        self.columns = nn.Sequential(nn.Conv1d(128, 64, 3, padding=1), nn.ReLU())
        self.kind = nn.Conv1d(64, len(KINDS) + 1, 1)
        self.colour = nn.Conv1d(64, len(COLOUR_NAMES) + 1, 1)
        self.distance = nn.Conv1d(64, 1, 1)
        self.reduce = nn.Conv2d(64, 8, 1)
        with torch.no_grad():
            rows, cols = self.conv(torch.zeros(1, 3, HEIGHT, WIDTH)).shape[2:]
        if cols != COLUMNS:
            raise ValueError(f"the feature map has {cols} columns, the labels {COLUMNS}")
        self.free = nn.Sequential(
            nn.Linear(8 * int(rows) * int(cols), 64), nn.ReLU(), nn.Linear(64, len(SECTOR_TURNS))
        )

    def forward(
        self, frames: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.conv(frames)
        pooled = torch.cat([x.amax(dim=2), x.mean(dim=2)], dim=1)
        c = self.columns(pooled)
        kind = self.kind(c).transpose(1, 2)
        colour = self.colour(c).transpose(1, 2)
        distance = self.distance(c).squeeze(1)
        free = self.free(torch.relu(self.reduce(x)).flatten(1))
        return kind, colour, distance, free


class PerceptNet(nn.Module):
    """The two parts, and the grounding product (see the module docstring)."""

    def __init__(self, vocab_size: int, language: bool = True) -> None:
        super().__init__()
        self.language = language
        self.text = TextPart(vocab_size, language)
        self.image = ImagePart()

    def forward(self, frame: torch.Tensor, tokens: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(goal [N, W'], distance_m [N, W'], free_steps [N, S], words_kind [N, K],
        words_colour [N, C], words_turn [N, 3])``: the exported outputs."""
        kind_logits, colour_logits, _, turn_logits = self.text(tokens)
        p_kind, p_colour = torch.softmax(kind_logits, -1), torch.softmax(colour_logits, -1)
        kind, colour, log_distance, free = self.image(frame)
        q_kind = torch.softmax(kind, -1)[..., : len(KINDS)]
        q_colour = torch.softmax(colour, -1)[..., : len(COLOUR_NAMES)]
        match = torch.einsum("nk,nwk->nw", p_kind, q_kind) * torch.einsum(
            "nc,nwc->nw", p_colour, q_colour
        )
        # over its largest possible value: 1 where a column surely shows the landmark the
        # words most likely name (without words: the kind and colour goals most often have)
        best = p_kind.amax(-1, keepdim=True) * p_colour.amax(-1, keepdim=True)
        goal = (match / best).clamp(0.0, 1.0)
        distance = torch.exp(log_distance.clamp(min=0.0)) - 1.0
        free_steps = FREE_LIMIT * torch.sigmoid(free)
        return goal, distance, free_steps, p_kind, p_colour, torch.softmax(turn_logits, -1)


class _LanguageGraph(nn.Module):
    def __init__(self, net: PerceptNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, frame: torch.Tensor, tokens: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net(frame, tokens)


class _NoLanguageGraph(nn.Module):
    def __init__(self, net: PerceptNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, frame: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net(frame, torch.zeros(frame.shape[0], 1, dtype=torch.int64))


OUTPUTS = OUTPUT_NAMES
"""The exported graph's outputs, in order (`agrivln.agents._modular` reads them by name)."""


def export_percept(
    net: PerceptNet,
    path: Path,
    *,
    vocab: Sequence[str],
    trained: Mapping[str, Any],
    name: str,
    controller: ControllerSettings,
) -> Path:
    """Write ``path`` (``.onnx``) and its metadata (``.json``, version `MODULAR_VERSION`)."""
    path = Path(path).with_suffix(".onnx")
    path.parent.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    frame = torch.zeros(1, 3, HEIGHT, WIDTH)
    graph: nn.Module
    inputs: tuple[torch.Tensor, ...]
    if net.language:
        graph, inputs = _LanguageGraph(net), (frame, torch.zeros(1, MAX_TOKENS, dtype=torch.int64))
        names = ["frame", "tokens"]
    else:
        graph, inputs, names = _NoLanguageGraph(net), (frame,), ["frame"]
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            graph, inputs, str(tmp), input_names=names, output_names=list(OUTPUTS),
            opset_version=_OPSET, dynamo=False,
        )  # fmt: skip
    metadata = {
        "format": CHECKPOINT_FORMAT,
        "version": MODULAR_VERSION,
        "name": name,
        "input": {"width": WIDTH, "height": HEIGHT, "max_tokens": MAX_TOKENS},
        "language": net.language,
        "actions": [a.value for a in AGENT_ACTIONS],
        "columns": COLUMNS,
        "hfov_deg": DEFAULT_CONSTANTS.camera_hfov_deg,
        "sector_turns": list(SECTOR_TURNS),
        "free_limit": FREE_LIMIT,
        "kinds": list(KINDS),
        "colours": list(COLOUR_NAMES),
        "controller": controller.to_record(),
        "onnx_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "trained": dict(trained),
        "vocab": list(vocab) if net.language else list(vocab[:2]),
    }
    write_atomic(path.with_suffix(".json"), json.dumps(metadata, indent=1) + "\n")
    return path


# -- the data --------------------------------------------------------------------------------


@dataclass
class FrameSet:
    """Rendered, labelled frames: ``frames`` uint8 ``[N, 3, H, W]``, ``kind``/``colour``
    int64 ``[N, W']``, ``distance`` float32 ``[N, W']`` (NaN: none), ``free`` int64 ``[N, S]``."""

    frames: np.ndarray
    kind: np.ndarray
    colour: np.ndarray
    distance: np.ndarray
    free: np.ndarray

    def save(self, path: Path) -> None:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **self.__dict__)

    @classmethod
    def load(cls, path: Path) -> FrameSet:
        with np.load(path) as z:
            return cls(*(z[k] for k in ("frames", "kind", "colour", "distance", "free")))

    @classmethod
    def join(cls, parts: Sequence[FrameSet]) -> FrameSet:
        return cls(
            *(np.concatenate([getattr(p, k) for p in parts]) for k in cls.__dataclass_fields__)
        )


@functools.lru_cache(maxsize=16)
def layouts_of(seed: int, layouts: int) -> list[list[Any]]:
    """The plans of ``layouts`` layouts (two goals each) of a dataset generated with ``seed``,
    grouped by layout (no rendering)."""
    from agrivln.world import plan_dataset

    groups: dict[str, list[Any]] = {}
    for plan in plan_dataset(2 * layouts, seed=seed, goals_per_layout=2):
        groups.setdefault(plan.layout_id, []).append(plan)
    return list(groups.values())


def render_frames(seed: int, layouts: int, per_layout: int, log: Any = None) -> FrameSet:
    """Frames at about ``per_layout`` sampled poses (`sample_poses`) of each of ``layouts``
    layouts of ``seed``, rendered as the world renders, labelled from its geometry."""
    from agrivln.world import SceneRenderer
    from agrivln.world._sight import Sight

    frames, kinds, colours, distances, frees = [], [], [], [], []
    for i, group in enumerate(layouts_of(seed, layouts)):
        layout = group[0].layout
        rng = np.random.default_rng([seed, i, 5])
        sight = Sight(layout)
        poses = sample_poses(layout, [p.route for p in group], rng, per_layout)
        with SceneRenderer(layout, RENDER_SIZE) as renderer:
            for pose in poses:
                image = frame_tensor(renderer.jpeg(*pose), WIDTH, HEIGHT)
                frames.append(np.round(image * 255).astype(np.uint8))
                labels = pose_labels(layout, sight, pose)
                kinds.append(labels.kind)
                colours.append(labels.colour)
                distances.append(labels.distance_m)
                frees.append(labels.free)
        if log is not None:
            log(f"seed {seed}: layout {i + 1}/{layouts} rendered ({len(frames)} frames)")
    return FrameSet(
        np.stack(frames), np.stack(kinds), np.stack(colours), np.stack(distances), np.stack(frees)
    )


@dataclass
class TextSet:
    """Instructions as ids ``[N, L]``, the kind and colour they name ``[N]``, which
    positions hold the goal's words ``[N, L]``, and the first turn (`TURNS`) ``[N]``."""

    tokens: np.ndarray
    kind: np.ndarray
    colour: np.ndarray
    mask: np.ndarray
    turn: np.ndarray


TextExample = tuple[str, str, str, tuple[tuple[int, int], ...], int]
"""``(instruction, kind, colour, goal spans, first turn)``."""


def first_turn(actions: Sequence[Action]) -> int:
    """The class in `TURNS` of a route's first move (waits skipped)."""
    for action in actions:
        if action in TURNS:
            return TURNS.index(action)
    return TURNS.index(Action.FORWARD)


def text_examples(groups: Sequence[Sequence[Any]]) -> list[TextExample]:
    """The words example of every plan, and of its instruction with the goal renamed to each
    other landmark of the layout (then that landmark is the target; the route words, and so
    the first turn, stay the plan's)."""
    out: list[TextExample] = []
    for group in groups:
        for plan in group:
            world = plan.world()
            text = plan.instruction.text
            goal = plan.layout.landmark(world["goal_landmark_id"])
            turn = first_turn(plan.route.actions)
            out.append((text, goal.kind, goal.colour, goal_spans(world), turn))
            for other in plan.layout.landmarks:
                if other.id == goal.id or goal.name not in text:
                    continue
                renamed, spans = renamed_goal(text, goal.name, other.name)
                out.append((renamed, other.kind, other.colour, spans, turn))
    return out


def build_vocab(texts: Sequence[str]) -> list[str]:
    """``<pad>``, ``<unk>``, then every word of ``texts`` and of every landmark name, sorted."""
    from agrivln.world._objects import landmark_name

    words = {w for t in texts for w in instruction_tokens(t)}
    for kind in KINDS:
        for colour in COLOUR_NAMES:
            words.update(instruction_tokens(landmark_name(kind, colour)))
    return ["<pad>", "<unk>", *sorted(words)]


def encode_texts(examples: Sequence[TextExample], vocab: Sequence[str]) -> TextSet:
    """The examples as arrays for the words part."""
    index = {w: i for i, w in enumerate(vocab)}
    tokens = np.stack([encode_instruction(e[0], index, MAX_TOKENS) for e in examples])
    kind = np.array([KINDS.index(e[1]) for e in examples], np.int64)
    colour = np.array([COLOUR_NAMES.index(e[2]) for e in examples], np.int64)
    mask = np.stack([goal_word_mask(e[0], e[3], MAX_TOKENS) for e in examples])
    turn = np.array([e[4] for e in examples], np.int64)
    return TextSet(tokens, kind, colour, mask, turn)


# -- training ----------------------------------------------------------------------------------


def train_text(part: TextPart, data: TextSet, epochs: int, seed: int, log: Any = None) -> float:
    """Fit the words part; returns its last epoch's accuracy of the whole name (kind and colour)."""
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(part.parameters(), lr=3e-3)
    tokens = torch.from_numpy(data.tokens)
    if not part.language:
        tokens = torch.zeros_like(tokens)
    kind, colour = torch.from_numpy(data.kind), torch.from_numpy(data.colour)
    mask, turn = torch.from_numpy(data.mask), torch.from_numpy(data.turn)
    n, accuracy = len(tokens), 0.0
    for epoch in range(epochs):
        order = torch.randperm(n, generator=gen)
        right = 0
        for start in range(0, n, 64):
            idx = order[start : start + 64]
            k, c, weights, t = part(tokens[idx])
            loss = (
                nn.functional.cross_entropy(k, kind[idx])
                + nn.functional.cross_entropy(c, colour[idx])
                + nn.functional.cross_entropy(t, turn[idx])
            )
            if part.language:
                m = mask[idx]
                has = m.any(dim=1)
                if has.any():
                    on_goal = (weights[has] * m[has].float()).sum(dim=1)
                    loss = loss - 0.5 * torch.log(on_goal + 1e-4).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            right += int(((k.argmax(-1) == kind[idx]) & (c.argmax(-1) == colour[idx])).sum())
        accuracy = right / n
        if log is not None:
            log(f"words epoch {epoch + 1}/{epochs}: name accuracy {accuracy:.3f}")
    return accuracy


def _augment(frames: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Colour and light jitter: brightness, contrast, a small per-channel gain, pixel noise."""
    n = frames.shape[0]
    bright = torch.empty(n, 1, 1, 1).uniform_(0.7, 1.3, generator=gen)
    gain = torch.empty(n, 3, 1, 1).uniform_(0.92, 1.08, generator=gen)
    mean = frames.mean(dim=(1, 2, 3), keepdim=True)
    contrast = torch.empty(n, 1, 1, 1).uniform_(0.8, 1.2, generator=gen)
    out = (frames - mean) * contrast + mean
    out = out * bright * gain + 0.02 * torch.randn(frames.shape, generator=gen)
    return out.clamp(0.0, 1.0)


def image_loss(
    part: ImagePart, frames: torch.Tensor, kind: torch.Tensor, colour: torch.Tensor,
    distance: torch.Tensor, free: torch.Tensor,
) -> tuple[torch.Tensor, dict[str, float]]:  # fmt: skip
    """The image part's loss on one batch, and its parts."""
    k, c, log_d, f = part(frames)
    none_weight = torch.ones(len(KINDS) + 1)
    none_weight[-1] = 0.4
    colour_weight = torch.ones(len(COLOUR_NAMES) + 1)
    colour_weight[-1] = 0.4
    l_kind = nn.functional.cross_entropy(k.flatten(0, 1), kind.flatten(), weight=none_weight)
    l_colour = nn.functional.cross_entropy(c.flatten(0, 1), colour.flatten(), weight=colour_weight)
    has = ~torch.isnan(distance)
    l_dist = (log_d[has] - torch.log1p(distance[has])).abs().mean() if has.any() else k.sum() * 0
    l_free = nn.functional.binary_cross_entropy_with_logits(f, free.float() / FREE_LIMIT)
    total = l_kind + l_colour + l_dist + 2.0 * l_free
    parts = {"kind": l_kind.item(), "colour": l_colour.item(), "distance": l_dist.item(),
             "free": l_free.item()}  # fmt: skip
    return total, parts


def _mirror(frames: torch.Tensor, *labels: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Frames mirrored left-right, with their column labels and free sectors reversed."""
    return (frames.flip(-1), *(label.flip(-1) for label in labels))


def image_scores(part: ImagePart, data: FrameSet) -> dict[str, float]:
    """How well the image part reads ``data``: per-column accuracy of (kind, colour) on columns
    that show a landmark, of "none" on the others, the median distance error where it shows
    one, and the share of sectors whose blocked/free call (fewer than one free step) is right."""
    part.eval()
    shown, right_shown, none, right_none, free_right, free_n = 0, 0, 0, 0, 0, 0
    errors: list[float] = []
    with torch.no_grad():
        for start in range(0, len(data.frames), 256):
            sl = slice(start, start + 256)
            frames = torch.from_numpy(data.frames[sl]).float() / 255
            k, c, log_d, f = part(frames)
            kind, colour = torch.from_numpy(data.kind[sl]), torch.from_numpy(data.colour[sl])
            is_shown = kind < len(KINDS)
            ok = (k.argmax(-1) == kind) & (c.argmax(-1) == colour)
            shown += int(is_shown.sum())
            right_shown += int((ok & is_shown).sum())
            none += int((~is_shown).sum())
            right_none += int((ok & ~is_shown).sum())
            d = torch.from_numpy(data.distance[sl])
            has = ~torch.isnan(d)
            errors += (torch.expm1(log_d.clamp(min=0))[has] - d[has]).abs().tolist()
            free = torch.from_numpy(data.free[sl])
            predicted = FREE_LIMIT * torch.sigmoid(f)
            free_right += int(((predicted >= 1.0) == (free >= 1)).sum())
            free_n += free.numel()
    part.train()
    return {
        "landmark_columns": right_shown / max(shown, 1),
        "empty_columns": right_none / max(none, 1),
        "distance_error_m": float(np.median(errors)) if errors else math.nan,
        "blocked_calls": free_right / max(free_n, 1),
    }


def train_image(
    part: ImagePart, train: FrameSet, val: FrameSet | None, epochs: int, seed: int,
    log: Any = None,
) -> list[dict[str, float]]:  # fmt: skip
    """Fit the image part; every epoch scored on ``val``; the best epoch's weights are kept
    (by landmark-column accuracy plus blocked calls)."""
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(part.parameters(), lr=2e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(1, epochs))
    n = len(train.frames)
    curve: list[dict[str, float]] = []
    best, best_state = -1.0, None
    for epoch in range(epochs):
        started = time.perf_counter()
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for start in range(0, n, 64):
            idx = order[start : start + 64].numpy()
            frames = torch.from_numpy(train.frames[idx]).float() / 255
            labels = [torch.from_numpy(a[idx]) for a in (train.kind, train.colour,
                                                          train.distance, train.free)]  # fmt: skip
            if torch.rand(1, generator=gen).item() < 0.5:
                frames, *labels = _mirror(frames, *labels)
            frames = _augment(frames, gen)
            loss, _ = image_loss(part, frames, *labels)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        schedule.step()
        record = {"epoch": epoch + 1, "loss": total / n, "seconds": time.perf_counter() - started}
        if val is not None:
            record.update(image_scores(part, val))
            score = record["landmark_columns"] + record["blocked_calls"]
            if score > best:
                best = score
                best_state = {k: v.clone() for k, v in part.state_dict().items()}
                record["kept"] = 1.0
        curve.append(record)
        if log is not None:
            log("image epoch " + json.dumps({k: round(v, 4) for k, v in record.items()}))
    if best_state is not None:
        part.load_state_dict(best_state)
    return curve


# -- the whole recipe --------------------------------------------------------------------------


def _frames(folder: Path, seed: int, layouts: int, per_layout: int, log: Any) -> FrameSet:
    """The frames of one seed, rendered once into ``folder`` (a later call reads them)."""
    path = folder / f"frames-seed{seed}-{layouts}x{per_layout}.npz"
    if path.is_file():
        return FrameSet.load(path)
    frames = render_frames(seed, layouts, per_layout, log)
    frames.save(path)
    return frames


def _texts(folder: Path, seed: int, layouts: int) -> list[TextExample]:
    """The words examples of one seed's layouts, worked out once into ``folder``."""
    path = folder / f"texts-seed{seed}-{layouts}.json"
    if path.is_file():
        return [(t, k, c, tuple((a, b) for a, b in spans), turn)
                for t, k, c, spans, turn in json.loads(path.read_text())]  # fmt: skip
    examples = text_examples(layouts_of(seed, layouts))
    write_atomic(path, json.dumps(examples) + "\n")
    return examples


def run_recipe(
    out: Path, data: Path, train_seeds: Sequence[int], val_seed: int, layouts: int,
    per_layout: int, val_layouts: int, epochs: int, text_epochs: int, seed: int = 0,
    controller: ControllerSettings | None = None, log: Any = print,
) -> dict[str, Path]:  # fmt: skip
    """Render and label the frames, fit the image part once and the words part twice (with the
    instruction, and blank for the language-free ablation), export ``compact-v2`` and
    ``compact-nolang`` into ``out``. Deterministic for its arguments (one thread)."""
    from agrivln.world import HELD_OUT_SEEDS

    held_out = set(HELD_OUT_SEEDS.values()) & {*train_seeds, val_seed}
    if held_out:
        raise ValueError(f"seed(s) {sorted(held_out)} are held out for the grounding benchmark")
    torch.set_num_threads(1)
    started = time.perf_counter()
    data.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    train = FrameSet.join([_frames(data, s, layouts, per_layout, log) for s in train_seeds])
    val = _frames(data, val_seed, val_layouts, per_layout, log)
    rendered = time.perf_counter() - started
    log(f"{len(train.frames)} training frames, {len(val.frames)} validation frames")
    examples = [e for s in train_seeds for e in _texts(data, s, layouts)]
    vocab = build_vocab([t for t, *_ in examples])
    texts = encode_texts(examples, vocab)
    torch.manual_seed(seed)
    image = ImagePart()
    curve = train_image(image, train, val, epochs, seed, log)
    with atomic_path(out / "image-part.pt") as tmp:
        torch.save(image.state_dict(), tmp)
    val_texts = encode_texts(_texts(data, val_seed, val_layouts), vocab)
    paths = {}
    for name, language in (("compact-v2", True), ("compact-nolang", False)):
        torch.manual_seed(seed)
        net = PerceptNet(len(vocab), language)
        net.image.load_state_dict(image.state_dict())
        accuracy = train_text(net.text, texts, text_epochs, seed, log)
        val_accuracy = _text_accuracy(net.text, val_texts)
        trained = {
            "recipe": "modular: image part on world-labelled frames, words part on instructions",
            "dataset_seeds": list(train_seeds), "val_seeds": [val_seed],
            "layouts_per_seed": layouts,
            "poses_per_layout": per_layout, "frames": len(train.frames),
            "epochs": epochs, "text_epochs": text_epochs, "seed": seed,
            "text_examples": len(examples), "name_accuracy": round(accuracy, 4),
            "val_name_accuracy": round(val_accuracy, 4),
            "image_curve": [{k: round(v, 4) for k, v in r.items()} for r in curve],
            "render_seconds": round(rendered, 1),
            "seconds": round(time.perf_counter() - started, 1),
        }  # fmt: skip
        paths[name] = export_percept(
            net, out / f"{name}.onnx", vocab=vocab, trained=trained, name=name,
            controller=controller or ControllerSettings(),
        )  # fmt: skip
        log(f"{name}: words name accuracy {accuracy:.3f} (validation {val_accuracy:.3f})")
    return paths


def _text_accuracy(part: TextPart, data: TextSet) -> float:
    part.eval()
    with torch.no_grad():
        tokens = torch.from_numpy(data.tokens)
        if not part.language:
            tokens = torch.zeros_like(tokens)
        k, c, _, _ = part(tokens)
        ok = (k.argmax(-1) == torch.from_numpy(data.kind)) & (
            c.argmax(-1) == torch.from_numpy(data.colour)
        )
    part.train()
    return float(ok.float().mean())


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m agrivln.train._percept``: `run_recipe` from the command line."""
    import argparse

    from agrivln.world import HELD_OUT_SEEDS

    parser = argparse.ArgumentParser(description="Train the modular compact-v2 and compact-nolang.")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True, help="Folder of the rendered frames.")
    parser.add_argument("--train-seeds", default="111,121,131,141")
    parser.add_argument("--val-seed", type=int, default=112)
    parser.add_argument("--layouts", type=int, default=40, help="Layouts per training seed.")
    parser.add_argument("--poses", type=int, default=50, help="Poses rendered per layout.")
    parser.add_argument("--val-layouts", type=int, default=10)
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--text-epochs", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        seeds = [int(s) for s in args.train_seeds.split(",") if s]
    except ValueError:
        parser.error(f"--train-seeds {args.train_seeds!r}: give whole numbers, e.g. 111,121")
    held_out = sorted(set(HELD_OUT_SEEDS.values()) & {*seeds, args.val_seed})
    if held_out:
        parser.error(f"seed(s) {held_out} are the grounding benchmark's held-out seeds: train "
                     "and choose on others")  # fmt: skip
    run_recipe(
        args.out, args.data, seeds, args.val_seed, args.layouts, args.poses, args.val_layouts,
        args.epochs, args.text_epochs, args.seed, log=lambda m: print(m, flush=True),
    )  # fmt: skip


if __name__ == "__main__":
    main()
