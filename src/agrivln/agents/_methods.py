"""The agents: AgriVLN and the paper's baselines, all on one decision maker."""

from __future__ import annotations

import asyncio
import random
from dataclasses import asdict, replace
from typing import Any, ClassVar

from pydantic import JsonValue

from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.agents._base import Decision, EpisodeStart
from agrivln.agents._calls import ask, cut_note
from agrivln.agents._decompose import (
    Decomposition,
    decompose_dillm,
    decompose_sia,
    decompose_stl,
)
from agrivln.agents._depth_hint import DepthHint, with_addition
from agrivln.agents._language import LanguageModules
from agrivln.agents._options import AgentOptions
from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.agents._read_decision import ReadDecision, read_decision
from agrivln.agents._record import DeclaredRecord, declared
from agrivln.agents._subtasks import SubtaskList
from agrivln.agents._traversability import TraversabilityAlarm
from agrivln.data import Observation
from agrivln.models import (
    NO_USAGE,
    ChatModel,
    ChatReply,
    GenerationConfig,
    Message,
    RecordedUsage,
    Usage,
)
from agrivln.protocol import SubtaskState

__all__ = [
    "AgriVLNAgent",
    "DILLMAgent",
    "RandomAgent",
    "SIAAgent",
    "VLMAgent",
]


class BaseAgentRecord(DeclaredRecord):
    """What every agent of this module writes in its episode record's ``agent`` section."""

    method: str
    models: dict[str, str | None]
    options: dict[str, JsonValue]
    subtask_list: list[dict[str, JsonValue]] | None
    """The Subtask List as decomposed (``None`` without one)."""
    decomposition_source: str | None
    """Where the list came from (``stl``, ``fallback`` ...)."""
    decomposition_raw_reply: str | None
    """The decomposition's raw reply."""
    decomposition_thought: str | None
    """Its thought."""
    decomposition_attempts: list[dict[str, JsonValue]]
    """Every attempt: its raw reply and what was wrong with it."""
    warnings: list[str]
    """What the decomposition noticed."""
    fallback_used: bool
    """Whether the one-subtask fallback list was used."""
    fallback_reason: str | None
    """Why."""
    prompt_hashes: dict[str, str]
    prompt_versions: dict[str, str]
    """The version of every prompt template used."""
    start_usage: RecordedUsage
    final_states: list[SubtaskState] | None
    """The subtask states at the end."""
    state_changes_applied: int
    """State changes applied over the episode."""
    state_changes_rejected: int
    """State changes refused."""
    steps: int
    """Steps answered."""


class ListAgentRecord(BaseAgentRecord):
    """An agent with a Subtask List: also the perception modules switched on."""

    modules: dict[str, JsonValue]
    """The depth hint and the traversability alarm, with their settings."""


class AgriVLNRecord(ListAgentRecord):
    """AgriVLN and the methods built on it: also its language modules."""

    translation: JsonValue
    """T-araVLN's translation (``None`` when off)."""
    mistake_check: JsonValue
    """IMAC's checks (``None`` when off)."""
    instruction_used: str | None
    """The instruction the Subtask List was made from."""
    replies: dict[str, dict[str, int]]
    """Per prompt of a language module switched on: its replies ``read`` and ``unreadable``."""


class RandomRecord(BaseAgentRecord):
    """The random baseline: also its seed."""

    seed: int
    """The seed the generator starts from."""


def _usage_record(usage: Usage) -> dict[str, Any]:
    return asdict(usage)


class _BaseAgent:
    """What every agent here shares: the episode record and the prompt hashes."""

    method: str = ""
    _prompt_names: tuple[str, ...] = ()
    _record_model: ClassVar[type[DeclaredRecord]] = BaseAgentRecord
    """The declaration [`episode_record`][] is checked against (one check per episode)."""

    def __init__(
        self,
        *,
        llm: ChatModel | None = None,
        vlm: ChatModel | None = None,
        options: AgentOptions | None = None,
        prompts: PromptSet | None = None,
    ) -> None:
        self.llm = llm
        self.vlm = vlm
        self.options = options or AgentOptions()
        self.prompts = prompts or SHIPPED_PROMPTS
        self.instruction: str | None = None
        self.episode_start: EpisodeStart | None = None
        self.subtask_list: SubtaskList | None = None
        self.decomposition: Decomposition | None = None
        self.steps_taken = 0
        self._config: tuple[AgentOptions, GenerationConfig] | None = None

    @property
    def prompt_names(self) -> tuple[str, ...]:
        """The prompt templates this agent uses, with its options."""
        return self._prompt_names

    def _decision_config(self) -> GenerationConfig:
        """The generation settings of a decision call, from the options; made once for the
        options object (both are frozen), not at every step."""
        made = self._config
        if made is None or made[0] is not self.options:
            config = GenerationConfig(
                temperature=self.options.temperature, max_tokens=self.options.max_tokens
            )
            made = self._config = (self.options, config)
        return made[1]

    @property
    def prompt_hashes(self) -> dict[str, str]:
        """SHA-256 of every prompt template this agent uses, by name (a user's file when
        ``prompts`` replaces it)."""
        return {name: self.prompts.get(name).sha256 for name in self.prompt_names}

    @property
    def prompt_versions(self) -> dict[str, str]:
        """The version of every prompt template this agent uses, by name."""
        return {name: self.prompts.get(name).version for name in self.prompt_names}

    @property
    def start_usage(self) -> Usage:
        """The usage of the calls made by [`start`][] (the decomposition)."""
        return self.decomposition.usage if self.decomposition else NO_USAGE

    def _require_started(self) -> None:
        if self.instruction is None:
            raise RuntimeError(f"{type(self).__name__}.act called before start(episode_start)")

    def _begin(self, episode_start: EpisodeStart) -> None:
        self.episode_start = episode_start
        self.instruction = episode_start.instruction
        self.steps_taken = 0

    def episode_record(self) -> dict[str, Any]:
        """Everything about the episode outside its steps, JSON-ready.

        Keys: ``method``, ``models``, ``options``, ``subtask_list`` (or ``None``),
        ``decomposition_source``, ``decomposition_raw_reply``, ``decomposition_thought``,
        ``decomposition_attempts``, ``warnings``, ``fallback_used``, ``fallback_reason``,
        ``prompt_hashes``, ``prompt_versions``, ``start_usage``, ``final_states``,
        ``state_changes_applied``, ``state_changes_rejected``, ``steps``; and those each
        agent class adds. Checked once, against the class's own declaration
        (``_record_model``), which holds its parents' fields too.
        """
        return declared(self._record_model, self._record_fields())

    def _record_fields(self) -> dict[str, Any]:
        """The keys of [`episode_record`][] before the check: a subclass adds its own to its
        parent's (and declares them in its ``_record_model``)."""
        dec = self.decomposition
        stl = self.subtask_list
        applied = sum(1 for r in stl.history if r.applied is not None) if stl else 0
        record = {
            "method": self.method,
            "models": {
                "llm": self.llm.name if self.llm is not None else None,
                "vlm": self.vlm.name if self.vlm is not None else None,
            },
            "options": self.options.to_record(),
            "subtask_list": stl.to_records() if stl else None,
            "decomposition_source": dec.source if dec else None,
            "decomposition_raw_reply": dec.raw_reply if dec else None,
            "decomposition_thought": dec.thought if dec else None,
            "decomposition_attempts": list(dec.attempts) if dec else [],
            "warnings": list(dec.warnings) if dec else [],
            "fallback_used": dec.fallback_used if dec else False,
            "fallback_reason": dec.fallback_reason if dec else None,
            "prompt_hashes": self.prompt_hashes,
            "prompt_versions": self.prompt_versions,
            "start_usage": _usage_record(self.start_usage),
            "final_states": list(stl.states) if stl else None,
            "state_changes_applied": applied,
            "state_changes_rejected": stl.rejected_count() if stl else 0,
            "steps": self.steps_taken,
        }
        return record


class _ListAgent(_BaseAgent):
    """An agent that keeps a subtask list and asks the VLM with the decision prompt."""

    _decision_prompt = "decision"

    def __init__(
        self,
        *,
        vlm: ChatModel,
        llm: ChatModel | None = None,
        options: AgentOptions | None = None,
        prompts: PromptSet | None = None,
        depth_hint: DepthHint | None = None,
        alarm: TraversabilityAlarm | None = None,
    ) -> None:
        super().__init__(llm=llm, vlm=vlm, options=options, prompts=prompts)
        self.depth_hint = depth_hint
        self.alarm = alarm

    @property
    def prompt_names(self) -> tuple[str, ...]:
        """The method's templates and those of its perception modules."""
        names = list(self._prompt_names)
        if self.depth_hint is not None:
            names.append(self.depth_hint.template.name)
        if self.alarm is not None:
            if self.alarm.classifier is not None:
                names.append(self.alarm.classify_prompt.name)
            names.append(self.alarm.recheck_prompt.name)
        return tuple(names)

    _record_model: ClassVar[type[DeclaredRecord]] = ListAgentRecord

    def _record_fields(self) -> dict[str, Any]:
        """As for every agent, plus ``modules``: the depth hint and the traversability alarm
        switched on (estimator, segmenter, classifier, thresholds)."""
        record = super()._record_fields()
        modules: dict[str, Any] = {}
        if self.depth_hint is not None:
            modules["depth_hint"] = {
                "form": self.depth_hint.form,
                "style": self.depth_hint.style,
                "estimator": self.depth_hint.estimator.name,
                "grid": "x".join(str(v) for v in self.depth_hint.grid),
            }
        if self.alarm is not None:
            modules["traversability"] = {
                "segmenter": self.alarm.segmenter.name,
                "classifier": self.alarm.classifier_name,
                "robot_kind": self.alarm.robot_kind,
                "robot_information": self.alarm.robot_information
                if self.alarm.classifier is not None
                else None,
                "settings": asdict(self.alarm.settings),
            }
        record["modules"] = modules
        return record

    async def _decompose(self, instruction: str) -> Decomposition:
        raise NotImplementedError

    async def _prepare_instruction(self, episode_start: EpisodeStart) -> str:
        """The instruction to decompose (the modules of AgriVLN may change it)."""
        return episode_start.instruction

    async def start(self, episode_start: EpisodeStart) -> None:
        """Decompose the instruction (every subtask starts pending)."""
        self._begin(episode_start)
        working = await self._prepare_instruction(episode_start)
        self.decomposition = await self._decompose(working)
        self.subtask_list = SubtaskList(self.decomposition.subtasks)

    async def act(self, observation: Observation) -> Decision:
        """Ask the VLM with the frame and the list; apply a legal state change."""
        self._require_started()
        assert self.subtask_list is not None and self.vlm is not None
        stl = self.subtask_list
        template = self.prompts.get(self._decision_prompt)
        messages = template.render(
            images=(observation.image_jpeg,), subtask_list=stl.render(with_states=True)
        )
        extra: dict[str, Any] = {}
        if self.depth_hint is not None:
            hint = await self.depth_hint.addition(observation.image_jpeg)
            messages = with_addition(messages, hint)
            extra["depth_hint"] = hint.record
        config = self._decision_config()
        reply = await ask(self.vlm, messages, config)
        self.steps_taken += 1
        read = read_decision(reply.text, with_states=True)
        usage = reply.usage
        notes: list[str] = []
        if self.alarm is not None:
            calls: dict[str, Any] = {"decision": _usage_record(reply.usage)}
            reply, read, alarm_usage = await self._alarm_step(
                observation, messages, config, reply, read, extra, calls, notes
            )
            usage = usage + alarm_usage
            extra["calls"] = calls
        result = stl.step(read.changes)
        notes += list(read.notes)
        notes.extend(cut_note(reply))
        rejections = result.rejected
        for rejected in rejections:
            kind = "state claim wrong" if rejected.change.keep else "state change rejected"
            notes.append(f"{kind}: {rejected.change} ({rejected.reason})")
        if not read.changes:
            notes.append("no state change proposed")
        action = read.action
        if action is None:
            notes.append("no action could be read; the step counts as wrong")
        if action is Action.STOP and self.options.stop_guard and not stl.all_done:
            notes.append(
                f"stop guard: [STOP] refused with {stl.done_count} of {len(stl)} subtasks done; "
                "[FORWARD] sent instead"
            )
            action = Action.FORWARD
        applied = result.applied
        return Decision(
            action=action,
            thought=read.thought,
            subtask_states=stl.states,
            raw_text=reply.text,
            usage=usage,
            prompt_hash=template.sha256,
            notes=tuple(notes),
            extra={
                "state_change": str(applied) if applied else None,
                "rejected_changes": [r.to_record() for r in rejections],
                "action_source": read.action_source,
                "finish_reason": reply.finish_reason,
                **extra,
            },
        )

    async def _alarm_step(
        self,
        observation: Observation,
        messages: list[Message],
        config: GenerationConfig,
        reply: ChatReply,
        read: ReadDecision,
        extra: dict[str, Any],
        calls: dict[str, Any],
        notes: list[str],
    ) -> tuple[ChatReply, ReadDecision, Usage]:
        """TEA after the first answer: look ahead, and when the alarm fires decide again (the
        second answer replaces the first). Returns the answer to use and the extra usage."""
        assert self.alarm is not None and self.vlm is not None
        check = await self.alarm.check(observation.image_jpeg, read.action)
        usage = check.usage
        record = dict(check.record)
        if record.get("classifier_reply") is not None:
            calls["classifier"] = _usage_record(check.usage)
        if check.fired:
            again = self.alarm.recheck_messages(messages, check, read.action)
            second = await ask(self.vlm, again, config)
            second_read = read_decision(second.text, with_states=True)
            calls["recheck"] = _usage_record(second.usage)
            usage = usage + second.usage
            answers = []
            for answer, parsed in ((reply, read), (second, second_read)):
                action = parsed.action.value if parsed.action is not None else None
                answers.append(
                    {"raw_reply": answer.text, "action": action, "thought": parsed.thought}
                )
            record["first_answer"], record["second_answer"] = answers
            notes.append(
                f"traversability alarm: {answers[0]['action']} with "
                f"{check.non_traversable:.0%} non-traversable and {check.traversable:.0%} "
                f"traversable ahead; decided again: {answers[1]['action']}"
            )
            reply, read = second, second_read
        extra["traversability"] = record
        return reply, read, usage


class AgriVLNAgent(_ListAgent):
    """AgriVLN: the LLM builds the Subtask List (STL), the VLM decides step by step.

    With the agent options ``translate`` (T-araVLN) and ``mistake_check`` (IMAC) on, the
    modules of `LanguageModules` run around it: the
    instruction is checked against frame 0 and translated before the STL, and each step's
    subtask is checked beside the decision. The methods built on AgriVLN (``tara``, ``imac``,
    ``mde``, ``tea``) are this agent with their modules switched on by the method table.

    Args:
        method: the method's name, as the episode record gives it.
        llm: the model that decomposes the instruction.
        vlm: the model that sees the frames and decides (and checks, with ``mistake_check``).
        options: agent settings.
        translator: the translator model of ``translate`` (default: ``llm``).
        prompts: where the prompt templates come from (default: the shipped ones).
        depth_hint: MDE's depth hint (agent option ``depth``), or ``None``.
        alarm: TEA's traversability alarm (agent option ``traversability``), or ``None``.
    """

    method = "agrivln"
    _prompt_names = ("stl", "stl_retry", "decision")

    def __init__(
        self,
        *,
        llm: ChatModel,
        vlm: ChatModel,
        options: AgentOptions | None = None,
        translator: ChatModel | None = None,
        prompts: PromptSet | None = None,
        depth_hint: DepthHint | None = None,
        alarm: TraversabilityAlarm | None = None,
        method: str = "agrivln",
    ) -> None:
        self.method = method
        super().__init__(
            llm=llm, vlm=vlm, options=options, prompts=prompts, depth_hint=depth_hint, alarm=alarm
        )
        self.translator = translator or llm
        self.language = LanguageModules(
            self.options, translator=self.translator, vlm=vlm, prompts=self.prompts
        )

    @property
    def prompt_names(self) -> tuple[str, ...]:
        """The STL and decision templates, and those of the modules switched on."""
        return (*self.language.prompt_names, *super().prompt_names)

    @property
    def start_usage(self) -> Usage:
        """The usage of the calls made by [`start`][] (modules and decomposition)."""
        return self.language.start_usage + super().start_usage

    async def _prepare_instruction(self, episode_start: EpisodeStart) -> str:
        return await self.language.prepare(
            episode_start.instruction, episode_start.first_observation.image_jpeg
        )

    async def _decompose(self, instruction: str) -> Decomposition:
        assert self.llm is not None
        return await decompose_stl(self.llm, instruction, self.options, self.prompts)

    async def act(self, observation: Observation) -> Decision:
        """Decide; with ``mistake_check``, check the current subtask at the same time. The
        first step's notes begin with those of the modules' calls at the start."""
        if not self.language.checks_steps:
            decision = await super().act(observation)
        else:
            self._require_started()
            stl = self.subtask_list
            assert stl is not None
            index = stl.current_index
            subtask = stl.subtasks[index] if index is not None else None
            decision, check = await asyncio.gather(
                super().act(observation), self.language.check_step(subtask, observation)
            )
            decision = self.language.apply_check(stl, check, decision)
        start_notes = self.language.take_start_notes()
        if start_notes:
            decision = replace(decision, notes=(*start_notes, *decision.notes))
        return decision

    _record_model: ClassVar[type[DeclaredRecord]] = AgriVLNRecord

    def _record_fields(self) -> dict[str, Any]:
        """As for every agent, plus ``translation``, ``mistake_check``, ``instruction_used``
        and ``models.translator`` (see [`LanguageModules.to_record`][])."""
        record = super()._record_fields()
        record.update(self.language.to_record())
        if self.options.translate:
            record["models"]["translator"] = self.translator.name
        return record


class DILLMAgent(_ListAgent):
    """The DILLM baseline: the LLM lists sub-instructions from a one-line prompt, then the
    same decision maker as AgriVLN."""

    method = "dillm"
    _prompt_names = ("dillm", "decision")

    def __init__(
        self,
        *,
        llm: ChatModel,
        vlm: ChatModel,
        options: AgentOptions | None = None,
        prompts: PromptSet | None = None,
    ) -> None:
        super().__init__(llm=llm, vlm=vlm, options=options, prompts=prompts)

    async def _decompose(self, instruction: str) -> Decomposition:
        assert self.llm is not None
        return await decompose_dillm(self.llm, instruction, self.options, self.prompts)


class SIAAgent(_ListAgent):
    """The SIA baseline: sub-instructions split by fixed rules (no model), then the same
    decision maker as AgriVLN.

    The rules ([`agrivln.agents.split_instruction`][]): sentences end at ``.``, ``!``,
    ``?``, ``;`` followed by whitespace; within a sentence a new piece begins before each of
    ``and then``, ``after that``, ``afterwards``, ``then``, ``once``, ``until``,
    ``when you see``, ``when you reach``, ``when you get to``, ``as soon as`` (whole words, any
    case); the sequencing words (``and then``, ``after that``, ``afterwards``, ``then``) are
    dropped, the condition words are kept at the start of their piece; pieces are trimmed of
    commas, a leading ``and`` and final punctuation, and pieces without a letter are dropped.
    Subtask k ends when its piece is carried out; subtask k+1 starts on that condition.
    """

    method = "sia"
    _prompt_names = ("decision",)

    def __init__(
        self,
        *,
        vlm: ChatModel,
        options: AgentOptions | None = None,
        llm: ChatModel | None = None,
        prompts: PromptSet | None = None,
    ) -> None:
        super().__init__(llm=None, vlm=vlm, options=options, prompts=prompts)

    async def _decompose(self, instruction: str) -> Decomposition:
        return decompose_sia(instruction)


class VLMAgent(_BaseAgent):
    """The ``vlm`` baseline: the decision maker with the whole instruction and no subtask list
    (the paper's "GPT-4.1 mini with prompt" row, and the ablation without STL)."""

    method = "vlm"
    _prompt_names = ("decision_instruction",)

    def __init__(
        self,
        *,
        vlm: ChatModel,
        options: AgentOptions | None = None,
        llm: ChatModel | None = None,
        prompts: PromptSet | None = None,
    ) -> None:
        super().__init__(llm=None, vlm=vlm, options=options, prompts=prompts)

    async def start(self, episode_start: EpisodeStart) -> None:
        """Remember the instruction (no decomposition)."""
        self._begin(episode_start)

    async def act(self, observation: Observation) -> Decision:
        """Ask the VLM with the frame and the instruction."""
        self._require_started()
        assert self.vlm is not None and self.instruction is not None
        template = self.prompts.get("decision_instruction")
        messages = template.render(images=(observation.image_jpeg,), instruction=self.instruction)
        reply = await ask(self.vlm, messages, self._decision_config())
        self.steps_taken += 1
        read = read_decision(reply.text, with_states=False)
        notes = list(read.notes)
        notes.extend(cut_note(reply))
        if read.action is None:
            notes.append("no action could be read; the step counts as wrong")
        return Decision(
            action=read.action,
            thought=read.thought,
            subtask_states=None,
            raw_text=reply.text,
            usage=reply.usage,
            prompt_hash=template.sha256,
            notes=tuple(notes),
            extra={"action_source": read.action_source, "finish_reason": reply.finish_reason},
        )


class RandomAgent(_BaseAgent):
    """Uniform over the four agent actions, with no model.

    The generator is seeded at [`start`][] from ``seed`` and the instruction, so an episode
    gets the same actions on every run with the same seed, and different episodes differ.
    """

    method = "random"

    def __init__(self, *, seed: int = 0, options: AgentOptions | None = None) -> None:
        super().__init__(options=options)
        self.seed = seed
        self._rng = random.Random(seed)

    async def start(self, episode_start: EpisodeStart) -> None:
        """Seed the generator from ``seed`` and the instruction."""
        self._begin(episode_start)
        self._rng = random.Random(f"{self.seed}\x00{episode_start.instruction}")

    async def act(self, observation: Observation) -> Decision:
        """One uniformly drawn action."""
        self._require_started()
        self.steps_taken += 1
        action = self._rng.choice(AGENT_ACTIONS)
        return Decision(action=action, raw_text="", usage=NO_USAGE)

    _record_model: ClassVar[type[DeclaredRecord]] = RandomRecord

    def _record_fields(self) -> dict[str, Any]:
        """As for every agent, plus the seed."""
        record = super()._record_fields()
        record["seed"] = self.seed
        return record
