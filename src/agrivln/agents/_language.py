"""The language-side modules of the AgriVLN agent, switched on by agent options.

- ``translate`` (T-araVLN): `translate_instruction` before
  the Subtask List, with the translator model.
- ``mistake_check`` (IMAC): `check_instruction` with frame 0
  before the Subtask List, and `check_subtask` at every step.

When both are on, the instruction is checked first (a correction is a minimal change of the
words the person said, comparable with A2A-MI's original), then the (corrected) instruction is
translated, and the Subtask List is built from the translation. [`LanguageModules`][] holds
what they did in one episode; the agent calls [`prepare`][LanguageModules.prepare] in ``start``
and [`check_step`][LanguageModules.check_step] / [`apply_check`][LanguageModules.apply_check] in
``act``.

Every reply of a module's prompt is counted as read or unreadable (the episode record's
``replies``, by prompt name); an unreadable one is also a note of its step (the start's go to
the first step). [`REPLY_TAGS`][] says which tags each prompt's reader looks for, for the
sentence a run ends with when most replies of a prompt could not be read.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from agrivln.agents._base import Decision
from agrivln.agents._mistakes import MistakeCheck, check_instruction, check_subtask
from agrivln.agents._options import AgentOptions
from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.agents._subtasks import Subtask, SubtaskList
from agrivln.agents._translate import TRANSLATION_TAGS, Translation, translate_instruction
from agrivln.data import Observation
from agrivln.models import NO_USAGE, ChatModel, Usage

__all__ = ["REPLY_TAGS", "LanguageModules"]

REPLY_TAGS: dict[str, tuple[str, ...]] = {
    "translate": TRANSLATION_TAGS,
    "check_instruction": ("<mistake>", "<corrected_instruction>"),
    "check_subtask": ("<mistake>", "<corrected_subtask>", "<corrected_instruction>"),
}
"""The prompts whose replies are counted as read or unreadable, and the tags each one's
reader looks for (agrivln's own and the authors')."""


class LanguageModules:
    """The translator and the mistake check of one agent, and their records for one episode.

    Args:
        options: the agent's options (``translate``, ``mistake_check``, temperature, tokens).
        translator: the translator model (T-araVLN's; the agent's LLM by default).
        vlm: the model that checks instructions and subtasks against the frames.
        prompts: where the templates come from.
    """

    def __init__(
        self,
        options: AgentOptions,
        *,
        translator: ChatModel | None,
        vlm: ChatModel | None,
        prompts: PromptSet = SHIPPED_PROMPTS,
    ) -> None:
        self.options = options
        self.translator = translator
        self.vlm = vlm
        self.prompts = prompts
        self.reset()

    def reset(self) -> None:
        """Forget the last episode."""
        self.translation: Translation | None = None
        self.instruction_check: MistakeCheck | None = None
        self.instruction_check_skipped: str | None = None
        self.step_checks = 0
        self.unusable_checks = 0
        self.corrections: list[dict[str, Any]] = []
        self.instruction = ""
        self.replies: dict[str, list[int]] = {}
        self._start_notes: list[str] = []

    def _count(self, prompt: str, problem: str | None) -> None:
        """Count one reply of ``prompt``: read, or unreadable when it had a problem."""
        tally = self.replies.setdefault(prompt, [0, 0])
        tally[0 if problem is None else 1] += 1

    def take_start_notes(self) -> list[str]:
        """The notes of the calls made before the first step (once; then empty)."""
        notes, self._start_notes = self._start_notes, []
        return notes

    @property
    def prompt_names(self) -> tuple[str, ...]:
        """The templates the switched-on modules use."""
        names: list[str] = []
        if self.options.mistake_check:
            names += ["check_instruction", "check_subtask"]
        if self.options.translate:
            names.append("translate")
        return tuple(names)

    @property
    def checks_steps(self) -> bool:
        """Whether every step gets a subtask check."""
        return bool(self.options.mistake_check)

    @property
    def start_usage(self) -> Usage:
        """The usage of the calls made before the Subtask List."""
        usage = NO_USAGE
        if self.instruction_check is not None:
            usage = usage + self.instruction_check.usage
        if self.translation is not None:
            usage = usage + self.translation.usage
        return usage

    async def prepare(self, instruction: str, frame0_jpeg: bytes | None) -> str:
        """The instruction the Subtask List is built from: checked, then translated.

        Args:
            instruction: the episode's instruction.
            frame0_jpeg: the first frame; without it the instruction check is skipped (and
                the reason recorded).
        """
        self.reset()
        working = instruction
        if self.options.mistake_check:
            if frame0_jpeg is None:
                self.instruction_check_skipped = "no frame 0 was given at the start"
            else:
                assert self.vlm is not None
                check = await check_instruction(
                    self.vlm, instruction, frame0_jpeg, self.options, self.prompts
                )
                self.instruction_check = check
                self._count("check_instruction", check.problem)
                if check.problem is not None:
                    self._start_notes.append(f"instruction check unusable: {check.problem}")
                if check.correction is not None:
                    working = check.correction
                    self.corrections.append(
                        {
                            "step": 0,
                            "target": "instruction",
                            "before": instruction,
                            "after": check.correction,
                        }
                    )
        if self.options.translate:
            assert self.translator is not None
            self.translation = await translate_instruction(
                self.translator, working, self.options, self.prompts
            )
            self._count("translate", self.translation.problem)
            if self.translation.problem is not None:
                self._start_notes.append(
                    f"translation unusable: {self.translation.problem}; the Subtask List was "
                    "built from the untranslated instruction"
                )
            working = self.translation.instruction
        self.instruction = working
        return working

    async def check_step(
        self, subtask: Subtask | None, observation: Observation
    ) -> MistakeCheck | None:
        """Check ``subtask`` (the one the robot works on when the step's frame was taken:
        doing, else the first pending) against the frame; ``None`` when there is none (every
        subtask done)."""
        if subtask is None or self.vlm is None:
            return None
        self.step_checks += 1
        return await check_subtask(
            self.vlm,
            self.instruction,
            subtask,
            observation.image_jpeg,
            self.options,
            self.prompts,
            step=observation.step,
        )

    def apply_check(
        self, stl: SubtaskList, check: MistakeCheck | None, decision: Decision
    ) -> Decision:
        """The decision with the check's usage, notes and record added; an accepted
        correction replaces the subtask's description (seen from the next step on)."""
        if check is None:
            return decision
        notes = list(decision.notes)
        record = check.to_record()
        self._count("check_subtask", check.problem)
        if check.problem is not None:
            self.unusable_checks += 1
            notes.append(f"mistake check unusable: {check.problem}")
        if check.rejected is not None:
            notes.append(f"mistake check: correction rejected ({check.rejected})")
        if check.correction is not None and check.subtask_number is not None:
            before = stl.subtasks[check.subtask_number - 1].description
            stl.revise(check.subtask_number, check.correction)
            self.corrections.append(
                {
                    "step": check.step,
                    "target": "subtask",
                    "subtask": check.subtask_number,
                    "before": before,
                    "after": check.correction,
                }
            )
            notes.append(
                f"mistake check: subtask NO.{check.subtask_number} corrected from {before!r} "
                f"to {check.correction!r} (from the next step on)"
            )
        return replace(
            decision,
            usage=decision.usage + check.usage,
            notes=tuple(notes),
            extra={**decision.extra, "mistake_check": record},
        )

    def to_record(self) -> dict[str, Any]:
        """The episode record's ``translation``, ``mistake_check``, ``instruction_used`` and
        ``replies`` (per prompt of a module switched on: ``{"read": n, "unreadable": n}``)
        entries."""
        mistake: dict[str, Any] | None = None
        if self.options.mistake_check:
            check = self.instruction_check
            mistake = {
                "instruction": check.to_record() if check is not None else None,
                "instruction_skipped": self.instruction_check_skipped,
                "step_checks": self.step_checks,
                "unusable_checks": self.unusable_checks
                + (1 if check is not None and check.problem is not None else 0),
                "corrections": list(self.corrections),
            }
        return {
            "translation": self.translation.to_record() if self.translation else None,
            "mistake_check": mistake,
            "instruction_used": self.instruction or None,
            "replies": {
                name: {"read": read, "unreadable": unreadable}
                for name, (read, unreadable) in self.replies.items()
            },
        }
