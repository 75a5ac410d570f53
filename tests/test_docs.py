"""The manual cannot drift from the code.

Checked, over every page of ``docs/`` (with the files it includes) and the README:

- the generated CLI reference (``docs/hooks/cli_reference.py``) has a section for every
  command of the real typer app, and every flag and argument of that command in it;
- every ``agrivln ...`` command line of a ``bash`` block is accepted by the real command line's
  parser (click's ``make_context``: unknown flags, missing values, bad types and missing
  required options fail; nothing is run), and every ``agrivln ...`` in inline code too (there
  a missing required option is allowed: it is a fragment);
- every Python block compiles, the ``agrivln`` names it imports exist, and every dotted
  ``agrivln.x.y`` name written as inline code resolves; every ``json`` block parses;
- blocks placed right after ``<!-- docs-test: run -->`` are executed (cheap ones: shell
  commands through the real CLI in a subprocess, Python in-process), in a temporary folder
  that holds a small dataset ``a2a/`` (episodes ``farm_1`` and ``farm_12``); blocks after
  ``<!-- docs-test: run slow -->`` too, under ``-m slow`` (the offline walkthrough of the
  evaluation page);
- the tables of agent options (agents.md) and model settings (models.md) name every field of
  ``AgentOptions`` and ``ModelSettings``;
- every page of ``docs/`` is in the nav of ``mkdocs.yml`` and every Python API page the hook
  makes names a package that exists;
- the README is at most 10,000 characters and its links lead to files that exist and to
  headings that exist in them.

The checkers are also run on bad input (an unknown flag, a missing name, a broken anchor), so
a test here fails when the docs drift.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import json
import re
import shlex
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from factory import write_episode

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"
RUN_MARKER = "<!-- docs-test: run -->"
SLOW_RUN_MARKER = "<!-- docs-test: run slow -->"
README_MAX_CHARS = 10_000

_INCLUDE = re.compile(r'^--8<--\s+"([^"]+)"\s*$', re.MULTILINE)
_FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([\w+-]*)")
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_INLINE = re.compile(r"(?<!`)`([^`\n]+)`(?!`)")
_DOTTED = re.compile(r"agrivln(?:\.[A-Za-z_]\w*)+(?:\(.*\))?")


def _hook(name: str) -> Any:
    path = DOCS / "hooks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"docs_hook_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------- reading the pages


def pages() -> list[Path]:
    """Every hand-written page of the site (the hooks' folder is code, not pages)."""
    return sorted(p for p in DOCS.rglob("*.md") if "hooks" not in p.relative_to(DOCS).parts)


def page_text(path: Path) -> str:
    """A page's text with ``--8<-- "file"`` includes replaced by the file (as the site does)."""
    text = path.read_text(encoding="utf-8")
    return _INCLUDE.sub(lambda m: (ROOT / m.group(1)).read_text(encoding="utf-8"), text)


@dataclass(frozen=True)
class Block:
    """One fenced code block of a page."""

    where: str
    lang: str
    text: str
    run: bool
    slow: bool = False


def blocks(text: str, where: str) -> Iterator[Block]:
    """The fenced code blocks of a Markdown text, with their language and run marker."""
    lines = text.split("\n")
    i = 0
    previous = ""
    while i < len(lines):
        match = _FENCE.match(lines[i])
        if not match:
            if lines[i].strip():
                previous = lines[i].strip()
            i += 1
            continue
        indent, fence, lang = match.groups()
        start = i
        body = []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            body.append(lines[i][len(indent) :] if lines[i].startswith(indent) else lines[i])
            i += 1
        run = previous in {RUN_MARKER, SLOW_RUN_MARKER}
        slow = previous == SLOW_RUN_MARKER
        yield Block(f"{where}:{start + 1}", lang.lower(), "\n".join(body), run, slow)
        previous = ""
        i += 1


def prose(text: str) -> str:
    """The text outside fenced code blocks."""
    out, fence = [], None
    for line in text.split("\n"):
        match = _FENCE.match(line)
        if match and (fence is None or line.strip().startswith(fence)):
            fence = match.group(2) if fence is None else None
            continue
        if fence is None:
            out.append(line)
    return "\n".join(out)


def all_texts() -> list[tuple[str, str]]:
    """(name, text) of every page and of the README."""
    texts = [(str(p.relative_to(ROOT)), page_text(p)) for p in pages()]
    return [*texts, ("README.md", README.read_text(encoding="utf-8"))]


# ---------------------------------------------------------------- the command line


def cli_root() -> Any:
    import typer.main

    from agrivln.cli import app

    return typer.main.get_command(app)


def _is_group(command: Any) -> bool:
    return isinstance(getattr(command, "commands", None), dict)


def cli_error(words: list[str], *, fragment: bool = False) -> str | None:
    """Why ``agrivln <words>`` is refused by the real parser, or None when it is accepted.

    Nothing is run: each level is parsed with ``make_context`` and the subcommand resolved,
    as click does before it calls a command. ``fragment`` accepts a missing required option
    or argument (inline mentions such as ``agrivln eval --closed-loop``).
    """
    command, name, parent, args = cli_root(), "agrivln", None, list(words)
    while True:
        try:
            ctx = command.make_context(name, args, parent=parent)
        except Exception as exc:
            kind = type(exc).__name__
            if kind == "Exit" and getattr(exc, "exit_code", 1) == 0:  # --help, --version
                return None
            if fragment and kind == "MissingParameter":
                return None
            if fragment and kind == "NoArgsIsHelpError":
                return None
            return f"{kind}: {exc}"
        if not _is_group(command):
            return None
        rest = [*ctx._protected_args, *ctx.args]
        if not rest:
            return None
        try:
            sub_name, command, args = command.resolve_command(ctx, rest)
        except Exception as exc:
            return f"{type(exc).__name__}: {exc}"
        name, parent = sub_name, ctx


def shell_commands(script: str) -> Iterator[list[str]]:
    """The ``agrivln`` command lines of a shell script, as words (env prefixes dropped)."""
    logical = re.sub(r"\\\n", " ", script)
    for line in logical.split("\n"):
        line = line.strip()
        if line.startswith("$ "):
            line = line[2:]
        if not line or line.startswith("#"):
            continue
        lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True
        try:
            tokens = list(lexer)
        except ValueError:
            continue
        segment: list[str] = []
        for token in [*tokens, ";"]:
            if token in {";", "&&", "||", "|", "&"}:
                yield from _agrivln_words(segment)
                segment = []
            else:
                segment.append(token)


def _agrivln_words(segment: list[str]) -> Iterator[list[str]]:
    words = list(segment)
    while words and (re.match(r"^[A-Za-z_]\w*=", words[0]) or words[0] in {"time", "env"}):
        words.pop(0)
    if words and words[0] == "agrivln":
        cleaned, skip = [], False
        for word in words[1:]:
            if skip:
                skip = False
            elif word in {">", ">>", "<", "2>"}:
                skip = True
            else:
                cleaned.append(word)
        yield cleaned


def inline_commands(text: str) -> Iterator[list[str]]:
    """``agrivln ...`` command lines written as inline code in prose."""
    for code in _INLINE.findall(prose(text)):
        code = code.replace("\\|", "|")
        if code.startswith("agrivln ") and not code.startswith("agrivln COMMAND"):
            yield from shell_commands(code)


# ---------------------------------------------------------------- Python names


def resolve(dotted: str) -> object:
    """The object a dotted ``agrivln.x.y`` name stands for (raises when there is none)."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(dotted)


def python_problems(source: str, where: str) -> list[str]:
    """What is wrong with a Python block: a syntax error, or an ``agrivln`` import that fails."""
    try:
        tree = ast.parse(source, filename=where)
        compile(source, where, "exec", flags=ast.PyCF_ALLOW_TOP_LEVEL_AWAIT)
    except SyntaxError as exc:
        return [f"{where}: {exc}"]
    problems = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("agrivln"):
            module = importlib.import_module(node.module or "")
            problems += [
                f"{where}: {node.module} has no {a.name}"
                for a in node.names
                if not hasattr(module, a.name)
            ]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("agrivln"):
                    try:
                        importlib.import_module(alias.name)
                    except ImportError as exc:
                        problems.append(f"{where}: import {alias.name}: {exc}")
    return problems


def dotted_names(text: str) -> Iterator[str]:
    """The ``agrivln.x.y`` names written as whole inline code spans in prose."""
    for code in _INLINE.findall(prose(text)):
        for piece in code.split(" / "):
            if _DOTTED.fullmatch(piece.strip()):
                yield piece.strip().split("(")[0]


_SIGNATURE = re.compile(r"([A-Za-z_][\w.]*)\((.*)\)(\s*->\s*[\w\[\], .|]+)?")


def _public_namespaces() -> list[Any]:
    parts = _hook("api_reference").public_parts()
    return [importlib.import_module(f"agrivln.{part}") for part in parts]


def find_public(name: str) -> object | None:
    """The object a name in prose stands for: ``agrivln.x.f``, or a name exported by exactly
    one public package (``make_agent``, ``ReplaySession.submit``); None when it is not one."""
    if name.startswith("agrivln."):
        try:
            return resolve(name)
        except (ImportError, AttributeError):
            return None
    head, *rest = name.split(".")
    found = {id(obj): obj for ns in _public_namespaces() if (obj := getattr(ns, head, None))}
    if len(found) != 1 or head not in {n for ns in _public_namespaces() for n in ns.__all__}:
        return None
    obj = next(iter(found.values()))
    for attr in rest:
        obj = getattr(obj, attr, None)
        if obj is None:
            return None
    return obj


def signature_problem(code: str) -> str | None:
    """Why a signature written in prose (``f(a, b=None, *, c=0)``) does not match the code.

    Only spans that read as a signature of a public name are checked: every parameter named
    must exist in the code, and when the span lists a parameter without a default, every
    parameter the code requires must be listed too. Calls with literal values
    (``load_model("openai:...")``) and empty parentheses are mentions, not signatures.
    """
    match = _SIGNATURE.fullmatch(code.strip())
    if not match or not match.group(2).strip():
        return None
    try:
        args = ast.parse(f"def _({match.group(2)}): pass").body[0].args  # type: ignore[attr-defined]
    except SyntaxError:
        return None
    obj = find_public(match.group(1))
    if obj is None:
        return None
    try:
        params = inspect.signature(obj).parameters  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    code_names = [n for n in params if n not in {"self", "cls"}]
    positional = [*args.posonlyargs, *args.args]
    named = [a.arg for a in [*positional, *args.kwonlyargs]]
    named += [a.arg for a in (args.vararg, args.kwarg) if a is not None]
    unknown = [n for n in named if n not in code_names]
    if unknown:
        return f"`{code}`: no parameter {unknown} (the code has {code_names})"
    if len(args.defaults) < len(positional):  # at least one bare parameter: a signature
        required = [
            n
            for n, p in params.items()
            if n not in {"self", "cls"}
            and p.default is inspect.Parameter.empty
            and p.kind not in {p.VAR_POSITIONAL, p.VAR_KEYWORD}
        ]
        missing = [n for n in required if n not in named]
        if missing:
            return f"`{code}`: misses the required parameter(s) {missing}"
    return None


def signature_problems(text: str, where: str) -> list[str]:
    """The signatures in a page's prose that do not match the code."""
    return [
        f"{where}: {problem}"
        for code in _INLINE.findall(prose(text))
        if (problem := signature_problem(code))
    ]


# ---------------------------------------------------------------- links and anchors


def anchors(path: Path) -> set[str]:
    """The heading ids of a Markdown file, as the site's toc extension makes them."""
    import markdown

    md = markdown.Markdown(extensions=["toc", "attr_list", "tables", "fenced_code"])
    md.convert(page_text(path))
    ids: set[str] = set()

    def walk(tokens: list[dict[str, Any]]) -> None:
        for token in tokens:
            ids.add(token["id"])
            walk(token["children"])

    walk(md.toc_tokens)
    return ids


def link_problems(text: str, base: Path) -> list[str]:
    """Links of a Markdown text (outside code) whose file or heading does not exist."""
    problems = []
    for target in _LINK.findall(prose(text)):
        if re.match(r"^[a-z]+:", target):
            continue
        path_part, _, anchor = target.partition("#")
        path = (base / path_part).resolve() if path_part else None
        if path is not None and not path.exists():
            problems.append(f"{target}: no such file")
        elif anchor and path is not None and path.suffix == ".md" and anchor not in anchors(path):
            problems.append(f"{target}: {path.name} has no heading #{anchor}")
    return problems


# ================================================================ the tests


def test_cli_reference_lists_every_command_and_flag() -> None:
    """The generated page has a section per command holding each of its flags and arguments."""
    hook = _hook("cli_reference")
    page = hook.cli_reference_markdown()
    sections = dict(re.findall(r"^## `([^`]+)` \{ #[\w-]+ \}\n(.*?)(?=^## |\Z)", page, re.M | re.S))

    def commands(command: Any, path: tuple[str, ...]) -> Iterator[tuple[str, Any]]:
        yield " ".join(path), command
        if _is_group(command):
            for name, sub in command.commands.items():
                if not sub.hidden:
                    yield from commands(sub, (*path, name))

    found = list(commands(cli_root(), ("agrivln",)))
    assert len(found) >= 15, [name for name, _ in found]
    for name, command in found:
        assert name in sections, f"the CLI reference has no section for {name}"
        section = sections[name]
        for param in command.params:
            if param.param_type_name == "option" and not param.hidden:
                for flag in [*param.opts, *param.secondary_opts]:
                    assert re.search(rf"`{re.escape(flag)}\b", section), f"{name}: {flag} missing"
                assert param.help is None or " ".join(param.help.split()) in section, (name, param)
            elif param.param_type_name == "argument":
                assert f"`{param.name}" in section, f"{name}: argument {param.name} missing"


def test_cli_reference_and_api_pages_are_in_the_site() -> None:
    """mkdocs.yml runs both hooks, and the nav holds the generated pages and every page of docs/."""
    yaml = pytest.importorskip("yaml")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    assert "docs/hooks/cli_reference.py" in config["hooks"]
    assert "docs/hooks/api_reference.py" in config["hooks"]

    def targets(items: Any) -> Iterator[str]:
        for item in items:
            value = next(iter(item.values())) if isinstance(item, dict) else item
            if isinstance(value, list):
                yield from targets(value)
            else:
                yield value

    nav = set(targets(config["nav"]))
    assert _hook("cli_reference").PAGE in nav
    assert _hook("api_reference").INDEX in nav
    missing = [str(p.relative_to(DOCS)) for p in pages() if str(p.relative_to(DOCS)) not in nav]
    assert not missing, f"pages not in the nav of mkdocs.yml: {missing}"
    parts = _hook("api_reference").public_parts()
    assert {"data", "protocol", "models", "agents", "evaluation", "world", "report"} <= set(parts)
    for part in parts:
        importlib.import_module(f"agrivln.{part}")


def guide_words() -> dict[str, int]:
    """The words of each written guide: every hand-written page but the home page and the
    pages that only include another file (the benchmarks, the specification)."""
    counts = {}
    for page in pages():
        text = page.read_text(encoding="utf-8")
        if page.name == "index.md" or _INCLUDE.search(text):
            continue
        counts[str(page.relative_to(DOCS))] = len(text.split())
    return counts


def test_the_home_page_lists_every_guide() -> None:
    """docs/index.md links to every hand-written page of the site."""
    home = (DOCS / "index.md").read_text(encoding="utf-8")
    linked = {target.split("#")[0] for target in _LINK.findall(home)}
    every = {str(p.relative_to(DOCS)) for p in pages() if p.name != "index.md"}
    missing = sorted(every - linked)
    assert not missing, f"pages docs/index.md does not link to: {missing}"


def test_guides_are_split_by_task() -> None:
    """The written guides are split by task, short enough to read for one task: their median
    is under 1,200 words (issue 24.6; it was 1,668), and every page of a guide that was split
    (perception, models, datasets, agents, language modules, evaluation, world, live, the
    compact agent, hardening) stays under 1,350 words (most were written under 1,200: the margin is room
    for a paragraph more)."""
    import statistics

    counts = guide_words()
    assert len(counts) >= 35
    median = statistics.median(counts.values())
    assert median < 1200, f"median {median} words over {len(counts)} guides"
    for page in (
        "agents-mde.md",
        "agents-tea.md",
        "agents-perception-authors.md",
        "models.md",
        "models-calls.md",
        "datasets.md",
        "datasets-check.md",
        "datasets-stats.md",
        "datasets-rescore.md",
        "agents.md",
        "agents-baselines.md",
        "agents-agrivln.md",
        "agents-check.md",
        "agents-language.md",
        "agents-imac.md",
        "a2a-mi.md",
        "agents-language-prompts.md",
        "evaluation.md",
        "evaluation-eval.md",
        "evaluation-run-folder.md",
        "world.md",
        "world-scenes.md",
        "world-expert.md",
        "world-instructions.md",
        "live.md",
        "live-io.md",
        "live-record.md",
        "compact-agent.md",
        "compact-training.md",
        "compact-checkpoints.md",
        "hardening.md",
        "hardening-writes.md",
        "hardening-cases.md",
        "hardening-fuzzing.md",
        "hardening-bugs.md",
        "hardening-fresh.md",
        "distributed.md",
        "distributed-eval.md",
        "distributed-eval-checks.md",
        "distributed-eval-run.md",
        "distributed-tested.md",
    ):
        assert counts[page] <= 1350, f"{page}: {counts[page]} words"


def test_docstrings_hold_no_rest_role() -> None:
    """No docstring of the package uses a reST role (``:func:`x```), which the API pages would
    print as literal text; they cross-reference as mkdocstrings does (``[`x`][]``). The site's
    build refuses a page that still shows one (``api_reference.on_page_content``), and an
    unresolved cross-reference fails the strict build too."""
    hook = _hook("api_reference")
    found = []
    for path in sorted((ROOT / "src" / "agrivln").rglob("*.py")):
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if hook.RAW_ROLE.search(line):
                found.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not found, "reST roles (write [`name`][] instead):\n" + "\n".join(found)
    yaml = pytest.importorskip("yaml")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    (plugin,) = [p["mkdocstrings"] for p in config["plugins"] if isinstance(p, dict)]
    python = plugin["handlers"]["python"]["options"]
    assert python["docstring_style"] == "google" and python["scoped_crossrefs"] is True


def test_the_site_refuses_a_page_showing_a_raw_role(caplog: pytest.LogCaptureFixture) -> None:
    """The build hook finds a role as a page renders it and warns (a failure under --strict)."""
    hook = _hook("api_reference")
    assert hook.raw_markup("see :func:<code>make_agent</code> and :class:`Usage`")
    assert len(hook.raw_markup("see :func:<code>a</code> and :class:`B`")) == 2
    assert hook.raw_markup('see <a href="#x"><code>make_agent</code></a>: it') == []
    assert hook.raw_markup("see [<code>make_agent</code>][] and [<code>a</code>][x.a]")
    assert hook.raw_markup("<p>Layout::</p>") and not hook.raw_markup("<p>Layout:</p>")

    page = SimpleNamespace(file=SimpleNamespace(src_uri="reference/api/agents.md"))
    with caplog.at_level("WARNING", logger="mkdocs.hooks.api_reference"):
        html = hook.on_page_content("x :meth:<code>start</code> y", page, {}, [])
    assert html == "x :meth:<code>start</code> y"
    assert "reference/api/agents.md shows a raw reST role" in caplog.text


def test_every_documented_command_line_parses() -> None:
    """Every ``agrivln ...`` line in bash blocks and inline code is accepted by the real CLI."""
    problems, checked = [], 0
    for name, text in all_texts():
        for block in blocks(text, name):
            if block.lang in {"bash", "sh", "shell", "console"} or (
                not block.lang and "$ agrivln" in block.text
            ):
                script = block.text
                if not block.lang:  # an output sample: only its "$ " lines are commands
                    script = "\n".join(x for x in script.split("\n") if x.startswith("$ "))
                for words in shell_commands(script):
                    checked += 1
                    if error := cli_error(words):
                        problems.append(f"{block.where}: agrivln {shlex.join(words)}: {error}")
        for words in inline_commands(text):
            checked += 1
            if error := cli_error(words, fragment=True):
                problems.append(f"{name} (inline): agrivln {shlex.join(words)}: {error}")
    assert checked > 60, checked
    assert not problems, "\n".join(problems)


def test_python_blocks_compile_and_their_agrivln_names_exist() -> None:
    """Each Python block compiles; its agrivln imports and inline agrivln.x names resolve."""
    problems, checked = [], 0
    for name, text in all_texts():
        for block in blocks(text, name):
            if block.lang in {"python", "py"}:
                checked += 1
                problems += python_problems(block.text, block.where)
            elif block.lang == "json":
                try:
                    json.loads(block.text)
                except json.JSONDecodeError as exc:
                    problems.append(f"{block.where}: not valid JSON: {exc}")
        for dotted in dotted_names(text):
            try:
                resolve(dotted)
            except (ImportError, AttributeError) as exc:
                problems.append(f"{name}: `{dotted}` does not resolve ({exc})")
    assert checked >= 10, checked
    assert not problems, "\n".join(problems)


def table_names(text: str, heading: str) -> list[str]:
    """The backticked names of the first column of the first table under a heading."""
    section = text.split(heading, 1)[1]
    rows = re.findall(r"^\| (`[^|]+`(?:, `[^|]+`)*) \|", section.split("\n## ", 1)[0], re.M)
    return [name for row in rows for name in re.findall(r"`([^`]+)`", row)]


@pytest.mark.parametrize(
    ("page", "heading", "dotted"),
    [
        ("agents.md", "Options (`AgentOptions`", "agrivln.agents.AgentOptions"),
        ("models.md", "## Settings (`ModelSettings`)", "agrivln.models.ModelSettings"),
    ],
)
def test_settings_tables_list_every_field(page: str, heading: str, dotted: str) -> None:
    """The hand-written tables of agent options and model settings name every field, and no other."""
    import dataclasses

    fields = [f.name for f in dataclasses.fields(resolve(dotted))]  # type: ignore[arg-type]
    names = table_names((DOCS / page).read_text(encoding="utf-8"), heading)
    assert sorted(names) == sorted(fields), f"{page}: table {names} vs fields {fields}"


def test_signatures_in_prose_match_the_code() -> None:
    """A signature written in a page (``score_episode(labels, ...)``) names real parameters."""
    problems = [p for name, text in all_texts() for p in signature_problems(text, name)]
    assert not problems, "\n".join(problems)


@pytest.fixture
def docs_workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temporary folder holding the small dataset ``a2a/`` the runnable examples use."""
    for episode in ("farm_1", "farm_12"):
        write_episode(tmp_path / "a2a", episode)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def runnable_blocks() -> list[Block]:
    return [b for name, text in all_texts() for b in blocks(text, name) if b.run]


def test_some_blocks_are_marked_to_run() -> None:
    """The run marker is in use for shell and Python (so the next test executes something)."""
    langs = {b.lang for b in runnable_blocks()}
    assert {"bash", "python"} <= langs, langs


@pytest.mark.parametrize(
    "block",
    [
        pytest.param(b, id=b.where, marks=[pytest.mark.slow] if b.slow else [])
        for b in runnable_blocks()
    ],
)
def test_marked_blocks_run(block: Block, docs_workdir: Path) -> None:
    """A block after the run marker runs as written, without an error."""
    if block.lang == "python":
        code = compile(block.text, block.where, "exec")
        exec(code, {"__name__": "docs_example"})
        return
    assert block.lang == "bash", f"{block.where}: only bash and python blocks can be run"
    shim = (
        f"agrivln() {{ {shlex.quote(sys.executable)} -c "
        '"import sys; from agrivln.cli import main; sys.argv[0] = \'agrivln\'; main()" "$@"; }\n'
    )
    result = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", shim + block.text],
        cwd=docs_workdir,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        timeout=600 if block.slow else 120,
    )
    assert result.returncode == 0, f"{block.where}:\n{result.stdout}\n{result.stderr}"


def test_readme_is_a_short_front_door_whose_links_resolve() -> None:
    """README.md stays under 10,000 characters, links into the site, and no link is broken."""
    text = README.read_text(encoding="utf-8")
    assert len(text) <= README_MAX_CHARS, len(text)
    assert "pip install -e . && agrivln demo" in text
    assert 'pip install -e ".[dev,hf]" && python3 -m pytest -q' in text
    assert "mkdocs serve" in text
    links = _LINK.findall(prose(text))
    assert sum(link.startswith("docs/") for link in links) >= 8, links
    assert any(link.startswith("docs/images/") for link in links), "the README shows no picture"
    problems = link_problems(text, ROOT)
    assert not problems, "\n".join(problems)


def test_the_checkers_catch_drift(tmp_path: Path) -> None:
    """Each checker refuses a bad example: the tests above can fail."""
    assert cli_error(["eval", "--dataset", "d", "--method", "random", "--out", "o"]) is None
    assert cli_error(["eval", "--dataset", "d", "--method", "random", "--out", "o", "--nope"])
    assert cli_error(["eval", "--dataset", "d", "--method", "random"])  # --out is required
    assert cli_error(["eval", "--closed-loop"], fragment=True) is None
    assert cli_error(["data", "chek", "x"])
    assert cli_error(["world", "generate", "--out", "x", "--episodes", "N"])
    assert list(shell_commands("OPENAI_API_KEY=k agrivln demo --fresh  # note\nls")) == [
        ["demo", "--fresh"]
    ]
    assert python_problems("from agrivln.protocol import no_such_name\n", "x.md:1")
    assert python_problems("print(\n", "x.md:1")
    assert not python_problems("from agrivln.protocol import ProtocolConfig\n", "x.md:1")
    with pytest.raises(AttributeError):
        resolve("agrivln.protocol.no_such_name")
    assert signature_problem("make_agent(method, *, llm=None, vlm=None)") is None
    assert signature_problem("make_agent(name, *, llm=None)")  # no parameter 'name'
    assert signature_problem("score_episode(labels, answers)")  # misses length_m
    assert signature_problem('load_model("openai:gpt-4.1-mini")') is None  # a call
    page = tmp_path / "page.md"
    page.write_text("# Title\n\n## A section\n", encoding="utf-8")
    assert link_problems("[a](page.md#a-section)", tmp_path) == []
    assert link_problems("[a](page.md#no-section)", tmp_path)
    assert link_problems("[a](missing.md)", tmp_path)
    assert link_problems("```\n[b](missing.md)\n```", tmp_path) == []  # code is not a link
