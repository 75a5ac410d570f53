"""The agent's own section of an episode record: what every agent writes, and how an agent
declares the fields it adds.

A reader gets [`AgentRecord`][]: the fields every agent of agrivln writes, typed, and the
fields a method adds kept as JSON values. Each agent declares the fields it writes with a
subclass of [`DeclaredRecord`][] (extra keys refused) and returns its
``episode_record()`` through [`declared`][], so a key an agent writes without declaring it
fails that agent's tests instead of reaching a run folder unnoticed.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, JsonValue

from agrivln.models import RecordedUsage

__all__ = ["AgentRecord", "DeclaredRecord", "declared"]


def _none(value: Any) -> bool:
    return value is None


class AgentRecord(BaseModel):
    """The agent's own section of an episode record (``agent``): its ``episode_record()``.

    An open place: the fields every agent of agrivln writes are typed here; the fields a
    method adds (the decomposition and its raw reply, the modules switched on, a checkpoint)
    are declared by that agent ([`DeclaredRecord`][]) and read back as JSON values.
    """

    # Its attribute docstrings are the schema's descriptions, read when the schema is asked
    # for (agrivln.evaluation's json_schema), not at import.
    model_config = ConfigDict(extra="allow")

    method: str | None = Field(default=None, exclude_if=_none)
    """The method that wrote it."""
    models: dict[str, str | None] | None = Field(default=None, exclude_if=_none)
    """The model of each role (``llm``, ``vlm`` ...)."""
    options: dict[str, JsonValue] | None = Field(default=None, exclude_if=_none)
    """The agent options in force."""
    prompt_hashes: dict[str, str] | None = Field(default=None, exclude_if=_none)
    """SHA-256 of every prompt template used, by name."""
    start_usage: RecordedUsage | None = Field(default=None, exclude_if=_none)
    """The usage of the calls made at the start (decomposition, translation)."""
    __pydantic_extra__: dict[str, JsonValue] = Field(init=False)


class DeclaredRecord(AgentRecord):
    """The base of an agent's declaration of its section: every key it writes is a field
    (a key not declared is refused)."""

    model_config = ConfigDict(extra="forbid")


def declared(model: type[DeclaredRecord], fields: dict[str, Any]) -> dict[str, Any]:
    """``fields`` checked against the agent's declaration ``model``, as JSON data (each key as
    given, none added).

    Raises:
        pydantic.ValidationError: a key ``model`` does not declare, or a value not of its type.
    """
    return model.model_validate(fields).model_dump(mode="json", exclude_unset=True)
