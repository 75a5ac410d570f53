"""Shared fixtures: an episode factory writing A2A datasets into a temporary folder."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# No hub here: a model id that is not a local folder fails at once instead of retrying.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).parent))

import factory
from chat_server import chat_server  # noqa: F401  (local OpenAI-compatible server, tests/chat_server.py)


@pytest.fixture(autouse=True)
def _isolated_user_cache(tmp_path_factory, monkeypatch):
    """Every test gets its own response-cache file, never the user's (subprocesses inherit it)."""
    monkeypatch.setenv("AGRIVLN_CACHE", str(tmp_path_factory.mktemp("cache") / "responses.sqlite"))


@pytest.fixture
def episode_factory(tmp_path: Path):
    """``episode_factory(episode_id, **kwargs)`` writes an episode under ``tmp_path / 'a2a'``."""
    root = tmp_path / "a2a"
    root.mkdir(exist_ok=True)

    def make(episode_id: str = "farm_1", **kwargs) -> Path:
        return factory.write_episode(root, episode_id, **kwargs)

    make.root = root  # type: ignore[attr-defined]
    return make


@pytest.fixture(scope="session")
def ray_cluster():
    """A local Ray cluster with the machine's two CPUs, started once for the whole session
    (skips when Ray is not installed); its workers import this checkout's ``src``."""
    ray = pytest.importorskip("ray")
    src = str(Path(__file__).resolve().parents[1] / "src")
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [src, *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    )
    if not ray.is_initialized():
        # "local": a cluster of its own, even where Ray's address file names another one
        # (a two-node test's, or one left by a cluster that stopped).
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
