"""``agrivln models check`` against the local server, and ``agrivln models prices``."""

from __future__ import annotations

from typer.testing import CliRunner

from agrivln.cli import app
from chat_server import Fault, Reply

runner = CliRunner()


def test_check_prints_reply_latency_and_usage(chat_server):
    chat_server.push(Reply("ready", prompt_tokens=20, completion_tokens=1))
    result = runner.invoke(
        app, ["models", "check", "vllm:tiny", "--base-url", chat_server.url, "--image"]
    )
    assert result.exit_code == 0, result.output
    assert "'ready'" in result.output and "latency:" in result.output
    assert "input 20" in result.output and "unknown" in result.output
    assert len(chat_server.requests[0].image_urls) == 1


def test_check_reports_errors_clearly(chat_server):
    chat_server.push(Fault.status(401, "bad key"))
    result = runner.invoke(
        app, ["models", "check", "openai:gpt-4.1-mini", "--base-url", chat_server.url]
    )
    assert result.exit_code == 1
    assert "401 from" in result.output and "check OPENAI_API_KEY" in result.output


def test_check_uses_the_cache_only_when_asked(chat_server, tmp_path):
    path = str(tmp_path / "c.sqlite")
    base = ["models", "check", "vllm:tiny", "--base-url", chat_server.url]
    for extra in ([], ["--no-cache"], ["--cache", path], ["--cache", path]):
        result = runner.invoke(app, [*base, *extra])
        assert result.exit_code == 0, result.output
    # No cache twice, then one miss and one hit.
    assert chat_server.request_count == 3
    assert "cached: True" in result.output
    both = runner.invoke(app, [*base, "--cache", path, "--no-cache"])
    assert both.exit_code == 2 and "contradict" in both.output
    assert chat_server.request_count == 3


def test_prices_table():
    result = runner.invoke(app, ["models", "prices"])
    assert result.exit_code == 0, result.output
    assert "gpt-4.1-mini" in result.output and "as of" in result.output
