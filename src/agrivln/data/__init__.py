"""A2A episodes on disk: loading, validation, frames and statistics."""

from agrivln.data._episode import SCENES, Episode, FrameSource, LabelInterval, Observation

__all__ = ["SCENES", "Episode", "FrameSource", "LabelInterval", "Observation"]
