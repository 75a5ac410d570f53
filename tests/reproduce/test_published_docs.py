"""The manual's published figures are put in from published.json, never typed by hand."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from agrivln.data import published_figures

DOCS = Path(__file__).resolve().parents[2] / "docs"


def _hook():
    spec = importlib.util.spec_from_file_location("published_hook", DOCS / "hooks" / "published.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_tokens_become_the_files_figures():
    hook = _hook()
    sr = published_figures().get("leaderboard", "T-araVLN", "all", "sr")
    assert hook.render("SR <!--pub leaderboard/T-araVLN/sr-->") == f"SR {sr.value:.2f}"
    assert hook.render("<!--pub mde-readme/MDE-AgriVLN/ne_m-->") == "4.08 m"
    with pytest.raises(KeyError, match="no figure"):
        hook.render("<!--pub leaderboard/NoSuchMethod/sr-->")


@pytest.mark.parametrize(
    "page", ["agents-language.md", "agents-language-authors.md", "agents-perception.md"]
)
def test_the_method_tables_quote_the_file(page):
    text = (DOCS / page).read_text(encoding="utf-8")
    assert "SR <!--pub" in text
    for bad in ("SR 0.47", "SR 0.63", "SR 0.54", "0.23 -> 0.32"):
        assert bad not in text  # typed by hand
