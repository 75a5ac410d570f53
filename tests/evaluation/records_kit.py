"""Valid run-folder records written by hand, for the tests of the rules that read them: a
manifest, a results line and an episode record with only what each test changes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from agrivln.evaluation._records import SCHEMA

SCORE: dict[str, Any] = {
    "outcome": "stop",
    "sr": 1,
    "ne_m": 0.5,
    "stop_time_s": 6.0,
    "isr_done": 2,
    "isr_total": 2,
}


def manifest_json(**overrides: Any) -> dict[str, Any]:
    """A whole manifest of schema ``agrivln.run/2`` (``overrides`` replace its keys)."""
    body: dict[str, Any] = {
        "schema": SCHEMA,
        "status": "finished",
        "dataset": {"path": "/data/a2a", "fingerprint": "f" * 64, "episodes": 2},
        "method": "random",
        "models": {"llm": None, "vlm": None},
        "protocol": {"name": "a2a"},
        "config": {"seed": 0},
    }
    body.update(overrides)
    return body


def record_json(episode: str = "farm_1", **overrides: Any) -> dict[str, Any]:
    """A whole episode record (``overrides`` replace its keys; ``score`` defaults to
    :data:`SCORE`)."""
    body: dict[str, Any] = {
        "episode": episode,
        "scene": episode.rsplit("_", 1)[0],
        "instruction": "walk to the gate",
        "instruction_words": 4,
        "subtask_quantity": None,
        "method": "random",
        "error": None,
        "labels": [],
        "t_stop_s": None,
        "subtask_list": [],
        "agent": {},
        "steps": [],
        "score": SCORE,
        "usage": {},
        "closed_loop": None,
    }
    body.update(overrides)
    return body


def line(episode: str, error: str | None = None, **extra: Any) -> str:
    """A whole results line."""
    return json.dumps({"episode": episode, "error": error, **extra})


def run_folder(
    root: Path,
    lines: tuple[str, ...] | list[str] = (),
    records: dict[str, dict[str, Any]] | None = None,
    **manifest: Any,
) -> Path:
    """``root/run`` with a manifest, these lines and these records (ids to records)."""
    run = root / "run"
    (run / "episodes").mkdir(parents=True)
    (run / "manifest.json").write_text(json.dumps(manifest_json(**manifest)))
    (run / "results.jsonl").write_text("".join(text + "\n" for text in lines))
    for episode, record in (records or {}).items():
        (run / "episodes" / f"{episode}.json").write_text(json.dumps(record))
    return run
