"""Perception from a spec: ``world:``, ``world:DIR`` or ``hf:<hub id or folder>``."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from agrivln.perception._cache import CachedDepthEstimator, CachedSegmenter, PerceptionCache
from agrivln.perception._types import DepthEstimator, Segmenter

PREFIXES = ("world", "hf")
"""The spec prefixes perception knows."""

_T = TypeVar("_T")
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
    """One [`PerceptionCache`][] per file in the process."""
    cache = PerceptionCache(path)
    with _memo_lock:
        return _caches.setdefault(cache.path.resolve(), cache)


def _memoised(key: tuple[str, str, str | None], make: Callable[[], _T]) -> _T:
    """The object of ``key`` made once per process (a race keeps the first one stored)."""
    with _memo_lock:
        if key in _memo:
            return _memo[key]  # type: ignore[return-value]
    made = make()
    with _memo_lock:
        return _memo.setdefault(key, made)  # type: ignore[return-value]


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

    def make() -> DepthEstimator:
        if prefix == "world":
            from agrivln.perception._world import WorldDepth

            return WorldDepth(spec)
        from agrivln.perception._hf import HFDepthEstimator

        made = HFDepthEstimator(spec)
        return CachedDepthEstimator(made, shared_perception_cache(cache_path)) if cache else made

    return _memoised(("depth", spec, str(cache_path) if cache and prefix == "hf" else None), make)


def load_segmenter(
    spec: str, *, cache: bool = True, cache_path: str | Path | None = None
) -> Segmenter:
    """The segmenter of ``spec``, as [`load_depth_estimator`][] does it.

    Raises:
        ValueError: for a spec of an unknown kind.
    """
    prefix = _prefix(spec, "segmenter")

    def make() -> Segmenter:
        if prefix == "world":
            from agrivln.perception._world import WorldSegmenter

            return WorldSegmenter(spec)
        from agrivln.perception._hf import HFSegmenter

        made = HFSegmenter(spec)
        return CachedSegmenter(made, shared_perception_cache(cache_path)) if cache else made

    return _memoised(
        ("segments", spec, str(cache_path) if cache and prefix == "hf" else None), make
    )
