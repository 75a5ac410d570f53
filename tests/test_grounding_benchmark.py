"""``benchmarks/grounding.py`` stops at a signal: ``run_eval`` catches SIGINT/SIGTERM (keeping
every finished episode) and returns, and the benchmark must not go on with its next run."""

from __future__ import annotations

import importlib.util
import signal
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _grounding():
    spec = importlib.util.spec_from_file_location("grounding", ROOT / "benchmarks" / "grounding.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["grounding"] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ends_the_benchmark_with_the_runs_exit_code(monkeypatch, tmp_path, capsys, signum):
    grounding = _grounding()
    calls = []

    def interrupted_run(options):
        calls.append(options.out)
        return SimpleNamespace(interrupted=True, exit_code=128 + signum)

    monkeypatch.setattr(grounding, "run_eval", interrupted_run)
    agent = grounding.Agent("random", "random")
    with pytest.raises(SystemExit) as stopped:
        grounding.run(agent, tmp_path / "data", tmp_path / "runs" / "closed-loop", True)
    assert stopped.value.code == 128 + signum
    assert calls == [tmp_path / "runs" / "closed-loop"]
    said = capsys.readouterr().err
    assert "interrupted in" in said and "run the same command again" in said


def test_only_keeps_the_named_agents_and_refuses_an_unknown_one(tmp_path, capsys):
    grounding = _grounding()
    args = SimpleNamespace(checkpoint=["v2=x.onnx"], method=["compact-nolang"], only=[])
    names = [a.name for a in grounding.agents_of(args, tmp_path)]
    assert names == ["random", "blind", "expert", "compact", "v2", "compact-nolang"]
    args.only = ["v2", "compact-nolang"]
    chosen = grounding.agents_of(args, tmp_path)
    assert [a.name for a in chosen] == ["v2", "compact-nolang"]
    assert chosen[0].options["checkpoint"] == str((Path("x.onnx")).resolve())
    args.only = ["v3"]
    with pytest.raises(SystemExit) as stopped:
        grounding.agents_of(args, tmp_path)
    assert stopped.value.code == 2 and "--only v3: no such agent" in capsys.readouterr().err
