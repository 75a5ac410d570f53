"""Loading an A2A dataset folder, episode by episode, reporting what is wrong.

A bad episode is reported (every problem it has) and skipped; the rest of the dataset loads.
Rules decided here, beyond ``specs/a2a-protocol.md`` §1 (documented in docs/datasets.md):

- Episode folders are named ``<scene>_<number>``; the id is the scene, ``_`` and the number
  without leading zeros (``farm_012`` is read as ``farm_12``, with a warning). A folder
  whose name has no ``_<number>`` ending is an error when it holds an info.json or
  label.json, and ignored with a warning otherwise. A scene outside [`SCENES`][] is allowed
  (other datasets) with a warning.
- An episode without a label.json (a camera recording, an instruction given by hand) is
  *unlabelled*: a warning, not an error. It is not loaded as an episode (nothing can score it
  or say how long its decision loop runs) but listed in [`Dataset.unlabelled`][], so that
  ``data check`` accepts it and ``eval`` and ``rescore`` list it as skipped, unscored, until a
  label.json is added. Its info.json and frames are checked as usual.
- Two folders with the same id: the one whose name is exactly the id (else the first by
  name) is loaded, the other is an error and skipped.
- info.json's ``episode_id`` that names another episode is a warning: the folder name wins,
  as in the official evaluator, which only looks at folder names.
- Frames: a ``frames/`` folder wins over a video. Given a protocol preset (``config``, a
  [`DecisionLoop`][] such as ``agrivln.protocol.ProtocolConfig``), every time of its full
  decision loop must have a frame; without one, only that the episode has frames or a video
  is checked (this package knows nothing of the protocol's rules). Images are decoded only
  when ``check_images`` is set (``agrivln data check``); otherwise they are read when asked
  for.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from agrivln._bounded import read_bytes_bounded
from agrivln._limits import MAX_FRAME_BYTES
from agrivln._time import time_label
from agrivln.data._episode import SCENES, DecisionLoop, Episode, EpisodeFrames, t_stop_ms
from agrivln.data._frames import (
    DEFAULT_FRAME_SIZE,
    FolderFrames,
    VideoFrames,
    decode_check,
    find_video,
    frame_file_problem,
)
from agrivln.data._problems import DatasetError, DatasetProblem
from agrivln.data._validate import check_info, check_labels, episode_id_agrees, read_json

_FOLDER_NAME = re.compile(r"^(?P<scene>.+)_(?P<number>\d+)$")


def parse_episode_name(name: str) -> tuple[str, str, int] | None:
    """``"farm_012"`` -> ``("farm_12", "farm", 12)``; ``None`` when not ``<scene>_<number>``."""
    match = _FOLDER_NAME.match(name)
    if not match:
        return None
    scene = match.group("scene").lower()
    number = int(match.group("number"))
    return f"{scene}_{number}", scene, number


def _sort_key(episode_id: str) -> tuple[int, str, int]:
    parsed = parse_episode_name(episode_id)
    if parsed is None:
        return (len(SCENES) + 1, episode_id, 0)
    _, scene, number = parsed
    order = SCENES.index(scene) if scene in SCENES else len(SCENES)
    return (order, scene, number)


@dataclass
class Dataset:
    """A loaded dataset.

    Attributes:
        root: the dataset folder.
        episodes: the episodes that loaded, sorted by scene (in [`SCENES`][] order, other
            scenes after, by name) then number.
        problems: every error and warning found, in folder order.
        skipped: ids (or folder names) of the episodes that were skipped because of an error.
        unlabelled: ids of the episodes without a label.json (otherwise sound): not loaded,
            since nothing can score them until a label is added; each has a warning.
    """

    root: Path
    episodes: list[Episode] = field(default_factory=list)
    problems: list[DatasetProblem] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    unlabelled: list[str] = field(default_factory=list)

    @property
    def errors(self) -> list[DatasetProblem]:
        """The problems that made an episode be skipped."""
        return [p for p in self.problems if p.is_error]

    @property
    def warnings(self) -> list[DatasetProblem]:
        """The problems that did not stop an episode from loading."""
        return [p for p in self.problems if not p.is_error]

    def __len__(self) -> int:
        return len(self.episodes)

    def __iter__(self) -> Iterator[Episode]:
        return iter(self.episodes)

    def get(self, episode_id: str) -> Episode | None:
        """The episode with this id (leading zeros of the number ignored), or ``None``."""
        parsed = parse_episode_name(episode_id)
        wanted = parsed[0] if parsed else episode_id
        for episode in self.episodes:
            if episode.id == wanted:
                return episode
        return None

    def __getitem__(self, episode_id: str) -> Episode:
        episode = self.get(episode_id)
        if episode is None:
            raise KeyError(f"episode {episode_id!r} is not in the dataset {self.root}")
        return episode


def _frame_source(folder: Path, frame_size: tuple[int, int]) -> EpisodeFrames | None:
    frames_dir = folder / "frames"
    if frames_dir.is_dir():
        return FolderFrames(frames_dir)
    video = find_video(folder)
    if video is not None:
        return VideoFrames(video, frame_size)
    return None


def _datasets_inside(root: Path) -> list[Path]:
    """Sub-folders of ``root`` that hold episode folders (``root`` is one level too high)."""
    found = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        try:
            children = list(sub.iterdir())
        except OSError:
            continue
        if any(
            c.is_dir()
            and parse_episode_name(c.name) is not None
            and ((c / "info.json").exists() or (c / "label.json").exists())
            for c in children
        ):
            found.append(sub)
    return found


def _short_list(times: Sequence[int], limit: int = 6) -> str:
    shown = ", ".join(time_label(t) for t in times[:limit])
    return shown + (f" and {len(times) - limit} more" if len(times) > limit else "")


def _check_frames(
    episode_id: str,
    folder: Path,
    source: EpisodeFrames | None,
    needed: Sequence[int],
    config_name: str | None,
    check_images: bool,
) -> list[DatasetProblem]:
    problems: list[DatasetProblem] = []
    if source is None:
        problems.append(
            DatasetProblem(
                episode_id,
                folder / "frames",
                None,
                "has no frames/ folder and no video (.mp4, .avi or .mov)",
                "add the frames as frames/frame_S'D.jpg, or put the episode video in the folder",
            )
        )
        return problems
    if isinstance(source, VideoFrames):
        try:
            source.duration_ms  # noqa: B018 - reads the header; raises when unreadable
        except OSError as exc:
            problems.append(
                DatasetProblem(
                    episode_id,
                    source.path,
                    None,
                    f"cannot be read ({exc})",
                    "re-encode the video (H.264 .mp4 works), or add the frames as "
                    "frames/frame_S'D.jpg",
                )
            )
            return problems
    missing = [t for t in needed if not source.has(t)]
    if missing:
        assert config_name is not None  # times are needed only when a preset was given
        video = find_video(folder)
        if isinstance(source, FolderFrames):
            fix = (
                f"run `agrivln data frames {folder.parent}` to extract them from {video.name}"
                if video is not None
                else "add the missing frame files"
            )
            where, file = f"frame {time_label(missing[0])}", source.folder
            what = (
                f"frames {_short_list(missing)} are missing"
                if len(missing) > 1
                else f"frame {time_label(missing[0])} is missing"
            )
        else:
            assert isinstance(source, VideoFrames)
            fix = "use a longer recording, or add the frames as frames/frame_S'D.jpg"
            where, file = f"time {time_label(missing[0])}", source.path
            try:
                lasts = f"it lasts {source.duration_ms / 1000:.3f} s"
            except OSError as exc:
                lasts = str(exc)
            what = f"the video has no frames for {_short_list(missing)} ({lasts})"
        problems.append(
            DatasetProblem(
                episode_id,
                file,
                where,
                f"{what}; the decision loop of preset {config_name} asks for 0'0 to "
                f"{time_label(needed[-1])}",
                fix,
            )
        )
    missing_set = set(missing)
    if isinstance(source, FolderFrames):
        # From stat alone (a named pipe is never opened): each frame must be a regular file
        # of bounded size. One problem per episode, naming the first and the count.
        bad = []
        for t in needed:
            if t not in missing_set:
                reason = frame_file_problem(source.path(t))
                if reason is not None:
                    bad.append((t, reason))
        if bad:
            t, reason = bad[0]
            more = f" ({len(bad) - 1} more frame(s) like it)" if len(bad) > 1 else ""
            problems.append(
                DatasetProblem(
                    episode_id,
                    source.path(t),
                    f"frame {time_label(t)}",
                    f"{reason}{more}",
                    "replace it with a regular JPEG file of the camera image at that time",
                )
            )
            missing_set.update(t for t, _ in bad)
    if not check_images:
        return problems
    for t in needed:
        if t in missing_set:
            continue
        if isinstance(source, FolderFrames):
            path = source.path(t)
            try:
                reason = decode_check(read_bytes_bounded(path, MAX_FRAME_BYTES, what="frame"))
            except OSError as exc:
                reason = f"cannot be read ({exc.strerror or exc})"
            if reason is not None:
                problems.append(
                    DatasetProblem(
                        episode_id,
                        path,
                        f"frame {time_label(t)}",
                        f"cannot be decoded as an image ({reason})",
                        "replace it with a valid JPEG of the camera image at that time",
                    )
                )
        else:
            try:
                reason = decode_check(source.jpeg(t))
            except OSError as exc:
                reason = str(exc)
            if reason is not None:
                problems.append(
                    DatasetProblem(
                        episode_id,
                        getattr(source, "path", folder),
                        f"time {time_label(t)}",
                        f"the frame at {t / 1000:.1f} s cannot be decoded ({reason})",
                        "re-encode the video, or extract good frames into frames/",
                    )
                )
                break  # one broken video is one problem
    return problems


_UNLABELLED = "is missing: the episode is unlabelled and cannot be scored until one is added"
"""The warning of an episode without a label.json ([`Dataset.unlabelled`][])."""


def _unlabelled_problem(episode_id: str, label_path: Path) -> DatasetProblem:
    """The warning that ``label_path`` is missing, so the episode is unlabelled."""
    return DatasetProblem(
        episode_id,
        label_path,
        None,
        _UNLABELLED,
        "write its label.json (the expert's actions, spec §1) to score it; until then "
        "eval and rescore list it as skipped, unscored",
        "warning",
    )


class _Read(NamedTuple):
    """What reading one episode folder gave."""

    episode: Episode | None
    """The episode, or ``None`` when it has an error or is unlabelled."""
    problems: list[DatasetProblem]
    """Its errors and warnings."""
    unlabelled: bool
    """Whether it has no label.json and no error: [`Dataset.unlabelled`][]."""


def _read_episode(
    folder: Path,
    *,
    config: DecisionLoop | None,
    check_images: bool,
    require_frames: bool,
    frame_size: tuple[int, int],
) -> _Read:
    parsed = parse_episode_name(folder.name)
    problems: list[DatasetProblem] = []
    if parsed is None:
        problems.append(
            DatasetProblem(
                folder.name,
                folder,
                None,
                f"the folder name {folder.name!r} is not of the form <scene>_<number>",
                "rename the folder, for example to farm_12",
            )
        )
        return _Read(None, problems, False)
    episode_id, scene, number = parsed
    if episode_id != folder.name:
        problems.append(
            DatasetProblem(
                episode_id,
                folder,
                None,
                f"the folder {folder.name!r} is read as episode {episode_id}",
                f"rename it to {episode_id}",
                "warning",
            )
        )
    if scene not in SCENES:
        problems.append(
            DatasetProblem(
                episode_id,
                folder,
                None,
                f"scene {scene!r} is not an A2A scene ({', '.join(SCENES)})",
                "fine for another dataset; check the spelling for A2A",
                "warning",
            )
        )

    info_path, label_path = folder / "info.json", folder / "label.json"
    info_data, info_problems = read_json(info_path, episode_id)
    problems += info_problems
    info = None
    if not info_problems:
        info, more = check_info(info_data, info_path, episode_id)
        problems += more
        if info.episode_id is not None and not episode_id_agrees(
            info.episode_id, episode_id, number
        ):
            problems.append(
                DatasetProblem(
                    episode_id,
                    info_path,
                    "key 'episode_id'",
                    f"'episode_id' is {info.episode_id!r} but the folder is {folder.name!r}; "
                    "the folder name is used",
                    f"set 'episode_id' to {episode_id!r} or rename the folder",
                    "warning",
                )
            )
    labels = None
    unlabelled = not os.path.lexists(label_path)
    if unlabelled:
        problems.append(_unlabelled_problem(episode_id, label_path))
    else:
        label_data, label_problems = read_json(label_path, episode_id)
        problems += label_problems
        if not label_problems:
            labels, more = check_labels(label_data, label_path, episode_id)
            problems += more

    source = _frame_source(folder, frame_size)
    if (labels is not None or unlabelled) and require_frames:
        # Without a label the decision loop's length is unknown: only frames are checked for.
        needed = (
            list(config.decision_times_ms(t_stop_ms(labels)))
            if config is not None and labels is not None
            else []
        )
        problems += _check_frames(
            episode_id,
            folder,
            source,
            needed,
            config.name if config is not None else None,
            check_images,
        )

    if any(p.is_error for p in problems) or info is None or labels is None:
        return _Read(None, problems, unlabelled and not any(p.is_error for p in problems))
    assert info.instruction is not None
    episode = Episode(
        id=episode_id,
        scene=scene,
        instruction=info.instruction,
        labels=labels,
        length_m=info.length_m,
        subtask_quantity=info.subtask_quantity,
        extra=info.extra,
        path=folder,
        frames=source,
    )
    return _Read(episode, problems, False)


def load_episode(
    folder: str | Path,
    *,
    config: DecisionLoop | None = None,
    check_images: bool = False,
    require_frames: bool = True,
    frame_size: tuple[int, int] = DEFAULT_FRAME_SIZE,
) -> Episode:
    """Load one episode folder (``.../farm_12``).

    Args:
        folder: the episode folder.
        config: the protocol preset whose decision loop decides which frames are needed
            (an ``agrivln.protocol.ProtocolConfig``); ``None`` checks only that the
            episode has frames or a video.
        check_images: decode every needed frame (slow; ``agrivln data check`` does it).
        require_frames: check that frames exist for every time of the decision loop; off for
            re-scoring, which needs only the labels.
        frame_size: (width, height) of frames decoded from a video.

    Raises:
        DatasetError: when the episode has an error; ``.problems`` lists them all.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"episode folder {folder} does not exist or is not a folder")
    episode, problems, unlabelled = _read_episode(
        folder,
        config=config,
        check_images=check_images,
        require_frames=require_frames,
        frame_size=frame_size,
    )
    if episode is None:
        if unlabelled:
            raise DatasetError(
                f"episode {folder.name} is unlabelled (its label.json is missing): it cannot "
                "be scored until one is added",
                tuple(p for p in problems if p.message == _UNLABELLED),
            )
        errors = tuple(p for p in problems if p.is_error)
        lines = "\n".join(f"  {p}" for p in errors)
        raise DatasetError(f"episode {folder.name} cannot be loaded:\n{lines}", errors)
    return episode


def load_dataset(
    path: str | Path,
    *,
    scenes: Iterable[str] | None = None,
    episodes: Iterable[str] | None = None,
    config: DecisionLoop | None = None,
    strict: bool = False,
    check_images: bool = False,
    require_frames: bool = True,
    frame_size: tuple[int, int] = DEFAULT_FRAME_SIZE,
) -> Dataset:
    """Load an A2A-format dataset folder (one sub-folder per episode, spec §1).

    Args:
        path: the dataset folder.
        scenes: load only these scenes.
        episodes: load only these episode ids; an id not found is an error problem.
        config: the protocol preset whose decision loop decides which frames are needed
            (an ``agrivln.protocol.ProtocolConfig``); ``None`` checks only that the
            episode has frames or a video.
        strict: raise [`DatasetError`][] when any episode has an error, instead of
            skipping it.
        check_images: decode every needed frame (slow; ``agrivln data check`` does it).
        require_frames: check that frames exist for the decision loop (off for re-scoring).
        frame_size: (width, height) of frames decoded from a video.

    Returns:
        The [`Dataset`][]: loaded episodes, problems, skipped ids.

    Raises:
        DatasetError: when ``path`` is missing or not a folder, or ``strict`` and an episode
            has an error.
    """
    root = Path(path)
    if not root.exists():
        raise DatasetError(
            f"dataset folder {root} does not exist (pass the folder that holds farm_1/, ...)"
        )
    if not root.is_dir():
        raise DatasetError(f"dataset path {root} is not a folder")
    if (root / "label.json").exists() or (root / "info.json").exists():
        raise DatasetError(
            f"{root} is one episode folder, not a dataset: pass its parent folder {root.parent}"
        )
    dataset = Dataset(root=root)
    scene_filter = {s.lower() for s in scenes} if scenes is not None else None
    wanted: dict[str, str] | None = None
    if episodes is not None:
        wanted = {}
        for name in episodes:
            parsed = parse_episode_name(name)
            wanted[parsed[0] if parsed else name] = name

    # Which folder holds which id; duplicates are found before anything is read.
    holders: dict[str, list[Path]] = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        parsed = parse_episode_name(folder.name)
        if parsed is None:
            if (folder / "info.json").exists() or (folder / "label.json").exists():
                holders.setdefault(folder.name, []).append(folder)
            else:
                dataset.problems.append(
                    DatasetProblem(
                        None,
                        folder,
                        None,
                        f"folder {folder.name!r} is not an episode folder and is ignored",
                        "episode folders are named <scene>_<number> and hold info.json and label.json",
                        "warning",
                    )
                )
            continue
        holders.setdefault(parsed[0], []).append(folder)

    for episode_id in sorted(holders, key=_sort_key):
        folders = holders[episode_id]
        parsed = parse_episode_name(episode_id)
        scene = parsed[1] if parsed else None
        if scene_filter is not None and scene not in scene_filter:
            continue
        if wanted is not None and episode_id not in wanted:
            continue
        chosen = next((f for f in folders if f.name == episode_id), folders[0])
        for other in folders:
            if other is not chosen:
                dataset.problems.append(
                    DatasetProblem(
                        episode_id,
                        other,
                        None,
                        f"folders {chosen.name!r} and {other.name!r} both hold episode "
                        f"{episode_id}; only {chosen.name!r} is read, {other.name!r} is skipped",
                        "remove or renumber one of them",
                    )
                )
                dataset.skipped.append(other.name)
        episode, problems, unlabelled = _read_episode(
            chosen,
            config=config,
            check_images=check_images,
            require_frames=require_frames,
            frame_size=frame_size,
        )
        dataset.problems += problems
        if episode is not None:
            dataset.episodes.append(episode)
        elif unlabelled:
            dataset.unlabelled.append(episode_id)
        else:
            dataset.skipped.append(episode_id)

    if wanted is not None:
        for episode_id, name in wanted.items():
            if episode_id not in holders:
                dataset.problems.append(
                    DatasetProblem(
                        name,
                        None,
                        None,
                        f"episode {name} is not in the dataset {root}",
                        "check the id (folders are named <scene>_<number>)",
                    )
                )
                dataset.skipped.append(name)
    if not holders and not dataset.errors:
        # An error, not a warning: `data check` on the wrong folder must not pass.
        inner = _datasets_inside(root)
        fix = (
            f"pass {inner[0]} (it holds <scene>_<number> folders)"
            if inner
            else "pass the folder that holds the <scene>_<number> folders"
        )
        dataset.problems.append(DatasetProblem(None, root, None, "holds no episode folders", fix))
    if strict and dataset.errors:
        lines = "\n".join(f"  {p}" for p in dataset.errors)
        raise DatasetError(
            f"dataset {root} has {len(dataset.errors)} error(s):\n{lines}", tuple(dataset.errors)
        )
    return dataset


def check_dataset(path: str | Path, *, config: DecisionLoop) -> Dataset:
    """Load ``path`` with every check on for the preset ``config``; see [`load_dataset`][].

    Every frame the preset's decision loop needs must exist and is decoded (``agrivln data
    check --protocol``).
    """
    return load_dataset(path, config=config, check_images=True)


def dataset_fingerprint(dataset: Dataset | Sequence[Episode]) -> str:
    """A sha256 (hex) of the episodes' ids, instructions, labels and lengths (not frames).

    Two datasets with the same fingerprint score every run identically.
    """
    episodes = dataset.episodes if isinstance(dataset, Dataset) else list(dataset)
    payload = [
        {
            "id": e.id,
            "instruction": e.instruction,
            "labels": [[i.action.value, i.start_ms, i.end_ms] for i in e.labels],
            "length_m": e.length_m,
        }
        for e in sorted(episodes, key=lambda e: e.id)
    ]
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
