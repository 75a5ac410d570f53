"""Synthetic in-memory A2A-like episodes and a zero-latency agent, for the benchmarks.

Nothing touches the disk except the run folder: frames come from a constant in-memory JPEG.
"""

from __future__ import annotations

import io
import random
from pathlib import Path
from typing import Any

from PIL import Image

from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.agents import Decision, EpisodeStart
from agrivln.data import SCENES, Episode, LabelInterval
from agrivln.evaluation import RunStore, build_manifest
from agrivln.models import NO_USAGE, Usage
from agrivln.protocol import ProtocolConfig

A2A_COUNTS = {
    "farm": 372,
    "greenhouse": 258,
    "forest": 384,
    "mountain": 198,
    "garden": 258,
    "village": 90,
}


def _jpeg() -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (64, 36), (90, 140, 60)).save(buf, format="JPEG")
    return buf.getvalue()


class MemoryFrames:
    """A EpisodeFrames with one JPEG for every time."""

    _data = _jpeg()

    def jpeg(self, time_ms: int) -> bytes:
        return self._data

    def has(self, time_ms: int) -> bool:
        return True


def make_episodes(n: int = 1560, seed: int = 0) -> list[Episode]:
    """``n`` episodes spread over the scenes as A2A is, 6 to 40 s long, 2 to 5 subtasks."""
    rng = random.Random(seed)
    scenes = [s for s in SCENES for _ in range(A2A_COUNTS[s])]
    frames = MemoryFrames()
    out = []
    for i in range(n):
        scene = scenes[i % len(scenes)]
        t, labels = 0, []
        for _ in range(rng.randint(2, 6)):
            action = rng.choice(
                [Action.FORWARD, Action.FORWARD, Action.LEFT_ROTATE, Action.RIGHT_ROTATE]
            )
            duration = rng.randint(5, 40) * 200
            labels.append(LabelInterval(action, t, t + duration))
            t += duration
        labels.append(LabelInterval(Action.STOP, t, t + 1000))
        out.append(
            Episode(
                id=f"{scene}_{i + 1}",
                scene=scene,
                instruction="Walk along the row, turn at the shed and stop at the gate.",
                labels=tuple(labels),
                length_m=round(t / 1000 * 1.1, 2),
                subtask_quantity=rng.randint(2, 5),
                frames=frames,
            )
        )
    return out


def expert_answer(episode: Episode, time_ms: int, noise: float, rng: random.Random):
    expert = next((i.action for i in episode.labels if i.covers(time_ms)), Action.STOP)
    if expert is Action.WAIT:
        expert = Action.FORWARD
    return rng.choice(AGENT_ACTIONS) if rng.random() < noise else expert


class ExpertAgent:
    """Zero latency: the expert's action, replaced by a random one with probability ``noise``.

    The random stream is seeded per (episode, time), so answers do not depend on how many
    steps were asked before: the full loop can be replayed with the same answers.
    """

    def __init__(self, episode: Episode, noise: float = 0.1) -> None:
        self.episode = episode
        self.noise = noise

    subtask_list = None
    start_usage = NO_USAGE
    prompt_hashes: dict[str, str] = {}  # noqa: RUF012 - read-only by contract

    async def start(self, episode_start: EpisodeStart) -> None:
        return None

    def episode_record(self) -> dict[str, Any]:
        """Nothing beyond the steps."""
        return {}

    async def act(self, observation) -> Decision:
        rng = random.Random(f"{self.episode.id}:{observation.time_ms}")
        action = expert_answer(self.episode, observation.time_ms, self.noise, rng)
        return Decision(action, raw_text=str(action), usage=Usage(input_tokens=1))


def open_run(
    tmp: str, episodes: int, method: str, protocol: ProtocolConfig, config: dict[str, Any]
) -> RunStore:
    """A fresh run store under ``tmp`` for ``episodes`` synthetic episodes (opened)."""
    store = RunStore(Path(tmp) / "run")
    store.open(
        build_manifest(
            dataset_path=tmp,
            dataset_fingerprint="synthetic",
            dataset_episodes=episodes,
            method=method,
            models={},
            protocol=protocol,
            config=config,
        )
    )
    return store
