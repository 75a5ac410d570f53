"""The compact policy's network (torch).

A frame and the instruction go in, action logits come out, a GRU carries the episode:

- **words**: embeddings and a 1-d convolution give each word its context; a learnt *goal
  query* attends over the words (the phrase that names the goal), and at every step the
  recurrent state attends over them again (where in the route the robot is);
- **image**: four small convolutions give a 9x16 feature map (for a 128x72 frame), modulated
  (FiLM) by the goal phrase; a 1x1 convolution scores every cell as "the named goal is here",
  and with one more "not in view" score, a softmax over the cells tells where the goal is;
- **memory**: a GRU cell over the image summary, where the goal is, what lies there, the word
  context of this step and the goal phrase.

Training-only heads (`AuxOutputs`) read the same features: which landmark the words name
(its colour and kind, from the goal phrase alone), where the named landmark is in the frame
(its column or "not in view", from the goal map), how far it is and how much free ground lies
straight ahead (from the state). They are dropped at export; the step graph stays
``(frame, tokens, hidden) -> (logits, hidden_out)``.

Without language (``language=False``, the ``compact-nolang`` ablation) the same network is
built with no text at all: the goal phrase and the word context are learnt constants, so
nothing of the instruction can reach the answer, and the step graph takes no ``tokens``.
"""

from __future__ import annotations

from typing import NamedTuple

try:
    import torch
    from torch import nn
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("agrivln.train needs PyTorch: pip install 'agrivln[train]'") from exc

from agrivln.actions import AGENT_ACTIONS

TEXT_SIZE = 64
"""Size of a word's context vector, of the goal phrase and of a step's word context."""
MAP_CHANNELS = 48
"""Channels of the image feature map."""


class AuxOutputs(NamedTuple):
    """The training-only predictions of one batch (``B`` episodes, ``T`` steps).

    Attributes:
        goal_colour: ``[B, colours]`` logits of the named goal's colour (from the words).
        goal_kind: ``[B, kinds]`` logits of its kind (from the words).
        goal_column: ``[B, T, columns + 1]`` log-probabilities of the goal's column in the
            frame, the last one "not in view".
        goal_distance: ``[B, T]`` predicted distance to the goal landmark (scaled, see
            `agrivln.train._data.DISTANCE_SCALE_M`).
        free_ahead: ``[B, T]`` predicted free ground straight ahead (scaled).
        goal_attention: ``[B, L]`` the goal query's weights over the words (zeros without
            language).
    """

    goal_colour: torch.Tensor
    goal_kind: torch.Tensor
    goal_column: torch.Tensor
    goal_distance: torch.Tensor
    free_ahead: torch.Tensor
    goal_attention: torch.Tensor


def _masked_softmax(scores: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Softmax over ``dim`` where ``mask`` holds; all zeros where nothing does."""
    scores = scores.masked_fill(~mask, -1e4)
    weights = torch.softmax(scores, dim=dim)
    return weights * mask.to(weights.dtype)


class CompactNet(nn.Module):
    """frame + instruction + state -> action logits + new state (and training-only heads).

    Args:
        vocab_size: words in the vocabulary (``<pad>`` is id 0).
        width: input frame width.
        height: input frame height.
        hidden_size: the recurrent state's size.
        language: read the instruction; ``False`` builds the language-free ablation.
        colours: goal colour classes of the auxiliary head (0: none).
        kinds: goal kind classes of the auxiliary head (0: none).
        embed_size: word embedding size.
    """

    def __init__(
        self,
        vocab_size: int,
        width: int = 128,
        height: int = 72,
        hidden_size: int = 128,
        language: bool = True,
        colours: int = 0,
        kinds: int = 0,
        embed_size: int = 48,
    ) -> None:
        super().__init__()
        self.hidden_size = hidden_size
        self.language = language
        t = TEXT_SIZE
        if language:
            self.embed = nn.Embedding(vocab_size, embed_size, padding_idx=0)
            self.word_conv = nn.Conv1d(embed_size, t, 5, padding=2)
            self.goal_query = nn.Linear(t, 1)
            self.step_query = nn.Linear(hidden_size, t)
        else:
            self.goal_const = nn.Parameter(torch.zeros(t))
            self.context_const = nn.Parameter(torch.zeros(t))
        c = MAP_CHANNELS
        self.conv = nn.Sequential(
            nn.Conv2d(3, 24, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(24, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, c, 3, stride=2, padding=1),
            nn.ReLU(),
        )
        self.film = nn.Linear(t, 2 * c)
        self.conv_goal = nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.ReLU())
        self.goal_score = nn.Conv2d(c, 1, 1)
        self.absent_score = nn.Linear(c, 1)
        with torch.no_grad():
            fmap = self.conv(torch.zeros(1, 3, height, width))
        self.map_rows, self.map_columns = int(fmap.shape[2]), int(fmap.shape[3])
        self.reduce = nn.Conv2d(c, 8, 1)
        self.image_fc = nn.Linear(8 * self.map_rows * self.map_columns + c, 128)
        self.cell = nn.GRUCell(128 + (self.map_columns + 1) + c + 2 * t, hidden_size)
        self.head = nn.Linear(hidden_size, len(AGENT_ACTIONS))
        self.aux_colour = nn.Linear(t, max(colours, 1))
        self.aux_kind = nn.Linear(t, max(kinds, 1))
        self.aux_scalars = nn.Linear(hidden_size, 2)

    # -- words ---------------------------------------------------------------------------

    def encode_words(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B, L]`` left-padded ids -> word contexts ``[B, L, t]`` and the mask ``[B, L]``."""
        x = torch.relu(self.word_conv(self.embed(tokens).transpose(1, 2))).transpose(1, 2)
        return x, tokens > 0

    def goal_phrase(
        self, words: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The goal query's attention over the words: the phrase ``[B, t]`` and the weights
        ``[B, L]``."""
        weights = _masked_softmax(self.goal_query(words).squeeze(-1), mask, dim=1)
        return torch.einsum("bl,blt->bt", weights, words), weights

    def step_context(
        self, words: torch.Tensor, mask: torch.Tensor, hidden: torch.Tensor
    ) -> torch.Tensor:
        """The recurrent state's attention over the words: ``[B, t]``."""
        query = self.step_query(hidden)
        scores = torch.einsum("blt,bt->bl", words, query) / TEXT_SIZE**0.5
        return torch.einsum("bl,blt->bt", _masked_softmax(scores, mask, dim=1), words)

    # -- image ---------------------------------------------------------------------------

    def encode_frames(
        self, frames: torch.Tensor, goal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``[N, 3, H, W]`` in [0, 1] and the goal phrase ``[N, t]`` -> per-frame features
        ``[N, F]`` (image summary, goal-column distribution, what lies at the goal) and the
        goal-column log-probabilities ``[N, columns + 1]``."""
        x = self.conv(frames)
        gamma, beta = self.film(goal).chunk(2, dim=-1)
        x = x * (1 + gamma[:, :, None, None]) + beta[:, :, None, None]
        x = self.conv_goal(x)
        n = x.shape[0]
        pooled_mean = x.mean(dim=(2, 3))
        cells = self.goal_score(x).flatten(1)  # [N, rows * columns]
        scores = torch.cat([cells, self.absent_score(pooled_mean)], dim=1)
        probs = torch.softmax(scores, dim=1)
        cell_probs = probs[:, :-1]
        columns = cell_probs.view(n, self.map_rows, self.map_columns).sum(dim=1)
        column_probs = torch.cat([columns, probs[:, -1:]], dim=1)
        at_goal = torch.einsum("np,nkp->nk", cell_probs, x.flatten(2))
        layout = torch.relu(self.reduce(x)).flatten(1)
        summary = torch.relu(self.image_fc(torch.cat([layout, pooled_mean], dim=1)))
        features = torch.cat([summary, column_probs, at_goal], dim=1)
        return features, torch.log(column_probs + 1e-6)

    # -- one step and whole episodes -------------------------------------------------------

    def _text(
        self, tokens: torch.Tensor | None, batch: int
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor, torch.Tensor | None]:
        """Word contexts, mask, goal phrase and its weights (constants without language)."""
        if not self.language or tokens is None:
            return None, None, self.goal_const.expand(batch, -1), None
        words, mask = self.encode_words(tokens)
        goal, weights = self.goal_phrase(words, mask)
        return words, mask, goal, weights

    def _context(
        self, words: torch.Tensor | None, mask: torch.Tensor | None, hidden: torch.Tensor
    ) -> torch.Tensor:
        if words is None or mask is None:
            return self.context_const.expand(hidden.shape[0], -1)
        return self.step_context(words, mask, hidden)

    def step(
        self, frame: torch.Tensor, tokens: torch.Tensor | None, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One decision: ``(logits [B, 4], new hidden [B, D])`` (the exported graph)."""
        words, mask, goal, _ = self._text(tokens, frame.shape[0])
        features, _ = self.encode_frames(frame, goal)
        context = self._context(words, mask, hidden)
        new = self.cell(torch.cat([features, context, goal], dim=-1), hidden)
        return self.head(new), new

    def rollout(
        self, frames: torch.Tensor, tokens: torch.Tensor | None
    ) -> tuple[torch.Tensor, AuxOutputs]:
        """A whole batch of episodes: ``[B, T, 3, H, W]``, ``[B, L]`` -> logits ``[B, T, 4]``
        and the auxiliary predictions. Equal to [`step`][] at every time from a zero state."""
        b, t = frames.shape[:2]
        words, mask, goal, weights = self._text(tokens, b)
        features, column_logp = self.encode_frames(
            frames.flatten(0, 1), goal.repeat_interleave(t, dim=0)
        )
        features = features.view(b, t, -1)
        hidden = frames.new_zeros(b, self.hidden_size)
        states = []
        for i in range(t):
            context = self._context(words, mask, hidden)
            hidden = self.cell(torch.cat([features[:, i], context, goal], dim=-1), hidden)
            states.append(hidden)
        state = torch.stack(states, dim=1)
        scalars = self.aux_scalars(state)
        aux = AuxOutputs(
            self.aux_colour(goal),
            self.aux_kind(goal),
            column_logp.view(b, t, -1),
            scalars[..., 0],
            scalars[..., 1],
            weights if weights is not None else frames.new_zeros(b, 1),
        )
        return self.head(state), aux

    def forward(self, frames: torch.Tensor, tokens: torch.Tensor | None) -> torch.Tensor:
        """Logits ``[B, T, 4]`` of whole episodes (see `rollout`)."""
        return self.rollout(frames, tokens)[0]


class StepGraph(nn.Module):
    """The module exported to ONNX: [`CompactNet.step`][] with named inputs."""

    def __init__(self, net: CompactNet) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, frame: torch.Tensor, tokens: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(frame, tokens, hidden) -> (logits, hidden_out)``."""
        return self.net.step(frame, tokens, hidden)


class NoLanguageStepGraph(nn.Module):
    """The exported module of a language-free network: ``(frame, hidden)`` only."""

    def __init__(self, net: CompactNet) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, frame: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(frame, hidden) -> (logits, hidden_out)``."""
        return self.net.step(frame, None, hidden)


def parameter_bytes(net: nn.Module) -> int:
    """Bytes of the exported weights as float32 (the training-only heads excluded)."""
    aux = {"aux_colour", "aux_kind", "aux_scalars"}
    return 4 * sum(p.numel() for name, p in net.named_parameters() if name.split(".")[0] not in aux)
