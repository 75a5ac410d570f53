"""The deviation tables of T-araVLN and IMAC (docs/agents-language-authors.md) stay true to
the code they describe.

Each method's table has the columns what / the authors' code / agrivln / why / the authors'
behaviour, and every option its last column gives to restore the authors' behaviour is one
that ``agrivln eval`` accepts today: each backticked ``--flag value`` is parsed by the real
command line, each ``--agent-option KEY=VALUE`` by :class:`agrivln.agents.AgentOptions`, each
``--protocol`` names a preset.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from test_docs import cli_error, shell_commands

PAGE = Path(__file__).resolve().parents[1] / "docs" / "agents-language-authors.md"
COLUMNS = ["what", "the authors' code", "agrivln", "why", "the authors' behaviour"]
SECTIONS = {"T-araVLN": "tara", "IMAC-AgriVLN": "imac"}
_CODE = re.compile(r"(?<!`)`([^`\n]+)`(?!`)")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))]


def table(text: str, heading: str) -> list[list[str]]:
    """The rows of the first table under ``## heading`` (header first, the rule dropped)."""
    section = text.split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]
    lines = [x for x in section.splitlines() if x.startswith("|")]
    return [_cells(x) for x in lines if not re.fullmatch(r"\|[\s|:-]+\|?", x.strip())]


def restoring_options(cell: str) -> list[list[str]]:
    """The ``--flag ...`` fragments of one cell, as words."""
    return [shlex.split(code) for code in _CODE.findall(cell) if code.startswith("--")]


def option_problems(words: list[str]) -> list[str]:
    """Why ``agrivln eval <words>`` would be refused: by the parser, an agent option, a preset."""
    from agrivln.agents import AgentOptions
    from agrivln.protocol import ProtocolConfig

    problems = []
    if error := cli_error(["eval", *words], fragment=True):
        problems.append(error)
    pairs = iter(words)
    for word in pairs:
        value = next(pairs, "")
        try:
            if word == "--agent-option":
                key, _, raw = value.partition("=")
                AgentOptions.from_value({key: raw})
            elif word == "--protocol":
                ProtocolConfig.preset(value)
        except (TypeError, ValueError) as exc:
            problems.append(f"{word} {value}: {exc}")
    return problems


@pytest.mark.parametrize("heading", sorted(SECTIONS))
def test_each_method_has_a_deviation_table_whose_options_exist(heading: str) -> None:
    """Five columns, rows that fill them, and every restoring option accepted."""
    rows = table(PAGE.read_text(encoding="utf-8"), heading)
    assert rows[0] == COLUMNS, rows[0]
    assert len(rows) > 10, f"{heading}: {len(rows) - 1} rows"
    problems, checked = [], 0
    for row in rows[1:]:
        assert len(row) == len(COLUMNS) and row[0] and row[1] and row[2], row
        for words in restoring_options(row[-1]):
            checked += 1
            problems += [f"{heading}, {row[0]}: {p}" for p in option_problems(words)]
    assert checked >= 3, checked
    assert not problems, "\n".join(problems)


def test_the_option_checks_refuse_what_eval_refuses() -> None:
    """The checker above fails on a misspelt flag, an unknown agent option or value, and an
    unknown preset (so a renamed option makes the table test fail)."""
    assert option_problems(["--protocol", "a2a-tara", "--no-cache"]) == []
    assert option_problems(["--agent-option", "temperature=none"]) == []
    assert option_problems(["--no-cach"])
    assert option_problems(["--agent-option", "temprature=none"])
    assert option_problems(["--agent-option", "max_tokens=many"])
    assert option_problems(["--protocol", "a2a-imac"])


def test_the_commands_run_each_method_as_published() -> None:
    """Above the tables, one ``agrivln eval`` per method, each accepted by the parser, under
    the preset its published numbers were measured under (the default ``a2a`` unless the
    method names another), with the published models of the page's models table."""
    from agrivln.agents import method_info

    text = PAGE.read_text(encoding="utf-8")
    block = text.split("```bash\n", 1)[1].split("```", 1)[0]
    commands = {}
    for words in shell_commands(block):
        assert cli_error(words) is None, words
        commands[words[words.index("--method") + 1]] = words
    assert sorted(commands) == sorted(SECTIONS.values())
    models = table(text, "The published models")
    for method, words in commands.items():
        preset = words[words.index("--protocol") + 1] if "--protocol" in words else "a2a"
        assert preset == (method_info(method).protocol or "a2a"), (method, preset)
        (row,) = [r for r in models[1:] if SECTIONS.get(r[0]) == method]
        said = _plain(" ".join(row[1:]))
        for i, word in enumerate(words):
            if word in {"--llm", "--vlm", "--translator-llm"}:
                name = words[i + 1].split(":", 1)[1]  # the provider's prefix dropped
                assert _plain(name) in said, (method, name, row)


def _plain(text: str) -> str:
    """Lower case, letters and digits only (``GPT-4.1 mini`` and ``gpt-4.1-mini`` agree)."""
    return re.sub(r"[^a-z0-9]", "", text.lower())
