"""Does an agent need its eyes and its words? The grounding benchmark on the world's held-out
seeds: baselines that cannot be doing the task beside the agents that should.

    python benchmarks/grounding.py --out /tmp/grounding            # the default: two sets
    python benchmarks/grounding.py --out /tmp/grounding-quick --quick
    python benchmarks/grounding.py --out /tmp/grounding --checkpoint v2=runs/v2/policy.onnx \\
        --method compact-nolang

Sets (``agrivln.world.HELD_OUT_SEEDS``, never trained on): 60 episodes at 640x360 of seed 303
and 60 at 320x180 of seed 9292, both ``--goals-per-layout 2`` (30 layouts, two goals each
from one start). ``--quick``: 12 episodes of seed 9292 at 320x180.

Agents: ``random``, ``blind`` (its timer fitted on a labels-only dataset of seed
``agrivln.world.BLIND_FIT_SEED``, 120 episodes), ``expert``, the shipped ``compact``, each
``--checkpoint NAME=PATH`` (``compact`` with that policy) and each ``--method M`` (a
registered method that needs no model, e.g. ``compact-nolang``).

Measured, per set and per scene, through ``agrivln eval``'s library call (``run_eval``: every
run is an ordinary, resumable run folder under ``--out/runs``):

- replay SR, NE, ISR (spec section 5);
- closed loop: success, SPL, collisions per metre walked and per episode;
- both goals of a layout reached (closed loop): the share of layouts whose every episode
  succeeds;
- the goal renamed (closed loop): each instruction names, in place of its goal, the other
  goal landmark of its layout; does the robot end within 2 m of where the world's expert
  stops for the named one (the episode's goal is that landmark's stop)? and within 2 m of the
  original goal?
- instructions swapped within a scene: each episode gets the instruction of the next episode
  of its scene kind (another layout); replay SR and closed-loop success against the episode's
  own labels and goal. An agent that follows its words drops; one that does not, does not.

The renamed and swapped runs are made for the agents that read (not random, blind, expert:
they ignore the words). A second call resumes: finished runs are read, not run again.
``--only NAME`` measures only the named agents (two calls side by side share one ``--out``);
``--skip-swapped`` leaves out the swapped-instruction runs. Ctrl-C or SIGTERM stops it (exit
130 or 143) with every finished episode kept.
Prints Markdown tables; writes ``summary.json`` and ``grounding.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agrivln.data import load_dataset
from agrivln.evaluation import EvalOptions, run_eval
from agrivln.report import load_run
from agrivln.world import BLIND_FIT_SEED, HELD_OUT_SEEDS, generate_dataset

BASELINES = ("random", "blind", "expert")
"""Agents that ignore the instruction: no renamed or swapped runs for them."""
GOALS_PER_LAYOUT = 2
FIT_EPISODES = 120


@dataclass(frozen=True)
class TestSet:
    """One held-out set: its seed, frame size and size."""

    seed: int
    size: tuple[int, int]
    episodes: int

    @property
    def name(self) -> str:
        return f"seed{self.seed}-{self.size[0]}x{self.size[1]}-{self.episodes}ep"


@dataclass(frozen=True)
class Agent:
    """An agent of the benchmark: a name in the tables, a method, its agent options."""

    name: str
    method: str
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def reads(self) -> bool:
        return self.method not in BASELINES


def default_sets(quick: bool) -> list[TestSet]:
    if quick:
        return [TestSet(HELD_OUT_SEEDS["320x180"], (320, 180), 12)]
    return [
        TestSet(HELD_OUT_SEEDS["640x360"], (640, 360), 60),
        TestSet(HELD_OUT_SEEDS["320x180"], (320, 180), 60),
    ]


def _complete(folder: Path, episodes: int) -> bool:
    marker = folder / ".complete"
    return marker.is_file() and marker.read_text() == str(episodes)


def ensure_data(folder: Path, seed: int, episodes: int, size: tuple[int, int], frames: bool,
                workers: int) -> Path:  # fmt: skip
    """Generate a dataset once (``.complete`` marks a finished one; an unfinished one is made
    again)."""
    if _complete(folder, episodes):
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    print(f"generating {folder.name} ...", file=sys.stderr, flush=True)
    generate_dataset(
        folder, episodes, seed=seed, size=size, workers=workers, progress=False,
        goals_per_layout=GOALS_PER_LAYOUT, frames=frames,
    )  # fmt: skip
    (folder / ".complete").write_text(str(episodes))
    return folder


def _copy_episode(source: Path, target: Path, info: dict[str, Any]) -> None:
    target.mkdir(parents=True)
    (target / "frames").symlink_to((source / "frames").resolve())
    shutil.copy(source / "label.json", target / "label.json")
    (target / "info.json").write_text(json.dumps(info, indent=2, ensure_ascii=False) + "\n")


def renamed_dataset(test: Path, out: Path) -> Path:
    """Each instruction names the other goal landmark of its layout in place of its own goal;
    the episode's goal (what closed-loop success is measured against) is where the world's
    expert stops for the named landmark. Frames are links."""
    if _complete(out, len(load_dataset(test).episodes)):
        return out
    shutil.rmtree(out, ignore_errors=True)
    episodes = load_dataset(test).episodes
    by_layout: dict[str, list[Any]] = defaultdict(list)
    for episode in episodes:
        by_layout[episode.extra["world"]["layout_id"]].append(episode)
    for group in by_layout.values():
        for episode in group:
            info = json.loads((test / episode.id / "info.json").read_text())
            world = info["world"]
            others = [e for e in group if e.id != episode.id]
            named_id = others[0].extra["world"]["goal_landmark_id"] if others else None
            named = next(
                (lm for lm in world["landmarks"] if lm["id"] == named_id and lm["stop"]), None
            )
            if named is None:  # a layout of one goal: the next landmark with a stop
                named = next(
                    lm for lm in world["landmarks"]
                    if lm["id"] != world["goal_landmark_id"] and lm["stop"]
                )  # fmt: skip
            info["instruction"] = info["instruction"].replace(world["goal_landmark"], named["name"])
            info["renamed_from"] = {"goal": world["goal"], "goal_landmark": world["goal_landmark"]}
            world["goal"] = named["stop"]
            world["goal_landmark"], world["goal_landmark_id"] = named["name"], named["id"]
            world.pop("words", None)  # the spans are those of the original text
            _copy_episode(test / episode.id, out / episode.id, info)
    (out / ".complete").write_text(str(len(episodes)))
    return out


def swapped_dataset(test: Path, out: Path) -> Path:
    """Each instruction is the next episode's of the same scene kind from another layout (a
    rotation); labels and world stay the episode's own. Frames are links."""
    episodes = load_dataset(test).episodes
    if _complete(out, len(episodes)):
        return out
    shutil.rmtree(out, ignore_errors=True)
    by_scene: dict[str, list[Any]] = defaultdict(list)
    for episode in episodes:
        by_scene[episode.scene].append(episode)
    for group in by_scene.values():
        for i, episode in enumerate(group):
            layout = episode.extra["world"]["layout_id"]
            rest = group[i + 1 :] + group[:i]
            other = next((e for e in rest if e.extra["world"]["layout_id"] != layout), None)
            if other is None:
                other = rest[0] if rest else episode
            info = json.loads((test / episode.id / "info.json").read_text())
            info["instruction"] = other.instruction
            info["instruction_from"] = other.id
            info["world"].pop("words", None)
            _copy_episode(test / episode.id, out / episode.id, info)
    (out / ".complete").write_text(str(len(episodes)))
    return out


class Interrupted(SystemExit):
    """A signal stopped a run: the benchmark ends with the run's exit code (130 or 143)."""


def run(agent: Agent, dataset: Path, out: Path, closed_loop: bool) -> list[dict[str, Any]]:
    """One resumable ``agrivln eval`` run; its scored rows.

    Raises:
        Interrupted: SIGINT or SIGTERM stopped the run (``run_eval`` catches them, keeps the
            finished episodes and returns): the benchmark stops there, the same command
            resumes it.
    """
    summary = run_eval(
        EvalOptions(
            dataset=dataset, method=agent.method, out=out, closed_loop=closed_loop,
            concurrency=1, progress=False, agent_options=dict(agent.options),
        )
    )  # fmt: skip
    if summary.interrupted:
        print(
            f"interrupted in {out}: its finished episodes are kept; run the same command "
            "again to go on",
            file=sys.stderr, flush=True,
        )  # fmt: skip
        raise Interrupted(summary.exit_code)
    return [dict(row) for row in load_run(out).rows]


def _mean(values: list[float]) -> float | None:
    return round(statistics.fmean(values), 4) if values else None


def replay_cell(rows: list[dict[str, Any]]) -> dict[str, Any]:
    scored = [r for r in rows if r.get("error") is None and r.get("sr") is not None]
    isr = [(r["isr_done"], r["isr_total"]) for r in scored if r.get("isr_total")]
    return {
        "n": len(scored),
        "sr": _mean([r["sr"] for r in scored]),
        "ne_m": _mean([r["ne_m"] for r in scored]),
        "isr": None if not isr else round(sum(d for d, _ in isr) / sum(t for _, t in isr), 4),
    }


def closed_cell(rows: list[dict[str, Any]]) -> dict[str, Any]:
    scored = [r for r in rows if r.get("error") is None and r.get("cl_success") is not None]
    metres = sum(r["cl_path_length_m"] for r in scored)
    collisions = sum(r["cl_collisions"] for r in scored)
    return {
        "n": len(scored),
        "success": _mean([r["cl_success"] for r in scored]),
        "spl": _mean([r["cl_spl"] for r in scored]),
        "collisions_per_m": round(collisions / metres, 4) if metres > 0 else None,
        "collisions_per_episode": _mean([r["cl_collisions"] for r in scored]),
        "final_distance_m": _mean([r["cl_ne_m"] for r in scored]),
    }


def per_scene(rows: list[dict[str, Any]], cell: Any) -> dict[str, dict[str, Any]]:
    scenes: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        scenes[row["scene"]].append(row)
    return {"all": cell(rows), **{s: cell(r) for s, r in scenes.items()}}


def both_goals(rows: list[dict[str, Any]], layouts: dict[str, str]) -> dict[str, Any]:
    """The share of layouts whose every episode succeeded in closed loop."""
    groups: dict[str, list[int]] = defaultdict(list)
    for row in rows:
        if row.get("error") is None and row.get("cl_success") is not None:
            groups[layouts[row["episode"]]].append(int(row["cl_success"]))
    full = [g for g in groups.values() if len(g) == GOALS_PER_LAYOUT]
    return {"layouts": len(full), "all_reached": _mean([float(all(g)) for g in full])}


def _final_positions(run_dir: Path) -> dict[str, tuple[float, float]]:
    """Where each closed-loop episode ended (the last point of its recorded trajectory)."""
    out = {}
    for path in sorted((run_dir / "episodes").glob("*.json")):
        record = json.loads(path.read_text())
        trajectory = (record.get("closed_loop") or {}).get("trajectory") or []
        if trajectory:
            out[record["episode"]] = (float(trajectory[-1][0]), float(trajectory[-1][1]))
    return out


def renamed_result(run_dir: Path, renamed: Path, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Closed loop on the renamed set: the share that stops within 2 m of the named landmark's
    stop (the run's success) and the share that stops within 2 m of the original goal."""
    scored = [r for r in rows if r.get("error") is None and r.get("cl_success") is not None]
    ends = _final_positions(run_dir)
    stopped_near_original = []
    for row in scored:
        info = json.loads((renamed / row["episode"] / "info.json").read_text())
        gx, gy = info["renamed_from"]["goal"]
        x, y = ends[row["episode"]]
        near = math.hypot(x - gx, y - gy) < 2.0
        stopped_near_original.append(float(near and row.get("outcome") == "stop"))
    return {
        "n": len(scored),
        "ends_at_named": _mean([r["cl_success"] for r in scored]),
        "ends_at_original": _mean(stopped_near_original),
    }


def agents_of(args: argparse.Namespace, fit: Path) -> list[Agent]:
    """The agents of a call: the baselines, ``compact``, each ``--checkpoint`` and
    ``--method``, then only those ``--only`` names (an unknown name ends the call, exit 2)."""
    agents = [
        Agent("random", "random"),
        Agent("blind", "blind", {"fit": str(fit)}),
        Agent("expert", "expert"),
        Agent("compact", "compact"),
    ]
    for spec in args.checkpoint:
        name, _, path = spec.partition("=")
        agents.append(Agent(name, "compact", {"checkpoint": str(Path(path).resolve())}))
    agents += [Agent(m, m) for m in args.method]
    if args.only:
        unknown = sorted(set(args.only) - {a.name for a in agents})
        if unknown:
            print(f"--only {', '.join(unknown)}: no such agent in this call; agents: "
                  f"{', '.join(a.name for a in agents)}", file=sys.stderr)  # fmt: skip
            raise SystemExit(2)
        agents = [a for a in agents if a.name in args.only]
    return agents


def measure(args: argparse.Namespace) -> dict[str, Any]:
    out = Path(args.out)
    data, runs = out / "data", out / "runs"
    data.mkdir(parents=True, exist_ok=True)
    fit = ensure_data(data / f"fit-seed{BLIND_FIT_SEED}-{FIT_EPISODES}ep", BLIND_FIT_SEED,
                      FIT_EPISODES, (320, 180), frames=False, workers=args.workers)  # fmt: skip
    agents = agents_of(args, fit)
    summary: dict[str, Any] = {"command": " ".join(sys.argv), "sets": {}}
    for test_set in args.sets:
        start = time.perf_counter()
        test = ensure_data(data / test_set.name, test_set.seed, test_set.episodes,
                           test_set.size, frames=True, workers=args.workers)  # fmt: skip
        renamed = renamed_dataset(test, data / f"{test_set.name}-renamed")
        swapped = (
            None if args.skip_swapped else swapped_dataset(test, data / f"{test_set.name}-swapped")
        )
        layouts = {e.id: e.extra["world"]["layout_id"] for e in load_dataset(test).episodes}
        result: dict[str, Any] = {
            "seed": test_set.seed, "size": list(test_set.size), "episodes": test_set.episodes,
            "agents": {},
        }  # fmt: skip
        for agent in agents:
            where = runs / test_set.name / agent.name
            print(f"{test_set.name}: {agent.name} ...", file=sys.stderr, flush=True)
            replay = run(agent, test, where / "replay", False)
            closed = run(agent, test, where / "closed-loop", True)
            cell: dict[str, Any] = {
                "replay": per_scene(replay, replay_cell),
                "closed_loop": per_scene(closed, closed_cell),
                "both_goals": both_goals(closed, layouts),
            }
            fitted = json.loads((where / "replay" / "manifest.json").read_text())["config"]
            if "blind_fit" in fitted:
                cell["blind_fit"] = fitted["blind_fit"]
            if agent.reads:
                renamed_rows = run(agent, renamed, where / "renamed-closed-loop", True)
                cell["renamed"] = renamed_result(where / "renamed-closed-loop", renamed,
                                                 renamed_rows)  # fmt: skip
                if swapped is None:
                    result["agents"][agent.name] = cell
                    continue
                cell["swapped"] = {
                    "replay": replay_cell(run(agent, swapped, where / "swapped-replay", False)),
                    "closed_loop": closed_cell(
                        run(agent, swapped, where / "swapped-closed-loop", True)
                    ),
                }
            result["agents"][agent.name] = cell
        result["wall_s"] = round(time.perf_counter() - start, 1)
        summary["sets"][test_set.name] = result
    return summary


def _f(value: Any, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown(summary: dict[str, Any]) -> str:
    lines = [f"Command: `{summary['command']}`", ""]
    for name, result in summary["sets"].items():
        lines += [f"### {name}", ""]
        lines += [
            "| agent | replay SR | replay NE (m) | ISR | closed-loop success | SPL | "
            "collisions / m | collisions / ep | both goals | renamed: at named | "
            "renamed: at original | swapped: replay SR | swapped: closed-loop success |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
            "| ---: | ---: |",
        ]
        for agent, cell in result["agents"].items():
            r, c = cell["replay"]["all"], cell["closed_loop"]["all"]
            rn, sw = cell.get("renamed") or {}, cell.get("swapped") or {}
            label = agent
            if "blind_fit" in cell:
                label += f" (k={cell['blind_fit']['steps']})"
            lines.append(
                f"| {label} | {_f(r['sr'])} | {_f(r['ne_m'])} | {_f(r['isr'])} | "
                f"{_f(c['success'])} | {_f(c['spl'])} | {_f(c['collisions_per_m'])} | "
                f"{_f(c['collisions_per_episode'])} | {_f(cell['both_goals']['all_reached'])} | "
                f"{_f(rn.get('ends_at_named'))} | {_f(rn.get('ends_at_original'))} | "
                f"{_f((sw.get('replay') or {}).get('sr'))} | "
                f"{_f((sw.get('closed_loop') or {}).get('success'))} |"
            )
        lines += ["", "Per scene (replay SR / closed-loop success):", ""]
        scenes = [s for s in next(iter(result["agents"].values()))["replay"] if s != "all"]
        lines.append("| agent | " + " | ".join(scenes) + " |")
        lines.append("| --- |" + " ---: |" * len(scenes))
        for agent, cell in result["agents"].items():
            parts = [
                f"{_f(cell['replay'][s]['sr'])} / {_f(cell['closed_loop'].get(s, {}).get('success'))}"
                for s in scenes
            ]
            lines.append(f"| {agent} | " + " | ".join(parts) + " |")
        lines += ["", f"({result['episodes']} episodes, {result['wall_s']} s this call)", ""]
    return "\n".join(lines)


def _sets(text: str) -> list[TestSet]:
    out = []
    for part in text.split(","):
        seed, size, episodes = part.split(":")
        w, h = (int(v) for v in size.split("x"))
        out.append(TestSet(int(seed), (w, h), int(episodes)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="Folder for data, runs and the summary.")
    parser.add_argument("--quick", action="store_true", help="12 episodes of one set.")
    parser.add_argument(
        "--sets", type=_sets, default=None,
        help="SEED:WxH:EPISODES,... in place of the held-out sets (for trying the script).",
    )  # fmt: skip
    parser.add_argument(
        "--checkpoint", action="append", default=[], metavar="NAME=PATH",
        help="Also measure compact with this policy (repeatable).",
    )  # fmt: skip
    parser.add_argument(
        "--method", action="append", default=[], metavar="METHOD",
        help="Also measure this registered method with its defaults (repeatable).",
    )  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, help="Rendering processes.")
    parser.add_argument(
        "--only", action="append", default=[], metavar="NAME",
        help="Measure only this agent of the call (repeatable; e.g. two calls side by side).",
    )  # fmt: skip
    parser.add_argument(
        "--skip-swapped", action="store_true",
        help="No swapped-instruction runs (two runs an agent fewer).",
    )  # fmt: skip
    args = parser.parse_args()
    args.sets = args.sets or default_sets(args.quick)
    summary = measure(args)
    out = Path(args.out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    text = markdown(summary)
    (out / "grounding.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    main()
