"""The whole pipeline on this machine in one call: ``agrivln demo`` as a library function.

:func:`run_demo` generates (once, then from a cache) a small synthetic A2A dataset in the
MuJoCo world, evaluates every agent that can run here in replay (the A2A protocol) and in
closed loop, and writes a report folder (tables, figures, the static viewer site)::

    from agrivln.demo import DemoOptions, run_demo

    result = run_demo(DemoOptions(episodes=6, size=(160, 90), out=Path("demo-out")))
    result.tables.get("comparison"), result.report_md, result.site_index, result.skipped

The ``random`` baseline always runs (no model). The model agents (``agrivln``, ``vlm``,
``sia``, ``dillm``) run when a model is reachable, found in this order: ``--vlm``/``--llm``;
``OPENAI_API_KEY`` (then ``openai:gpt-4.1-mini``); a local Ollama server with a vision model
(probed at ``http://localhost:11434`` with a 0.3 s timeout). Nothing else is contacted.

Layout of the output folder (default ``./agrivln-demo``)::

    runs/<method>-replay/        one run folder per agent and mode (see docs/HELPERS.md)
    runs/<method>-closed-loop/
    report.md, report.json       the paper-style tables of every run
    figures/                     dataset distributions, SR/NE by scene, qualitative strips
    site/index.html              the static viewer

A second call with the same settings resumes each run folder (finished episodes are kept,
errored ones retried); a run folder made with other settings is moved to
``<name>.previous/`` and started afresh; ``fresh=True`` starts every run over.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO
from urllib.parse import urlparse

from agrivln.report import Tables

__all__ = [
    "DEMO_CACHE_ENV",
    "DEMO_OLLAMA_ENV",
    "MODEL_METHODS",
    "OLLAMA_URL",
    "DemoError",
    "DemoOptions",
    "DemoResult",
    "DemoRun",
    "ModelChoice",
    "SkippedAgent",
    "check_model",
    "choose_model",
    "dataset_key",
    "demo_cache_dir",
    "ensure_dataset",
    "pick_vision_model",
    "probe_ollama",
    "run_demo",
]

DEMO_CACHE_ENV = "AGRIVLN_DEMO_CACHE"
"""Environment variable: the folder holding cached demo datasets (one sub-folder per key)."""
DEMO_OLLAMA_ENV = "AGRIVLN_DEMO_OLLAMA"
"""Environment variable: the Ollama URL the demo probes (loopback only), or ``off``."""
OLLAMA_URL = "http://localhost:11434"
"""Where the demo looks for a local Ollama server."""
OPENAI_DEFAULT_SPEC = "openai:gpt-4.1-mini"
"""The model used for both roles when only ``OPENAI_API_KEY`` is set."""
MODEL_METHODS: tuple[str, ...] = ("agrivln", "vlm", "sia", "dillm")
"""The agents that need a model, in the paper's order."""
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


@dataclass(frozen=True)
class DemoOptions:
    """The settings of one ``agrivln demo`` invocation (one field per flag)."""

    episodes: int = 12
    """Episodes of the synthetic dataset, round robin over the six scenes (``--episodes``)."""
    size: tuple[int, int] = (640, 360)
    """Frame ``(width, height)`` in pixels (``--size WxH``)."""
    seed: int = 0
    """Dataset and run seed (``--seed``)."""
    out: Path = Path("agrivln-demo")
    """The output folder: run folders, report, figures, site (``--out``)."""
    data: Path | None = None
    """The dataset folder; ``None`` is a keyed folder of :func:`demo_cache_dir` (``--data``)."""
    vlm: str | None = None
    """Decision model spec (``--vlm``); also the LLM when ``llm`` is not given."""
    llm: str | None = None
    """Decomposition model spec (``--llm``); also the VLM when ``vlm`` is not given."""
    agents: tuple[str, ...] = ()
    """Only these agents (``--agents``); empty: every agent that can run."""
    closed_loop: bool = True
    """Also run every agent in closed loop (``--no-closed-loop`` turns it off)."""
    view: bool = True
    """Write the figures and the viewer site (``--no-view`` turns it off)."""
    concurrency: int = 8
    """Episodes in flight at once per run (``--concurrency``)."""
    fresh: bool = False
    """Start every run folder over instead of resuming (``--fresh``)."""
    probe_ollama: bool = True
    """Look for a local Ollama server when no other model is given."""
    check_model: bool = True
    """Ask the model one tiny question first; skip the model agents if it cannot answer."""
    progress: bool = True
    """Progress bars on a terminal (``--no-progress`` turns them off)."""


@dataclass(frozen=True)
class ModelChoice:
    """The model the model agents use, and where it came from.

    Attributes:
        llm: decomposition model spec.
        vlm: decision model spec.
        source: ``flags``, ``OPENAI_API_KEY`` or ``ollama``.
        base_url: server URL for both (set for Ollama found by the probe), else ``None``.
    """

    llm: str
    vlm: str
    source: str
    base_url: str | None = None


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
    """What :func:`run_demo` did and wrote.

    Attributes:
        dataset: the dataset folder.
        dataset_reused: whether it came from the cache (not generated now).
        model: the model of the model agents, or ``None``.
        runs: every run, replay ones first.
        skipped: agents not run, with the lines that enable them.
        tables: the report tables of every run (:func:`agrivln.report.build_tables`).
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


# ----------------------------------------------------------------------------- dataset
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


def _marker(seed: int, size: tuple[int, int], episodes: int) -> dict[str, Any]:
    from agrivln.world import GENERATOR_NAME, GENERATOR_VERSION, episode_names

    return {
        "generator": {"name": GENERATOR_NAME, "version": GENERATOR_VERSION},
        "seed": int(seed),
        "size": [int(size[0]), int(size[1])],
        "episodes": [f"{s}_{n}" for s, n in episode_names(episodes)],
    }


def _dataset_problem(path: Path, expected: Mapping[str, Any]) -> str | None:
    """Why ``path`` is not a complete demo dataset for ``expected`` (``None``: it is)."""
    import io

    from PIL import Image

    from agrivln.data import load_dataset

    try:
        marker = json.loads((path / _MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return f"no readable {_MARKER}"
    if marker != expected:
        return f"{_MARKER} describes another dataset"
    try:
        dataset = load_dataset(path)
    except Exception as exc:  # any failure to load means: generate again
        return f"does not load ({exc})"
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
    try:
        with Image.open(io.BytesIO(dataset.episodes[0].frames.jpeg(0))) as image:
            if list(image.size) != list(expected["size"]):
                return f"frames are {image.size[0]}x{image.size[1]}"
    except Exception as exc:
        return f"first frame unreadable ({exc})"
    return None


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

    The dataset is checked with :func:`agrivln.data.load_dataset` and a marker file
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
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.parent / f".{path.name}.partial-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    try:
        result = generate_dataset(partial, episodes, seed=seed, size=size, progress=progress)
        (partial / _MARKER).write_text(json.dumps(expected, indent=2) + "\n", encoding="utf-8")
        if path.exists():
            shutil.rmtree(path)
        try:
            os.replace(partial, path)
        except OSError:
            # Another demo finished the same dataset first: use it if it is good.
            if _dataset_problem(path, expected) is not None:
                raise
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    print(f"dataset: {result.frames} frames in {result.seconds:.1f} s", file=log)
    return path, False


# ----------------------------------------------------------------------------- models
def _loopback(url: str) -> bool:
    host = (urlparse(url if "://" in url else f"http://{url}").hostname or "").lower()
    return host in ("localhost", "::1") or host.startswith("127.")


def probe_ollama(url: str = OLLAMA_URL, timeout_s: float = _PROBE_TIMEOUT_S) -> list[dict] | None:
    """The models of an Ollama server (its ``/api/tags``), or ``None`` when none answers.

    Only loopback addresses are probed (anything else gives ``None`` without a request).
    """
    if not _loopback(url):
        return None
    root = (url if "://" in url else f"http://{url}").rstrip("/")
    try:
        with urllib.request.urlopen(f"{root}/api/tags", timeout=timeout_s) as response:
            data = json.loads(response.read(1_000_000).decode("utf-8", "replace"))
    except (OSError, ValueError, urllib.error.URLError):
        return None
    models = data.get("models") if isinstance(data, dict) else None
    if not isinstance(models, list):
        return None
    return [m for m in models if isinstance(m, dict) and isinstance(m.get("name"), str)]


def pick_vision_model(models: Sequence[Mapping[str, Any]]) -> str | None:
    """The best vision model among Ollama's ``/api/tags`` entries, or ``None``.

    A model counts as a vision model when its family list names a vision encoder (``clip``,
    ``mllama``, ...) or its name contains a known vision model's name; names earlier in the
    list of known names win, then the order the server listed them.
    """

    def rank(model: Mapping[str, Any]) -> int | None:
        name = str(model.get("name", "")).lower()
        if name.startswith("gemma3:") and ("1b" in name or "270m" in name):
            return None  # the smallest Gemma 3 models read text only
        for index, pattern in enumerate(_VISION_NAMES):
            if pattern in name:
                return index
        details = model.get("details") or {}
        families = [str(f).lower() for f in (details.get("families") or [])]
        if any(f in _VISION_FAMILIES for f in families):
            return len(_VISION_NAMES)
        return None

    ranked = [(r, i, m) for i, m in enumerate(models) if (r := rank(m)) is not None]
    if not ranked:
        return None
    return str(min(ranked, key=lambda item: (item[0], item[1]))[2]["name"])


def _ollama_url(options: DemoOptions) -> str | None:
    if not options.probe_ollama:
        return None
    env = os.environ.get(DEMO_OLLAMA_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "no", "false") else env.strip()
    return OLLAMA_URL


def choose_model(options: DemoOptions) -> tuple[ModelChoice | None, str]:
    """The model of the model agents, and a sentence saying how it was found (or not)."""
    if options.vlm or options.llm:
        vlm = options.vlm or options.llm
        llm = options.llm or options.vlm
        assert vlm is not None and llm is not None
        return ModelChoice(llm, vlm, "flags"), f"models from the flags: llm {llm}, vlm {vlm}"
    if os.environ.get("OPENAI_API_KEY"):
        spec = OPENAI_DEFAULT_SPEC
        return ModelChoice(spec, spec, "OPENAI_API_KEY"), f"OPENAI_API_KEY is set: using {spec}"
    url = _ollama_url(options)
    if url is None:
        return None, "no --vlm/--llm, OPENAI_API_KEY is not set, Ollama probe off"
    models = probe_ollama(url)
    if models is None:
        return None, f"no --vlm/--llm, OPENAI_API_KEY is not set, no Ollama server at {url}"
    name = pick_vision_model(models)
    if name is None:
        return None, f"Ollama at {url} has no vision model (ollama pull {_SUGGESTED_OLLAMA_MODEL})"
    spec = f"ollama:{name}"
    return ModelChoice(spec, spec, "ollama", base_url=url), f"Ollama at {url}: using {spec}"


def check_model(model: ModelChoice, timeout_s: float = 120.0) -> str | None:
    """Ask each model of ``model`` one tiny question; the error text, or ``None`` when it answers.

    A model that cannot answer would make every episode of every model agent fail after its
    retries; the demo skips those agents instead. In-process ``hf:`` models are not asked
    (loading one twice costs more than it tells).

    Raises:
        agrivln.models.ModelConfigError: a spec that cannot be used (unknown prefix, no key).
    """
    import asyncio

    from agrivln.models import GenerationConfig, Message, ModelError, ModelSettings, load_model

    settings = ModelSettings(
        base_url=model.base_url,
        use_cache=False,
        max_retries=1,
        request_timeout_s=timeout_s,
        total_timeout_s=2 * timeout_s + 5,
    )
    for spec in dict.fromkeys((model.llm, model.vlm)):
        if spec.startswith("hf:"):
            continue
        chat_model = load_model(spec, settings)

        async def ask(chat_model=chat_model) -> None:
            try:
                await chat_model.chat(
                    [Message("user", "Reply with the single word OK.")],
                    config=GenerationConfig(temperature=0.0, max_tokens=8),
                )
            finally:
                close = getattr(chat_model, "aclose", None)
                if close is not None:
                    await close()

        try:
            asyncio.run(ask())
        except ModelError as exc:
            return f"{spec} did not answer: {exc}"
    return None


def _enable_lines(reason: str) -> tuple[str, ...]:
    if " did not answer: " in reason:
        spec = reason.split(" ", 1)[0]
        return (f"agrivln models check {spec} --image", "OPENAI_API_KEY=sk-... agrivln demo")
    if "has no vision model" in reason:
        return (
            f"ollama pull {_SUGGESTED_OLLAMA_MODEL} && agrivln demo",
            "OPENAI_API_KEY=sk-... agrivln demo",
        )
    return (
        "OPENAI_API_KEY=sk-... agrivln demo",
        f"agrivln demo --vlm ollama:{_SUGGESTED_OLLAMA_MODEL} --llm ollama:{_SUGGESTED_OLLAMA_MODEL}",
        "OPENAI_BASE_URL=http://localhost:8000/v1 agrivln demo --vlm openai:<model>",
    )


def _split_agents(values: Sequence[str]) -> list[str]:
    return [a.strip().lower() for value in values for a in value.split(",") if a.strip()]


def _plan_agents(
    options: DemoOptions, model: ModelChoice | None, reason: str
) -> tuple[list[str], list[SkippedAgent]]:
    from agrivln.agents import METHODS

    wanted = _split_agents(options.agents)
    unknown = [a for a in wanted if a not in METHODS]
    if unknown:
        raise DemoError(
            f"--agents {', '.join(unknown)}: unknown; choose among {', '.join(METHODS)}"
        )
    chosen = wanted or ["random", *MODEL_METHODS]
    run, skipped = [], []
    for method in ("random", *MODEL_METHODS):
        if method not in chosen:
            continue
        if method != "random" and model is None:
            skipped.append(SkippedAgent(method, f"needs a model: {reason}", _enable_lines(reason)))
        else:
            run.append(method)
    return run, skipped


# ----------------------------------------------------------------------------- runs
def _first_error(run_dir: Path) -> str | None:
    try:
        lines = (run_dir / "results.jsonl").read_text(encoding="utf-8").splitlines()
    except OSError:
        return None
    for line in lines:
        try:
            error = json.loads(line).get("error")
        except (ValueError, AttributeError):
            continue
        if error:
            return str(error)
    return None


def _set_aside(run_dir: Path, why: str, log: TextIO) -> None:
    previous = run_dir.with_name(run_dir.name + ".previous")
    shutil.rmtree(previous, ignore_errors=True)
    os.replace(run_dir, previous)
    print(f"{run_dir}: made with other settings ({why}); moved to {previous.name}/", file=log)


def _evaluate(
    options: DemoOptions,
    dataset: Path,
    method: str,
    closed_loop: bool,
    model: ModelChoice | None,
    log: TextIO,
) -> tuple[DemoRun, bool]:
    """Run (or resume) one agent in one mode; returns the run and whether it was interrupted."""
    from agrivln.evaluation import EvalOptions, RunStoreError, run_eval

    name = f"{method}-{'closed-loop' if closed_loop else 'replay'}"
    run_dir = Path(options.out) / "runs" / name
    if options.fresh and run_dir.exists():
        shutil.rmtree(run_dir)
    needs_model = method != "random"
    eval_options = EvalOptions(
        dataset=dataset,
        method=method,
        out=run_dir,
        llm=model.llm if needs_model and model else None,
        vlm=model.vlm if needs_model and model else None,
        concurrency=options.concurrency,
        seed=options.seed,
        base_url=model.base_url if needs_model and model else None,
        closed_loop=closed_loop,
        progress=options.progress,
    )
    resumed = (run_dir / "manifest.json").exists()
    print(f"run: {method} ({'closed loop' if closed_loop else 'replay'}) -> {run_dir}", file=log)
    try:
        summary = run_eval(eval_options, log=log)
    except RunStoreError as exc:  # a mismatch or an unreadable old folder: start afresh
        _set_aside(run_dir, str(exc).splitlines()[0][:200], log)
        resumed = False
        summary = run_eval(eval_options, log=log)
    run = DemoRun(
        method=method,
        closed_loop=closed_loop,
        path=run_dir,
        episodes=summary.already_finished + summary.finished,
        errors=summary.errors,
        first_error=_first_error(run_dir) if summary.errors else None,
        resumed=resumed,
        wall_s=summary.wall_s,
    )
    return run, summary.interrupted


# ----------------------------------------------------------------------------- report
def _header(result_dataset: Path, runs: Sequence[DemoRun], skipped: Sequence[SkippedAgent]) -> str:
    lines = [
        "# agrivln demo",
        "",
        f"Dataset: `{result_dataset}` (synthetic, agrivln.world). Runs: "
        + ", ".join(f"`{r.path.name}`" for r in runs)
        + ".",
    ]
    if skipped:
        lines.append("Skipped (no usable model): " + ", ".join(s.method for s in skipped) + ".")
    return "\n".join(lines) + "\n\n"


def _write_report(
    out: Path,
    dataset: Path,
    runs: Sequence[DemoRun],
    skipped: Sequence[SkippedAgent],
    model: ModelChoice | None,
) -> tuple[Tables, Tables | None, Path, Path]:
    from agrivln.report import build_tables, load_run, render_markdown, tables_to_dict

    loaded = [load_run(r.path) for r in runs]
    tables = build_tables(loaded)
    replay = [run for run, demo in zip(loaded, runs, strict=True) if not demo.closed_loop]
    replay_tables = build_tables(replay) if replay else None
    report_md = out / "report.md"
    report_md.write_text(
        _header(dataset, runs, skipped) + render_markdown(tables), encoding="utf-8"
    )
    data = tables_to_dict(tables)
    data["demo"] = {
        "dataset": str(dataset),
        "model": None
        if model is None
        else {"llm": model.llm, "vlm": model.vlm, "source": model.source},
        "runs": [
            {"method": r.method, "mode": r.mode, "path": str(r.path), "errors": r.errors}
            for r in runs
        ],
        "skipped": [
            {"method": s.method, "reason": s.reason, "enable": list(s.enable)} for s in skipped
        ],
    }
    report_json = out / "report.json"
    report_json.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return tables, replay_tables, report_md, report_json


def _write_view(
    out: Path, dataset: Path, runs: Sequence[DemoRun], notes: list[str]
) -> tuple[Path | None, tuple[Path, ...]]:
    """Figures and the site; a failure there is a note, never the end of the demo."""
    from agrivln.report import render_site, write_dataset_figures, write_run_figures

    figures: list[Path] = []
    dirs = [r.path for r in runs]
    try:
        from agrivln.data import load_dataset

        figures += write_dataset_figures(load_dataset(dataset), out / "figures")
        figures += write_run_figures(dirs, out / "figures")
    except Exception as exc:
        notes.append(f"figures not written: {type(exc).__name__}: {exc}")
    try:
        site = render_site(dirs, out / "site")
    except Exception as exc:
        notes.append(f"site not written: {type(exc).__name__}: {exc}")
        site = None
    return site, tuple(figures)


def run_demo(options: DemoOptions | None = None, *, log: TextIO | None = None) -> DemoResult:
    """Generate or reuse the demo dataset, evaluate every agent that can run, write a report.

    Args:
        options: the settings (see :class:`DemoOptions`).
        log: where progress lines go (stderr by default).

    Returns:
        The :class:`DemoResult` (runs, tables, paths written, skipped agents).

    Raises:
        DemoError: bad options or a ``--data`` folder that is not a demo dataset.
        agrivln.models.ModelConfigError: a ``--vlm``/``--llm`` spec that cannot be used.
    """
    start = time.perf_counter()
    options = options or DemoOptions()
    log = log or sys.stderr
    if options.episodes < 1:
        raise DemoError(f"--episodes must be at least 1 (got {options.episodes})")
    if options.concurrency < 1:
        raise DemoError(f"--concurrency must be at least 1 (got {options.concurrency})")
    width, height = options.size
    if not (16 <= width <= 1280 and 16 <= height <= 720):
        raise DemoError(f"--size {width}x{height} is outside 16x16 .. 1280x720")
    model, reason = choose_model(options)
    print(f"models: {reason}", file=log)
    if (
        model is not None
        and options.check_model
        and (not options.agents or any(a != "random" for a in _split_agents(options.agents)))
    ):
        problem = check_model(model)
        if problem is not None:
            print(f"models: {problem}", file=log)
            model, reason = None, problem
    methods, skipped = _plan_agents(options, model, reason)
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    dataset, reused = ensure_dataset(
        options.episodes, options.size, options.seed, data=options.data,
        progress=options.progress and sys.stderr.isatty(), log=log,
    )  # fmt: skip
    runs: list[DemoRun] = []
    modes = [False, True] if options.closed_loop else [False]
    for closed_loop in modes:
        for method in methods:
            run, interrupted = _evaluate(options, dataset, method, closed_loop, model, log)
            runs.append(run)
            if interrupted:
                return DemoResult(
                    dataset, reused, model, tuple(runs), tuple(skipped), None, None, None, None,
                    None, interrupted=True, wall_s=time.perf_counter() - start,
                )  # fmt: skip
    notes: list[str] = []
    tables, replay_tables, report_md, report_json = _write_report(
        out, dataset, runs, skipped, model
    )
    site, figures = _write_view(out, dataset, runs, notes) if options.view else (None, ())
    return DemoResult(
        dataset=dataset,
        dataset_reused=reused,
        model=model,
        runs=tuple(runs),
        skipped=tuple(skipped),
        tables=tables,
        replay_tables=replay_tables,
        report_md=report_md,
        report_json=report_json,
        site_index=site,
        figures=figures,
        notes=tuple(notes),
        wall_s=time.perf_counter() - start,
    )
