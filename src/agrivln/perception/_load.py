"""Perception from a spec: ``world:``, ``world:DIR`` or ``hf:<hub id or folder>``."""

from __future__ import annotations

import threading
from pathlib import Path

from agrivln.perception._cache import CachedDepthEstimator, CachedSegmenter, PerceptionCache
from agrivln.perception._types import DepthEstimator, Segmenter

PREFIXES = ("world", "hf")
"""The spec prefixes perception knows."""

_memo: dict[tuple[str, str, str | None], object] = {}
_memo_lock = threading.Lock()
_caches: dict[Path, PerceptionCache] = {}


def _prefix(spec: str, what: str) -> str:
    prefix = spec.split(":", 1)[0] if ":" in spec else ""
    if prefix not in PREFIXES or (prefix == "hf" and not spec[3:].strip()):
        raise ValueError(
            f"{what} {spec!r}: expected world: (the synthetic world's ground truth), "
            "world:DIR, or hf:<model id or folder> (for example "
            "hf:depth-anything/Depth-Anything-V2-Small-hf or hf:facebook/sam2.1-hiera-small)"
        )
    return prefix


def shared_perception_cache(path: str | Path | None = None) -> PerceptionCache:
    """One :class:`PerceptionCache` per file in the process."""
    cache = PerceptionCache(path)
    with _memo_lock:
        return _caches.setdefault(cache.path.resolve(), cache)


def load_depth_estimator(
    spec: str, *, cache: bool = True, cache_path: str | Path | None = None
) -> DepthEstimator:
    """The depth estimator of ``spec`` (shared by the process; models load on first use).

    ``hf:`` estimators go through the per-frame cache unless ``cache`` is false; ``world:``
    needs none (it reads files).

    Raises:
        ValueError: for a spec of an unknown kind (the message shows the known ones).
    """
    prefix = _prefix(spec, "depth estimator")
    key = ("depth", spec, str(cache_path) if cache and prefix == "hf" else None)
    with _memo_lock:
        if key in _memo:
            return _memo[key]  # type: ignore[return-value]
    if prefix == "world":
        from agrivln.perception._world import WorldDepth

        made: DepthEstimator = WorldDepth(spec)
    else:
        from agrivln.perception._hf import HFDepthEstimator

        made = HFDepthEstimator(spec)
        if cache:
            made = CachedDepthEstimator(made, shared_perception_cache(cache_path))
    with _memo_lock:
        return _memo.setdefault(key, made)  # type: ignore[return-value]


def load_segmenter(
    spec: str, *, cache: bool = True, cache_path: str | Path | None = None
) -> Segmenter:
    """The segmenter of ``spec``, as :func:`load_depth_estimator` does it.

    Raises:
        ValueError: for a spec of an unknown kind.
    """
    prefix = _prefix(spec, "segmenter")
    key = ("segments", spec, str(cache_path) if cache and prefix == "hf" else None)
    with _memo_lock:
        if key in _memo:
            return _memo[key]  # type: ignore[return-value]
    if prefix == "world":
        from agrivln.perception._world import WorldSegmenter

        made: Segmenter = WorldSegmenter(spec)
    else:
        from agrivln.perception._hf import HFSegmenter

        made = HFSegmenter(spec)
        if cache:
            made = CachedSegmenter(made, shared_perception_cache(cache_path))
    with _memo_lock:
        return _memo.setdefault(key, made)  # type: ignore[return-value]
