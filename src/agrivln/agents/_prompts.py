"""Prompt templates shipped as package data (``agrivln/agents/prompts/*.txt``).

A template file starts with header lines beginning ``#:`` (``#: name: stl``,
``#: version: 1``, free comments), which are never sent to a model. A shipped template may name
fields that a user's version of it may leave out (``#: optional: instruction, end_condition``):
context that helps agrivln's prompt but that the paper's own prompt does not send. The rest holds one or more
messages, each begun by a line ``=== system ===`` or ``=== user ===``. ``${name}`` fields are
filled with [`string.Template`][] (JSON braces in a template need no escaping). The hash of a
template is the SHA-256 of the file's bytes, header included, so that any edit changes it.

A user's own texts (a paper's exact prompts) come in a folder of files in the same format,
named after the templates they replace (``stl.txt``, ``decision.txt`` ...):
[`load_prompt_folder`][] reads and checks them all before any model is called, and gives a
[`PromptSet`][], which every agent asks for its templates.
"""

from __future__ import annotations

import hashlib
import re
import string
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from agrivln._bounded import FileKindError, FileTooLargeError, read_bytes_bounded
from agrivln._limits import MAX_PROMPT_FILE_BYTES
from agrivln.models import Message

__all__ = [
    "PromptError",
    "PromptSet",
    "PromptTemplate",
    "list_prompts",
    "load_prompt",
    "load_prompt_folder",
]


class PromptError(ValueError):
    """A prompt file that cannot be used (unknown name, bad format, wrong placeholders)."""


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
        optional: the fields a user's version may leave out (the ``#: optional:`` header).
    """

    name: str
    version: str
    text: str
    sha256: str
    messages: tuple[tuple[str, str], ...]
    optional: tuple[str, ...] = ()
    _compiled: tuple[tuple[str, tuple[str | tuple[str, str], ...]], ...] = field(
        init=False, repr=False, compare=False
    )
    """Per message: its role and its pieces, literal text or (field, the text it replaces),
    parsed once (rendering joins them; no pattern is matched per call)."""
    _fields: tuple[str, ...] = field(init=False, repr=False, compare=False)
    _last_user: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        compiled = []
        found: list[str] = []
        for role, body in self.messages:
            pieces: list[str | tuple[str, str]] = []
            at = 0
            for m in string.Template.pattern.finditer(body):
                if m.start() > at:
                    pieces.append(body[at : m.start()])
                name = m.group("braced") or m.group("named")
                if name:
                    pieces.append((name, m.group(0)))
                    if name not in found:
                        found.append(name)
                else:  # "$$" is a literal "$"; an invalid "$" stays as it is
                    pieces.append("$" if m.group("escaped") is not None else m.group(0))
                at = m.end()
            if at < len(body):
                pieces.append(body[at:])
            compiled.append((role, tuple(pieces)))
        last_user = max((i for i, (r, _) in enumerate(self.messages) if r == "user"), default=-1)
        object.__setattr__(self, "_compiled", tuple(compiled))
        object.__setattr__(self, "_fields", tuple(found))
        object.__setattr__(self, "_last_user", last_user)

    @property
    def fields(self) -> tuple[str, ...]:
        """The ``${name}`` fields the template expects."""
        return self._fields

    def render(self, images: tuple[bytes, ...] = (), **values: str) -> list[Message]:
        """The messages with the fields filled; ``images`` go on the last user message.

        Raises:
            KeyError: when a field of the template is not given.
        """
        missing = [f for f in self._fields if f not in values]
        if missing:
            raise KeyError(f"prompt {self.name!r} needs {', '.join(missing)}")
        out: list[Message] = []
        for i, (role, pieces) in enumerate(self._compiled):
            text = "".join(p if isinstance(p, str) else str(values.get(p[0], p[1])) for p in pieces)
            out.append(Message(role, text, images if i == self._last_user else ()))  # type: ignore[arg-type]
        return out


def _parse(name: str, text: str) -> PromptTemplate:
    lines = text.splitlines(keepends=True)
    header = [line for line in lines if line.startswith("#:")]
    version = ""
    optional: tuple[str, ...] = ()
    for line in header:
        m = re.match(r"#:\s*version:\s*(\S+)", line)
        if m:
            version = m.group(1)
        m = re.match(r"#:\s*optional:\s*(.*)$", line.strip())
        if m:
            optional = tuple(f.strip() for f in m.group(1).split(",") if f.strip())
    body = "".join(line for line in lines if not line.startswith("#:"))
    parts = _SECTION.split(body)
    messages = tuple((parts[i], parts[i + 1].strip("\n")) for i in range(1, len(parts) - 1, 2))
    if not version or not messages or not any(r == "user" for r, _ in messages):
        raise ValueError(
            f"prompt template {name}.txt needs a '#: version:' header and at least one "
            "'=== user ===' section"
        )
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    return PromptTemplate(name, version, text, digest, messages, optional)


def _folder() -> Traversable:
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


@dataclass(frozen=True)
class PromptSet:
    """The templates an agent uses: the shipped ones, some replaced by a user's files.

    Attributes:
        overrides: the user's templates, by name (empty: every template is the shipped one).
        folder: the folder they were read from, or ``None``.
    """

    overrides: Mapping[str, PromptTemplate] = field(default_factory=dict)
    folder: Path | None = None

    def get(self, name: str) -> PromptTemplate:
        """The template ``name``: the user's when given, else the shipped one.

        Raises:
            KeyError: when no template has that name.
        """
        found = self.overrides.get(name)
        return found if found is not None else load_prompt(name)

    def source(self, name: str) -> str:
        """Where ``name`` comes from: the user's file path, or ``shipped``."""
        if name in self.overrides and self.folder is not None:
            return str(self.folder / f"{name}.txt")
        return "shipped"


SHIPPED_PROMPTS = PromptSet()
"""The shipped templates, nothing replaced."""


def load_prompt_folder(folder: str | Path) -> PromptSet:
    """Read a folder of the user's prompt files (``NAME.txt`` replaces the template ``NAME``).

    Every ``.txt`` file is checked before anything runs: its name is a shipped template's, it
    has the package's format (a ``#: version:`` header and at least one ``=== user ===``
    section), and it has the shipped template's ``${...}`` placeholders (a missing one would
    leave the model without the instruction or the list, except those the shipped template
    declares optional; an unknown one would be sent unfilled). Files that do not end in
    ``.txt`` are ignored.

    Raises:
        PromptError: naming the file, what is wrong and how to fix it; every problem is listed.
    """
    root = Path(folder)
    if not root.is_dir():
        raise PromptError(f"--prompts {root}: no such folder")
    # Every .txt entry, files or not: a pipe or a device named like a prompt is refused below.
    files = sorted(p for p in root.iterdir() if p.suffix == ".txt")
    if not files:
        raise PromptError(
            f"--prompts {root}: no prompt file in it (files are named after the template they "
            f"replace: {', '.join(f'{n}.txt' for n in list_prompts())})"
        )
    known = list_prompts()
    problems: list[str] = []
    overrides: dict[str, PromptTemplate] = {}
    for path in files:
        name = path.stem
        if name not in known:
            problems.append(
                f"{path}: no shipped prompt is named {name!r}; a file replaces one of "
                f"{', '.join(known)} and is named after it"
            )
            continue
        try:
            text = read_bytes_bounded(path, MAX_PROMPT_FILE_BYTES, what="prompt file").decode(
                "utf-8"
            )
            template = _parse(name, text)
        except (FileKindError, FileTooLargeError) as exc:
            problems.append(str(exc))
            continue
        except OSError as exc:
            problems.append(f"{path}: cannot be read ({exc.strerror or exc})")
            continue
        except UnicodeDecodeError:
            problems.append(f"{path}: not UTF-8 text")
            continue
        except ValueError as exc:
            problems.append(f"{path}: {exc} (see `agrivln prompts show {name}` for the format)")
            continue
        shipped = load_prompt(name)
        wanted = shipped.fields
        missing = [f for f in wanted if f not in template.fields and f not in shipped.optional]
        extra = [f for f in template.fields if f not in wanted]
        if missing:
            required = [f for f in wanted if f not in shipped.optional]
            problems.append(
                f"{path}: placeholder(s) {', '.join('${' + f + '}' for f in missing)} missing; "
                f"the template {name!r} must hold {', '.join('${' + f + '}' for f in required)}"
            )
        if extra:
            filled = ", ".join("${" + f + "}" for f in wanted) or "none"
            problems.append(
                f"{path}: unknown placeholder(s) {', '.join('${' + f + '}' for f in extra)}; "
                f"agrivln fills only {filled} in {name!r} (write a literal $ as $$)"
            )
        if not missing and not extra:
            overrides[name] = template
    if problems:
        raise PromptError("\n".join(problems))
    return PromptSet(overrides, root)
