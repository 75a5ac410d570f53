"""``--replicas N``: a worker's calls to an ``hf:`` model go to the replica with the fewest
calls in flight, so N replicas share concurrent calls.

The replicas here stand in for Ray actor handles (``handle.chat.remote(...)`` gives an
awaitable, as Ray's object refs are): the balance is decided in the worker, before Ray sees
the call, and a real actor adds only its transport (tests/evaluation/test_eval_ray.py runs
one for real)."""

from __future__ import annotations

import asyncio

from agrivln.evaluation._ray_actors import ReplicaModel
from agrivln.models import ChatReply, Message


class _Replica:
    """An actor handle's stand-in: ``chat.remote`` answers after ``delay_s``."""

    def __init__(self, name: str, delay_s: float = 0.05) -> None:
        self.name = name
        self.delay_s = delay_s
        self.calls = 0
        self.in_flight = 0
        self.max_in_flight = 0
        self.chat = self

    def remote(self, messages, config):
        self.calls += 1
        return self._answer()

    async def _answer(self) -> ChatReply:
        self.in_flight += 1
        self.max_in_flight = max(self.max_in_flight, self.in_flight)
        try:
            await asyncio.sleep(self.delay_s)
        finally:
            self.in_flight -= 1
        return ChatReply(text=self.name, model=self.name)


def test_concurrent_calls_are_shared_between_the_replicas():
    """Four calls at once on two replicas: two each, never more than two on one at a time;
    a call after they are done is answered too."""
    replicas = [_Replica("a"), _Replica("b")]
    model = ReplicaModel("hf:tiny", replicas, {"kind": "hf"})

    async def go():
        first = await asyncio.gather(*(model.chat([Message("user", "x")]) for _ in range(4)))
        later = await model.chat([Message("user", "y")])
        return first, later

    first, later = asyncio.run(go())
    assert sorted(r.text for r in first) == ["a", "a", "b", "b"]
    assert max(r.max_in_flight for r in replicas) == 2
    assert later.text in ("a", "b") and sum(r.calls for r in replicas) == 5
