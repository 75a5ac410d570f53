"""TEA's traversability alarm: segments, a classifier's labels, a map, and a second decision.

In the method's order (AlexTraveling/TEA-AgriVLN: ``tea/filter.py``, ``overlay.py``,
``number.py``, ``classifier.py``, ``alarm.py``): the frame is segmented; masks of at most
[`AlarmSettings.min_area`][] of the image and near-duplicates (IoU above
[`AlarmSettings.duplicate_iou`][] with a larger kept one) are dropped; each remaining segment
is drawn on its own overlay of the frame, tinted pink and labelled ``segment #n`` in the top
left corner; a classifier VLM, given a free-text description of the robot
(``robot_information``), says which segments that robot can cross (a tagged answer; segments
it names in neither tag are unknown); the traversable and non-traversable shares are measured
inside the trapezoid just in front of the robot (bottom-centre, height 10% of the image, bottom
width 40%, top width 32%; a pixel under a traversable and a non-traversable mask counts for
both, as in the authors' ``calculate``); and [`alarm_fires`][] decides whether the VLM must
decide again, with the frame and the traversability map drawn over it (khaki walkable, pink
not). Rotations never trigger it.
"""

from __future__ import annotations

import asyncio
import base64
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agrivln.actions import Action
from agrivln.agents._calls import ask
from agrivln.agents._depth_hint import PromptAddition, encode_png, with_addition
from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.models import NO_USAGE, ChatModel, GenerationConfig, Message, Usage
from agrivln.perception import (
    ROBOT_DESCRIPTIONS,
    ROBOT_WALKABLE_KINDS,
    Segmenter,
    Segments,
)

TRAVERSABLE, NON_TRAVERSABLE, UNKNOWN = 1, 0, -1
"""The labels of a segment."""
MAP_COLOURS = {TRAVERSABLE: (255, 225, 185), NON_TRAVERSABLE: (255, 210, 210)}
"""RGB of each label on the traversability map (the authors' khaki and sakura pink), blended
half and half over the frame and drawn as the segment's outline; unknown segments stay as
the frame shows them."""
SEGMENT_TINT = (255, 192, 203)
"""RGB of the pink that marks one segment on its classifier overlay (the authors' colour)."""
TRAPEZOID = (0.10, 0.40, 0.32)
"""The area in front of the robot: height, bottom width, top width, as fractions of the image."""
RECORD_MAP_WIDTH = 160
"""Width in pixels of the map kept in the step record (the viewer shows it)."""


@dataclass(frozen=True)
class AlarmSettings:
    """The thresholds of the method (each an agent option)."""

    forward_non_traversable: float = 0.1
    """FORWARD triggers when the non-traversable share exceeds this."""
    stop_non_traversable: float = 0.1
    """STOP triggers when the non-traversable share is under this ..."""
    stop_traversable: float = 0.5
    """... and the traversable share exceeds this."""
    min_area: float = 0.02
    """Masks smaller than this share of the image are dropped."""
    duplicate_iou: float = 0.9
    """A mask whose IoU with a kept (larger) mask exceeds this is dropped."""


def alarm_fires(
    action: Action | None, non_traversable: float, traversable: float, settings: AlarmSettings
) -> bool:
    """TEA's rule: FORWARD into more than ``forward_non_traversable`` of non-traversable ground,
    or STOP with less than ``stop_non_traversable`` non-traversable and more than
    ``stop_traversable`` traversable ground ahead. Rotations and unread answers never fire."""
    if action is Action.FORWARD:
        return non_traversable > settings.forward_non_traversable
    if action is Action.STOP:
        return (
            non_traversable < settings.stop_non_traversable
            and traversable > settings.stop_traversable
        )
    return False


def filter_masks(masks: np.ndarray, min_area: float, duplicate_iou: float) -> list[int]:
    """Indices of the masks kept, largest first: those of more than ``min_area`` of the image
    (the authors' filter keeps ``area > threshold``) whose IoU with every larger kept mask is at
    most ``duplicate_iou``."""
    if len(masks) == 0:
        return []
    flat = masks.reshape(len(masks), -1).astype(bool)
    areas = flat.sum(axis=1)
    total = flat.shape[1]
    kept: list[int] = []
    for i in sorted(range(len(flat)), key=lambda k: (-int(areas[k]), k)):
        if areas[i] <= min_area * total:
            continue
        duplicate = False
        for j in kept:
            inter = int(np.logical_and(flat[i], flat[j]).sum())
            union = int(areas[i] + areas[j] - inter)
            if union and inter / union > duplicate_iou:
                duplicate = True
                break
        if not duplicate:
            kept.append(i)
    return kept


def trapezoid_mask(
    width: int, height: int, shape: tuple[float, float, float] = TRAPEZOID
) -> np.ndarray:
    """The pixels of the area just in front of the robot, built row by row as the authors'
    ``calculate`` builds its "ladder": ``int(height_fraction * height)`` rows up from the bottom
    (at least one), row ``i`` (0 at the bottom) spanning columns ``int(c - w/2)`` to
    ``int(c + w/2)`` (end excluded) around ``c = width / 2``, its width ``w`` going linearly
    from ``bottom_fraction * width`` to ``top_fraction * width`` at the top row."""
    h_frac, bottom_frac, top_frac = shape
    rows = max(1, int(height * h_frac))
    i = np.arange(rows)
    along = i / max(rows - 1, 1)
    row_width = width * bottom_frac * (1 - along) + width * top_frac * along
    centre = width / 2
    left = np.maximum((centre - row_width / 2).astype(int), 0)
    right = np.minimum((centre + row_width / 2).astype(int), width)
    xs = np.arange(width)
    out = np.zeros((height, width), bool)
    out[height - 1 - i] = (xs >= left[:, None]) & (xs < right[:, None])
    return out


def label_masks(masks: np.ndarray, labels: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(traversable, non_traversable)``: the union of the masks of each label (a pixel under
    masks of both labels is in both, as in the authors' ``calculate``)."""
    shape = masks.shape[1:]
    trav = np.zeros(shape, bool)
    non = np.zeros(shape, bool)
    for mask, label in zip(masks, labels, strict=True):
        if label == TRAVERSABLE:
            trav |= mask
        elif label == NON_TRAVERSABLE:
            non |= mask
    return trav, non


def shares(masks: np.ndarray, labels: list[int], region: np.ndarray) -> tuple[float, float]:
    """``(traversable, non_traversable)`` shares of the pixels of ``region``, each rounded to
    three decimals as the authors' ``calculate`` rounds them before the rule compares."""
    n = int(region.sum())
    if n == 0:
        return 0.0, 0.0
    trav, non = label_masks(masks, labels)
    return round(float((trav & region).sum() / n), 3), round(float((non & region).sum() / n), 3)


def map_over_frame(frame_rgb: np.ndarray, masks: np.ndarray, labels: list[int]) -> np.ndarray:
    """The traversability map as the authors' ``visualize`` draws it: over the frame, each
    traversable segment blended half and half with khaki and outlined in it, then each
    non-traversable one in pink ([`MAP_COLOURS`][]); unknown segments are left as they are."""
    import cv2

    out = frame_rgb.copy()
    for wanted in (TRAVERSABLE, NON_TRAVERSABLE):
        colour = np.array(MAP_COLOURS[wanted], np.float32)
        for mask, label in zip(masks, labels, strict=True):
            if label != wanted or not mask.any():
                continue
            out[mask] = (0.5 * colour + 0.5 * out[mask].astype(np.float32)).astype(np.uint8)
            contours, _ = cv2.findContours(
                mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
            )
            contours = [cv2.approxPolyDP(c, epsilon=1.0, closed=True) for c in contours]
            cv2.drawContours(out, contours, -1, MAP_COLOURS[wanted], 2)
    return out


def overlay(frame_rgb: np.ndarray, mask: np.ndarray, number: int) -> np.ndarray:
    """One segment on the frame as the authors show it to the classifier: blended half and half
    with pink and outlined in it, and ``segment #n`` written in the top left corner on a
    half-transparent black box."""
    import cv2

    out = frame_rgb.copy()
    tint = np.array(SEGMENT_TINT, np.float32)
    out[mask] = (0.5 * tint + 0.5 * frame_rgb[mask].astype(np.float32)).astype(np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contours = [cv2.approxPolyDP(c, epsilon=1.0, closed=True) for c in contours]
    cv2.drawContours(out, contours, -1, SEGMENT_TINT, 2)
    text = f"segment #{number}"
    scale = max(0.35, frame_rgb.shape[0] / 360)
    thickness = max(1, round(2 * scale))
    (text_w, text_h), baseline = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    margin, pad = round(10 * scale), round(10 * scale)
    box = out.copy()
    cv2.rectangle(
        box,
        (margin, margin),
        (margin + text_w + 2 * pad, margin + text_h + baseline + 2 * pad),
        (0, 0, 0),
        -1,
    )
    out = cv2.addWeighted(box, 0.5, out, 0.5, 0)
    cv2.putText(
        out,
        text,
        (margin + pad, margin + text_h + pad),
        cv2.FONT_HERSHEY_SIMPLEX,
        scale,
        (255, 255, 255),
        thickness,
        cv2.LINE_AA,
    )
    return out


_TAGS = {
    TRAVERSABLE: ("traversable", "traversable_segments"),
    NON_TRAVERSABLE: ("non_traversable", "non-traversable_segments", "non_traversable_segments"),
}
"""The tags each label is read from: agrivln's prompt's, and the authors' (``segment #n``)."""
_TAG = {
    label: [re.compile(rf"<{name}>(.*?)</{name}>", re.S | re.I) for name in names]
    for label, names in _TAGS.items()
}


def read_classification(text: str, count: int) -> list[int]:
    """The label of each of ``count`` segments from a tagged answer: segment numbers (from 1)
    in ``<traversable>`` (or the authors' ``<traversable_segments>``) are 1, in
    ``<non_traversable>`` (``<non-traversable_segments>``) 0; unnamed, out of range or named in
    both tags: -1 (unknown)."""
    found: dict[int, set[int]] = {}
    for label, patterns in _TAG.items():
        numbers: set[int] = set()
        for pattern in patterns:
            for body in pattern.findall(text or ""):
                numbers |= {int(n) for n in re.findall(r"\d+", body)}
        found[label] = {n for n in numbers if 1 <= n <= count}
    both = found[TRAVERSABLE] & found[NON_TRAVERSABLE]
    labels = []
    for n in range(1, count + 1):
        if n in both:
            labels.append(UNKNOWN)
        elif n in found[TRAVERSABLE]:
            labels.append(TRAVERSABLE)
        elif n in found[NON_TRAVERSABLE]:
            labels.append(NON_TRAVERSABLE)
        else:
            labels.append(UNKNOWN)
    return labels


def world_labels(segments: Segments, kept: list[int], robot_kind: str) -> list[int]:
    """The labels of the kept segments from the segmenter's own knowledge (the world's ground
    truth): each object's kind looked up in
    [`ROBOT_WALKABLE_KINDS`][agrivln.perception.ROBOT_WALKABLE_KINDS]
    for ``robot_kind``, or its ``walkable`` flag where the segmenter gives no kinds.

    Raises:
        ValueError: when the segmenter knows neither (it needs a classifier VLM).
    """
    if segments.kinds:
        walkable = ROBOT_WALKABLE_KINDS[robot_kind]
        return [TRAVERSABLE if segments.kinds[i] in walkable else NON_TRAVERSABLE for i in kept]
    if segments.traversable is None:
        raise ValueError(
            f"classifier_vlm=world: needs a segmenter that knows what is walkable (the "
            f"world's ground truth, segmenter=world:); {segments.source} does not: name "
            "a classifier VLM (classifier_vlm=SPEC) or leave it unset to use the decision VLM"
        )
    return [TRAVERSABLE if segments.traversable[i] else NON_TRAVERSABLE for i in kept]


@dataclass(frozen=True)
class AlarmCheck:
    """The alarm's look at one step."""

    fired: bool
    traversable: float
    non_traversable: float
    map_png: bytes | None
    """The map as PNG, shown to the VLM on a recheck; ``None`` when the alarm did not fire."""
    usage: Usage = NO_USAGE
    record: dict[str, Any] = field(default_factory=dict)


def _decode(image_jpeg: bytes) -> np.ndarray:
    import cv2

    bgr = cv2.imdecode(np.frombuffer(image_jpeg, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("the frame could not be decoded")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _resized_to(image: np.ndarray, width: int, height: int) -> np.ndarray:
    import cv2

    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def _resized(image: np.ndarray, width: int) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    if w <= width:
        return image
    return cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_NEAREST)


class TraversabilityAlarm:
    """The TEA module.

    Args:
        segmenter: where segments come from.
        classifier: the VLM that labels segments; ``None`` takes the segmenter's own labels
            (the world's ground truth, ``classifier_vlm=world:``).
        settings: the thresholds.
        max_tokens: most tokens of a classifier reply.
        prompts: where the templates come from (default: the shipped ones).
        robot_kind: the robot (a key of
            [`ROBOT_WALKABLE_KINDS`][agrivln.perception.ROBOT_WALKABLE_KINDS]):
            which of the world's object kinds it crosses, with ``classifier_vlm=world:``.
        robot_information: the description of the robot a classifier VLM is given (the
            authors' ``robot_information``); ``None``: that of ``robot_kind``.
    """

    def __init__(
        self,
        segmenter: Segmenter,
        classifier: ChatModel | None,
        settings: AlarmSettings | None = None,
        max_tokens: int | None = 512,
        prompts: PromptSet | None = None,
        robot_kind: str = "dog",
        robot_information: str | None = None,
    ) -> None:
        if robot_kind not in ROBOT_WALKABLE_KINDS:
            raise ValueError(
                f"robot_kind={robot_kind!r}: choose one of {', '.join(ROBOT_WALKABLE_KINDS)}"
            )
        self.segmenter = segmenter
        self.classifier = classifier
        self.settings = settings or AlarmSettings()
        self.max_tokens = max_tokens
        self.robot_kind = robot_kind
        self.robot_information = robot_information or ROBOT_DESCRIPTIONS[robot_kind]
        prompts = prompts or SHIPPED_PROMPTS
        self.classify_prompt = prompts.get("traversability_classify")
        self.recheck_prompt = prompts.get("traversability_recheck")

    @property
    def classifier_name(self) -> str:
        """The classifier's name (``world:`` for the segmenter's own labels)."""
        return self.classifier.name if self.classifier is not None else "world:"

    async def check(self, image_jpeg: bytes, action: Action | None) -> AlarmCheck:
        """Whether the alarm fires for ``action`` on this frame (rotations: never, unlooked)."""
        if action not in (Action.FORWARD, Action.STOP):
            return AlarmCheck(False, 0.0, 0.0, None, record={"checked": False, "alarm": False})
        segments = await asyncio.to_thread(self.segmenter.segment, image_jpeg)
        kept = filter_masks(segments.masks, self.settings.min_area, self.settings.duplicate_iou)
        masks = segments.masks[kept] if kept else np.zeros((0, *segments.masks.shape[1:]), bool)
        labels, usage, classify_record = await self._classify(image_jpeg, segments, kept, masks)
        height, width = masks.shape[1:]
        trav, non = shares(masks, labels, trapezoid_mask(width, height))
        fired = alarm_fires(action, non, trav, self.settings)
        record: dict[str, Any] = {
            "checked": True,
            "segmenter": self.segmenter.name,
            "classifier": self.classifier_name,
            "segments": len(segments),
            "segments_kept": len(kept),
            "labels": labels,
            "traversable_share": trav,
            "non_traversable_share": non,
            "alarm": fired,
            **classify_record,
        }
        if not fired:
            return AlarmCheck(fired, trav, non, None, usage, record)
        # the map is drawn only for a recheck: most steps never show it
        frame = _decode(image_jpeg)
        if frame.shape[:2] != (height, width):
            frame = _resized_to(frame, width, height)
        rgb = map_over_frame(frame, masks, labels)
        small = encode_png(_resized(rgb, RECORD_MAP_WIDTH))
        record["map_png_base64"] = base64.b64encode(small).decode("ascii")
        return AlarmCheck(fired, trav, non, encode_png(rgb), usage, record)

    async def _classify(
        self, image_jpeg: bytes, segments: Segments, kept: list[int], masks: np.ndarray
    ) -> tuple[list[int], Usage, dict[str, Any]]:
        if self.classifier is None:
            labels = world_labels(segments, kept, self.robot_kind)
            return labels, NO_USAGE, {"classifier_reply": None}
        if not kept:
            return [], NO_USAGE, {"classifier_reply": None}
        frame = _decode(image_jpeg)
        if frame.shape[:2] != masks.shape[1:]:
            frame = _resized_to(frame, masks.shape[2], masks.shape[1])
        overlays = tuple(encode_png(overlay(frame, m, n)) for n, m in enumerate(masks, start=1))
        messages = self.classify_prompt.render(
            images=(image_jpeg, *overlays),
            count=str(len(kept)),
            robot_information=self.robot_information,
        )
        reply = await ask(
            self.classifier, messages, GenerationConfig(temperature=0.0, max_tokens=self.max_tokens)
        )
        labels = read_classification(reply.text, len(kept))
        # A model's answer: kept, if at all, by the response cache around the classifier
        # (keyed by its spec, server, settings and seed, and off under --no-cache), never by
        # the per-frame perception cache, which only keeps what cannot change.
        record: dict[str, Any] = {"classifier_reply": reply.text}
        if reply.cached:
            record["classification_cached"] = True
        return labels, reply.usage, record

    def recheck_messages(
        self, messages: list[Message], check: AlarmCheck, first: Action | None
    ) -> list[Message]:
        """The decision messages again with the map sent after the frame, and the recheck
        prompt's paragraph (what the map shows) joined to the system message and its note to
        the user message. The shipped prompt, as the authors' second call, says nothing of the
        first answer; a ``--prompts`` folder may use ``${first_action}``,
        ``${traversable_pct}`` and ``${non_traversable_pct}``."""
        assert check.map_png is not None
        note = self.recheck_prompt.render(
            first_action=first.value if first is not None else "none",
            traversable_pct=f"{check.traversable * 100:.0f}",
            non_traversable_pct=f"{check.non_traversable * 100:.0f}",
        )
        addition = PromptAddition(
            system_text="\n\n".join(m.text for m in note if m.role == "system"),
            user_text="\n\n".join(m.text for m in note if m.role == "user"),
            images=(check.map_png,),
        )
        return with_addition(messages, addition)
