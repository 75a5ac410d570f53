# The agrivln manual. Read it locally with `mkdocs serve` (pip install -e ".[docs]");
# CI builds it with `mkdocs build --strict`. The CLI reference and the Python API pages are
# generated at build time (docs/hooks/), never written by hand.
site_name: agrivln
site_description: Vision-and-language navigation for agricultural robots
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest
  palette:
    primary: green

# mkdocs serve also rebuilds when the code changes (the reference pages come from it).
watch:
  - src

hooks:
  - docs/hooks/cli_reference.py
  - docs/hooks/api_reference.py
  - docs/hooks/method_table.py
  - docs/hooks/published.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            filters: public
            show_source: false
            show_submodules: false
            show_root_heading: false
            show_root_toc_entry: false
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: false
            scoped_crossrefs: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Datasets: datasets.md
      - "Checking a dataset: data check": datasets-check.md
      - "Describing and preparing a dataset": datasets-stats.md
      - "Re-scoring official runs": datasets-rescore.md
      - The replay protocol: protocol.md
      - Model backends: models.md
      - "Calls to a model server": models-calls.md
      - Agents: agents.md
      - Baselines that rule things out: agents-baselines.md
      - "How AgriVLN decides": agents-agrivln.md
      - "An agent's record, checking an agent": agents-check.md
      - "Language modules: T-araVLN's translator": agents-language.md
      - "IMAC's mistake check": agents-imac.md
      - "A2A-MI: instructions with one mistake": a2a-mi.md
      - "The language modules' prompts": agents-language-prompts.md
      - "T-araVLN and IMAC against the authors' code": agents-language-authors.md
      - "Perception: MDE and TEA": agents-perception.md
      - "MDE: the depth hint": agents-mde.md
      - "TEA: the traversability alarm": agents-tea.md
      - "MDE and TEA against the authors' code": agents-perception-authors.md
      - Evaluation: evaluation.md
      - "agrivln eval: settings, runner, signals": evaluation-eval.md
      - The run folder and resume: evaluation-run-folder.md
      - "Reproducing the paper: agrivln reproduce": reproduce.md
      - The synthetic world: world.md
      - "The world's scenes and robot": world-scenes.md
      - "The world's expert episodes": world-expert.md
      - "The world's instructions": world-instructions.md
      - The compact agent: compact-agent.md
      - "compact-v2: the network and the controller": compact-modular.md
      - Training the compact agent: compact-training.md
      - The shipped compact checkpoints: compact-checkpoints.md
      - Viewer and figures: viewer.md
      - Live runs on a robot: live.md
      - "Live runs: sources and sinks": live-io.md
      - "Live runs: the record, latency": live-record.md
      - Past one machine (Ray, several servers): distributed.md
      - "agrivln eval --ray: the cluster and the actor pool": distributed-eval.md
      - "agrivln eval --ray: checks, replicas, closed loop": distributed-eval-checks.md
      - "agrivln eval --ray: while it runs": distributed-eval-run.md
      - "Past one machine: what was measured": distributed-tested.md
  - Benchmarks: benchmarks.md
  - Development:
      - Working on agrivln: development.md
      - Contracts between the parts: internals.md
      - "Hardening: limits and files": hardening.md
      - "Hardening: one writer, sentences, the viewer": hardening-writes.md
      - "Hardening: caches, folders and secrets": hardening-cases.md
      - "Hardening: fuzzing and mutation testing": hardening-fuzzing.md
      - "Hardening: hand-made bugs": hardening-bugs.md
      - "Hardening: fresh sets of hand-made bugs": hardening-fresh.md
      - "Hardening: the sixth fresh set": hardening-fresh-6.md
  - Reference:
      - The A2A protocol specification: spec.md
      - Run-folder records and schemas: records.md
      - Command line: reference/cli.md
      - Python API: reference/api/index.md
