"""The A2A replay protocol (``specs/a2a-protocol.md``): configuration, judging, the online
session with early termination, per-episode scoring and aggregation.

Everything here is a pure function of recorded data, except :class:`ReplaySession`, which
only holds the answers of one episode as they arrive.
"""

from agrivln.protocol._aggregate import Aggregate, aggregate, group_rows, subtask_quantity
from agrivln.protocol._config import DEFAULT_PRESET, PRESETS, ProtocolConfig
from agrivln.protocol._interface import Session, SessionKind
from agrivln.protocol._rules import (
    Answer,
    StateRecord,
    judge_answer,
)
from agrivln.protocol._score import SCORE_KEYS, EpisodeScore, score_episode
from agrivln.protocol._session import ReplaySession, SessionFinishedError

__all__ = [
    "DEFAULT_PRESET",
    "PRESETS",
    "SCORE_KEYS",
    "Aggregate",
    "Answer",
    "EpisodeScore",
    "ProtocolConfig",
    "ReplaySession",
    "Session",
    "SessionFinishedError",
    "SessionKind",
    "StateRecord",
    "aggregate",
    "group_rows",
    "judge_answer",
    "score_episode",
    "subtask_quantity",
]
