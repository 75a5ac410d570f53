"""agrivln: vision-and-language navigation for agricultural robots.

The A2A benchmark (episodes on disk, the official replay protocol), the AgriVLN agent and the
baselines of its paper, chat-model backends, evaluation at scale, a procedural MuJoCo world,
and reports a person would rather look at than read.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
