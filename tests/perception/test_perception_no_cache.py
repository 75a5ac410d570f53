"""``--no-cache`` means no stored answer of any kind: ``agrivln eval --method mde`` with a
real (tiny) ``hf:`` depth estimator writes its per-frame perception cache, and with
``--no-cache`` neither reads nor writes it (nor the response cache)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agrivln.cli import app

STL = (
    '<thought>t</thought><subtask_list>[{"step": 1, "subtask": "Walk to the door", '
    '"start_condition": "always", "end_condition": "The door is reached"}]</subtask_list>'
)


def _respond(request) -> str:
    if "Instruction:" in request.text and "Subtask List:" not in request.text:
        return STL
    return (
        "<thought>looking</thought><action>[FORWARD]</action>"
        "<state>Subtask NO.1 changes from pending to doing</state>"
    )


@pytest.fixture(scope="module")
def tiny_depth(tmp_path_factory) -> Path:
    pytest.importorskip("transformers")
    sys.path.insert(0, str(Path(__file__).parent))
    from tiny_perception import build_tiny_depth

    return build_tiny_depth(tmp_path_factory.mktemp("tiny_depth") / "depth")


def test_no_cache_stores_and_reads_no_perception_result(
    episode_factory, chat_server, tiny_depth, tmp_path, monkeypatch
):
    episode_factory("farm_1")
    chat_server.responder = _respond
    responses = tmp_path / "responses.sqlite"
    monkeypatch.setenv("AGRIVLN_CACHE", str(responses))

    def run(out: Path, perception: Path, *extra: str):
        args = [
            "eval", "--dataset", str(episode_factory.root), "--method", "mde",
            "--llm", "openai:test-llm", "--vlm", "openai:test-vlm", "--out", str(out),
            "--base-url", chat_server.url, "--no-progress",
            "--agent-option", f"depth_estimator=hf:{tiny_depth}",
            "--agent-option", f"perception_cache={perception}", *extra,
        ]  # fmt: skip
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
        return result

    cached = tmp_path / "cached.sqlite"
    run(tmp_path / "on", cached)
    assert cached.is_file() and cached.stat().st_size > 0  # the rule: stored by default
    assert responses.is_file()

    responses.unlink()
    uncached = tmp_path / "uncached.sqlite"
    asked = len(chat_server.requests)
    run(tmp_path / "off", uncached, "--no-cache")
    assert not uncached.exists()  # no depth stored
    assert not responses.exists()  # no reply stored
    assert len(chat_server.requests) > asked  # every answer asked again
