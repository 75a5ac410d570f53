"""Every documented bound of ``agrivln._limits`` is in the limits table of docs/hardening.md,
with its value (a bound added or changed in the code without the page fails here)."""

from __future__ import annotations

from pathlib import Path

from agrivln import _limits

PAGE = Path(__file__).resolve().parents[1] / "docs" / "hardening.md"


def test_every_limit_is_in_the_table_with_its_value():
    text = PAGE.read_text(encoding="utf-8")
    names = [n for n in _limits.__all__ if n.startswith("MAX_")]
    assert names
    for name in names:
        value = getattr(_limits, name)
        row = next((line for line in text.splitlines() if line.startswith(f"| `{name}` |")), None)
        assert row is not None, f"{name} is missing from the limits table of {PAGE.name}"
        if value % _limits.MIB == 0 and value >= _limits.MIB:
            shown = f"{value // _limits.MIB} MiB"
        else:
            shown = f"{value:,}"
        assert shown in row, f"{name} = {value} but the table says {row}"
