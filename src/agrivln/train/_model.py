"""The compact policy's network (torch): a CNN over the frame, a convolution over the
instruction's words, FiLM conditioning of the image features on the text, a GRU cell over the
episode's steps."""

from __future__ import annotations

try:
    import torch
    from torch import nn
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("agrivln.train needs PyTorch: pip install 'agrivln[train]'") from exc

from agrivln.actions import AGENT_ACTIONS


class CompactNet(nn.Module):
    """frame + instruction + state -> action logits + new state.

    Args:
        vocab_size: words in the vocabulary (``<pad>`` is id 0).
        width: input frame width.
        height: input frame height.
        hidden_size: the recurrent state's size.
        embed_size: word embedding size.
        text_size: the instruction encoding's size.
    """

    def __init__(
        self,
        vocab_size: int,
        width: int = 96,
        height: int = 54,
        hidden_size: int = 128,
        embed_size: int = 32,
        text_size: int = 64,
    ) -> None:
        super().__init__()
        self.hidden_size = hidden_size
        self.embed = nn.Embedding(vocab_size, embed_size, padding_idx=0)
        # Word n-grams (up to 5 words: "the red barrel", "turn left first") max-pooled.
        self.text_conv = nn.Conv1d(embed_size, text_size, 5, padding=2)
        self.conv_a = nn.Sequential(
            nn.Conv2d(3, 32, 4, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1),
            nn.ReLU(),
        )
        self.film = nn.Linear(text_size, 64)
        self.conv_b = nn.Sequential(nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU())
        with torch.no_grad():
            n = self.conv_b(self.conv_a(torch.zeros(1, 3, height, width))).numel()
        self.image_fc = nn.Linear(n, 128)
        self.cell = nn.GRUCell(128 + text_size, hidden_size)
        self.head = nn.Linear(hidden_size, len(AGENT_ACTIONS))

    def encode_text(self, tokens: torch.Tensor) -> torch.Tensor:
        """``[B, L]`` left-padded word ids -> ``[B, text_size]`` (padding is masked out)."""
        x = torch.relu(self.text_conv(self.embed(tokens).transpose(1, 2)))
        mask = (tokens > 0).unsqueeze(1)
        return torch.where(mask, x, torch.zeros_like(x)).amax(dim=2)

    def encode_frames(self, frames: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """``[N, 3, H, W]`` in [0, 1] and ``[N, text_size]`` -> ``[N, 128]`` features."""
        x = self.conv_a(frames)
        gamma, beta = self.film(text).chunk(2, dim=-1)
        x = x * (1 + gamma[:, :, None, None]) + beta[:, :, None, None]
        x = self.conv_b(x)
        return torch.relu(self.image_fc(x.flatten(1)))

    def step(
        self, frame: torch.Tensor, tokens: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One decision: ``(logits [B, 4], new hidden [B, D])`` (the exported graph)."""
        text = self.encode_text(tokens)
        features = self.encode_frames(frame, text)
        new = self.cell(torch.cat([features, text], dim=-1), hidden)
        return self.head(new), new

    def forward(self, frames: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """A whole batch of episodes: ``[B, T, 3, H, W]``, ``[B, L]`` -> logits ``[B, T, 4]``.

        Equal to calling [`step`][] at every time from a zero state.
        """
        b, t = frames.shape[:2]
        text = self.encode_text(tokens)
        features = self.encode_frames(frames.flatten(0, 1), text.repeat_interleave(t, dim=0)).view(
            b, t, -1
        )
        hidden = frames.new_zeros(b, self.hidden_size)
        outputs = []
        for i in range(t):
            hidden = self.cell(torch.cat([features[:, i], text], dim=-1), hidden)
            outputs.append(self.head(hidden))
        return torch.stack(outputs, dim=1)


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


def parameter_bytes(net: nn.Module) -> int:
    """Bytes of the weights as float32."""
    return 4 * sum(p.numel() for p in net.parameters())
