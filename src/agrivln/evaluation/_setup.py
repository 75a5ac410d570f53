"""The run's setup, once, for the local runner and the Ray executor alike.

What a run needs before its first episode: the episodes selected (``--scenes``,
``--episodes``, ``--limit``, ``--instruction``), the method checked against its models, the
prompts, the translator, the sessions (replay or closed loop), and the models and agents,
built the same way on the driver and on every Ray worker. [`prepare_run`][] does the checks
and gives a [`RunSetup`][]; [`build_models`][] and [`agent_factory_for`][] build what
plays. ``_command.py`` (``agrivln eval``) and ``_ray.py`` (the workers) both call this module;
it imports neither.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple, TextIO

from agrivln.agents import Agent, PromptSet, method_info
from agrivln.data import Dataset, Episode
from agrivln.evaluation._options import EvalOptions, EvalSetupError
from agrivln.evaluation._runner import AgentFactory, SessionFactory
from agrivln.models import CachedModel, ChatModel, SeededModel
from agrivln.options import ModelFlags, option_problems
from agrivln.protocol import ProtocolConfig, ReplaySession, Session


def agent_seed(seed: int, episode_id: str) -> int:
    """The seed of one episode's agent: stable, independent of order and of resumes."""
    digest = hashlib.sha256(f"{seed}:{episode_id}".encode()).hexdigest()
    return int(digest[:8], 16)


def select_episodes(dataset: Dataset, options: EvalOptions) -> list[Episode]:
    episodes = list(dataset.episodes)
    scenes = {s.lower() for s in options.scenes}
    if scenes:
        known = sorted({e.scene for e in episodes})
        unknown = sorted(scenes - set(known))
        if unknown:
            raise EvalSetupError(
                f"--scenes {', '.join(unknown)}: not in {options.dataset} "
                f"(scenes there: {', '.join(known)})"
            )
        episodes = [e for e in episodes if e.scene in scenes]
    wanted = list(options.episodes)
    if wanted:
        by_id = {e.id: e for e in episodes}
        missing = [w for w in wanted if dataset.get(w) is None]
        if missing:
            skipped = set(dataset.skipped)
            bad = [w for w in missing if w in skipped]
            absent = [w for w in missing if w not in skipped]
            parts = []
            if absent:
                parts.append(f"{', '.join(absent)}: no such episode in {options.dataset}")
            if bad:
                parts.append(
                    f"{', '.join(bad)}: skipped because of errors "
                    f"(see `agrivln data check {options.dataset}`)"
                )
            raise EvalSetupError("--episodes " + "; ".join(parts))
        keep = {e.id for e in (dataset.get(w) for w in wanted) if e is not None}
        episodes = [e for e in episodes if e.id in keep and e.id in by_id]
    if options.limit is not None:
        episodes = episodes[: options.limit]
    if not episodes:
        raise EvalSetupError(f"no episode of {options.dataset} matches the selection")
    return episodes


def model_roles(
    flags: ModelFlags,
    needs_llm: bool,
    needs_vlm: bool,
    translator: str | None,
    classifier: str | None,
) -> list[tuple[str, str | None, bool]]:
    """Each role a run may build a model for: ``(role, spec, needed)``; ``translator`` and
    ``classifier`` only when named."""
    roles = [("llm", flags.llm, needs_llm), ("vlm", flags.vlm, needs_vlm)]
    if translator is not None:
        roles.append(("translator", translator, True))
    if classifier is not None:
        roles.append(("classifier", classifier, True))
    return roles


def _role_models(
    flags: ModelFlags,
    needs_llm: bool,
    needs_vlm: bool,
    max_in_flight: int,
    translator: str | None = None,
    classifier: str | None = None,
) -> dict[str, Any]:
    """The run's models by role: ``llm``, ``vlm``, ``translator`` when one is named, and
    ``classifier`` when the agent option ``classifier_vlm`` names a model (one instance per
    distinct spec)."""
    from agrivln.models import ModelSettings, load_model

    kwargs: dict[str, Any] = {
        "use_cache": flags.use_cache,
        "cache_path": flags.cache_path,
        "max_in_flight": max_in_flight,
    }
    if flags.request_timeout_s is not None:
        kwargs["request_timeout_s"] = flags.request_timeout_s
    if flags.max_reply_bytes is not None:
        kwargs["max_reply_bytes"] = flags.max_reply_bytes
    if flags.backoff_base_s is not None:
        kwargs["backoff_base_s"] = flags.backoff_base_s
    built: dict[str, Any] = {}
    cache: dict[tuple[str, tuple[str, ...]], Any] = {}
    for role, spec, needed in model_roles(flags, needs_llm, needs_vlm, translator, classifier):
        if spec is None or not needed:
            built[role] = None
            continue
        urls = flags.servers_for(role)
        if (spec, urls) not in cache:
            cache[spec, urls] = load_model(spec, ModelSettings(**kwargs).with_servers(urls))
        built[role] = cache[spec, urls]
    return built


def check_method(method: str, flags: ModelFlags) -> tuple[bool, bool]:
    """(needs llm, needs vlm) of the method, from the agents' registry; refuses a missing one."""

    try:
        info = method_info(method)
    except ValueError as exc:
        raise EvalSetupError(str(exc)) from None
    needs_llm, needs_vlm = info.needs_llm, info.needs_vlm
    example = "openai:gpt-4.1-mini"
    if needs_vlm and not flags.vlm:
        raise EvalSetupError(
            f"method {method!r} needs a vision-language model: add --vlm SPEC "
            f"(for example --vlm {example}, or ollama:qwen2.5vl:7b)"
        )
    if needs_llm and not flags.llm:
        raise EvalSetupError(
            f"method {method!r} needs a language model for decomposition: add "
            f"--llm SPEC (for example --llm {example})"
        )
    return needs_llm, needs_vlm


def load_method_models(method: str, flags: ModelFlags, *, max_in_flight: int) -> dict[str, Any]:
    """The models ``method`` needs, built from ``flags`` (``{"llm": ..., "vlm": ...}``).

    A model the method does not use is ``None`` even when its flag is given; one spec given
    for both roles is built once. ``max_in_flight`` bounds each backend's requests in flight.

    Raises:
        EvalSetupError: a model flag that fails its check, an unknown method, or a model the
            method needs but was not given.
        agrivln.models.ModelConfigError: a spec that cannot be used (prefix, key, URL).
    """
    problems = option_problems(flags)
    if problems:
        raise EvalSetupError("; ".join(problems))
    needs_llm, needs_vlm = check_method(method, flags)
    return _role_models(flags, needs_llm, needs_vlm, max_in_flight)


def agent_factory_for(
    options: EvalOptions,
    models: Mapping[str, ChatModel | None],
    prompts: PromptSet | None = None,
) -> AgentFactory:
    """``factory(episode) -> Agent``: a fresh agent per episode, seeded from the run seed."""
    from agrivln.agents import make_agent

    def factory(episode: Episode) -> Agent:
        seed = agent_seed(options.seed, episode.id)

        def seeded(role: str) -> ChatModel | None:
            # The episode's seed in every call's settings, outside the response cache, so it
            # reaches the server and the cache key (--seed 1 and --seed 2 share no answer).
            model = models.get(role)
            return None if model is None else SeededModel(model, seed)

        return make_agent(
            options.method,
            llm=seeded("llm"),
            vlm=seeded("vlm"),
            seed=seed,
            options=dict(options.agent_options) or None,
            translator=seeded("translator"),
            prompts=prompts,
            classifier=seeded("classifier"),
            labels=episode.labels,
            use_cache=options.use_cache,  # --no-cache: no perception result stored either
        )

    return factory


class Variants(NamedTuple):
    """The selection under ``--instruction``."""

    episodes: list[Episode]
    """The selected episodes that have the variant, with it as their instruction."""
    lacking: list[str]
    """The selected episodes whose info.json has no such variant (not run)."""


def with_instruction(episodes: list[Episode], options: EvalOptions) -> Variants:
    """The selected episodes with the ``--instruction`` variant as their instruction, and
    those without it (recorded in the manifest's ``no_variant``, not run).

    Raises:
        EvalSetupError: no selected episode has the variant.
    """
    key = options.instruction
    if key == "instruction":
        return Variants(episodes, [])
    lacking = [e.id for e in episodes if not str(e.extra.get(key) or "").strip()]
    if len(lacking) == len(episodes):
        more = f" and {len(lacking) - 10} more" if len(lacking) > 10 else ""
        raise EvalSetupError(
            f"--instruction {key}: none of the {len(episodes)} selected episode(s) of "
            f"{options.dataset} has {key!r} in info.json ({', '.join(lacking[:10])}{more}); "
            f"make the variants with `agrivln data mistakes {options.dataset} --out DIR`, or "
            "select other episodes"
        )
    missing = set(lacking)
    return Variants(
        [replace(e, instruction=str(e.extra[key])) for e in episodes if e.id not in missing],
        lacking,
    )


def variant_digest(dataset: Dataset, key: str) -> str:
    """SHA-256 of every episode's ``key`` text: a regenerated A2A-MI never resumes silently."""
    texts = sorted((e.id, str(e.extra.get(key))) for e in dataset.episodes)
    return hashlib.sha256(repr(texts).encode("utf-8")).hexdigest()


def load_prompts(options: EvalOptions) -> PromptSet | None:
    from agrivln.agents import PromptError, load_prompt_folder

    if options.prompts is None:
        return None
    try:
        return load_prompt_folder(options.prompts)
    except PromptError as exc:
        raise EvalSetupError(f"--prompts: {exc}") from None


def translator_spec(options: EvalOptions) -> str | None:
    """The translator's spec when the run translates, else ``None``; refuses a
    ``--translator-llm`` that nothing would use."""
    from agrivln.agents import uses_translator

    used = uses_translator(options.method, options.agent_options)
    if options.translator_llm is not None and not used:
        raise EvalSetupError(
            "--translator-llm is used by --method tara or --agent-option translate=true, "
            f"not by {options.method!r} as set: drop it or switch translation on"
        )
    return (options.translator_llm or options.llm) if used else None


def session_factory(options: EvalOptions, protocol: ProtocolConfig) -> SessionFactory:
    """Sessions of the run's kind: closed loop in the world, or replay under ``protocol``."""
    if not options.closed_loop:
        return lambda episode: ReplaySession(episode, protocol)
    from agrivln.world import ClosedLoopSession, WorldEnv

    truth = uses_world_truth(options)

    def factory(episode: Episode) -> Session:
        return ClosedLoopSession(episode, WorldEnv(size=_frame_size(episode), truth=truth))

    return factory


def classifier_spec(options: EvalOptions) -> str | None:
    """The model the agent option ``classifier_vlm`` names for TEA's segment labels, or
    ``None`` (unset: the decision VLM labels them; ``world:``: the world's own labels)."""
    spec = options.agent_options.get("classifier_vlm")
    return spec if isinstance(spec, str) and spec != "world:" else None


def register_world_truth(options: EvalOptions) -> None:
    """Let ``world:`` perception find replayed frames' ground truth in the run's dataset
    folders (in this process: the driver, or a Ray worker), when an agent option names it."""
    if uses_world_truth(options):
        from agrivln.perception import add_truth_root

        add_truth_root(options.dataset)


def uses_world_truth(options: EvalOptions) -> bool:
    """Whether an agent option names the world's ground truth (``world:``) as perception."""
    return any(
        isinstance(options.agent_options.get(key), str)
        and str(options.agent_options[key]).startswith("world:")
        for key in ("depth_estimator", "segmenter", "classifier_vlm")
    )


def check_closed_loop(episodes: list[Episode], options: EvalOptions) -> None:
    """Refuse up front a selection that cannot run closed loop (every episode would fail)."""
    from agrivln.world import closed_loop_problem

    problems = [p for p in (closed_loop_problem(e) for e in episodes) if p]
    if problems:
        shown = "\n".join(f"  - {p}" for p in problems[:5])
        more = f"\n  ... and {len(problems) - 5} more" if len(problems) > 5 else ""
        raise EvalSetupError(
            f"--closed-loop: {len(problems)} of {len(episodes)} selected episode(s) of "
            f"{options.dataset} cannot run in the world:\n{shown}{more}"
        )


def _frame_size(episode: Episode, default: tuple[int, int] = (640, 360)) -> tuple[int, int]:
    """The size of the dataset's frames, so closed-loop frames match what the agent saw."""
    import io

    from PIL import Image

    if episode.frames is None:
        return default
    try:
        with Image.open(io.BytesIO(episode.frames.jpeg(0))) as image:
            return image.size
    except Exception:
        return default


def _id_list(ids: Sequence[str], limit: int = 10) -> str:
    """``farm_1, farm_2`` (the first ``limit``, then how many more)."""
    shown = ", ".join(ids[:limit])
    return shown + (f" and {len(ids) - limit} more" if len(ids) > limit else "")


def typed_agent_options(given: Mapping[str, Any]) -> dict[str, Any]:
    """The agent options the user gave, converted (``"true"`` -> ``True``), so the manifest
    records values, not spellings (checked already: [`EvalOptions.problems`][])."""
    from agrivln.agents import AgentOptions

    typed = AgentOptions.from_value(dict(given)).to_record()
    return {key: typed[key] for key in given}


@dataclass(frozen=True)
class RunSetup:
    """A checked run, before any model is built.

    Attributes:
        options: the run's options, the agent options typed (``"true"`` -> ``True``).
        protocol: the protocol preset's configuration.
        dataset: the loaded dataset (every usable episode).
        episodes: the selected episodes, with the ``--instruction`` variant as instruction.
        no_variant: the selected episodes without that variant (not run).
        prompts: the run's own prompt files, if any.
        translator: the translator's spec when the run translates.
        classifier: the spec of ``classifier_vlm`` when it names a model.
        needs_llm: whether the method uses the LLM.
        needs_vlm: whether the method uses the VLM.
        sessions: the session factory (replay under ``protocol``, or closed loop).
        blind_fit: the blind timer's fit (``fit=DIR``), as the manifest keeps it, else None.
    """

    options: EvalOptions
    protocol: ProtocolConfig
    dataset: Dataset
    episodes: list[Episode]
    prompts: PromptSet | None
    translator: str | None
    classifier: str | None
    needs_llm: bool
    needs_vlm: bool
    sessions: SessionFactory
    no_variant: list[str] = field(default_factory=list)
    blind_fit: dict[str, Any] | None = None


def fit_blind(options: EvalOptions, dataset: Dataset, log: TextIO) -> dict[str, Any] | None:
    """For ``blind`` with ``fit=DIR``: fit its k on DIR, print it, and return the record the
    manifest keeps (``config.blind_fit``); the run's options then carry ``steps=k``.

    Raises:
        EvalSetupError: both ``steps`` and ``fit`` given, DIR the dataset being evaluated
            (same folder or same episodes), or DIR not a usable dataset.
    """
    from agrivln.agents import fit_blind_steps
    from agrivln.data import DatasetError, dataset_fingerprint

    fit = options.agent_options.get("fit")
    if fit is None or "fit" not in method_info(options.method).own_options:
        return None  # another method given fit=DIR is refused where its agent is made
    if options.agent_options.get("steps") is not None:
        raise EvalSetupError(
            "--agent-option steps and fit both set the blind timer: give one of them"
        )
    folder = Path(str(fit))
    if not folder.is_dir():
        raise EvalSetupError(f"--agent-option fit={fit}: no such dataset folder")
    if folder.resolve() == Path(options.dataset).resolve():
        raise EvalSetupError(
            f"--agent-option fit={fit} is the dataset being evaluated: fitting the timer on "
            "the test episodes would tell it their answers; fit it on another seed"
        )
    try:
        result = fit_blind_steps(folder, options.protocol, cache=options.fit_cache)
    except (DatasetError, ValueError) as exc:
        raise EvalSetupError(f"--agent-option fit={fit}: {exc}") from None
    if result.fingerprint == dataset_fingerprint(dataset):
        raise EvalSetupError(
            f"--agent-option fit={fit} holds the same episodes as --dataset {options.dataset}: "
            "fit the timer on another seed"
        )
    kept = f"; kept in {options.fit_cache}, not fitted again" if result.reused else ""
    print(
        f"blind: fitted on {fit}: {result.steps} FORWARD steps then STOP "
        f"(replay SR {result.sr:.3f} over {result.episodes} episodes there{kept})",
        file=log,
    )
    return result.to_record()


def prepare_run(options: EvalOptions, *, log: TextIO | None = None) -> RunSetup:
    """Check ``options`` and load what the run plays (no model is built, nothing written).

    Raises:
        EvalSetupError: bad flags, an unknown method, a missing model, nothing to run.
    """
    from agrivln.data import load_dataset

    log = log or sys.stderr
    problems = options.problems()
    if problems:
        raise EvalSetupError("; ".join(problems))
    options = replace(options, agent_options=typed_agent_options(options.agent_options))
    if options.ray:
        # Ray workers may run elsewhere (a cluster started by `ray start`, another folder, other
        # nodes): the episodes' frame paths must not depend on the driver's working folder.
        options = replace(options, dataset=Path(options.dataset).resolve())
    protocol = ProtocolConfig.preset(options.protocol)
    needs_llm, needs_vlm = check_method(options.method, options.model_flags)
    if not Path(options.dataset).is_dir():
        raise EvalSetupError(f"--dataset {options.dataset}: no such folder")
    dataset = load_dataset(options.dataset, config=protocol)
    errors = dataset.errors
    if errors:
        print(
            f"{len(dataset.skipped)} episode(s) of {options.dataset} skipped "
            f"({len(errors)} problem(s)); details: agrivln data check {options.dataset}",
            file=log,
        )
        for problem in errors[:20]:
            print(f"  - {problem}", file=log)
        if len(errors) > 20:
            print(f"  ... and {len(errors) - 20} more", file=log)
    if dataset.unlabelled:
        print(
            f"{len(dataset.unlabelled)} episode(s) of {options.dataset} skipped, unscored: "
            f"no label.json ({_id_list(dataset.unlabelled)}); add one to score them",
            file=log,
        )
    if not dataset.episodes:
        unlabelled = (
            f" (every episode is unlabelled, without a label.json: "
            f"{_id_list(dataset.unlabelled)}; add one to score an episode)"
            if dataset.unlabelled and not errors
            else ""
        )
        raise EvalSetupError(f"no usable episode in {options.dataset}{unlabelled}")
    variants = with_instruction(select_episodes(dataset, options), options)
    episodes = variants.episodes
    if variants.lacking:
        print(
            f"--instruction {options.instruction}: {len(variants.lacking)} of "
            f"{len(variants.lacking) + len(episodes)} selected episode(s) have no "
            f"{options.instruction!r} in info.json ({_id_list(variants.lacking)}): not run, "
            "recorded as no_variant in manifest.json (the report compares the others)",
            file=log,
        )
    blind = fit_blind(options, dataset, log)
    if blind is not None:
        options = replace(options, agent_options={**options.agent_options, "steps": blind["steps"]})
    prompts = load_prompts(options)
    translator = translator_spec(options)
    note = method_info(options.method).protocol_note(options.protocol)
    if note is not None:
        print(note, file=log)
    register_world_truth(options)
    sessions = session_factory(options, protocol)
    if options.closed_loop:
        check_closed_loop(episodes, options)
    return RunSetup(
        options,
        protocol,
        dataset,
        episodes,
        prompts,
        translator,
        classifier_spec(options),
        needs_llm,
        needs_vlm,
        sessions,
        variants.lacking,
        blind,
    )


def build_models(
    options: EvalOptions,
    translator: str | None,
    *,
    replicas: Mapping[str, ChatModel] | None = None,
    cache: Any = None,
    use_cache: bool = True,
) -> dict[str, Any]:
    """The run's models by role, as the driver or a Ray worker uses them.

    Args:
        options: the run's options.
        translator: the translator's spec when the run translates.
        replicas: models already standing for a spec (a Ray run's replicated ``hf:`` models):
            used for every role with that spec, never loaded here.
        cache: a response cache (``get``/``put``) every model answers from first; ``None``
            leaves the models as ``options`` build them (their own cache file, or none).
        use_cache: ``False``: no model opens a cache file of its own (a Ray run's models:
            the run's one cache is ``cache``).
    """
    replicas = replicas or {}
    flags = options.model_flags
    if cache is not None or not use_cache:
        flags = replace(flags, use_cache=False)
    needs_llm, needs_vlm = check_method(options.method, flags)
    classifier = classifier_spec(options)
    masked = replace(
        flags,
        llm=None if flags.llm in replicas else flags.llm,
        vlm=None if flags.vlm in replicas else flags.vlm,
    )
    models = _role_models(
        masked,
        needs_llm,
        needs_vlm,
        options.requests_in_flight,
        None if translator in replicas else translator,
        None if classifier in replicas else classifier,
    )
    for role, spec, needed in model_roles(flags, needs_llm, needs_vlm, translator, classifier):
        if needed and spec is not None and spec in replicas:
            models[role] = replicas[spec]
    if cache is not None:
        wrapped: dict[int, Any] = {}
        for role, model in list(models.items()):
            if model is not None:
                models[role] = wrapped.setdefault(id(model), CachedModel(model, cache))
    return models


__all__ = [
    "RunSetup",
    "agent_factory_for",
    "agent_seed",
    "build_models",
    "classifier_spec",
    "load_method_models",
    "prepare_run",
    "register_world_truth",
    "session_factory",
    "uses_world_truth",
    "variant_digest",
]
