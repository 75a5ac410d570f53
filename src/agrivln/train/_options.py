"""The settings of one training run and the error a run that cannot go on raises.

[`TrainOptions`][] is declared with the other commands' options in ``agrivln.options``
(so that ``agrivln train --help`` works without torch) and re-exported here.
"""

from __future__ import annotations

from agrivln.options import TrainOptions, option_problems

__all__ = ["TrainError", "TrainOptions", "check_options"]


class TrainError(RuntimeError):
    """A training run that cannot start or go on (no usable episode, another run's folder,
    a checkpoint of another version); the message says what and where."""


def check_options(options: TrainOptions) -> None:
    """Refuse values that cannot train.

    Raises:
        TrainError: naming each flag whose value fails its check.
    """
    problems = option_problems(options)
    if not 0 <= options.word_dropout < 1:
        problems.append(f"word_dropout must be in [0, 1) (got {options.word_dropout})")
    if options.width < 32 or options.height < 18:
        problems.append(
            f"the input size must be at least 32x18 (got {options.width}x{options.height})"
        )
    if problems:
        raise TrainError("; ".join(problems))
