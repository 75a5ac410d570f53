"""Everything a person reads: the paper's tables, figures and the HTML viewer, built only from
run folders (never from the in-memory state of a run).
"""

from agrivln.report._tables import (
    RENDERERS,
    Cell,
    Column,
    Run,
    Table,
    Tables,
    build_tables,
    load_run,
    published_pairs,
    render_csv,
    render_json,
    render_latex,
    render_markdown,
    tables_to_dict,
)

__all__ = [
    "RENDERERS",
    "Cell",
    "Column",
    "Run",
    "Table",
    "Tables",
    "build_tables",
    "load_run",
    "published_pairs",
    "render_csv",
    "render_json",
    "render_latex",
    "render_markdown",
    "tables_to_dict",
]

# Viewer and figures (issue 8).
from agrivln.report._figures import (
    dataset_figure,
    qualitative_figure,
    scene_figure,
    write_dataset_figures,
    write_run_figures,
)
from agrivln.report._html import render_site

__all__ += [
    "dataset_figure",
    "qualitative_figure",
    "render_site",
    "scene_figure",
    "write_dataset_figures",
    "write_run_figures",
]
