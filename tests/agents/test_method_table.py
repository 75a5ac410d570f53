"""The method table: every method is one entry that makes its agent, says what it needs, and
is what the command line, the prompts listing and the manual read; no code outside the table
branches on a method's name."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import agrivln
from agrivln.agents import (
    METHOD_TABLE,
    METHODS,
    ScriptedModel,
    make_agent,
    method_info,
    method_options,
    require_agent,
    uses_translator,
)

SRC = Path(agrivln.__file__).parent


def _models():
    return {"llm": ScriptedModel(name="llm"), "vlm": ScriptedModel(name="vlm")}


@pytest.mark.parametrize("info", METHOD_TABLE, ids=lambda m: m.name)
def test_every_entry_makes_its_agent_with_the_models_it_needs(info):
    models = _models()
    given = {
        "llm": models["llm"] if info.needs_llm else None,
        "vlm": models["vlm"] if info.needs_vlm else None,
    }
    if info.needs_labels:  # the expert answers the episode's labels
        from agrivln.actions import Action
        from agrivln.data import LabelInterval

        given["labels"] = (LabelInterval(Action.STOP, 0, 1000),)
    if "steps" in info.own_options:  # the blind timer's k
        given["options"] = {"steps": 3}
    agent = require_agent(make_agent(info.name, **given))
    record = agent.episode_record()
    assert record.get("method", info.name) == info.name
    assert set(agent.prompt_hashes) >= set(info.prompts) - {"depth_map", "depth_hybrid"}
    for role, needed in (("llm", info.needs_llm), ("vlm", info.needs_vlm)):
        if needed:
            with pytest.raises(ValueError, match=f"needs an? {role.upper()}: pass --{role}"):
                make_agent(info.name, **{**given, role: None})


def test_a_method_sets_its_own_options_where_the_user_left_the_default():
    assert method_options("tara", None).translate is True
    assert method_options("imac", {}).mistake_check is True
    assert method_options("tea", {}).traversability is True
    assert method_options("mde", {}).depth == "matrix"
    assert method_options("mde", {"depth": "map"}).depth == "map"  # the user's choice kept
    assert method_options("agrivln", {}).depth is None
    assert uses_translator("tara", None) and uses_translator("agrivln", {"translate": True})
    assert not uses_translator("imac", None)


def test_a_compact_methods_default_checkpoint_is_its_table_entrys(monkeypatch):
    """The checkpoint ``compact`` and ``compact-nolang`` run by default is their entry's
    ``checkpoint`` and nothing else: changing the entry changes the policy loaded, and
    ``--agent-option checkpoint=`` still wins over it."""
    import dataclasses

    from agrivln.agents import SHIPPED_CHECKPOINTS, _registry, shipped_checkpoint

    for method in ("compact", "compact-nolang"):
        name = method_info(method).checkpoint
        assert name in SHIPPED_CHECKPOINTS
        assert make_agent(method).policy.path == shipped_checkpoint(name)
    assert shipped_checkpoint() == shipped_checkpoint(method_info("compact").checkpoint)
    moved = tuple(
        dataclasses.replace(m, checkpoint="compact-v2") if m.name == "compact" else m
        for m in METHOD_TABLE
    )
    monkeypatch.setattr(_registry, "METHOD_TABLE", moved)
    assert make_agent("compact").policy.path == shipped_checkpoint("compact-v2")
    given = make_agent("compact", options={"checkpoint": "compact-v1"})
    assert given.policy.path == shipped_checkpoint("compact-v1")
    with pytest.raises(ValueError, match="names checkpoint 'compact-v9', which is not shipped"):
        dataclasses.replace(method_info("compact"), checkpoint="compact-v9")
    with pytest.raises(ValueError, match="CompactAgent runs compact"):
        from agrivln.agents import CompactAgent

        CompactAgent(method="vlm")


def test_a_module_the_method_has_not_is_refused_naming_those_that_have_it():
    with pytest.raises(ValueError) as caught:
        make_agent("vlm", vlm=_models()["vlm"], options={"translate": True})
    assert str(caught.value) == (
        "agent option translate applies to the methods agrivln, tara, imac, mde, tea, not 'vlm'"
    )
    with pytest.raises(ValueError, match="depth applies to the methods"):
        method_options("random", {"depth": "matrix"})


def test_a_run_under_another_preset_than_the_published_one_is_told_so():
    assert method_info("tara").protocol_note("a2a-tara") is None
    note = method_info("tara").protocol_note("a2a")
    assert note is not None and "--protocol a2a-tara" in note and "this run uses a2a" in note
    assert method_info("agrivln").protocol_note("a2a-tara") is None


def test_the_command_line_and_the_manual_read_the_table():
    from agrivln.evaluation import EvalOptions
    from agrivln.options import declared_options

    (opt,) = [o for f, o in declared_options(EvalOptions) if f.name == "method"]
    assert all(name in opt.help for name in METHODS)
    assert opt.check is not None and "unknown method" in (opt.check("nope") or "")
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "docs" / "hooks"))
    try:
        from method_table import MARKER, methods_markdown
    finally:
        sys.path.pop(0)
    table = methods_markdown()
    assert all(f"| `{name}` |" in table for name in METHODS)
    assert MARKER in (Path(__file__).resolve().parents[2] / "docs" / "agents.md").read_text()


def test_agrivln_prompts_says_which_methods_use_each_template():
    from typer.testing import CliRunner

    from agrivln.cli import app

    out = CliRunner().invoke(app, ["prompts"]).stdout
    line = next(x for x in out.splitlines() if x.startswith("translate "))
    assert line.rstrip().endswith("tara")


def _method_branches(tree: ast.AST) -> list[int]:
    """Lines comparing something named like a method to a method's name."""
    names = set(METHODS)

    def methodish(node: ast.AST) -> bool:
        text = ast.unparse(node)
        return "method" in text.lower()

    def named(node: ast.AST) -> bool:
        if isinstance(node, ast.Constant):
            return node.value in names
        if isinstance(node, ast.Tuple | ast.List | ast.Set):
            return any(named(e) for e in node.elts)
        return False

    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            if any(methodish(s) for s in sides) and any(named(s) for s in sides):
                found.append(node.lineno)
        keys = [k for k in node.keys if k is not None] if isinstance(node, ast.Dict) else []
        if any(named(k) for k in keys) and any(
            methodish(v) or isinstance(v, ast.Lambda) for v in node.values  # type: ignore[attr-defined]
        ):
            found.append(node.lineno)
    return found


def test_no_code_outside_the_table_branches_on_a_methods_name():
    """``grep`` for ``method == "tara"`` and its kin: only the table decides by name."""
    offenders = []
    for path in sorted(SRC.rglob("*.py")):
        if path.name == "_registry.py" and path.parent.name == "agents":
            continue
        lines = _method_branches(ast.parse(path.read_text(encoding="utf-8")))
        offenders += [f"{path.relative_to(SRC)}:{n}" for n in lines]
    assert offenders == []


def test_the_branch_finder_finds_a_branch():
    """The scan above is not vacuous: it catches the kinds of branch it forbids."""
    code = 'if options.method == "tara":\n    pass\nx = method in ("mde", "tea")\n'
    assert _method_branches(ast.parse(code)) == [1, 3]


def test_an_agents_record_holds_only_the_keys_it_declares():
    """Each agent's section of the episode record passes its own declaration: a key written
    without a field of the declaration is refused where the agent writes it."""
    from pydantic import ValidationError

    from agrivln.agents import declared
    from agrivln.agents._methods import RandomRecord

    record = make_agent("random").episode_record()
    assert declared(RandomRecord, dict(record)) == record
    with pytest.raises(ValidationError, match="surprise"):
        declared(RandomRecord, {**record, "surprise": 1})
    with pytest.raises(ValidationError, match="seed"):
        declared(RandomRecord, {**record, "seed": "not a number"})


@pytest.mark.parametrize("name", ["agrivln", "sia", "blind", "random", "vlm"])
def test_an_agents_record_is_checked_once_against_its_own_declaration(name, monkeypatch):
    """``episode_record`` checks the whole section once, against the agent class's own
    declaration (its fields and its parents'): a key only a parent declares passes, a key no
    class declares is refused, and a field the agent class itself adds is typed there."""
    from pydantic import BaseModel, ValidationError

    from agrivln.agents import DeclaredRecord, declared

    models = _models()
    info = method_info(name)
    agent = make_agent(
        name,
        llm=models["llm"] if info.needs_llm else None,
        vlm=models["vlm"] if info.needs_vlm else None,
        options={"steps": 2} if "steps" in info.own_options else None,
    )
    model = type(agent)._record_model
    record = agent.episode_record()
    assert declared(model, dict(record)) == record
    checks: list[type] = []
    real = BaseModel.model_validate.__func__  # type: ignore[attr-defined]

    def counted(cls, data, **kwargs):
        checks.append(cls)
        return real(cls, data, **kwargs)

    monkeypatch.setattr(DeclaredRecord, "model_validate", classmethod(counted))
    assert agent.episode_record() == record and checks == [model]
    fields = type(agent)._record_fields
    monkeypatch.setattr(type(agent), "_record_fields", lambda self: {**fields(self), "surprise": 1})
    with pytest.raises(ValidationError, match="surprise"):
        agent.episode_record()
