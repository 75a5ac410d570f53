"""What runs inside the Ray actors of ``agrivln eval --ray`` (the driver's side is ``_ray.py``).

- ``EpisodeActor``: one of the run's fixed pool. It builds the run's models, agent
  factory and sessions once, when it starts (so a model that cannot be built there, or a
  dataset its node lacks, is said once, before any episode), then plays many episodes at once
  on its own event loop. It writes nothing: each episode comes back as a
  ``PlayedText`` (its record's text, made here once). Every call answered in it is
  reported to the driver as it happens (``CallReports``: with the next result, or by the
  actor's report stream), under the attempt that made it, so the calls of an attempt whose
  actor died are known.
- ``CacheOwner`` and ``RemoteCache``: the run's one response-cache file, owned by
  an async actor on the driver's node.
- ``Replica`` and ``ReplicaModel``: an ``hf:`` model loaded in an actor of its own,
  ``--replicas`` times; calls go to the replica with the fewest calls in flight.
"""

from __future__ import annotations

import asyncio
import os
import random
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from agrivln.data import Episode
from agrivln.evaluation._options import EvalOptions
from agrivln.evaluation._runner import PlayedText, play_episode
from agrivln.evaluation._setup import (
    agent_factory_for,
    build_models,
    register_world_truth,
    session_factory,
)
from agrivln.models import NO_USAGE, ChatModel, ChatReply, GenerationConfig, Message, Usage

REPORT_INTERVAL_S = 0.1
"""Most time a call answered on an actor waits before the driver has its usage, and least
time between two reports of the actor's own stream: a Ray message costs more CPU than a
model call (about 2.8 ms for both processes, measured), so the calls answered within it
travel together; the first call after a quiet spell goes at once. Each episode's result
takes what is waiting with it (it goes to the driver anyway), so while episodes end more
often than this, the stream sends nothing."""


# ------------------------------------------------------------------ the one response cache
class CacheOwner:
    """The run's response-cache file, owned by one async actor on the driver's node: many
    gets and puts are in progress at once (each in a thread of the actor, SQLite under the
    cache's own lock), so the actor is not a queue of one request at a time."""

    def __init__(self, path: str) -> None:
        from agrivln.models import ResponseCache

        self.cache = ResponseCache(path)

    async def get(self, key: str) -> ChatReply | None:
        return await self.cache.get(key)

    async def put(self, key: str, reply: ChatReply) -> bool:
        return await self.cache.put(key, reply)


class RemoteCache:
    """The response cache of the run as the actors see it: every get and put goes to the
    actor that owns the file (same methods as ``ResponseCache``).

    Args:
        owner: the handle of the cache actor.
        path: the file it owns (shown in messages).
    """

    def __init__(self, owner: Any, path: str) -> None:
        self.owner = owner
        self.path = path

    async def get(self, key: str) -> ChatReply | None:
        """The cached reply of ``key``, or ``None``."""
        return await self.owner.get.remote(key)

    async def put(self, key: str, reply: ChatReply) -> bool:
        """Store ``reply`` under ``key`` (only complete replies are kept)."""
        return await self.owner.put.remote(key, reply)


# ------------------------------------------------------------------ in-process model replicas
class Replica:
    """One copy of an ``hf:`` model, loaded once in its actor."""

    def __init__(self, spec: str, max_in_flight: int) -> None:
        from agrivln.models import ModelSettings, load_model

        self.model = load_model(spec, ModelSettings(use_cache=False, max_in_flight=max_in_flight))
        self.calls = 0

    def identity(self) -> dict[str, Any]:
        return self.model.cache_identity()  # type: ignore[attr-defined]

    def answered(self) -> int:
        """The calls this replica has answered."""
        return self.calls

    async def chat(self, messages: list[Message], config: GenerationConfig | None) -> ChatReply:
        reply = await self.model.chat(messages, config=config)
        self.calls += 1
        return reply


class ReplicaModel:
    """A chat model whose calls go to the least busy of several replica actors.

    Args:
        name: the model's spec (``hf:...``).
        replicas: the actor handles.
        identity: the model's cache identity (the same for every replica).
    """

    def __init__(self, name: str, replicas: list[Any], identity: Mapping[str, Any]) -> None:
        self.name = name
        self.replicas = list(replicas)
        self.identity = dict(identity)
        self.in_flight = [0] * len(self.replicas)
        self._lock = threading.Lock()
        self._turn = random.randrange(len(self.replicas))

    def cache_identity(self) -> dict[str, Any]:
        """The replicas' model identity (enters the cache key)."""
        return dict(self.identity)

    async def chat(
        self, messages: list[Message], *, config: GenerationConfig | None = None
    ) -> ChatReply:
        """Answer ``messages`` on the replica with the fewest calls in flight from this
        process; a tie goes to the next replica in turn (begun at random), so the actors of
        a cluster share the replicas evenly even when each has one call in flight at a
        time."""
        with self._lock:
            fewest = min(self.in_flight)
            tied = [i for i, n in enumerate(self.in_flight) if n == fewest]
            self._turn += 1
            index = tied[self._turn % len(tied)]
            self.in_flight[index] += 1
        try:
            return await self.replicas[index].chat.remote(messages, config)
        finally:
            with self._lock:
                self.in_flight[index] -= 1


def replica_models(
    replicas: Mapping[str, tuple[list[Any], dict[str, Any]]],
) -> dict[str, ChatModel]:
    """Each replicated ``hf:`` spec as one ``ReplicaModel`` over its actors."""
    return {
        spec: ReplicaModel(spec, handles, identity)
        for spec, (handles, identity) in replicas.items()
    }


# ------------------------------------------------------------------ every call counted
class CallReports:
    """The usage of the calls answered in this actor, summed per attempt, until the driver
    takes them: with an episode's result (``take_now``), or by the actor's report stream
    (``take``): at once after a quiet spell, else once ``interval_s`` has passed since the
    last take of either kind.

    Args:
        interval_s: the least time between two takes.
    """

    def __init__(self, interval_s: float = REPORT_INTERVAL_S) -> None:
        self.interval_s = interval_s
        self.pending: dict[int, Usage] = {}
        self._ready = asyncio.Event()
        self._last_s = 0.0

    def add(self, attempt: int, usage: Usage) -> None:
        """Count one answered call of ``attempt`` (on the actor's event loop)."""
        self.pending[attempt] = self.pending.get(attempt, NO_USAGE) + usage
        self._ready.set()

    async def take(self) -> dict[int, Usage]:
        """What was counted since the last take (waits for at least one call, and until
        ``interval_s`` has passed since the last take)."""
        while True:
            await self._ready.wait()
            wait_s = self._last_s + self.interval_s - time.monotonic()
            if wait_s <= 0:
                return self.take_now()
            await asyncio.sleep(wait_s)
            # A result may have taken them meanwhile: then wait for the next call.

    def take_now(self) -> dict[int, Usage]:
        """What was counted since the last take, at once (possibly nothing)."""
        self._ready.clear()
        batch, self.pending = self.pending, {}
        self._last_s = time.monotonic()
        return batch


class _Counted:
    """A model whose every answered call is counted under one attempt (the same replies,
    untouched: the wrapper only reports what the agent gets)."""

    def __init__(self, model: ChatModel, count: Callable[[Usage], None]) -> None:
        self.model = model
        self.name = model.name
        self._count = count

    async def chat(
        self, messages: list[Message], *, config: GenerationConfig | None = None
    ) -> ChatReply:
        reply = await self.model.chat(messages, config=config)
        self._count(reply.usage)
        return reply


# ------------------------------------------------------------------ the episode actors
@dataclass(frozen=True)
class ActorSetup:
    """What an episode actor needs to build the run's models, agents and sessions (sent once).

    Attributes:
        options: the run's options, with this actor's share of ``--max-in-flight``.
        translator: the translator's spec when the run translates.
        prompts: the run's own prompt files, if any.
        cache: the cache actor's handle (``None``: no cache).
        cache_path: the file it owns.
        replicas: per ``hf:`` spec, its replica actors and cache identity.
        perception_cache: the driver's perception-cache file; the actors use the same path
            (on every node, as the dataset), not one their own environment names.
    """

    options: EvalOptions
    translator: str | None
    prompts: Any
    cache: Any
    cache_path: str | None
    replicas: Mapping[str, tuple[list[Any], dict[str, Any]]]
    perception_cache: str


class ActorStart(NamedTuple):
    """What an episode actor says when it has started."""

    node: str
    """Its node, as ``hostname (ip)``."""
    pid: int
    """Its process."""
    problem: str | None
    """Why it cannot play (one sentence), or ``None``."""
    node_id: str = ""
    """Its Ray node's id (nodes of one host share the host's name and address)."""


def _node() -> str:
    try:
        import ray

        ip = ray.util.get_node_ip_address()
    except Exception:
        ip = "?"
    return f"{socket.gethostname()} ({ip})"


def _node_id() -> str:
    try:
        import ray

        return str(ray.get_runtime_context().get_node_id())
    except Exception:
        return ""


class EpisodeActor:
    """One actor of the run's pool (made a Ray actor by the driver): builds what plays once,
    then plays the episodes it is sent, many at once on its event loop.

    Args:
        setup: the run's setup (``ActorSetup``).
    """

    def __init__(self, setup: ActorSetup) -> None:
        self.setup = setup
        self.reports = CallReports()
        self.problem: str | None = None
        self.models: dict[str, Any] = {}
        self.sessions: Any = None
        try:
            self._build()
        except Exception as exc:
            self.problem = _problem(setup.options, exc)

    def _build(self) -> None:
        from agrivln.perception import use_perception_cache_path
        from agrivln.protocol import ProtocolConfig

        setup = self.setup
        options = setup.options
        if not Path(options.dataset).is_dir():
            raise _NoDataset(str(options.dataset))
        use_perception_cache_path(setup.perception_cache)
        # world: perception reads the replayed frames' truth beside them, as on the driver.
        register_world_truth(options)
        cache = (
            RemoteCache(setup.cache, setup.cache_path or "") if setup.cache is not None else None
        )
        self.models = build_models(
            options,
            setup.translator,
            replicas=replica_models(setup.replicas),
            cache=cache,
            use_cache=False,
        )
        self.sessions = session_factory(options, ProtocolConfig.preset(options.protocol))

    def start(self) -> ActorStart:
        """Where this actor runs, and what stops it from playing (``None``: nothing)."""
        return ActorStart(_node(), os.getpid(), self.problem, _node_id())

    async def play(self, episode: Episode, attempt: int) -> tuple[PlayedText, dict[int, Usage]]:
        """Play ``episode`` as ``attempt`` (its calls are reported under that number); its
        result, and the calls of every attempt on this actor not yet reported."""
        if self.problem is not None:
            raise RuntimeError(self.problem)

        def count(usage: Usage) -> None:
            self.reports.add(attempt, usage)

        counted: dict[int, _Counted] = {}
        models = {
            role: None if model is None else counted.setdefault(id(model), _Counted(model, count))
            for role, model in self.models.items()
        }
        factory = agent_factory_for(self.setup.options, models, self.setup.prompts)
        played = await play_episode(episode, factory, self.sessions, self.setup.options.method)
        return played.packed(), self.reports.take_now()

    async def calls(self) -> Any:
        """The calls answered here, per attempt, as they happen (a Ray streaming generator
        the driver reads for the whole run)."""
        while True:
            yield await self.reports.take()


class _NoDataset(Exception):
    pass


def _problem(options: EvalOptions, exc: Exception) -> str:
    """Why an actor cannot play, as one sentence naming its node."""
    node = _node()
    if isinstance(exc, _NoDataset):
        return (
            f"--dataset {exc}: no such folder on the Ray node {node}; every node needs the "
            "dataset at the same absolute path (a shared file system, or a copy on each node)"
        )
    from agrivln.models import ModelConfigError

    what = str(exc) if isinstance(exc, ModelConfigError) else f"{type(exc).__name__}: {exc}"
    return (
        f"the Ray actor on node {node} cannot build the run's models: {what} (the actors "
        "build them from their own environment: give it what this process has with "
        "--ray-runtime-env FILE, its env_vars, or start the cluster where it is set)"
    )


__all__ = [
    "REPORT_INTERVAL_S",
    "ActorSetup",
    "ActorStart",
    "CacheOwner",
    "CallReports",
    "EpisodeActor",
    "RemoteCache",
    "Replica",
    "ReplicaModel",
    "replica_models",
]
