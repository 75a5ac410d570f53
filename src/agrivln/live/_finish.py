"""The end of a live run: its figures ([`LiveSummary`][]) and the record's last files
(the padding frames of a world run, the official layout, the score, ``live.json``, the
episode record), made from what the loop kept (`LiveLoop`)."""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agrivln.data import Episode, load_episode
from agrivln.evaluation import (
    LiveSection,
    Manifest,
    RunStore,
    StepRecord,
    build_episode,
    build_manifest,
    jsonable,
    judge_step,
    subtask_entries,
    write_official_episode,
)
from agrivln.live._commands import WATCHDOG_CAUSES
from agrivln.live._latency import summarize
from agrivln.live._loop import LiveLoop
from agrivln.live._record import LiveRecorder
from agrivln.live._setup import LiveSetup
from agrivln.live._sinks import SinkReport, command_failures
from agrivln.live._world import WorldRobot
from agrivln.options import recorded_settings
from agrivln.protocol import Answer, EpisodeScore, StateRecord, score_episode

__all__ = ["LiveSummary", "finish_record", "live_episode", "live_manifest"]


@dataclass
class LiveSummary:
    """What a live run did (also written to ``live.json`` and the episode record)."""

    record: Path
    episode_id: str
    steps: int
    answered: int
    commands: int
    watchdog_stops: list[dict[str, Any]]
    latency: dict[str, dict[str, Any]]
    frames_produced: int
    frames_dropped: int
    ended_by: str
    sinks: list[dict[str, Any]]
    score: dict[str, Any] | None = None
    closed_loop: dict[str, Any] | None = None
    error: str | None = None
    command_failures: list[str] = field(default_factory=list)
    """One sentence per sink through which the robot could not be commanded (it delivered
    nothing, lost more than `MAX_FAILED_SHARE` of its sends, or never
    delivered the final stop): such a run fails (``agrivln live`` exits 3)."""

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "episode": self.episode_id,
            "steps": self.steps,
            "answered": self.answered,
            "commands": self.commands,
            "watchdog_stops": self.watchdog_stops,
            "latency": self.latency,
            "frames_produced": self.frames_produced,
            "frames_dropped": self.frames_dropped,
            "ended_by": self.ended_by,
            "sinks": self.sinks,
            "command_failures": self.command_failures,
            "error": self.error,
        }

    def text(self) -> str:
        """The figures printed at the end of a run."""
        names = {
            "frame_age": "frame age at decision",
            "model": "model latency",
            "end_to_end": "end to end (frame to command)",
        }
        lines = [
            f"live: {self.steps} step(s), {self.answered} answered, {self.commands} command(s); "
            f"ended by {self.ended_by}",
        ]
        for key, label in names.items():
            figure = self.latency[key]
            if figure["n"]:
                lines.append(
                    f"  {label}: p50 {figure['p50_ms']:.0f} ms, p95 {figure['p95_ms']:.0f} ms, "
                    f"max {figure['max_ms']:.0f} ms (n={figure['n']})"
                )
            else:
                lines.append(f"  {label}: none measured")
        lines.append(
            f"  frames: {self.frames_produced} produced, {self.frames_dropped} dropped (stale)"
        )
        causes: dict[str, int] = {}
        for stop in self.watchdog_stops:
            causes[stop["cause"]] = causes.get(stop["cause"], 0) + 1
        shown = ", ".join(f"{n} {c}" for c, n in causes.items()) or "none"
        lines.append(f"  watchdog stops: {len(self.watchdog_stops)} ({shown})")
        if self.score is not None:
            lines.append(
                f"  score against the world's expert label: SR {self.score.get('sr')}, "
                f"NE {self.score.get('ne_m')} m ({self.score.get('outcome')})"
            )
        for sink in self.sinks:
            lines.append(
                f"  sink {sink['sink']}: {sink['delivered']} of {sink['commands']} command(s) "
                f"delivered, {sink['failed']} of {sink['sends']} send(s) failed"
            )
        if self.error:
            lines.append(f"  error: {self.error}")
        for failure in self.command_failures:
            lines.append(f"  robot not commanded: {failure}")
        lines.append(f"  record: {self.record}")
        return "\n".join(lines)


def live_episode(setup: LiveSetup) -> Episode:
    """The one episode of a live run, as the dataset folder of its record holds it (its label
    only when the expert's is known)."""
    quantity = setup.info.get("subtask_quantity")
    return Episode(
        id=setup.episode_id,
        scene=setup.scene,
        instruction=setup.instruction,
        labels=setup.labels or (),
        length_m=setup.info.get("length"),
        subtask_quantity=quantity if isinstance(quantity, int) else None,
    )


def live_manifest(
    setup: LiveSetup, recorder: LiveRecorder, model_specs: Mapping[str, str | None]
) -> Manifest:
    """The run folder's manifest of a live run: its one-episode dataset, the method and its
    models, the protocol preset and the live settings (``config``)."""
    from agrivln.data import dataset_fingerprint

    return build_manifest(
        dataset_path=recorder.dataset_dir,
        dataset_fingerprint=dataset_fingerprint([live_episode(setup)]),
        dataset_episodes=1,
        method=setup.options.method,
        models={"llm": model_specs.get("llm"), "vlm": model_specs.get("vlm")},
        protocol=setup.protocol,
        config={"live": True, **recorded_settings(setup.options)},
        prompt_hashes=dict(setup.agent.prompt_hashes),
        closed_loop=setup.world is not None,
    )


def finish_record(
    loop: LiveLoop, store: RunStore, recorder: LiveRecorder, reports: Sequence[SinkReport]
) -> LiveSummary:
    """Write the record's last files and return the run's figures.

    Args:
        loop: the loop, ended (its steps, commands, stops and latencies).
        store: the run folder, opened.
        recorder: the record, still open.
        reports: what each sink did, read after it closed.
    """
    setup = loop.setup
    if setup.world is not None and setup.labels is not None:
        _pad_world_frames(setup.world, recorder, len(loop.steps) * loop.step_ms)
    answers, states, subtask_list = _official_answers(loop)
    write_official_episode(
        recorder.root / "official" / recorder.episode_id,
        answers,
        states,
        subtask_list or None,
        thoughts=[s.thought or "" for s in loop.steps],
    )
    episode, score = _score(loop, recorder, answers, states, len(subtask_list) or None)
    closed = _closed_loop(loop, setup.world)
    summary = _summary(loop, recorder, reports, score, closed)
    live = _live_section(loop, recorder, summary)
    recorder.write_live(live.to_json())
    store.record_episode(
        build_episode(
            episode,
            method=setup.options.method,
            agent=setup.agent,
            steps=loop.steps,
            score=score,
            closed_loop=closed,
            error=loop.error,
            live=live,
        )
    )
    store.set_status("interrupted" if loop.ended_by == "signal" else "finished")
    return summary


def _pad_world_frames(world: WorldRobot, recorder: LiveRecorder, after_ms: int) -> None:
    """The frames the episode still needs to cover the decision loop of its label (``agrivln
    data check``): after the run the robot stands still, and its camera sees what it saw
    last."""
    from agrivln.world import frame_times_ms

    plan = world.plan
    needed = [t for t in frame_times_ms(plan.t_stop_ms, plan.labels[-1].end_ms) if t >= after_ms]
    now = time.time()
    for t, jpeg in zip(needed, world.render_still(len(needed)), strict=True):
        recorder.frame(t, jpeg, now)


def _official_answers(
    loop: LiveLoop,
) -> tuple[list[Answer], list[StateRecord], list[dict[str, Any]]]:
    """The answers, the subtask state records (each at its step's time plus one step) and
    the Subtask List, as the official layout and the scoring take them."""
    answers = [Answer(s.time_ms, s.action) for s in loop.steps]
    subtask_list = [entry.to_json() for entry in subtask_entries(loop.agent)]
    states: list[StateRecord] = []
    if subtask_list:
        states.append(StateRecord(0, ("pending",) * len(subtask_list)))
    for s in loop.steps:
        if s.status in ("answered", "unreadable") and s.subtask_states is not None:
            states.append(StateRecord(s.time_ms + loop.step_ms, tuple(s.subtask_states)))
    return answers, states, subtask_list


def _score(
    loop: LiveLoop,
    recorder: LiveRecorder,
    answers: list[Answer],
    states: list[StateRecord],
    subtasks: int | None,
) -> tuple[Episode, EpisodeScore | None]:
    """The episode as recorded and, when its label is known, its score by the A2A rules (the
    function ``rescore`` uses), each step judged against the label."""
    if loop.setup.labels is None:
        return live_episode(loop.setup), None
    episode = load_episode(recorder.episode_dir, config=loop.protocol)
    score = score_episode(
        episode.labels, episode.length_m, answers, states, subtasks, loop.protocol
    )
    for step in loop.steps:
        judge_step(step, episode.labels)
    return episode, score


def _closed_loop(loop: LiveLoop, world: WorldRobot | None) -> dict[str, Any] | None:
    """The closed-loop metrics of a world run (where the robot went against the expert)."""
    if world is None:
        return None
    from agrivln.world import closed_loop_metrics

    task = world.plan
    trajectory = [tuple(p) for p in loop.trajectory] or [tuple(world.pose)]
    final = tuple(world.pose)
    metrics = closed_loop_metrics(
        [*trajectory, final],
        tuple(tuple(p) for p in task.world()["expert_path"]),
        task.route.goal,
        loop.stop_answers > 0,
        collisions=world.collisions,
        steps=len(loop.steps),
        success_distance_m=world.constants.success_distance_m,
    )
    return {**metrics.to_dict(), "final_pose": [round(v, 4) for v in final]}


def _summary(
    loop: LiveLoop,
    recorder: LiveRecorder,
    reports: Sequence[SinkReport],
    score: EpisodeScore | None,
    closed: dict[str, Any] | None,
) -> LiveSummary:
    steps: list[StepRecord] = loop.steps
    return LiveSummary(
        record=recorder.root,
        episode_id=recorder.episode_id,
        steps=len(steps),
        answered=sum(1 for s in steps if s.status in ("answered", "unreadable")),
        commands=len(loop.commands),
        watchdog_stops=[s.to_record() for s in loop.watchdog.stops],
        latency={
            "frame_age": summarize(loop.frame_age_s).to_record(),
            "model": summarize(loop.model_s).to_record(),
            "end_to_end": summarize(loop.end_to_end_s).to_record(),
        },
        frames_produced=loop.source.frames.produced,
        frames_dropped=loop.source.frames.dropped,
        ended_by=loop.ended_by,
        sinks=[r.to_record() for r in reports if r.checked],
        score=None if score is None else dict(score.to_record()),
        closed_loop=closed,
        error=loop.error,
        command_failures=command_failures(reports),
    )


def _live_section(loop: LiveLoop, recorder: LiveRecorder, summary: LiveSummary) -> LiveSection:
    """``live.json``, also the episode record's ``live`` section."""
    options, world = loop.options, loop.setup.world
    return LiveSection.model_validate(
        jsonable(
            {
                **summary.to_record(),
                "source": loop.source.description,
                "budget_ms": options.budget_ms,
                "command_hz": options.command_hz,
                "speeds": {
                    "forward_m_s": options.speeds.forward_m_s,
                    "turn_rate_deg_s": options.speeds.turn_rate_deg_s,
                },
                "commands_by_cause": _count(c.cause for c in loop.commands),
                "watchdog_causes": sorted(WATCHDOG_CAUSES),
                "mcap": {"file": "live.mcap", "messages": dict(recorder.mcap.counts)},
                "world": world.record() if world is not None else None,
            }
        )
    )


def _count(items: Iterable[str]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[item] = counts.get(item, 0) + 1
    return counts
