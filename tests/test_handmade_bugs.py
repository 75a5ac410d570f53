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
    assert sets == {"issue-32", "fresh", "fresh-2", "fresh-3", "fresh-4"}
    assert sum(b.set == "issue-32" for b in bugs) == 20
    for fresh in ("fresh", "fresh-2", "fresh-3", "fresh-4"):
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


def test_an_unsure_catch_is_counted_apart_not_as_a_catch():
    bug = mutation.HandBug("b", "fresh", "live", "m.py", "a", "b", "c", 1)
    results = [{"bug": bug, "status": s} for s in ("caught", "unsure", "caught", "missed")]
    assert mutation._rate(results) == "2 of 4 caught (50%), 1 unsure (not caught)"


def test_confirm_runs_the_catching_test_alone_on_the_unchanged_tree(tmp_path):
    """--confirm: a catch is sure only when its test passes without the bug; a test that
    fails on the unchanged tree (a timing test under load) or a failure naming no test is
    unsure. The tests are run for real, in a scratch tree of their own."""
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "m.py").write_text("def f():\n    return 1\n", encoding="utf-8")
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_m.py").write_text(
        "import m\n\n\ndef test_value():\n    assert m.f() == 1\n\n\n"
        "def test_broken():\n    assert m.f() == 2\n",
        encoding="utf-8",
    )
    assert mutation._confirm(tmp_path, "tests/test_m.py::test_value", 900) == ("sure", "")
    assert mutation._confirm(tmp_path, "tests/test_m.py::test_broken", 900) == (
        "unsure", "its test fails without the bug too")  # fmt: skip
    assert mutation._confirm(tmp_path, "Segmentation fault / exit 139", 900) == (
        "unsure", "its failure names no test to run again")  # fmt: skip
    # With the bug written in, the same test would fail: the check is of the unchanged tree.
    bug = mutation.HandBug("b", "fresh", "live", "src/m.py", "return 1", "return 2", "c", 1)
    assert mutation._apply(tmp_path, bug) is None
    assert mutation._confirm(tmp_path, "tests/test_m.py::test_value", 900)[0] == "unsure"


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
