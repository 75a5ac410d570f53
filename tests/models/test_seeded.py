"""``SeededModel``: the seed in every call's settings that names none."""

from __future__ import annotations

import asyncio

from agrivln.models import ChatReply, GenerationConfig, Message
from agrivln.models._seeded import SeededModel


class _Recorder:
    name = "recorder"

    def __init__(self) -> None:
        self.configs: list[GenerationConfig | None] = []

    async def chat(
        self, messages: list[Message], *, config: GenerationConfig | None = None
    ) -> ChatReply:
        self.configs.append(config)
        return ChatReply(text="ok")


def test_each_calls_settings_get_the_seed_whatever_came_before():
    """The seeded settings kept for the last settings object are used only for that very
    object: other settings (equal or not) get their own, a seed the call names wins, and
    the settings passed in are never changed."""
    inner = _Recorder()
    model = SeededModel(inner, 7)
    cold, warm = GenerationConfig(temperature=0.0), GenerationConfig(temperature=0.7)
    named = GenerationConfig(temperature=0.2, seed=99)

    async def calls() -> None:
        for config in (cold, cold, warm, cold, named, None, GenerationConfig(temperature=0.7)):
            await model.chat([Message("user", "hi")], config=config)

    asyncio.run(calls())
    got = [(c.temperature, c.seed) for c in inner.configs if c is not None]
    assert got == [(0.0, 7), (0.0, 7), (0.7, 7), (0.0, 7), (0.2, 99), (0.0, 7), (0.7, 7)]
    assert cold.seed is None and warm.seed is None
