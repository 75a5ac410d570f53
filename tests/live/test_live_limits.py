"""`--max-seconds` ends a live run after exactly that many seconds of 0.2 s steps."""

from __future__ import annotations

import json

import pytest
from live_kit import TimedModel, step_reply, video_options

from agrivln.agents import make_agent
from agrivln.live import run_live


@pytest.mark.parametrize(("seconds", "steps"), [(1.0, 5), (0.6, 3)])
def test_max_seconds_runs_its_steps_and_not_one_more(tmp_path, seconds, steps):
    """--max-seconds 1 at 0.2 s a step is five steps (at 0, 0.2, ... 0.8 s), not six; the
    record says what ended the run."""
    run_live(
        video_options(tmp_path, max_seconds=seconds),
        agent=make_agent("vlm", vlm=TimedModel([step_reply("[FORWARD]")])),
    )
    record = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())
    assert len(record["steps"]) == steps
    live = json.loads((tmp_path / "rec" / "live.json").read_text())
    assert f"--max-seconds {seconds:g}" in json.dumps(live)
