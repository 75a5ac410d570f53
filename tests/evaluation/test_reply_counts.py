"""Unreadable replies of the modules' prompts in a run's summary, and the exit they cause."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from agrivln.agents import AgentRecord
from agrivln.evaluation import EpisodeRecord, ReplyCount, RunSummary
from agrivln.evaluation._runner import reply_counts


def _summary(**replies: ReplyCount) -> RunSummary:
    return RunSummary(
        run_dir=Path("run"), selected=1, already_finished=0, finished=1, errors=0,
        interrupted=False, signal_number=None, sr=1.0, ne_m=0.0, model_calls=3,
        decision_calls=1, input_tokens=1, output_tokens=1, cost_usd=0.0, wall_s=1.0,
        replies=replies,
    )  # fmt: skip


def test_more_unreadable_than_read_fails_the_run_with_one_sentence_per_prompt() -> None:
    """A tie passes; more unreadable than read fails, naming the prompt, its source and the
    tags its reader knows; a prompt from --prompts is named by its file."""
    assert _summary(translate=ReplyCount(1, 1)).exit_code == 0
    failing = _summary(translate=ReplyCount(0, 3), check_subtask=ReplyCount(9, 1))
    assert failing.exit_code == 1
    (sentence,) = failing.reply_problems
    assert sentence.startswith("the replies to the prompt translate (shipped) could not be read "
                               "in 3 of 3 calls: its reader knows the tags <formal_instruction>, "
                               "<after_instruction>")  # fmt: skip
    sourced = dataclasses.replace(failing, prompt_sources={"translate": "p/translate.txt"})
    assert "prompt translate (p/translate.txt)" in sourced.reply_problems[0]
    checks = _summary(check_instruction=ReplyCount(0, 1))
    assert "<mistake>, <corrected_instruction>" in checks.reply_problems[0]


def test_reply_counts_reads_the_agent_section_and_ignores_what_is_not_counts() -> None:
    """An agent of one's own may write anything under replies: only non-negative whole
    numbers count."""
    agent = {
        "replies": {
            "translate": {"read": 2, "unreadable": 1},
            "odd": {"read": -1, "unreadable": 0},
            "bools": {"read": True, "unreadable": False},
            "text": "many",
        }
    }
    assert reply_counts(_record(agent)) == {"translate": ReplyCount(2, 1)}
    assert reply_counts(_record({})) == {} == reply_counts(_record({"replies": None}))


def _record(agent: dict[str, object]) -> EpisodeRecord:
    """An episode record whose agent section is ``agent`` (validated as every reader's
    agent section; the rest of the record is not needed here)."""
    return EpisodeRecord.model_construct(agent=AgentRecord.model_validate(agent))
