"""``agrivln eval --method blind --agent-option fit=DIR``: the timer fitted once on another
dataset, recorded in the manifest, and refused on the dataset it evaluates."""

from __future__ import annotations

import json
import shutil

import pytest

from agrivln.evaluation import EvalOptions, EvalSetupError, run_eval
from factory import write_episode

SHORT = (("[FORWARD]", 0.0, 3.0), ("[STOP]", 3.0, 4.0))
LONG = (("[FORWARD]", 0.0, 6.0), ("[STOP]", 6.0, 7.0))


@pytest.fixture
def datasets(tmp_path):
    fit, test = tmp_path / "fit", tmp_path / "test"
    for name, labels in (("farm_1", SHORT), ("farm_2", SHORT), ("farm_3", LONG)):
        write_episode(fit, name, labels=labels, length=5.2, frames=False)
    for name, labels in (("garden_1", SHORT), ("garden_2", LONG)):
        write_episode(test, name, labels=labels, length=5.2)
    return fit, test


def _options(test, out, **agent_options) -> EvalOptions:
    return EvalOptions(
        dataset=test, method="blind", out=out, progress=False, agent_options=agent_options
    )


def test_the_fitted_timer_is_used_and_recorded(datasets, tmp_path):
    fit, test = datasets
    summary = run_eval(_options(test, tmp_path / "run", fit=str(fit)))
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    record = manifest["config"]["blind_fit"]
    assert record["steps"] == 8 and record["replay_sr"] == round(2 / 3, 4)
    assert record["dataset"] == str(fit.resolve()) and record["episodes"] == 3
    assert manifest["config"]["agent_options"] == {"fit": str(fit), "steps": 8}
    rows = [
        json.loads(line) for line in (tmp_path / "run" / "results.jsonl").read_text().splitlines()
    ]
    # k = 8 stops the short test episode right (SR 1) and the long one 4.0 s early (SR 0)
    assert sorted((r["episode"], r["sr"]) for r in rows) == [("garden_1", 1), ("garden_2", 0)]
    assert summary.finished == 2
    # a second call resumes: the same fit, nothing to run
    again = run_eval(_options(test, tmp_path / "run", fit=str(fit)))
    assert again.finished == 0 and again.already_finished == 2


def test_the_dataset_being_evaluated_is_refused_as_the_fit(datasets, tmp_path):
    fit, test = datasets
    with pytest.raises(EvalSetupError, match="is the dataset being evaluated"):
        run_eval(_options(test, tmp_path / "a", fit=str(test)))
    copy = tmp_path / "copy"
    shutil.copytree(test, copy)
    with pytest.raises(EvalSetupError, match="holds the same episodes as --dataset"):
        run_eval(_options(test, tmp_path / "b", fit=str(copy)))
    with pytest.raises(EvalSetupError, match="steps and fit both set the blind timer"):
        run_eval(_options(test, tmp_path / "c", fit=str(fit), steps="3"))
    with pytest.raises(EvalSetupError, match=r"fit=.*nowhere: no such dataset folder"):
        run_eval(_options(test, tmp_path / "d", fit=str(tmp_path / "nowhere")))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_given_timer_needs_no_fit(datasets, tmp_path):
    _fit, test = datasets
    run_eval(_options(test, tmp_path / "run", steps="20"))
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["config"]["agent_options"] == {"steps": 20}
    assert "blind_fit" not in manifest["config"]
