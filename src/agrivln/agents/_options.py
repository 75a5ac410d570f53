"""The settings every agent accepts (``make_agent(..., options=...)``).

A setting is one field of [`AgentOptions`][]: its type and default, the docstring under it
(its help), and, when a value of the type can still be wrong, a check in ``__post_init__``.
Values given as text (``--agent-option stop_guard=true``) are converted by the field's type.
"""

from __future__ import annotations

import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

__all__ = ["AgentOptions"]


@dataclass(frozen=True)
class AgentOptions:
    """Agent settings; the defaults are the paper's behaviour."""

    stop_guard: bool = False
    """Refuse ``[STOP]`` before every subtask is done (``[FORWARD]`` is sent instead); off as in the paper."""
    temperature: float | None = 0.0
    """Sampling temperature of every call."""
    max_tokens: int | None = 1024
    """Most tokens of a decision reply."""
    stl_max_tokens: int | None = 2048
    """Most tokens of a decomposition reply."""
    stl_retries: int = 1
    """How many times an unusable STL reply is asked again before the fallback."""
    translate: bool = False
    """T-araVLN's translator: the LLM rewrites the instruction as a formal one before the Subtask List (``agrivln``-family methods only)."""
    mistake_check: bool = False
    """IMAC's mistake check: the VLM checks the instruction with frame 0, then the current subtask at every step, and corrects a mistake (``agrivln``-family methods only)."""
    steps: int | None = None
    """The ``blind`` method's timer: FORWARD for this many steps, then STOP."""
    fit: str | None = None
    """The ``blind`` method's timer fitted on this dataset folder: the k with the best replay
    SR there (``agrivln eval`` fits it once, records it, and refuses the dataset it evaluates)."""
    checkpoint: str | None = None
    """The ``compact`` methods' checkpoint: a shipped name (``compact-v2``, ``compact-nolang``,
    ``compact-v1``) or an ``.onnx`` from ``agrivln train`` or ``scripts/train_compact.sh``;
    ``None``: the method's shipped one."""
    depth: str | None = None
    """MDE's depth hint: ``matrix``, ``map`` or ``hybrid`` (``mde`` defaults to ``matrix``)."""
    depth_grid: str = "16x9"
    """Size of the depth matrix, columns x rows: ``16x9``, ``32x18`` or ``64x36``."""
    depth_estimator: str | None = None
    """Depth estimator spec: ``world:`` (ground truth) or ``hf:<model>`` (default
    ``hf:apple/DepthPro-hf``, metric, as MDE-AgriVLN publishes)."""
    depth_style: str = "authors"
    """How the depth hint reads cells and colours the map: ``authors`` (MDE-AgriVLN's code:
    the cell's centre pixel, two decimals, ``turbo_r`` over the 1-99 percentiles) or
    ``agrivln`` (the cell's median, one decimal, JET over the whole range)."""
    traversability: bool | None = None
    """TEA's traversability alarm (``tea`` turns it on)."""
    segmenter: str | None = None
    """Segmenter spec: ``world:`` (ground truth) or ``hf:<model>`` (default
    ``hf:facebook/sam2.1-hiera-small``)."""
    classifier_vlm: str | None = None
    """Model spec of the VLM that labels segments; ``world:`` takes the world's labels; unset
    uses the decision VLM."""
    robot_kind: str = "dog"
    """The robot TEA judges for: ``dog`` (a four-legged robotic dog, the authors' robot) or
    ``wheeled``; with ``classifier_vlm=world:`` it picks which of the world's object kinds are
    walkable, and its description is the classifier's ``robot_information`` unless given."""
    robot_information: str | None = None
    """The free-text description of the robot that TEA's classifier VLM judges for (the
    authors' ``robot_information``); unset: that of ``robot_kind`` (``dog``: "A four-legged
    robotic dog.")."""
    tea_forward_non_traversable: float = 0.1
    """The alarm fires on FORWARD when the non-traversable share ahead exceeds this."""
    tea_stop_non_traversable: float = 0.1
    """The alarm fires on STOP when the non-traversable share ahead is under this ..."""
    tea_stop_traversable: float = 0.5
    """... and the traversable share ahead exceeds this."""
    tea_min_area: float = 0.02
    """Segments smaller than this share of the image are dropped."""
    tea_duplicate_iou: float = 0.9
    """A segment whose IoU with a larger kept one exceeds this is dropped."""
    perception_cache: str | None = None
    """The per-frame perception cache file (default: ``perception.sqlite`` beside the
    response cache)."""

    def __post_init__(self) -> None:
        from agrivln.agents._depth_hint import DEPTH_FORMS, DEPTH_GRIDS, DEPTH_STYLES

        if self.depth is not None and self.depth not in DEPTH_FORMS:
            raise ValueError(
                f"agent option depth={self.depth!r}: choose one of {', '.join(DEPTH_FORMS)}"
            )
        if self.depth_grid not in DEPTH_GRIDS:
            raise ValueError(
                f"agent option depth_grid={self.depth_grid!r}: choose one of {', '.join(DEPTH_GRIDS)}"
            )
        if self.depth_style not in DEPTH_STYLES:
            raise ValueError(
                f"agent option depth_style={self.depth_style!r}: choose one of "
                f"{', '.join(DEPTH_STYLES)}"
            )
        from agrivln.perception import ROBOT_WALKABLE_KINDS

        if self.robot_kind not in ROBOT_WALKABLE_KINDS:
            raise ValueError(
                f"agent option robot_kind={self.robot_kind!r}: choose one of "
                f"{', '.join(ROBOT_WALKABLE_KINDS)}"
            )
        if self.robot_information is not None and not self.robot_information.strip():
            raise ValueError(
                "agent option robot_information is empty: describe the robot, or leave it "
                "unset for the description of robot_kind"
            )
        if self.robot_information is not None and self.classifier_vlm == "world:":
            raise ValueError(
                "agent option robot_information is read by a classifier VLM, but "
                "classifier_vlm=world: takes the world's labels: choose the robot with "
                "robot_kind (dog or wheeled), or name a classifier VLM"
            )
        _check_generation(self)
        for name in (
            "tea_forward_non_traversable",
            "tea_stop_non_traversable",
            "tea_stop_traversable",
            "tea_min_area",
            "tea_duplicate_iou",
        ):
            value = getattr(self, name)
            if not _is_number(value) or not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"agent option {name}={value!r}: expected a share from 0 to 1")

    @classmethod
    def from_value(cls, value: AgentOptions | Mapping[str, Any] | None) -> AgentOptions:
        """Options from ``None``, a mapping of field names, or options.

        Raises:
            ValueError: naming every unknown key and the known ones, or a value that is not
                of its field's type.
        """
        if value is None:
            return cls()
        if isinstance(value, AgentOptions):
            return value
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise ValueError(
                f"unknown agent option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        kinds = _field_kinds(cls)
        return cls(**{k: _coerce(k, v, kinds[k]) for k, v in value.items()})

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready dict (every field is a plain value: no copy of it is needed, which
        ``dataclasses.asdict`` makes of each one, at every episode's record)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_generation(options: AgentOptions) -> None:
    """The settings sent with every model call, within what a server accepts: a bad one is
    refused here, before any episode runs, not by the server at every call."""
    from agrivln._limits import MAX_CALL_TOKENS, MAX_STL_RETRIES, MAX_TEMPERATURE

    t = options.temperature
    if t is not None and (not _is_number(t) or not 0.0 <= float(t) <= MAX_TEMPERATURE):
        raise ValueError(
            f"agent option temperature={t!r}: expected a number from 0 to {MAX_TEMPERATURE:g} "
            "(0 for the paper's deterministic runs), or none for the server's default"
        )
    for name in ("max_tokens", "stl_max_tokens"):
        n = getattr(options, name)
        if n is not None and (
            not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_CALL_TOKENS
        ):
            raise ValueError(
                f"agent option {name}={n!r}: expected a whole number of tokens from 1 to "
                f"{MAX_CALL_TOKENS:,}, or none for the server's default"
            )
    r = options.stl_retries
    if not isinstance(r, int) or isinstance(r, bool) or not 0 <= r <= MAX_STL_RETRIES:
        raise ValueError(
            f"agent option stl_retries={r!r}: expected a whole number from 0 to {MAX_STL_RETRIES}"
        )


def _field_kinds(cls: type) -> dict[str, type | None]:
    """Each field's value type without ``None`` (``float | None`` -> ``float``), from the
    annotations themselves, so that a new field needs no second declaration."""
    hints = typing.get_type_hints(cls)
    kinds: dict[str, type | None] = {}
    for f in fields(cls):
        hint = hints[f.name]
        if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
            args = [a for a in typing.get_args(hint) if a is not type(None)]
            hint = args[0] if len(args) == 1 else None
        kinds[f.name] = hint if isinstance(hint, type) else None
    return kinds


_TRUE, _FALSE = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}


def _coerce(name: str, value: Any, kind: type | None) -> Any:
    """Values given as text (``stop_guard=true`` on a command line) become their field's type."""
    if not isinstance(value, str):
        return value
    text = value.strip().lower()
    if text in ("none", "null", ""):
        return None
    if kind is str:
        return value.strip()  # text keeps its case (paths, model specs)
    try:
        if kind is bool:
            if text in _TRUE | _FALSE:
                return text in _TRUE
            raise ValueError
        if kind in (int, float):
            return kind(text)
    except ValueError:
        names: dict[type | None, str] = {
            bool: "true or false",
            int: "an integer",
            float: "a number",
        }
        wanted = names.get(kind, "a value")
        raise ValueError(f"agent option {name}={value!r}: expected {wanted}") from None
    return value
