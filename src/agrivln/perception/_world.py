"""``world:`` perception: the synthetic world's exact depth and segments, read back."""

from __future__ import annotations

import numpy as np

from agrivln.perception._truth import add_truth_root, truth_store
from agrivln.perception._types import DepthMap, PerceptionError, Segments


def _root_of(spec: str) -> str:
    rest = spec.split(":", 1)[1] if ":" in spec else ""
    if rest:
        add_truth_root(rest)
    return rest


class WorldDepth:
    """Metric depth from the world's depth images (``world:`` or ``world:DIR``).

    Args:
        spec: ``world:`` (frames registered by the closed-loop world or a dataset folder the
            run registered) or ``world:DIR`` (also look in the dataset folder ``DIR``).
    """

    def __init__(self, spec: str = "world:") -> None:
        self.name = spec
        _root_of(spec)

    def estimate(self, image_jpeg: bytes) -> DepthMap:
        """The frame's ground-truth depth in metres (``NaN`` for the sky).

        Raises:
            PerceptionError: when the frame has no depth image.
        """
        truth = truth_store().lookup(image_jpeg)
        if truth.depth_m is None:
            raise PerceptionError(
                f"{truth.where}: no depth image beside this frame; generate the dataset with "
                "'agrivln world generate --depth'"
            )
        return DepthMap(np.asarray(truth.depth_m(), dtype=np.float32), "metric", self.name)


class WorldSegmenter:
    """One segment per object of the world's segmentation image, with its walkable label.

    Args:
        spec: ``world:`` or ``world:DIR``, as for [`WorldDepth`][].
    """

    def __init__(self, spec: str = "world:") -> None:
        self.name = spec
        _root_of(spec)

    def segment(self, image_jpeg: bytes) -> Segments:
        """The frame's objects as masks, each labelled walkable or not (the sky is no segment).

        Raises:
            PerceptionError: when the frame has no segmentation image or label table.
        """
        truth = truth_store().lookup(image_jpeg)
        if truth.object_ids is None or truth.objects is None:
            raise PerceptionError(
                f"{truth.where}: no segmentation image or label table for this frame; "
                "generate the dataset with 'agrivln world generate --segmentation'"
            )
        ids = truth.object_ids()
        table = {o.id: o for o in truth.objects()}
        present = [int(i) for i in np.unique(ids) if i != 0]
        unknown = [i for i in present if i not in table]
        if unknown:
            raise PerceptionError(
                f"{truth.where}: object id(s) {unknown[:5]} are not in the label table; "
                "generate the dataset again"
            )
        masks = (
            np.stack([ids == i for i in present]) if present else np.zeros((0, *ids.shape), bool)
        )
        return Segments(
            masks=masks,
            traversable=tuple(table[i].walkable for i in present),
            names=tuple(table[i].name for i in present),
            source=self.name,
            kinds=tuple(table[i].kind for i in present),
        )
