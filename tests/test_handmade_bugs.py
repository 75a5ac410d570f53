"""The list of hand-made bugs (benchmarks/handmade_bugs.txt) reads, and the hand-made mode of
benchmarks/mutation.py applies a bug only where its text stands once and compiles."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import mutation  # noqa: E402


def test_the_list_reads_with_every_set_and_every_area():
    bugs = mutation.read_bugs()
    sets = {b.set for b in bugs}
    assert sets == {"issue-32", "fresh", "fresh-2", "fresh-3", "fresh-4", "fresh-5", "fresh-6"}
    assert sum(b.set == "issue-32" for b in bugs) == 20
    for fresh in ("fresh", "fresh-2", "fresh-3", "fresh-4", "fresh-5", "fresh-6"):
        assert sum(b.set == fresh for b in bugs) >= 20
        assert {b.area for b in bugs if b.set == fresh} == set(mutation.AREAS)
    assert all(b.bug and b.file.startswith("src/agrivln/") for b in bugs)


@pytest.mark.parametrize(
    ("line", "words"),
    [
        ("{not json", "not a JSON object"),
        ('{"id": "x"}', "exactly the keys"),
        ('{"id": "x", "set": "s", "area": "moon", "file": "f", "old": "a", "new": "b", "bug": "c"}',
         "area 'moon'"),
        ('{"id": "x", "set": "s", "area": "live", "file": "f", "old": "a", "new": "a", "bug": "c"}',
         "the same"),
    ],
)  # fmt: skip
def test_a_malformed_line_is_named(tmp_path, line, words):
    path = tmp_path / "bugs.txt"
    path.write_text("# a comment\n\n" + line + "\n", encoding="utf-8")
    with pytest.raises(SystemExit, match=f"bugs.txt line 3: .*{words}"):
        mutation.read_bugs(path)


def test_a_bug_applies_once_and_a_moved_or_broken_one_is_refused(tmp_path):
    (tmp_path / "m.py").write_text("x = 1\ny = x + 1\n", encoding="utf-8")

    def bug(old: str, new: str) -> mutation.HandBug:
        return mutation.HandBug("b", "fresh", "live", "m.py", old, new, "what goes wrong", 1)

    assert mutation._apply(tmp_path, bug("x + 1", "x + 2")) is None
    assert (tmp_path / "m.py").read_text() == "x = 1\ny = x + 2\n"
    assert "occurs 0 times" in mutation._apply(tmp_path, bug("x + 1", "x - 1"))
    assert "occurs 2 times" in mutation._apply(tmp_path, bug("x", "z"))
    assert "does not compile" in mutation._apply(tmp_path, bug("y = x", "y = = x"))
    assert (tmp_path / "m.py").read_text() == "x = 1\ny = x + 2\n"  # untouched when refused
    assert "does not exist" in mutation._apply(tmp_path, mutation.HandBug(
        "b", "fresh", "live", "gone.py", "a", "b", "c", 1))  # fmt: skip


def test_a_missing_list_is_one_sentence(tmp_path):
    with pytest.raises(SystemExit, match=r"--bugs .*gone\.txt: not a file"):
        mutation.read_bugs(tmp_path / "gone.txt")


def test_a_timeout_is_counted_apart_not_as_a_catch():
    """On a loaded box an area's tests can outlast --timeout with no failure: such a bug is
    not caught, and the rate says how many timed out."""
    bug = mutation.HandBug("b", "fresh", "live", "m.py", "a", "b", "c", 1)
    results = [{"bug": bug, "status": s} for s in ("caught", "timeout", "missed", "stale")]
    assert mutation._rate(results) == "1 of 3 caught (33%), 1 timed out (not caught), 1 stale"


def test_a_transient_catch_is_counted_apart_not_as_a_catch():
    bug = mutation.HandBug("b", "fresh", "live", "m.py", "a", "b", "c", 1)
    results = [{"bug": bug, "status": s} for s in ("caught", "transient", "caught", "missed")]
    assert mutation._rate(results) == "2 of 4 caught (50%), 1 transient (not caught)"


def _one_module_tree(tmp_path: Path) -> Path:
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "m.py").write_text("def f():\n    return 1\n", encoding="utf-8")
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_m.py").write_text(
        "import m\n\n\ndef test_value():\n    assert m.f() == 1\n", encoding="utf-8"
    )
    return tmp_path


def test_confirm_runs_the_catching_test_alone_with_the_bug_and_without_it(tmp_path):
    """--confirm, for real (pytest in a scratch tree of its own): a catch is sure when its
    test fails alone with the bug and passes alone without it (the other outcomes of the two
    halves are the test below); a failure naming no test is transient. The tree is unchanged
    afterwards."""
    tree = _one_module_tree(tmp_path)
    bug = mutation.HandBug("b", "fresh", "live", "src/m.py", "return 1", "return 2", "c", 1)
    assert mutation._confirm(tree, bug, "tests/test_m.py::test_value", 900) == ("sure", "")
    assert mutation._confirm(tree, bug, "Segmentation fault / exit 139", 900) == (
        "transient", "its failure names no test to run again")  # fmt: skip
    assert (tree / "src" / "m.py").read_text() == "def f():\n    return 1\n"


@pytest.mark.parametrize(
    ("with_bug", "without_bug", "expected"),
    [
        ("failed", "passed", ("sure", "")),
        ("passed", None, ("transient", "its test passes alone with the bug")),
        ("timeout", None, ("transient", "its test, alone with the bug: no result")),
        ("failed", "failed", ("transient", "its test fails without the bug too")),
        ("failed", "timeout", ("transient", "its test, alone without the bug: no result")),
    ],
)  # fmt: skip
def test_confirm_needs_a_failure_with_the_bug_and_a_pass_without_it(
    tmp_path, monkeypatch, with_bug, without_bug, expected
):
    """Each of the two halves decides: the test is run with the bug first (the file as the
    bug leaves it), and only when it fails there, on the unchanged file."""
    tree = _one_module_tree(tmp_path)
    bug = mutation.HandBug("b", "fresh", "live", "src/m.py", "return 1", "return 2", "c", 1)
    seen: list[str] = []

    def fake_pytest(scratch, tests, timeout_s, leave_out=()):
        assert scratch == tree and tests == ["tests/test_m.py::test_value"]
        has_bug = "return 2" in (tree / "src" / "m.py").read_text()
        seen.append("with" if has_bug else "without")
        outcome = with_bug if has_bug else without_bug
        return outcome, "no result" if outcome == "timeout" else "", 0.1

    monkeypatch.setattr(mutation, "_pytest", fake_pytest)
    assert mutation._confirm(tree, bug, "tests/test_m.py::test_value", 900) == expected
    assert seen == (["with", "without"] if without_bug else ["with"])
    assert (tree / "src" / "m.py").read_text() == "def f():\n    return 1\n"


def test_a_catch_the_test_alone_does_not_repeat_is_printed_transient_not_caught(
    tmp_path, monkeypatch, capsys
):
    """The whole hand-made run with --confirm: a test that failed in the area's run only
    (the load, whatever the tree) is a transient catch, printed with why and left out of the
    caught; a real catch stays caught. pytest is stood in for by what each test would do on
    the tree as it stands when run (the real runs are the test above)."""
    tree = _one_module_tree(tmp_path)
    (tree / "src" / "n.py").write_text("X = 1\n", encoding="utf-8")
    monkeypatch.setitem(mutation.AREAS, "live", ["tests/test_m.py"])
    monkeypatch.setitem(mutation.AREAS, "data", ["tests/test_once.py"])
    once = "tests/test_once.py::test_fails_in_the_areas_run"
    runs: list[tuple[str, str]] = []

    def fake_pytest(scratch, tests, timeout_s, leave_out=()):
        m_bug = "return 2" in (tree / "src" / "m.py").read_text()
        n_bug = "X = 2" in (tree / "src" / "n.py").read_text()
        runs.append((tests[0], "m" if m_bug else "n" if n_bug else "-"))
        if tests[0].startswith("tests/test_m.py"):
            return ("failed", "tests/test_m.py::test_value", 0.1) if m_bug else ("passed", "", 0.1)
        return ("failed", once, 0.1) if tests == ["tests/test_once.py"] else ("passed", "", 0.1)

    monkeypatch.setattr(mutation, "_pytest", fake_pytest)
    real = mutation.HandBug("real", "fresh", "live", "src/m.py", "return 1", "return 2", "c", 1)
    load = mutation.HandBug("load", "fresh", "data", "src/n.py", "X = 1", "X = 2", "c", 2)
    results = mutation._run_bugs(tree, [real, load], 900, confirm=True)
    assert [(r["bug"].id, r["status"], r["by"]) for r in results] == [
        ("real", "caught", "tests/test_m.py::test_value"),
        ("load", "transient", once),
    ]
    assert runs == [("tests/test_m.py", "m"), ("tests/test_m.py::test_value", "m"),
                    ("tests/test_m.py::test_value", "-"), ("tests/test_once.py", "n"),
                    (once, "n")]  # fmt: skip
    assert results[1]["why"] == "its test passes alone with the bug"
    out = capsys.readouterr().out
    assert f"TRANSIENT: caught by {once}, but its test passes alone with the bug" in out
    assert "caught by tests/test_m.py::test_value (sure: alone, it fails with the bug" in out
    assert mutation._rate(results) == "1 of 2 caught (50%), 1 transient (not caught)"
    assert (tree / "src" / "m.py").read_text() == "def f():\n    return 1\n"
    assert (tree / "src" / "n.py").read_text() == "X = 1\n"


def test_every_listed_bug_still_applies_to_the_source(tmp_path):
    """Each bug's 'old' text stands exactly once in today's file and the changed file compiles,
    so every set can still be measured. When a change of the source moves a bug's text, this
    fails naming the bug: rewrite its 'old' and 'new' (same bug, new place) in the list."""
    problems = []
    for bug in mutation.read_bugs():
        scratch = tmp_path / bug.id
        target = scratch / bug.file
        target.parent.mkdir(parents=True)
        source = ROOT / bug.file
        if source.is_file():
            target.write_bytes(source.read_bytes())
        why = mutation._apply(scratch, bug)
        if why is not None:
            problems.append(f"{bug.id} (line {bug.line}): {why}")
    assert not problems, "\n".join(problems)
