"""The settings of ``agrivln eval``, each declared once.

Every field of :class:`EvalOptions` carries an :class:`Option`: its flag, help text, check and
the part it plays in the run folder (recorded in the manifest's ``config`` or not; compared on
resume or a runtime setting). The command line (``agrivln eval``'s flags), the manifest's
``config``, the resume comparison (:data:`RUNTIME_KEYS`) and the checks are all derived from
these declarations, so a new setting is one field.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

from agrivln._limits import MAX_REPLY_BYTES, MIN_REPLY_BYTES
from agrivln.agents import METHODS
from agrivln.protocol import DEFAULT_PRESET, PRESETS

T = TypeVar("T")
Check = Callable[[Any], str | None]
"""A check of one value: the problem, as words that follow the flag, or ``None``."""

CliForm = Literal["value", "switch_off", "many", "pairs"]
"""How a flag gives its field's value: ``value`` as typed; ``switch_off``: a flag that sets a
true-by-default field to false (``--no-cache``); ``many``: a repeatable flag whose values may
also be comma-separated (a tuple); ``pairs``: repeatable ``KEY=VALUE`` (a mapping)."""

Resume = Literal["compared", "runtime", "elsewhere"]
"""The part a setting plays when a run folder is resumed: ``compared`` (a change blocks the
resume unless ``--force``), ``runtime`` (how the run goes, not what it answers: never compared),
``elsewhere`` (recorded in its own manifest field, which :func:`compare_manifests` compares)."""


@dataclass(frozen=True)
class Option:
    """How one setting is given, checked and recorded.

    Attributes:
        flag: the command-line flag (``--concurrency``).
        help: the flag's help text.
        check: the check of the value (``None``: any value of the type).
        recorded: whether the manifest's ``config`` records it (under the field's name).
        resume: its part on resume (see :data:`Resume`).
        form: how the flag gives the value (see :data:`CliForm`).
        metavar: the placeholder shown in ``--help``.
        to_record: how the manifest's ``config`` writes the value (``None``: as it is).
    """

    flag: str
    help: str
    check: Check | None = None
    recorded: bool = False
    resume: Resume = "runtime"
    form: CliForm = "value"
    metavar: str | None = None
    to_record: Callable[[Any], Any] | None = None


def option(
    *,
    default: Any = dataclasses.MISSING,
    flag: str,
    help: str,
    check: Check | None = None,
    recorded: bool = False,
    resume: Resume = "runtime",
    form: CliForm = "value",
    metavar: str | None = None,
    default_factory: Callable[[], Any] | None = None,
    to_record: Callable[[Any], Any] | None = None,
) -> Any:
    """A dataclass field declared with its :class:`Option` (no default: the flag is required)."""
    meta = {"option": Option(flag, help, check, recorded, resume, form, metavar, to_record)}
    if default_factory is not None:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@typing.dataclass_transform(frozen_default=True, kw_only_default=True, field_specifiers=(option,))
def options_model(cls: type[T]) -> type[T]:
    """A frozen, keyword-only dataclass whose fields are declared with :func:`option`
    (keyword-only, so that a subclass may add required fields after inherited defaults)."""
    return dataclass(frozen=True, kw_only=True)(cls)


def declared_options(cls: type) -> list[tuple[dataclasses.Field[Any], Option]]:
    """The fields of the dataclass ``cls`` with their :class:`Option`, in declaration order."""
    return [(f, f.metadata["option"]) for f in dataclasses.fields(cls) if "option" in f.metadata]


def option_problems(value: object) -> list[str]:
    """Every problem of a declared-options dataclass instance, each ``"<flag> <problem>"``."""
    problems = []
    for f, opt in declared_options(type(value)):
        if opt.check is not None:
            problem = opt.check(getattr(value, f.name))
            if problem:
                problems.append(f"{opt.flag} {problem}")
    return problems


# ------------------------------------------------------------------------------- checks
def at_least_one(value: int | None) -> str | None:
    """A count that must be at least 1 when set (episodes in flight, requests, a limit)."""
    if value is not None and value < 1:
        return f"must be at least 1 (got {value})"
    return None


def positive_seconds(value: float | None) -> str | None:
    """A duration that must be positive when set."""
    if value is not None and not value > 0:
        return f"must be a positive number of seconds (got {value})"
    return None


def _reply_bytes_problem(value: int | None) -> str | None:
    if value is not None and value < MIN_REPLY_BYTES:
        return (
            f"must be at least {MIN_REPLY_BYTES} bytes, room for a reply's envelope (got {value})"
        )
    return None


def _non_negative(value: float) -> str | None:
    if value < 0:
        return f"must be 0 or more (got {value})"
    return None


def _known_method(value: str) -> str | None:
    from agrivln.agents import method_info

    try:
        method_info(value)
    except ValueError as exc:
        return f"is refused: {exc}"
    return None


def _known_preset(value: str) -> str | None:
    from agrivln.protocol import ProtocolConfig

    try:
        ProtocolConfig.preset(value)
    except ValueError as exc:
        return f"is refused: {exc}"
    return None


def _agent_options_problem(value: Mapping[str, Any]) -> str | None:
    from agrivln.agents import AgentOptions

    try:
        AgentOptions.from_value(dict(value))
    except (TypeError, ValueError) as exc:
        return f"is refused: {exc}"
    return None


def _known_instruction(value: str) -> str | None:
    from agrivln.data import INSTRUCTION_KEYS

    if value not in INSTRUCTION_KEYS:
        return (
            f"{value!r}: use instruction (the original) or an A2A-MI variant: "
            f"{', '.join(INSTRUCTION_KEYS[1:])}"
        )
    return None


def _split(values: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(v.strip() for value in values for v in value.split(",") if v.strip())


MODEL_ROLES = ("llm", "vlm", "translator")
"""The roles a model plays in a run; ``--base-url ROLE=URL`` gives one role its servers."""


def _role_and_url(value: str) -> tuple[str | None, str]:
    role, sep, url = value.partition("=")
    if sep and role.strip() in MODEL_ROLES:
        return role.strip(), url.strip()
    return None, value.strip()


def _base_url_problem(values: tuple[str, ...]) -> str | None:
    for value in values:
        _role, url = _role_and_url(value)
        if not url:
            return f"{value!r} names no URL (give URL, or ROLE=URL with ROLE one of {', '.join(MODEL_ROLES)})"
    return None


def _base_url_record(values: tuple[str, ...]) -> str | list[str] | None:
    """One URL is recorded as a string (as before several were possible), none as null."""
    if not values:
        return None
    return values[0] if len(values) == 1 else list(values)


class EvalSetupError(RuntimeError):
    """A run that cannot start (bad flags, unknown method, empty selection); says what to do."""


@options_model
class ModelFlags:
    """The model settings of every command that runs an agent (``agrivln eval``,
    ``agrivln live``), each declared once."""

    llm: str | None = option(
        default=None,
        flag="--llm",
        help="Decomposition model, e.g. openai:gpt-4.1-mini.",
        resume="elsewhere",
    )
    vlm: str | None = option(
        default=None,
        flag="--vlm",
        help="Decision model, e.g. openai:gpt-4.1-mini.",
        resume="elsewhere",
    )
    base_url: tuple[str, ...] = option(
        default=(),
        flag="--base-url",
        help="Server URL of the models (else OPENAI_BASE_URL etc.); repeat it for several "
        "servers of one model (calls go to the one with the fewest in flight, a failing one is "
        "left out for a while), or give ROLE=URL (llm=, vlm=, translator=) for one role.",
        check=_base_url_problem,
        recorded=True,
        form="many",
        to_record=_base_url_record,
    )
    use_cache: bool = option(
        default=True,
        flag="--no-cache",
        help="Do not read or write the response cache.",
        recorded=True,
        form="switch_off",
    )
    cache_path: Path | None = option(
        default=None, flag="--cache", help="Response-cache file.", recorded=True
    )
    request_timeout_s: float | None = option(
        default=None,
        flag="--request-timeout",
        help="Per-attempt model timeout in SECONDS.",
        check=positive_seconds,
        recorded=True,
    )
    max_reply_bytes: int | None = option(
        default=None,
        flag="--max-reply-bytes",
        help=f"Most BYTES of one model reply body read (default {MAX_REPLY_BYTES:,}); a longer "
        "body is cut while it streams in and the reply is recorded as truncated.",
        check=_reply_bytes_problem,
        recorded=True,
    )

    def __post_init__(self) -> None:
        # One URL given as a string (library callers, as before the flag repeated).
        given = self.base_url
        urls = (given,) if isinstance(given, str) else tuple(given or ())
        object.__setattr__(self, "base_url", _split(urls))

    def servers_for(self, role: str) -> tuple[str, ...]:
        """The server URLs of ``role``: those given as ``ROLE=URL``, else the plain ones."""
        pairs = [_role_and_url(v) for v in self.base_url]
        own = tuple(url for r, url in pairs if r == role)
        return own or tuple(url for r, url in pairs if r is None)

    def check(self) -> None:
        """Refuse values no model could use.

        Raises:
            EvalSetupError: naming each flag whose value fails its check.
        """
        problems = option_problems(self)
        if problems:
            raise EvalSetupError("; ".join(problems))

    @property
    def model_flags(self) -> ModelFlags:
        """Only the model settings (of a subclass's options, for example)."""
        return ModelFlags(
            **{f.name: getattr(self, f.name) for f, _ in declared_options(ModelFlags)}
        )


@options_model
class EvalOptions(ModelFlags):
    """The settings of one ``agrivln eval`` invocation: one field per flag, each declared with
    its flag, help, check and record (:class:`Option`); the model settings are those of
    :class:`ModelFlags`. ``scenes`` and ``episodes`` given comma-separated are split."""

    dataset: Path = option(flag="--dataset", help="A2A-format dataset folder.", resume="elsewhere")
    method: str = option(
        flag="--method",
        help=f"The method: {', '.join(METHODS)}.",
        check=_known_method,
        resume="elsewhere",
    )
    out: Path = option(flag="--out", help="Run folder; an existing one is resumed.")
    concurrency: int = option(
        default=8,
        flag="--concurrency",
        help="Episodes in flight at once.",
        check=at_least_one,
        recorded=True,
    )
    max_in_flight: int | None = option(
        default=None,
        flag="--max-in-flight",
        help="Most requests in flight per model backend (default: the concurrency).",
        check=at_least_one,
        recorded=True,
    )
    protocol: str = option(
        default=DEFAULT_PRESET,
        flag="--protocol",
        help=f"Protocol preset: {' or '.join(PRESETS)}.",
        check=_known_preset,
        resume="elsewhere",
    )
    scenes: tuple[str, ...] = option(
        default=(),
        flag="--scenes",
        help="Only these scenes (repeat the flag or separate with commas).",
        recorded=True,
        form="many",
    )
    episodes: tuple[str, ...] = option(
        default=(),
        flag="--episodes",
        help="Only these episode ids (repeat or comma-separate).",
        recorded=True,
        form="many",
    )
    limit: int | None = option(
        default=None, flag="--limit", help="At most N episodes.", check=at_least_one, recorded=True
    )
    seed: int = option(
        default=0,
        flag="--seed",
        help="Run seed (each episode's seed derives from it).",
        recorded=True,
        resume="compared",
    )
    official_layout: bool = option(
        default=False,
        flag="--official-layout",
        help="Also write predict.json, log.json, STL.json per episode.",
        recorded=True,
    )
    closed_loop: bool = option(
        default=False,
        flag="--closed-loop",
        help="Run in the synthetic world (closed loop) instead of replay.",
        resume="elsewhere",
    )
    force: bool = option(
        default=False, flag="--force", help="Continue a run folder made with other settings."
    )
    progress: bool = option(
        default=True, flag="--no-progress", help="No progress bar.", form="switch_off"
    )
    agent_options: Mapping[str, Any] = option(
        flag="--agent-option",
        help="KEY=VALUE agent setting, repeatable (e.g. stop_guard=true, temperature=0.2).",
        check=_agent_options_problem,
        recorded=True,
        resume="compared",
        form="pairs",
        metavar="KEY=VALUE",
        default_factory=dict,
    )

    translator_llm: str | None = option(
        default=None,
        flag="--translator-llm",
        help="T-araVLN's translator model (--method tara or translate=true); default: the "
        "--llm model.",
        resume="elsewhere",
    )
    instruction: str = option(
        default="instruction",
        flag="--instruction",
        help="Which instruction the agents get: instruction (the original) or an A2A-MI variant "
        "MIa, MIn, MIv (made by agrivln data mistakes).",
        check=_known_instruction,
        recorded=True,
        resume="compared",
    )
    prompts: Path | None = option(
        default=None,
        flag="--prompts",
        help="Folder of your own prompt files: NAME.txt replaces the shipped template NAME "
        "(agrivln prompts lists them); their hashes are compared on resume.",
        recorded=True,
    )

    ray: bool = option(
        default=False,
        flag="--ray",
        help="Play the episodes as Ray tasks on a cluster (--ray-address, else RAY_ADDRESS, "
        "else a local one); this process stays the only writer of the run folder. Needs "
        "pip install 'agrivln[ray]'.",
    )
    ray_address: str | None = option(
        default=None,
        flag="--ray-address",
        help="The Ray cluster to join (for example ray://head:10001 or auto); implies --ray.",
    )
    replicas: int | None = option(
        default=None,
        flag="--replicas",
        help="With --ray: load each hf: model N times, as Ray actors; calls go to the least "
        "busy replica.",
        check=at_least_one,
    )
    replica_gpus: float = option(
        default=1.0,
        flag="--replica-gpus",
        help="GPUs per replica (fractions share a GPU, 0 runs on CPU).",
        check=_non_negative,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.ray_address is not None:
            object.__setattr__(self, "ray", True)
        object.__setattr__(self, "scenes", _split(tuple(self.scenes)))
        object.__setattr__(self, "episodes", _split(tuple(self.episodes)))

    @property
    def requests_in_flight(self) -> int:
        """The per-backend request bound: ``max_in_flight``, else the concurrency."""
        return self.max_in_flight if self.max_in_flight is not None else self.concurrency

    def problems(self) -> list[str]:
        """Every setting that fails its check, as ``"<flag> <problem>"``."""
        problems = option_problems(self)
        if self.replicas is not None and not self.ray:
            problems.append("--replicas needs --ray (the replicas are Ray actors)")
        return problems

    def config_record(self) -> dict[str, Any]:
        """The manifest's ``config``: every recorded setting under its field's name."""
        from agrivln.evaluation._files import jsonable

        return {
            f.name: jsonable(
                opt.to_record(getattr(self, f.name)) if opt.to_record else getattr(self, f.name)
            )
            for f, opt in declared_options(type(self))
            if opt.recorded
        }


CONFIG_DEFAULTS: dict[str, Any] = {
    f.name: f.default
    for f, opt in declared_options(EvalOptions)
    if opt.recorded and f.default is not dataclasses.MISSING
}
"""The default of each recorded setting that has one: a run folder made before a setting
existed resumes as if it had been made with that setting's default."""

RUNTIME_KEYS: frozenset[str] = frozenset(
    f.name for f, opt in declared_options(EvalOptions) if opt.resume == "runtime"
)
"""``config`` keys that change how a run goes, not what it answers; not compared on resume.

Derived from :class:`EvalOptions`. Selection keys (``scenes``, ``episodes``, ``limit``) are
among them so that a run can be continued, or shared between runners, by episode ranges.
"""
