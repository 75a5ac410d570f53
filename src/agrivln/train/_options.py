"""The settings of one training run and the error a run that cannot go on raises."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any


class TrainError(RuntimeError):
    """A training run that cannot start or go on (no usable episode, another run's folder,
    a checkpoint of another version); the message says what and where."""


@dataclass(frozen=True)
class TrainOptions:
    """One ``agrivln train`` invocation (one field per flag) and the model's shape."""

    datasets: tuple[Path, ...]
    """A2A-format dataset folders to learn from (``--dataset``, repeatable)."""
    out: Path
    """The run folder (``--out``): checkpoint, history, curve, exported policy; resumed."""
    val: Path | None = None
    """A dataset scored in replay (SR, NE) after every epoch (``--val``); picks the best epoch."""
    epochs: int = 20
    """Passes over the training episodes (``--epochs``)."""
    seed: int = 0
    """Seed of the weights, the order of episodes and the augmentation (``--seed``)."""
    batch_episodes: int = 4
    """Episodes per optimisation step (``--batch-episodes``)."""
    lr: float = 2e-3
    """Adam learning rate (``--lr``)."""
    threads: int = 1
    """CPU threads of torch (``--threads``); one is fastest on a shared machine, and the
    weights depend on the seed and this."""
    width: int = 96
    """Model input width (frames are resized with area interpolation)."""
    height: int = 54
    """Model input height."""
    max_tokens: int = 80
    """Instruction words the model reads (the first ones)."""
    hidden_size: int = 128
    """Size of the recurrent state over the episode's steps."""
    min_word_count: int = 2
    """A word enters the vocabulary when the training instructions hold it this often."""
    stop_lead_steps: int = 2
    """Steps before T_stop also labelled ``[STOP]``: stopping 0.4 s early is still a success,
    one step late never is (the scan of spec §4 looks only up to T_stop)."""
    flip: bool = True
    """Mirror half the episodes (image flipped, LEFT/RIGHT swapped in actions and words)."""
    dagger_rounds: int = 0
    """Closed-loop rounds after the ``epochs`` of behaviour cloning (``--dagger-rounds``): the
    policy drives the robot in the world and the world's expert labels the states it reached.
    With rounds, the exported policy is the last epoch's. A finished run resumes with more
    rounds (the same ``--epochs``)."""
    dagger_episodes: int = 120
    """Training episodes driven in each round (``--dagger-episodes``)."""
    dagger_epochs: int = 3
    """Epochs over the grown training set after each round (``--dagger-epochs``)."""
    progress: bool = True
    """Show a progress bar (``--no-progress`` hides it)."""

    @property
    def total_epochs(self) -> int:
        """Behaviour-cloning epochs plus the epochs of every closed-loop round."""
        return self.epochs + self.dagger_rounds * self.dagger_epochs

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        record = asdict(self)
        record["datasets"] = [str(p) for p in self.datasets]
        record["out"] = str(self.out)
        record["val"] = None if self.val is None else str(self.val)
        return record

    def check(self) -> None:
        """Refuse values that cannot train.

        Raises:
            TrainError: naming the flag.
        """
        if not self.datasets:
            raise TrainError("give at least one --dataset DIR")
        for name, value in (
            ("--epochs", self.epochs),
            ("--batch-episodes", self.batch_episodes),
            ("--threads", self.threads),
        ):
            if value < 1:
                raise TrainError(f"{name} must be at least 1 (got {value})")
        if self.dagger_rounds < 0:
            raise TrainError(f"--dagger-rounds must be 0 or more (got {self.dagger_rounds})")
        if not self.lr > 0:
            raise TrainError(f"--lr must be positive (got {self.lr})")
