"""The flags of an ``agrivln eval`` run against the local chat server, written once."""

from __future__ import annotations

from pathlib import Path

from chat_server import ChatServer


def eval_args(
    root: Path,
    out: Path,
    server: ChatServer,
    *,
    method: str = "vlm",
    llm: str | None = None,
    vlm: str = "openai:test-vlm",
) -> list[str]:
    """``--dataset root --method ... --out out --base-url <server>`` with no response cache
    and no progress bar (the words after ``agrivln eval``)."""
    models = ["--llm", llm] if llm else []
    return [
        "--dataset", str(root), "--method", method, *models, "--vlm", vlm, "--out", str(out),
        "--base-url", server.url, "--no-cache", "--no-progress",
    ]  # fmt: skip
