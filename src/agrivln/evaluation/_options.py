"""The settings of ``agrivln eval``, each declared once.

Every field of [`EvalOptions`][] carries an [`Option`][agrivln.options.Option] (the shared
machinery of every command's options, ``agrivln.options``): its flag, help text, check and
the part it plays in the run folder (recorded in the manifest's ``config`` or not; compared on
resume or a runtime setting). The command line (``agrivln eval``'s flags), the manifest's
``config``, the resume comparison ([`RUNTIME_KEYS`][]) and the checks are all derived from
these declarations, so a new setting is one field. ``fit_cache`` alone is a setting of library
callers (the demo), not a flag.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from agrivln.options import (
    ModelFlags,
    agent_options_option,
    at_least_one,
    concurrency_option,
    declared_options,
    max_in_flight_option,
    method_option,
    non_negative,
    option,
    option_problems,
    options_model,
    progress_option,
    protocol_option,
    recorded_settings,
    split_values,
)

__all__ = ["CONFIG_DEFAULTS", "MAX_RAY_WORKERS", "RUNTIME_KEYS", "EvalOptions", "EvalSetupError"]

MAX_RAY_WORKERS = 4096
"""The most episode actors one run may ask for."""


def _worker_count(value: int | None) -> str | None:
    problem = at_least_one(value)
    if problem is None and value is not None and value > MAX_RAY_WORKERS:
        problem = f"must be at most {MAX_RAY_WORKERS} (got {value})"
    return problem


def _known_instruction(value: str) -> str | None:
    from agrivln.data import INSTRUCTION_KEYS

    if value not in INSTRUCTION_KEYS:
        return (
            f"{value!r}: use instruction (the original) or an A2A-MI variant: "
            f"{', '.join(INSTRUCTION_KEYS[1:])}"
        )
    return None


class EvalSetupError(RuntimeError):
    """A run that cannot start (bad flags, unknown method, empty selection); says what to do."""


@options_model
class EvalOptions(ModelFlags):
    """The settings of one ``agrivln eval`` invocation: one field per flag, each declared with
    its flag, help, check and record ([`Option`][agrivln.options.Option]); the model settings are
    those of [`ModelFlags`][]. ``scenes`` and ``episodes`` given comma-separated are split."""

    dataset: Path = option(flag="--dataset", help="A2A-format dataset folder.", resume="elsewhere")
    method: str = method_option()
    out: Path = option(flag="--out", help="Run folder; an existing one is resumed.")
    concurrency: int = concurrency_option()
    max_in_flight: int | None = max_in_flight_option()
    protocol: str = protocol_option()
    scenes: tuple[str, ...] = option(
        default=(),
        flag="--scenes",
        help="Only these scenes (repeat the flag or separate with commas).",
        recorded=True,
        form="many",
    )
    episodes: tuple[str, ...] = option(
        default=(),
        flag="--episodes",
        help="Only these episode ids (repeat or comma-separate).",
        recorded=True,
        form="many",
    )
    limit: int | None = option(
        default=None, flag="--limit", help="At most N episodes.", check=at_least_one, recorded=True
    )
    seed: int = option(
        default=0,
        flag="--seed",
        help="Run seed (each episode's seed derives from it).",
        recorded=True,
        resume="compared",
    )
    official_layout: bool = option(
        default=False,
        flag="--official-layout",
        help="Also write predict.json, log.json, STL.json per episode.",
        recorded=True,
    )
    closed_loop: bool = option(
        default=False,
        flag="--closed-loop",
        help="Run in the synthetic world (closed loop) instead of replay.",
        resume="elsewhere",
    )
    force: bool = option(
        default=False, flag="--force", help="Continue a run folder made with other settings."
    )
    progress: bool = progress_option()
    agent_options: Mapping[str, Any] = agent_options_option()

    translator_llm: str | None = option(
        default=None,
        flag="--translator-llm",
        help="T-araVLN's translator model (--method tara or translate=true); default: the "
        "--llm model.",
        resume="elsewhere",
    )
    instruction: str = option(
        default="instruction",
        flag="--instruction",
        help="Which instruction the agents get: instruction (the original) or an A2A-MI variant "
        "MIa, MIn, MIv (made by agrivln data mistakes).",
        check=_known_instruction,
        recorded=True,
        resume="compared",
    )
    prompts: Path | None = option(
        default=None,
        flag="--prompts",
        help="Folder of your own prompt files: NAME.txt replaces the shipped template NAME "
        "(agrivln prompts lists them); their hashes are compared on resume.",
        recorded=True,
    )

    ray: bool = option(
        default=False,
        flag="--ray",
        help="Play the episodes on a pool of Ray actors on a cluster (--ray-address, else "
        "RAY_ADDRESS, else a local one); this process stays the only writer of the run "
        "folder. Needs pip install 'agrivln[ray]'.",
    )
    ray_address: str | None = option(
        default=None,
        flag="--ray-address",
        help="The Ray cluster to join (for example ray://head:10001 or auto); implies --ray.",
    )
    ray_workers: int | None = option(
        default=None,
        flag="--ray-workers",
        help="With --ray: the episode actors (one CPU each), each playing its share of the "
        "--concurrency episodes at once (default: as many as the cluster's free CPUs, at "
        "most the concurrency).",
        check=_worker_count,
    )
    ray_runtime_env: Path | None = option(
        default=None,
        flag="--ray-runtime-env",
        help="With --ray: a JSON file of the Ray runtime environment of the run's actors: "
        "working_dir, pip, env_vars (for clusters where agrivln or a key is missing).",
        metavar="FILE",
    )
    replicas: int | None = option(
        default=None,
        flag="--replicas",
        help="With --ray: load each hf: model N times, as Ray actors; calls go to the least "
        "busy replica.",
        check=at_least_one,
    )
    replica_gpus: float = option(
        default=1.0,
        flag="--replica-gpus",
        help="GPUs per replica (fractions share a GPU, 0 runs on CPU).",
        check=non_negative,
    )
    fit_cache: Path | None = dataclasses.field(default=None)
    """Where ``blind``'s fit (``--agent-option fit=DIR``) is kept and reused while DIR, the
    protocol's settings and the fit's code stay the same (`agrivln.agents.fit_blind_steps`'s
    ``cache``; the demo passes its cache); ``None``: fitted at every run (not a flag)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.ray_address is not None:
            object.__setattr__(self, "ray", True)
        object.__setattr__(self, "scenes", split_values(tuple(self.scenes)))
        object.__setattr__(self, "episodes", split_values(tuple(self.episodes)))

    @property
    def requests_in_flight(self) -> int:
        """The per-backend request bound: ``max_in_flight``, else the concurrency."""
        return self.max_in_flight if self.max_in_flight is not None else self.concurrency

    def problems(self) -> list[str]:
        """Every setting that fails its check, as ``"<flag> <problem>"``."""
        problems = option_problems(self)
        if self.replicas is not None and not self.ray:
            problems.append("--replicas needs --ray (the replicas are Ray actors)")
        for flag, value in (
            ("--ray-workers", self.ray_workers),
            ("--ray-runtime-env", self.ray_runtime_env),
        ):
            if value is not None and not self.ray:
                problems.append(f"{flag} needs --ray (it sets up the Ray actors)")
        workers = self.ray_workers
        if workers is not None and workers > self.concurrency:
            problems.append(
                f"--ray-workers {workers} is more than --concurrency {self.concurrency}: an "
                "actor would have no episode to play; lower --ray-workers or raise --concurrency"
            )
        elif workers is not None and workers > self.requests_in_flight:
            problems.append(
                f"--ray-workers {workers} needs at least one request in flight per actor, but "
                f"--max-in-flight is {self.requests_in_flight}: raise --max-in-flight or lower "
                "--ray-workers"
            )
        return problems

    def config_record(self) -> dict[str, Any]:
        """The manifest's ``config``: every recorded setting under its field's name."""
        from agrivln.evaluation._files import jsonable

        return {k: jsonable(v) for k, v in recorded_settings(self).items()}


CONFIG_DEFAULTS: dict[str, Any] = {
    f.name: f.default
    for f, opt in declared_options(EvalOptions)
    if opt.recorded and f.default is not dataclasses.MISSING
}
"""The default of each recorded setting that has one: a run folder made before a setting
existed resumes as if it had been made with that setting's default."""

RUNTIME_KEYS: frozenset[str] = frozenset(
    f.name for f, opt in declared_options(EvalOptions) if opt.resume == "runtime"
)
"""``config`` keys that change how a run goes, not what it answers; not compared on resume.

Derived from [`EvalOptions`][]. Selection keys (``scenes``, ``episodes``, ``limit``) are
among them so that a run can be continued, or shared between runners, by episode ranges.
"""
