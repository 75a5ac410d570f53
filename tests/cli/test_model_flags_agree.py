"""``--base-url``, ``--cache`` and ``--no-cache`` mean the same in every command that takes
them: one declaration (``agrivln.options``), one help text, one reading and one check; the
response cache is on unless ``--no-cache`` everywhere but ``agrivln models check``, whose help
says why."""

from __future__ import annotations

import inspect
import socket

import pytest
import typer.main
from typer.testing import CliRunner

from agrivln.cli import app
from agrivln.cli._options import DERIVED
from agrivln.options import CACHE_RULE, declared_options
from chat_server import Reply

runner = CliRunner()
COMMANDS_WITH_MODELS = {"eval", "live", "reproduce", "demo", "data mistakes", "models check"}


def _leaves(group, path=()):
    from typer.core import TyperGroup

    for name, command in group.commands.items():
        if isinstance(command, TyperGroup):
            yield from _leaves(command, (*path, name))
        else:
            yield " ".join((*path, name)), command


def _options_by_flag(flag: str) -> dict[str, tuple[object, object]]:
    """``{command: (options class, Option)}`` for every command taking ``flag``."""
    found = {}
    for name, command in _leaves(typer.main.get_command(app)):
        cls = DERIVED.get(inspect.unwrap(command.callback))
        for f, opt in declared_options(cls) if cls else ():
            if opt.flag == flag:
                found[name] = (cls, f, opt)
    return found


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_base_url_is_one_repeatable_flag_with_one_help_and_one_check():
    found = _options_by_flag("--base-url")
    assert set(found) == COMMANDS_WITH_MODELS
    helps = {name: opt.help for name, (_, _, opt) in found.items()}
    for name, (_, f, opt) in found.items():
        assert opt.form == "many", name  # repeatable everywhere
        assert f.default == (), name
        assert opt.help.startswith("Server URL of the models (else OPENAI_BASE_URL etc.); repeat"), name
        assert opt.check(("ftp://h/v1",)) == "'ftp://h/v1' is not an http:// or https:// URL", name
        assert "names no URL" in opt.check(("vlm=",) if "vlm=" in opt.help else ("",)), name
        assert opt.check(("http://a/v1", "https://b/v1", "host:8000")) is None, name
    # Balanced everywhere a run spreads its calls, each in turn where a check asks each:
    assert helps["eval"] == helps["live"] == helps["reproduce"]
    assert "each is asked in turn" in helps["models check"]
    assert "ROLE=URL" not in helps["models check"] and "(llm=) for one role" in helps["data mistakes"]
    assert "(llm=, vlm=) for one role" in helps["demo"]


@pytest.mark.parametrize(
    ("words", "message"),
    [
        (["models", "check", "vllm:m", "--base-url", "vlm=http://a/v1"],
         "--base-url 'vlm=http://a/v1' names the role 'vlm': give URL, or no ROLE= (one model here)"),
        (["data", "mistakes", "DIR", "--out", "OUT", "--llm", "openai:m", "--base-url", "vlm=http://a/v1"],
         "--base-url 'vlm=http://a/v1' names the role 'vlm': give URL, or ROLE=URL with ROLE one of llm"),
        (["models", "check", "vllm:m", "--base-url", "ftp://a/v1"],
         "--base-url 'ftp://a/v1' is not an http:// or https:// URL"),
        (["eval", "--dataset", "D", "--method", "random", "--out", "O", "--base-url", "VLM=http://a"],
         "--base-url 'VLM=http://a' names the role 'VLM'"),
        (["demo", "--out", "O", "--base-url", ""],  # "$URL" with URL unset: not the default server
         "--base-url '' names no URL: give URL, or ROLE=URL with ROLE one of llm, vlm"),
    ],
)  # fmt: skip
def test_a_bad_base_url_is_refused_with_one_sentence_before_anything_runs(words, message, tmp_path):
    words = [str(tmp_path / w) if w in ("DIR", "OUT", "D", "O") else w for w in words]
    result = runner.invoke(app, words)
    assert result.exit_code == 2, result.output
    assert "error: " in result.output and message in result.output
    assert not (tmp_path / "OUT").exists() and not (tmp_path / "O").exists()


def test_models_check_asks_every_server_in_turn(chat_server):
    chat_server.push(Reply("ready"))
    chat_server.push(Reply("ready"))
    result = runner.invoke(
        app, ["models", "check", "vllm:m", "--base-url", chat_server.url, "--base-url", chat_server.url + "/"]
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert chat_server.request_count == 2 and result.output.count("reply:     'ready'") == 2
    assert result.output.count("server:    ") == 2
    down = f"http://127.0.0.1:{_closed_port()}/v1"
    chat_server.push(Reply("ready"))
    result = runner.invoke(
        app, ["models", "check", "vllm:m", "--base-url", down, "--base-url", chat_server.url, "--max-retries", "0"]
    )  # fmt: skip
    assert result.exit_code == 1
    assert chat_server.request_count == 3  # the second still asked after the first failed
    assert "error: 1 of 2 servers did not answer" in result.output


def test_the_cache_flags_are_declared_once_and_differ_only_in_models_check():
    no_cache, cache = _options_by_flag("--no-cache"), _options_by_flag("--cache")
    assert set(no_cache) >= COMMANDS_WITH_MODELS and set(cache) >= COMMANDS_WITH_MODELS
    for name in COMMANDS_WITH_MODELS:
        _, f, opt = no_cache[name]
        assert (f.default, opt.form) == (True, "switch_off"), name  # on unless --no-cache
        assert opt.help == no_cache["eval"][2].help, name
        assert "any kind" in opt.help and "perception" in opt.help
        if name != "models check":
            assert cache[name][2].help == cache["eval"][2].help, name
    from agrivln.cli._models import CHECK_CACHE_WHY

    assert CHECK_CACHE_WHY in cache["models check"][2].help
    assert "--no-cache" in CACHE_RULE and "perception" in CACHE_RULE


def test_models_check_reaches_the_server_unless_a_cache_is_named(chat_server, tmp_path):
    """Its one difference, as its help says: no stored reply without --cache PATH."""
    base = ["models", "check", "vllm:m", "--base-url", chat_server.url]
    for _ in range(2):
        chat_server.push(Reply("ready"))
        assert runner.invoke(app, base).exit_code == 0
    assert chat_server.request_count == 2
    path = str(tmp_path / "c.sqlite")
    chat_server.push(Reply("ready"))
    assert runner.invoke(app, [*base, "--cache", path]).exit_code == 0
    hit = runner.invoke(app, [*base, "--cache", path])
    assert chat_server.request_count == 3 and "cached: True" in hit.output


def test_a_refused_base_url_never_prints_its_key():
    result = runner.invoke(app, ["models", "check", "vllm:m", "--base-url", "ftp://me:SECRET@h/v1?api-key=SECRET"])
    assert result.exit_code == 2 and "is not an http:// or https:// URL" in result.output
    assert "SECRET" not in result.output
