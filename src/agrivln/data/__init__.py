"""A2A episodes on disk: loading, validation, frames and statistics.

``load_dataset(path)`` reads a dataset folder (``specs/a2a-protocol.md`` §1), reports every
problem of every episode (:class:`DatasetProblem`) and skips the bad ones; frames come lazily
from a ``frames/`` folder (:class:`FolderFrames`) or from the episode video
(:class:`VideoFrames`). ``dataset_stats`` gives the figures of the paper's dataset table.
"""

from agrivln.data._dataset import (
    Dataset,
    check_dataset,
    dataset_fingerprint,
    load_dataset,
    load_episode,
    parse_episode_name,
)
from agrivln.data._episode import (
    SCENES,
    DecisionLoop,
    Episode,
    EpisodeFrames,
    LabelInterval,
    Observation,
    t_stop_ms,
)
from agrivln.data._extract import ExtractResult, extract_frames
from agrivln.data._frames import (
    FolderFrames,
    VideoFrames,
    parse_size,
)
from agrivln.data._problems import DatasetError, DatasetProblem
from agrivln.data._stats import DatasetStats, dataset_stats

__all__ = [
    "SCENES",
    "Dataset",
    "DatasetError",
    "DatasetProblem",
    "DatasetStats",
    "DecisionLoop",
    "Episode",
    "EpisodeFrames",
    "ExtractResult",
    "FolderFrames",
    "LabelInterval",
    "Observation",
    "VideoFrames",
    "check_dataset",
    "dataset_fingerprint",
    "dataset_stats",
    "extract_frames",
    "load_dataset",
    "load_episode",
    "parse_episode_name",
    "parse_size",
    "t_stop_ms",
]
