"""The end of a live run: its figures ([`LiveSummary`][]) and the record's last files
(the official layout, the score, the run record, ``live.json``)."""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agrivln.actions import Action
from agrivln.data import Episode
from agrivln.evaluation import LiveSection, Manifest, jsonable
from agrivln.live._commands import WATCHDOG_CAUSES
from agrivln.live._latency import summarize
from agrivln.live._options import LiveOptions
from agrivln.live._record import LiveRecorder
from agrivln.live._sinks import command_failures
from agrivln.live._world import WorldRobot
from agrivln.options import recorded_settings

if TYPE_CHECKING:
    from agrivln.live._loop import _Loop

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


def live_episode(
    recorder: LiveRecorder, info: Mapping[str, Any], labels: list | None
) -> Episode:
    """The one episode of a live run, as the dataset folder of its record holds it (its label
    only when the expert's is known)."""
    from agrivln.data import LabelInterval

    parsed = []
    for item in labels or []:
        start, end = item["time_range"]
        parsed.append(LabelInterval(Action(item["action"]), round(start * 1000), round(end * 1000)))
    quantity = info.get("subtask_quantity")
    return Episode(
        id=recorder.episode_id,
        scene=str(info.get("scene", "live")),
        instruction=str(info["instruction"]),
        labels=tuple(parsed),
        length_m=info.get("length"),
        subtask_quantity=quantity if isinstance(quantity, int) else None,
    )


def live_manifest(
    options: LiveOptions,
    recorder: LiveRecorder,
    info: Mapping[str, Any],
    labels: list | None,
    protocol: Any,
    agent: Any,
    model_specs: Mapping[str, str | None],
) -> Manifest:
    """The run folder's manifest of a live run: its one-episode dataset, the method and its
    models, the protocol preset and the live settings (``config``)."""
    from agrivln.data import dataset_fingerprint
    from agrivln.evaluation import build_manifest

    episode = live_episode(recorder, info, labels)
    return build_manifest(
        dataset_path=recorder.dataset_dir,
        dataset_fingerprint=dataset_fingerprint([episode]),
        dataset_episodes=1,
        method=options.method,
        models={"llm": model_specs.get("llm"), "vlm": model_specs.get("vlm")},
        protocol=protocol,
        config={"live": True, **recorded_settings(options)},
        prompt_hashes=dict(agent.prompt_hashes),
        closed_loop=isinstance(options.source, str) and options.source.startswith("world:"),
    )


def finish_record(
    loop: _Loop,
    store: Any,
    recorder: LiveRecorder,
    world: WorldRobot | None,
    info: Mapping[str, Any],
    labels: list | None,
    protocol: Any,
    agent: Any,
    source: Any,
) -> LiveSummary:
    """Write the record: padding frames (world), official files, the score, the run record."""
    from agrivln.evaluation import (
        build_episode,
        judge_step,
        subtask_entries,
        write_official_episode,
    )
    from agrivln.evaluation._files import write_json_atomic
    from agrivln.protocol import Answer, StateRecord

    steps = loop.steps
    step_ms = loop.step_ms
    if world is not None and labels is not None:
        # The episode must cover the decision loop of its label (agrivln data check):
        # after the run the robot stands still, and its camera sees what it saw last.
        from agrivln.world import frame_times_ms

        plan = world.plan  # the labels are its label_list()
        times = frame_times_ms(plan.t_stop_ms, plan.labels[-1].end_ms)
        needed = [t for t in times if t >= len(steps) * step_ms]
        still = world.render_still(len(needed))
        now = time.time()
        for t, jpeg in zip(needed, still, strict=True):
            recorder.frame(t, jpeg, now)
    answers = [Answer(s.time_ms, s.action) for s in steps]
    subtask_list = [entry.to_json() for entry in subtask_entries(agent)]
    states: list[StateRecord] = []
    if subtask_list:
        states.append(StateRecord(0, ("pending",) * len(subtask_list)))
    for s in steps:
        if s.status in ("answered", "unreadable") and s.subtask_states is not None:
            states.append(StateRecord(s.time_ms + step_ms, tuple(s.subtask_states)))
    write_official_episode(
        recorder.root / "official" / recorder.episode_id,
        answers,
        states,
        subtask_list or None,
        thoughts=[s.thought or "" for s in steps],
    )
    score = None
    closed = None
    episode = live_episode(recorder, info, labels)
    if labels is not None:
        from agrivln.data import load_episode
        from agrivln.protocol import score_episode

        episode = load_episode(recorder.episode_dir, config=protocol)
        score = score_episode(
            episode.labels, episode.length_m, answers, states, len(subtask_list) or None, protocol
        )
        for s in steps:
            judge_step(s, episode.labels)
    if world is not None:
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
            steps=len(steps),
            success_distance_m=world.constants.success_distance_m,
        )
        closed = {**metrics.to_dict(), "final_pose": [round(v, 4) for v in final]}
    watchdog_stops = [s.to_record() for s in loop.watchdog.stops]
    latency = {
        "frame_age": summarize(loop.frame_age_s).to_record(),
        "model": summarize(loop.model_s).to_record(),
        "end_to_end": summarize(loop.end_to_end_s).to_record(),
    }
    reports = [s.report() for s in loop.sinks]
    sink_stats = [r.to_record() for r in reports if r.checked]
    summary = LiveSummary(
        record=recorder.root,
        episode_id=recorder.episode_id,
        steps=len(steps),
        answered=sum(1 for s in steps if s.status in ("answered", "unreadable")),
        commands=len(loop.commands),
        watchdog_stops=watchdog_stops,
        latency=latency,
        frames_produced=source.frames.produced,
        frames_dropped=source.frames.dropped,
        ended_by=loop.ended_by,
        sinks=sink_stats,
        score=None if score is None else dict(score.to_record()),
        closed_loop=closed,
        error=loop.error,
        command_failures=command_failures(reports),
    )
    live = LiveSection.model_validate(
        jsonable(
            {
                **summary.to_record(),
                "source": source.description,
                "budget_ms": loop.options.budget_ms,
                "command_hz": loop.options.command_hz,
                "speeds": {
                    "forward_m_s": loop.options.speeds.forward_m_s,
                    "turn_rate_deg_s": loop.options.speeds.turn_rate_deg_s,
                },
                "commands_by_cause": _count(c.cause for c in loop.commands),
                "watchdog_causes": sorted(WATCHDOG_CAUSES),
                "mcap": {"file": "live.mcap", "messages": dict(recorder.mcap.counts)},
                "world": world.record() if world is not None else None,
            }
        )
    )
    write_json_atomic(recorder.root / "live.json", live.to_json(), indent=2)
    record = build_episode(
        episode,
        method=loop.options.method,
        agent=agent,
        steps=steps,
        score=score,
        closed_loop=closed,
        error=loop.error,
        live=live,
    )
    store.record_episode(record)
    store.set_status("interrupted" if loop.ended_by == "signal" else "finished")
    return summary
def _count(items: Iterable[str]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[item] = counts.get(item, 0) + 1
    return counts
