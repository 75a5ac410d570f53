"""The documented bounds on everything agrivln reads, in one place.

Every number a dataset, a run folder or a model server hands agrivln is checked against one
of these before it is used, so one absurd file is a problem of that file (named, with the
field and the fix), never a MemoryError, a hang or a traceback. ``docs/hardening.md`` lists
them in a table; a test checks that every name here is in that table.
"""

from __future__ import annotations

MIB = 1024 * 1024

MAX_EPISODE_S = 3600
"""Longest time, in seconds, a label interval may start or end at (one hour): an A2A episode
lasts under a minute, and the decision loop of a longer one would ask thousands of times."""

MAX_EPISODE_MS = MAX_EPISODE_S * 1000
"""[`MAX_EPISODE_S`][] in milliseconds."""

MAX_LABEL_INTERVALS = 20_000
"""Most intervals a label.json may hold (one every 0.2 s for an hour is 18,000)."""

MAX_LENGTH_M = 100_000
"""Largest absolute ``length`` (metres walked by the expert) info.json may give: 100 km."""

MAX_SUBTASKS = 1_000
"""Largest ``subtask_quantity`` info.json may give."""

MAX_INSTRUCTION_CHARS = 100_000
"""Longest instruction, in characters (A2A's longest is a few hundred)."""

MAX_INSTRUCTION_FILE_BYTES = 4 * MAX_INSTRUCTION_CHARS
"""Largest instruction file read (``agrivln live --instruction-file``): the longest instruction
at four bytes a character, UTF-8's most."""

MAX_PROMPT_FILE_BYTES = 1 * MIB
"""Largest prompt template file read (``--prompts DIR``); a shipped template is a few KiB."""

MAX_CHECKPOINT_BYTES = 64 * MIB
"""Largest compact-agent checkpoint (``.onnx``) read; the shipped one is under 5 MB."""

MAX_JSON_FILE_BYTES = 16 * MIB
"""Largest info.json, label.json or manifest.json read."""

MAX_RECORD_BYTES = 256 * MIB
"""Largest episode record (``episodes/<id>.json``) read back from a run folder."""

MAX_RESULTS_LINE_BYTES = 1 * MIB
"""Longest results.jsonl line read; a longer one is unreadable (the record rebuilds it)."""

MAX_JSON_DEPTH = 64
"""Deepest nesting of arrays and objects in any JSON file read (A2A's files nest 3 deep)."""

MAX_FRAME_BYTES = 32 * MIB
"""Largest frame file read (an A2A 640x360 JPEG is about 60 KB)."""

MAX_IMAGE_PIXELS = 40_000_000
"""Most pixels (width x height) an image header may claim before it is decoded (8K is 33 M)."""

MAX_REPLY_BYTES = 4 * MIB
"""Default of ``ModelSettings.max_reply_bytes``: the most bytes of one model reply body read;
a longer body is cut while it streams in and the reply is marked truncated."""

MIN_REPLY_BYTES = 1024
"""Smallest ``max_reply_bytes`` accepted: a chat completion's JSON envelope alone takes a few
hundred bytes, so a smaller bound would cut every reply."""

MAX_CALL_TOKENS = 10_000_000
"""Most tokens one model call may ask for (``max_tokens``) or report in its usage (prompt,
completion, cached or reasoning tokens): five times the longest context window offered. A
count past it from a server is clamped to it, with a note in the step."""

MAX_TEMPERATURE = 2.0
"""Highest sampling temperature an agent option may set (OpenAI's range is 0 to 2)."""

MAX_STL_RETRIES = 100
"""Most times an unusable Subtask List reply may be asked again (agent option ``stl_retries``)."""

MAX_THREADS = 512
"""Most CPU threads ``agrivln train --threads`` gives torch (100,000 crashed the process)."""

MAX_WORLD_EPISODES = 100_000
"""Most episodes one ``agrivln world generate`` writes (A2A holds 1,560)."""

MAX_KEPT_TEXT_CHARS = 20_000
"""Most characters of a model's raw text kept in an episode record and shown on a page; the
rest is replaced by a marker that says how many characters were dropped."""

__all__ = [
    "MAX_CALL_TOKENS",
    "MAX_CHECKPOINT_BYTES",
    "MAX_EPISODE_MS",
    "MAX_EPISODE_S",
    "MAX_FRAME_BYTES",
    "MAX_IMAGE_PIXELS",
    "MAX_INSTRUCTION_CHARS",
    "MAX_INSTRUCTION_FILE_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_JSON_FILE_BYTES",
    "MAX_KEPT_TEXT_CHARS",
    "MAX_LABEL_INTERVALS",
    "MAX_LENGTH_M",
    "MAX_PROMPT_FILE_BYTES",
    "MAX_RECORD_BYTES",
    "MAX_REPLY_BYTES",
    "MAX_RESULTS_LINE_BYTES",
    "MAX_STL_RETRIES",
    "MAX_SUBTASKS",
    "MAX_TEMPERATURE",
    "MAX_THREADS",
    "MAX_WORLD_EPISODES",
    "MIB",
    "MIN_REPLY_BYTES",
]
