"""Prompt templates shipped as package data (``agrivln/agents/prompts/*.txt``).

A template file starts with header lines beginning ``#:`` (``#: name: stl``,
``#: version: 1``, free comments), which are never sent to a model. The rest holds one or more
messages, each begun by a line ``=== system ===`` or ``=== user ===``. ``${name}`` fields are
filled with :class:`string.Template` (JSON braces in a template need no escaping). The hash of a
template is the SHA-256 of the file's bytes, header included, so that any edit changes it.
"""

from __future__ import annotations

import hashlib
import re
import string
from dataclasses import dataclass
from functools import cache
from importlib import resources

from agrivln.models import Message

__all__ = ["PromptTemplate", "list_prompts", "load_prompt"]

_SECTION = re.compile(r"^=== (system|user|assistant) ===$", re.M)


@dataclass(frozen=True)
class PromptTemplate:
    """One prompt template.

    Attributes:
        name: the file's stem (``stl``, ``decision`` ...).
        version: the ``#: version:`` header.
        text: the whole file, exactly as shipped.
        sha256: hex SHA-256 of the file's bytes.
        messages: (role, template text) per message, header removed.
    """

    name: str
    version: str
    text: str
    sha256: str
    messages: tuple[tuple[str, str], ...]

    @property
    def fields(self) -> tuple[str, ...]:
        """The ``${name}`` fields the template expects."""
        found: list[str] = []
        for _, body in self.messages:
            for m in string.Template.pattern.finditer(body):
                name = m.group("braced") or m.group("named")
                if name and name not in found:
                    found.append(name)
        return tuple(found)

    def render(self, images: tuple[bytes, ...] = (), **values: str) -> list[Message]:
        """The messages with the fields filled; ``images`` go on the last user message.

        Raises:
            KeyError: when a field of the template is not given.
        """
        missing = [f for f in self.fields if f not in values]
        if missing:
            raise KeyError(f"prompt {self.name!r} needs {', '.join(missing)}")
        out: list[Message] = []
        last_user = max(i for i, (role, _) in enumerate(self.messages) if role == "user")
        for i, (role, body) in enumerate(self.messages):
            text = string.Template(body).safe_substitute(values)
            out.append(Message(role, text, images if i == last_user else ()))  # type: ignore[arg-type]
        return out


def _parse(name: str, text: str) -> PromptTemplate:
    lines = text.splitlines(keepends=True)
    header = [line for line in lines if line.startswith("#:")]
    version = ""
    for line in header:
        m = re.match(r"#:\s*version:\s*(\S+)", line)
        if m:
            version = m.group(1)
    body = "".join(line for line in lines if not line.startswith("#:"))
    parts = _SECTION.split(body)
    messages = tuple((parts[i], parts[i + 1].strip("\n")) for i in range(1, len(parts) - 1, 2))
    if not version or not messages or not any(r == "user" for r, _ in messages):
        raise ValueError(
            f"prompt template {name}.txt needs a '#: version:' header and at least one "
            "'=== user ===' section"
        )
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    return PromptTemplate(name, version, text, digest, messages)


def _folder():
    return resources.files("agrivln.agents") / "prompts"


@cache
def load_prompt(name: str) -> PromptTemplate:
    """The template ``name`` (``stl``, ``stl_retry``, ``decision``, ``decision_instruction``,
    ``dillm``).

    Raises:
        KeyError: when no template has that name (the message lists the known ones).
    """
    path = _folder() / f"{name}.txt"
    if not path.is_file():
        raise KeyError(f"no prompt named {name!r}; known prompts: {', '.join(list_prompts())}")
    data = path.read_bytes().decode("utf-8")
    return _parse(name, data)


def list_prompts() -> list[str]:
    """The names of every shipped template, sorted."""
    return sorted(
        p.name[:-4] for p in _folder().iterdir() if p.name.endswith(".txt") and p.is_file()
    )
