"""Text from outside shown safely (issue 28, item 5)."""

from __future__ import annotations

from agrivln._text import control_characters, csv_cell, error_sentence, md_cell, printable
from agrivln.models import ModelError


def test_printable_escapes_what_moves_the_cursor_or_reorders_text():
    assert printable("farm\nerror: forged") == "farm\\nerror: forged"
    assert printable("\x1b[2J\x00\x7f\u202eabc\u2066\u200b") == (
        "\\x1b[2J\\x00\\x7f\\u202eabc\\u2066\\u200b"
    )
    assert printable("champ de blé, 田んぼ, tab\there") == "champ de blé, 田んぼ, tab\\there"
    assert printable("plain") == "plain"


def test_control_characters_are_listed_once_each():
    assert control_characters("go\x00 on\u202e and \x00\n") == ["\\x00", "\\u202e"]
    assert control_characters("a normal\tinstruction\n") == []


def test_md_cell_cannot_open_a_column_or_a_row():
    assert md_cell("vlm | 1.0 |\n| forged") == "vlm \\| 1.0 \\|\\n\\| forged"


def test_csv_cells_that_a_spreadsheet_would_run_are_text():
    for bad in ("=HYPERLINK(\"x\")", "+1+cmd", "-2+3", "@SUM(A1)", "\tx", "\rx"):
        assert csv_cell(bad) == "'" + bad
    assert csv_cell("-0.5") == "-0.5" and csv_cell("+3") == "+3"
    assert csv_cell("-") == "-" and csv_cell("") == ""  # no value: no formula either
    assert csv_cell(-1) == -1 and csv_cell("farm_1") == "farm_1" and csv_cell(None) is None


def test_error_sentence_is_one_plain_line():
    assert error_sentence(ModelError("m at u: gave up\nafter 3")) == "m at u: gave up after 3"
    text = error_sentence(RecursionError("maximum recursion depth exceeded\n  more"))
    assert text == "RecursionError: maximum recursion depth exceeded"
    assert error_sentence(ValueError("")) == "ValueError"
    assert "\x1b" not in error_sentence(ModelError("red \x1b[31m"))
    assert len(error_sentence(ModelError("x" * 5000))) == 2000
