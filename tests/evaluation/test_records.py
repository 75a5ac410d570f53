"""The run folder's records as models: what they accept and refuse, what the one builder makes
of a decision, and the published JSON Schemas (docs/schemas/) equal to the models'."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import ValidationError

from agrivln.actions import Action
from agrivln.agents import AgentRecord, Decision
from agrivln.data import Observation, load_episode
from agrivln.evaluation import (
    RECORDS,
    EpisodeRecord,
    Manifest,
    ResultRow,
    StepRecord,
    build_episode,
    decided_step,
    json_schema,
    judge_step,
    new_step,
    result_row,
    take_decision,
)
from agrivln.evaluation._records import attribute_docs, migrate_manifest
from agrivln.models import Usage
from agrivln.protocol import ProtocolConfig, score_episode
from factory import BareAgent

ROOT = Path(__file__).resolve().parents[2]
RELEASE = Path(__file__).parent / "fixtures" / "release-0.1.0"


def _files(kind: str) -> list[Path]:
    return sorted((RELEASE / kind / "episodes").glob("*.json"))


@pytest.mark.parametrize("kind", ["replay", "closed-loop", "live"])
def test_a_folder_of_release_0_1_0_validates_as_the_models(kind):
    manifest = json.loads((RELEASE / kind / "manifest.json").read_text())
    assert manifest["schema"] == "agrivln.run/1"
    assert Manifest.model_validate(migrate_manifest(manifest)).schema_id == "agrivln.run/2"
    for line in (RELEASE / kind / "results.jsonl").read_text().splitlines():
        row = ResultRow.model_validate_json(line)
        assert row.to_json() == json.loads(line)  # a line reads and writes back as it was
    for path in _files(kind):
        record = EpisodeRecord.model_validate_json(path.read_bytes())
        assert record.episode == path.stem
        written = record.to_json()
        old = json.loads(path.read_text())
        # Every key of the old file is kept; only the usage objects gain Usage's own fields.
        assert set(written) == set(old)
        for before, after in zip(old["steps"], written["steps"], strict=True):
            assert set(before) - {"usage"} == set(after) - {"usage"}
            assert set(before["usage"]) <= set(after["usage"])


def test_unknown_keys_are_refused_except_in_the_open_places():
    path = _files("replay")[0]
    data = json.loads(path.read_text())
    for where in (data, data["steps"][0], data["score"], data["usage"], data["labels"][0]):
        where["surprise"] = 1
        with pytest.raises(ValidationError, match="surprise"):
            EpisodeRecord.model_validate(data)
        del where["surprise"]
    # The agent's section, a step's extra and its observation are open (typed as JSON).
    data["agent"]["a_method_field"] = {"any": [1, "json"]}
    data["steps"][0]["extra"]["a_module"] = {"alarm": True}
    data["steps"][0]["observation"] = {"pose": [0.0, 1.0, 0.5]}
    record = EpisodeRecord.model_validate(data)
    assert record.agent.model_extra["a_method_field"] == {"any": [1, "json"]}
    assert record.to_json()["steps"][0]["observation"] == {"pose": [0.0, 1.0, 0.5]}


def test_values_out_of_their_bounds_are_refused():
    data = json.loads(_files("replay")[0].read_text())
    for key, value in (("action", "[JUMP]"), ("time_ms", -200), ("subtask_states", ["started"])):
        step = dict(data["steps"][0], **{key: value})
        with pytest.raises(ValidationError, match=key):
            StepRecord.model_validate(step)
    with pytest.raises(ValidationError, match="sr"):
        ResultRow.model_validate({"episode": "farm_1", "sr": 2, "error": None})


class _ListAgent(BareAgent):
    """An agent with a start call, a record of its own and one call per step."""

    @property
    def start_usage(self):
        return Usage(input_tokens=50, output_tokens=10, cost_usd=0.002)

    def episode_record(self) -> dict:
        return {"method": "test", "decomposition_raw_reply": "x" * 50_000}


def _played(episode, decisions):
    steps = [
        decided_step(episode, Observation(episode.id, 200 * i, i, b""), d)
        for i, d in enumerate(decisions)
    ]
    return steps


def test_the_builder_caps_texts_and_sums_usage_once(tmp_path, episode_factory):
    episode = load_episode(episode_factory("farm_1"))
    call = Usage(input_tokens=100, output_tokens=5, latency_s=0.123456, cost_usd=0.001)
    decisions = [
        Decision(Action.FORWARD, thought="t" * 30_000, raw_text="r" * 30_000, usage=call),
        Decision(None, raw_text="??", usage=call, notes=("no action",), extra={"k": (1, 2)}),
        Decision(Action.STOP, usage=Usage(calls=1, cache_hits=1, cost_usd=0.0)),
    ]
    steps = _played(episode, decisions)
    assert [s.action for s in steps] == [Action.FORWARD, None, Action.STOP]
    assert steps[0].raw_reply.startswith("r" * 20_000) and "dropped" in steps[0].raw_reply
    assert len(steps[0].thought) < 20_100
    assert steps[0].correct is True and steps[1].correct is False
    assert steps[1].extra == {"k": [1, 2]}
    assert steps[2].to_json()["usage"]["cached"] is True
    assert steps[0].to_json()["usage"]["latency_s"] == 0.1235
    record = build_episode(
        episode, method="test", agent=_ListAgent(), steps=steps, score=None, error=None
    )
    assert record.usage.model_calls == 1 + 3
    assert record.usage.input_tokens == 50 + 200
    assert record.usage.cost_usd == pytest.approx(0.002 + 0.002)
    assert record.usage.decision_calls == 3 and record.usage.cache_hits == 1
    assert "dropped" in record.agent.model_extra["decomposition_raw_reply"]
    # What the builder makes, a reader takes back unchanged.
    again = EpisodeRecord.model_validate_json(record.model_dump_json())
    assert again.to_json() == record.to_json()


def test_a_price_unknown_in_one_step_makes_the_episode_cost_unknown(episode_factory):
    episode = load_episode(episode_factory("farm_1"))
    steps = _played(
        episode,
        [Decision(Action.FORWARD, usage=Usage(cost_usd=0.5)), Decision(Action.FORWARD, usage=Usage(cost_usd=None))],
    )
    record = build_episode(episode, method="m", agent=BareAgent(), steps=steps, score=None)
    assert record.usage.cost_usd is None
    assert result_row(record).cost_usd is None


def test_a_live_step_keeps_the_answer_apart_from_what_was_sent(episode_factory):
    episode = load_episode(episode_factory("farm_1"))
    step = new_step(3, 600, status="pending", tick_s=0.61, frame_index=4)
    take_decision(step, Decision(Action.LEFT_ROTATE, raw_text="r" * 30_000), live=True)
    assert step.agent_action is Action.LEFT_ROTATE and step.action is None
    judge_step(step, episode.labels)
    assert step.expert_action is Action.FORWARD and step.correct is False
    written = step.to_json()
    assert written["status"] == "pending" and "dropped" in written["raw_reply"]
    assert "command_seq" not in written  # written only when set
    replay = decided_step(episode, Observation(episode.id, 0, 0, b""), Decision(Action.FORWARD))
    assert not {"status", "tick_s", "agent_action", "extra", "observation"} & set(replay.to_json())


def test_a_record_with_a_score_gives_its_results_line(episode_factory):
    episode = load_episode(episode_factory("farm_1"))
    steps = _played(episode, [Decision(Action.FORWARD)] * 30 + [Decision(Action.STOP)] * 3)
    from agrivln.protocol import Answer

    answers = [Answer(s.time_ms, s.action) for s in steps]
    score = score_episode(episode.labels, episode.length_m, answers, [], None, ProtocolConfig())
    record = build_episode(episode, method="m", agent=None, steps=steps, score=score)
    row = result_row(record)
    assert (row.sr, row.outcome, row.error) == (score.sr, score.outcome, None)
    assert row.instruction_words == episode.instruction_words
    assert not any(k.startswith("cl_") for k in row.to_json())
    assert record.agent == AgentRecord()


@pytest.mark.parametrize("name", list(RECORDS))
def test_the_published_schemas_are_the_models(name):
    published = ROOT / "docs" / "schemas" / f"{name}.schema.json"
    assert published.is_file(), f"missing {published}"
    assert json.loads(published.read_text()) == json_schema(name), (
        f"{published} is not the schema of the model; regenerate it with "
        f"agrivln schema {name} > docs/schemas/{name}.schema.json"
    )


@pytest.mark.parametrize("name", list(RECORDS))
def test_the_schemas_describe_in_plain_text(name):
    """The models' docstrings link into the manual ([`Usage`][agrivln.models.Usage]); a
    schema's descriptions show the plain name instead, and no reST role."""
    text = json.dumps(json_schema(name))
    assert "][" not in text and ":class:" not in text and ":func:" not in text
    if name == "episode":
        assert "summed from the same `Usage`" in text


def test_agrivln_schema_prints_each_record(capsys):
    from typer.testing import CliRunner

    from agrivln.cli import app

    result = CliRunner().invoke(app, ["schema", "episode"])
    assert result.exit_code == 0
    assert json.loads(result.stdout) == json_schema("episode")
    result = CliRunner().invoke(app, ["schema", "results"])
    assert result.exit_code == 2
    assert "manifest, result, episode, step" in result.output


def test_a_standard_validator_accepts_the_files_by_the_published_schemas():
    """The published schemas are usable outside agrivln: a JSON Schema validator accepts the
    records of every kind of run, and refuses a key no record has."""
    jsonschema = pytest.importorskip("jsonschema")
    schemas = {n: json.loads((ROOT / "docs" / "schemas" / f"{n}.schema.json").read_text())
               for n in RECORDS}  # fmt: skip
    for kind in ("replay", "closed-loop", "live"):
        for path in _files(kind):
            record = EpisodeRecord.model_validate_json(path.read_bytes()).to_json()
            jsonschema.validate(record, schemas["episode"])
            for step in record["steps"][:3]:
                jsonschema.validate(step, schemas["step"])
        for line in (RELEASE / kind / "results.jsonl").read_text().splitlines():
            jsonschema.validate(json.loads(line), schemas["result"])
        manifest = json.loads((RELEASE / kind / "manifest.json").read_text())
        jsonschema.validate(migrate_manifest(manifest), schemas["manifest"])
    bad = dict(json.loads((RELEASE / "replay" / "results.jsonl").read_text().splitlines()[0]))
    bad["surprise"] = 1
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schemas["result"])


def _record_models() -> list[type]:
    from pydantic import BaseModel

    found, todo = [], [BaseModel]
    while todo:
        for sub in todo.pop().__subclasses__():
            if sub not in found and sub.__module__.startswith("agrivln."):
                found.append(sub)
            todo.append(sub)
    return found


def test_no_record_model_reads_its_docstrings_when_it_is_made():
    """pydantic's ``use_attribute_docstrings`` searches the import's frames for each class:
    about 0.25 s of CPU in every process that imports the records (each Ray actor, every
    command). It stays off; ``json_schema`` reads the docstrings instead (the published
    schemas above hold every description)."""
    models = _record_models()
    assert AgentRecord in models and len(models) > 10
    on = [m.__qualname__ for m in models if m.model_config.get("use_attribute_docstrings")]
    assert on == []


def test_attribute_docstrings_are_read_as_pydantic_reads_them():
    docs = attribute_docs(StepRecord)
    assert docs["step"] and docs["time_ms"]
    assert set(docs) <= set(StepRecord.model_fields)
    assert json_schema("step")["properties"]["step"]["description"] == docs["step"]
