"""``agrivln train`` without its extra says what to install, at once (not a traceback at the
export, after the whole run)."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.parametrize("missing", ["onnx", "torch"])
def test_train_without_the_extra_names_the_missing_package_and_the_fix(tmp_path, missing):
    """With ``missing`` blocked, ``agrivln train`` exits 2 with one sentence."""
    script = (
        f"import sys; sys.modules[{missing!r}] = None\n"
        "from agrivln.cli import main\n"
        f"sys.argv = ['agrivln', 'train', '--dataset', {str(tmp_path)!r}, '--out', {str(tmp_path / 'out')!r}]\n"
        "main()\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2, result.stderr
    error = result.stderr.strip()
    assert error.startswith("error: agrivln train needs the train extra (")
    assert error.endswith("not installed): pip install 'agrivln[train]'")
    assert missing in error.split("(", 1)[1].split(")", 1)[0]
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "out").exists()
