"""``agrivln data depth``: depth of every frame of a dataset, computed once into the cache."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from agrivln.perception._cache import CachedDepthEstimator
from agrivln.perception._load import load_depth_estimator, shared_perception_cache


@dataclass(frozen=True)
class PrecomputeResult:
    """What [`precompute_depth`][] did."""

    frames: int
    """Frames looked at."""
    computed: int
    """Frames whose depth was computed (the rest were in the cache already)."""
    cache_path: Path | None
    """The cache file (``None`` for ``world:``, which needs no cache)."""


def dataset_frames(root: str | Path) -> list[Path]:
    """Every ``frames/*.jpg`` of the dataset (or episode) folder ``root``, sorted."""
    root = Path(root)
    if (root / "frames").is_dir():
        return sorted((root / "frames").glob("*.jpg"))
    return sorted(root.glob("*/frames/*.jpg"))


def precompute_depth(
    root: str | Path,
    spec: str,
    *,
    cache_path: str | Path | None = None,
    advance: Callable[[int, int], None] | None = None,
) -> PrecomputeResult:
    """Run the estimator ``spec`` on every frame of ``root`` and keep the results cached.

    Args:
        root: a dataset folder (or one episode folder) with ``frames/*.jpg``.
        spec: the estimator (``hf:...``; ``world:`` only checks that every frame has its
            ground truth).
        cache_path: the perception cache (default: beside the response cache).
        advance: called with ``(done, total)`` after each frame (a progress bar).
    """
    frames = dataset_frames(root)
    if spec == "world:":
        spec = f"world:{root}"
    estimator = load_depth_estimator(spec, cache_path=cache_path)
    cached = isinstance(estimator, CachedDepthEstimator)
    cache = shared_perception_cache(cache_path) if cached else None
    before = cache.misses if cache else 0
    for i, frame in enumerate(frames):
        estimator.estimate(frame.read_bytes())
        if advance is not None:
            advance(i + 1, len(frames))
    computed = (cache.misses - before) if cache else len(frames)
    return PrecomputeResult(len(frames), computed, cache.path if cache else None)
