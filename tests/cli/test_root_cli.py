"""The root of the agrivln command line."""

from __future__ import annotations

from typer.testing import CliRunner

from agrivln import __version__
from agrivln.cli import app


def test_version_flag_prints_the_version_without_a_command():
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0, result.output
    assert result.output.strip() == __version__


def test_no_command_shows_help():
    result = CliRunner().invoke(app, [])
    assert "Usage" in result.output
