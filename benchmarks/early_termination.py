"""Early termination: decision calls the runner makes against those of the full official loop
(spec §2: every 0.2 s until floor(t) >= T_stop + 0.4 or the third STOP), on the same answers,
and a check that every score is identical.

    python benchmarks/early_termination.py [--episodes 1560]

Answers are a pure function of (episode, time), so the full loop can be replayed exactly.
"""

from __future__ import annotations

import argparse
import asyncio
import random
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _synthetic import ExpertAgent, expert_answer, make_episodes, open_run

from agrivln.actions import Action
from agrivln.evaluation import evaluate_async
from agrivln.protocol import Answer, ProtocolConfig, score_episode


def full_loop(episode, noise: float, config: ProtocolConfig) -> list[Answer]:
    answers, stops = [], 0
    for t in config.decision_times_ms(episode.t_stop_ms):
        rng = random.Random(f"{episode.id}:{t}")
        action = expert_answer(episode, t, noise, rng)
        answers.append(Answer(t, action))
        stops += action is Action.STOP
        if stops >= config.stop_answers_to_end:
            break
    return answers


async def one(episodes, noise: float, preset: str) -> tuple[int, int, int, float, int]:
    config = ProtocolConfig.preset(preset)
    with tempfile.TemporaryDirectory() as tmp:
        store = open_run(tmp, len(episodes), "expert", config, {"noise": noise})
        summary = await evaluate_async(
            episodes,
            lambda e: ExpertAgent(e, noise),
            store=store,
            concurrency=16,
            protocol=config,
            progress=False,
            handle_signals=False,
        )
        rows = {r.episode: r.to_json() for r in store.read_results()}
    full_calls, mismatches, sr = 0, 0, 0.0
    for episode in episodes:
        answers = full_loop(episode, noise, config)
        full_calls += len(answers)
        expected = score_episode(episode.labels, episode.length_m, answers, config=config)
        row = rows[episode.id]
        mismatches += any(row[k] != v for k, v in expected.to_record().items())
        sr += expected.sr
    return summary.decision_calls, full_calls, mismatches, sr / len(episodes), len(episodes)


async def main(n: int) -> None:
    episodes = make_episodes(n)
    print("| preset | answers | SR | runner calls | full-loop calls | saved | score mismatches |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for preset in ("a2a", "a2a-tara"):
        for noise, name in (
            (0.05, "expert, 5% noise"),
            (0.3, "expert, 30% noise"),
            (1.0, "uniform random"),
        ):
            calls, full, bad, sr, _ = await one(episodes, noise, preset)
            print(
                f"| {preset} | {name} | {sr:.2f} | {calls:,} | {full:,} | "
                f"{1 - calls / full:.1%} | {bad} |"
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1560)
    args = parser.parse_args()
    asyncio.run(main(args.episodes))
