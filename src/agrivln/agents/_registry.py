"""The methods, one table: for each, how its agent is made, what it needs and what it is.

Every other place that knows about methods reads [`METHOD_TABLE`][]: [`make_agent`][],
``--method``'s choices and help, ``agrivln prompts``, the model roles a run loads, the
protocol note of a run, and the method list of the manual (docs/agents.md). Adding a method
is adding one [`MethodInfo`][] entry (docs/development.md, "Adding a method"); no code
outside this table branches on a method's name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from agrivln.agents._base import Agent
from agrivln.agents._baselines import MAX_BLIND_STEPS, BlindAgent, ExpertAgent
from agrivln.agents._compact import SHIPPED_CHECKPOINTS, CompactAgent
from agrivln.agents._depth_hint import DepthHint
from agrivln.agents._methods import (
    AgriVLNAgent,
    DILLMAgent,
    RandomAgent,
    SIAAgent,
    VLMAgent,
)
from agrivln.agents._options import AgentOptions
from agrivln.agents._prompts import PromptSet
from agrivln.agents._traversability import AlarmSettings, TraversabilityAlarm
from agrivln.data import LabelInterval
from agrivln.models import ChatModel
from agrivln.perception import ROBOT_DESCRIPTIONS

__all__ = [
    "DEFAULT_DEPTH_ESTIMATOR",
    "METHODS",
    "METHOD_TABLE",
    "MODULES",
    "AgentParts",
    "MethodInfo",
    "Module",
    "make_agent",
    "method_info",
    "method_options",
    "methods_using",
    "perception_settings",
    "uses_translator",
]

Module = Literal["translate", "mistake_check", "depth", "traversability"]
"""The agent options that switch a module of AgriVLN on: T-araVLN's translator
(``translate``), IMAC's mistake check (``mistake_check``), MDE's depth hint (``depth``), TEA's
traversability alarm (``traversability``)."""

MODULES: tuple[Module, ...] = ("translate", "mistake_check", "depth", "traversability")
"""Every `Module`."""

_AGRIVLN_PROMPTS = ("stl", "stl_retry", "decision")


@dataclass(frozen=True)
class AgentParts:
    """What [`make_agent`][] hands a method's factory: the options with the method's own
    settings applied, and the models and helpers it was given.

    Attributes:
        method: the method's name.
        options: the agent options (the method's `MethodInfo.forced` applied).
        llm: the decomposition model, if given.
        vlm: the decision model, if given.
        seed: the seed of a seeded agent (``random``).
        translator: the translator model (``translate``), if given.
        prompts: the prompt templates, if not the shipped ones.
        classifier: the VLM labelling segments for the traversability alarm, if given.
        labels: the episode's labels (given to a method with `MethodInfo.needs_labels`).
        use_cache: whether the perception modules read and write the per-frame perception
            cache (``--no-cache`` turns it off: no stored answer of any kind).
    """

    method: str
    options: AgentOptions
    llm: ChatModel | None = None
    vlm: ChatModel | None = None
    seed: int = 0
    translator: ChatModel | None = None
    prompts: PromptSet | None = None
    classifier: ChatModel | None = None
    labels: tuple[LabelInterval, ...] = ()
    use_cache: bool = True

    def need_llm(self) -> ChatModel:
        """The LLM ([`make_agent`][] has checked that a method that needs one got one)."""
        assert self.llm is not None, f"{self.method} needs an LLM"
        return self.llm

    def need_vlm(self) -> ChatModel:
        """The VLM (checked as [`need_llm`][])."""
        assert self.vlm is not None, f"{self.method} needs a VLM"
        return self.vlm


@dataclass(frozen=True)
class MethodInfo:
    """One method: its agent's factory, what it needs and what it is.

    Attributes:
        name: the method's name (``--method``).
        summary: one line for help texts and the manual's method list.
        factory: makes a fresh agent from [`AgentParts`][] (cheap: nothing loaded or called).
        needs_llm: whether ``--llm`` is required.
        needs_vlm: whether ``--vlm`` is required.
        has_subtask_list: whether the agent keeps a subtask list (and so gets an ISR).
        prompts: the prompt templates it uses (besides those of the modules switched on).
        modules: the modules its agent options may switch on ([`MODULES`][]).
        forced: agent options the method sets itself, where the user left them at their
            default (``tara``: ``translate=true``; ``mde``: ``depth=matrix``).
        protocol: the protocol preset its published numbers were measured under, when that
            is not the default (a run under another preset is told so).
        paper: where the method comes from (``the AgriVLN paper``, ``T-araVLN`` ...).
        demo: whether ``agrivln demo`` runs it (the offline ones always, the others when a
            model is found).
        needs_labels: whether its agent is given the episode's labels (``expert``: it
            answers them), so that it runs under ``agrivln eval`` only.
        own_options: agent options that only this method takes (``blind``: ``steps`` and
            ``fit``); any other method refuses them.
        checkpoint: the shipped compact checkpoint (``SHIPPED_CHECKPOINTS``) the method runs
            when the agent option ``checkpoint`` is not given (``compact``, ``compact-nolang``);
            its one home.
    """

    name: str
    summary: str
    factory: Callable[[AgentParts], Agent]
    needs_llm: bool = False
    needs_vlm: bool = False
    has_subtask_list: bool = False
    prompts: tuple[str, ...] = ()
    modules: frozenset[Module] = frozenset()
    forced: Mapping[str, Any] = field(default_factory=dict)
    protocol: str | None = None
    paper: str = "the AgriVLN paper"
    demo: bool = False
    needs_labels: bool = False
    own_options: frozenset[str] = frozenset()
    checkpoint: str | None = None

    def __post_init__(self) -> None:
        for key in (*self.forced, *self.own_options):
            if key not in _OPTION_DEFAULTS:
                raise ValueError(f"method {self.name!r} names unknown agent option {key!r}")
        if self.checkpoint is not None and self.checkpoint not in SHIPPED_CHECKPOINTS:
            raise ValueError(
                f"method {self.name!r} names checkpoint {self.checkpoint!r}, which is not "
                f"shipped ({', '.join(SHIPPED_CHECKPOINTS)})"
            )

    def protocol_note(self, preset: str) -> str | None:
        """What to tell a user who runs this method under ``preset``, or ``None``."""
        if self.protocol is None or self.protocol == preset:
            return None
        return (
            f"note: {self.paper}'s published numbers were measured under --protocol "
            f"{self.protocol}; this run uses {preset}"
        )


_OPTION_DEFAULTS: dict[str, Any] = {
    f.name: f.default for f in dataclasses.fields(AgentOptions)
}


def _agrivln(parts: AgentParts) -> Agent:
    """AgriVLN and the methods built on it (its modules switched on by the options)."""
    depth_hint, alarm = perception_modules(parts)
    return AgriVLNAgent(
        method=parts.method,
        llm=parts.need_llm(),
        vlm=parts.need_vlm(),
        options=parts.options,
        translator=parts.translator,
        prompts=parts.prompts,
        depth_hint=depth_hint,
        alarm=alarm,
    )


def _blind(parts: AgentParts) -> Agent:
    """The blind timer: its k is ``steps`` (``agrivln eval`` turns ``fit=DIR`` into it)."""
    steps = parts.options.steps
    if steps is None:
        raise ValueError(
            "method 'blind' needs its timer: --agent-option steps=K (FORWARD steps before "
            "STOP) or --agent-option fit=DIR (the k with the best replay SR on another "
            "dataset; 'agrivln eval' fits it)"
        )
    if not 0 <= steps <= MAX_BLIND_STEPS:
        raise ValueError(f"agent option steps={steps}: choose 0 to {MAX_BLIND_STEPS}")
    return BlindAgent(steps=steps, options=parts.options)


_ALL_MODULES: frozenset[Module] = frozenset(MODULES)

METHOD_TABLE: tuple[MethodInfo, ...] = (
    MethodInfo(
        "agrivln",
        "AgriVLN: LLM Subtask List + VLM decision making",
        _agrivln,
        needs_llm=True,
        needs_vlm=True,
        has_subtask_list=True,
        prompts=_AGRIVLN_PROMPTS,
        modules=_ALL_MODULES,
        demo=True,
    ),
    MethodInfo(
        "vlm",
        "VLM prompted with the whole instruction, no subtask list (the paper's \"without STL\")",
        lambda p: VLMAgent(vlm=p.need_vlm(), options=p.options, prompts=p.prompts),
        needs_vlm=True,
        prompts=("decision_instruction",),
        demo=True,
    ),
    MethodInfo(
        "sia",
        "sub-instructions split by rules (no model) + VLM decision making",
        lambda p: SIAAgent(vlm=p.need_vlm(), options=p.options, prompts=p.prompts),
        needs_vlm=True,
        has_subtask_list=True,
        prompts=("decision",),
        demo=True,
    ),
    MethodInfo(
        "dillm",
        "LLM plain list of sub-instructions (one-line prompt) + VLM decision making",
        lambda p: DILLMAgent(
            llm=p.need_llm(), vlm=p.need_vlm(), options=p.options, prompts=p.prompts
        ),
        needs_llm=True,
        needs_vlm=True,
        has_subtask_list=True,
        prompts=("dillm", "decision"),
        demo=True,
    ),
    MethodInfo(
        "random",
        "uniform over the four actions, seeded from --seed and the episode",
        lambda p: RandomAgent(seed=p.seed, options=p.options),
        demo=True,
    ),
    MethodInfo(
        "blind",
        "FORWARD for k steps then STOP, never looks or reads (steps=K or fit=DIR)",
        _blind,
        paper="agrivln (the field's blind baseline)",
        demo=True,
        own_options=frozenset({"steps", "fit"}),
    ),
    MethodInfo(
        "expert",
        "answers the episode's labels (replay) or walks its route (closed loop): the ceiling",
        lambda p: ExpertAgent(labels=p.labels, options=p.options),
        paper="agrivln",
        demo=True,
        needs_labels=True,
    ),
    MethodInfo(
        "tara",
        "T-araVLN: LLM instruction translator, then AgriVLN",
        _agrivln,
        needs_llm=True,
        needs_vlm=True,
        has_subtask_list=True,
        prompts=("translate", *_AGRIVLN_PROMPTS),
        modules=_ALL_MODULES,
        forced={"translate": True},
        protocol="a2a-tara",
        paper="T-araVLN",
    ),
    MethodInfo(
        "imac",
        "IMAC-AgriVLN: VLM mistake check of the instruction and of each step's subtask",
        _agrivln,
        needs_llm=True,
        needs_vlm=True,
        has_subtask_list=True,
        prompts=("check_instruction", "check_subtask", *_AGRIVLN_PROMPTS),
        modules=_ALL_MODULES,
        forced={"mistake_check": True},
        paper="IMAC-AgriVLN",
    ),
    MethodInfo(
        "compact-nolang",
        "compact-v2's network and controller, its words part trained on blank instructions "
        "(the language-free baseline)",
        lambda p: CompactAgent(options=p.options, method="compact-nolang", language_free=True),
        paper="agrivln (the field's language-free baseline)",
        demo=True,
        checkpoint="compact-nolang",
    ),
    MethodInfo(
        "compact",
        "agrivln's own small agent: a network that finds the named landmark and the free "
        "ground, a controller that acts (ONNX on one CPU core, no model server)",
        lambda p: CompactAgent(options=p.options),
        paper="agrivln",
        demo=True,
        # compact-v2 (modular) beats compact-v1 closed loop on the validation seed 112 (6 of 20
        # episodes against 4, 0.25 collisions an episode against 5.9; benchmarks/README.md,
        # "Grounding"); compact-v1 stays loadable by --agent-option checkpoint=compact-v1.
        checkpoint="compact-v2",
    ),
    MethodInfo(
        "mde",
        "MDE-AgriVLN: AgriVLN + a depth hint per frame (matrix, colour map or both)",
        _agrivln,
        needs_llm=True,
        needs_vlm=True,
        has_subtask_list=True,
        prompts=(*_AGRIVLN_PROMPTS, "depth_matrix", "depth_map", "depth_hybrid"),
        modules=_ALL_MODULES,
        forced={"depth": "matrix"},
        paper="MDE-AgriVLN",
    ),
    MethodInfo(
        "tea",
        "TEA-AgriVLN: AgriVLN + the traversability alarm (segments, classifier, re-decision)",
        _agrivln,
        needs_llm=True,
        needs_vlm=True,
        has_subtask_list=True,
        prompts=(*_AGRIVLN_PROMPTS, "traversability_classify", "traversability_recheck"),
        modules=_ALL_MODULES,
        forced={"traversability": True},
        paper="TEA-AgriVLN",
    ),
)
"""Every method, in the paper's order of presentation, then the follow-ups and ours."""

_BY_NAME: dict[str, MethodInfo] = {m.name: m for m in METHOD_TABLE}

METHODS: tuple[str, ...] = tuple(_BY_NAME)
"""Every method name, in the order of [`METHOD_TABLE`][]."""


def method_info(method: str) -> MethodInfo:
    """The entry of ``method`` in [`METHOD_TABLE`][].

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    try:
        return _BY_NAME[method]
    except KeyError:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}") from None


def methods_using(prompt: str) -> tuple[str, ...]:
    """The methods whose entry lists the prompt template ``prompt``."""
    return tuple(m.name for m in METHOD_TABLE if prompt in m.prompts)


def method_options(method: str, options: AgentOptions | Mapping[str, Any] | None) -> AgentOptions:
    """``options`` with the method's own settings applied (`MethodInfo.forced`, where
    an option is left at its default), after checking that every module the options switch
    on applies to the method.

    Raises:
        ValueError: an unknown method or option, or a module the method has not.
    """
    info = method_info(method)
    opts = AgentOptions.from_value(options)
    unset = {
        key: value for key, value in info.forced.items() if getattr(opts, key) == _OPTION_DEFAULTS[key]
    }
    opts = dataclasses.replace(opts, **unset)
    foreign = [
        key
        for m in METHOD_TABLE
        if m.name != method
        for key in sorted(m.own_options)
        if key not in info.own_options and getattr(opts, key) != _OPTION_DEFAULTS[key]
    ]
    if foreign:
        owners = [m.name for m in METHOD_TABLE if set(foreign) <= m.own_options]
        raise ValueError(
            f"agent option {'/'.join(foreign)} applies to the method "
            f"{', '.join(repr(o) for o in owners)}, not {method!r}"
        )
    on = [m for m in MODULES if getattr(opts, m) not in (None, False) and m not in info.modules]
    if on:
        with_it = [m.name for m in METHOD_TABLE if set(on) <= m.modules]
        raise ValueError(
            f"agent option {'/'.join(on)} applies to the methods {', '.join(with_it)}, not "
            f"{method!r}"
        )
    return opts


def uses_translator(method: str, options: AgentOptions | Mapping[str, Any] | None) -> bool:
    """Whether ``method`` with ``options`` calls a translator model (``tara``, or
    ``translate=true`` on a method with that module)."""
    return method_options(method, options).translate


def make_agent(
    method: str,
    *,
    llm: ChatModel | None = None,
    vlm: ChatModel | None = None,
    seed: int = 0,
    options: AgentOptions | Mapping[str, Any] | None = None,
    translator: ChatModel | None = None,
    prompts: PromptSet | None = None,
    classifier: ChatModel | None = None,
    labels: Sequence[LabelInterval] | None = None,
    use_cache: bool = True,
) -> Agent:
    """A fresh agent for one episode (cheap: nothing is loaded or called here).

    Args:
        method: one of [`METHODS`][].
        llm: the decomposition model (``agrivln``, ``dillm``).
        vlm: the decision model (every method but ``random`` and ``compact``).
        seed: the seed of ``random``.
        options: [`AgentOptions`][] or a mapping of its fields.
        translator: the translator model of ``tara`` / ``translate=true`` (default: ``llm``).
        prompts: the prompt templates ([`load_prompt_folder`][agrivln.agents.load_prompt_folder]);
            the shipped ones by default.
        classifier: the VLM that labels segments for the traversability alarm (agent option
            ``classifier_vlm``); ``None`` uses ``vlm`` (or the world's labels when
            ``classifier_vlm=world:``).
        labels: the episode's labels, for a method that answers them (``expert``).
        use_cache: ``False`` (``--no-cache``): the perception modules neither read nor write
            the per-frame perception cache; every frame is estimated anew.

    Raises:
        ValueError: for an unknown method or option, or a model the method needs but was
            not given (the message names the flag to set).
    """
    info = method_info(method)
    opts = method_options(method, options)
    if info.needs_llm and llm is None:
        raise ValueError(
            f"method {method!r} needs an LLM: pass --llm (for example openai:gpt-4.1-mini)"
        )
    if info.needs_vlm and vlm is None:
        raise ValueError(
            f"method {method!r} needs a VLM: pass --vlm (for example openai:gpt-4.1-mini)"
        )
    if info.needs_labels and not labels:
        raise ValueError(
            f"method {method!r} answers the episode's labels: it runs under 'agrivln eval' "
            "(replay or --closed-loop), which gives them, not on a live robot"
        )
    parts = AgentParts(
        method,
        opts,
        llm,
        vlm,
        seed,
        translator,
        prompts,
        classifier,
        tuple(labels or ()),
        use_cache,
    )
    return info.factory(parts)


DEFAULT_DEPTH_ESTIMATOR = "hf:apple/DepthPro-hf"
"""The depth estimator of ``mde`` (and of ``depth=...``) when ``depth_estimator`` is unset:
Depth Pro, metric, the estimator MDE-AgriVLN publishes its results with."""
DEFAULT_SEGMENTER = "hf:facebook/sam2.1-hiera-small"
"""The segmenter of ``tea`` (and of ``traversability=true``) when ``segmenter`` is unset."""


def _alarm_settings(opts: AgentOptions) -> AlarmSettings:
    return AlarmSettings(
        forward_non_traversable=opts.tea_forward_non_traversable,
        stop_non_traversable=opts.tea_stop_non_traversable,
        stop_traversable=opts.tea_stop_traversable,
        min_area=opts.tea_min_area,
        duplicate_iou=opts.tea_duplicate_iou,
    )


def perception_settings(
    method: str, options: AgentOptions | Mapping[str, Any] | None
) -> dict[str, Any]:
    """The perception modules ``options`` switch on for ``method`` (the method's own settings
    applied: ``mde`` turns the depth hint on, ``tea`` the alarm), every default resolved (the
    depth estimator's and the segmenter's specs above all): what a run folder records, so
    that resuming it where a default has changed is refused like any other changed setting.
    Empty when no module is on.

    Raises:
        ValueError: for an unknown method or option.
    """
    opts = method_options(method, options)
    out: dict[str, Any] = {}
    if opts.depth is not None:
        out["depth_hint"] = {
            "form": opts.depth,
            "estimator": opts.depth_estimator or DEFAULT_DEPTH_ESTIMATOR,
            "grid": opts.depth_grid,
            "style": opts.depth_style,
        }
    if opts.traversability:
        world_labels = opts.classifier_vlm == "world:"
        out["traversability"] = {
            "segmenter": opts.segmenter or DEFAULT_SEGMENTER,
            "classifier": opts.classifier_vlm or "the decision VLM",
            "robot_kind": opts.robot_kind,
            "robot_information": None
            if world_labels
            else opts.robot_information or ROBOT_DESCRIPTIONS[opts.robot_kind],
            "settings": asdict(_alarm_settings(opts)),
        }
    return out


def perception_modules(parts: AgentParts) -> tuple[DepthHint | None, TraversabilityAlarm | None]:
    """The depth hint and the traversability alarm the options switch on; nothing heavy is
    loaded here (models load on first use).

    Raises:
        ValueError: for a perception spec of an unknown kind.
    """
    from agrivln.perception import load_depth_estimator, load_segmenter

    opts = parts.options
    resolved = perception_settings(parts.method, opts)
    hint = None
    if "depth_hint" in resolved:
        depth = resolved["depth_hint"]
        estimator = load_depth_estimator(
            depth["estimator"], cache=parts.use_cache, cache_path=opts.perception_cache
        )
        hint = DepthHint(estimator, depth["form"], depth["grid"], parts.prompts, depth["style"])
    alarm = None
    if "traversability" in resolved:
        segmenter = load_segmenter(
            resolved["traversability"]["segmenter"],
            cache=parts.use_cache,
            cache_path=opts.perception_cache,
        )
        judge = None if opts.classifier_vlm == "world:" else (parts.classifier or parts.vlm)
        alarm = TraversabilityAlarm(
            segmenter,
            judge,
            _alarm_settings(opts),
            opts.max_tokens,
            parts.prompts,
            robot_kind=opts.robot_kind,
            robot_information=opts.robot_information,
        )
    return hint, alarm
