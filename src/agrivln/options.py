"""Every option of agrivln's commands, declared once: the machinery, the checks, and the
settings several commands share.

A setting is a field of a frozen options dataclass (``EvalOptions``, ``LiveOptions``,
``TrainOptions``, ``DemoOptions``) declared with [`option`][]: its type, default, flag, help
text and check live there and nowhere else. The command line (``agrivln.cli``), the checks
([`option_problems`][]), a run manifest's ``config`` and the resume comparison are derived
from these declarations. A setting that several commands take (the method, the protocol
preset, the agent options, the concurrency, the model settings of [`ModelFlags`][]) is
declared here once, by a function each options class calls for its field, so that it has one
type, one default, one help text and one check everywhere.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

from agrivln._limits import MAX_REPLY_BYTES, MAX_THREADS, MIN_REPLY_BYTES
from agrivln._secrets import redact_url, url_secrets
from agrivln.agents import METHODS
from agrivln.data import parse_size
from agrivln.models import DEFAULT_IN_FLIGHT
from agrivln.protocol import DEFAULT_PRESET, PRESETS

__all__ = [
    "CACHE_RULE",
    "DEFAULT_CONCURRENCY",
    "MODEL_ROLES",
    "Check",
    "CliForm",
    "ModelFlags",
    "Option",
    "Resume",
    "agent_options_option",
    "at_least_one",
    "base_url_option",
    "base_url_secrets",
    "cache_path_option",
    "concurrency_option",
    "declared_options",
    "max_in_flight_option",
    "method_option",
    "non_negative",
    "option",
    "option_problems",
    "options_model",
    "positive",
    "positive_seconds",
    "progress_option",
    "protocol_option",
    "recorded_settings",
    "request_timeout_option",
    "server_urls",
    "servers_for",
    "size_option",
    "size_text",
    "split_values",
    "use_cache_option",
    "within",
]

T = TypeVar("T")
Check = Callable[[Any], str | None]
"""A check of one value: the problem, as words that follow the flag, or ``None``."""

CliForm = Literal["value", "switch_off", "many", "pairs", "text"]
"""How a flag gives its field's value: ``value`` as typed; ``switch_off``: a flag that sets a
true-by-default field to false (``--no-cache``); ``many``: a repeatable flag whose values may
also be comma-separated (a tuple); ``pairs``: repeatable ``KEY=VALUE`` (a mapping); ``text``:
text that the option's ``parse`` turns into the value (``--size 640x360``)."""

Resume = Literal["compared", "runtime", "elsewhere"]
"""The part a setting plays when a run folder is resumed: ``compared`` (a change blocks the
resume unless ``--force``), ``runtime`` (how the run goes, not what it answers: never compared),
``elsewhere`` (recorded in its own manifest field, which the manifest comparison compares)."""

DEFAULT_CONCURRENCY = DEFAULT_IN_FLIGHT
"""Episodes in flight at once by default (``--concurrency``); the requests in flight per model
backend default to the concurrency (``--max-in-flight``)."""


@dataclass(frozen=True)
class Option:
    """How one setting is given, checked and recorded.

    Attributes:
        flag: the command-line flag (``--concurrency``).
        help: the flag's help text.
        check: the check of the value (``None``: any value of the type).
        recorded: whether a run manifest's ``config`` records it (under the field's name).
        resume: its part on resume (see [`Resume`][]).
        form: how the flag gives the value (see [`CliForm`][]).
        metavar: the placeholder shown in ``--help``.
        to_record: how the manifest's ``config`` writes the value (``None``: as it is).
        parse: for ``text``: the value of the flag's text (raises ``ValueError`` with the
            reason); ``show`` writes a value back as that text (the default in ``--help``).
        positional: a command-line argument, not a flag (``agrivln data check DIR``); its
            ``flag`` is the name it is shown and refused under (``DIRECTORY``).
    """

    flag: str
    help: str
    check: Check | None = None
    recorded: bool = False
    resume: Resume = "runtime"
    form: CliForm = "value"
    metavar: str | None = None
    to_record: Callable[[Any], Any] | None = None
    parse: Callable[[str], Any] | None = None
    show: Callable[[Any], str] | None = None
    positional: bool = False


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
    parse: Callable[[str], Any] | None = None,
    show: Callable[[Any], str] | None = None,
    positional: bool = False,
) -> Any:
    """A dataclass field declared with its [`Option`][] (no default: the flag is required)."""
    meta = {
        "option": Option(
            flag, help, check, recorded, resume, form, metavar, to_record, parse, show, positional
        )
    }
    if default_factory is not None:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@typing.dataclass_transform(frozen_default=True, kw_only_default=True, field_specifiers=(option,))
def options_model(cls: type[T]) -> type[T]:
    """A frozen, keyword-only dataclass whose fields are declared with [`option`][]
    (keyword-only, so that a subclass may add required fields after inherited defaults)."""
    return dataclass(frozen=True, kw_only=True)(cls)


def declared_options(cls: type) -> list[tuple[dataclasses.Field[Any], Option]]:
    """The fields of the dataclass ``cls`` with their [`Option`][], in declaration order."""
    return [(f, f.metadata["option"]) for f in dataclasses.fields(cls) if "option" in f.metadata]


def recorded_settings(value: object) -> dict[str, Any]:
    """Every setting of a declared-options instance that a run manifest's ``config`` records,
    under its field's name (each written by its option's ``to_record``)."""
    return {
        f.name: opt.to_record(getattr(value, f.name)) if opt.to_record else getattr(value, f.name)
        for f, opt in declared_options(type(value))
        if opt.recorded
    }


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


def non_negative(value: float | None) -> str | None:
    """A number that must be 0 or more when set."""
    if value is not None and value < 0:
        return f"must be 0 or more (got {value})"
    return None


def positive(unit: str) -> Check:
    """A number of ``unit`` that must be positive when set."""

    def check(value: Any) -> str | None:
        if value is not None and not (isinstance(value, int | float) and value > 0):
            return f"must be a positive number of {unit} (got {value})"
        return None

    return check


def within(low: float, high: float, unit: str = "") -> Check:
    """A number that must lie in ``[low, high]`` when set."""
    suffix = f" {unit}" if unit else ""

    def check(value: Any) -> str | None:
        if value is not None and not low <= value <= high:
            return f"must be between {low:g} and {high:g}{suffix} (got {value})"
        return None

    return check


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


def _reply_bytes_problem(value: int | None) -> str | None:
    if value is not None and value < MIN_REPLY_BYTES:
        return (
            f"must be at least {MIN_REPLY_BYTES} bytes, room for a reply's envelope (got {value})"
        )
    return None


def split_values(values: tuple[str, ...]) -> tuple[str, ...]:
    """Values of a repeatable flag, each also split at commas (``--scenes farm,forest``)."""
    return tuple(v.strip() for value in values for v in value.split(",") if v.strip())


def size_text(size: tuple[int, int]) -> str:
    """``(640, 360)`` written as a ``--size`` is given: ``640x360``."""
    return f"{size[0]}x{size[1]}"


def _rendered_size_problem(size: tuple[int, int]) -> str | None:
    from agrivln.world import frame_size_problem

    return frame_size_problem(size)


# ------------------------------------------------------------------------------- shared settings
def size_option(*, default: tuple[int, int], help: str, rendered: bool = False) -> Any:
    """``--size WIDTHxHEIGHT``: a frame size, read by the one parser of sizes
    ([`parse_size`][agrivln.data.parse_size]); ``rendered``: frames the world renders,
    so within its smallest and largest frame."""
    return option(
        default=default,
        flag="--size",
        help=help,
        check=_rendered_size_problem if rendered else None,
        form="text",
        parse=parse_size,
        show=size_text,
    )


def method_option() -> Any:
    """``--method``: one of the method table's names (required)."""
    return option(
        flag="--method",
        help=f"The method: {', '.join(METHODS)}.",
        check=_known_method,
        resume="elsewhere",
    )


def protocol_option() -> Any:
    """``--protocol``: the protocol preset."""
    return option(
        default=DEFAULT_PRESET,
        flag="--protocol",
        help=f"Protocol preset: {' or '.join(PRESETS)}.",
        check=_known_preset,
        resume="elsewhere",
    )


def agent_options_option() -> Any:
    """``--agent-option KEY=VALUE``: the agent's settings (``AgentOptions``)."""
    return option(
        flag="--agent-option",
        help="KEY=VALUE agent setting, repeatable (e.g. stop_guard=true, temperature=0.2).",
        check=_agent_options_problem,
        recorded=True,
        resume="compared",
        form="pairs",
        metavar="KEY=VALUE",
        default_factory=dict,
    )


def concurrency_option() -> Any:
    """``--concurrency``: episodes in flight at once."""
    return option(
        default=DEFAULT_CONCURRENCY,
        flag="--concurrency",
        help="Episodes in flight at once.",
        check=at_least_one,
        recorded=True,
    )


def max_in_flight_option() -> Any:
    """``--max-in-flight``: requests in flight per model backend (``None``: the concurrency)."""
    return option(
        default=None,
        flag="--max-in-flight",
        help="Most requests in flight per model backend (default: the concurrency).",
        check=at_least_one,
        recorded=True,
    )


def progress_option() -> Any:
    """``--no-progress``: no progress bar."""
    return option(default=True, flag="--no-progress", help="No progress bar.", form="switch_off")


CACHE_RULE = (
    "A command that calls a model reads and writes the response cache unless --no-cache is "
    "given; --cache PATH names its file. --no-cache means no stored answer of any kind: no "
    "model reply and no per-frame perception result (depth, segments) is read or written."
)
"""The one rule of ``--cache`` and ``--no-cache`` (``docs/models.md``, "The response cache");
``agrivln models check`` is the one command whose cache is off unless ``--cache PATH`` is
given, and its help says why."""


def use_cache_option() -> Any:
    """``--no-cache``: no stored answer of any kind ([`CACHE_RULE`][])."""
    return option(
        default=True,
        flag="--no-cache",
        help="No stored answer of any kind: neither read nor write the response cache or the "
        "per-frame perception cache.",
        recorded=True,
        form="switch_off",
    )


def cache_path_option(*, off_unless_given: str | None = None) -> Any:
    """``--cache PATH``: the response-cache file (the models' default when unset).

    Args:
        off_unless_given: for a command whose cache is off unless ``--cache`` is given
            (``agrivln models check``), why it must differ from the rule ([`CACHE_RULE`][]);
            its help says so.
    """
    help = "Response-cache file (default: $AGRIVLN_CACHE or the user cache folder)."
    if off_unless_given is not None:
        help = f"Use the response cache at PATH; off without it here: {off_unless_given}."
    return option(default=None, flag="--cache", help=help, recorded=True, metavar="PATH")


def request_timeout_option() -> Any:
    """``--request-timeout``: seconds per model request attempt."""
    return option(
        default=None,
        flag="--request-timeout",
        help="Per-attempt model timeout in SECONDS.",
        check=positive_seconds,
        recorded=True,
    )


# ------------------------------------------------------------------------------- model flags
MODEL_ROLES = ("llm", "vlm", "translator")
"""The roles a model plays in a run; ``--base-url ROLE=URL`` gives one role its servers."""


def _role_and_url(value: str) -> tuple[str | None, str]:
    """``ROLE=URL`` split (a ``ROLE`` is a name before the first ``=``:
    ``http://h/v1?key=abc`` is a URL); a plain URL has no role."""
    head, sep, url = value.partition("=")
    if sep and head.strip().isidentifier():
        return head.strip(), url.strip()
    return None, value.strip()


def server_urls(given: str | Sequence[str] | None) -> tuple[str, ...]:
    """``--base-url``'s values as a tuple (each also split at commas); one URL given as a
    string (a library caller's) is one value. An empty one is kept, for the check to refuse:
    ``--base-url "$URL"`` with ``URL`` unset must not send the run to the prefix's default
    server."""
    values = (given,) if isinstance(given, str) else tuple(given or ())
    return tuple(v.strip() for value in values for v in value.split(","))


def servers_for(values: Sequence[str], role: str | None) -> tuple[str, ...]:
    """The server URLs of ``role`` among ``--base-url``'s values: those given as
    ``ROLE=URL``, else the plain ones (``role`` ``None``: the plain ones)."""
    pairs = [_role_and_url(v) for v in values]
    own = tuple(url for r, url in pairs if r is not None and r == role)
    return own or tuple(url for r, url in pairs if r is None)


def _base_url_check(roles: tuple[str, ...]) -> Check:
    """The check of ``--base-url`` for a command whose models play ``roles``."""
    allowed = (
        f"ROLE=URL with ROLE one of {', '.join(roles)}" if roles else "no ROLE= (one model here)"
    )

    def check(values: tuple[str, ...]) -> str | None:
        for value in values:
            role, url = _role_and_url(value)
            shown = _redacted(value)  # a key in the URL is never printed
            if role is not None and role not in roles:
                return f"{shown!r} names the role {role!r}: give URL, or {allowed}"
            if not url:
                return f"{shown!r} names no URL: give URL, or {allowed}"
            scheme = url.partition("://")[0].lower() if "://" in url else "http"
            if scheme not in ("http", "https"):
                return f"{shown!r} is not an http:// or https:// URL"
        return None

    return check


def base_url_option(*, roles: tuple[str, ...] = MODEL_ROLES, each: bool = False) -> Any:
    """``--base-url``: the model servers, repeatable, with one help text, one reading
    ([`server_urls`][], [`servers_for`][]) and one check wherever it appears.

    Args:
        roles: the roles of the command's models that ``ROLE=URL`` may name (none: one model,
            only plain URLs).
        each: every server is asked in turn (``agrivln models check``), not balanced.
    """
    several = (
        "repeat it to check several servers (each is asked in turn)"
        if each
        else "repeat it for several servers of one model (calls go to the one with the fewest "
        "in flight, a failing one is left out for a while)"
    )
    per_role = (
        f", or give ROLE=URL ({', '.join(f'{r}=' for r in roles)}) for one role" if roles else ""
    )
    return option(
        default=(),
        flag="--base-url",
        help=f"Server URL of the models (else OPENAI_BASE_URL etc.); {several}{per_role}.",
        check=_base_url_check(roles),
        recorded=True,
        form="many",
        metavar="URL",
        to_record=_base_url_record,
    )


def _base_url_record(values: tuple[str, ...]) -> str | list[str] | None:
    """One URL is recorded as a string (as before several were possible), none as null;
    credentials in a URL (user information, key-like query parameters) as ``***``, so the
    manifest holds no secret and a resume compares the redacted form."""
    if not values:
        return None
    shown = [_redacted(value) for value in values]
    return shown[0] if len(shown) == 1 else shown


def base_url_secrets(recorded: object) -> list[str]:
    """The credentials a manifest's recorded ``config.base_url`` holds (a folder made before
    redaction recorded them as given; none once redacted), for ``scrub``."""
    values = [recorded] if isinstance(recorded, str) else recorded
    if not isinstance(values, list):
        return []
    return [s for v in values if isinstance(v, str) for s in url_secrets(_role_and_url(v)[1])]


def _redacted(value: str) -> str:
    role, url = _role_and_url(value)
    shown = redact_url(url)
    if shown == url:  # no credentials: recorded as given (a resume of an older run matches)
        return value
    return shown if role is None else f"{role}={shown}"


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
    base_url: tuple[str, ...] = base_url_option()
    use_cache: bool = use_cache_option()
    cache_path: Path | None = cache_path_option()
    request_timeout_s: float | None = request_timeout_option()
    max_reply_bytes: int | None = option(
        default=None,
        flag="--max-reply-bytes",
        help=f"Most BYTES of one model reply body read (default {MAX_REPLY_BYTES:,}); a longer "
        "body is cut while it streams in and the reply is recorded as truncated.",
        check=_reply_bytes_problem,
        recorded=True,
    )
    backoff_base_s: float | None = field(default=None)
    """The models' first retry delay (`agrivln.models.ModelSettings.backoff_base_s`: it doubles
    at each retry, with jitter); ``None`` keeps its default. A setting of library callers (a
    test whose server answers faults at once sets 0), not a flag."""

    def __post_init__(self) -> None:
        # One URL given as a string (library callers, as before the flag repeated).
        object.__setattr__(self, "base_url", server_urls(self.base_url))

    def servers_for(self, role: str) -> tuple[str, ...]:
        """The server URLs of ``role``: those given as ``ROLE=URL``, else the plain ones."""
        return servers_for(self.base_url, role)

    @property
    def model_flags(self) -> ModelFlags:
        """Only the model settings (of a subclass's options, for example)."""
        return ModelFlags(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(ModelFlags)}
        )


# ------------------------------------------------------------------------------- train
def _datasets_problem(value: tuple[Path, ...]) -> str | None:
    return None if value else "is needed at least once (a dataset DIR to learn from)"


def _threads_problem(value: int) -> str | None:
    if not 1 <= value <= MAX_THREADS:
        return f"must be from 1 to {MAX_THREADS} (got {value})"
    return None


def _positive_lr(value: float) -> str | None:
    return None if value > 0 else f"must be positive (got {value})"


@options_model
class TrainOptions:
    """One ``agrivln train`` invocation and the model's shape: the fields declared with
    [`option`][] are its flags (the command line is derived from them), the others settings
    of the library call. Declared here, not in ``agrivln.train``, so that the command line
    knows its flags without torch (``agrivln.train`` re-exports it)."""

    datasets: tuple[Path, ...] = option(
        flag="--dataset",
        help="A2A-format dataset folder to learn from (repeatable).",
        check=_datasets_problem,
        form="many",
    )
    """A2A-format dataset folders to learn from (``--dataset``, repeatable)."""
    out: Path = option(
        flag="--out", help="Run folder: checkpoint, history, curve, policy.onnx; resumed."
    )
    """The run folder (``--out``): checkpoint, history, curve, exported policy; resumed."""
    val: Path | None = option(
        default=None, flag="--val", help="Dataset scored in replay (SR, NE) after every epoch."
    )
    """A dataset scored in replay (SR, NE) after every epoch (``--val``); picks the best epoch."""
    epochs: int = option(
        default=20, flag="--epochs", help="Passes over the training episodes.", check=at_least_one
    )
    """Passes over the training episodes (``--epochs``)."""
    seed: int = option(
        default=0, flag="--seed", help="Seed of weights, episode order, augmentation."
    )
    """Seed of the weights, the order of episodes and the augmentation (``--seed``)."""
    batch_episodes: int = option(
        default=4, flag="--batch-episodes", help="Episodes per update.", check=at_least_one
    )
    """Episodes per optimisation step (``--batch-episodes``)."""
    lr: float = option(default=2e-3, flag="--lr", help="Adam learning rate.", check=_positive_lr)
    """Adam learning rate (``--lr``)."""
    threads: int = option(
        default=1, flag="--threads", help="CPU threads of torch.", check=_threads_problem
    )
    """CPU threads of torch (``--threads``); one is fastest on a shared machine, and the
    weights depend on the seed and this."""
    width: int = 128
    """Model input width (frames are resized with area interpolation)."""
    height: int = 72
    """Model input height."""
    max_tokens: int = 112
    """Instruction words the model reads (the first ones; the world writes at most 99)."""
    hidden_size: int = 128
    """Size of the recurrent state over the episode's steps."""
    min_word_count: int = 2
    """A word enters the vocabulary when the training instructions hold it this often."""
    stop_lead_steps: int = 2
    """Steps before T_stop also labelled ``[STOP]``: stopping 0.4 s early is still a success,
    one step late never is (the scan of spec §4 looks only up to T_stop)."""
    flip: bool = True
    """Mirror half the episodes (image flipped, LEFT/RIGHT swapped in actions and words)."""
    augment: bool = True
    """Change each episode's light and colour a little every epoch (brightness, contrast,
    channel gains small enough that a colour stays the colour the words name)."""
    language: bool = option(
        default=True,
        flag="--no-language",
        help="Train the language-free ablation (compact-nolang): no instruction goes in.",
        form="switch_off",
    )
    """Read the instruction (``--no-language`` trains the language-free ablation: the same
    network with no words in, its policy exported without a ``tokens`` input)."""
    aux_weight: float = option(
        default=0.5,
        flag="--aux-weight",
        help="Weight of the world-labelled auxiliary targets (goal in view, its bearing and "
        "distance, its name, free ground ahead); 0 turns them off.",
        check=within(0, 100),
    )
    """Weight of the auxiliary targets the world labels (``--aux-weight``; 0 turns them off):
    where the named goal is in the frame, its colour and kind from the words, its distance,
    the free ground ahead."""
    word_dropout: float = 0.1
    """Share of instruction words replaced by ``<unk>`` in training, so no single word
    carries an episode (in [0, 1))."""
    rename_share: float = option(
        default=0.0,
        flag="--rename-share",
        help="Share of episodes per epoch given the other goal's instruction of their layout "
        "with the goal's name replaced by theirs (only the name says where to go).",
        check=within(0, 1),
    )
    """Share of the episodes of each epoch given the instruction of the other goal of their
    layout, its goal's name replaced by theirs (``--rename-share``): the route words then
    describe another walk and only the name says where to go."""
    name: str = option(default="compact", flag="--name", help="The policy's name in its metadata.")
    """The policy's name in its metadata (``--name``)."""
    dagger_rounds: int = option(
        default=0,
        flag="--dagger-rounds",
        help="Closed-loop rounds (DAgger with the world's expert) after --epochs.",
        check=non_negative,
    )
    """Closed-loop rounds after the ``epochs`` of behaviour cloning (``--dagger-rounds``): the
    policy drives the robot in the world and the world's expert labels the states it reached.
    With rounds, the exported policy is the last epoch's. A finished run resumes with more
    rounds (the same ``--epochs``)."""
    dagger_episodes: int = option(
        default=120,
        flag="--dagger-episodes",
        help="Training episodes driven in the world per round.",
        check=at_least_one,
    )
    """Training episodes driven in each round (``--dagger-episodes``)."""
    dagger_epochs: int = option(
        default=3, flag="--dagger-epochs", help="Epochs after each round.", check=at_least_one
    )
    """Epochs over the grown training set after each round (``--dagger-epochs``)."""
    progress: bool = progress_option()
    """Show a progress bar (``--no-progress`` hides it)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "datasets", tuple(Path(p) for p in self.datasets))

    @property
    def total_epochs(self) -> int:
        """Behaviour-cloning epochs plus the epochs of every closed-loop round."""
        return self.epochs + self.dagger_rounds * self.dagger_epochs

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        record = asdict(self)
        record["datasets"] = [str(p) for p in self.datasets]
        record["out"] = str(self.out)
        record["val"] = None if self.val is None else str(self.val)
        return record
