"""The demo dataset: generated once into a keyed cache folder, checked, then reused."""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TextIO, TypeVar

from agrivln._text import error_sentence
from agrivln.demo._options import _MARKER, DEMO_CACHE_ENV, DemoError


def demo_cache_dir() -> Path:
    """Where cached demo datasets live: ``$AGRIVLN_DEMO_CACHE`` or ``<user cache>/agrivln/demo``."""
    env = os.environ.get(DEMO_CACHE_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("agrivln")) / "demo"


def dataset_key(seed: int, size: tuple[int, int], episodes: int) -> str:
    """The cache folder name of a demo dataset: generator version, seed, size and count."""
    from agrivln.world import GENERATOR_VERSION

    width, height = size
    return f"world-{GENERATOR_VERSION}-seed{seed}-{width}x{height}-{episodes}ep"


def fit_dataset_dir(seed: int, episodes: int) -> Path:
    """Where the labels-only dataset (seed ``seed + 1``) that the demo of seed ``seed`` fits
    the blind timer on is kept: ``blind-fit-world-<generator version>/seed<S+1>-<N>ep`` of
    the demo cache (the folder's own name is what the tables show: ``k=8 (fit on
    seed1-60ep)``)."""
    from agrivln.world import GENERATOR_VERSION

    folder = f"seed{int(seed) + 1}-{episodes}ep"
    return demo_cache_dir() / f"blind-fit-world-{GENERATOR_VERSION}" / folder


def blind_fit_cache_dir() -> Path:
    """Where the demo keeps its blind fits (`agrivln.agents.fit_blind_steps`'s ``cache``),
    beside its datasets."""
    return demo_cache_dir() / "blind-fits"


def layout_digest(seed: int, episodes: int) -> str:
    """A SHA-256 of the scenes the installed generator builds for a demo dataset.

    The JSON files do not show every change of a scene (a house added behind a fence changes
    the frames only), so the marker keeps this digest of every primitive, the look and the
    terrain grid: a cache made by another build of the same generator version is regenerated.
    """
    import hashlib

    from agrivln.world import plan_dataset

    digest = hashlib.sha256()
    for plan in plan_dataset(episodes, seed=seed):
        layout = plan.layout
        digest.update(repr((plan.episode_id, layout.prims, layout.look)).encode("utf-8"))
        if layout.terrain is not None:
            digest.update(layout.terrain.grid().tobytes())
    return digest.hexdigest()


def _marker(seed: int, size: tuple[int, int], episodes: int) -> dict[str, Any]:
    from agrivln.world import GENERATOR_NAME, GENERATOR_VERSION, episode_names

    return {
        "generator": {"name": GENERATOR_NAME, "version": GENERATOR_VERSION},
        "seed": int(seed),
        "size": [int(size[0]), int(size[1])],
        "episodes": [f"{s}_{n}" for s, n in episode_names(episodes)],
        "layouts": layout_digest(seed, episodes),
    }


def _dataset_problem(path: Path, expected: Mapping[str, Any]) -> str | None:
    """Why ``path`` is not a complete demo dataset for ``expected`` (``None``: it is)."""
    import io

    from PIL import Image

    from agrivln.data import load_dataset
    from agrivln.protocol import ProtocolConfig

    try:
        marker = json.loads((path / _MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return f"no readable {_MARKER}"
    if marker != expected:
        return f"{_MARKER} describes another dataset"
    try:
        dataset = load_dataset(path, config=ProtocolConfig())
    except Exception as exc:  # any failure to load means: generate again
        return f"does not load ({error_sentence(exc)})"
    loaded = sorted(e.id for e in dataset.episodes)
    if dataset.errors or loaded != sorted(expected["episodes"]):
        missing = sorted(set(expected["episodes"]) - set(loaded))
        return f"incomplete ({len(loaded)} episode(s) load; missing {', '.join(missing) or '-'})"
    # The JSON files are a pure function of the seed: a generator changed since (even without
    # a version bump) plans other episodes, and the frames on disk would not match them.
    from agrivln.world import plan_dataset

    for plan in plan_dataset(len(expected["episodes"]), seed=expected["seed"]):
        folder = path / plan.episode_id
        try:
            same = (folder / "info.json").read_text(encoding="utf-8") == plan.info_json() and (
                folder / "label.json"
            ).read_text(encoding="utf-8") == plan.label_json()
        except OSError:
            same = False
        if not same:
            return f"{plan.episode_id} differs from what this generator writes"
    frames = dataset.episodes[0].frames
    if frames is None:
        return "first episode has no frames"
    try:
        with Image.open(io.BytesIO(frames.jpeg(0))) as image:
            if list(image.size) != list(expected["size"]):
                return f"frames are {image.size[0]}x{image.size[1]}"
    except Exception as exc:
        return f"first frame unreadable ({error_sentence(exc)})"
    return None


R = TypeVar("R")


def _build_in_place(
    path: Path, marker: Mapping[str, Any], make: Callable[[Path], R], good: Callable[[], bool]
) -> R:
    """Make a dataset in a hidden sibling folder, write its marker, and rename it into place,
    so an interrupted generation never leaves half a dataset; when another demo finished the
    same dataset first, its one is used if ``good()`` says it is."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.parent / f".{path.name}.partial-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    try:
        result = make(partial)
        (partial / _MARKER).write_text(json.dumps(marker, indent=2) + "\n", encoding="utf-8")
        if path.exists():
            shutil.rmtree(path)
        try:
            os.replace(partial, path)
        except OSError:
            if not good():
                raise
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    return result


def ensure_fit_dataset(path: Path, seed: int, episodes: int, *, log: TextIO | None = None) -> Path:
    """The labels-only dataset (``info.json`` and ``label.json``, no frames) of seed
    ``seed + 1`` on which the demo fits the blind timer (a seed the demo does not evaluate
    on), at ``path``. Its marker (generator, seed, ids) says what it holds; written again when
    the marker or an episode's files are missing or describe another dataset."""
    from agrivln.world import GENERATOR_NAME, GENERATOR_VERSION, episode_names, generate_dataset

    log = log or sys.stderr
    fit_seed = int(seed) + 1
    ids = [f"{s}_{n}" for s, n in episode_names(episodes)]
    expected = {
        "generator": {"name": GENERATOR_NAME, "version": GENERATOR_VERSION},
        "seed": fit_seed,
        "episodes": ids,
        "labels_only": True,
    }

    def complete() -> bool:
        try:
            marker = json.loads((path / _MARKER).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        return marker == expected and all(
            (path / e / name).is_file()
            for e in ids
            for name in ("info.json", "label.json")
        )

    if complete():
        return path
    print(
        f"dataset: writing the labels of {episodes} episodes (seed {fit_seed}) to fit blind",
        file=log,
    )
    _build_in_place(
        path,
        expected,
        lambda partial: generate_dataset(
            partial, episodes, seed=fit_seed, workers=1, progress=False, frames=False
        ),
        complete,
    )
    return path


def ensure_dataset(
    episodes: int,
    size: tuple[int, int],
    seed: int,
    *,
    data: Path | None = None,
    progress: bool = False,
    log: TextIO | None = None,
) -> tuple[Path, bool]:
    """The demo dataset's folder, generated unless a complete one is already there.

    The dataset is checked with [`agrivln.data.load_dataset`][] (every frame of the default
    preset's decision loop) and a marker file
    (``agrivln-demo.json``: generator, seed, size, episode ids); a broken or incomplete one is
    generated again. Generation writes into a sibling temporary folder that is renamed into
    place, so an interrupted run never leaves a half dataset behind.

    Args:
        episodes: how many episodes.
        size: frame ``(width, height)``.
        seed: dataset seed.
        data: the folder to use; ``None`` is ``demo_cache_dir() / dataset_key(...)``.
        progress: show the world's progress bar.
        log: where to say what happens (stderr by default).

    Returns:
        ``(folder, reused)``.

    Raises:
        DemoError: ``data`` holds files that are not a demo dataset.
    """
    from agrivln.world import generate_dataset

    log = log or sys.stderr
    path = Path(data) if data is not None else demo_cache_dir() / dataset_key(seed, size, episodes)
    expected = _marker(seed, size, episodes)
    problem = _dataset_problem(path, expected) if path.exists() else "not generated yet"
    if problem is None:
        print(f"dataset: reusing {path} ({episodes} episodes, {size[0]}x{size[1]})", file=log)
        return path, True
    if path.exists() and any(path.iterdir()) and not (path / _MARKER).exists():
        raise DemoError(
            f"--data {path}: the folder holds files but no {_MARKER}, so it is not a demo "
            "dataset; give an empty or new folder (or leave --data out to use the cache)"
        )
    print(
        f"dataset: generating {episodes} episodes at {size[0]}x{size[1]} into {path} ({problem})",
        file=log,
    )
    result = _build_in_place(
        path,
        expected,
        lambda partial: generate_dataset(
            partial, episodes, seed=seed, size=size, progress=progress
        ),
        lambda: _dataset_problem(path, expected) is None,
    )
    print(f"dataset: {result.frames} frames in {result.seconds:.1f} s", file=log)
    return path, False
