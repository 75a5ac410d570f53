"""``agrivln train``: behaviour cloning of the compact policy (needs ``agrivln[train]``).

Exit status: 0 when the policy is exported; 2 for bad input (no usable episode, a run folder
holding another run, a checkpoint of another version, torch missing).
"""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``train`` to ``app``."""
    app.command("train")(train_command)


def train_command(
    dataset: list[Path] = typer.Option(
        ..., "--dataset", help="A2A-format dataset folder to learn from (repeatable)."
    ),
    out: Path = typer.Option(
        ..., "--out", help="Run folder: checkpoint, history, curve, policy.onnx; resumed."
    ),
    val: Path | None = typer.Option(
        None, "--val", help="Dataset scored in replay (SR, NE) after every epoch."
    ),
    epochs: int = typer.Option(20, "--epochs", help="Passes over the training episodes."),
    seed: int = typer.Option(0, "--seed", help="Seed of weights, episode order, augmentation."),
    batch_episodes: int = typer.Option(4, "--batch-episodes", help="Episodes per update."),
    lr: float = typer.Option(2e-3, "--lr", help="Adam learning rate."),
    threads: int = typer.Option(1, "--threads", help="CPU threads of torch."),
    dagger_rounds: int = typer.Option(
        0,
        "--dagger-rounds",
        help="Closed-loop rounds (DAgger with the world's expert) after --epochs.",
    ),
    dagger_episodes: int = typer.Option(
        120, "--dagger-episodes", help="Training episodes driven in the world per round."
    ),
    dagger_epochs: int = typer.Option(3, "--dagger-epochs", help="Epochs after each round."),
    no_progress: bool = typer.Option(False, "--no-progress", help="No progress bar."),
) -> None:
    """Train a compact policy on DATASET(s) into OUT and export it to OUT/policy.onnx."""
    from agrivln._extras import TRAIN_EXTRA, extra_problem

    if problem := extra_problem("train", TRAIN_EXTRA):
        typer.echo(f"error: {problem}", err=True)
        raise typer.Exit(2)
    try:
        from agrivln.train import TrainError, TrainOptions, train_policy
    except ImportError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    options = TrainOptions(
        datasets=tuple(dataset),
        out=out,
        val=val,
        epochs=epochs,
        seed=seed,
        batch_episodes=batch_episodes,
        lr=lr,
        threads=threads,
        dagger_rounds=dagger_rounds,
        dagger_episodes=dagger_episodes,
        dagger_epochs=dagger_epochs,
        progress=not no_progress,
    )
    try:
        result = train_policy(options)
    except TrainError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    best = result.history[result.best_epoch - 1]
    score = (
        f"; val SR {best.val_sr:.3f}, NE {best.val_ne_m:.2f} m" if best.val_sr is not None else ""
    )
    typer.echo(
        f"{result.policy}: epoch {result.best_epoch} of {len(result.history)}{score}; "
        f"{result.parameter_bytes / 1e6:.2f} MB of weights; curve {result.curve}"
    )
