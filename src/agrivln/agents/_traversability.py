"""TEA's traversability alarm: segments, a classifier's labels, a map, and a second decision.

In the method's order: the frame is segmented; masks under :attr:`AlarmSettings.min_area` of
the image and near-duplicates (IoU above :attr:`AlarmSettings.duplicate_iou`) are dropped;
each remaining segment is drawn on its own numbered overlay; a classifier VLM says which
segments a four-legged robot can walk on (a tagged answer; segments it names in neither tag
are unknown); the traversability map is built; the traversable and non-traversable shares are
measured inside the trapezoid just in front of the robot (bottom-centre, height 10% of the
image, bottom width 40%, top width 32%); and :func:`alarm_fires` decides whether the VLM must
decide again with the frame and the map. Rotations never trigger it.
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
from agrivln.agents._depth_hint import encode_png
from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.models import NO_USAGE, ChatModel, GenerationConfig, Message, Usage
from agrivln.perception import PerceptionCache, Segmenter, Segments, perception_cache_key

TRAVERSABLE, NON_TRAVERSABLE, UNKNOWN = 1, 0, -1
"""The values of a traversability map."""
MAP_COLOURS = {TRAVERSABLE: (40, 190, 60), NON_TRAVERSABLE: (220, 40, 30), UNKNOWN: (128, 128, 128)}
"""RGB of each map value in the image shown to the VLM and in the viewer."""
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
    """Indices of the masks kept, largest first: those of at least ``min_area`` of the image
    whose IoU with every larger kept mask is at most ``duplicate_iou``."""
    if len(masks) == 0:
        return []
    flat = masks.reshape(len(masks), -1).astype(bool)
    areas = flat.sum(axis=1)
    total = flat.shape[1]
    kept: list[int] = []
    for i in sorted(range(len(flat)), key=lambda k: (-int(areas[k]), k)):
        if areas[i] < min_area * total:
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
    """The pixels of the area just in front of the robot: a trapezoid on the bottom edge,
    centred, ``shape`` = (height, bottom width, top width) as fractions of the image."""
    h_frac, bottom_frac, top_frac = shape
    top = height - max(1, round(h_frac * height))
    ys, xs = np.mgrid[0:height, 0:width]
    span = max(height - 1 - top, 1)
    along = (ys - top) / span  # 0 on the top edge, 1 on the bottom row
    half = (top_frac + (bottom_frac - top_frac) * along) * width / 2
    centre = (width - 1) / 2
    return (ys >= top) & (np.abs(xs - centre) <= half)


def traversability_map(masks: np.ndarray, labels: list[int]) -> np.ndarray:
    """The map (``height x width`` int8: 1, 0 or -1): each pixel takes the label of the smallest
    kept segment covering it (masks given largest first), -1 where none does."""
    out = np.full(masks.shape[1:], UNKNOWN, np.int8)
    for mask, label in zip(masks, labels, strict=True):
        out[mask] = label
    return out


def shares(tmap: np.ndarray, region: np.ndarray) -> tuple[float, float]:
    """``(traversable, non_traversable)`` shares of the pixels of ``region``."""
    n = int(region.sum())
    if n == 0:
        return 0.0, 0.0
    inside = tmap[region]
    return float((inside == TRAVERSABLE).sum() / n), float((inside == NON_TRAVERSABLE).sum() / n)


def map_colours(tmap: np.ndarray) -> np.ndarray:
    """The map as RGB: :data:`MAP_COLOURS`."""
    rgb = np.zeros((*tmap.shape, 3), np.uint8)
    for value, colour in MAP_COLOURS.items():
        rgb[tmap == value] = colour
    return rgb


def overlay(frame_rgb: np.ndarray, mask: np.ndarray, number: int) -> np.ndarray:
    """The frame dimmed, one segment tinted yellow and outlined, its number written on it."""
    import cv2

    out = (frame_rgb.astype(np.float32) * 0.45).astype(np.uint8)
    tint = np.array([255, 220, 0], np.float32)
    out[mask] = (frame_rgb[mask].astype(np.float32) * 0.5 + tint * 0.5).astype(np.uint8)
    contours, _ = cv2.findContours(
        mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    cv2.drawContours(out, contours, -1, (255, 255, 255), 1)
    ys, xs = np.nonzero(mask)
    if len(xs):
        # the label goes on a pixel of the segment nearest its centroid
        k = int(np.argmin((xs - xs.mean()) ** 2 + (ys - ys.mean()) ** 2))
        x, y = int(xs[k]), int(ys[k])
        scale = max(0.4, frame_rgb.shape[0] / 360)
        cv2.putText(out, str(number), (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3)
        cv2.putText(out, str(number), (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1)
    return out


_TAG = {
    name: re.compile(rf"<{name}>(.*?)</{name}>", re.S | re.I)
    for name in ("traversable", "non_traversable")
}


def read_classification(text: str, count: int) -> list[int]:
    """The label of each of ``count`` segments from a tagged answer: segment numbers (from 1)
    in ``<traversable>`` are 1, in ``<non_traversable>`` 0; unnamed, out of range or named in
    both tags: -1 (unknown)."""
    found: dict[str, set[int]] = {}
    for name, pattern in _TAG.items():
        numbers: set[int] = set()
        for body in pattern.findall(text or ""):
            numbers |= {int(n) for n in re.findall(r"\d+", body)}
        found[name] = {n for n in numbers if 1 <= n <= count}
    both = found["traversable"] & found["non_traversable"]
    labels = []
    for n in range(1, count + 1):
        if n in both:
            labels.append(UNKNOWN)
        elif n in found["traversable"]:
            labels.append(TRAVERSABLE)
        elif n in found["non_traversable"]:
            labels.append(NON_TRAVERSABLE)
        else:
            labels.append(UNKNOWN)
    return labels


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
        cache: the per-frame cache of classifications (``None``: none).
        max_tokens: most tokens of a classifier reply.
        prompts: where the templates come from (default: the shipped ones).
    """

    def __init__(
        self,
        segmenter: Segmenter,
        classifier: ChatModel | None,
        settings: AlarmSettings | None = None,
        cache: PerceptionCache | None = None,
        max_tokens: int | None = 512,
        prompts: PromptSet | None = None,
    ) -> None:
        self.segmenter = segmenter
        self.classifier = classifier
        self.settings = settings or AlarmSettings()
        self.cache = cache
        self.max_tokens = max_tokens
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
        tmap = traversability_map(masks, labels)
        width, height = tmap.shape[1], tmap.shape[0]
        trav, non = shares(tmap, trapezoid_mask(width, height))
        fired = alarm_fires(action, non, trav, self.settings)
        record: dict[str, Any] = {
            "checked": True,
            "segmenter": self.segmenter.name,
            "classifier": self.classifier_name,
            "segments": len(segments),
            "segments_kept": len(kept),
            "labels": labels,
            "traversable_share": round(trav, 4),
            "non_traversable_share": round(non, 4),
            "alarm": fired,
            **classify_record,
        }
        if not fired:
            return AlarmCheck(fired, trav, non, None, usage, record)
        # the map is drawn only for a recheck: most steps never show it
        rgb = map_colours(tmap)
        small = encode_png(_resized(rgb, RECORD_MAP_WIDTH))
        record["map_png_base64"] = base64.b64encode(small).decode("ascii")
        return AlarmCheck(fired, trav, non, encode_png(rgb), usage, record)

    async def _classify(
        self, image_jpeg: bytes, segments: Segments, kept: list[int], masks: np.ndarray
    ) -> tuple[list[int], Usage, dict[str, Any]]:
        if self.classifier is None:
            if segments.traversable is None:
                raise ValueError(
                    f"classifier_vlm=world: needs a segmenter that knows what is walkable (the "
                    f"world's ground truth, segmenter=world:); {segments.source} does not: name "
                    "a classifier VLM (classifier_vlm=SPEC) or leave it unset to use the decision VLM"
                )
            labels = [TRAVERSABLE if segments.traversable[i] else NON_TRAVERSABLE for i in kept]
            return labels, NO_USAGE, {"classifier_reply": None}
        if not kept:
            return [], NO_USAGE, {"classifier_reply": None}
        key = None
        if self.cache is not None:
            producer = f"{self.segmenter.name}|{self.classifier.name}|{self.classify_prompt.sha256}"
            key = perception_cache_key("traversability", producer, image_jpeg, repr(self.settings))
            hit = await asyncio.to_thread(self.cache.get, key)
            if hit is not None and len(hit[0].get("labels", ())) == len(kept):
                meta = hit[0]
                return (
                    list(meta["labels"]),
                    NO_USAGE,
                    {"classifier_reply": meta["reply"], "classification_cached": True},
                )
        frame = _decode(image_jpeg)
        overlays = tuple(encode_png(overlay(frame, m, n)) for n, m in enumerate(masks, start=1))
        messages = self.classify_prompt.render(images=(image_jpeg, *overlays), count=str(len(kept)))
        reply = await ask(
            self.classifier, messages, GenerationConfig(temperature=0.0, max_tokens=self.max_tokens)
        )
        labels = read_classification(reply.text, len(kept))
        if key is not None and self.cache is not None and reply.text.strip():
            await asyncio.to_thread(
                self.cache.put, key, {"labels": labels, "reply": reply.text}, {}
            )
        return labels, reply.usage, {"classifier_reply": reply.text}

    def recheck_messages(
        self, messages: list[Message], check: AlarmCheck, first: Action | None
    ) -> list[Message]:
        """The decision messages again, with the map after the frame and a note on why."""
        assert check.map_png is not None
        note = self.recheck_prompt.render(
            first_action=first.value if first is not None else "none",
            traversable_pct=f"{check.traversable * 100:.0f}",
            non_traversable_pct=f"{check.non_traversable * 100:.0f}",
        )
        text = "\n\n".join(m.text for m in note if m.role == "user")
        out = list(messages)
        last = max(i for i, m in enumerate(out) if m.role == "user")
        m = out[last]
        out[last] = Message("user", f"{m.text}\n\n{text}", m.images + (check.map_png,))
        return out
