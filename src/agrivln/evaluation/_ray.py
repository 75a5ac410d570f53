"""Episodes on a Ray cluster (``agrivln eval --ray``): a fixed pool of async actors; the
driver stays the only writer.

The driver checks what the run needs against the cluster (``plan_pool``), starts the
response cache's actor, the ``--replicas`` actors and a pool of episode actors
(``EpisodeActor``, one CPU each: as many as the
cluster's CPUs allow, or ``--ray-workers``, never more than the episodes in flight), and
waits for every actor to say it has started: a dataset a node lacks or a model an actor
cannot build (a missing key) stops the run there, in one sentence, before any episode.

- **Episodes**: each goes to the actor with the fewest episodes in flight (a tie to the next
  in turn), so the ``--concurrency`` episodes in flight are split evenly across the actors;
  each actor plays its share at once on its own event loop, with its own model clients, and
  sends each result back as its record's text and results line (``PlayedText``), which the
  driver writes as they came.
- **Requests**: each actor's models get their share of ``--max-in-flight`` (the shares add up
  to it), and each actor sends a call to the server or replica with the fewest of *its own*
  calls in flight (a tie to the next in turn): per-actor shares, no coordinator, no message
  per call. The bound holds run-wide; the balance is the sum of balanced shares.
- **Every call counted**: an actor reports the usage of each answered call as it happens,
  under the attempt that made it: with the next episode result it sends, or, when none has
  gone for ``REPORT_INTERVAL_S``, on a stream per actor. When an actor dies, the driver
  plays its episodes again on another actor (up to ``TASK_RETRIES`` more times); the
  calls of the given-up attempt go into the episode's record (``discarded``) and the run's
  totals. Ray restarts the dead actor, which is used again once it says it has started.
- **Ctrl-C**: the runner cancels its waits, and each cancelled wait cancels its episode on
  its actor (``ray.cancel``); the folder is left resumable as after a local Ctrl-C.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple, TextIO

from agrivln.data import Episode
from agrivln.evaluation._options import EvalOptions, EvalSetupError
from agrivln.evaluation._ray_actors import (
    ActorSetup,
    ActorStart,
    CacheOwner,
    EpisodeActor,
    Replica,
    replica_models,
)
from agrivln.evaluation._ray_env import read_runtime_env
from agrivln.evaluation._records import DiscardedAttempt
from agrivln.evaluation._runner import PlayedText, play_episode
from agrivln.evaluation._setup import classifier_spec
from agrivln.models import NO_USAGE, ChatModel, Usage

CACHE_CONCURRENCY = 64
"""Cache requests the cache actor serves at once."""
TASK_RETRIES = 3
"""How many times an episode whose actor died is played again before it is recorded as an
error."""
ACTOR_CPUS = 1.0
"""CPUs an episode actor asks for: one Python process, busy with many episodes at once."""
REPLICA_CPUS = 1.0
"""CPUs a ``--replicas`` actor asks for (beside its ``--replica-gpus``)."""
START_TIMEOUT_S = 600.0
"""How long the driver waits for the actors to start (a runtime env's pip install included)."""
RESTART_TIMEOUT_S = 300.0
"""How long an episode waits for an actor to play it when every actor is restarting."""
RESTART_POLL_S = 0.2
"""How often the driver asks a restarting actor whether it is back."""
DRAIN_TIMEOUT_S = 10.0
"""How long the driver waits for a dead actor's last call reports."""


def join_run_cluster(address: str | None) -> Any:
    """`agrivln._cluster.join_cluster`, with a missing Ray or a cluster that does not answer
    as an [`EvalSetupError`][]."""
    from agrivln._cluster import ClusterError, join_cluster

    try:
        return join_cluster(address)
    except ClusterError as exc:
        raise EvalSetupError(str(exc)) from None


# ------------------------------------------------------------------ what the cluster must hold
class PoolPlan(NamedTuple):
    """The episode actors of a run."""

    actors: int
    """How many."""
    in_flight: tuple[int, ...]
    """Each actor's share of ``--max-in-flight`` (they add up to it)."""


def hf_specs(options: EvalOptions, translator: str | None) -> set[str]:
    """The run's in-process ``hf:`` models (those ``--replicas`` loads as actors)."""
    named = (options.llm, options.vlm, translator, classifier_spec(options))
    return {s for s in named if s and s.startswith("hf:")}


def plan_pool(
    cpus: float, gpus: float, options: EvalOptions, episodes: int, replicated: int = 0
) -> PoolPlan:
    """The episode actors a cluster of ``cpus`` and ``gpus`` can hold beside the replicas.

    Args:
        cpus: the cluster's CPUs.
        gpus: the cluster's GPUs.
        options: the run's options (``--ray-workers``, ``--replicas``, ``--replica-gpus``,
            ``--concurrency``, ``--max-in-flight``).
        episodes: the episodes selected (no more actors than episodes).
        replicated: the number of ``hf:`` models ``--replicas`` loads.

    Raises:
        EvalSetupError: one sentence naming the shortfall and the flag to change.
    """
    replicas = (options.replicas or 0) * max(1, replicated) if options.replicas else 0
    need_gpus = replicas * options.replica_gpus
    if need_gpus > gpus + 1e-9:
        raise EvalSetupError(
            f"--replicas {options.replicas} --replica-gpus {options.replica_gpus:g} needs "
            f"{need_gpus:g} GPU(s) but the Ray cluster has {gpus:g}: lower --replica-gpus "
            "(0 for the CPU), lower --replicas, or add GPU nodes"
        )
    free = cpus - replicas * REPLICA_CPUS
    if options.ray_workers is not None:
        need = options.ray_workers * ACTOR_CPUS
        if need > free + 1e-9:
            beside = f" beside the {replicas} replica(s)' {replicas * REPLICA_CPUS:g}" * bool(
                replicas
            )
            raise EvalSetupError(
                f"--ray-workers {options.ray_workers} needs {need:g} CPU(s) for its actors "
                f"({ACTOR_CPUS:g} each){beside}, but the Ray cluster has {cpus:g}: lower "
                "--ray-workers" + (" or --replicas" if replicas else "") + ", or add nodes"
            )
        actors = options.ray_workers
    else:
        if free + 1e-9 < ACTOR_CPUS:
            raise EvalSetupError(
                f"the Ray cluster has {cpus:g} CPU(s), but {replicas} replica(s) take "
                f"{REPLICA_CPUS:g} each and the episodes need {ACTOR_CPUS:g} more for an actor "
                f"({replicas * REPLICA_CPUS + ACTOR_CPUS:g} in all): lower --replicas, or add "
                "nodes"
            )
        actors = int((free + 1e-9) // ACTOR_CPUS)
        actors = max(1, min(actors, options.concurrency, options.requests_in_flight, episodes))
    bound = options.requests_in_flight
    shares = tuple(bound // actors + (1 if i < bound % actors else 0) for i in range(actors))
    return PoolPlan(actors, shares)


def check_resources(
    ray: Any, options: EvalOptions, episodes: int, translator: str | None = None
) -> PoolPlan:
    """``plan_pool`` for the cluster ``ray`` is connected to."""
    total = ray.cluster_resources()
    return plan_pool(
        float(total.get("CPU", 0)),
        float(total.get("GPU", 0)),
        options,
        episodes,
        len(hf_specs(options, translator)),
    )


def busy_note(available: Mapping[str, float], actors: int) -> str | None:
    """What to tell the user when the cluster's free CPUs (``available``, Ray's
    ``available_resources()``) do not hold ``actors`` episode actors now: they wait for
    other jobs, at most ``START_TIMEOUT_S``; ``None`` when they fit."""
    free = float(available.get("CPU", 0))
    need = actors * ACTOR_CPUS
    if free + 1e-9 >= need:
        return None
    return (
        f"Ray: {free:g} of the cluster's CPU(s) are free now and the {actors} episode "
        f"actor(s) need {need:g}: they wait for other jobs to free theirs, at most "
        f"{START_TIMEOUT_S:g} s (or lower --ray-workers)"
    )


def started_note(starts: list[ActorStart]) -> str:
    """What the driver says once the episode actors have started: how many, on how many
    Ray nodes (told apart by their node ids: the nodes of one host share its address)."""
    nodes: dict[str, int] = {}
    for start in starts:
        key = start.node_id or start.node
        nodes[key] = nodes.get(key, 0) + 1
    spread = "/".join(str(n) for n in sorted(nodes.values(), reverse=True))
    return (
        f"Ray: {len(starts)} episode actor(s) started on {len(nodes)} node(s) "
        f"({spread} actor(s) each)"
    )


# ------------------------------------------------------------------ every call counted
class CallLedger:
    """The calls answered on the actors, per attempt, as their reports arrive.

    An attempt is opened before it is sent to an actor and closed when its result came back
    or it was given up; calls reported for a closed (or unknown) attempt are not counted.
    """

    def __init__(self) -> None:
        self._next = 0
        self._open: dict[int, tuple[Usage, Callable[[Usage], None]]] = {}

    def open(self, on_usage: Callable[[Usage], None]) -> int:
        """A new attempt; each of its reports is also given to ``on_usage``."""
        self._next += 1
        self._open[self._next] = (NO_USAGE, on_usage)
        return self._next

    def add(self, batch: Mapping[int, Usage]) -> None:
        """Count one report of an actor: usage per attempt."""
        for attempt, usage in batch.items():
            entry = self._open.get(attempt)
            if entry is not None:
                self._open[attempt] = (entry[0] + usage, entry[1])
                entry[1](usage)

    def close(self, attempt: int) -> Usage:
        """Stop counting ``attempt``; the usage reported for it."""
        entry = self._open.pop(attempt, None)
        return NO_USAGE if entry is None else entry[0]


def usage_less(a: Usage, b: Usage) -> Usage:
    """``a`` less ``b``, field by field (what an attempt used beyond what was reported)."""
    cost = None if a.cost_usd is None or b.cost_usd is None else a.cost_usd - b.cost_usd
    return Usage(
        input_tokens=a.input_tokens - b.input_tokens,
        output_tokens=a.output_tokens - b.output_tokens,
        cached_tokens=a.cached_tokens - b.cached_tokens,
        reasoning_tokens=a.reasoning_tokens - b.reasoning_tokens,
        calls=a.calls - b.calls,
        cache_hits=a.cache_hits - b.cache_hits,
        latency_s=a.latency_s - b.latency_s,
        cost_usd=cost,
    )


# ------------------------------------------------------------------ the driver side
@dataclass
class _Member:
    """One episode actor as the driver sees it."""

    handle: Any
    index: int
    start: ActorStart
    load: int = 0
    """Its episodes in flight."""
    alive: bool = True
    """Whether episodes may be sent to it (not while Ray restarts it)."""
    dead: bool = False
    """Whether it is gone for good (its restart failed)."""
    incarnation: int = 0
    """How many times its report stream has ended (its process died)."""
    stream_ended: asyncio.Event = field(default_factory=asyncio.Event)
    """Set when the report stream of its current process has ended."""


class RayExecutor:
    """Plays the run's episodes on a pool of Ray actors (an
    ``EpisodeExecutor``).

    Construction connects, checks the cluster and starts the cache and replica actors;
    ``start`` starts the episode actors and waits until each has built what it plays.

    Args:
        options: the run's options (``ray_address``, ``ray_workers``, ``replicas`` ...).
        translator: the translator's spec when the run translates.
        prompts: the run's own prompt files, if any.
        episodes: the episodes selected (no more actors than that).
        log: where the pool is described (standard error by default).
    """

    def __init__(
        self,
        options: EvalOptions,
        translator: str | None,
        prompts: Any,
        *,
        episodes: int,
        log: TextIO | None = None,
    ) -> None:
        # The actors may run elsewhere: a relative path would be read against their working
        # folder (prepare_run has made it absolute already; a caller of this class may not).
        options = replace(options, dataset=Path(options.dataset).resolve())
        self.log = log or sys.stderr
        self.runtime_env = (
            read_runtime_env(options.ray_runtime_env) if options.ray_runtime_env else None
        )
        ray = join_run_cluster(options.ray_address)
        self.ray = ray
        self.options = options
        self.translator = translator
        self.prompts = prompts
        self.method = options.method
        self.plan = check_resources(ray, options, episodes, translator)
        self.cache: Any = None
        self.cache_path: str | None = None
        if options.use_cache:
            from agrivln.models import default_cache_path

            self.cache_path = str(options.cache_path or default_cache_path())
            owner = ray.remote(num_cpus=0, max_concurrency=CACHE_CONCURRENCY)(CacheOwner)
            self.cache = self._with_env(_here(ray, owner)).remote(self.cache_path)
        self.replicas = self._start_replicas(options, translator)
        self.members: list[_Member] = []
        self.ledger = CallLedger()
        self._turn = random.randrange(self.plan.actors)
        self._readers: list[asyncio.Task[None]] = []
        self._changed: asyncio.Condition | None = None
        self._closing = False

    def _with_env(self, remote: Any) -> Any:
        return remote.options(runtime_env=self.runtime_env) if self.runtime_env else remote

    def replica_models(self) -> dict[str, ChatModel]:
        """The replicated models by spec, as the driver and the actors call them."""
        return replica_models(self.replicas)

    def _start_replicas(
        self, options: EvalOptions, translator: str | None
    ) -> dict[str, tuple[list[Any], dict[str, Any]]]:
        if options.replicas is None:
            return {}
        specs = hf_specs(options, translator)
        if not specs:
            raise EvalSetupError(
                "--replicas applies to in-process hf: models; none of --llm/--vlm/"
                "classifier_vlm is one "
                "(for servers, give --base-url once per server instead)"
            )
        actor = self.ray.remote(
            num_gpus=options.replica_gpus,
            num_cpus=REPLICA_CPUS,
            max_restarts=-1,
            max_task_retries=-1,
        )(Replica)
        out: dict[str, tuple[list[Any], dict[str, Any]]] = {}
        for spec in sorted(specs):
            handles = [
                self._with_env(actor).remote(spec, options.requests_in_flight)
                for _ in range(options.replicas)
            ]
            identity = self.ray.get(handles[0].identity.remote())
            out[spec] = (handles, identity)
        return out

    def start(self) -> None:
        """Start the episode actors and wait until each says it can play.

        Raises:
            EvalSetupError: an actor that cannot play (its node lacks the dataset, it cannot
                build a model), or actors that did not start in ``START_TIMEOUT_S``.
        """
        from agrivln.perception import default_perception_cache_path

        plan = self.plan
        options = self.options
        remote = self.ray.remote(
            num_cpus=ACTOR_CPUS,
            # The driver bounds the episodes in flight; the rest: start and the reports.
            max_concurrency=options.concurrency + 4,
            max_restarts=-1,
            max_task_retries=0,
        )(EpisodeActor)
        remote = self._with_env(remote)
        perception_cache = str(default_perception_cache_path().resolve())
        handles = []
        for share in plan.in_flight:
            setup = ActorSetup(
                replace(options, max_in_flight=share),
                self.translator,
                self.prompts,
                self.cache,
                self.cache_path,
                self.replicas,
                perception_cache,
            )
            handles.append(remote.remote(setup))
        shares = sorted(set(plan.in_flight))
        print(
            f"Ray: {plan.actors} episode actor(s) of {ACTOR_CPUS:g} CPU, about "
            f"{-(-options.concurrency // plan.actors)} episode(s) in flight each and "
            f"{'/'.join(map(str, shares))} request(s) per model backend each"
            + (f", beside {options.replicas} replica(s) per hf: model" if self.replicas else "")
            + "; starting them",
            file=self.log,
            flush=True,
        )
        note = busy_note(self.ray.available_resources(), plan.actors)
        if note is not None:
            print(note, file=self.log, flush=True)
        try:
            starts = self.ray.get([h.start.remote() for h in handles], timeout=START_TIMEOUT_S)
        except self.ray.exceptions.GetTimeoutError:
            self._kill(handles)
            raise EvalSetupError(
                f"the Ray cluster did not start {plan.actors} episode actor(s) of "
                f"{ACTOR_CPUS:g} CPU within {START_TIMEOUT_S:g} s (its free CPUs are taken, or "
                "a runtime env is still installing): lower --ray-workers, or free the cluster"
            ) from None
        except self.ray.exceptions.RayError as exc:
            self._kill(handles)
            raise EvalSetupError(
                "a Ray episode actor failed to start: " + _ANSI.sub("", str(exc))[:1500]
            ) from None
        problems: dict[str, list[str]] = {}
        for start in starts:
            if start.problem is not None:
                problems.setdefault(start.problem, []).append(start.node)
        if problems:
            self._kill(handles)
            # One sentence per distinct problem (each names its node already).
            raise EvalSetupError("; ".join(sorted(problems)))
        pairs = zip(handles, starts, strict=True)
        self.members = [_Member(h, i, s) for i, (h, s) in enumerate(pairs)]
        print(started_note(starts), file=self.log, flush=True)

    # -------------------------------------------------------------- inside the run's loop
    def _ensure_readers(self) -> asyncio.Condition:
        if self._changed is None:
            self._changed = asyncio.Condition()
            self._readers = [asyncio.create_task(self._read(m)) for m in self.members]
        return self._changed

    async def _read(self, member: _Member) -> None:
        """Read one actor's call reports for the whole run, through its restarts."""
        errors = self.ray.exceptions
        changed = self._ensure_readers()
        while not self._closing:
            ended = member.stream_ended
            try:
                stream = member.handle.calls.options(num_returns="streaming").remote()
                async for ref in stream:
                    self.ledger.add(await ref)
            except errors.RayError:
                pass  # its process died (or the run is closing)
            finally:
                ended.set()
            if self._closing:
                return
            async with changed:
                member.incarnation += 1
                member.alive = False
                member.stream_ended = asyncio.Event()
            start = await self._restarted(member)
            async with changed:
                if start is None or start.problem is not None:
                    member.dead = True
                else:
                    member.start, member.alive = start, True
                changed.notify_all()
            if member.dead:
                return

    async def _restarted(self, member: _Member) -> ActorStart | None:
        """What ``member`` says once Ray has restarted it and it has built what it plays
        again; ``None`` when it is gone for good or not back within
        ``RESTART_TIMEOUT_S``. While Ray restarts it, a call to it fails at once as
        unavailable: asked again, at most every ``RESTART_POLL_S``."""
        errors = self.ray.exceptions
        deadline = asyncio.get_running_loop().time() + RESTART_TIMEOUT_S
        while not self._closing:
            try:
                start: ActorStart = await member.handle.start.remote()
                return start
            except errors.ActorUnavailableError:
                pass  # restarting
            except errors.RayError:
                return None
            if asyncio.get_running_loop().time() > deadline:
                return None
            await asyncio.sleep(RESTART_POLL_S)
        return None

    async def _pick(self) -> _Member | None:
        """The live actor with the fewest episodes in flight (a tie to the next in turn);
        waits while every actor restarts; ``None`` when none is left."""
        changed = self._ensure_readers()

        def ready() -> bool:
            return any(m.alive for m in self.members) or all(m.dead for m in self.members)

        async with changed:
            if not ready():  # (no timer and task made per episode while actors are up)
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(changed.wait_for(ready), RESTART_TIMEOUT_S)
            live = [m for m in self.members if m.alive]
            if not live:
                return None
            fewest = min(m.load for m in live)
            tied = [m for m in live if m.load == fewest]
            self._turn += 1
            member = tied[self._turn % len(tied)]
            member.load += 1
            return member

    async def play(self, episode: Episode, on_usage: Callable[[Usage], None]) -> PlayedText:
        """Play ``episode`` on an actor, again on another if that one dies; its calls reach
        ``on_usage`` as the actors report them. A cancelled wait cancels the episode."""
        errors = self.ray.exceptions
        discarded: list[DiscardedAttempt] = []
        for number in range(1, TASK_RETRIES + 2):
            member = await self._pick()
            if member is None:
                why = RuntimeError("no Ray episode actor is left to play it (each died)")
                return (await _failed(episode, self.method, why)).with_discarded(discarded)
            attempt = self.ledger.open(on_usage)
            incarnation, ended = member.incarnation, member.stream_ended
            ref = member.handle.play.remote(episode, attempt)
            try:
                played: PlayedText
                played, reports = await ref
            except asyncio.CancelledError:
                self.ray.cancel(ref)
                self.ledger.close(attempt)
                raise
            except (errors.RayActorError, errors.ObjectLostError) as exc:
                if isinstance(exc, errors.RayActorError) and member.incarnation == incarnation:
                    member.alive = False  # no new episode until its reader sees it restarted
                # Its actor died: what it reported before is in by the end of its stream.
                try:
                    await asyncio.wait_for(ended.wait(), DRAIN_TIMEOUT_S)
                except TimeoutError:
                    if member.incarnation == incarnation:
                        member.alive = True  # its stream goes on: it lives (it was unreachable)
                used = self.ledger.close(attempt)
                reason = f"its Ray actor died ({type(exc).__name__}) on {member.start.node}"
                discarded.append(DiscardedAttempt(attempt=number, reason=reason, usage=used))
                continue
            except errors.RayError as exc:
                self.ledger.close(attempt)
                return (await _failed(episode, self.method, exc)).with_discarded(discarded)
            finally:
                member.load -= 1
            # The calls of the actor's attempts not reported yet came with the result; then
            # what the reports have not brought of this one (they travel beside it).
            self.ledger.add(reports)
            on_usage(usage_less(played.usage, self.ledger.close(attempt)))
            return played.with_discarded(discarded)
        why = RuntimeError(f"the Ray actors playing it died {TASK_RETRIES + 1} times")
        return (await _failed(episode, self.method, why)).with_discarded(discarded)

    def replica_calls(self) -> dict[str, list[int]]:
        """The calls each replica has answered, by spec (empty without ``--replicas``)."""
        return {
            spec: self.ray.get([h.answered.remote() for h in handles], timeout=30)
            for spec, (handles, _) in self.replicas.items()
        }

    def close(self) -> None:
        """Let go of every actor of the run."""
        self._closing = True
        for task in self._readers:
            task.cancel()
        self._kill([m.handle for m in self.members])
        for handles, _ in self.replicas.values():
            self._kill(handles)
        if self.cache is not None:
            self._kill([self.cache])

    def _kill(self, handles: list[Any]) -> None:
        for handle in handles:
            with contextlib.suppress(Exception):
                self.ray.kill(handle, no_restart=True)


def _here(ray: Any, cls: Any) -> Any:
    """``cls`` (a remote class) placed on this process's node."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    node = ray.get_runtime_context().get_node_id()
    return cls.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False))


_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


def plain_error(exc: BaseException) -> BaseException:
    """What failed on an actor, as the exception it raised there (Ray's wrapper, with the
    remote traceback in terminal colours, left out); any colour codes removed."""
    import ray

    if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(exc.cause, BaseException):
        return exc.cause
    return RuntimeError(_ANSI.sub("", str(exc)))


async def _failed(episode: Episode, method: str, exc: BaseException) -> PlayedText:
    """The record of an episode Ray could not play (the same record shape as any error);
    the recorded error is the actor's exception as plain text."""
    cause = plain_error(exc)
    error: Exception = (
        cause if isinstance(cause, Exception) else RuntimeError(_ANSI.sub("", str(cause)))
    )

    def factory(_episode: Episode) -> Any:
        raise error

    return (await play_episode(episode, factory, factory, method)).packed()


__all__ = [
    "ACTOR_CPUS",
    "CallLedger",
    "PoolPlan",
    "RayExecutor",
    "busy_note",
    "check_resources",
    "join_run_cluster",
    "plan_pool",
    "read_runtime_env",
    "started_note",
    "usage_less",
]
