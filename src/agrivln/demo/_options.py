"""The demo's settings, results and constants (the types every demo module shares)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from agrivln.agents import METHOD_TABLE
from agrivln.data import parse_size
from agrivln.options import (
    at_least_one,
    base_url_option,
    cache_path_option,
    concurrency_option,
    option,
    options_model,
    progress_option,
    request_timeout_option,
    server_urls,
    size_option,
    use_cache_option,
)
from agrivln.report import Tables

DEMO_CACHE_ENV = "AGRIVLN_DEMO_CACHE"
"""Environment variable: the folder holding cached demo datasets (one sub-folder per key)."""
DEMO_OLLAMA_ENV = "AGRIVLN_DEMO_OLLAMA"
"""Environment variable: the Ollama URL the demo probes (loopback only), or ``off``."""
OLLAMA_URL = "http://localhost:11434"
"""Where the demo looks for a local Ollama server."""
OPENAI_DEFAULT_SPEC = "openai:gpt-4.1-mini"
"""The model used for both roles when only ``OPENAI_API_KEY`` is set."""
MODEL_METHODS: tuple[str, ...] = tuple(
    m.name for m in METHOD_TABLE if m.demo and (m.needs_llm or m.needs_vlm)
)
"""The demo's agents that need a model, in the method table's order."""
OFFLINE_METHODS: tuple[str, ...] = tuple(
    m.name for m in METHOD_TABLE if m.demo and not (m.needs_llm or m.needs_vlm)
)
"""The demo's agents that run with no model (the random baseline, the compact policy ...)."""
BLIND_FIT_EPISODES = 60
"""Episodes of the labels-only dataset (seed + 1) on which the demo fits the blind timer."""
_MARKER = "agrivln-demo.json"
_PROBE_TIMEOUT_S = 0.3
_SUGGESTED_OLLAMA_MODEL = "qwen2.5vl:7b"
# Substrings of Ollama model names that take images, best first.
_VISION_NAMES = (
    "qwen2.5vl",
    "qwen2.5-vl",
    "qwen3-vl",
    "qwen2-vl",
    "llama3.2-vision",
    "llama4",
    "gemma3",
    "mistral-small3",
    "minicpm-v",
    "llava",
    "granite3.2-vision",
    "moondream",
    "bakllava",
    "vision",
    "-vl",
)
_VISION_FAMILIES = ("clip", "mllama", "qwen25vl", "qwen2vl")


class DemoError(RuntimeError):
    """The demo cannot go on (a ``--data`` folder that is not ours, bad options); says why."""


def _demo_agents() -> str:
    return ", ".join((*OFFLINE_METHODS, *MODEL_METHODS))


@options_model
class DemoOptions:
    """The settings of one ``agrivln demo`` invocation: one field per flag, each declared with
    its flag, help and check (the command line is derived from them); the concurrency, the
    progress bar and the cache and timeout settings are the shared declarations of
    ``agrivln.options``."""

    episodes: int = option(
        default=12,
        flag="--episodes",
        help="Episodes (round robin over six scenes).",
        check=at_least_one,
    )
    """Episodes of the synthetic dataset, round robin over the six scenes (``--episodes``)."""
    size: tuple[int, int] = size_option(
        default=(640, 360), help="Frame size WIDTHxHEIGHT.", rendered=True
    )
    """Frame ``(width, height)`` in pixels (``--size WxH``)."""
    seed: int = option(default=0, flag="--seed", help="Dataset and run seed.")
    """Dataset and run seed (``--seed``)."""
    out: Path = option(
        default=Path("agrivln-demo"),
        flag="--out",
        help="Output folder (runs, report, figures, site).",
    )
    """The output folder: run folders, report, figures, site (``--out``)."""
    data: Path | None = option(
        default=None,
        flag="--data",
        help="Dataset folder (default: a keyed folder in the user cache).",
    )
    """The dataset folder; ``None`` is a keyed folder of [`demo_cache_dir`][] (``--data``)."""
    vlm: str | None = option(
        default=None,
        flag="--vlm",
        help="Decision model, e.g. ollama:qwen2.5vl:7b (also the LLM if no --llm).",
    )
    """Decision model spec (``--vlm``); also the LLM when ``llm`` is not given."""
    llm: str | None = option(
        default=None, flag="--llm", help="Decomposition model (also the VLM if no --vlm)."
    )
    """Decomposition model spec (``--llm``); also the VLM when ``vlm`` is not given."""
    agents: tuple[str, ...] = option(
        default=(),
        flag="--agents",
        help=f"Only these agents (comma-separated): {_demo_agents()}.",
        form="many",
    )
    """Only these agents (``--agents``); empty: every agent that can run."""
    closed_loop: bool = option(
        default=True,
        flag="--no-closed-loop",
        help="Replay only (no closed-loop runs in the world).",
        form="switch_off",
    )
    """Also run every agent in closed loop (``--no-closed-loop`` turns it off)."""
    view: bool = option(
        default=True, flag="--no-view", help="No figures, no viewer site.", form="switch_off"
    )
    """Write the figures and the viewer site (``--no-view`` turns it off)."""
    concurrency: int = concurrency_option()
    """Episodes in flight at once per run (``--concurrency``)."""
    fresh: bool = option(default=False, flag="--fresh", help="Start every run over (no resume).")
    """Start every run folder over instead of resuming (``--fresh``)."""
    probe_ollama: bool = True
    """Look for a local Ollama server when no other model is given."""
    check_model: bool = True
    """Ask the model one tiny question first; skip the model agents if it cannot answer."""
    progress: bool = progress_option()
    """Progress bars on a terminal (``--no-progress`` turns them off)."""
    use_cache: bool = use_cache_option()
    """Use the model response cache (``--no-cache`` turns it off)."""
    cache_path: Path | None = cache_path_option()
    """Response-cache file (``--cache``); ``None`` is the models' default cache."""
    request_timeout_s: float | None = request_timeout_option()
    """Per-attempt model timeout (``--request-timeout``); the backend's default when None."""
    base_url: tuple[str, ...] = base_url_option(roles=("llm", "vlm"))
    """Model servers (``--base-url``, repeatable, ``ROLE=URL`` for one role), as
    ``agrivln eval``'s; they win over a probed Ollama's URL."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "base_url", server_urls(self.base_url))
        if isinstance(self.size, str):  # a library caller's "WxH"
            object.__setattr__(self, "size", parse_size(self.size))


@dataclass(frozen=True)
class ModelChoice:
    """The model the model agents use, and where it came from.

    Attributes:
        llm: decomposition model spec.
        vlm: decision model spec.
        source: ``flags``, ``OPENAI_API_KEY`` or ``ollama``.
        base_url: the ``--base-url`` values (``ROLE=URL`` or plain), or the URL of the Ollama
            found by the probe; empty: each prefix's own.
    """

    llm: str
    vlm: str
    source: str
    base_url: tuple[str, ...] = ()


@dataclass(frozen=True)
class SkippedAgent:
    """An agent the demo did not run, why, and the command lines that would run it."""

    method: str
    reason: str
    enable: tuple[str, ...]


@dataclass(frozen=True)
class DemoRun:
    """One evaluated (agent, mode) pair.

    Attributes:
        method: the agent.
        closed_loop: whether it ran in the world.
        path: its run folder.
        episodes: episodes finished (now and before).
        errors: episodes that ended with an error in this call.
        first_error: the first error text found in its results, if any.
        resumed: whether the folder held a run with the same settings before.
        wall_s: seconds this call spent on it.
    """

    method: str
    closed_loop: bool
    path: Path
    episodes: int
    errors: int
    first_error: str | None
    resumed: bool
    wall_s: float

    @property
    def mode(self) -> str:
        """``replay`` or ``closed-loop``."""
        return "closed-loop" if self.closed_loop else "replay"


@dataclass(frozen=True)
class DemoResult:
    """What [`run_demo`][] did and wrote.

    Attributes:
        dataset: the dataset folder.
        dataset_reused: whether it came from the cache (not generated now).
        model: the model of the model agents, or ``None``.
        runs: every run, replay ones first.
        skipped: agents not run, with the lines that enable them.
        tables: the report tables of every run ([`agrivln.report.build_tables`][]).
        replay_tables: the tables of the replay runs only.
        report_md: ``report.md``; report_json: ``report.json``.
        site_index: the viewer's ``index.html`` (``None`` without the view).
        figures: figure files written.
        notes: anything that went wrong on the way but did not stop the demo.
        interrupted: a signal stopped a run (finished episodes are kept).
        wall_s: seconds of the whole call.
    """

    dataset: Path
    dataset_reused: bool
    model: ModelChoice | None
    runs: tuple[DemoRun, ...]
    skipped: tuple[SkippedAgent, ...]
    tables: Tables | None
    replay_tables: Tables | None
    report_md: Path | None
    report_json: Path | None
    site_index: Path | None
    figures: tuple[Path, ...] = ()
    notes: tuple[str, ...] = ()
    interrupted: bool = False
    wall_s: float = 0.0
