"""The paper's figures with matplotlib (Agg), each written as PNG and PDF.

- [`qualitative_figure`][]: the frames of one episode along its timeline, with the state of
  every subtask beneath each frame as grey (pending), blue (doing) and green (done) dots, as in
  the AgriVLN paper's qualitative figures;
- [`dataset_figure`][]: the distributions of instruction length and subtask quantity, each
  with its mean marked (the paper's dataset figure for A2A);
- [`scene_figure`][]: SR and NE by scene, one bar per run.

[`write_run_figures`][] and [`write_dataset_figures`][] write the whole set for
``agrivln report --figures DIR`` and ``agrivln data stats --figures DIR``. Figures of runs read
only run folders and the frames their steps name.
"""

from __future__ import annotations

import io
import itertools
import textwrap
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from agrivln.evaluation import EpisodeRecord, RunFolder, StepRecord, read_run
from agrivln.report._svg import ACTION_ABBREVIATIONS, SERIES_COLOURS, STATE_COLOURS

__all__ = [
    "dataset_figure",
    "qualitative_figure",
    "scene_figure",
    "write_dataset_figures",
    "write_run_figures",
]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, stem: Path) -> list[Path]:
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    fig.savefig(paths[0], dpi=150, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    _pyplot().close(fig)
    return paths


def _runs(run_dirs: str | Path | RunFolder | Iterable[str | Path | RunFolder]) -> list[RunFolder]:
    items = [run_dirs] if isinstance(run_dirs, str | Path | RunFolder) else list(run_dirs)
    return [item if isinstance(item, RunFolder) else read_run(item) for item in items]


# ----------------------------------------------------------------------------- qualitative


def _interest(record: EpisodeRecord) -> tuple[int, int, int]:
    changes = sum(
        1 for a, b in itertools.pairwise(record.steps) if a.subtask_states != b.subtask_states
    )
    sr = record.score.sr if record.score is not None else 0
    return (sr, len(record.subtask_list), changes)


def pick_episode(run: RunFolder) -> str | None:
    """The episode that shows most in a qualitative figure: a success with many subtasks and
    state changes (else the best-scoring one with steps)."""
    best, best_key = None, None
    for eid in run.episode_ids:
        record = run.episode(eid)
        if record is None or not record.steps or record.error:
            continue
        key = _interest(record)
        if best_key is None or key > best_key:
            best, best_key = eid, key
        run.forget(eid)
    return best


def _pick_steps(steps: Sequence[StepRecord], n_frames: int) -> list[int]:
    """First and last step and the steps where a subtask changes state, thinned or filled up
    with evenly spaced steps to ``n_frames``."""
    if len(steps) <= n_frames:
        return list(range(len(steps)))
    last = len(steps) - 1
    chosen = [0] + [
        i for i in range(1, last) if steps[i].subtask_states != steps[i - 1].subtask_states
    ] + [last]  # fmt: skip
    if len(chosen) > n_frames:
        return sorted(
            {chosen[round(k * (len(chosen) - 1) / (n_frames - 1))] for k in range(n_frames)}
        )
    picked = set(chosen)
    while len(picked) < n_frames:  # farthest-point filling: spread the frames along time
        picked.add(max(range(last + 1), key=lambda i: (min(abs(i - j) for j in picked), -i)))
    return sorted(picked)


def _frame_image(run: RunFolder, eid: str, frame: str | None) -> Any:
    import numpy as np
    from PIL import Image

    from agrivln._bounded import read_bytes_bounded
    from agrivln._limits import MAX_FRAME_BYTES
    from agrivln.data import header_problem

    path = run.frame_path(eid, frame)
    if path is not None:
        try:
            data = read_bytes_bounded(path, MAX_FRAME_BYTES, what="frame")
            if header_problem(data) is None:
                with Image.open(io.BytesIO(data)) as img:
                    img.draft("RGB", (320, 320))
                    return np.asarray(img.convert("RGB"))
        except Exception:  # any unreadable image gets the placeholder
            pass
    return np.full((180, 320, 3), 200, dtype=np.uint8)  # the missing frame's placeholder


def qualitative_figure(
    run_dir: str | Path | RunFolder,
    out_stem: str | Path,
    *,
    episode: str | None = None,
    n_frames: int = 8,
) -> list[Path]:
    """The qualitative strip of one episode: frames with the subtask states beneath.

    Args:
        run_dir: the run folder.
        out_stem: path without suffix; ``.png`` and ``.pdf`` are written.
        episode: the episode id (default: `pick_episode`).
        n_frames: how many frames along the strip.

    Returns:
        The written files.

    Raises:
        ValueError: when the run has no episode with steps, or ``episode`` has none.
    """
    run = _runs(run_dir)[0]
    eid = episode or pick_episode(run)
    record = run.episode(eid) if eid else None
    if record is None or not record.steps:
        raise ValueError(f"{run.path}: no episode {eid or ''} with recorded steps to draw")
    steps = record.steps
    picks = _pick_steps(steps, n_frames)
    subtasks = [s.subtask for s in record.subtask_list]
    n_sub = max([len(steps[i].subtask_states or []) for i in picks] + [len(subtasks)])
    plt = _pyplot()
    cols = len(picks)
    fig_w = 1.9 * cols + 2.6
    fig_h = 1.55 + 0.24 * n_sub + 0.75
    fig = plt.figure(figsize=(fig_w, fig_h))
    label_w = 2.6 / fig_w
    grid = fig.add_gridspec(
        2, cols, height_ratios=[1.07, 0.24 * n_sub + 0.35], left=label_w, right=0.995,
        top=0.74, bottom=0.02, wspace=0.06, hspace=0.05,
    )  # fmt: skip
    assert eid is not None  # a record was found for it above
    for c, i in enumerate(picks):
        step = steps[i]
        ax = fig.add_subplot(grid[0, c])
        ax.imshow(_frame_image(run, eid, step.frame), aspect="auto")
        ax.set_xticks([])
        ax.set_yticks([])
        ok = bool(step.correct)
        for spine in ax.spines.values():
            spine.set_edgecolor("#2e9e4f" if ok else "#d32f2f")
            spine.set_linewidth(2)
        action = "—" if step.action is None else ACTION_ABBREVIATIONS[step.action]
        ax.set_title(f"t = {step.time_s:.1f} s · {action}", fontsize=8, pad=2)
        dots = fig.add_subplot(grid[1, c])
        states = step.subtask_states or []
        for k in range(n_sub):
            state = states[k] if k < len(states) else None
            dots.scatter(
                [0.5], [n_sub - 1 - k], s=70,
                color="white" if state is None else STATE_COLOURS[state],
                edgecolors="#555" if state is None else "none",
            )  # fmt: skip
        dots.set_xlim(0, 1)
        dots.set_ylim(-0.6, n_sub - 0.4)
        dots.axis("off")
        if c == 0:
            for k in range(n_sub):
                name = subtasks[k] if k < len(subtasks) else f"subtask {k + 1}"
                short = name if len(name) <= 34 else name[:33] + "…"
                dots.text(
                    -0.15,
                    n_sub - 1 - k,
                    f"{k + 1}. {short}",
                    ha="right",
                    va="center",
                    fontsize=7,
                    transform=dots.transData,
                )
    score = record.score
    outcome = "?" if score is None else f"{score.outcome}, SR {score.sr}, NE {score.ne_m} m"
    width_chars = int(fig_w * 15)
    instruction = textwrap.shorten(record.instruction, width=2 * width_chars, placeholder=" …")
    title = textwrap.fill(f"{eid} ({outcome}): “{instruction}”", width=width_chars)
    fig.suptitle(title, fontsize=9, x=0.01, y=0.995, ha="left", va="top")
    handles = [
        plt.Line2D([], [], marker="o", ls="", color=colour, label=state, markersize=6)
        for state, colour in STATE_COLOURS.items()
    ]
    fig.legend(
        handles=handles,
        loc="upper right",
        ncol=3,
        fontsize=7,
        frameon=False,
        bbox_to_anchor=(0.995, 0.86),
    )
    run.forget(eid)
    return _save(fig, Path(out_stem))


# ----------------------------------------------------------------------------- dataset


def _distributions(stats_or_dataset: Any) -> tuple[list[int], dict[int, int], int]:
    """Instruction lengths (one per episode, or bin centres weighted), subtask quantity counts,
    and the number of episodes."""
    from agrivln.data import Dataset, DatasetStats, dataset_stats, load_dataset

    source = stats_or_dataset
    if isinstance(source, str | Path):
        source = load_dataset(source, require_frames=False)
    episodes = None
    if not isinstance(source, DatasetStats):
        episodes = list(source.episodes if isinstance(source, Dataset) else source)
        stats = dataset_stats(episodes)
    else:
        stats = source
    if episodes is not None:
        words = [e.instruction_words for e in episodes]
    else:  # only the histogram is known: one value per episode at the middle of its bin
        words = [
            round((b.low + b.high) / 2) for b in stats.instruction_histogram for _ in range(b.count)
        ]
    quantities = {int(k): v for k, v in (stats.subtask_quantity or {}).items()}
    return words, quantities, stats.episodes


def dataset_figure(stats_or_dataset: Any, out_stem: str | Path) -> list[Path]:
    """Instruction length and subtask quantity distributions, each with its mean marked.

    Args:
        stats_or_dataset: a [`agrivln.data.DatasetStats`][], a dataset (``load_dataset``'s
            result or a list of episodes), or a dataset folder.
        out_stem: path without suffix; ``.png`` and ``.pdf`` are written.
    """
    words, quantities, n = _distributions(stats_or_dataset)
    plt = _pyplot()
    panels = 2 if quantities else 1
    fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 3.0), squeeze=False)
    ax = axes[0][0]
    if words:
        lo, hi = min(words), max(words)
        width = max(1, round((hi - lo + 1) / 15))
        bins = list(range(lo, hi + width + 1, width))
        ax.hist(words, bins=bins, color=SERIES_COLOURS[0], edgecolor="white")
        mean = sum(words) / len(words)
        ax.axvline(mean, color="#d32f2f", ls="--", lw=1.5)
        ax.text(
            mean,
            ax.get_ylim()[1] * 0.95,
            f" mean {mean:.1f}",
            color="#d32f2f",
            fontsize=8,
            va="top",
        )
    ax.set_xlabel("instruction length (words)")
    ax.set_ylabel("episodes")
    ax.set_title(f"Instruction length ({n} episodes)", fontsize=10)
    if quantities:
        ax = axes[0][1]
        keys = sorted(quantities)
        ax.bar(keys, [quantities[k] for k in keys], width=0.6, color=SERIES_COLOURS[2])
        total = sum(quantities.values())
        mean = sum(k * v for k, v in quantities.items()) / total
        ax.axvline(mean, color="#d32f2f", ls="--", lw=1.5)
        ax.text(
            mean,
            ax.get_ylim()[1] * 0.95,
            f" mean {mean:.2f}",
            color="#d32f2f",
            fontsize=8,
            va="top",
        )
        ax.set_xticks(keys)
        ax.set_xlabel("subtask quantity")
        ax.set_ylabel("episodes")
        ax.set_title(f"Subtask quantity ({total} episodes)", fontsize=10)
    for row in axes:
        for a in row:
            a.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    return _save(fig, Path(out_stem))


def write_dataset_figures(stats_or_dataset: Any, out_dir: str | Path) -> list[Path]:
    """Write the dataset figures (``dataset_distributions.png/.pdf``) into ``out_dir``."""
    return dataset_figure(stats_or_dataset, Path(out_dir) / "dataset_distributions")


# ----------------------------------------------------------------------------- runs


def scene_figure(run_dirs: Any, out_stem: str | Path) -> list[Path]:
    """SR and NE by scene, one bar per run (errored episodes left out, as in the tables)."""
    from agrivln.protocol import aggregate, group_rows

    runs = _runs(run_dirs)
    rows = [[r.row(e) for e in r.episode_ids] for r in runs]
    grouped = [group_rows(rs, by="scene") for rs in rows]
    scenes = list(dict.fromkeys(s for g in grouped for s in g))
    plt = _pyplot()
    fig, axes = plt.subplots(
        1, 2, figsize=(max(6.0, 1.3 * len(scenes) * (1 + 0.3 * len(runs))), 3.2)
    )
    width = 0.8 / max(1, len(runs))
    for k, run in enumerate(runs):
        aggs = [aggregate(grouped[k].get(s, [])) for s in scenes]
        xs = [i + (k - (len(runs) - 1) / 2) * width for i in range(len(scenes))]
        colour = SERIES_COLOURS[k % len(SERIES_COLOURS)]
        for ax, values in ((axes[0], [a.sr for a in aggs]), (axes[1], [a.ne_m for a in aggs])):
            bx = [x for x, v in zip(xs, values, strict=True) if v is not None]
            bv = [v for v in values if v is not None]
            bars = ax.bar(bx, bv, width=width * 0.92, color=colour, label=run.label)
            ax.bar_label(bars, fmt="%.2f", fontsize=7, padding=1)
    counts = [sum(aggregate(g.get(s, [])).n for g in grouped) for s in scenes]
    for ax, title in ((axes[0], "SR by scene"), (axes[1], "NE (m) by scene")):
        ax.set_xticks(range(len(scenes)))
        ax.set_xticklabels([f"{s}\nn={n}" for s, n in zip(scenes, counts, strict=True)], fontsize=8)
        ax.margins(y=0.12)
        ax.set_title(title, fontsize=10)
        ax.spines[["top", "right"]].set_visible(False)
    axes[0].set_ylim(0, 1.1)
    if len(runs) > 1:
        axes[0].legend(fontsize=7, frameon=False)
    fig.tight_layout()
    return _save(fig, Path(out_stem))


def write_run_figures(
    run_dirs: Any, out_dir: str | Path, *, episode: str | None = None, n_frames: int = 8
) -> list[Path]:
    """Write the figures of runs into ``out_dir``: ``scene_sr_ne`` and one
    ``qualitative_<run>_<episode>`` strip per run (PNG and PDF each).

    Args:
        run_dirs: one run folder or several.
        out_dir: where the files go (created).
        episode: the episode of the qualitative strips (default: picked per run).
        n_frames: frames along each strip.
    """
    runs = _runs(run_dirs)
    out = Path(out_dir)
    written = scene_figure(runs, out / "scene_sr_ne")
    for k, run in enumerate(runs):
        eid = episode if episode in run.episode_ids else pick_episode(run)
        if eid is None:
            continue
        name = f"qualitative_{k + 1}_{eid}" if len(runs) > 1 else f"qualitative_{eid}"
        written += qualitative_figure(run, out / name, episode=eid, n_frames=n_frames)
    return written
