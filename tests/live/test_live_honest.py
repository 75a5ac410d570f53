"""``agrivln live`` keeps what eval keeps honest (issue 28): a model's error is one plain line
in the record and the output, and ``--seed`` reaches every call and the response cache's key."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from live_kit import step_reply, video_options

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluation"))
import eval_testkit as kit

from agrivln.agents import make_agent
from agrivln.evaluation import load_method_models
from agrivln.live import run_live

FORGED = "bad \x1b[31mred\u202egnp.exe\nerror: a forged second line"
"""An error text a library could raise: an ESC sequence, U+202E, a newline."""
SHOWN = "ValueError: bad \\x1b[31mred\\u202egnp.exe"
"""What the record keeps of it: its kind and first line, control characters escaped."""


def _raising(where: str):
    """The random agent, whose ``where`` (``act`` or ``start``) raises ``FORGED``."""
    agent = make_agent("random")

    async def fail(*args, **kwargs):
        raise ValueError(FORGED)

    setattr(agent, where, fail)
    return agent


def _no_control_character(tmp_path: Path, printed: str) -> None:
    assert "\x1b" not in printed and "\u202e" not in printed and "forged" not in printed
    for path in (tmp_path / "rec").rglob("*.json*"):
        text = path.read_text(encoding="utf-8")
        assert "\x1b" not in text and "\u202e" not in text and "forged" not in text, path


def test_a_step_error_is_one_plain_line_in_the_record_and_the_output(tmp_path, capsys):
    """An agent's error during a step: its kind and first line, control characters escaped,
    in the step's record, the watchdog's stop and what is printed (as eval keeps a model
    error); before, the raw text was stored and printed."""
    run_live(video_options(tmp_path, max_seconds=1.0), agent=_raising("act"))
    record = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())
    errors = [s["error"] for s in record["steps"] if s.get("error")]
    assert errors and set(errors) == {SHOWN}, errors
    live = json.loads((tmp_path / "rec" / "live.json").read_text())
    assert [s["detail"] for s in live["watchdog_stops"] if s["cause"] == "model_error"] == [SHOWN]
    printed = capsys.readouterr()
    assert SHOWN in printed.err
    _no_control_character(tmp_path, printed.out + printed.err)


def test_the_error_that_ends_a_run_is_one_plain_line(tmp_path, capsys):
    """The agent fails to start: the run's error (live.json, the summary) is one plain line."""
    summary = run_live(video_options(tmp_path, max_seconds=1.0), agent=_raising("start"))
    assert summary.error == SHOWN
    assert json.loads((tmp_path / "rec" / "live.json").read_text())["error"] == SHOWN
    printed = capsys.readouterr()
    assert f"error: {SHOWN}" in printed.err
    _no_control_character(tmp_path, printed.out + printed.err)


@pytest.fixture
def _key(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)


def test_seed_reaches_the_server_and_the_cache_key(tmp_path, chat_server, _key):
    """At temperature 0.9, --seed 1, --seed 2 and --seed 1 again: every call names its run's
    seed; the Subtask List (the same question each time) is asked again under --seed 2 and
    answered by the cache under --seed 1 again (before, the seed never reached the calls).
    Which frames a live run decides on depends on timing, so the decisions of the third run
    may or may not be cached; only the first two runs must ask the server."""
    chat_server.responder = lambda r: step_reply("[FORWARD]") if r.image_urls else kit.STL_REPLY
    cache = tmp_path / "responses.sqlite"
    planned = []
    for n, seed in enumerate((1, 2, 1)):
        before = len(chat_server.requests)
        (tmp_path / f"r{n}").mkdir()
        options = video_options(
            tmp_path / f"r{n}", max_seconds=1.0, method="agrivln", llm="openai:test-llm", vlm="openai:test-vlm",
            base_url=(chat_server.url,), cache_path=cache, seed=seed,
            agent_options={"temperature": 0.9},
        )  # fmt: skip
        models = load_method_models("agrivln", options.model_flags, max_in_flight=1)
        run_live(options, models=models)
        asked = chat_server.requests[before:]
        # The third run (seed 1 again) may find every answer in the cache: its frames are
        # the first run's whenever the same frames are decided on (a quiet machine).
        assert asked or n == 2
        assert {r.body.get("seed") for r in asked} <= {seed}
        planned.append(sum(1 for r in asked if not r.image_urls))
    assert planned == [1, 1, 0], planned


def test_a_seed_no_server_takes_is_refused_before_the_run(tmp_path):
    """--seed -5 or 2**32: one sentence naming the flag, nothing recorded."""
    from agrivln.live import LiveSetupError

    for seed in (-5, 2**32):
        with pytest.raises(LiveSetupError, match=r"--seed must be a whole number from 0 to 2\*\*32"):
            run_live(video_options(tmp_path, max_seconds=1.0, seed=seed), agent=make_agent("random"))
    assert not (tmp_path / "rec").exists()
