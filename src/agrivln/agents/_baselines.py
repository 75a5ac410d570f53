"""The baselines that rule things out: a blind timer and the expert.

- ``blind`` never looks and never reads: FORWARD for k steps, then STOP. A world (or a
  benchmark) in which it scores well can be solved without eyes or words. Its k is given
  (``steps=K``) or fitted (``fit=DIR``): the k with the best replay SR on another dataset,
  found by `fit_blind_steps` with the protocol's own sessions (kept in a cache folder when
  given one, and reused while the dataset, the protocol's settings and the fit's code stay
  the same).
- ``expert`` answers what the episode's labels say: in replay the label at the frame's time
  (the action after a ``[WAIT]``, which the judge accepts; `agrivln.protocol.expected_action`),
  so it scores exactly as the protocol scores the recording itself; in closed loop the
  labelled actions one step after the other without the waits, which walk the planned route
  exactly. It is the ceiling of each table.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from agrivln._time import STEP_MS
from agrivln.actions import Action
from agrivln.agents._base import Decision, EpisodeStart
from agrivln.agents._methods import BaseAgentRecord, _BaseAgent
from agrivln.agents._options import AgentOptions
from agrivln.agents._record import DeclaredRecord
from agrivln.data import LabelInterval, Observation
from agrivln.models import NO_USAGE

if TYPE_CHECKING:
    from agrivln.data import Dataset
    from agrivln.protocol import ProtocolConfig

__all__ = ["BlindAgent", "BlindFit", "ExpertAgent", "fit_blind_steps"]

MAX_BLIND_STEPS = 1000
"""The longest timer the fit tries and ``steps=K`` accepts (200 s of walking)."""


class BlindRecord(BaseAgentRecord):
    """The blind timer: also its k."""

    blind_steps: int
    """FORWARD steps before STOP."""


class BlindAgent(_BaseAgent):
    """FORWARD for ``steps`` steps, then STOP: it neither looks at a frame nor reads a word."""

    method = "blind"

    def __init__(self, *, steps: int, options: AgentOptions | None = None) -> None:
        super().__init__(options=options)
        if not 0 <= steps <= MAX_BLIND_STEPS:
            raise ValueError(f"agent option steps={steps}: choose 0 to {MAX_BLIND_STEPS}")
        self.steps = steps

    async def start(self, episode_start: EpisodeStart) -> None:
        """Nothing to prepare (the instruction is not read)."""
        self._begin(episode_start)

    async def act(self, observation: Observation) -> Decision:
        """FORWARD while fewer than ``steps`` steps were taken, then STOP."""
        self._require_started()
        action = Action.FORWARD if self.steps_taken < self.steps else Action.STOP
        self.steps_taken += 1
        return Decision(action=action, raw_text="", usage=NO_USAGE)

    _record_model: ClassVar[type[DeclaredRecord]] = BlindRecord

    def _record_fields(self) -> dict[str, Any]:
        """As for every agent, plus the timer's ``blind_steps``."""
        record = super()._record_fields()
        record["blind_steps"] = self.steps
        return record


class ExpertAgent(_BaseAgent):
    """The episode's expert, from its labels (module docstring)."""

    method = "expert"

    def __init__(
        self, *, labels: Sequence[LabelInterval], options: AgentOptions | None = None
    ) -> None:
        super().__init__(options=options)
        if not labels:
            raise ValueError("method 'expert' needs the episode's labels (label.json)")
        self.labels = tuple(labels)
        walked: list[Action] = []
        for interval in self.labels:
            if interval.action in (Action.WAIT, Action.STOP):
                continue
            walked += [interval.action] * ((interval.end_ms - interval.start_ms) // STEP_MS)
        self._route = tuple(walked)

    async def start(self, episode_start: EpisodeStart) -> None:
        """Nothing to prepare."""
        self._begin(episode_start)

    async def act(self, observation: Observation) -> Decision:
        """The labelled action now (replay), or the next action of the route (closed loop)."""
        from agrivln.protocol import expected_action

        self._require_started()
        action: Action
        if observation.extra.get("closed_loop") is True:
            i = self.steps_taken
            action = self._route[i] if i < len(self._route) else Action.STOP
        else:
            action = expected_action(self.labels, observation.time_ms)
        self.steps_taken += 1
        return Decision(action=action, raw_text="", usage=NO_USAGE)


@dataclass(frozen=True)
class BlindFit:
    """The timer fitted on a dataset: the k with the best replay SR there.

    Attributes:
        steps: k (FORWARD steps before STOP).
        sr: the mean replay SR k reached on the dataset.
        dataset: the dataset's folder (resolved).
        fingerprint: its `agrivln.data.dataset_fingerprint`.
        episodes: the episodes it was fitted on.
        protocol: the protocol preset of the replay.
        reused: taken from the cache folder (an earlier fit of the same dataset, settings
            and code), not fitted again; not recorded.
    """

    steps: int
    sr: float
    dataset: str
    fingerprint: str
    episodes: int
    protocol: str
    reused: bool = False

    def to_record(self) -> dict[str, Any]:
        """JSON-ready (the run's manifest keeps it under ``config.blind_fit``)."""
        return {
            "steps": self.steps,
            "replay_sr": round(self.sr, 4),
            "dataset": self.dataset,
            "fingerprint": self.fingerprint,
            "episodes": self.episodes,
            "protocol": self.protocol,
        }


def fit_blind_steps(
    dataset: str | Path, protocol: str = "a2a", *, cache: Path | None = None
) -> BlindFit:
    """The k with the best mean replay SR on ``dataset`` (ties: the smallest k), each k
    scored with `agrivln.protocol.ReplaySession` as an eval run would (frames are not
    needed: a dataset of labels alone will do).

    With ``cache`` (a folder), the fit is kept there in a file named by
    `blind_fit_key` and a later call with the same key takes it from there instead of
    fitting again (`BlindFit.reused`); a kept file that does not hold what a fit of this
    dataset would (another key, fingerprint, episode count or preset, a k or SR out of
    range, not JSON) is fitted again and written anew. A cache that cannot be written leaves
    the fit as good, only not kept.

    Raises:
        ValueError: the folder holds no usable episode.
        agrivln.data.DatasetError: the folder is not a dataset.
    """
    from agrivln.data import dataset_fingerprint, load_dataset
    from agrivln.protocol import ProtocolConfig

    config = ProtocolConfig.preset(protocol)
    data = load_dataset(dataset, config=config, require_frames=False)
    if not data.episodes:
        raise ValueError(f"agent option fit={dataset}: no usable episode there to fit on")
    fingerprint = dataset_fingerprint(data)
    where = str(Path(dataset).resolve())
    key = blind_fit_key(fingerprint, config)
    kept = cache / f"blind-fit-{key[:32]}.json" if cache is not None else None
    if kept is not None:
        found = _kept_fit(kept, key, fingerprint, len(data.episodes), config.name)
        if found is not None:
            return replace(found, dataset=where, reused=True)
    steps, sr = _best_steps(data, config)
    fit = BlindFit(steps, sr, where, fingerprint, len(data.episodes), config.name)
    if kept is not None:
        _keep_fit(kept, key, fit)
    return fit


def _best_steps(data: Dataset, config: ProtocolConfig) -> tuple[int, float]:
    """``(k, mean replay SR)`` of the best timer on ``data`` (ties: the smallest k)."""
    from agrivln.protocol import ReplaySession

    longest = max(len(config.decision_times_ms(e.t_stop_ms)) for e in data.episodes)
    best_k, best_sr = 0, -1.0
    for k in range(min(longest + 1, MAX_BLIND_STEPS + 1)):
        total = 0
        for episode in data.episodes:
            session = ReplaySession(episode, config)
            taken = 0
            while not session.finished:
                session.submit(Action.FORWARD if taken < k else Action.STOP)
                taken += 1
            total += session.score().sr
        sr = total / len(data.episodes)
        if sr > best_sr:
            best_k, best_sr = k, sr
    return best_k, best_sr


def _fit_code_digest(package: Path | None = None) -> str:
    """A SHA-256 of the source a fit's answer depends on, in the agrivln ``package`` folder
    (the installed one by default): this module (the timer and the search), the protocol
    package (the replay sessions and their scores), the actions and the step time. An edit to
    any of them, released or not, makes every kept fit stale."""
    package = package or Path(__file__).resolve().parent.parent
    files = [
        package / "agents" / "_baselines.py",
        package / "actions.py",
        package / "_time.py",
        *sorted((package / "protocol").glob("*.py")),
    ]
    digest = hashlib.sha256()
    for path in files:
        name = path.relative_to(package).as_posix()
        digest.update(name.encode("utf-8") + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def blind_fit_key(fingerprint: str, config: ProtocolConfig) -> str:
    """What a kept blind fit is valid for, as a SHA-256: the dataset's
    `agrivln.data.dataset_fingerprint` (its episodes, labels and instructions), every setting
    of the protocol ``config``, and the code of the fit (`_fit_code_digest`)."""
    text = json.dumps(
        {"fingerprint": fingerprint, "protocol": repr(config), "code": _fit_code_digest()},
        sort_keys=True,
    )
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _kept_fit(
    path: Path, key: str, fingerprint: str, episodes: int, protocol: str
) -> BlindFit | None:
    """The fit kept at ``path`` when it is one of this key, checked field by field; ``None``
    when there is none or it holds anything else."""
    from agrivln._bounded import loads_checked, read_bytes_bounded
    from agrivln._limits import MAX_JSON_FILE_BYTES

    try:
        value = loads_checked(read_bytes_bounded(path, MAX_JSON_FILE_BYTES))
    except (OSError, ValueError):
        return None
    if not isinstance(value, dict) or value.get("key") != key:
        return None
    steps, sr = value.get("steps"), value.get("sr")
    if (
        not isinstance(steps, int)
        or isinstance(steps, bool)
        or not 0 <= steps <= MAX_BLIND_STEPS
        or not isinstance(sr, int | float)
        or isinstance(sr, bool)
        or not 0.0 <= sr <= 1.0
        or value.get("fingerprint") != fingerprint
        or value.get("episodes") != episodes
        or value.get("protocol") != protocol
    ):
        return None
    return BlindFit(steps, float(sr), "", fingerprint, episodes, protocol)


def _keep_fit(path: Path, key: str, fit: BlindFit) -> None:
    """Write ``fit`` at ``path`` (whole or not at all); a cache that cannot be written is
    left alone (the fit stands, it is only made again next time)."""
    from agrivln._atomic import write_atomic

    record = {
        "key": key,
        "steps": fit.steps,
        "sr": fit.sr,
        "fingerprint": fit.fingerprint,
        "episodes": fit.episodes,
        "protocol": fit.protocol,
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, json.dumps(record, indent=2) + "\n", durable=False)
    except OSError:
        pass
