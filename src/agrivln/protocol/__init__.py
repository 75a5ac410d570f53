"""The A2A replay protocol (``specs/a2a-protocol.md``): configuration, judging, the online
session with early termination, per-episode scoring and aggregation.

Everything here is a pure function of recorded data, except [`ReplaySession`][], which
only holds the answers of one episode as they arrive.
"""

from agrivln.protocol._aggregate import Aggregate, aggregate, group_rows, subtask_quantity
from agrivln.protocol._config import DEFAULT_PRESET, PRESETS, ProtocolConfig
from agrivln.protocol._interface import Session, SessionKind
from agrivln.protocol._rules import (
    OUTCOMES,
    SUBTASK_STATES,
    Answer,
    Outcome,
    StateRecord,
    SubtaskState,
    expected_action,
    judge_answer,
)
from agrivln.protocol._score import SCORE_KEYS, EpisodeScore, score_episode
from agrivln.protocol._session import ReplaySession, SessionFinishedError

__all__ = [
    "DEFAULT_PRESET",
    "OUTCOMES",
    "PRESETS",
    "SCORE_KEYS",
    "SUBTASK_STATES",
    "Aggregate",
    "Answer",
    "EpisodeScore",
    "Outcome",
    "ProtocolConfig",
    "ReplaySession",
    "Session",
    "SessionFinishedError",
    "SessionKind",
    "StateRecord",
    "SubtaskState",
    "aggregate",
    "expected_action",
    "group_rows",
    "judge_answer",
    "score_episode",
    "subtask_quantity",
]
