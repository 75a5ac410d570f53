"""An ``openai:`` model of agrivln that talks to the local chat server, written once."""

from __future__ import annotations

from agrivln.models import ModelSettings, load_model
from chat_server import ChatServer


def server_model(server: ChatServer, name: str = "test-model"):
    """``openai:<name>`` at ``server``: no response cache, and retries that back off 0.01 s
    growing to at most 0.05 s, so a test's faults are retried at once."""
    settings = ModelSettings(
        base_url=server.url,
        api_key="test",
        use_cache=False,
        backoff_base_s=0.01,
        backoff_max_s=0.05,
    )
    return load_model(f"openai:{name}", settings)
