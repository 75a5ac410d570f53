"""The experiments of ``agrivln reproduce``: which runs each one needs, under which settings.

An experiment is a list of rows, as the paper's table lays them out; each row is one run folder
([`RunPlan`][]) under ``OUT/runs/``. Two experiments that need the same run (AgriVLN with the
same models, preset and instruction, on the same dataset) share its folder, so nothing is paid
for twice. Every setting a row is run with is compared with the setting its published figure
was measured in; each difference is a [`Departure`][], printed and recorded.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from agrivln.agents import method_info
from agrivln.protocol import DEFAULT_PRESET

GroupBy = Literal["subtasks", "subtasks4", "scene"]

EXPERIMENTS: tuple[str, ...] = ("comparison", "ablation-stl", "ablation-vlm", "scenes", "followups")
"""Every experiment, in the order they run and print."""

MI_VARIANTS: tuple[str, ...] = ("MIa", "MIn", "MIv")
"""The A2A-MI instructions IMAC is evaluated on (``agrivln data mistakes`` makes them)."""


@dataclass(frozen=True)
class PublishedSetting:
    """The models a source says a figure was measured with."""

    name: str
    llm: str
    vlm: str
    says: str
    """Who says so, in words (printed beside a departure)."""


SETTINGS: Mapping[str, PublishedSetting] = {
    "paper": PublishedSetting(
        "paper",
        "openai:gpt-4.1-mini",
        "openai:gpt-4.1-mini",
        "the AgriVLN paper's text (as issue 31 reports it): GPT-4.1 mini for both roles",
    ),
    "leaderboard": PublishedSetting(
        "leaderboard",
        "openai:gpt-4.1",
        "openai:gpt-4.1-mini",
        "the authors' README leaderboard: GPT-4.1 for the Subtask List, GPT-4.1-mini decides",
    ),
    "local-32b": PublishedSetting(
        "local-32b",
        "ollama:deepseek-r1:32b",
        "ollama:qwen2.5vl:32b",
        "the leaderboard rows of IMAC-AgriVLN and MDE-AgriVLN: DeepSeek-R1-32B and "
        "Qwen2.5-VL-32B, served locally",
    ),
}
"""The published settings, by name. The AgriVLN paper's text and the authors' leaderboard
disagree on the Subtask List's model; ``--setting`` picks one for the paper's experiments."""


@dataclass(frozen=True)
class RunPlan:
    """One run folder an experiment needs, with every setting that changes its answers."""

    method: str
    dataset: Path
    protocol: str = DEFAULT_PRESET
    instruction: str = "instruction"
    llm: str | None = None
    vlm: str | None = None
    agent_options: tuple[tuple[str, str], ...] = ()
    needs_variants: bool = False
    """Whether ``dataset`` is the A2A-MI copy that [`agrivln.agents.make_mistake_dataset`][]
    makes (when the user's dataset has no variants)."""

    @property
    def folder(self) -> str:
        """The run folder's name under ``OUT/runs``: readable, and different for any two
        plans that differ in a setting."""
        info = method_info(self.method)
        parts = [self.method]
        if self.instruction != "instruction":
            parts.append(self.instruction)
        if self.protocol != DEFAULT_PRESET:
            parts.append(self.protocol)
        parts += [f"{k}={v}" for k, v in self.agent_options]
        if info.needs_llm and self.llm:
            parts.append(f"llm={self.llm}")
        if info.needs_vlm and self.vlm:
            parts.append(f"vlm={self.vlm}")
        if self.needs_variants:
            parts.append("A2A-MI")
        name = "_".join(_slug(p) for p in parts)
        if len(name) > _FOLDER_MAX:  # hf: specs are paths: keep the name a file system takes
            digest = hashlib.sha256(name.encode()).hexdigest()[:12]
            name = f"{name[: _FOLDER_MAX - len(digest) - 1]}-{digest}"
        return name


_FOLDER_MAX = 160
"""The longest run-folder name: under the 255 bytes of a file name, with room for the
temporary names written beside it. A longer name keeps its first characters and ends in a
hash of the whole, so two settings still get two folders."""


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=+-]+", "-", text).strip("-")


@dataclass(frozen=True)
class Row:
    """One row of an experiment's table: its label as the paper prints it, its run, and the
    cell of the published figures it is compared with."""

    label: str
    run: RunPlan
    published: tuple[str, str] | None = None
    """``(table, row)`` in [`agrivln.data.published_figures`][]; ``None``: nothing published."""
    setting: str | None = None
    """The [`SETTINGS`][] key the published figure was measured in."""


@dataclass(frozen=True)
class Departure:
    """A setting of our run that is not the published one."""

    experiment: str
    row: str
    what: str

    def __str__(self) -> str:
        return f"{self.experiment} / {self.row}: {self.what}"


@dataclass(frozen=True)
class ExperimentPlan:
    """One experiment: its rows and how its table groups the episodes."""

    name: str
    title: str
    rows: tuple[Row, ...]
    group_by: GroupBy | None
    notes: tuple[str, ...] = ()
    departures: tuple[Departure, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class PlanInputs:
    """What the plan is made from (the command's settings that choose runs)."""

    dataset: Path
    out: Path
    llm: str | None = None
    vlm: str | None = None
    vlms: tuple[str, ...] = ()
    setting: str = "paper"
    synthetic: bool = False
    """Whether the dataset is a world dataset (nothing published to compare with; MDE and TEA
    use the world's ground truth as perception)."""
    has_variants: bool = False
    """Whether the dataset's info.json files carry the A2A-MI instructions already."""


def _models(inputs: PlanInputs, setting: str) -> tuple[str, str, list[str]]:
    """``(llm, vlm, differences)`` of a row published under ``setting``."""
    published = SETTINGS[setting]
    llm = inputs.llm or published.llm
    vlm = inputs.vlm or published.vlm
    what = []
    if llm != published.llm:
        what.append(f"--llm {llm} (published: {published.llm})")
    if vlm != published.vlm:
        what.append(f"--vlm {vlm} (published: {published.vlm})")
    return llm, vlm, what


class _Rows:
    """The rows of one experiment as they are made: each row's run, with every difference
    from the setting its published figure was measured in kept as a departure."""

    def __init__(self, inputs: PlanInputs, experiment: str) -> None:
        self.inputs = inputs
        self.experiment = experiment
        self.departures: list[Departure] = []

    def row(
        self,
        label: str,
        method: str,
        setting: str | None = None,
        *,
        published: tuple[str, str] | None = None,
        vlm: str | None = None,
        **run: object,
    ) -> Row:
        """One row: ``method`` under the published ``setting`` (``None``: ``--setting``'s),
        ``vlm`` replacing the setting's VLM, ``run`` the other fields of its [`RunPlan`][]."""
        inputs = self.inputs
        setting = setting or inputs.setting
        llm, default_vlm, what = _models(inputs, setting)
        if vlm is not None:
            default_vlm = vlm
            what = [w for w in what if not w.startswith("--vlm")]
        info = method_info(method)
        if not info.needs_llm:
            what = [w for w in what if not w.startswith("--llm")]
        if not info.needs_vlm:
            what = [w for w in what if not w.startswith("--vlm")]
        if published is not None and not inputs.synthetic:
            self.departures.extend(Departure(self.experiment, label, w) for w in what)
        plan = RunPlan(
            method,
            inputs.dataset,
            llm=llm if info.needs_llm else None,
            vlm=default_vlm if info.needs_vlm else None,
            **run,  # type: ignore[arg-type]
        )
        return Row(label, plan, None if inputs.synthetic else published, setting)

    def plan(
        self, title: str, rows: Sequence[Row], group_by: GroupBy | None, *notes: str
    ) -> ExperimentPlan:
        """The experiment of ``rows``, with its notes and every departure of its rows."""
        return ExperimentPlan(
            self.experiment, title, tuple(rows), group_by, notes, tuple(self.departures)
        )


def plan_experiments(inputs: PlanInputs, names: Sequence[str]) -> list[ExperimentPlan]:
    """The plan of each experiment in ``names`` (in [`EXPERIMENTS`][] order).

    Raises:
        ValueError: an unknown experiment or setting, or ``ablation-vlm`` without ``--vlms``.
    """
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise ValueError(
            f"--experiments {','.join(unknown)}: unknown; choose from {', '.join(EXPERIMENTS)}"
        )
    if inputs.setting not in ("paper", "leaderboard"):
        raise ValueError(f"--setting {inputs.setting!r}: use paper or leaderboard")
    wanted = [n for n in EXPERIMENTS if n in names]
    if "ablation-vlm" in wanted and not inputs.vlms:
        raise ValueError(
            "--experiments ablation-vlm needs --vlms SPEC,SPEC,... (the VLMs to compare, for "
            "example --vlms openai:gpt-4.1-mini,openai:gpt-4o)"
        )
    builders = {
        "comparison": _comparison,
        "ablation-stl": _ablation_stl,
        "ablation-vlm": _ablation_vlm,
        "scenes": _scenes,
        "followups": _followups,
    }
    return [builders[name](inputs) for name in wanted]


def _setting_note(inputs: PlanInputs) -> str:
    other = "leaderboard" if inputs.setting == "paper" else "paper"
    return (
        f"published setting: {SETTINGS[inputs.setting].says}; {SETTINGS[other].says} "
        f"(--setting {other} runs that one)"
    )


def _comparison(inputs: PlanInputs) -> ExperimentPlan:
    x = _Rows(inputs, "comparison")
    rows = (
        x.row("Random", "random"),
        x.row("VLM baseline", "vlm"),
        x.row("SIA-VLN", "sia", published=("leaderboard", "SIA-VLN")),
        x.row("DILLM-VLN", "dillm", published=("leaderboard", "DILLM-VLN")),
        x.row("AgriVLN", "agrivln", published=("leaderboard", "AgriVLN")),
    )
    return x.plan(
        "Comparison with the baselines (the paper's comparison table)",
        rows,
        "subtasks",
        _setting_note(inputs),
        "SIA-VLN and DILLM-VLN are agrivln's re-implementations (agrivln's docs, the method "
        "list); the leaderboard's DILLM-VLN used GLM-6B, NavGPT is not implemented",
    )


def _ablation_stl(inputs: PlanInputs) -> ExperimentPlan:
    x = _Rows(inputs, "ablation-stl")
    rows = (
        x.row("AgriVLN without STL", "vlm", published=("stl-readme", "AgriVLN without STL")),
        x.row("AgriVLN", "agrivln", published=("stl-readme", "AgriVLN")),
    )
    return x.plan(
        "Ablation of the Subtask List (STL), by subtask quantity",
        rows,
        "subtasks4",
        _setting_note(inputs),
        "without STL is the vlm method (the whole instruction to the VLM), as in the paper",
    )


def _ablation_vlm(inputs: PlanInputs) -> ExperimentPlan:
    x = _Rows(inputs, "ablation-vlm")
    rows = [
        x.row(f"{vlm} {with_stl} STL", method, vlm=vlm)
        for vlm in inputs.vlms
        for with_stl, method in (("without", "vlm"), ("with", "agrivln"))
    ]
    return x.plan(
        "Ablation of the VLM, with and without STL",
        rows,
        "subtasks4",
        _setting_note(inputs),
        "the paper's per-VLM figures could not be read here (its tables are not in the "
        "authors' README): no published column",
    )


def _scenes(inputs: PlanInputs) -> ExperimentPlan:
    x = _Rows(inputs, "scenes")
    return x.plan(
        "AgriVLN by scene",
        [x.row("AgriVLN", "agrivln")],
        "scene",
        _setting_note(inputs),
        "the paper's per-scene figures could not be read here: no published column",
    )


def _followups(inputs: PlanInputs) -> ExperimentPlan:
    x = _Rows(inputs, "followups")
    tara = "a2a-tara"
    rows = [
        x.row("AgriVLN (a2a-tara)", "agrivln", "leaderboard", protocol=tara),
        x.row("T-araVLN", "tara", "leaderboard", published=("leaderboard", "T-araVLN"),
              protocol=tara),
    ]  # fmt: skip
    variants = not inputs.has_variants
    for kind in MI_VARIANTS:
        for label, method in (("AgriVLN", "agrivln"), ("IMAC-AgriVLN", "imac")):
            rows.append(x.row(f"{label} on A2A-MI ({kind})", method, "local-32b",
                              instruction=kind, needs_variants=variants))  # fmt: skip
    perception = (("depth_estimator", "world:"),) if inputs.synthetic else ()
    traversability = (
        (("classifier_vlm", "world:"), ("segmenter", "world:")) if inputs.synthetic else ()
    )
    rows += [
        x.row("AgriVLN", "agrivln", "leaderboard", published=("leaderboard", "AgriVLN")),
        x.row("AgriVLN (32B models)", "agrivln", "local-32b"),
        x.row("MDE-AgriVLN", "mde", "local-32b", published=("leaderboard", "MDE-AgriVLN"),
              agent_options=perception),
        x.row("TEA-AgriVLN", "tea", "leaderboard", published=("leaderboard", "TEA-AgriVLN"),
              agent_options=traversability),
    ]  # fmt: skip
    notes = [
        "T-araVLN runs under --protocol a2a-tara, as published, with AgriVLN under the same "
        "preset beside it",
        "IMAC-AgriVLN and MDE-AgriVLN were published with DeepSeek-R1-32B and Qwen2.5-VL-32B "
        "(the leaderboard); T-araVLN and TEA-AgriVLN with GPT-4.1 and GPT-4.1-mini",
        "the leaderboard's IMAC-AgriVLN figure (SR 0.14) was measured on A2A-MI; the README "
        "does not say on which variant, so no published cell is set per variant",
    ]
    if inputs.synthetic:
        notes.append("MDE and TEA use the world's ground truth as perception (world:)")
    return x.plan(
        "The follow-up methods against AgriVLN on the same episodes", rows, None, *notes
    )


def unique_runs(plans: Sequence[ExperimentPlan]) -> list[RunPlan]:
    """Every run the plans need, once each, in the order first needed."""
    seen: dict[str, RunPlan] = {}
    for plan in plans:
        for row in plan.rows:
            seen.setdefault(row.run.folder, row.run)
    return list(seen.values())
