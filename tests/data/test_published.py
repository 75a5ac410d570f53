"""The package file of published figures: each with its source, read by one reader, shown by
``agrivln data stats`` beside a dataset's own figures."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from agrivln.cli import app
from agrivln.data import (
    PublishedError,
    dataset_stats,
    load_dataset,
    published_figures,
    read_published,
)
from factory import write_dataset


def test_the_shipped_file_reads_and_every_figure_names_its_source():
    figures = published_figures()
    assert figures.figures and set(figures.sources) >= {"agrivln-readme", "agrivln-issue-21"}
    for figure in figures.figures:
        source = figures.source_of(figure)
        assert source.title and figure.where
    a2a = {f.metric: f.value for f in figures.select("a2a-statistics", "A2A")}
    assert a2a["instruction_words_mean"] == 45.5 and a2a["subtask_quantity_mean"] == 2.6
    assert a2a["length_m_mean"] == 7.1 and a2a["episodes"] == 1560
    agrivln = figures.get("leaderboard", "AgriVLN", "all", "sr")
    assert agrivln is not None and agrivln.value == 0.47
    assert agrivln.setting["llm"] == "GPT-4.1" and agrivln.setting["vlm"] == "GPT-4.1-mini"
    assert figures.source_of(agrivln).revision  # the README read at a named commit


def _file(tmp_path, **change):
    data = json.loads(json.dumps(published_figures().model_dump(mode="json")))
    data.update(change)
    path = tmp_path / "published.json"
    path.write_text(json.dumps(data))
    return path, data


def test_a_broken_file_is_refused_naming_the_field(tmp_path):
    path, data = _file(tmp_path)
    assert read_published(path) == published_figures()
    data["figures"][0]["source"] = "memory"
    path.write_text(json.dumps(data))
    with pytest.raises(PublishedError, match="source 'memory' is not one of the sources"):
        read_published(path)
    _path, data = _file(tmp_path)
    data["figures"].append(dict(data["figures"][0]))
    path.write_text(json.dumps(data))
    with pytest.raises(PublishedError, match="a2a-statistics/A2A/all/episodes is given twice"):
        read_published(path)
    _path, data = _file(tmp_path)
    del data["figures"][2]["where"]
    path.write_text(json.dumps(data))
    with pytest.raises(PublishedError, match=r"figures\.2\.where: Field required"):
        read_published(path)
    path.write_text('{"format": "other"}')
    with pytest.raises(PublishedError, match="not a file of published figures"):
        read_published(path)
    path.write_text("{")
    with pytest.raises(PublishedError, match="cannot read the published figures"):
        read_published(path)


def test_a_non_finite_figure_is_refused(tmp_path):
    path, data = _file(tmp_path)
    text = json.dumps(data).replace('"value": 45.5', '"value": NaN', 1)
    path.write_text(text)
    with pytest.raises(PublishedError, match="finite"):
        read_published(path)


def test_data_stats_shows_the_dataset_beside_a2a(tmp_path):
    root = write_dataset(tmp_path / "ds")
    stats = dataset_stats(load_dataset(root))
    beside = {b.metric: b for b in stats.beside_a2a}
    assert beside["instruction_words_mean"].published == 45.5
    assert beside["instruction_words_mean"].dataset == stats.instruction_words.mean
    assert beside["length_m_mean"].source == "agrivln-issue-21"
    result = CliRunner().invoke(app, ["data", "stats", str(root)])
    assert result.exit_code == 0, result.output
    assert "Beside A2A" in result.output and "45.5" in result.output and "7.10 m" in result.output
    as_json = CliRunner().invoke(app, ["data", "stats", str(root), "--json"])
    assert json.loads(as_json.output)["beside_a2a"][1]["published"] == 45.5
