"""What perception returns: a depth map, a set of masks, and the two small interfaces."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np

DepthKind = Literal["metric", "relative"]

ROBOT_WALKABLE_KINDS: dict[str, frozenset[str]] = {
    "dog": frozenset({"ground", "path", "soil", "grass"}),
    "wheeled": frozenset({"ground", "path"}),
}
"""Per robot kind, the kinds of the world's objects (``segmentation.json``'s ``kind``) it can
cross: a four-legged robot dog (the robot of A2A and of TEA-AgriVLN) walks on bare ground,
tracks, tilled soil and grass; a small wheeled robot keeps to firm ground and tracks (soft
soil and grass stall its wheels). Crops, plants, hedges, fences, walls, water, trees,
obstacles and landmarks are crossed by neither. The world writes the ``dog`` column as each
object's ``walkable``."""
ROBOT_DESCRIPTIONS: dict[str, str] = {
    "dog": "A four-legged robotic dog.",
    "wheeled": "A small wheeled ground robot, about 40 cm tall, that needs firm, even ground.",
}
"""The description of each robot kind that a classifier VLM is given (TEA's
``robot_information``) unless the user writes their own."""


@dataclass(frozen=True, eq=False)
class DepthMap:
    """The depth of one frame, one value per pixel.

    Attributes:
        values: ``height x width`` float32. For ``metric`` depth, metres from the camera
            along its axis; for ``relative`` depth, a unitless number that grows with
            distance (an estimator's inverse depth is turned round before it lands here).
            ``NaN`` where nothing was measured (the sky in the world's ground truth).
        kind: ``metric`` (metres) or ``relative`` (only the order means something; never
            shown to a model as metres).
        source: the spec of the estimator that made it (``world:``, ``hf:...``).
    """

    values: np.ndarray
    kind: DepthKind
    source: str = ""

    @property
    def metric(self) -> bool:
        """Whether the values are metres."""
        return self.kind == "metric"

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return int(self.values.shape[1]), int(self.values.shape[0])


@dataclass(frozen=True, eq=False)
class Segments:
    """The segments of one frame.

    Attributes:
        masks: ``count x height x width`` bool, one mask per segment.
        traversable: for each mask, whether a four-legged robot can walk on it, where the
            segmenter knows (the world's ground truth does); ``None`` when it does not say.
        names: a readable name per mask (``ground``, ``crop``, ``lm0``), or empty.
        source: the spec of the segmenter that made them.
        kinds: the kind of each mask's object (``ground``, ``crop``, ``landmark``: the keys of
            [`ROBOT_WALKABLE_KINDS`][]' sets), where the segmenter knows; else empty.
    """

    masks: np.ndarray
    traversable: tuple[bool, ...] | None = None
    names: tuple[str, ...] = ()
    source: str = ""
    kinds: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.masks.shape[0])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return int(self.masks.shape[2]), int(self.masks.shape[1])


@runtime_checkable
class DepthEstimator(Protocol):
    """Anything that turns a frame into a [`DepthMap`][]."""

    name: str
    """The spec it was loaded from; part of every cache key."""

    def estimate(self, image_jpeg: bytes) -> DepthMap:
        """The depth of one encoded frame (JPEG or PNG bytes)."""
        ...


@runtime_checkable
class Segmenter(Protocol):
    """Anything that turns a frame into [`Segments`][]."""

    name: str
    """The spec it was loaded from; part of every cache key."""

    def segment(self, image_jpeg: bytes) -> Segments:
        """The segments of one encoded frame (JPEG or PNG bytes)."""
        ...


class PerceptionError(RuntimeError):
    """Perception could not run (a model that will not load, a frame without ground truth);
    the message says what to do."""
