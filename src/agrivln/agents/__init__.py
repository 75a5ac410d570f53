"""Agents: AgriVLN (Subtask List + decision making), the paper's baselines, the registry."""

from agrivln.agents._base import Agent, Decision, SubtaskState

__all__ = ["Agent", "Decision", "SubtaskState"]
