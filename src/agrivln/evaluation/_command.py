"""``agrivln eval`` as a library call: options in, a finished (or resumed) run out.

[`EvalOptions`][] maps the command's flags one to one; [`run_eval`][] asks
`agrivln.evaluation._setup` for the checked run and its models (the same setup a Ray
worker builds), opens the run folder (refusing a mismatch unless ``force``), and calls
[`evaluate`][agrivln.evaluation.evaluate], locally or with the Ray executor.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from typing import TYPE_CHECKING, TextIO

from agrivln.agents import perception_settings, require_agent
from agrivln.evaluation._options import EvalOptions
from agrivln.evaluation._runner import RunSummary, evaluate
from agrivln.evaluation._setup import (
    agent_factory_for,
    build_models,
    prepare_run,
    variant_digest,
)
from agrivln.evaluation._store import RunStore, build_manifest

if TYPE_CHECKING:
    from agrivln.evaluation._ray import RayExecutor


def run_eval(options: EvalOptions, *, log: TextIO | None = None) -> RunSummary:
    """Run (or resume) ``agrivln eval`` with ``options``.

    Raises:
        EvalSetupError: bad flags, an unknown method, a missing model, nothing to run.
        RunMismatchError: the run folder was made with other settings (and not ``force``).
        agrivln.models.ModelConfigError: a model spec that cannot be used (key, prefix).
    """
    from agrivln.data import dataset_fingerprint

    log = log or sys.stderr
    setup = prepare_run(options, log=log)
    options, protocol, dataset, episodes = (
        setup.options,
        setup.protocol,
        setup.dataset,
        setup.episodes,
    )
    prompts, translator = setup.prompts, setup.translator
    needs_llm, needs_vlm = setup.needs_llm, setup.needs_vlm
    errors = dataset.errors
    executor = None
    if options.ray:
        from agrivln.evaluation._ray import RayExecutor

        executor = RayExecutor(options, translator, prompts, episodes=len(episodes), log=log)
        try:
            # The driver's models only build the probe agent (the calls happen on the
            # actors); built first, so a spec this process cannot use is said as locally.
            models = build_models(
                options, translator, replicas=executor.replica_models(), use_cache=False
            )
            executor.start()
        except BaseException:
            executor.close()
            raise
    else:
        models = build_models(options, translator)
    factory = agent_factory_for(options, models, prompts)
    probe = factory(episodes[0])
    prompt_hashes = dict(require_agent(probe).prompt_hashes)
    skipped = [{"episode": p.episode, "problem": str(p)} for p in errors]
    skipped += [
        {"episode": p.episode, "problem": str(p)}
        for p in dataset.warnings
        if p.episode in dataset.unlabelled and p.file is not None and p.file.name == "label.json"
    ]
    config = {
        **options.config_record(),
        "seed_rule": "episode seed = int(sha256(f'{seed}:{episode_id}')[:8], 16)",
    }
    if options.instruction != "instruction":
        config["instruction_sha256"] = variant_digest(dataset, options.instruction)
    perception = perception_settings(options.method, options.agent_options)
    if perception:  # the modules with their defaults resolved: a changed default is a change
        config["perception"] = perception
    if setup.blind_fit is not None:
        config["blind_fit"] = setup.blind_fit
    manifest = build_manifest(
        dataset_path=options.dataset,
        dataset_fingerprint=dataset_fingerprint(dataset),
        dataset_episodes=len(dataset.episodes),
        method=options.method,
        models={
            "llm": options.llm if needs_llm else None,
            "vlm": options.vlm if needs_vlm else None,
            **({"translator": translator} if translator is not None else {}),
        },
        protocol=protocol,
        config=config,
        prompt_hashes=prompt_hashes,
        closed_loop=options.closed_loop,
        skipped=skipped,
        no_variant=[
            {"episode": e, "problem": f"info.json has no {options.instruction!r}"}
            for e in setup.no_variant
        ],
    )
    store = RunStore(options.out)
    report = store.open(manifest, force=options.force)
    try:
        for line in report.repairs:
            print(f"repaired: {line}", file=log)
        if report.overrides:
            print("--force: continuing despite " + "; ".join(report.overrides), file=log)
        if report.resumed:
            print(
                f"resuming {options.out}: {len(report.finished & {e.id for e in episodes})} of "
                f"{len(episodes)} selected episode(s) already finished",
                file=log,
            )
        summary = evaluate(
            episodes,
            factory,
            store=store,
            concurrency=options.concurrency,
            protocol=protocol,
            session_factory=setup.sessions,
            progress=options.progress,
            method=options.method,
            official_layout=options.official_layout,
            resources=list(models.values()),
            executor=executor,
        )
        if prompts is not None:
            sources = {name: prompts.source(name) for name in prompts.overrides}
            summary = replace(summary, prompt_sources=sources)
        return summary
    except KeyboardInterrupt:
        # Ctrl-C after the folder was opened but before the runner's signal handling began.
        store.set_status("interrupted")
        raise
    finally:
        if executor is not None:
            _say_replica_calls(executor, log)
            executor.close()


def _say_replica_calls(executor: RayExecutor, log: TextIO) -> None:
    """How many calls each ``--replicas`` actor answered (the balance, for the user)."""
    try:
        calls = executor.replica_calls()
    except Exception:  # a replica gone with the cluster: nothing to say
        return
    for spec, counts in calls.items():
        print(f"replicas of {spec} answered {', '.join(map(str, counts))} call(s)", file=log)
