"""Episodes on a Ray cluster (``agrivln eval --ray``); the driver stays the only writer.

Each episode is one Ray task. A worker process builds the run's models, agents and sessions
once from [`WorkerSetup`][] (the run's options, sent once) and plays the episodes it is
given on one event loop of its own; it writes nothing and returns a
`Played`, which the driver records as a local run does.
So resume, ``--force``, reports and the viewer see the same folder either way.

- A worker that dies (killed, out of memory, its node lost): Ray runs its task again on
  another worker (``max_retries``); the driver records the one result that comes back, so
  nothing is lost or recorded twice. An episode whose workers died every time is recorded
  as that episode's error and runs again on resume.
- Ctrl-C: the runner cancels its waits, and each cancelled wait cancels its task
  (``ray.cancel``); the folder is left resumable as after a local Ctrl-C.
- The response cache stays one cache for the run: an actor on the driver's node owns the
  file and the workers ask it ([`RemoteCache`][]).
- ``hf:`` models with ``replicas``: each replica is one actor holding the weights (one GPU
  each by default, fractions allowed); the workers send each call to the replica with the
  fewest calls in flight ([`ReplicaModel`][]).
"""

from __future__ import annotations

import asyncio
import random
import re
import threading
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from agrivln.data import Episode
from agrivln.evaluation._options import EvalOptions, EvalSetupError
from agrivln.evaluation._runner import Played, play_episode
from agrivln.evaluation._setup import (
    agent_factory_for,
    build_models,
    classifier_spec,
    register_world_truth,
    session_factory,
)
from agrivln.models import ChatModel, ChatReply, GenerationConfig, Message

CACHE_CONCURRENCY = 64
"""Cache requests the cache actor serves at once."""
TASK_RETRIES = 3
"""How many times an episode whose worker died runs again before it is recorded as an error."""


def join_run_cluster(address: str | None) -> Any:
    """`agrivln._cluster.join_cluster`, with a missing Ray as an [`EvalSetupError`][]."""
    from agrivln._cluster import RayMissingError, join_cluster

    try:
        return join_cluster(address)
    except RayMissingError as exc:
        raise EvalSetupError(str(exc)) from None


# ------------------------------------------------------------------ the one response cache
class _CacheOwner:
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
    """The response cache of the run as the workers see it: every get and put goes to the
    actor that owns the file (same methods as [`ResponseCache`][agrivln.models.ResponseCache]).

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
class _Replica:
    """One copy of an ``hf:`` model, loaded once in its actor."""

    def __init__(self, spec: str, max_in_flight: int) -> None:
        from agrivln.models import ModelSettings, load_model

        self.model = load_model(spec, ModelSettings(use_cache=False, max_in_flight=max_in_flight))

    def identity(self) -> dict[str, Any]:
        return self.model.cache_identity()  # type: ignore[attr-defined]

    async def chat(self, messages: list[Message], config: GenerationConfig | None) -> ChatReply:
        return await self.model.chat(messages, config=config)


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
        """Answer ``messages`` on the replica with the fewest calls in flight from here; a
        tie goes to the next replica in turn (begun at random), so the workers of a cluster
        share the replicas evenly even when each has one call in flight at a time."""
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


# ------------------------------------------------------------------ the workers
@dataclass(frozen=True)
class WorkerSetup:
    """What a worker needs to build the run's models, agents and sessions (sent once).

    Attributes:
        token: this run's id: a worker builds its models once per token.
        options: the run's options.
        translator: the translator's spec when the run translates.
        prompts: the run's own prompt files, if any.
        cache: the cache actor's handle (``None``: no cache).
        cache_path: the file it owns.
        replicas: per ``hf:`` spec, its replica actors and cache identity.
        perception_cache: the driver's perception-cache file; the workers use the same path
            (on every node, as the dataset), not one their own environment names.

    The rest a worker needs comes with ``options``: the agent options (``world:``
    perception, ``classifier_vlm``) and the dataset, whose folders hold the ``world:``
    truth of the replayed frames.
    """

    token: str
    options: EvalOptions
    translator: str | None
    prompts: Any
    cache: Any
    cache_path: str | None
    replicas: Mapping[str, tuple[list[Any], dict[str, Any]]]
    perception_cache: str


@dataclass
class _WorkerContext:
    factory: Any
    sessions: Any
    loop: asyncio.AbstractEventLoop


_contexts: dict[str, _WorkerContext] = {}


def _context(setup: WorkerSetup) -> _WorkerContext:
    """The models, agent factory and session factory of ``setup``, built once per worker."""
    ctx = _contexts.get(setup.token)
    if ctx is not None:
        return ctx
    from agrivln.perception import use_perception_cache_path
    from agrivln.protocol import ProtocolConfig

    options = setup.options
    if not Path(options.dataset).is_dir():
        import socket

        raise EvalSetupError(
            f"--dataset {options.dataset}: no such folder on the Ray node "
            f"{socket.gethostname()}; every node needs the dataset at the same absolute path "
            "(a shared file system, or a copy on each node)"
        )
    use_perception_cache_path(setup.perception_cache)
    # world: perception reads the replayed frames' truth beside them, as on the driver.
    register_world_truth(options)
    cache = RemoteCache(setup.cache, setup.cache_path or "") if setup.cache is not None else None
    models = build_models(
        options,
        setup.translator,
        replicas=replica_models(setup.replicas),
        cache=cache,
        use_cache=False,
    )
    protocol = ProtocolConfig.preset(options.protocol)
    ctx = _WorkerContext(
        agent_factory_for(options, models, setup.prompts),
        session_factory(options, protocol),
        asyncio.new_event_loop(),
    )
    _contexts.clear()  # one run at a time per worker process
    _contexts[setup.token] = ctx
    return ctx


def replica_models(
    replicas: Mapping[str, tuple[list[Any], dict[str, Any]]],
) -> dict[str, ChatModel]:
    """Each replicated ``hf:`` spec as one [`ReplicaModel`][] over its actors."""
    return {
        spec: ReplicaModel(spec, handles, identity)
        for spec, (handles, identity) in replicas.items()
    }


def _play_remote(setup: WorkerSetup, episode: Episode) -> Played:
    """Play one episode on this worker (a Ray task); returns what the driver records."""
    ctx = _context(setup)
    played = ctx.loop.run_until_complete(
        play_episode(episode, ctx.factory, ctx.sessions, setup.options.method)
    )
    return played.without_session()


# ------------------------------------------------------------------ the driver side
class RayExecutor:
    """Plays the run's episodes as Ray tasks (an
    [`EpisodeExecutor`][agrivln.evaluation.EpisodeExecutor]).

    Args:
        options: the run's options (``ray_address``, ``replicas``, ``replica_gpus`` ...).
        translator: the translator's spec when the run translates.
        prompts: the run's own prompt files, if any.
    """

    def __init__(self, options: EvalOptions, translator: str | None, prompts: Any) -> None:
        # The workers may run elsewhere: a relative path would be read against their working
        # folder (prepare_run has made it absolute already; a caller of this class may not).
        options = replace(options, dataset=Path(options.dataset).resolve())
        ray = join_run_cluster(options.ray_address)
        self.ray = ray
        cache = cache_path = None
        if options.use_cache:
            from agrivln.models import default_cache_path

            cache_path = str(options.cache_path or default_cache_path())
            owner = ray.remote(num_cpus=0, max_concurrency=CACHE_CONCURRENCY)(_CacheOwner)
            cache = _here(ray, owner).remote(cache_path)
        check_resources(ray, options)
        replicas = self._start_replicas(options, translator)
        from agrivln.perception import default_perception_cache_path

        setup = WorkerSetup(
            uuid.uuid4().hex,
            options,
            translator,
            prompts,
            cache,
            cache_path,
            replicas,
            str(default_perception_cache_path().resolve()),
        )
        self._setup = ray.put(setup)
        # Closed-loop episodes render (CPU-bound); replay episodes mostly wait on models.
        cpus = 1.0 if options.closed_loop else 0.25
        self._remote = ray.remote(num_cpus=cpus, max_retries=TASK_RETRIES)(_play_remote)
        self._keep = (cache, replicas)
        self.method = options.method
        self.replicas = replicas

    def replica_models(self) -> dict[str, ChatModel]:
        """The replicated models by spec, as the driver and the workers call them."""
        return replica_models(self.replicas)

    def _start_replicas(
        self, options: EvalOptions, translator: str | None
    ) -> dict[str, tuple[list[Any], dict[str, Any]]]:
        if options.replicas is None:
            return {}
        named = (options.llm, options.vlm, translator, classifier_spec(options))
        specs = {s for s in named if s and s.startswith("hf:")}
        if not specs:
            raise EvalSetupError(
                "--replicas applies to in-process hf: models; none of --llm/--vlm/"
                "classifier_vlm is one "
                "(for servers, give --base-url once per server instead)"
            )
        actor = self.ray.remote(
            num_gpus=options.replica_gpus, num_cpus=1, max_restarts=-1, max_task_retries=-1
        )(_Replica)
        out: dict[str, tuple[list[Any], dict[str, Any]]] = {}
        for spec in sorted(specs):
            handles = [
                actor.remote(spec, options.requests_in_flight) for _ in range(options.replicas)
            ]
            identity = self.ray.get(handles[0].identity.remote())
            out[spec] = (handles, identity)
        return out

    async def play(self, episode: Episode) -> Played:
        """Play ``episode`` on a worker; a cancelled wait cancels the task."""
        ref = self._remote.remote(self._setup, episode)
        try:
            return await ref
        except asyncio.CancelledError:
            self.ray.cancel(ref, force=True)
            raise
        except self.ray.exceptions.RayError as exc:
            # Its workers died every time (or Ray failed it): this episode's error, rerun on
            # resume; the other episodes go on.
            return await _failed(episode, self.method, exc)

    def close(self) -> None:
        """Let go of the cache and replica actors."""
        cache, replicas = self._keep
        for handles, _ in replicas.values():
            for handle in handles:
                self.ray.kill(handle)
        if cache is not None:
            self.ray.kill(cache)


EPISODE_CPUS_REPLAY = 0.25
"""CPUs an episode task asks for in replay (it mostly waits for models)."""
EPISODE_CPUS_CLOSED_LOOP = 1.0
"""CPUs an episode task asks for in closed loop (it renders)."""


def check_resources(ray: Any, options: EvalOptions) -> None:
    """Refuse, before anything starts, a run the cluster cannot hold: the replicas (one CPU
    and ``--replica-gpus`` GPUs each) and at least one episode task beside them.

    Raises:
        EvalSetupError: one sentence naming the shortfall and the flag to change.
    """
    total = ray.cluster_resources()
    cpus, gpus = float(total.get("CPU", 0)), float(total.get("GPU", 0))
    episode = EPISODE_CPUS_CLOSED_LOOP if options.closed_loop else EPISODE_CPUS_REPLAY
    replicas = options.replicas or 0
    if replicas:
        specs = {s for s in (options.llm, options.vlm) if s and s.startswith("hf:")}
        replicas *= max(1, len(specs))
    need_cpus = replicas * 1.0 + episode
    need_gpus = replicas * options.replica_gpus
    if need_gpus > gpus + 1e-9:
        raise EvalSetupError(
            f"--replicas {options.replicas} --replica-gpus {options.replica_gpus:g} needs "
            f"{need_gpus:g} GPU(s) but the Ray cluster has {gpus:g}: lower --replica-gpus "
            "(0 for the CPU), lower --replicas, or add GPU nodes"
        )
    if need_cpus > cpus + 1e-9:
        raise EvalSetupError(
            f"the Ray cluster has {cpus:g} CPU(s), but {replicas} replica(s) take one each "
            f"and an episode needs {episode:g} more ({need_cpus:g} in all): lower --replicas, "
            "or add nodes"
        )


def _here(ray: Any, cls: Any) -> Any:
    """``cls`` (a remote class) placed on this process's node."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    node = ray.get_runtime_context().get_node_id()
    return cls.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False))


_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


def plain_error(exc: BaseException) -> BaseException:
    """What failed on a worker, as the exception it raised there (Ray's wrapper, with the
    remote traceback in terminal colours, left out); any colour codes removed."""
    import ray

    if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(exc.cause, BaseException):
        return exc.cause
    return RuntimeError(_ANSI.sub("", str(exc)))


async def _failed(episode: Episode, method: str, exc: BaseException) -> Played:
    """The record of an episode Ray could not play (the same record shape as any error).

    An error that every episode would meet (a model that cannot be built on the workers: a
    missing key, an unknown prefix) stops the run as it does locally (no new episode
    starts); the recorded error is the worker's exception as plain text.
    """
    cause = plain_error(exc)
    died = not isinstance(cause, Exception) or isinstance(exc, _worker_died())
    if died:
        error: Exception = RuntimeError(
            f"the Ray workers playing it failed {TASK_RETRIES + 1} times: "
            + _ANSI.sub("", str(cause))[:1400]
        )
    else:
        assert isinstance(cause, Exception)
        error = cause

    def factory(_episode: Episode) -> Any:
        raise error

    return await play_episode(episode, factory, factory, method)


def _worker_died() -> tuple[type[BaseException], ...]:
    import ray

    return (ray.exceptions.WorkerCrashedError, ray.exceptions.RayActorError)


__all__ = [
    "RayExecutor",
    "RemoteCache",
    "ReplicaModel",
    "WorkerSetup",
    "join_run_cluster",
    "replica_models",
]
