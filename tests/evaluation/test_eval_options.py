"""The settings of ``agrivln eval`` are declared once: flags, checks, the manifest's config and
the resume comparison are derived from the same declarations."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import typer.main

from agrivln.cli import app
from agrivln.evaluation import RUNTIME_KEYS, EvalOptions
from agrivln.options import declared_options


def _eval_click_command():
    return typer.main.get_command(app).commands["eval"]


def test_every_declared_option_is_a_flag_of_agrivln_eval_and_nothing_else_is():
    """The command's flags are exactly the declared ones (plus ``--help``)."""
    flags = {opt for p in _eval_click_command().params for opt in p.opts}
    declared = {opt.flag for _, opt in declared_options(EvalOptions)}
    assert flags - {"--help"} == declared
    # The contract flags of earlier issues are all there, spelled as before.
    for flag in (
        "--dataset", "--method", "--out", "--llm", "--vlm", "--concurrency", "--protocol",
        "--scenes", "--episodes", "--limit", "--seed", "--no-cache", "--cache",
        "--request-timeout", "--official-layout", "--force", "--base-url", "--closed-loop",
        "--no-progress", "--agent-option", "--max-in-flight",
    ):  # fmt: skip
        assert flag in declared


def test_runtime_keys_are_derived_and_keep_the_earlier_ones():
    """Settings that change how a run goes (not what it answers) are never compared."""
    earlier = {
        "concurrency", "progress", "request_timeout_s", "use_cache", "cache_path", "base_url",
        "scenes", "episodes", "limit", "official_layout",
    }  # fmt: skip
    assert earlier <= RUNTIME_KEYS
    assert "max_in_flight" in RUNTIME_KEYS
    assert not {"seed", "agent_options", "closed_loop", "method"} & RUNTIME_KEYS


def test_checks_name_the_flag_and_the_manifest_records_the_declared_settings(tmp_path):
    """Each check runs from its declaration; the config holds every recorded field."""
    base = {"dataset": tmp_path, "method": "random", "out": tmp_path / "run"}
    bad = EvalOptions(
        **base, concurrency=0, max_in_flight=0, limit=0, request_timeout_s=0.0, protocol="x"
    )
    problems = bad.problems()
    assert "--concurrency must be at least 1 (got 0)" in problems
    assert "--max-in-flight must be at least 1 (got 0)" in problems
    assert "--limit must be at least 1 (got 0)" in problems
    assert "--request-timeout must be a positive number of seconds (got 0.0)" in problems
    assert any(p.startswith("--protocol is refused: unknown protocol preset 'x'") for p in problems)
    assert EvalOptions(**{**base, "method": "nope"}).problems()[0].startswith("--method is refused")
    assert (
        "unknown agent option(s) wings"
        in EvalOptions(**base, agent_options={"wings": "2"}).problems()[0]
    )
    good = EvalOptions(**base, scenes=("farm,forest", "garden"), cache_path=Path("c.db"))
    assert good.problems() == [] and good.scenes == ("farm", "forest", "garden")
    assert good.requests_in_flight == good.concurrency == 8
    assert EvalOptions(**base, max_in_flight=2).requests_in_flight == 2
    record = good.config_record()
    recorded = {f.name for f, opt in declared_options(EvalOptions) if opt.recorded}
    assert set(record) == recorded
    assert record["scenes"] == ["farm", "forest", "garden"] and record["cache_path"] == "c.db"


def test_a_new_setting_is_one_declaration():
    """A field declared with ``option`` becomes a flag, a check and a manifest key at once."""
    from agrivln.cli._options import options_command
    from agrivln.options import option, options_model

    @options_model
    class Demo:
        level: int = option(
            default=3,
            flag="--level",
            help="How high.",
            check=lambda v: None if v < 9 else "too high",
            recorded=True,
        )
        names: tuple[str, ...] = option(default=(), flag="--names", help="Names.", form="many")

    got: list[Demo] = []
    cli = typer.Typer()
    cli.command()(options_command(Demo, got.append, "Demo."))
    from typer.testing import CliRunner

    result = CliRunner().invoke(cli, ["--level", "4", "--names", "a,b", "--names", "c"])
    assert result.exit_code == 0, result.output
    assert got[0].level == 4 and got[0].names == ("a,b", "c")
    assert dataclasses.is_dataclass(got[0])
    from agrivln.evaluation._options import option_problems

    assert option_problems(Demo(level=10)) == ["--level too high"]


@pytest.mark.parametrize("text, value", [("true", True), ("off", False), ("None", None)])
def test_agent_option_text_takes_the_field_type_from_its_annotation(text, value):
    """No second table of types: ``bool | None`` fields read true/false/none from text."""
    from agrivln.agents import AgentOptions

    assert AgentOptions.from_value({"stop_guard": text}).stop_guard is value


def test_base_url_repeats_and_per_role():
    """--base-url repeats (several servers) and ROLE=URL gives one role its own servers; one
    URL is recorded as a string, as before the flag repeated."""
    from agrivln.options import ModelFlags

    flags = ModelFlags(base_url=("http://a/v1", "http://b/v1", "vlm=http://v/v1"))
    assert flags.servers_for("llm") == ("http://a/v1", "http://b/v1")
    assert flags.servers_for("vlm") == ("http://v/v1",)
    assert ModelFlags(base_url="http://a/v1").base_url == ("http://a/v1",)
    one = EvalOptions(dataset=Path("d"), method="random", out=Path("o"), base_url=("http://a/v1",))
    assert one.config_record()["base_url"] == "http://a/v1"
    assert (
        EvalOptions(dataset=Path("d"), method="random", out=Path("o")).config_record()["base_url"]
        is None
    )


def test_the_library_settings_are_no_flags_and_reach_what_they_set():
    """``backoff_base_s`` (the models' first retry delay) and ``fit_cache`` (where blind's fit
    is kept) are settings of library callers, not flags nor manifest keys; the backoff
    reaches the models a run builds (through ``model_flags`` too), ``None`` keeps the
    models' default."""
    from agrivln.evaluation import load_method_models
    from agrivln.models import ModelSettings

    declared = {f.name for f, _ in declared_options(EvalOptions)}
    assert {"backoff_base_s", "fit_cache"} & declared == set()
    options = EvalOptions(dataset=Path("d"), method="vlm", out=Path("o"), vlm="openai:m",
                          base_url="http://127.0.0.1:9/v1", use_cache=False, backoff_base_s=0.0)  # fmt: skip
    assert "backoff_base_s" not in options.config_record()
    for flags, expected in ((options.model_flags, 0.0),
                            (dataclasses.replace(options, backoff_base_s=None).model_flags,
                             ModelSettings().backoff_base_s)):  # fmt: skip
        (model,) = [m for m in load_method_models("vlm", flags, max_in_flight=1).values() if m]
        assert model.settings.backoff_base_s == expected
