"""Replies are bounded: a body past ``max_reply_bytes`` is cut while it streams in.

Against the local chat server: a 10 MB reply, a body that never ends (status 200 and 500),
and the recovery of the reply text from a cut body. The cut reply is marked ``truncated``,
is never cached, costs at most the bound in memory, and arrives within seconds.
"""

from __future__ import annotations

import asyncio
import time
import tracemalloc

import pytest

from agrivln._limits import MAX_REPLY_BYTES
from agrivln.models import Message, ModelSettings, ModelUnavailableError, load_model
from agrivln.models._reply_cap import partial_content
from chat_server import Fault, Reply

ASK = [Message("user", "go")]


def _model(server, tmp_path=None, **kw):
    settings = ModelSettings(
        base_url=server.url,
        api_key="k",
        use_cache=tmp_path is not None,
        cache_path=(tmp_path / "c.sqlite") if tmp_path is not None else None,
        request_timeout_s=kw.pop("request_timeout_s", 10),
        max_retries=kw.pop("max_retries", 0),
        backoff_base_s=0.01,
        **kw,
    )
    return load_model("openai:test-model", settings)


def test_the_default_bound_is_documented():
    """The default of max_reply_bytes is the documented limit."""
    assert ModelSettings().max_reply_bytes == MAX_REPLY_BYTES == 4 * 1024 * 1024


def test_a_10_mb_reply_is_cut_and_marked(chat_server, tmp_path):
    """A reply of 10 MB of text arrives cut at the bound, marked truncated, not cached."""
    big = "[FORWARD] " * 1_000_000
    chat_server.push(Reply(big), Reply(big))
    model = _model(chat_server, tmp_path, max_reply_bytes=1024 * 1024)
    reply = asyncio.run(model.chat(ASK))
    assert reply.truncated and reply.finish_reason == "length"
    assert 0 < len(reply.text) <= 1024 * 1024 and big.startswith(reply.text)
    assert reply.usage.cost_usd is None  # tokens unknown: the usage never arrived
    again = asyncio.run(model.chat(ASK))
    assert again.truncated and chat_server.request_count == 2  # never cached


def test_a_reply_under_the_bound_is_whole(chat_server):
    """A reply under the bound is untouched (not truncated)."""
    chat_server.push(Reply("x" * 5000))
    reply = asyncio.run(_model(chat_server, max_reply_bytes=1024 * 1024).chat(ASK))
    assert reply.text == "x" * 5000 and not reply.truncated and reply.finish_reason == "stop"


def test_an_endless_body_costs_at_most_the_bound(chat_server):
    """A 200 whose body never ends: cut at the bound within seconds, memory bounded."""
    chat_server.push(Fault.endless())
    model = _model(chat_server, max_reply_bytes=2 * 1024 * 1024, request_timeout_s=30)
    tracemalloc.start()
    start = time.monotonic()
    try:
        reply = asyncio.run(model.chat(ASK))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert time.monotonic() - start < 20
    assert reply.truncated and reply.text.startswith("[FORWARD] and on")
    assert peak < 40 * 1024 * 1024, f"peak {peak / 1e6:.0f} MB"


def test_an_endless_error_body_is_cut_too(chat_server):
    """A 500 whose body never ends is read up to the bound, then retried or given up."""
    chat_server.push(Fault.endless(500))
    model = _model(chat_server, max_reply_bytes=1024 * 1024, request_timeout_s=30)
    start = time.monotonic()
    with pytest.raises(ModelUnavailableError):
        asyncio.run(model.chat(ASK))
    assert time.monotonic() - start < 20


@pytest.mark.parametrize(
    ("body", "text"),
    [
        (b'{"choices": [{"message": {"content": "[STOP] because', "[STOP] because"),
        (b'{"choices": [{"message": {"content": "a\\nb\\u00e9c\\u00', "a\nb\u00e9c"),
        (b'{"choices": [{"message": {"content": "ends with \\', "ends with "),
        (b'{"choices": [{"message": {"content": "whole"}}], "usage": {"pro', "whole"),
        (b'{"id": "x", "cho', ""),
    ],
)
def test_partial_content_recovers_the_text_up_to_the_cut(body, text):
    """The reply text is read from a cut body; an escape cut in half is left out."""
    assert partial_content(body) == text
