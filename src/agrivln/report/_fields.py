"""Every field the viewer shows, validated: a record in, a record of known types out.

An episode record or a results line is data from disk; the viewer never trusts it. Each
field is checked against its type and the documented bounds (``agrivln._limits``); a field
that fails is replaced by ``None`` (or :data:`UNREADABLE` where text is shown) and named in
the list of unreadable fields that the page shows. Long texts are capped with a marker. The
rest of the viewer only ever sees what these functions return.
"""

from __future__ import annotations

import math
from typing import Any

from agrivln._bounded import cap_strings, cap_text
from agrivln._limits import MAX_EPISODE_S, MAX_SUBTASKS
from agrivln._time import STEP_MS

__all__ = ["MAX_SHOWN_STEPS", "UNREADABLE", "clean_record", "clean_row"]

UNREADABLE = "unreadable"
"""What the page shows in place of a field that failed its check."""

MAX_SHOWN_STEPS = MAX_EPISODE_S * 1000 // STEP_MS + 1
"""Most steps of one episode shown (every 0.2 s step of the longest episode)."""

_ACTIONS = ("[FORWARD]", "[LEFT ROTATE]", "[RIGHT ROTATE]", "[STOP]", "[WAIT]")
_STATES = ("pending", "doing", "done")
_OUTCOMES = ("stop", "deviation", "no_stop")
_MAX_POINTS = 100_000
_MAX_SHORT = 500


class _Checker:
    """Collects the names of unreadable fields while values are checked."""

    def __init__(self) -> None:
        self.unreadable: list[str] = []

    def bad(self, name: str, why: str) -> None:
        if len(self.unreadable) < 200:
            self.unreadable.append(f"{name} ({why})")

    def number(
        self, value: Any, name: str, *, low: float = -math.inf, high: float = math.inf
    ) -> float | None:
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.bad(name, f"a {type(value).__name__}, not a number")
            return None
        if isinstance(value, float) and not math.isfinite(value):
            self.bad(name, "not a finite number")
            return None
        if not low <= value <= high:
            self.bad(name, f"{value:g} is outside {low:g} to {high:g}")
            return None
        return float(value)

    def whole(self, value: Any, name: str, *, low: int = 0, high: int = 10**12) -> int | None:
        number = self.number(value, name, low=low, high=high)
        if number is None:
            return None
        if not float(number).is_integer():
            self.bad(name, f"{number:g} is not a whole number")
            return None
        return int(number)

    def time_s(self, value: Any, name: str) -> float | None:
        return self.number(value, name, low=0, high=MAX_EPISODE_S)

    def text(self, value: Any, name: str, *, limit: int | None = None) -> str | None:
        if value is None:
            return None
        if not isinstance(value, str):
            self.bad(name, f"a {type(value).__name__}, not text")
            return UNREADABLE
        return cap_text(value) if limit is None else cap_text(value, limit)

    def choice(self, value: Any, name: str, allowed: tuple[str, ...]) -> str | None:
        if value is None:
            return None
        if not isinstance(value, str) or value not in allowed:
            self.bad(name, "not one of " + ", ".join(allowed))
            return UNREADABLE
        return value

    def flag(self, value: Any, name: str) -> bool | None:
        if value is None or isinstance(value, bool):
            return value
        self.bad(name, f"a {type(value).__name__}, not true or false")
        return None

    def items(self, value: Any, name: str, limit: int) -> list[Any]:
        if value is None:
            return []
        if not isinstance(value, list):
            self.bad(name, f"a {type(value).__name__}, not a list")
            return []
        if len(value) > limit:
            self.bad(name, f"{len(value):,} items; the first {limit:,} are shown")
            return value[:limit]
        return value

    def mapping(self, value: Any, name: str) -> dict[str, Any]:
        if value is None:
            return {}
        if not isinstance(value, dict):
            self.bad(name, f"a {type(value).__name__}, not an object")
            return {}
        return value


def _step(c: _Checker, raw: Any, i: int) -> dict[str, Any]:
    name = f"steps[{i}]"
    time_s = c.time_s(raw.get("time_s"), f"{name}.time_s")
    time_ms = c.whole(raw.get("time_ms"), f"{name}.time_ms", high=MAX_EPISODE_S * 1000)
    if time_s is None and time_ms is not None:
        time_s = time_ms / 1000
    if time_ms is None and time_s is not None:
        time_ms = round(time_s * 1000)
    usage = c.mapping(raw.get("usage"), f"{name}.usage")
    return {
        "step": c.whole(raw.get("step"), f"{name}.step", high=MAX_SHOWN_STEPS),
        "time_s": time_s,
        "time_ms": time_ms,
        "frame": c.text(raw.get("frame"), f"{name}.frame", limit=_MAX_SHORT),
        "prompt_hash": c.text(raw.get("prompt_hash"), f"{name}.prompt_hash", limit=_MAX_SHORT),
        "raw_reply": c.text(raw.get("raw_reply"), f"{name}.raw_reply"),
        "action": c.choice(raw.get("action"), f"{name}.action", _ACTIONS),
        "thought": c.text(raw.get("thought"), f"{name}.thought"),
        "subtask_states": [
            c.choice(s, f"{name}.subtask_states[{k}]", _STATES)
            for k, s in enumerate(
                c.items(raw.get("subtask_states"), f"{name}.subtask_states", MAX_SUBTASKS)
            )
        ]
        if raw.get("subtask_states") is not None
        else None,
        "expert_action": c.choice(raw.get("expert_action"), f"{name}.expert_action", _ACTIONS),
        "correct": c.flag(raw.get("correct"), f"{name}.correct"),
        "usage": {
            str(k)[:_MAX_SHORT]: v if isinstance(v, int | float | bool) or v is None else UNREADABLE
            for k, v in list(usage.items())[:20]
        },
        "notes": [
            c.text(n, f"{name}.notes[{k}]", limit=2000)
            for k, n in enumerate(c.items(raw.get("notes"), f"{name}.notes", 100))
        ],
        "extra": _alarm_extra(c, raw.get("extra"), name),
    }


def _alarm_extra(c: _Checker, value: Any, name: str) -> dict[str, Any]:
    """Of a step's ``extra``, what the viewer shows: TEA's alarm and its map (checked)."""
    record = c.mapping(value, f"{name}.extra").get("traversability")
    if not isinstance(record, dict):
        return {}
    where = f"{name}.extra.traversability"
    return {
        "traversability": {
            "alarm": c.flag(record.get("alarm"), f"{where}.alarm"),
            "map_png_base64": c.text(
                record.get("map_png_base64"), f"{where}.map_png_base64", limit=400_000
            ),
        }
    }


def _steps(c: _Checker, steps_raw: list[Any]) -> list[dict[str, Any]]:
    # A step that is not an object is left out (and named), the others keep their place.
    out = []
    for i, raw in enumerate(steps_raw):
        if isinstance(raw, dict):
            out.append(_step(c, raw, i))
        else:
            c.bad(f"steps[{i}]", f"a {type(raw).__name__}, not an object; left out")
    return out


def _score(c: _Checker, raw: Any) -> dict[str, Any] | None:
    if raw is None:
        return None
    score = c.mapping(raw, "score")
    if not score:
        return None
    total = c.whole(score.get("isr_total"), "score.isr_total", high=MAX_SUBTASKS)
    return {
        "outcome": c.choice(score.get("outcome"), "score.outcome", _OUTCOMES),
        "sr": c.number(score.get("sr"), "score.sr", low=0, high=1),
        "ne_m": c.number(score.get("ne_m"), "score.ne_m", low=0, high=1e6),
        "isr_done": c.whole(score.get("isr_done"), "score.isr_done", high=MAX_SUBTASKS),
        "isr_total": total,
        "stop_time_s": c.time_s(score.get("stop_time_s"), "score.stop_time_s"),
    }


def _points(c: _Checker, value: Any, name: str) -> list[list[float]]:
    out = []
    for k, p in enumerate(c.items(value, name, _MAX_POINTS)):
        if not isinstance(p, list) or not 2 <= len(p) <= 3:
            c.bad(f"{name}[{k}]", "not a point [x, y] or [x, y, yaw]")
            continue
        coords = [c.number(v, f"{name}[{k}]", low=-1e6, high=1e6) for v in p]
        if any(v is None for v in coords):
            continue
        out.append([float(v) for v in coords if v is not None])
    return out


def _closed_loop(c: _Checker, raw: Any) -> dict[str, Any] | None:
    if raw is None:
        return None
    cl = c.mapping(raw, "closed_loop")
    goal = _points(c, [cl["goal"]], "closed_loop.goal") if cl.get("goal") is not None else []
    out: dict[str, Any] = {
        "trajectory": _points(c, cl.get("trajectory"), "closed_loop.trajectory"),
        "expert_path": _points(c, cl.get("expert_path"), "closed_loop.expert_path"),
        "goal": goal[0] if goal else None,
    }
    for key in ("success", "ne_m", "path_length_m", "spl", "ndtw", "collisions"):
        value = cl.get(key)
        out[key] = (
            c.flag(value, f"closed_loop.{key}")
            if isinstance(value, bool)
            else c.number(value, f"closed_loop.{key}", low=-1e9, high=1e9)
        )
    return out


def clean_record(raw: Any, episode_id: str) -> tuple[dict[str, Any], list[str]]:
    """The episode record ``raw`` with every shown field checked; and the unreadable ones.

    Args:
        raw: the parsed ``episodes/<id>.json``.
        episode_id: the id from the run's own episode list; the record's own ``episode``
            field is never used as a name or a path (a different one is reported).

    Returns:
        ``(record, unreadable)``: the record holds only checked values; ``unreadable`` names
        each field that failed, with why (``"steps[3].time_s (a str, not a number)"``).
    """
    c = _Checker()
    if not isinstance(raw, dict):
        c.bad("the record", f"a {type(raw).__name__}, not an object")
        raw = {}
    if raw.get("episode") is not None and raw.get("episode") != episode_id:
        c.bad("episode", f"names another episode than its file, {episode_id}; the file wins")
    steps_raw = c.items(raw.get("steps"), "steps", MAX_SHOWN_STEPS)
    labels = []
    for k, label in enumerate(c.items(raw.get("labels"), "labels", MAX_SHOWN_STEPS)):
        item = c.mapping(label, f"labels[{k}]")
        action = c.choice(item.get("action"), f"labels[{k}].action", _ACTIONS)
        start = c.time_s(item.get("start_s"), f"labels[{k}].start_s")
        end = c.time_s(item.get("end_s"), f"labels[{k}].end_s")
        if action not in (None, UNREADABLE) and start is not None and end is not None:
            labels.append({"action": action, "start_s": start, "end_s": end})
    subtasks = []
    for k, item in enumerate(c.items(raw.get("subtask_list"), "subtask_list", MAX_SUBTASKS)):
        entry = c.mapping(item, f"subtask_list[{k}]")
        subtasks.append(
            {
                key: c.text(entry.get(key), f"subtask_list[{k}].{key}", limit=2000) or ""
                for key in ("subtask", "start_condition", "end_condition")
            }
        )
    record = {
        "episode": episode_id,
        "scene": c.text(raw.get("scene"), "scene", limit=_MAX_SHORT),
        "instruction": c.text(raw.get("instruction"), "instruction") or "",
        "error": c.text(raw.get("error"), "error", limit=4000),
        "t_stop_s": c.time_s(raw.get("t_stop_s"), "t_stop_s"),
        "labels": labels,
        "subtask_list": subtasks,
        "agent": cap_strings(c.mapping(raw.get("agent"), "agent"), 4000),
        "steps": _steps(c, steps_raw),
        "score": _score(c, raw.get("score")),
        "closed_loop": _closed_loop(c, raw.get("closed_loop")),
    }
    return record, c.unreadable


_ROW_NUMBERS = {
    "sr": (0, 1),
    "ne_m": (0, 1e6),
    "stop_time_s": (0, MAX_EPISODE_S),
    "cost_usd": (0, 1e9),
}
_ROW_WHOLE = ("isr_done", "isr_total", "subtask_quantity", "instruction_words", "model_calls",
              "input_tokens", "output_tokens")  # fmt: skip


def clean_row(raw: Any, episode_id: str) -> tuple[dict[str, Any], list[str]]:
    """A results.jsonl line with the fields the run page shows checked, like :func:`clean_record`.

    Keys the viewer does not show are kept when they are plain numbers, text or flags (the
    report's tables read them); a malformed one becomes ``None``.
    """
    c = _Checker()
    row = c.mapping(raw, "results line")
    out: dict[str, Any] = {}
    for key, value in row.items():
        if isinstance(value, bool | int | float | str) or value is None:
            out[str(key)] = value
    for key in [k for k in out if k.startswith("cl_")]:  # closed-loop metrics: numbers
        value = out[key]
        if not isinstance(value, bool):
            out[key] = c.number(value, key, low=-1e9, high=1e9)
    out["episode"] = episode_id
    out["scene"] = c.text(row.get("scene"), "scene", limit=_MAX_SHORT)
    out["error"] = c.text(row.get("error"), "error", limit=4000)
    out["outcome"] = c.choice(row.get("outcome"), "outcome", _OUTCOMES)
    if out["outcome"] == UNREADABLE:
        out["outcome"] = None
    for key, (low, high) in _ROW_NUMBERS.items():
        out[key] = c.number(row.get(key), key, low=low, high=high)
    for key in _ROW_WHOLE:
        out[key] = c.whole(row.get(key), key)
    if (out["sr"] is None) != (out["ne_m"] is None):
        # A scored row has both; with one missing it counts as not scored.
        c.bad("sr" if out["sr"] is None else "ne_m", "missing while the other is given")
        out["sr"] = out["ne_m"] = None
    for key in ("unfinished",):
        if key in row:
            out[key] = bool(c.flag(row.get(key), key))
    return out, c.unreadable
