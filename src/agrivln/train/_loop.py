"""Behaviour cloning of the compact policy: epochs, replay validation, checkpoints, the curve."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np
import torch

from agrivln._atomic import atomic_path, write_atomic
from agrivln._extras import TRAIN_EXTRA, extra_problem
from agrivln.actions import AGENT_ACTIONS
from agrivln.agents import CHECKPOINT_VERSION
from agrivln.agents._compact import PAD, UNK
from agrivln.protocol import ReplaySession, aggregate
from agrivln.train._batch import batch_loss, draw_augments, make_batch
from agrivln.train._dagger import collect_round
from agrivln.train._data import (
    EpisodeExample,
    build_vocab,
    encode_all,
    load_examples,
    mirror_tokens,
)
from agrivln.train._export import export_policy
from agrivln.train._model import AuxOutputs, CompactNet, parameter_bytes
from agrivln.train._options import TrainError, TrainOptions, check_options
from agrivln.train._truth import goal_columns, renamed_examples

if TYPE_CHECKING:
    from rich.progress import Progress

CHECKPOINT_NAME = "checkpoint.pt"
"""The resumable checkpoint in the run folder, rewritten after every epoch."""
POLICY_NAME = "policy.onnx"
"""The exported policy of the best epoch (``policy.json`` beside it)."""
_TRAIN_FORMAT = "agrivln-compact-train"
# Options that may change between a run and its resumption.
_RESUMABLE = {"epochs", "progress", "out", "dagger_rounds"}


@dataclass(frozen=True)
class EpochRecord:
    """What one epoch measured.

    Attributes:
        epoch: 1-based.
        loss: mean cross-entropy of the actions per step on the training episodes.
        accuracy: fraction of training steps whose most probable action is the target.
        val_sr: replay SR on ``--val`` (``None`` without it).
        val_ne_m: replay NE on ``--val``.
        val_accuracy: fraction of ``--val`` steps matching the (shaped) target.
        seconds: wall time of the epoch.
        aux_loss: mean of the auxiliary terms (goal column, goal words, distance, free ground
            ahead) per batch, before their weight.
        val_goal_column: `ReplayScore.goal_column_accuracy` on ``--val``.
        val_goal_words: `ReplayScore.goal_word_accuracy` on ``--val``.
        train_episodes: episodes learnt from in this epoch (closed-loop rounds add some).
    """

    epoch: int
    loss: float
    accuracy: float
    val_sr: float | None
    val_ne_m: float | None
    val_accuracy: float | None
    seconds: float
    aux_loss: float | None = None
    val_goal_column: float | None = None
    val_goal_words: float | None = None
    train_episodes: int | None = None


@dataclass(frozen=True)
class TrainResult:
    """What [`train_policy`][] wrote.

    Attributes:
        out: the run folder.
        policy: the exported ``.onnx`` (best epoch; ``.json`` beside it).
        history: every epoch so far.
        best_epoch: the exported epoch (best val SR, then val accuracy; the last without val).
        curve: the training-curve figure (PNG).
        resumed_from: the epoch the run went on from (0: started now).
        train_episodes: episodes learnt from.
        parameter_bytes: size of the weights (float32).
    """

    out: Path
    policy: Path
    history: tuple[EpochRecord, ...]
    best_epoch: int
    curve: Path
    resumed_from: int
    train_episodes: int
    parameter_bytes: int


def _seed_all(seed: int, threads: int) -> None:
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)


def policy_actions(net: CompactNet, example: EpisodeExample, tokens: np.ndarray) -> np.ndarray:
    """The policy's answer at every decision time of a replayed episode (frames do not depend
    on the answers in replay, so one pass over the whole episode gives them all)."""
    return _replay_pass(net, example, tokens)[0]


def _replay_pass(
    net: CompactNet, example: EpisodeExample, tokens: np.ndarray
) -> tuple[np.ndarray, AuxOutputs]:
    with torch.no_grad():
        frames = torch.from_numpy(example.frames.astype(np.float32) / 255.0)[None]
        words = torch.from_numpy(tokens)[None] if net.language else None
        logits, aux = net.rollout(frames, words)
    return logits[0].argmax(-1).numpy(), aux


@dataclass(frozen=True)
class ReplayScore:
    """What a policy does on episodes in replay.

    Attributes:
        sr: success rate (spec §5, ``a2a`` preset); ``None`` without episodes.
        ne_m: mean navigation error.
        accuracy: fraction of steps whose answer is the (shaped) expert action.
        goal_column_accuracy: fraction of steps with a known goal whose goal map points at the
            goal's column (one column either way) or says "not in view" when it is not;
            ``None`` when no episode has a ``world`` object.
        goal_word_accuracy: fraction of episodes whose goal colour and kind both come out of
            the words right; ``None`` without them or without language.
    """

    sr: float | None
    ne_m: float | None
    accuracy: float
    goal_column_accuracy: float | None = None
    goal_word_accuracy: float | None = None


def replay_score(
    net: CompactNet,
    examples: Sequence[EpisodeExample],
    tokens: np.ndarray,
    classes: tuple[Sequence[str], Sequence[str]] = ((), ()),
) -> ReplayScore:
    """The policy on ``examples`` in replay, scored by [`agrivln.protocol.ReplaySession`][]
    (spec §2-§6, ``a2a`` preset), with how well it locates and names the goal."""
    scores = []
    right = total = 0
    column_right = column_total = words_right = words_total = 0
    for example, row in zip(examples, tokens, strict=True):
        actions, aux = _replay_pass(net, example, row)
        right += int((actions == example.actions).sum())
        total += len(actions)
        if example.truth is not None:
            steps = example.truth.steps
            target = goal_columns(steps, net.map_columns)
            guess = aux.goal_column[0].argmax(-1).numpy()
            absent = net.map_columns
            near = np.where(
                target == absent, guess == absent, (guess != absent) & (np.abs(guess - target) <= 1)
            )
            column_right += int(near.sum())
            column_total += len(target)
            if net.language and classes[0] and classes[1]:
                colour = classes[0][int(aux.goal_colour[0].argmax())]
                kind = classes[1][int(aux.goal_kind[0].argmax())]
                words_right += int(colour == example.truth.colour and kind == example.truth.kind)
                words_total += 1
        session = ReplaySession(example.episode)
        index = 0
        while not session.finished:
            session.submit(AGENT_ACTIONS[int(actions[index])])
            index += 1
        scores.append(session.score().to_record())
    summary = aggregate(scores)
    return ReplayScore(
        summary.sr,
        summary.ne_m,
        right / max(total, 1),
        column_right / column_total if column_total else None,
        words_right / words_total if words_total else None,
    )


def _comparable(options: TrainOptions) -> dict[str, Any]:
    return {k: v for k, v in options.to_record().items() if k not in _RESUMABLE}


def _load_checkpoint(path: Path, options: TrainOptions) -> dict[str, Any]:
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise TrainError(
            f"{path}: cannot be read as a training checkpoint ({exc}); remove it or use another --out"
        ) from None
    if not isinstance(state, dict) or state.get("format") != _TRAIN_FORMAT:
        raise TrainError(f"{path}: not a checkpoint of 'agrivln train'; use another --out")
    if state.get("version") != CHECKPOINT_VERSION:
        raise TrainError(
            f"{path}: written by checkpoint version {state.get('version')!r}, this agrivln "
            f"writes version {CHECKPOINT_VERSION}; train into another --out"
        )
    done, old_epochs = int(state["epoch"]), int(state.get("bc_epochs", options.epochs))
    if done > old_epochs and options.epochs != old_epochs:
        raise TrainError(
            f"{path.parent}: its closed-loop rounds began after {old_epochs} epochs of behaviour "
            f"cloning; resume it with --epochs {old_epochs} (only --dagger-rounds may grow)"
        )
    old = {k: v for k, v in state["options"].items() if k not in _RESUMABLE}
    new = _comparable(options)
    changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    if changed:
        detail = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in changed)
        raise TrainError(
            f"{path.parent}: holds a training run with other settings ({detail}); resume it "
            "with the same flags (only --epochs and --dagger-rounds may grow) or train into another --out"
        )
    return state


def _progress(enabled: bool) -> Progress:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=Console(stderr=True, markup=False),
        disable=not enabled,
    )


def train_policy(options: TrainOptions, *, log: TextIO | None = None) -> TrainResult:
    """Train (or resume) a compact policy by behaviour cloning; export the best epoch.

    Each epoch visits the training episodes in an order drawn from ``(seed, epoch)``, mirrors
    half of them when ``flip`` is set and changes their light and colour a little when
    ``augment`` is, and minimises the cross-entropy between the policy's answers and the
    expert's actions at every decision time, plus ``aux_weight`` times the auxiliary terms
    where the world labels them (`agrivln.train._truth`). After each epoch the policy is
    scored on ``val`` in replay and the run folder's ``checkpoint.pt`` is rewritten; a second
    call with the same options goes on after the last finished epoch and gives the same
    weights as an uninterrupted run.

    Raises:
        TrainError: bad options, a dataset with no usable episode, a run folder holding another
            run or a checkpoint of another version, onnx missing (the export needs it).
    """
    log = log or sys.stderr
    if problem := extra_problem("train", TRAIN_EXTRA):
        raise TrainError(problem)  # before the run, not at its export
    check_options(options)
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint_path = out / CHECKPOINT_NAME
    state = _load_checkpoint(checkpoint_path, options) if checkpoint_path.exists() else None
    _seed_all(options.seed, options.threads)

    t0 = time.perf_counter()
    examples = load_examples(
        options.datasets, options.width, options.height, options.stop_lead_steps
    )
    val = (
        load_examples(
            [options.val], options.width, options.height, options.stop_lead_steps, "--val"
        )
        if options.val is not None
        else []
    )
    print(
        f"train: {len(examples)} episode(s), {sum(len(e.actions) for e in examples)} steps"
        + (f"; val: {len(val)} episode(s)" if val else "")
        + f" (loaded in {time.perf_counter() - t0:.1f} s)",
        file=log,
    )
    if state:
        vocab = state["vocab"]
        classes = (tuple(state["classes"][0]), tuple(state["classes"][1]))
    else:
        vocab = (
            build_vocab([e.instruction for e in examples], options.min_word_count)
            if options.language
            else [PAD, UNK]
        )
        classes = goal_classes(examples)
    tokens = encode_all(examples, vocab, options.max_tokens)
    val_tokens = (
        encode_all(val, vocab, options.max_tokens)
        if val
        else np.zeros((0, options.max_tokens), np.int64)
    )
    token_mirror = mirror_tokens(vocab)

    net = _new_net(options, len(vocab), classes)
    optimizer = torch.optim.Adam(net.parameters(), lr=options.lr)
    history: list[EpochRecord] = []
    best: dict[str, Any] | None = None
    start_epoch = 0
    if state is not None:
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        history = [EpochRecord(**r) for r in state["history"]]
        best = state["best"]
        start_epoch = int(state["epoch"])
        print(f"train: resuming {out} after epoch {start_epoch}", file=log)

    bc_examples, bc_tokens = examples, tokens
    renamed = renamed_examples(bc_examples) if options.rename_share > 0 else []
    renamed_tokens = (
        encode_all(
            [r or e for r, e in zip(renamed, bc_examples, strict=True)], vocab, options.max_tokens
        )
        if renamed
        else bc_tokens
    )

    def data_for(epoch: int) -> tuple[list[EpisodeExample], np.ndarray]:
        """The training set of ``epoch``: the episodes, plus every closed-loop round so far."""
        rounds = (
            0
            if epoch <= options.epochs
            else (epoch - options.epochs - 1) // options.dagger_epochs + 1
        )
        extra, extra_tokens = [], []
        for r in range(1, rounds + 1):
            rng = np.random.default_rng([options.seed, 1000 + r])
            k = min(options.dagger_episodes, len(bc_examples))
            picked = sorted(int(i) for i in rng.choice(len(bc_examples), size=k, replace=False))
            first = options.epochs + (r - 1) * options.dagger_epochs + 1
            if epoch == first and not (out / "dagger" / f"round-{r}.npz").is_file():
                print(
                    f"train: closed-loop round {r}: driving {k} episode(s) in the world", file=log
                )
            got = collect_round(
                net,
                bc_examples,
                bc_tokens,
                picked,
                options.width,
                options.height,
                out / "dagger" / f"round-{r}.npz",
            )
            extra += got
            index = {id(bc_examples[i].episode): i for i in picked}
            extra_tokens += [bc_tokens[index[id(g.episode)]] for g in got]
        if not extra:
            return list(bc_examples), bc_tokens
        return [*bc_examples, *extra], np.concatenate([bc_tokens, np.stack(extra_tokens)])

    counts = np.bincount(
        np.concatenate([e.actions for e in examples]), minlength=len(AGENT_ACTIONS)
    )
    with _progress(options.progress) as bar:
        for epoch in range(start_epoch + 1, options.total_epochs + 1):
            began = time.perf_counter()
            examples, tokens = data_for(epoch)
            if renamed:
                pick = np.random.default_rng([options.seed, epoch, 2]).random(len(renamed))
                tokens = tokens.copy()
                for i in np.flatnonzero(pick < options.rename_share):
                    if (other := renamed[int(i)]) is not None:
                        examples[int(i)], tokens[int(i)] = other, renamed_tokens[int(i)]
            rng = np.random.default_rng([options.seed, epoch])
            order = rng.permutation(len(examples))
            augments = draw_augments(rng, len(examples), options.flip, options.augment)
            word_rng = np.random.default_rng([options.seed, epoch, 1])
            batches = [
                order[i : i + options.batch_episodes]
                for i in range(0, len(order), options.batch_episodes)
            ]
            task = bar.add_task(
                f"epoch {epoch}/{options.total_epochs}", total=len(batches), status=""
            )
            net.train()
            loss_sum = aux_sum = right = steps = 0.0
            for indices in batches:
                batch = make_batch(
                    examples,
                    tokens,
                    list(indices),
                    [augments[i] for i in indices],
                    token_mirror,
                    net.map_columns,
                    classes,
                    (word_rng, options.word_dropout) if options.language else None,
                )
                logits, aux = net.rollout(batch.frames, batch.tokens if options.language else None)
                parts = batch_loss(logits, aux, batch, options.aux_weight, options.language)
                optimizer.zero_grad()
                parts.total.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
                optimizer.step()
                m = batch.mask.flatten()
                n = int(m.sum())
                loss_sum += float(parts.action.detach()) * n
                aux_sum += (
                    float((parts.total - parts.action).detach()) / max(options.aux_weight, 1e-9) * n
                )
                steps += n
                right += int((logits.flatten(0, 1).argmax(-1) == batch.targets.flatten())[m].sum())
                bar.update(task, advance=1, status=f"loss {loss_sum / steps:.3f}")
            net.eval()
            score = replay_score(net, val, val_tokens, classes) if val else None
            record = EpochRecord(
                epoch,
                loss_sum / steps,
                right / steps,
                score.sr if score else None,
                score.ne_m if score else None,
                score.accuracy if score else None,
                round(time.perf_counter() - began, 2),
                aux_sum / steps if options.aux_weight > 0 else None,
                score.goal_column_accuracy if score else None,
                score.goal_word_accuracy if score else None,
                len(examples),
            )
            history.append(record)
            key = [
                record.val_sr if record.val_sr is not None else 0.0,
                record.val_accuracy or 0.0,
                epoch if not val else 0,
            ]
            if options.dagger_rounds:
                key = [epoch]  # the closed-loop rounds are the point: keep the last epoch
            if best is None or key > best["key"]:
                best = {
                    "epoch": epoch,
                    "key": key,
                    "model": {k: v.clone() for k, v in net.state_dict().items()},
                }
            bar.update(task, status=_describe(record))
            payload = {
                "format": _TRAIN_FORMAT,
                "version": CHECKPOINT_VERSION,
                "options": _comparable(options),
                "vocab": vocab,
                "classes": [list(classes[0]), list(classes[1])],
                "model": net.state_dict(),
                "optimizer": optimizer.state_dict(),
                "epoch": epoch,
                "bc_epochs": options.epochs,
                "history": [asdict(r) for r in history],
                "best": best,
            }
            with atomic_path(checkpoint_path) as tmp:
                torch.save(payload, tmp)
            print(f"epoch {epoch}: {_describe(record)}", file=log)

    if best is None:
        raise TrainError(f"{out}: no epoch has been trained (--epochs {options.epochs})")
    final = _new_net(options, len(vocab), classes)
    final.load_state_dict(best["model"])
    history_path = out / "history.json"
    write_atomic(history_path, json.dumps([asdict(r) for r in history], indent=1) + "\n")
    curve = write_curve(history, out / "curve.png")
    trained = _trained_record(options, bc_examples, val, history, best["epoch"], counts)
    policy = export_policy(
        final,
        out / POLICY_NAME,
        vocab=vocab,
        width=options.width,
        height=options.height,
        max_tokens=options.max_tokens,
        trained=trained,
        name=options.name,
    )
    return TrainResult(
        out, policy, tuple(history), best["epoch"], curve, start_epoch, len(bc_examples),
        parameter_bytes(final),
    )  # fmt: skip


def _new_net(
    options: TrainOptions, vocab_size: int, classes: tuple[Sequence[str], Sequence[str]]
) -> CompactNet:
    return CompactNet(
        vocab_size,
        options.width,
        options.height,
        options.hidden_size,
        language=options.language,
        colours=len(classes[0]),
        kinds=len(classes[1]),
    )


def goal_classes(examples: Sequence[EpisodeExample]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The goal colours and kinds of the training episodes (sorted): the classes of the
    auxiliary heads that read the goal from the words."""
    truths = [e.truth for e in examples if e.truth is not None]
    return (
        tuple(sorted({t.colour for t in truths})),
        tuple(sorted({t.kind for t in truths})),
    )


def _describe(record: EpochRecord) -> str:
    text = f"loss {record.loss:.3f} acc {record.accuracy:.3f}"
    if record.aux_loss is not None:
        text += f" aux {record.aux_loss:.3f}"
    if record.val_sr is not None:
        text += f" | val SR {record.val_sr:.3f} NE {record.val_ne_m:.2f} m acc {record.val_accuracy:.3f}"
    if record.val_goal_column is not None:
        text += f" goal column {record.val_goal_column:.3f}"
    if record.val_goal_words is not None:
        text += f" goal words {record.val_goal_words:.3f}"
    return text


def _dataset_seeds(examples: Sequence[EpisodeExample]) -> list[int]:
    return sorted({int(s) for e in examples if isinstance(s := e.episode.extra.get("seed"), int)})


def _trained_record(
    options: TrainOptions,
    examples: Sequence[EpisodeExample],
    val: Sequence[EpisodeExample],
    history: Sequence[EpochRecord],
    best_epoch: int,
    counts: np.ndarray,
) -> dict[str, Any]:
    import agrivln

    best = history[best_epoch - 1] if 0 < best_epoch <= len(history) else None
    return {
        "agrivln": agrivln.__version__,
        "torch": torch.__version__,
        "datasets": [str(p) for p in options.datasets],
        "val": None if options.val is None else str(options.val),
        "dataset_seeds": _dataset_seeds(examples),
        "val_seeds": _dataset_seeds(val),
        "episodes": len(examples),
        "episode_ids": [e.episode.id for e in examples],
        "target_counts": {a.value: int(c) for a, c in zip(AGENT_ACTIONS, counts, strict=True)},
        "epochs": len(history),
        "best_epoch": best_epoch,
        "val_sr": best.val_sr if best else None,
        "val_ne_m": best.val_ne_m if best else None,
        "options": _comparable(options),
    }


def write_curve(history: Sequence[EpochRecord], path: Path) -> Path:
    """The training curve: loss and accuracy per epoch, and val SR, NE and how well the goal
    is located and named when measured."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r.epoch for r in history]
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4))
    left.plot(epochs, [r.loss for r in history], marker="o", label="train loss")
    left.set_xlabel("epoch")
    left.set_ylabel("cross-entropy")
    twin = left.twinx()
    twin.plot(
        epochs, [r.accuracy for r in history], color="tab:green", marker=".", label="train acc"
    )
    if any(r.val_accuracy is not None for r in history):
        twin.plot(
            epochs,
            [r.val_accuracy for r in history],
            color="tab:olive",
            marker=".",
            label="val acc",
        )
    twin.set_ylabel("step accuracy")
    twin.set_ylim(0, 1)
    left.set_title("behaviour cloning")
    if any(r.val_sr is not None for r in history):
        right.plot(
            epochs, [r.val_sr for r in history], marker="o", color="tab:blue", label="val SR"
        )
        for field, colour, label in (
            ("val_goal_column", "tab:purple", "val goal column"),
            ("val_goal_words", "tab:orange", "val goal words"),
        ):
            values = [getattr(r, field) for r in history]
            if any(v is not None for v in values):
                right.plot(epochs, values, marker=".", color=colour, label=label)
        right.legend(loc="lower right", fontsize="small")
        right.set_ylim(0, 1)
        right.set_ylabel("replay SR, goal accuracy")
        ne = right.twinx()
        ne.plot(
            epochs, [r.val_ne_m for r in history], marker="s", color="tab:red", label="val NE (m)"
        )
        ne.set_ylabel("replay NE (m)")
        right.set_title("validation (A2A replay protocol)")
    else:
        right.text(0.5, 0.5, "no --val dataset", ha="center", va="center")
        right.set_axis_off()
    right.set_xlabel("epoch")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
