"""Reading and checking ``info.json`` and ``label.json`` (``specs/a2a-protocol.md`` §1).

Each reader returns what it could read plus a list of [`DatasetProblem`][]; it never
raises for a bad file.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agrivln._bounded import (
    FileKindError,
    FileTooLargeError,
    JSONContentError,
    describe_kind,
    loads_checked,
    read_bytes_bounded,
)
from agrivln._limits import (
    MAX_EPISODE_S,
    MAX_INSTRUCTION_CHARS,
    MAX_JSON_FILE_BYTES,
    MAX_LABEL_INTERVALS,
    MAX_LENGTH_M,
    MAX_SUBTASKS,
)
from agrivln._text import control_characters
from agrivln._time import seconds_to_ms
from agrivln.actions import Action
from agrivln.data._episode import LabelInterval
from agrivln.data._problems import DatasetProblem

INFO_KEYS: tuple[str, ...] = ("instruction", "length", "subtask_quantity", "episode_id")
"""The info.json keys agrivln reads; every other key is kept in ``Episode.extra``."""


def _seconds_text(time_ms: int) -> str:
    """``4200`` as ``4.2``, ``4250`` as ``4.25`` (as short as exact)."""
    text = f"{time_ms / 1000:.3f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def read_json(path: Path, episode: str) -> tuple[Any, list[DatasetProblem]]:
    """Read one JSON file; on failure the value is ``None`` and one problem says why.

    The file must be a regular file (a symlink to one is fine) of at most
    `MAX_JSON_FILE_BYTES`; its content is parsed with
    `agrivln._bounded.loads_checked` (no NaN, no lone surrogates, bounded nesting).
    """

    def problem(message: str, fix: str, location: str | None = None) -> list[DatasetProblem]:
        return [DatasetProblem(episode, path, location, message, fix)]

    if not path.exists():
        return None, problem("the file is missing", f"add {path.name} to the episode folder")
    try:
        # Refuses a folder, a pipe or a device from stat, before anything is opened.
        raw = read_bytes_bounded(path, MAX_JSON_FILE_BYTES, what=path.name)
    except FileKindError:
        return None, problem(
            f"is not a file (it is {_kind_of(path)})", f"replace it with a regular {path.name} file"
        )
    except FileTooLargeError:
        return None, problem(
            f"is {path.stat().st_size:,} bytes, over the limit of {MAX_JSON_FILE_BYTES:,} bytes",
            "check the file: an episode's JSON files are a few kilobytes",
        )
    except OSError as exc:
        return None, problem(f"cannot be read ({exc.strerror or exc})", "check its permissions")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        return None, problem(
            f"is not UTF-8 text (byte {exc.start} is 0x{raw[exc.start]:02x})",
            "save the file with UTF-8 encoding",
            f"byte {exc.start}",
        )
    if not text.strip():
        return None, problem(
            "is empty", "write the JSON content into it; the file may be truncated"
        )
    try:
        return loads_checked(text), []
    except json.JSONDecodeError as exc:
        return None, problem(
            f"is not valid JSON: {exc.msg.removesuffix(' at')} at line {exc.lineno} column {exc.colno}",
            "fix the JSON syntax there; the file may be truncated",
            f"line {exc.lineno} column {exc.colno}",
        )
    except JSONContentError as exc:
        return None, problem(exc.reason, exc.fix, exc.location)


def _kind_of(path: Path) -> str:
    try:
        return describe_kind(path.stat().st_mode)
    except OSError:
        return "not readable"


def _is_number(value: Any) -> bool:
    """A JSON number that is finite (a whole number of any size counts; bounds come after)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    return isinstance(value, int) or math.isfinite(value)


def _within(value: float | int, bound: float | int) -> bool:
    """``abs(value) <= bound``, exact for whole numbers of any size (no float overflow)."""
    return -bound <= value <= bound


def _short_number(value: float | int) -> str:
    """A number for a message: a whole number of many digits is shown by its digit count."""
    if isinstance(value, int) and abs(value) >= 10**15:
        return f"a {len(str(abs(value)))}-digit number"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _shown(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (a message never carries a whole file)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass
class InfoFields:
    """What info.json gave."""

    instruction: str | None = None
    length_m: float | None = None
    subtask_quantity: int | None = None
    episode_id: Any = None
    extra: dict[str, Any] = field(default_factory=dict)


def check_info(data: Any, path: Path, episode: str) -> tuple[InfoFields, list[DatasetProblem]]:
    """Check the content of info.json (§1): ``instruction`` required, the rest optional."""
    problems: list[DatasetProblem] = []
    fields = InfoFields()

    def add(location: str | None, message: str, fix: str, severity: str = "error") -> None:
        problems.append(DatasetProblem(episode, path, location, message, fix, severity))  # type: ignore[arg-type]

    if not isinstance(data, dict):
        add(
            None,
            f"holds a JSON {type(data).__name__}, not an object",
            'write an object such as {"instruction": "...", "length": 7.5}',
        )
        return fields, problems

    instruction = data.get("instruction")
    if "instruction" not in data:
        add(
            "key 'instruction'",
            "has no key 'instruction'",
            "add the instruction text under the key 'instruction'",
        )
    elif not isinstance(instruction, str):
        add(
            "key 'instruction'",
            f"'instruction' is a {type(instruction).__name__}, not a string",
            "write the instruction as a JSON string",
        )
    elif not instruction.strip():
        add("key 'instruction'", "'instruction' is empty", "write the instruction text")
    elif len(instruction) > MAX_INSTRUCTION_CHARS:
        add(
            "key 'instruction'",
            f"'instruction' has {len(instruction):,} characters, over the limit of "
            f"{MAX_INSTRUCTION_CHARS:,}",
            "check the file: an instruction is a few sentences",
        )
    else:
        fields.instruction = instruction
        hidden = control_characters(instruction)
        if hidden:
            add(
                "key 'instruction'",
                f"'instruction' holds control or format characters ({', '.join(hidden)}), "
                "which a model reads but a person does not see (a NUL, a terminal escape, a "
                "right-to-left override)",
                "remove them, or write what they stand for in words",
                "warning",
            )

    if "length" not in data or data["length"] is None:
        add(
            "key 'length'",
            "has no 'length' (metres walked by the expert)",
            "add it; until then NE uses the walking-speed rule, F_left x the protocol's walking speed",
            "warning",
        )
    elif not _is_number(data["length"]):
        add(
            "key 'length'",
            f"'length' is {_shown(data['length'])}, not a number",
            "write the metres walked as a JSON number, e.g. 7.5",
        )
    elif not _within(data["length"], MAX_LENGTH_M):
        add(
            "key 'length'",
            f"'length' is {_short_number(data['length'])} m, beyond the limit of "
            f"{MAX_LENGTH_M:,} m",
            "write the metres walked by the expert (an A2A episode walks a few metres)",
        )
    else:
        fields.length_m = float(data["length"])

    if "subtask_quantity" in data and data["subtask_quantity"] is not None:
        value = data["subtask_quantity"]
        if _is_number(value) and 1 <= value <= MAX_SUBTASKS and float(value).is_integer():
            fields.subtask_quantity = int(value)
        elif _is_number(value) and value > MAX_SUBTASKS:
            add(
                "key 'subtask_quantity'",
                f"'subtask_quantity' is {_short_number(value)}, over the limit of {MAX_SUBTASKS:,}",
                "write the number of subtasks of the instruction, e.g. 3, or remove the key",
            )
        else:
            add(
                "key 'subtask_quantity'",
                f"'subtask_quantity' is {_shown(value)}, not a positive whole number",
                "write the number of subtasks as a whole number, e.g. 3, or remove the key",
            )

    if "episode_id" in data:
        fields.episode_id = data["episode_id"]
    fields.extra = {k: v for k, v in data.items() if k not in INFO_KEYS}
    return fields, problems


def episode_id_agrees(value: Any, episode: str, number: int | None) -> bool:
    """Whether info.json's ``episode_id`` names the same episode as the folder.

    Accepted: the folder name itself (``"farm_12"``, case-insensitive, leading zeros of the
    number ignored), or the episode number alone (``12`` or ``"12"``).
    """
    if isinstance(value, bool):
        return False
    if isinstance(value, int):
        return number is not None and value == number
    if not isinstance(value, str):
        return False
    text = value.strip().lower()
    if text.isdigit():
        return number is not None and int(text) == number
    scene, _, digits = text.rpartition("_")
    if digits.isdigit() and number is not None:
        return f"{scene}_{int(digits)}" == episode.lower()
    return text == episode.lower()


def check_labels(
    data: Any, path: Path, episode: str
) -> tuple[tuple[LabelInterval, ...] | None, list[DatasetProblem]]:
    """Check the content of label.json (§1); the labels are ``None`` when any error was found.

    Times are converted with `agrivln._time.seconds_to_ms` (rounded to 3 decimals), so
    "touching" is checked after that rounding, as the official evaluator does.
    """
    problems: list[DatasetProblem] = []

    def add(location: str | None, message: str, fix: str) -> None:
        problems.append(DatasetProblem(episode, path, location, message, fix))

    if not isinstance(data, list):
        add(
            None,
            f"holds a JSON {type(data).__name__}, not a list of intervals",
            'write a list such as [{"action": "[FORWARD]", "time_range": [0.0, 3.0]}, ...]',
        )
        return None, problems
    if not data:
        add(
            None,
            "holds no intervals",
            "write the expert's intervals, ending with a [STOP] interval",
        )
        return None, problems

    if len(data) > MAX_LABEL_INTERVALS:
        add(
            None,
            f"holds {len(data):,} intervals, over the limit of {MAX_LABEL_INTERVALS:,}",
            "check the file: the expert's actions of one episode are a handful of intervals",
        )
        return None, problems

    intervals: list[LabelInterval | None] = []
    for index, item in enumerate(data):
        where = f"interval {index}"
        if not isinstance(item, dict):
            add(
                where,
                f"interval {index} is a JSON {type(item).__name__}, not an object",
                'write {"action": "[FORWARD]", "time_range": [start, end]}',
            )
            intervals.append(None)
            continue
        action: Action | None = None
        raw_action = item.get("action")
        if "action" not in item:
            add(where, f"interval {index} has no key 'action'", 'add the action, e.g. "[FORWARD]"')
        elif not isinstance(raw_action, str):
            add(
                where,
                f"interval {index} has action {_shown(raw_action)}, not a string",
                'write the action as a string, e.g. "[FORWARD]"',
            )
        else:
            try:
                action = Action.from_label(raw_action)
            except ValueError:
                known = ", ".join(a.value for a in Action)
                add(
                    where,
                    f"interval {index} has unknown action {_shown(raw_action)}",
                    f"use one of {known}",
                )
        times: tuple[int, int] | None = None
        raw_range = item.get("time_range")
        if "time_range" not in item:
            add(
                where,
                f"interval {index} has no key 'time_range'",
                'add "time_range": [start, end] in seconds',
            )
        elif (
            not isinstance(raw_range, list)
            or len(raw_range) != 2
            or not all(_is_number(v) for v in raw_range)
        ):
            add(
                where,
                f"interval {index} has time_range {_shown(raw_range)}, not [start, end] in seconds",
                "write two numbers of seconds, e.g. [0.0, 3.0]",
            )
        elif not all(_within(v, MAX_EPISODE_S) for v in raw_range):
            far = next(v for v in raw_range if not _within(v, MAX_EPISODE_S))
            add(
                where,
                f"interval {index} has time {_short_number(far)} s, beyond the longest episode "
                f"agrivln reads ({MAX_EPISODE_S:,} s)",
                "times are seconds from the start of the episode; check this one",
            )
        else:
            start_ms, end_ms = seconds_to_ms(raw_range[0]), seconds_to_ms(raw_range[1])
            if start_ms < 0:
                add(
                    where,
                    f"interval {index} starts at {_seconds_text(start_ms)} s, before 0",
                    "times are seconds from the start of the episode: make it 0 or more",
                )
            elif start_ms > end_ms:
                add(
                    where,
                    f"interval {index} starts at {_seconds_text(start_ms)} but ends earlier, at "
                    f"{_seconds_text(end_ms)} (start > end)",
                    "swap the two times or fix the one that is wrong",
                )
            else:
                times = (start_ms, end_ms)
        if action is not None and times is not None:
            intervals.append(LabelInterval(action, times[0], times[1]))
        else:
            intervals.append(None)

    for index in range(len(intervals) - 1):
        this, following = intervals[index], intervals[index + 1]
        if this is None or following is None or this.end_ms == following.start_ms:
            continue
        end, start = _seconds_text(this.end_ms), _seconds_text(following.start_ms)
        add(
            f"interval {index + 1}",
            f"interval {index} ends at {end} but interval {index + 1} starts at {start}",
            f"intervals must touch: make interval {index + 1} start at {end}",
        )

    if not any(isinstance(i, dict) and i.get("action") == Action.STOP.value for i in data):
        add(
            None,
            "has no [STOP] interval, so T_stop is undefined",
            "add the [STOP] interval where the expert stops",
        )
    if problems:
        return None, problems
    return tuple(i for i in intervals if i is not None), problems
