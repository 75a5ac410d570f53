"""Perception: pluggable depth estimators and segmenters, the world's ground truth, caches.

``load_depth_estimator("hf:depth-anything/Depth-Anything-V2-Small-hf")`` or
``load_depth_estimator("world:")`` gives a [`DepthEstimator`][] (frame bytes in,
[`DepthMap`][] out, metric or relative); [`load_segmenter`][] gives a [`Segmenter`][]
(frame bytes in, [`Segments`][] out). ``world:`` reads the exact depth and labelled
segments that ``agrivln world generate --depth --segmentation`` writes beside each frame
(the file formats are described in `agrivln.perception._truth`), or that the closed-loop
world registers as it renders. ``hf:`` results are cached per frame on disk.
"""

from agrivln.perception._cache import (
    PerceptionCache,
    default_perception_cache_path,
    perception_cache_key,
    use_perception_cache_path,
)
from agrivln.perception._load import load_depth_estimator, load_segmenter, shared_perception_cache
from agrivln.perception._precompute import PrecomputeResult, dataset_frames, precompute_depth
from agrivln.perception._truth import (
    DEPTH_SUFFIX,
    LABELS_FILE,
    SEGMENTATION_SUFFIX,
    FrameTruth,
    ObjectLabel,
    add_truth_frame,
    add_truth_root,
    depth_png,
    frame_key,
    ids_png,
    labels_json,
    read_depth_png,
    read_ids_png,
    read_labels,
)
from agrivln.perception._types import (
    ROBOT_DESCRIPTIONS,
    ROBOT_WALKABLE_KINDS,
    DepthEstimator,
    DepthMap,
    PerceptionError,
    Segmenter,
    Segments,
)

__all__ = [
    "DEPTH_SUFFIX",
    "LABELS_FILE",
    "ROBOT_DESCRIPTIONS",
    "ROBOT_WALKABLE_KINDS",
    "SEGMENTATION_SUFFIX",
    "DepthEstimator",
    "DepthMap",
    "FrameTruth",
    "ObjectLabel",
    "PerceptionCache",
    "PerceptionError",
    "PrecomputeResult",
    "Segmenter",
    "Segments",
    "add_truth_frame",
    "add_truth_root",
    "dataset_frames",
    "default_perception_cache_path",
    "depth_png",
    "frame_key",
    "ids_png",
    "labels_json",
    "load_depth_estimator",
    "load_segmenter",
    "perception_cache_key",
    "precompute_depth",
    "read_depth_png",
    "read_ids_png",
    "read_labels",
    "shared_perception_cache",
    "use_perception_cache_path",
]
