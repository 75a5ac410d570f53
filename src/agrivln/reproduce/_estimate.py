"""What the experiments will cost before they run: calls, tokens, dollars and hours.

Measured: the first episodes of each run folder (the sample, played for real and kept) give
calls, tokens and dollars per episode; times the run's episodes still to play. Without a sample
(``--dry-run --no-sample``): the number of decisions each episode can ask (the protocol's loop
over its labels) times the calls the method makes per decision, with the token counts of
[`ROUGH_TOKENS`][], priced by the price table. Either way an estimate, and said so.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from agrivln.agents import method_info, method_options
from agrivln.data import Episode, t_stop_ms
from agrivln.evaluation import ResultRow
from agrivln.models import PriceTable, parse_spec
from agrivln.protocol import ProtocolConfig
from agrivln.reproduce._plan import ExperimentPlan, RunPlan

ROUGH_TOKENS: Mapping[str, tuple[int, int]] = {
    "decision": (1_400, 120),
    "episode": (700, 250),
}
"""``(input, output)`` tokens assumed per call without a sample: a decision call (one frame,
about 800 image tokens at OpenAI's high detail for 640x360, and the prompt text), and a call made
once an episode (the Subtask List, a translation, an instruction check). Rough on purpose: run
the sample for a measured estimate."""


@dataclass(frozen=True)
class Estimate:
    """The estimated cost of one run (or a sum of runs).

    Attributes:
        episodes: episodes still to play.
        calls: model calls.
        input_tokens: input tokens.
        output_tokens: output tokens.
        cost_usd: dollars; ``None`` when a model's price is unknown.
        hours: wall-clock hours at the run's concurrency; ``None`` when not measured.
        measured: whether a sample measured it (else the rough rule).
        unpriced: model specs without a price.
    """

    episodes: int
    calls: float
    input_tokens: float
    output_tokens: float
    cost_usd: float | None
    hours: float | None
    measured: bool
    unpriced: tuple[str, ...] = ()

    def __add__(self, other: Estimate) -> Estimate:
        def both(a: float | None, b: float | None) -> float | None:
            return None if a is None or b is None else a + b

        return Estimate(
            self.episodes + other.episodes,
            self.calls + other.calls,
            self.input_tokens + other.input_tokens,
            self.output_tokens + other.output_tokens,
            both(self.cost_usd, other.cost_usd),
            both(self.hours, other.hours),
            self.measured and other.measured,
            tuple(sorted(set(self.unpriced) | set(other.unpriced))),
        )


NOTHING = Estimate(0, 0, 0, 0, 0.0, 0.0, True)


def measured_estimate(
    rows: Sequence[ResultRow],
    remaining: int,
    *,
    sample_wall_s: float | None,
    concurrency: int,
) -> Estimate:
    """The cost of ``remaining`` episodes from the results.jsonl lines of the sample.

    ``sample_wall_s`` is the wall time the sample took (its episodes ran at once, up to the
    concurrency), ``None`` when this call did not play it (hours then unknown).
    """
    scored = [r for r in rows if r.error is None]
    n = len(scored)
    if n == 0:
        return Estimate(remaining, 0, 0, 0, None, None, False)
    costs = [r.cost_usd for r in scored]
    cost = None if any(c is None for c in costs) else sum(costs) / n * remaining  # type: ignore[arg-type]
    hours = None
    if sample_wall_s is not None:
        per_episode_s = sample_wall_s * min(n, concurrency) / n
        hours = remaining * per_episode_s / concurrency / 3600
    return Estimate(
        remaining,
        sum(r.model_calls for r in scored) / n * remaining,
        sum(r.input_tokens for r in scored) / n * remaining,
        sum(r.output_tokens for r in scored) / n * remaining,
        cost,
        hours,
        True,
    )


def _calls_per_episode(run: RunPlan, decisions: int) -> dict[str, tuple[int, int]]:
    """``{role: (episode calls, decision calls)}`` of one episode, from the method table."""
    info = method_info(run.method)
    options = method_options(run.method, dict(run.agent_options))
    calls: dict[str, tuple[int, int]] = {}
    if info.needs_llm:
        once = (1 if info.has_subtask_list else 0) + (1 if options.translate else 0)
        calls["llm"] = (once, 0)
    if info.needs_vlm:
        per_step = 1 + (1 if options.mistake_check else 0) + (1 if options.traversability else 0)
        once = 1 if options.mistake_check else 0
        calls["vlm"] = (once, per_step * decisions)
    return calls


def rough_estimate(
    run: RunPlan, episodes: Iterable[Episode], prices: PriceTable, *, base_url: bool
) -> Estimate:
    """The cost of ``run`` over ``episodes`` from the rule of [`ROUGH_TOKENS`][] (no call).

    ``base_url``: whether the models are served elsewhere than their prefix's own service
    (then an ``openai:`` model is priced only from an explicit price-file key).
    """
    protocol = ProtocolConfig.preset(run.protocol)
    n = 0
    calls = input_tokens = output_tokens = 0.0
    cost: float | None = 0.0
    unpriced: set[str] = set()
    for episode in episodes:
        n += 1
        decisions = len(protocol.decision_times_ms(t_stop_ms(episode.labels)))
        for role, (once, per_step) in _calls_per_episode(run, decisions).items():
            spec = run.llm if role == "llm" else run.vlm
            if spec is None:
                continue
            tin = once * ROUGH_TOKENS["episode"][0] + per_step * ROUGH_TOKENS["decision"][0]
            tout = once * ROUGH_TOKENS["episode"][1] + per_step * ROUGH_TOKENS["decision"][1]
            calls += once + per_step
            input_tokens += tin
            output_tokens += tout
            kind, model = parse_spec(spec)
            price = prices.cost_usd(kind, model, tin, tout, official=not base_url)
            if price is None:
                unpriced.add(spec)
            elif cost is not None:
                cost += price
    if unpriced:
        cost = None
    return Estimate(
        n, calls, input_tokens, output_tokens, cost, None, False, tuple(sorted(unpriced))
    )


def experiment_estimates(
    plans: Sequence[ExperimentPlan], per_run: Mapping[str, Estimate]
) -> tuple[dict[str, Estimate], Estimate]:
    """Each experiment's sum over its runs, and the total over every run counted once (runs
    shared between experiments appear in each experiment's sum)."""
    by_experiment: dict[str, Estimate] = {}
    for plan in plans:
        total = NOTHING
        for folder in dict.fromkeys(row.run.folder for row in plan.rows):
            if folder in per_run:
                total = total + per_run[folder]
        by_experiment[plan.name] = total
    overall = NOTHING
    for estimate in per_run.values():
        overall = overall + estimate
    return by_experiment, overall


def _num(value: float | None, fmt: str) -> str:
    return "unknown" if value is None else format(value, fmt)


def render_estimates(by_experiment: Mapping[str, Estimate], total: Estimate) -> str:
    """The estimate as a plain text table, one line per experiment and the total."""
    lines = [
        f"{'experiment':<14} {'episodes':>8} {'calls':>10} {'tokens':>12} {'cost':>11} "
        f"{'hours':>7}  basis"
    ]
    for name, e in [*by_experiment.items(), ("total", total)]:
        tokens = e.input_tokens + e.output_tokens
        cost = "unknown" if e.cost_usd is None else f"${e.cost_usd:,.2f}"
        basis = "sample" if e.measured else "rough rule (no sample)"
        if name == "total":
            basis += "; shared runs counted once"
        lines.append(
            f"{name:<14} {e.episodes:>8} {math.ceil(e.calls):>10,} {math.ceil(tokens):>12,} "
            f"{cost:>11} {_num(e.hours, '.2f'):>7}  {basis}"
        )
    if total.unpriced:
        lines.append(
            f"no price for {', '.join(total.unpriced)} (a local or unlisted model): its "
            "dollars are unknown; agrivln models prices lists the priced ones"
        )
    return "\n".join(lines) + "\n"
