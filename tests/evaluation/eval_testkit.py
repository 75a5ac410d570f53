"""Helpers of the evaluation tests: small varied datasets and an agent whose answers are a
pure function of (episode, time), so that the full official loop can be replayed exactly."""

from __future__ import annotations

import hashlib
from pathlib import Path

import factory
from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.agents import Decision
from agrivln.data import dataset_fingerprint
from agrivln.evaluation import build_manifest
from agrivln.models import Usage
from agrivln.protocol import Answer, ProtocolConfig
from factory import BareAgent

# The chat server's answer to a decomposition request in the eval tests: two subtasks, so a
# run that finishes both scores isr_total 2.
STL_REPLY = (
    "<thought>two parts</thought><subtask_list>["
    '{"step": 1, "subtask": "walk down the row", "start_condition": "always", '
    '"end_condition": "at the gate"}, '
    '{"step": 2, "subtask": "stop at the gate", "start_condition": "at the gate", '
    '"end_condition": "stopped"}]</subtask_list>'
)

EPISODES: dict[str, dict] = {
    "farm_1": {"info_extra": {"subtask_quantity": 2}},
    "farm_2": {
        "labels": [("[FORWARD]", 0.0, 5.0), ("[STOP]", 5.0, 6.0)],
        "info_extra": {"subtask_quantity": 2},
    },
    "forest_1": {
        "labels": [
            ("[LEFT ROTATE]", 0.0, 1.0),
            ("[FORWARD]", 1.0, 4.0),
            ("[RIGHT ROTATE]", 4.0, 5.0),
            ("[FORWARD]", 5.0, 8.0),
            ("[STOP]", 8.0, 9.0),
        ],
        "info_extra": {"subtask_quantity": 3},
        "length": 9.5,
    },
    "garden_1": {
        "labels": [("[WAIT]", 0.0, 0.6), ("[FORWARD]", 0.6, 7.0), ("[STOP]", 7.0, 8.0)],
        "info_extra": {"subtask_quantity": 4},
    },
    "village_1": {"labels": [("[FORWARD]", 0.0, 4.0), ("[STOP]", 4.0, 5.0)]},
}


def write_varied_dataset(root: Path, n_copies: int = 1) -> Path:
    """The episodes above (``n_copies`` of each, numbered on) with unique instructions."""
    specs: dict[str, dict] = {}
    for copy in range(n_copies):
        for episode_id, kwargs in EPISODES.items():
            scene, number = episode_id.rsplit("_", 1)
            new_id = f"{scene}_{int(number) + copy * 10}"
            specs[new_id] = dict(
                kwargs,
                instruction=f"Walk down the row to the gate, then stop there (episode {new_id}).",
            )
    return factory.write_dataset(root, specs)


def answer_at(episode_id: str, labels, time_ms: int) -> Action | None:
    """A deterministic, imperfect answer: the expert's mostly, something else sometimes."""
    h = int(hashlib.sha256(f"{episode_id}:{time_ms}".encode()).hexdigest()[:6], 16)
    expert = next((i.action for i in labels if i.covers(time_ms)), Action.STOP)
    if expert is Action.WAIT:
        expert = Action.FORWARD
    if h % 7 == 0:
        return AGENT_ACTIONS[h % 4]
    if h % 11 == 0:
        return None
    return expert


class TimeAgent(BareAgent):
    """An agent answering :func:`answer_at`; one model call of 10 tokens per step."""

    def __init__(self, episode, *, fail_at_ms: int | None = None) -> None:
        self.episode = episode
        self.fail_at_ms = fail_at_ms
        self.calls = 0

    async def start(self, episode_start) -> None:
        assert episode_start.instruction == self.episode.instruction
        assert episode_start.episode_id == self.episode.id
        assert episode_start.first_observation.time_ms == 0

    async def act(self, observation) -> Decision:
        if self.fail_at_ms is not None and observation.time_ms >= self.fail_at_ms:
            raise RuntimeError(f"backend down at {observation.time_ms} ms")
        self.calls += 1
        action = answer_at(self.episode.id, self.episode.labels, observation.time_ms)
        return Decision(
            action,
            thought="t",
            raw_text=f"<action>{action}</action>",
            usage=Usage(input_tokens=10, output_tokens=2),
        )


def full_loop_answers(episode, config: ProtocolConfig | None = None) -> list[Answer]:
    """The answers of the full loop of spec §2 (every time, ending after the third STOP)."""
    config = config or ProtocolConfig()
    answers, stops = [], 0
    for t in config.decision_times_ms(episode.t_stop_ms):
        action = answer_at(episode.id, episode.labels, t)
        answers.append(Answer(t, action))
        stops += action is Action.STOP
        if stops >= config.stop_answers_to_end:
            break
    return answers


def manifest(ds, root, **overrides) -> dict:
    """The manifest of a ``TimeAgent`` run over ``ds`` (keyword arguments of
    ``build_manifest`` override the defaults)."""
    kwargs = dict(
        dataset_path=root,
        dataset_fingerprint=dataset_fingerprint(ds),
        dataset_episodes=len(ds.episodes),
        method="time-agent",
        models={"llm": None, "vlm": "openai:m"},
        protocol=ProtocolConfig(),
        config={"seed": 0, "concurrency": 4},
    )
    kwargs.update(overrides)
    return build_manifest(**kwargs)


def lines_json(store) -> list[dict]:
    """The store's results lines as the JSON the file holds (the contract users read)."""
    return [row.to_json() for row in store.read_results()]


def record_of(store, episode_id: str) -> dict | None:
    """The episode's record as the JSON the file holds; ``None`` when it cannot be read."""
    record = store.read_episode(episode_id)
    return None if record is None else record.to_json()
